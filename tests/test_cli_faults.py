"""Bad input and faults at the CLI (issue 10): the issue's examples as a table — exit code, ONE
stderr line, stdout — plus output failures, Ctrl-C, a failed --out after the run, progress."""

from __future__ import annotations

import io
import json
import os
import re
import signal
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from kuka_core import Runner, Scenario, cli
from kuka_core.budget import DEFAULT_MAX_LOG_BYTES, format_bytes
from kuka_core.cli import _task, main
from kuka_core.cli import compare as cli_compare
from kuka_core.cli import run as cli_run
from kuka_core.cli.compare import COMPARE_RUNS
from kuka_core.export import log_csv, run_files
from kuka_core.session import scenario_label

REPO = Path(__file__).resolve().parents[1]
HOME = ["0"] * 7
SHORT = ["--segment-time", "0.2", "--hold-time", "0.1", "--dt", "0.001"]


def strict_loads(text: str):
    def refuse(name: str):
        raise AssertionError(f"stdout is not strict JSON: it contains {name}")

    return json.loads(text, parse_constant=refuse)


def write(tmp: Path, name: str, text: str) -> str:
    path = tmp / name
    path.write_text(text)
    return str(path)


def obstacle(tmp: Path, *parts: str) -> str:
    """An --out folder D where D/<parts> is a directory (a file must go there)."""
    (tmp / "D" / Path(*parts)).mkdir(parents=True)
    return str(tmp / "D")


EMPTY = "empty"


def ik_far_10(obj) -> None:  # 10 m is out of reach (~1.3 m) but a position: a result, not a refusal
    assert obj["success"] is False and obj["target"] == [10.0, 0.0, 0.0] and 8.5 < obj["error"] < 9.5


def one_result(objs) -> None:
    assert isinstance(objs, list) and len(objs) == 1 and objs[0]["success"] is True


def fk_json(obj) -> None:
    assert set(obj) == {"position", "rotation"} and all(np.isfinite(obj["position"]))


