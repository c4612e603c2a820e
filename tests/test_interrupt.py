"""Ctrl-C keeps what it says (issue 16, item 3): a run stops at the next tick and its log is
a bit-for-bit prefix of the uninterrupted one; a 2nd Ctrl-C does not throw the write away;
compare keeps its finished runs; an interrupted export still prints the metrics.

The in-process tests press Ctrl-C with `signal.raise_signal(SIGINT)` — a real SIGINT, seen
by the CLI's handler as a key press would be — from the user's own code at a chosen tick or
from inside the file writer; the subprocess test sends SIGINT at a random time."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Literal

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kuka_core import Runner, Scenario, native
from kuka_core.cli import _task, compare, main
from kuka_core.cli import run as run_cmd
from kuka_core.user_controller import UserCode

ENGINES = ["python", "native"] if native.available() else ["python"]
ROOT = Path(__file__).resolve().parents[1]

PRESSING = """
    import os, signal, time
    import numpy as np
    PRESS_AT = {press_at}
    SLOW = os.environ.get("KUKA_TEST_SLOW") == "1"
    STARTED = {started!r}
    def controller(t, q, dq, ref, gains):
        k = round(t / ref.dt)
        if k == 0 and STARTED:
            open(STARTED, "w").close()
        if k == PRESS_AT:
            signal.raise_signal(signal.SIGINT)  # Ctrl-C, as the terminal sends it
        if SLOW:
            time.sleep(0.0003)
        return 100.0 * (ref.q - q) + 2.0 * (ref.dq - dq)
    """


def pressing_file(folder: Path, press_at: int = -1, started: str = "") -> Path:
    path = folder / "presses.py"
    path.write_text(textwrap.dedent(PRESSING.format(press_at=press_at, started=started)))
    return path


def full_log(path: Path, engine: Literal["auto", "native", "python"], duration: float) -> dict[str, np.ndarray]:
    """The uninterrupted run's log: the same law and scenario as the CLI's, from a twin of
    the file that does not press Ctrl-C (the same name, in a folder of its own)."""
    twin = path.parent / "uninterrupted"
    twin.mkdir(exist_ok=True)
    code = UserCode.from_file(str(pressing_file(twin)))
    result = Runner(Scenario(controller=code.label, user_code=[code], robot="iiwa14-course", dt=1e-3,
                             duration=duration, engine=engine)).run()
    return result.log.as_dict()


def assert_prefix(kept: Path, full: dict[str, np.ndarray], rows: int | None = None) -> int:
    with np.load(kept) as npz:
        n = len(npz["t"])
        assert 0 < n < len(full["t"])
        if rows is not None:
            assert n == rows
        for k in full:
            np.testing.assert_array_equal(npz[k], full[k][:n], err_msg=k)  # bit for bit
    return n


@pytest.mark.parametrize("engine", ENGINES)
def test_ctrl_c_stops_at_the_next_tick_keeps_a_bit_for_bit_prefix_and_exits_130(tmp_path, capfd, engine):
    path = pressing_file(tmp_path, press_at=123)
    out = tmp_path / "out"
    code = main(["run", "--controller", str(path), "--robot", "iiwa14-course", "--dt", "0.001", "--duration", "1",
                 "--engine", engine, "--out", str(out), "--json"])
    _, err = capfd.readouterr()
    assert code == 130, err
    # Said at the press, before the stop: what it does and what it will keep.
    assert f"Ctrl-C: stopping at the next tick… then writing the rows done so far to {out}" in err
    assert f"stopped at t = 0.124 s of 1 s; writing the 124 rows done so far to {out}…" in err
    assert "kuka-lab: interrupted: stopped at t = 0.124 s of 1 s; the partial log (124 ticks) was written" in err
    assert_prefix(out / "log.npz", full_log(path, engine, 1.0), rows=124)  # the pressing tick ran, no more


def test_ctrl_c_without_out_says_nothing_was_written(tmp_path, capfd):
    path = pressing_file(tmp_path, press_at=10)
    code = main(["run", "--controller", str(path), "--robot", "iiwa14-course", "--dt", "0.001", "--duration", "1"])
    out, err = capfd.readouterr()
    assert code == 130 and out == ""
    assert "nothing will be written (no --out)" in err and "nothing was written (with --out DIR" in err


def test_ctrl_c_during_a_built_in_run_stops_it_and_keeps_the_prefix(tmp_path, capfd, monkeypatch):
    original = Runner.advance

    def advance(self, max_ticks):
        ok = original(self, max_ticks)
        if self.ticks >= 1000 and not getattr(self, "_pressed", False):
            self._pressed = True
            signal.raise_signal(signal.SIGINT)
        return ok

    monkeypatch.setattr(Runner, "advance", advance)
    out = tmp_path / "out"
    code = main(["run", "--controller", "pd", "--robot", "iiwa14-course", "--dt", "0.001", "--duration", "3",
                 "--out", str(out)])
    _, err = capfd.readouterr()
    assert code == 130 and "stopping at the next tick" in err
    monkeypatch.setattr(Runner, "advance", original)
    full = Runner(Scenario(controller="pd", robot="iiwa14-course", dt=1e-3, duration=3.0)).run().log.as_dict()
    n = assert_prefix(out / "log.npz", full)
    assert n <= 1500  # within one progress chunk (0.5 s) of the press


def presses_in(monkeypatch: pytest.MonkeyPatch, module: object, presses: int) -> None:
    """Make `module.write_files` see `presses` Ctrl-Cs as it starts, then write."""
    original = module.write_files  # type: ignore[attr-defined]

    def write_files(files, out_dir):
        for _ in range(presses):
            signal.raise_signal(signal.SIGINT)
        return original(files, out_dir)

    monkeypatch.setattr(module, "write_files", write_files)


def test_a_second_ctrl_c_while_the_partial_log_is_written_does_not_throw_it_away(tmp_path, capfd, monkeypatch):
    presses_in(monkeypatch, _task, 1)
    path = pressing_file(tmp_path, press_at=50)
    out = tmp_path / "out"
    code = main(["run", "--controller", str(path), "--robot", "iiwa14-course", "--dt", "0.001", "--duration", "1",
                 "--out", str(out)])
    _, err = capfd.readouterr()
    assert code == 130
    assert "Ctrl-C: still writing the 51 rows done so far to" in err and "the write goes on" in err
    assert "the partial log (51 ticks) was written" in err
    with np.load(out / "log.npz") as npz:
        assert len(npz["t"]) == 51


def test_a_third_ctrl_c_aborts_the_write_and_says_nothing_was_written(tmp_path, capfd, monkeypatch):
    presses_in(monkeypatch, _task, 2)
    path = pressing_file(tmp_path, press_at=50)
    out = tmp_path / "out"
    code = main(["run", "--controller", str(path), "--robot", "iiwa14-course", "--dt", "0.001", "--duration", "1",
                 "--out", str(out)])
    _, err = capfd.readouterr()
    assert code == 130 and "interrupted again while writing" in err and "nothing was written there" in err
    assert not (out / "log.npz").exists()


@pytest.mark.parametrize("presses, written", [(1, True), (2, False)])
def test_ctrl_c_during_the_export_of_a_finished_run_still_prints_the_metrics(tmp_path, capfd, monkeypatch,
                                                                             presses, written):
    presses_in(monkeypatch, run_cmd, presses)
    out = tmp_path / "out"
    code = main(["run", "--controller", "pd", "--robot", "iiwa14-course", "--dt", "0.001", "--duration", "0.3",
                 "--out", str(out), "--json"])
    stdout, err = capfd.readouterr()
    assert code == 130
    obj = json.loads(stdout)
    assert obj["metrics"]["rms_error_m"] > 0
    assert (out / "log.npz").exists() == written
    assert "the metrics were printed" in err
    assert ("finished all the same" in err) == written


def test_compare_interrupted_in_run_3_of_6_keeps_runs_1_and_2_and_says_so(tmp_path, capfd, monkeypatch):
    third = compare.COMPARE_RUNS[2][0]
    original = Runner.advance

    def advance(self, max_ticks):
        ok = original(self, max_ticks)
        if self.scenario.controller == third and not self.scenario.gains and self.ticks >= 100:
            signal.raise_signal(signal.SIGINT)
        return ok

    monkeypatch.setattr(Runner, "advance", advance)
    out = tmp_path / "cmp"
    code = main(["compare", "--robot", "iiwa14-course", "--dt", "0.001", "--duration", "0.3", "--out", str(out),
                 "--json"])
    stdout, err = capfd.readouterr()
    assert code == 130
    rows = json.loads(stdout)
    assert [r["label"] for r in rows] == ["pd", "rrc"]
    assert f"stopped during run 3 of {len(compare.COMPARE_RUNS)} ({third}); runs 1–2 of {len(compare.COMPARE_RUNS)} are kept and written to {out}" in err
    assert (out / "pd" / "log.npz").exists() and (out / "rrc" / "log.npz").exists() and (out / "compare.html").exists()
    assert not (out / third).exists()


# -- Ctrl-C at a random time, in a real process ------------------------------------------------

@pytest.mark.slow
@settings(max_examples=4, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(delay=st.floats(0.0, 1.5), engine=st.sampled_from(ENGINES))
def test_sigint_at_a_random_time_keeps_a_bit_for_bit_prefix_of_the_uninterrupted_log(tmp_path_factory, delay,
                                                                                     engine):
    folder = tmp_path_factory.mktemp("sigint")
    started = folder / "started"
    path = pressing_file(folder, started=str(started))
    out = folder / "out"
    env = {**os.environ, "KUKA_TEST_SLOW": "1"}
    proc = subprocess.Popen([sys.executable, "-m", "kuka_core.cli", "run", "--controller", str(path), "--robot",
                             "iiwa14-course", "--dt", "0.001", "--duration", "10", "--engine", engine, "--out",
                             str(out)], env=env, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not started.exists():
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read() if proc.stderr else ""
            time.sleep(0.01)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "stopping at the next tick" in err and "kuka-lab: interrupted:" in err
    assert_prefix(out / "log.npz", full_log(path, engine, 10.0))
