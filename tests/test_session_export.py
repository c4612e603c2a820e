"""Session files, the run's export files (atomic writes, CSV format) and the offline report."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import zipfile

import msgspec
import numpy as np
import pytest

from kuka_core import Log, Runner, Scenario, export, files, run_scenario
from kuka_core.export import (
    ExportError,
    export_bundle,
    json_safe,
    log_columns,
    log_csv,
    write_files,
    write_run,
    zip_bundle,
)
from kuka_core.report import compare_report, run_report
from kuka_core.robot import ROBOTS
from kuka_core.session import (
    FORMAT,
    VERSION,
    SessionError,
    load_session,
    parse_session,
    read_session,
    scenario_label,
    session_bytes,
)

SHORT = {"segment_time": 0.5, "hold_time": 0.1}
COURSE_GOALS = ((0.7, 0.2, 0.7), (0.3, 0.5, 0.9))  # (the course's: what a goal-less file meant before version 4)


@pytest.fixture(scope="module")
def result():
    # Links only: the course's impedance gains (K = 1000, D = 0.1) are this arm's defaults.
    return run_scenario(Scenario(controller="impedance", rotor_inertia=False, **SHORT))


@pytest.fixture(scope="module")
def diverged():
    return run_scenario(Scenario(controller="pd", gains={"D": 50.0}, dt=1e-3, rotor_inertia=False, **SHORT))


@pytest.fixture(scope="module")
def bundle(result):
    return export_bundle(result)


def session_dict(result) -> dict:
    return json.loads(session_bytes(result.runner))


# -- session -----------------------------------------------------------------------------------
def test_session_pins_the_automatic_dt_gravity_comp_and_default_gains(result):
    raw = session_dict(result)
    assert raw["format"] == FORMAT and raw["version"] == VERSION
    assert raw["resolved"]["rotor_inertia"] is False and len(raw["resolved"]["armature"]) == 7
    assert raw["resolved"]["engine"] == result.runner.engine
    assert raw["scenario"]["dt"] is None and raw["resolved"]["dt"] == result.runner.dt
    assert raw["resolved"]["gravity_comp"] is False  # impedance compensates gravity itself
    assert raw["resolved"]["gains"] == msgspec.to_builtins(result.runner.controller.gains)  # incl. robot defaults
    assert set(raw["versions"]) == {"kuka_lab", "pinocchio", "numpy", "python"}
    replay = parse_session(raw).replay_scenario()
    assert replay.dt == result.runner.dt and replay.gravity_comp is False and replay.gains["D"] == 0.1


def test_explicit_scenario_values_win_over_resolved_ones(result):
    raw = session_dict(result)
    raw["scenario"]["gains"] = {"K": 500.0}
    raw["scenario"]["dt"] = 5e-4
    replay = parse_session(raw).replay_scenario()
    assert replay.gains["K"] == 500.0 and replay.gains["D"] == 0.1 and replay.dt == 5e-4


def test_replayed_session_reproduces_the_log_bit_for_bit(result, tmp_path):
    (tmp_path / "session.json").write_bytes(session_bytes(result.runner))
    again = run_scenario(load_session(tmp_path))  # a folder means its session.json
    assert log_csv(again.log) == log_csv(result.log)


def test_version_3_session_without_goals_migrates_to_the_course_goals_on_any_robot():
    """Before version 4 a missing `goals` meant the course's goals; since, the robot's own
    default task. A version-3 file for ur5 without goals keeps meaning what it meant."""
    raw = json.loads(session_bytes(Runner(Scenario(robot="iiwa14-course", **SHORT))))
    raw["version"], raw["scenario"]["robot"] = 3, "ur5"
    del raw["scenario"]["goals"]
    del raw["resolved"]["state_size"]  # (a version-3 file has none)
    assert parse_session(raw).scenario.goals == [list(g) for g in COURSE_GOALS]
    raw["version"] = VERSION  # the same content read as version 4: ur5's own goals
    assert parse_session(raw).scenario.goals == [list(g) for g in ROBOTS["ur5"].goals]
    assert ROBOTS["ur5"].goals != COURSE_GOALS


def test_session_records_the_goals_it_ran_and_the_law_state_width():
    runner = Runner(Scenario(robot="ur5", **SHORT))
    raw = json.loads(session_bytes(runner))
    assert raw["version"] == VERSION == 4
    assert raw["scenario"]["goals"] == [list(g) for g in ROBOTS["ur5"].goals]  # explicit, not "the default"
    assert raw["resolved"]["state_size"] == runner.log.n_state == 0  # pd has no state


def test_version_1_session_without_an_engine_replays_on_the_python_engine(result):
    """Files from before the native engine were recorded on the Python one."""
    raw = session_dict(result)
    raw["version"] = 1
    del raw["resolved"]["engine"]
    del raw["scenario"]["engine"]
    replay = parse_session(raw).replay_scenario()
    assert replay.engine == "python"
    old = run_scenario(msgspec.structs.replace(result.scenario, engine="python", dt=result.runner.dt))
    assert log_csv(run_scenario(replay).log) == log_csv(old.log)


@pytest.mark.parametrize("mutate, expected", [
    (lambda d: d.update(format="something-else"), "not a kuka-lab session file"),
    (lambda d: d.update(version=99), "newer than this kuka-lab reads"),
    (lambda d: d.update(version="1"), "positive integer"),
    (lambda d: d["scenario"].update(colour="orange"), "s.json: scenario: unknown field 'colour'"),
    (lambda d: d["scenario"].update(hold_time="long"), "s.json: scenario.hold_time: expected a number, got 'long'"),
    (lambda d: d["scenario"].update(engine="turbo"),
     "s.json: scenario.engine: unknown engine 'turbo'; choose one of: auto, native, python"),
    (lambda d: d["scenario"].update(events=[{"step": -3, "kind": "dt", "data": {"dt": 1e-3}}]),
     "s.json: scenario.events[0].step: expected an integer >= 0, got -3"),
    (lambda d: d["scenario"].update(events=[{"step": 3, "kind": "teleport"}]),
     "scenario.events[0].kind: unknown event kind 'teleport'; choose one of: gains, switches, goals"),
    (lambda d: d["scenario"].update(events=[{"step": 3, "kind": "goals", "data": {"goals": [[1e9, 0, 0]]}}]),
     "scenario.events[0].data: goal 1 [1000000000.0, 0.0, 0.0] is more than 10 m from the base"),
    (lambda d: d["scenario"].update(events=[{"step": 3, "kind": "force", "data": {"force": [1, 2]}}]),
     "scenario.events[0].data.force: expected a list of length 3, got [1, 2]"),
    (lambda d: d["scenario"].update(gains={"K": -1}), "impedance gains"),
    (lambda d: d["scenario"].update(substeps=0), "substeps"),
    # found by the session fuzz: 7e8 sub-steps per tick ran for hours instead of being refused
    (lambda d: d["scenario"].update(substeps=703164547), "substeps must be 1…10000 physics steps per control tick"),
    (lambda d: d["resolved"].update(dt=-1e-3), "resolved.dt"),
    (lambda d: d["scenario"].update(events=[{"step": 3, "kind": "switches", "data": {"gravity": 1}}]), "switches"),
    (lambda d: d["scenario"].update(events=[{"step": 3, "kind": "dt", "data": {"dt": 0}}]), "dt"),
])
def test_bad_session_content_is_one_clear_line(result, mutate, expected):
    raw = session_dict(result)
    mutate(raw)
    with pytest.raises(SessionError) as exc:
        parse_session(raw, "s.json")
    assert expected in str(exc.value) and "\n" not in str(exc.value)


def test_unreadable_session_files_raise_session_error(tmp_path):
    with pytest.raises(SessionError, match="not found"):
        read_session(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(SessionError, match="not valid JSON"):
        read_session(tmp_path / "bad.json")
    assert issubclass(SessionError, ValueError)


def test_label_names_impedance_without_damping():
    assert scenario_label(Scenario(controller="impedance", gains={"joint_damping": False})) == "impedance_no_damping"
    assert scenario_label(Scenario(controller="impedance")) == "impedance"
    assert scenario_label(Scenario(controller="osc")) == "osc"


# -- CSV / NPZ / bundle ------------------------------------------------------------------------
def test_csv_header_is_the_design_header_then_extra_columns(bundle):
    header = bundle["log.csv"].split(b"\n", 1)[0].decode()
    j = range(7)
    design = (["t"] + [f"q{i}" for i in j] + [f"dq{i}" for i in j] + [f"q_des{i}" for i in j]
              + [f"dq_des{i}" for i in j] + [f"tau{i}" for i in j] + ["x", "y", "z", "x_des", "y_des", "z_des"])
    # the extra columns: the velocities, the flags, then the stability margin (a pure law: no state)
    assert header == ",".join(design + ["dx", "dy", "dz", "dx_des", "dy_des", "dz_des", "saturated", "at_limit",
                                        "margin"])


def test_csv_columns_follow_the_robots_joint_count():
    log = Log(6, 2)
    row = [np.arange(6) * 0.1] * 5 + [np.ones(3) / 3] * 4
    log.append(0.0, *row, True, False)
    log.append(0.001, *row, False, True)
    lines = log_csv(log).decode().splitlines()
    assert lines[0].split(",")[:8] == ["t", "q0", "q1", "q2", "q3", "q4", "q5", "dq0"]
    assert len(lines[0].split(",")) == len(log_columns(6)) == 1 + 5 * 6 + 12 + 2 + 1
    assert lines[1].endswith(",1,0,nan") and lines[2].endswith(",0,1,nan")  # (no margin marked: nan)


def test_csv_numbers_read_back_to_the_same_doubles(result, bundle):
    rows = np.loadtxt(io.StringIO(bundle["log.csv"].decode()), delimiter=",", skiprows=1)
    assert rows.shape == (len(result.log), len(log_columns(7)))
    assert np.array_equal(rows[:, 0], result.log.column("t"))
    assert np.array_equal(rows[:, 29:36], result.log.column("tau"))


def test_npz_holds_every_log_field(result, bundle):
    data = np.load(io.BytesIO(bundle["log.npz"]))
    assert data["q"].shape == (len(result.log), 7) and data["saturated"].dtype == bool
    assert np.array_equal(data["x"], result.log.column("x"))


def test_zip_bundle_is_deterministic_and_complete(bundle):
    z1, z2 = zip_bundle(bundle, "run"), zip_bundle(bundle, "run")
    assert z1 == z2
    with zipfile.ZipFile(io.BytesIO(z1)) as zf:
        assert sorted(zf.namelist()) == sorted(f"run/{n}" for n in export.RUN_FILES)
        assert zf.read("run/log.csv") == bundle["log.csv"]


def test_json_safe_turns_non_finite_numbers_into_null():
    assert json_safe({"a": [1.0, float("nan")], "b": float("inf"), "c": "x"}) == {"a": [1.0, None], "b": None, "c": "x"}


# -- atomic writes -----------------------------------------------------------------------------
def test_write_run_creates_missing_folders(result, tmp_path):
    paths = write_run(result, tmp_path / "a" / "b")
    assert sorted(p.name for p in paths) == sorted(export.RUN_FILES)
    assert sorted(os.listdir(tmp_path / "a" / "b")) == sorted(export.RUN_FILES)  # no staging left over


def test_failed_write_restores_old_files_and_removes_new_ones(tmp_path, monkeypatch):
    out = tmp_path / "out"
    out.mkdir()
    (out / "a.txt").write_text("old a")
    real_replace, calls = os.replace, []

    def flaky_replace(src, dst):
        calls.append(dst)
        if len(calls) == 2:  # the second file's rename fails
            raise OSError(28, "No space left on device")
        return real_replace(src, dst)

    monkeypatch.setattr(files.os, "replace", flaky_replace)
    with pytest.raises(ExportError, match="nothing was changed"):
        write_files({"a.txt": b"new a", "b.txt": b"new b", "c/d.txt": b"new d"}, out)
    assert (out / "a.txt").read_text() == "old a"
    assert sorted(os.listdir(out)) == ["a.txt"]


def test_failed_write_into_a_new_folder_leaves_no_folder(tmp_path, monkeypatch):
    def no_space(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(files.os, "fsync", no_space)
    with pytest.raises(ExportError):
        write_files({"a.txt": b"x"}, tmp_path / "new" / "deeper")
    assert not (tmp_path / "new").exists()


def test_output_under_a_regular_file_is_refused(tmp_path):
    (tmp_path / "file").write_text("x")
    with pytest.raises(ExportError, match="is a file"):
        write_files({"a.txt": b"x"}, tmp_path / "file" / "out")
    with pytest.raises(ExportError, match="not a directory"):
        write_files({"a.txt": b"x"}, tmp_path / "file")


def test_a_directory_in_the_way_changes_nothing(tmp_path):
    (tmp_path / "a.txt").write_text("old")
    (tmp_path / "b.txt").mkdir()
    with pytest.raises(ExportError, match="directory is in the way"):
        write_files({"a.txt": b"new", "b.txt": b"new"}, tmp_path)
    assert (tmp_path / "a.txt").read_text() == "old"


# -- report ------------------------------------------------------------------------------------
def test_report_is_self_contained_with_plots_and_metrics(bundle):
    from plotly.offline import get_plotlyjs

    page = bundle["report.html"].decode()
    assert '<script src="http' not in page and "<script src='http" not in page
    assert page.count(get_plotlyjs()[:300]) == 1  # plotly.js embedded once, not per figure
    assert page.count("Plotly.newPlot(") == 6
    for text in ("Joint positions", "Joint velocities", "End-effector position", "End-effector velocity",
                 "End-effector error", "Joint torques", "error at goal 1", "rms error", "K = 1000", "goal 1 due"):
        assert text in page
    assert len(page) < 12e6


def test_report_of_a_diverged_run_shows_the_banner(diverged):
    assert diverged.diverged
    page = run_report(diverged)
    assert "Diverged at t = " in page and "sampled-control" in page


def test_compare_report_has_a_row_per_run(result, diverged):
    page = compare_report([result, diverged])
    assert page.count("<tr") == 3 and ">impedance<" in page and ">pd<" in page
    assert '<script src="http' not in page


def test_importing_kuka_core_does_not_import_plotly():
    code = ("import sys, kuka_core.export, kuka_core.report, kuka_core.session, kuka_core.cli.run, kuka_core.cli; "
            "assert 'plotly' not in sys.modules and 'viser' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
