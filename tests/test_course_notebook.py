"""examples/07_course_notebook.ipynb in a real Jupyter kernel (nbclient on ipykernel), at
KUKA_LAB_SPEED=0: no cell errors, the arrays its controllers record equal, call for call, what
the same cells record on the course's loop (course_reference.py, run here in the test
process on the same code), the viewer answering HTTP 200 while the kernel runs, and, checked
inside the kernel, its port free and no kuka-lab thread left after `stop()`."""

from __future__ import annotations

import json
import os
import re
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from course_reference import Stub

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")
pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "examples" / "07_course_notebook.ipynb"
RECORDED = ["save_t", "save_joint_positions", "save_joint_velocities", "save_tau", "ind",
            "rr_t", "rr_joint_positions", "rr_ee", "rr_ind", "imp_t", "imp_ee", "imp_joint_velocities", "imp_ind"]

pytestmark = pytest.mark.slow


def test_notebook_is_stored_without_outputs():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    assert all(not c.get("outputs") and c.get("execution_count") is None for c in nb.cells if c.cell_type == "code")
    sources = "\n".join(c.source for c in nb.cells)
    assert "import kuka_lab.course as robot_visualizer" in sources


def reference_values() -> dict[str, object]:
    """The notebook's code cells (not the plots) executed here with the course's loop."""
    nb = nbformat.read(NOTEBOOK, as_version=4)
    namespace: dict[str, object] = {"__name__": "__course_reference__"}
    stub = Stub()
    for cell in nb.cells:
        if cell.cell_type != "code" or "plot" in cell.metadata.get("tags", []):
            continue
        source = cell.source.replace("import kuka_lab.course as robot_visualizer", "")
        namespace["robot_visualizer"] = stub
        exec(compile(source, "<notebook cell>", "exec"), namespace)  # noqa: S102 — the project's own notebook
    return {k: namespace[k] for k in RECORDED}


def test_notebook_runs_in_a_kernel_and_records_the_course_loop(tmp_path):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    out = tmp_path / "recorded.npz"
    report = tmp_path / "after_stop.json"
    nb.cells.insert(0, nbformat.v4.new_code_cell(
        "import threading as _threading\n_before = {t.ident for t in _threading.enumerate()}"))
    nb.cells.append(nbformat.v4.new_code_cell(
        f"np.savez({str(out)!r}, " + ", ".join(f"{k}={k}" for k in RECORDED) + ")"))
    nb.cells.append(nbformat.v4.new_code_cell(
        "import json as _json, socket as _socket, time as _time\n"
        "# the kernel's own machinery may start threads meanwhile (pyzmq's GarbageCollectorThread for large outputs)\n"
        "_KERNEL = ('zmq.', 'ipykernel.', 'IPython.', 'jupyter_client.')\n"
        "_port = robot_visualizer.viewer().port\n"
        "robot_visualizer.stop()\n"
        "_s = _socket.socket(); _s.bind(('127.0.0.1', _port)); _s.close()  # raises if the port is still taken\n"
        "_left = [f'{t.name} {type(t).__module__}.{type(t).__qualname__}' for t in _threading.enumerate()\n"
        "         if t.ident not in _before and t.is_alive()\n"
        "         and not type(t).__module__.startswith(_KERNEL)]\n"
        f"_json.dump({{'port': _port, 'left': _left}}, open({str(report)!r}, 'w'))"))
    env_before = os.environ.get("KUKA_LAB_SPEED")
    os.environ["KUKA_LAB_SPEED"] = "0"
    try:
        client = nbclient.NotebookClient(nb, timeout=300, kernel_name="python3",
                                         resources={"metadata": {"path": str(ROOT)}})
        url = None
        with client.setup_kernel(env={**os.environ, "KUKA_LAB_SPEED": "0", "PYTHONPATH": os.pathsep.join(sys.path)}):
            for index, cell in enumerate(nb.cells):
                client.execute_cell(cell, index)  # raises CellExecutionError on a cell error
                text = "".join(o.get("text", "") for o in cell.get("outputs", []) if o.get("output_type") == "stream")
                found = re.search(r"kuka-lab viewer: (http://127\.0\.0\.1:\d+)", text)
                if found:
                    url = found.group(1)
                if url is not None and index == len(nb.cells) - 3:  # every notebook cell ran; the kernel is up
                    with urllib.request.urlopen(url, timeout=10) as response:
                        assert response.status == 200
    finally:
        if env_before is None:
            os.environ.pop("KUKA_LAB_SPEED", None)
        else:
            os.environ["KUKA_LAB_SPEED"] = env_before
    assert url is not None, "start_robot_visualizer printed no URL"
    errors = [o for c in nb.cells for o in c.get("outputs", []) if o.get("output_type") == "error"]
    assert errors == []
    assert any(o.get("output_type") == "display_data" and "image/png" in o.get("data", {})
               for c in nb.cells for o in c.get("outputs", []))  # the matplotlib plots were drawn
    after = json.loads(report.read_text())
    assert after["left"] == [], after
    recorded = np.load(out)
    reference = reference_values()
    assert int(recorded["ind"]) == int(reference["ind"]) == 10_001
    # (5 000 and 3 001 calls: 0.001 added 5 000 times reaches 5.0 but 3 000 times stays below 3.0)
    assert int(recorded["rr_ind"]) == 5_000 and int(recorded["imp_ind"]) == 3_001
    for k in RECORDED:
        np.testing.assert_allclose(recorded[k], np.asarray(reference[k]), rtol=0, atol=1e-9, err_msg=k)
    np.testing.assert_array_equal(recorded["save_t"], reference["save_t"])  # the course's t, bit for bit