# name: (argv from tmp_path, exit code, pattern of the one stderr line or None for none, stdout check)
CASES: dict[str, tuple[Callable[[Path], list[str]], int, str | None, object]] = {
    "targets-typo-in-first-row": (
        lambda t: ["ik", "--targets", write(t, "t.csv", "0.7,0.2,O.7\n0.3,0.5,0.9\n"), "--json"],
        2, r"t\.csv line 1: 'O\.7' is not a number", EMPTY),
    "targets-trailing-comma": (
        lambda t: ["ik", "--targets", write(t, "t.csv", "0.7,0.2,0.7,\n"), "--json"],
        2, r"t\.csv line 1 ends with a trailing ','", EMPTY),
    "targets-empty-value": (
        lambda t: ["ik", "--targets", write(t, "t.csv", "0.7,0.2,0.7\n0.3,,0.9\n"), "--json"],
        2, r"t\.csv line 2: value 2 is empty", EMPTY),
    "targets-wrong-column-count": (
        lambda t: ["ik", "--targets", write(t, "t.csv", "x,y,z\n\n0.7,0.2\n"), "--json"],
        2, r"t\.csv line 3 has 2 values \('0\.7,0\.2'\), expected 3", EMPTY),
    "targets-non-finite": (
        lambda t: ["ik", "--targets", write(t, "t.csv", "0.7,0.2,0.7\n-inf,0.5,0.9\n"), "--json"],
        2, r"t\.csv line 2: '-inf' is not a finite number", EMPTY),
    "targets-only-blank-lines": (
        lambda t: ["ik", "--targets", write(t, "t.csv", "\n\n\n"), "--json"],
        2, r"t\.csv has no targets", EMPTY),
    "targets-exact-header-accepted": (
        lambda t: ["ik", "--targets", write(t, "t.csv", "x,y,z\n0.7,0.2,0.7\n"), "--json"], 0, None, one_result),
    # ik and run --goal share one rule (targets.far_coordinate): beyond ±10 m is a unit typo (issue 16, item 6)
    "targets-far-value-is-refused-as-run-goal-is": (
        lambda t: ["ik", "--targets", write(t, "t.csv", "0.5,0.1,0.6\n1e300,0,0\n"), "--json"], 2,
        r"t\.csv line 2: 1e\+300 m is not a position to send an arm to \(each of x y z must be finite, within ±10 m; targets",
        EMPTY),
    "ik-700-m-is-refused-as-run-goal-is": (
        lambda t: ["ik", "700", "0", "0", "--json"], 2,
        r"target X Y Z: 700 m is not a position to send an arm to \(each of x y z must be finite, within ±10 m", EMPTY),
    "ik-just-inside-10-m-is-a-result": (lambda t: ["ik", "10", "0", "0", "--json"], 0, None, ik_far_10),
    "ik-posture-outside-limits": (
        lambda t: ["ik", "0.7", "0.2", "0.7", "--posture", "4", "0", "0", "0", "0", "0", "0"],
        2, r"--posture: joint 1 value 4 rad is outside its limits \[-2\.967, 2\.967\] rad", EMPTY),
    "ik-q-init-huge": (
        lambda t: ["ik", "0.7", "0.2", "0.7", "--q-init", "1e308", *HOME[1:], "--json"],
        2, r"--q-init: joint 1 value 1e\+308 rad is outside its limits", EMPTY),
    "ik-step-huge": (lambda t: ["ik", "0.5", "0", "0.5", "--step", "1e308", "--json"], 2,
                     r"--step must be in \(0, 2\], got 1e\+308", EMPTY),
    "fk-minus-inf-is-a-value-then-refused": (
        lambda t: ["fk", "0", "0", "0", "-inf", "0", "0", "0"], 2, r"joint angles: '-inf' is not a finite number", EMPTY),
    "fk-minus-nan": (lambda t: ["fk", "-NaN", *HOME[1:], "--json"], 2, r"'-NaN' is not a finite number", EMPTY),
    "fk-negative-values": (lambda t: ["fk", "-0.5", "-1e-3", "-.25", *HOME[3:], "--json"], 0, None, fk_json),
    "run-dt-1e-9": (
        lambda t: ["run", "--controller", "pd", "--dt", "1e-9", "--json"],
        2, (r"would need 6\.65 TB \(12,000,000,000 ticks of 1e-09 s over 12 s, 554 B each\), over the 2 GB cap "
            r"\(--max-log-gb\); use a larger --dt"), EMPTY),
    "run-segment-time-1e6": (
        lambda t: ["run", "--controller", "pd", "--segment-time", "1e6"],
        2, r"would need 1\.11 TB .* use a shorter --segment-time", EMPTY),
    "run-segment-time-1e4": (
        lambda t: ["run", "--controller", "pd", "--segment-time", "1e4", "--json"],
        2, r"would need 11\.1 GB .*over the 2 GB cap", EMPTY),
    "run-small-cap": (
        lambda t: ["run", "--controller", "pd", *SHORT, "--max-log-gb", "1e-4"],
        2, r"would need 277 kB .*over the 100 kB cap", EMPTY),
    "run-cap-not-positive": (
        lambda t: ["run", "--controller", "pd", "--max-log-gb", "-inf"],
        2, r"--max-log-gb must be a positive number of gigabytes, got -inf", EMPTY),
    "run-dt-minus-inf": (lambda t: ["run", "--controller", "pd", "--dt", "-inf"], 2, r"dt", EMPTY),
    "run-goal-minus-inf": (
        lambda t: ["run", "--controller", "pd", "--goal", "-inf", "0", "0"], 2, r"--goal 1: -inf m is not a position",
        EMPTY),
    "run-goal-1e200": (
        lambda t: ["run", "--controller", "pd", "--goal", "0.5", "0", "0.5", "--goal", "1e200", "0", "0", "--json"],
        2, r"--goal 2: 1e\+200 m is not a position to send an arm to \(each of x y z must be finite, within ±10 m; goals are in metres\)",
        EMPTY),
    "run-segment-time-1e-70": (
        lambda t: ["run", "--controller", "pd", "--segment-time", "1e-70", "--json"],
        2, r"--segment-time 1e-70 s is too short to plan \(at least 1e-06 s", EMPTY),
    "run-shorter-than-one-tick": (
        lambda t: ["run", "--controller", "pd", "--duration", "1e-12", "--dt", "0.001", "--json"],
        2, r"the run lasts 1e-12 s, less than one control period \(dt = 0.001 s\): nothing would be simulated", EMPTY),
    "run-substeps-huge": (
        lambda t: ["run", "--controller", "pd", "--substeps", str(10 ** 20)],
        2, r"--substeps must be 1…10000 physics steps per control tick", EMPTY),
    "run-gains-nested-10000-deep": (
        lambda t: ["run", "--controller", "pd", "--gains", "[" * 10000 + "]" * 10000],
        2, r"--gains is nested too deeply", EMPTY),
    "compare-shares-the-cap": (
        lambda t: ["compare", "--segment-time", "1000", "--json"],
        2, (rf"over the {format_bytes(DEFAULT_MAX_LOG_BYTES // len(COMPARE_RUNS))} cap \(--max-log-gb, shared by "
            rf"compare's {len(COMPARE_RUNS)} runs\)"), EMPTY),
    "run-out-log-csv-is-a-directory": (
        lambda t: ["run", "--controller", "pd", *SHORT, "--out", obstacle(t, "log.csv"), "--json"],
        2, r"cannot write .*D/log\.csv: a directory is in the way", EMPTY),
    "compare-out-obstacle": (
        lambda t: ["compare", *SHORT, "--out", obstacle(t, "osc", "report.html"), "--json"],
        2, r"cannot write .*D/osc/report\.html: a directory is in the way", EMPTY),
    "serve-host-256": (
        lambda t: ["serve", "--host", "256.1.1.1"], 2, r"--host '256\.1\.1\.1' is not a valid IPv4 address", EMPTY),
    "serve-host-not-on-this-machine": (
        lambda t: ["serve", "--host", "192.0.2.1"], 2, r"--host '192\.0\.2\.1' is not an address of this machine", EMPTY),
    "serve-host-not-a-name": (
        lambda t: ["serve", "--host", "bad host!"], 2, r"neither an IP address nor a host name", EMPTY),
}


