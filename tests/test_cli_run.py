"""`kuka-lab run` and `kuka-lab compare`: output, exit codes, --out, --session round trips."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kuka_core import Scenario
from kuka_core.cli import main
from kuka_core.cli.compare import COMPARE_RUNS
from kuka_core.export import RUN_FILES
from kuka_core.session import scenario_label

COMPARE_LABELS = [scenario_label(Scenario(controller=n, gains=g)) for n, g in COMPARE_RUNS]

SHORT = ["--segment-time", "1.0", "--hold-time", "0.2"]
FILES = sorted(RUN_FILES)  # session.json, log.csv, log.npz, run.json, report.html, replay.html


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def assert_usage_error(code: int, err: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kuka-lab: error: ") and "Traceback" not in err


@pytest.fixture(scope="module")
def saved_run(tmp_path_factory):
    """`run --controller impedance --out D`, done once for several tests."""
    out = tmp_path_factory.mktemp("run") / "D"
    code = main(["run", "--controller", "impedance", *SHORT, "--out", str(out), "--json"])
    assert code == 0
    return out


def test_run_json_is_the_design_run_object(capsys):
    code, out, _err = run(capsys, "run", "--controller", "pd", *SHORT, "--json")
    assert code == 0
    obj = json.loads(out)
    assert obj["controller"] == "pd" and obj["label"] == "pd" and obj["diverged"] is False
    assert set(obj["metrics"]) >= {"error_at_goal_m", "final_error_m", "rms_error_m", "max_error_m", "effort",
                                   "settling_time_s"}
    assert len(obj["metrics"]["error_at_goal_m"]) == 2 and obj["sim_wall_s"] > 0


def test_run_without_json_prints_a_readable_summary(capsys):
    code, out, _ = run(capsys, "run", "--controller", "computed_torque", "--goal", "0.5", "-0.2", "0.8",
                       "--segment-time", "0.5", "--hold-time", "0.1")
    assert code == 0
    assert out.startswith("computed_torque on iiwa14") and "error at goal 1" in out and "mm" in out


def test_rerun_from_session_gives_a_byte_identical_log(saved_run, tmp_path, capsys):
    assert sorted(os.listdir(saved_run)) == FILES
    code, _, _ = run(capsys, "run", "--session", str(saved_run / "session.json"), "--out", str(tmp_path / "D2"))
    assert code == 0
    assert (tmp_path / "D2" / "log.csv").read_bytes() == (saved_run / "log.csv").read_bytes()


def test_flags_given_with_a_session_override_it(saved_run, capsys):
    code, out, _ = run(capsys, "run", "--session", str(saved_run), "--no-damping", "--json")
    assert code == 0
    assert json.loads(out)["label"] == "impedance_no_damping"


def test_csv_header_matches_the_design(saved_run):
    header = (saved_run / "log.csv").read_text().split("\n", 1)[0].split(",")
    assert header[:8] == ["t", "q0", "q1", "q2", "q3", "q4", "q5", "q6"]
    assert header[29:36] == [f"tau{i}" for i in range(7)]
    assert header[36:42] == ["x", "y", "z", "x_des", "y_des", "z_des"]


def test_report_is_offline_and_shows_the_metrics(saved_run):
    page = (saved_run / "report.html").read_text()
    assert '<script src="http' not in page
    assert "Plotly.newPlot(" in page and "plotly.js" in page.lower()
    assert "error at goal 2" in page and "settling time" in page


def test_the_export_has_the_replay_linked_from_the_report_and_the_run_json(saved_run):
    assert 'href="replay.html"' in (saved_run / "report.html").read_text()
    replay = (saved_run / "replay.html").read_text()
    assert "__VISER_EMBED_DATA__" in replay and "<title>kuka-lab replay — impedance on iiwa14</title>" in replay
    obj = json.loads((saved_run / "run.json").read_text())
    assert obj["label"] == "impedance" and obj["metrics"]["max_stability_margin"] > 0


def test_no_replay_leaves_replay_html_out_and_the_report_unlinked(tmp_path, capsys):
    code, _, _ = run(capsys, "run", "--controller", "pd", "--segment-time", "0.2", "--hold-time", "0.05",
                     "--out", str(tmp_path / "N"), "--no-replay")
    assert code == 0
    assert sorted(os.listdir(tmp_path / "N")) == [f for f in FILES if f != "replay.html"]
    assert "replay.html" not in (tmp_path / "N" / "report.html").read_text()


def test_out_under_a_regular_file_exits_2_and_writes_nothing(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    code, out, err = run(capsys, "run", "--controller", "pd", *SHORT, "--out", str(tmp_path / "file" / "D"), "--json")
    assert_usage_error(code, err)
    assert out == "" and os.listdir(tmp_path) == ["file"]


def test_failed_out_leaves_existing_files_untouched(tmp_path, capsys):
    out = tmp_path / "D"
    out.mkdir()
    (out / "log.csv").write_text("old log")
    (out / "report.html").mkdir()  # a directory where a file must go: the write fails
    code, _, err = run(capsys, "run", "--controller", "pd", *SHORT, "--out", str(out))
    assert_usage_error(code, err)
    assert (out / "log.csv").read_text() == "old log"
    assert sorted(os.listdir(out)) == ["log.csv", "report.html"]


def _session_variants(saved_run: Path, tmp_path: Path) -> dict[str, Path]:
    good = json.loads((saved_run / "session.json").read_text())
    variants = {"not_json": "{{ nope", "wrong_format": {**good, "format": "other-tool"},
                "version_99": {**good, "version": 99},
                "unknown_field": {**good, "scenario": {**good["scenario"], "wheels": 4}},
                "negative_gain": {**good, "scenario": {**good["scenario"], "gains": {"K": -10}}}}
    paths = {}
    for name, content in variants.items():
        paths[name] = tmp_path / f"{name}.json"
        paths[name].write_text(content if isinstance(content, str) else json.dumps(content))
    paths["missing"] = tmp_path / "missing.json"
    return paths


@pytest.mark.parametrize("variant", ["not_json", "wrong_format", "version_99", "unknown_field", "negative_gain", "missing"])
def test_malformed_session_exits_2_with_one_line(saved_run, tmp_path, capsys, variant):
    path = _session_variants(saved_run, tmp_path)[variant]
    code, out, err = run(capsys, "run", "--session", str(path), "--json")
    assert_usage_error(code, err)
    assert out == ""


@pytest.mark.parametrize("args", [
    ["--controller", "pd", "--gains", '{"P": NaN}'],
    ["--controller", "pd", "--gains", '{"D": -2}'],
    ["--controller", "pd", "--gains", "[100]"],
    ["--controller", "warp_drive"],
    ["--controller", "pd", "--dt", "0"],
    ["--controller", "pd", "--dt", "-0.001"],
    ["--controller", "pd", "--substeps", "0"],
    ["--controller", "pd", "--segment-time", "0"],
    ["--controller", "pd", "--no-damping", "--joint-damping"],
    [],
])
def test_bad_input_exits_2_with_one_line(capsys, args):
    code, out, err = run(capsys, "run", *args, "--json")
    assert_usage_error(code, err)
    assert out == ""


def test_diverging_run_exits_3_and_keeps_a_finite_partial_log(tmp_path, capsys):
    code, out, _err = run(capsys, "run", "--controller", "pd", "--gains", '{"D": 50}', "--dt", "0.001", *SHORT,
                         "--no-rotor-inertia", "--out", str(tmp_path / "D"), "--json")
    assert code == 3
    obj = json.loads(out)
    assert obj["diverged"] is True and obj["diverged_at_s"] > 0 and obj["diverged_reason"]
    rows = np.loadtxt(tmp_path / "D" / "log.csv", delimiter=",", skiprows=1)
    assert 0 < len(rows) < 2200 and np.all(np.isfinite(rows))
    assert "Diverged at t = " in (tmp_path / "D" / "report.html").read_text()


def test_a_diverging_run_in_text_mode_says_so_in_one_line_on_stderr(capsys):
    code, out, err = run(capsys, "run", "--controller", "pd", "--dt", "0.1", *SHORT)
    assert code == 3 and "DIVERGED at t = " in out
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kuka-lab: diverged at t = ") and "stability margin" in lines[0]


def test_compare_runs_a_labelled_row_per_registered_law_and_variant_and_writes_each(tmp_path, capsys):
    code, out, _err = run(capsys, "compare", "--segment-time", "0.5", "--hold-time", "0.1", "--json",
                         "--out", str(tmp_path / "C"), "--no-replay")
    assert code == 0
    rows = json.loads(out)
    assert [r["label"] for r in rows] == COMPARE_LABELS
    assert rows[COMPARE_LABELS.index("impedance_no_damping")]["controller"] == "impedance"
    assert all(math.isfinite(r["metrics"]["rms_error_m"]) for r in rows)
    written = sorted(os.listdir(tmp_path / "C"))
    assert written == sorted(["compare.html", *(r["label"] for r in rows)])
    assert sorted(os.listdir(tmp_path / "C" / "osc")) == [f for f in FILES if f != "replay.html"]  # --no-replay
    assert '<script src="http' not in (tmp_path / "C" / "compare.html").read_text()


def test_compare_table_has_a_row_per_run(capsys):
    code, out, _ = run(capsys, "compare", "--robot", "iiwa14-course", "--dt", "0.001", "--goal", "0.5", "0.2", "0.8",
                       "--segment-time", "0.3", "--hold-time", "0.05")
    assert code == 0
    lines = out.splitlines()
    assert lines[0].split()[:3] == ["label", "dt", "ms"] and "diverged" in lines[0]
    assert [ln.split()[0] for ln in lines[2:2 + len(COMPARE_LABELS)]] == COMPARE_LABELS


def test_help_documents_the_exit_codes(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    out = capsys.readouterr().out
    assert "exit codes" in out and "3  run: the simulation diverged" in out and "--no-damping" in out


def test_errors_are_one_line_under_python_m(tmp_path):
    bad = tmp_path / "s.json"
    bad.write_text('{"format": "kuka-lab-session", "version": 99}')
    proc = subprocess.run([sys.executable, "-m", "kuka_core.cli", "run", "--session", str(bad), "--json"],
                          capture_output=True, text=True, timeout=120, check=False)
    assert proc.returncode == 2 and proc.stdout == ""
    assert len(proc.stderr.strip().splitlines()) == 1 and "newer" in proc.stderr
