"""`kuka-lab report RUN… --out cmp.html`: recorded runs (folders, zips, session files) in one
offline page, traces overlaid (the first solid, the others dashed), metrics with differences."""

from __future__ import annotations

import json
import re
import shutil

import pytest

from kuka_core import Scenario, run_scenario
from kuka_core.cli import main
from kuka_core.export import export_bundle, write_files, zip_bundle
from kuka_core.runs import open_run
from kuka_core.runs_report import metrics_table, unique_labels

SHORT = {"robot": "iiwa14-course", "segment_time": 0.3, "hold_time": 0.1, "dt": 1e-3, "rotor_inertia": False}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """pd as a run folder, rrc as a dashboard-style zip, impedance as a session file."""
    root = tmp_path_factory.mktemp("runs")
    results = {name: run_scenario(Scenario(controller=name, **SHORT)) for name in ("pd", "rrc", "impedance")}
    write_files(export_bundle(results["pd"], replay=False), root / "pd")
    (root / "rrc.zip").write_bytes(zip_bundle(export_bundle(results["rrc"], replay=False)))
    write_files(export_bundle(results["impedance"], replay=False), root / "imp")
    return root, results


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def test_report_writes_one_offline_page_with_every_run_overlaid(recorded, tmp_path, capsys):
    root, _ = recorded
    out = tmp_path / "cmp" / "cmp.html"
    code, text, err = run_cli(capsys, "report", str(root / "pd"), str(root / "rrc.zip"),
                              str(root / "imp" / "session.json"), "--out", str(out))
    assert code == 0, err
    page = out.read_text()
    assert '<script src="http' not in page and "Plotly.newPlot(" in page  # plotly.js inline
    for label in ("pd", "rrc", "impedance · imp"):
        assert label in page, label
    # each figure: the first run solid, the two others dashed
    start = re.search(r'Plotly\.newPlot\(\s*"fig-0",\s*', page)
    assert start is not None
    traces, _ = json.JSONDecoder().raw_decode(page, start.end())
    assert [t["name"] for t in traces] == ["pd", "rrc", "impedance · imp"]
    assert "dash" not in traces[0]["line"] and [t["line"]["dash"] for t in traces[1:]] == ["dash", "dash"]
    assert "wrote" in text and "rms tracking error [mm]" in text


def test_the_table_gives_each_reference_s_difference_to_the_first_run(recorded):
    root, results = recorded
    runs = [open_run(root / "pd"), open_run(root / "rrc.zip")]
    rows = {r[0]: r[1:] for r in metrics_table(runs, ["pd", "rrc"])}
    rms_pd, rms_rrc = (results[n].metrics["rms_error_m"] * 1e3 for n in ("pd", "rrc"))
    assert rows["rms tracking error [mm]"][0] == f"{rms_pd:.3f}"
    delta = f"{rms_rrc - rms_pd:+.3f}"
    assert rows["rms tracking error [mm]"][1] == f"{rms_rrc:.3f} ({delta})"
    margin = results["rrc"].metrics["max_stability_margin"]
    assert rows["max stability margin"][1].startswith(f"{margin:.4g}")  # from the export's run.json
    assert rows["diverged / stopped"] == ["no", "no"]


def test_report_json_has_each_runs_metrics(recorded, tmp_path, capsys):
    root, results = recorded
    code, text, _ = run_cli(capsys, "report", str(root / "pd"), str(root / "rrc.zip"), "--out",
                            str(tmp_path / "c.html"), "--json")
    assert code == 0
    objs = json.loads(text)
    assert [o["controller"] for o in objs] == ["pd", "rrc"]
    assert objs[0]["metrics"]["rms_error_m"] == pytest.approx(results["pd"].metrics["rms_error_m"], rel=1e-12)


def test_labels_are_unique_when_two_runs_have_the_same_name(recorded, tmp_path, capsys):
    root, _ = recorded
    shutil.copytree(root / "pd", tmp_path / "again" / "pd")
    code, _, _ = run_cli(capsys, "report", str(root / "pd"), str(tmp_path / "again" / "pd"), "--out",
                         str(tmp_path / "c.html"), "--json")
    assert code == 0
    assert unique_labels(["pd", "pd", "pd (2)", "x"]) == ["pd", "pd (3)", "pd (2)", "x"]
    assert unique_labels(["pd", "pd"]) == ["pd", "pd (2)"]


def test_a_bad_run_is_one_line_and_nothing_is_written(recorded, tmp_path, capsys):
    root, _ = recorded
    bad = tmp_path / "notes.zip"
    bad.write_bytes(zip_bundle({"notes.txt": b"hi"}))
    out = tmp_path / "c.html"
    code, text, err = run_cli(capsys, "report", str(root / "pd"), str(bad), "--out", str(out))
    assert code == 2 and text == "" and not out.exists()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "holds no session.json" in lines[0]


def test_out_must_be_an_html_file(recorded, tmp_path, capsys):
    root, _ = recorded
    code, _, err = run_cli(capsys, "report", str(root / "pd"), "--out", str(tmp_path / "c.png"))
    assert code == 2 and "--out must name an .html file" in err