@pytest.mark.parametrize("case", list(CASES))
def test_issue_cases(case, tmp_path, capsys):
    argv, code, pattern, stdout = CASES[case]
    args = argv(tmp_path)
    got = main(args)
    out, err = capsys.readouterr()
    assert got == code, err
    assert "Traceback" not in err
    if pattern is None:
        assert err == "", err
    else:
        lines = err.splitlines()
        assert len(lines) == 1, err
        assert lines[0].startswith("kuka-lab: error: ") and re.search(pattern, lines[0]), lines[0]
        assert "port" not in lines[0] or not case.startswith("serve-host")
    if stdout == EMPTY:
        assert out == ""
    else:
        stdout(strict_loads(out))
    if "--out" in args:  # refused before simulating: nothing was created next to the obstacle
        assert len(list(Path(args[args.index("--out") + 1]).iterdir())) == 1


def session_with(tmp: Path, **scenario) -> str:
    """A valid session file (from a real run) with some scenario fields replaced."""
    assert main(["run", "--controller", "pd", *SHORT, "--out", str(tmp / "S")]) == 0
    session = json.loads((tmp / "S" / "session.json").read_text())
    session["scenario"].update(scenario)
    return write(tmp, "s.json", json.dumps(session))


def test_session_event_with_per_joint_gains_of_the_wrong_length_is_refused_before_simulating(tmp_path, capsys):
    # The Runner's second pass (with the robot) applies every gains event to a spare
    # controller first: the refusal comes before the first tick, not at step 10.
    path = session_with(tmp_path, events=[{"step": 10, "kind": "gains", "data": {"P": [1, 2]}}])
    capsys.readouterr()
    assert main(["run", "--session", path, "--json"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err == "kuka-lab: error: event at step 10 (gains): gain P needs 1 or 7 values, got 2\n"


def test_session_nested_10000_deep_is_one_line(tmp_path, capsys):
    path = write(tmp_path, "deep.json", "[" * 10000 + "]" * 10000)
    assert main(["run", "--session", path, "--json"]) == 2
    assert capsys.readouterr().err == f"kuka-lab: error: session file {path} is nested too deeply to be a session\n"


# -- stdout that cannot be written ----------------------------------------------------------------
def test_full_disk_on_stdout_is_one_line_and_exit_1():
    with open("/dev/full", "w") as full:
        proc = subprocess.run([sys.executable, "-m", "kuka_core.cli", "fk", *HOME, "--json"], stdout=full,
                              stderr=subprocess.PIPE, text=True, cwd=REPO, timeout=120, check=False)
    assert proc.returncode == 1
    assert proc.stderr == "kuka-lab: error: could not write output: No space left on device\n"


class BrokenStdout(io.StringIO):
    def write(self, text: str) -> int:
        raise BrokenPipeError(32, "Broken pipe")


def test_closed_pipe_in_process_is_one_line(monkeypatch, capsys):
    monkeypatch.setattr(sys, "stdout", BrokenStdout())
    assert main(["fk", *HOME, "--json"]) == 1
    assert capsys.readouterr().err == "kuka-lab: error: could not write output: Broken pipe\n"


# -- Ctrl-C ---------------------------------------------------------------------------------------
def interrupt_after(monkeypatch, calls: int) -> None:
    """Make Runner.advance raise KeyboardInterrupt on its `calls`-th call (as SIGINT would).

    Only in the main thread, where the CLI runs (a dashboard of the e2e tests may be running
    its own sim thread in this process)."""
    real = Runner.advance
    count = {"n": 0}

    def advance(self, max_ticks):
        if threading.current_thread() is not threading.main_thread():
            return real(self, max_ticks)
        count["n"] += 1
        if count["n"] == calls:
            raise KeyboardInterrupt
        return real(self, max_ticks)

    monkeypatch.setattr(Runner, "advance", advance)


def test_ctrl_c_during_run_keeps_the_partial_log_with_out(monkeypatch, tmp_path, capsys):
    argv = ["run", "--controller", "pd", "--segment-time", "1", "--hold-time", "0.5", "--dt", "0.001"]
    full = tmp_path / "full"
    assert main([*argv, "--out", str(full)]) == 0
    interrupt_after(monkeypatch, 3)  # two chunks of 0.5 s done
    capsys.readouterr()
    assert main([*argv, "--out", str(tmp_path / "P"), "--json"]) == 130
    out, err = capsys.readouterr()
    assert out == ""
    assert err.splitlines() == [  # what it is doing, at once; then what was kept
        f"kuka-lab: stopped at t = 1.000 s of 2.5 s; writing the 1,000 rows done so far to {tmp_path / 'P'}…",
        (f"kuka-lab: interrupted: stopped at t = 1.000 s of 2.5 s; the partial log (1000 ticks) "
         f"was written to {tmp_path / 'P'} (session.json, log.csv, log.npz, run.json, report.html; its "
         "session.json re-runs the whole run)")]
    partial = (tmp_path / "P" / "log.csv").read_bytes().splitlines()
    assert len(partial) == 1 + 1000
    assert partial == (full / "log.csv").read_bytes().splitlines()[:1001]  # the same ticks, bit for bit


def test_ctrl_c_during_run_without_out_says_nothing_was_written(monkeypatch, capsys):
    interrupt_after(monkeypatch, 1)  # the first chunk (0.5 s is one chunk)
    assert main(["run", "--controller", "pd", *SHORT, "--json"]) == 130
    out, err = capsys.readouterr()
    assert out == "" and len(err.splitlines()) == 1
    assert "stopped at t = 0.000 s of 0.5 s; nothing was written (with --out DIR the partial log is kept)" in err


def test_ctrl_c_during_compare_names_the_run_and_keeps_the_finished_ones(monkeypatch, tmp_path, capsys):
    interrupt_after(monkeypatch, 3)  # pd and rrc done (one 0.5 s chunk each), impedance interrupted
    assert main(["compare", *SHORT, "--out", str(tmp_path / "C"), "--json"]) == 130
    out, err = capsys.readouterr()
    assert [row["label"] for row in json.loads(out)] == ["pd", "rrc"]
    assert sorted(os.listdir(tmp_path / "C")) == ["compare.html", "pd", "rrc"]
    assert err == (f"kuka-lab: interrupted: stopped during run 3 of {len(COMPARE_RUNS)} (impedance); runs 1–2 of {len(COMPARE_RUNS)} are kept and "
                   f"written to {tmp_path / 'C'}\n")


def test_ctrl_c_during_ik_targets_counts_what_was_done(monkeypatch, tmp_path, capsys):
    from kuka_core import ik

    real, count = ik.solve_ik, {"n": 0}

    def solve(*args, **kwargs):
        count["n"] += 1
        if count["n"] == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(ik, "solve_ik", solve)
    path = write(tmp_path, "t.csv", "0.7,0.2,0.7\n0.3,0.5,0.9\n0.5,0.1,0.6\n0.4,0.4,0.4\n")
    assert main(["ik", "--targets", path, "--json"]) == 130
    out, err = capsys.readouterr()
    assert out == "" and err == "kuka-lab: interrupted: stopped after 2 of 4 targets; nothing was printed\n"


def test_ctrl_c_while_writing_out_changes_nothing(monkeypatch, tmp_path, capsys):
    import kuka_core.files as export  # (the atomic writer)

    out = tmp_path / "D"
    out.mkdir()
    (out / "log.csv").write_text("old log")
    real, count = export.os.replace, {"n": 0}

    def replace(src, dst):
        count["n"] += 1
        if count["n"] == 3:  # session.json and log.csv replaced, then Ctrl-C
            raise KeyboardInterrupt
        return real(src, dst)

    monkeypatch.setattr(export.os, "replace", replace)
    assert main(["run", "--controller", "pd", *SHORT, "--out", str(out)]) == 130
    printed, err = capsys.readouterr()
    assert printed.startswith("pd on iiwa14 · dt 1 ms")  # the metrics are printed all the same
    assert err == (f"kuka-lab: interrupted: while writing {out}, after the run had finished: nothing was written "
                   "there; the metrics were printed\n")
    assert os.listdir(out) == ["log.csv"] and (out / "log.csv").read_text() == "old log"


@pytest.mark.slow
def test_real_sigint_exits_130_with_one_line(tmp_path):
    """A real SIGINT to a real process (the in-process tests above simulate it)."""
    proc = subprocess.Popen([sys.executable, "-m", "kuka_core.cli", "run", "--controller", "pd", "--engine", "python",
                             "--segment-time", "60", "--dt", "0.001", "--progress", "--out", str(tmp_path / "P")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, cwd=REPO)
    seen = b""
    while seen.count(b"s simulated") < 2:  # the progress bar has moved: the simulation is running
        chunk = proc.stderr.read1(4096)
        assert chunk, "the run ended before it could be interrupted"
        seen += chunk
    proc.send_signal(signal.SIGINT)
    out, rest = proc.communicate(timeout=120)
    text = (seen + rest).decode().replace("\r", "\n")
    lines = [ln[ln.index("kuka-lab:"):] for ln in text.splitlines() if "kuka-lab:" in ln]
    assert proc.returncode == 130 and out == b""
    assert lines[0].startswith("kuka-lab: Ctrl-C: stopping at the next tick… then writing the rows done so far")
    assert lines[-1].startswith("kuka-lab: interrupted: stopped at t = "), (seen + rest)[-2000:]
    assert len(lines) == 3 and "writing the" in lines[1]  # the press, the write, what was kept
    assert "partial log" in lines[-1] and sorted(os.listdir(tmp_path / "P")) == sorted(run_files(replay=False))


# -- --out that fails after the run ---------------------------------------------------------------
def block_out_after_precheck(monkeypatch, make_obstacle: Callable[[], None]) -> None:
    """Let the pre-check pass, then put an obstacle in --out while the simulation runs."""
    real = _task._simulate

    def simulate(*args, **kwargs):
        result = real(*args, **kwargs)
        make_obstacle()
        return result

    monkeypatch.setattr(cli_run, "_simulate", simulate)
    monkeypatch.setattr(cli_compare, "_simulate", simulate)


def test_failed_out_after_run_still_prints_the_json(monkeypatch, tmp_path, capsys):
    out = tmp_path / "D"
    block_out_after_precheck(monkeypatch, lambda: (out / "log.csv").mkdir(parents=True))
    assert main(["run", "--controller", "pd", *SHORT, "--out", str(out), "--json"]) == 1
    stdout, err = capsys.readouterr()
    obj = strict_loads(stdout)
    assert obj["metrics"]["rms_error_m"] > 0 and "files" not in obj
    assert obj["export_error"] == f"cannot write {out / 'log.csv'}: a directory is in the way"
    assert err == f"kuka-lab: error: {obj['export_error']} (the results above were printed)\n"
    assert os.listdir(out) == ["log.csv"]


def test_failed_out_after_run_still_prints_the_metrics_as_text(monkeypatch, tmp_path, capsys):
    out = tmp_path / "D"
    block_out_after_precheck(monkeypatch, lambda: (out / "report.html").mkdir(parents=True))
    assert main(["run", "--controller", "pd", *SHORT, "--out", str(out)]) == 1
    stdout, err = capsys.readouterr()
    assert stdout.startswith("pd on iiwa14") and "error at goal 2" in stdout and "wrote" not in stdout
    assert len(err.splitlines()) == 1 and str(out / "report.html") in err


def test_diverged_run_with_failed_out_exits_3_and_says_both(monkeypatch, tmp_path, capsys):
    out = tmp_path / "D"
    block_out_after_precheck(monkeypatch, lambda: (out / "log.npz").mkdir(parents=True))
    assert main(["run", "--controller", "pd", "--gains", '{"D": 50}', *SHORT, "--no-rotor-inertia", "--out", str(out),
                 "--json"]) == 3  # links only: D = 50 on the 0.001 kg·m² wrist is unstable at 1 ms
    obj = strict_loads(capsys.readouterr().out)
    assert obj["diverged"] is True and "log.npz" in obj["export_error"]


def test_full_disk_while_writing_names_the_file_not_the_staging_folder(monkeypatch, tmp_path, capsys):
    import errno

    import kuka_core.files as export  # (the atomic writer)

    real = export.os.replace

    def replace(src, dst):
        if str(dst).endswith("log.npz"):
            raise OSError(errno.ENOSPC, "No space left on device", str(src), None, str(dst))
        return real(src, dst)

    monkeypatch.setattr(export.os, "replace", replace)
    out = tmp_path / "D"
    assert main(["run", "--controller", "pd", *SHORT, "--out", str(out), "--json"]) == 1
    obj = strict_loads(capsys.readouterr().out)
    assert obj["export_error"] == (f"cannot write to {out}: No space left on device ({out / 'log.npz'}); "
                                   "nothing was changed")
    assert not out.exists()  # created by this call, removed by its roll-back


def test_failed_out_after_compare_still_prints_every_row(monkeypatch, tmp_path, capsys):
    out = tmp_path / "C"
    block_out_after_precheck(monkeypatch, lambda: (out / "compare.html").mkdir(parents=True, exist_ok=True))
    assert main(["compare", *SHORT, "--out", str(out), "--json"]) == 1
    stdout, err = capsys.readouterr()
    rows = strict_loads(stdout)
    assert [r["label"] for r in rows] == [scenario_label(Scenario(controller=n, gains=g)) for n, g in COMPARE_RUNS]
    assert all("compare.html: a directory is in the way" in r["export_error"] for r in rows)
    assert len(err.splitlines()) == 1 and os.listdir(out) == ["compare.html"]


# -- progress -------------------------------------------------------------------------------------
def test_progress_goes_to_stderr_and_json_stays_clean(capsys):
    assert main(["run", "--controller", "pd", *SHORT, "--json", "--progress"]) == 0
    out, err = capsys.readouterr()
    assert strict_loads(out)["controller"] == "pd"
    assert "s simulated" in err and "run:" in err


def test_no_progress_when_stderr_is_not_a_terminal(capsys):
    assert main(["run", "--controller", "pd", *SHORT, "--json"]) == 0
    assert capsys.readouterr().err == ""


def test_ik_targets_progress_counts_targets(tmp_path, capsys):
    path = write(tmp_path, "t.csv", "0.7,0.2,0.7\n0.3,0.5,0.9\n")
    assert main(["ik", "--targets", path, "--json", "--progress"]) == 0
    out, err = capsys.readouterr()
    assert len(strict_loads(out)) == 2 and "2/2" in err


@pytest.mark.parametrize("engine", ["native", "python"])
def test_the_cli_loop_in_chunks_gives_the_same_log_as_runner_run(engine):
    from kuka_core import native

    if engine == "native" and not native.available():
        pytest.skip("native engine not built")
    scenario = Scenario(controller="impedance", segment_time=0.4, hold_time=0.3, dt=1e-3, engine=engine)
    chunked = _task._simulate(scenario, 10 ** 9, False)
    assert chunked.runner.engine == engine
    assert log_csv(chunked.log) == log_csv(Runner(scenario).run().log)


# -- warnings, internal errors, help --------------------------------------------------------------
def test_numpy_warnings_become_one_line(capsys):
    import argparse

    def noisy(args):
        np.float64(1e308) * 10  # overflow
        np.float64(0.0) / 0.0  # invalid
        return 0

    assert cli._dispatch(argparse.Namespace(command="fk", func=noisy)) == 0
    err = capsys.readouterr().err
    assert err == "kuka-lab: warning: numerical: overflow encountered in scalar multiply (and 1 more warning)\n"


def test_an_internal_error_is_one_line_and_exit_1(monkeypatch, capsys):
    def broken(args):
        raise RuntimeError("boom\nsecond line")

    monkeypatch.setattr(cli, "_dispatch", broken)
    monkeypatch.delenv("KUKA_LAB_DEBUG", raising=False)
    assert main(["fk", *HOME]) == 1
    err = capsys.readouterr().err
    assert err.startswith("kuka-lab: internal error: RuntimeError: boom second line") and err.count("\n") == 1
    monkeypatch.setenv("KUKA_LAB_DEBUG", "1")
    with pytest.raises(RuntimeError):
        main(["fk", *HOME])


@pytest.mark.parametrize("command", [[], ["fk"], ["ik"], ["run"], ["compare"], ["serve"]])
def test_every_help_lists_the_exit_codes(command, capsys):
    with pytest.raises(SystemExit):
        main([*command, "--help"])
    out = capsys.readouterr().out
    assert "exit codes:" in out and "2  refused before simulating" in out and "130  interrupted" in out


def test_solve_ik_far_target_gives_finite_numbers_without_warnings(iiwa):
    import warnings

    from kuka_core.ik import solve_ik

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # an overflow warning would fail here
        far = solve_ik(iiwa, np.array([1e200, 0.0, 0.0]))
        near = solve_ik(iiwa, np.array([-1.7e308, 1.0, 0.0]))
    assert far.success is False and far.error == 1e200 and np.all(np.isfinite(far.q))
    assert near.error == pytest.approx(1.7e308) and np.all(np.isfinite(near.closest))
