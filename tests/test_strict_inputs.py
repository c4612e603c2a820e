"""Issue 16, items 2, 4, 5 and 6: nothing silently dropped or merged, refusals before the
first tick instead of internal errors, a Python API as strict as the CLI, messages that name
the real problem — one test (at least) per class, not only the issue's example."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from kuka_core import Runner, Scenario, make_event, run_scenario
from kuka_core import budget as budget_module
from kuka_core.budget import EXPORT_BYTES_PER_TICK, EXPORT_FIXED_BYTES, MemoryBudgetError, check_log_budget
from kuka_core.cli import compare as cli_compare
from kuka_core.cli import main
from kuka_core.export import RUN_FILES, export_bundle, log_csv
from kuka_core.labels import run_labels
from kuka_core.scenario import ScenarioError
from kuka_core.user_controller import UserCode

T = ["--segment-time", "0.03", "--hold-time", "0.01", "--dt", "0.001"]
ZERO = "def controller(t, q, dq):\n    return [0.0] * 7\n"
ONE = "def controller(t, q, dq):\n    return [1.0] * 7\n"


def write(path: Path, text: str) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return str(path)


def one_error(capsys, code: int, argv: list[str], pattern: str) -> None:
    """`main(argv)` exits `code` with one stderr line matching `pattern` and nothing on stdout."""
    got = main(argv)
    out, err = capsys.readouterr()
    assert got == code, err
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("kuka-lab: error: ") and re.search(pattern, lines[0]), err
    assert out == ""


def user(path: str, **kw) -> Scenario:
    code = UserCode.from_file(path)
    return Scenario(controller=code.label, user_code=[code], **kw)


# -- item 2: labels, folders, --out '', late events, --session with another file -----------------
def test_run_labels_widen_same_named_files_by_their_folders(tmp_path):
    a, b = write(tmp_path / "a" / "pd.py", ZERO), write(tmp_path / "b" / "pd.py", ONE)
    xa, ya = write(tmp_path / "x" / "a" / "law.py", ZERO), write(tmp_path / "y" / "a" / "law.py", ZERO)
    scenarios = [Scenario(controller="pd"), user(a), user(b), user(xa), user(ya), Scenario(controller="pd"),
                 Scenario(controller="impedance", gains={"joint_damping": False})]
    assert run_labels(scenarios) == ["pd", "a/pd.py", "b/pd.py", "x/a/law.py", "y/a/law.py", "pd#2",
                                     "impedance_no_damping"]
    assert run_labels([user(a)]) == ["pd.py"]  # alone, a file keeps its short label


def test_compare_gives_same_named_files_their_own_labels_and_folders(tmp_path, capsys):
    a, b = write(tmp_path / "a" / "pd.py", ZERO), write(tmp_path / "b" / "pd.py", ONE)
    out = tmp_path / "D"
    assert main(["compare", "--controller", a, "--controller", b, *T, "--out", str(out), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["label"] for r in rows][-2:] == ["a/pd.py", "b/pd.py"]
    assert rows[-1]["metrics"]["effort"] > 1000 * rows[-2]["metrics"]["effort"]  # two different runs (1 N·m vs 0)
    for label, source in (("a/pd.py", ZERO), ("b/pd.py", ONE)):
        assert sorted(os.listdir(out / label)) == sorted(RUN_FILES)
        session = json.loads((out / label / "session.json").read_text())
        assert session["scenario"]["user_code"][0]["source"] == source  # each folder is its own row's run
    html = (out / "compare.html").read_text()
    assert "a/pd.py" in html and "b/pd.py" in html


def test_compare_refuses_the_same_file_twice(tmp_path, capsys):
    a = write(tmp_path / "a" / "pd.py", ZERO)
    one_error(capsys, 2, ["compare", "--controller", a, "--controller", str(tmp_path / "a" / ".." / "a" / "pd.py"),
                          *T], r"is given twice \(also as .*a/pd\.py\); each file is one row")


@pytest.mark.parametrize("command", [["run", "--controller", "pd"], ["compare"]])
def test_out_empty_is_refused_not_ignored(command, capsys):
    one_error(capsys, 2, [*command, *T, "--out", "", "--json"], r"--out needs a folder name, got ''")


def test_events_after_the_end_are_reported_in_text_and_json(tmp_path, capsys):
    events = [make_event(5, "gains", {"P": 50.0}), make_event(500, "gains", {"P": 20.0}),
              make_event(900, "force", {"force": [1.0, 0.0, 0.0]})]
    obj = run_scenario(Scenario(controller="pd", dt=1e-3, duration=0.04, events=events)).to_json()
    late = [w for w in obj["warnings"] if "after the end" in w]
    assert late == [("2 events after the end of the run were not applied (the first: gains at step 500; the run "
                    "ended after 40 ticks)")]
    assert not any("after the end" in w for w in run_scenario(Scenario(controller="pd", dt=1e-3, duration=0.04,
                                                                       events=events[:1])).to_json()["warnings"])
    assert main(["run", "--controller", "pd", *T, "--out", str(tmp_path / "S")]) == 0
    session = json.loads((tmp_path / "S" / "session.json").read_text())
    session["scenario"]["events"] = [{"step": 100, "kind": "gains", "data": {"P": 20.0}}]
    (tmp_path / "late.json").write_text(json.dumps(session))
    capsys.readouterr()
    assert main(["run", "--session", str(tmp_path / "late.json")]) == 0
    assert ("warning: 1 event after the end of the run was not applied (the first: gains at step 100; the run ended "
            "after 70 ticks)") in capsys.readouterr().out


def test_run_session_with_another_controller_file_runs_that_file(tmp_path, capsys):
    a, b = write(tmp_path / "a" / "pd.py", ZERO), write(tmp_path / "b" / "pd.py", ONE)
    assert main(["run", "--controller", "pd", *T, "--out", str(tmp_path / "S_builtin")]) == 0
    assert main(["run", "--controller", a, *T, "--out", str(tmp_path / "S_a")]) == 0
    assert main(["run", "--controller", b, *T, "--out", str(tmp_path / "direct_b")]) == 0
    # a built-in's session with a file; a session embedding a/pd.py with another pd.py (no --allow-code:
    # the embedded source is replaced, never run)
    for session in ("S_builtin", "S_a"):
        out = tmp_path / f"{session}_with_b"
        assert main(["run", "--session", str(tmp_path / session), "--controller", b, "--out", str(out)]) == 0
        assert (out / "log.csv").read_bytes() == (tmp_path / "direct_b" / "log.csv").read_bytes()
        embedded = json.loads((out / "session.json").read_text())["scenario"]["user_code"]
        assert [c["source"] for c in embedded] == [ONE]
    capsys.readouterr()
    # the same file as recorded still replays the session bit for bit
    assert main(["run", "--session", str(tmp_path / "S_a"), "--controller", a, "--out", str(tmp_path / "again")]) == 0
    assert (tmp_path / "again" / "log.csv").read_bytes() == (tmp_path / "S_a" / "log.csv").read_bytes()


# -- item 4: refused before the first tick -------------------------------------------------------
def test_the_memory_rule_refuses_a_run_under_the_cap_that_does_not_fit_in_memory(monkeypatch, capsys):
    monkeypatch.setattr(budget_module, "available_memory_bytes", lambda: 10_000_000)  # 10 MB free
    monkeypatch.setattr(cli_compare, "available_memory_bytes", lambda: 10_000_000)
    # 100 s at 1 ms: 100 000 ticks × 554 B = 55.4 MB, under the 100 GB cap but not in 10 MB
    one_error(capsys, 2, ["run", "--controller", "pd", "--duration", "100", "--dt", "1e-3", "--max-log-gb", "100"],
              r"this run would need 55\.4 MB of memory \(its log, 554 B per tick, 100,000 ticks of 0\.001 s\), more "
              r"than the 10 MB available on this machine now \(under the 100 GB cap")
    # with --out its files count too: 64 MB and 4554 B per tick
    one_error(capsys, 2, ["run", "--controller", "pd", "--duration", "3", "--dt", "1e-3", "--out", "X"],
              r"would need 77\.7 MB of memory \(its log and files, 64 MB and 4554 B per tick")
    one_error(capsys, 2, ["compare", "--duration", "10", "--dt", "1e-3"], r"available on this machine now")
    with pytest.raises(MemoryBudgetError):
        Runner(Scenario(controller="pd", dt=1e-3, duration=100.0), max_log_bytes=10 ** 11)
    assert check_log_budget(1.0, 1e-3, 7, available=554_000) == 554_000  # exact at the limit
    with pytest.raises(MemoryBudgetError):
        check_log_budget(1.0, 1e-3, 7, available=553_999)


def test_available_memory_is_read_from_this_machine():
    free = budget_module.available_memory_bytes()
    assert free is not None and 10 ** 7 < free < 10 ** 14  # (bytes: more than 10 MB, less than 100 TB)


def test_export_memory_is_within_its_figures():
    def peak(hold_s: float) -> tuple[int, int]:
        result = run_scenario(Scenario(controller="pd", dt=1e-3, segment_time=1.0, hold_time=hold_s))
        tracemalloc.start()
        export_bundle(result)
        top = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return len(result.log), top

    peak(0.1)  # (plotly's first import is not the run's)
    (n1, p1), (n2, p2) = peak(1.0), peak(7.0)  # 3 000 and 9 000 ticks
    assert p1 <= EXPORT_FIXED_BYTES + n1 * EXPORT_BYTES_PER_TICK and p2 <= EXPORT_FIXED_BYTES + n2 * EXPORT_BYTES_PER_TICK
    assert 500 < (p2 - p1) / (n2 - n1) <= EXPORT_BYTES_PER_TICK  # (the per-tick part is real: ~1.5 kB)


@pytest.mark.parametrize("argv, pattern", [
    (["--max-log-gb", "1e308", "--duration", "1e300"], r"a run of 1e\+300 s at dt = 0\.001 s is longer than any run"),
    (["--duration", "1e308", "--dt", "1e-3"], (r"a run of 1e\+308 s at dt = 0\.001 s is longer than any run can count "
                                              r"\(more than 2\^63")),
    (["--dt", "1e-320"], r"at dt = 9\.99989e-321 s is longer than any run can count"),
    (["--segment-time", "1e300", "1e300", "--hold-time", "1e300", "--max-log-gb", "1e308"], r"longer than any run"),
])
def test_tick_counts_past_int64_are_refused_with_a_sentence(argv, pattern, capsys):
    one_error(capsys, 2, ["run", "--controller", "pd", *argv, "--json"], pattern)


def test_scenario_dt_1e_320_in_python_is_refused_before_the_first_tick():
    for scenario in (Scenario(dt=1e-320), Scenario(dt=1e-3, duration=1e300),
                     Scenario(dt=1e-3, duration=1.0, events=[make_event(1, "dt", {"dt": 1e-320})])):
        with pytest.raises(ScenarioError, match="longer than any run can count"):
            Runner(scenario)


def test_out_a_dangling_symlink_is_refused_before_simulating(tmp_path, capsys):
    (tmp_path / "link").symlink_to(tmp_path / "gone")
    for out in (tmp_path / "link", tmp_path / "link" / "sub"):
        one_error(capsys, 2, ["run", "--controller", "pd", *T, "--out", str(out)],
                  rf"{re.escape(str(tmp_path / 'link'))} is a symbolic link to .*gone, which does not exist")
    assert not (tmp_path / "gone").exists()


@pytest.mark.parametrize("make", [lambda t: t / ("x" * 300), lambda t: t / "/".join(["y" * 200] * 25),
                                  lambda t: t / "ok" / ("z" * 256)])
def test_out_names_longer_than_the_file_system_allows_are_refused(make, tmp_path, capsys):
    out = make(tmp_path)
    one_error(capsys, 2, ["run", "--controller", "pd", *T, "--out", str(out)],
              r"bytes long, more than the (255|4096) this (file )?system allows")
    assert os.listdir(tmp_path) == []


# -- item 5: the Python API as strict as the CLI -------------------------------------------------
def test_run_result_to_json_has_no_nan_or_inf(tmp_path):
    path = write(tmp_path / "none.py", "def controller(t, q, dq):\n    pass\n")  # stops at tick 0: no margin
    obj = Runner(user(path, dt=1e-3, duration=0.01, engine="python")).run().to_json()
    text = json.dumps(obj, allow_nan=False)  # raises on NaN / inf
    assert obj["metrics"]["stability_margin"] is None and "NaN" in obj["metrics"]["stability_margin_reason"]
    assert '"stopped_by": "user_code"' in text


def test_numpy_inputs_run_exactly_as_the_lists_they_hold():
    as_lists = Scenario(controller="pd", dt=1e-3, duration=0.05, q0=[0.1] * 7, gains={"P": [150.0] * 7, "D": 3},
                        goals=[[0.5, 0.2, 0.6]], events=[make_event(10, "gains", {"P": 120.0})])
    as_numpy = Scenario(controller="pd", dt=np.float64(1e-3), duration=0.05, q0=np.full(7, 0.1),
                        gains={"P": np.full(7, 150.0), "D": np.int64(3)}, goals=np.array([[0.5, 0.2, 0.6]]),
                        events=[make_event(np.int64(10), "gains", {"P": np.float32(120.0)})])
    assert log_csv(run_scenario(as_numpy).log) == log_csv(run_scenario(as_lists).log)


@pytest.mark.parametrize("field, value", [
    ("q0", [float("nan")] * 7), ("q0", [[0.0] * 7]), ("goals", [[700.0, 0.0, 0.0]]), ("goals", [0.5, 0.2, 0.6]),
    ("goals", [[0.5, 0.2]]), ("segment_time", [1.0, 2.0, 3.0]), ("armature", [-1.0] * 7)])
def test_numpy_inputs_are_refused_with_the_same_sentence_as_lists(field, value):
    def verdict(v):
        with pytest.raises((ScenarioError, ValueError)) as info:
            Runner(Scenario(controller="pd", dt=1e-3, duration=0.01, **{field: v}))
        return str(info.value)

    assert verdict(np.array(value)) == verdict(value)


def test_numpy_event_steps_are_checked_as_integers():
    assert make_event(np.int64(7), "gains", {"P": 1.0}).step == 7
    with pytest.raises(ScenarioError, match="step"):
        make_event(np.int64(-1), "gains", {"P": 1.0})
    with pytest.raises(ScenarioError, match="step"):
        make_event(np.float64(7.5), "gains", {"P": 1.0})


# -- item 6: messages that name the real problem -------------------------------------------------
def test_segment_times_counted_against_goals(capsys):
    one_error(capsys, 2, ["run", "--controller", "pd", "--segment-time", "5", "5", "5"],
              r"segment time has 3 values for 2 goals: give one for all, or one per goal")
    with pytest.raises(ScenarioError, match="segment time has 2 values for 1 goal:"):
        Runner(Scenario(goals=[[0.5, 0.2, 0.6]], segment_time=[1.0, 2.0]))


@pytest.mark.parametrize("make, pattern", [
    (lambda p: np.save(p, np.array([{"x": 1}, 2], dtype=object), allow_pickle=True),
     r"holds Python objects \(an object array, stored pickled\), not numbers"),
    (lambda p: p.write_bytes(__import__("pickle").dumps([[0.5, 0.1, 0.6]])),
     r"is not a NumPy \.npy file \(it is a Python pickle: a \.npy starts with the bytes \\x93NUMPY\)"),
    (lambda p: p.write_text("0.5,0.1,0.6\n"), r"is not a NumPy \.npy file \(it is text.*name a text file of x,y,z rows \.csv"),
    (lambda p: p.write_bytes(b""), r"is not a NumPy \.npy file \(it is an empty file"),
])
def test_npy_files_that_are_not_numeric_arrays_say_what_they_are(make, pattern, tmp_path, capsys):
    path = tmp_path / "t.npy"
    make(path)
    one_error(capsys, 2, ["ik", "--targets", str(path), "--json"], pattern)


@pytest.mark.parametrize("body, what", [("    pass\n", r"returned None \(no return statement, or a bare return\?\)"),
                                        ("    return\n", r"returned None"),
                                        ("    return 'zero'\n", r"returned a str \('zero'\)"),
                                        ("    return {'tau': 0}\n", r"returned a dict")])
@pytest.mark.parametrize("engine", ["python", "native"])
def test_a_controller_returning_none_or_text_is_told_to_return_torques(body, what, engine, tmp_path):
    from kuka_core import native

    if engine == "native" and not native.available():
        pytest.skip("native engine not built")
    path = write(tmp_path / "law.py", "def controller(t, q, dq):\n" + body)
    obj = Runner(user(path, dt=1e-3, duration=0.01, engine=engine)).run().to_json()
    assert obj["stopped_by"] == "user_code"
    assert re.match(rf"law\.py:\d+ controller {what}.*; return 7 torques \(a list or an array", obj["diverged_reason"])


@pytest.mark.parametrize("value", ["my.txt", "dir/law", "law.pyc", "my.txt:fn"])
def test_a_controller_path_without_py_is_told_to_end_in_py(value, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("my.txt").write_text(ZERO)
    for command in (["run", "--controller", value], ["compare", "--controller", value]):
        one_error(capsys, 2, [*command, *T], rf"--controller {re.escape(value)}: a controller file must end in \.py")


def test_a_file_named_like_a_builtin_does_not_shadow_it(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    Path("pd").write_text("not a controller")
    assert main(["run", "--controller", "pd", *T, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["label"] == "pd"


def test_ik_and_run_goal_share_the_10_m_rule(capsys):
    for argv in (["ik", "700", "0", "0"], ["run", "--controller", "pd", "--goal", "700", "0", "0"]):
        one_error(capsys, 2, argv, r"700 m is not a position to send an arm to \(each of x y z must be finite, "
                                   r"within ±10 m")
    with pytest.raises(ScenarioError, match="more than 10 m from the base"):
        Runner(Scenario(goals=[[700.0, 0.0, 0.0]]))


@pytest.mark.slow
def test_the_cli_entry_point_refuses_the_issue_examples_in_a_fresh_process(tmp_path):
    """`kuka-lab` as a user runs it (a new process: nothing patched)."""
    for argv in (["run", "--controller", "pd", "--max-log-gb", "1e308", "--duration", "1e300"],
                 ["run", "--controller", "pd", "--segment-time", "5", "5", "5"]):
        proc = subprocess.run([sys.executable, "-m", "kuka_core.cli", *argv], capture_output=True, text=True,
                              timeout=120, check=False)
        assert proc.returncode == 2 and proc.stdout == "" and len(proc.stderr.splitlines()) == 1, proc.stderr
