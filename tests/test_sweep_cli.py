"""`kuka-lab sweep`: the process pool, output and exit codes, a row's session through `run
--session`, Ctrl-C and SIGKILL mid-sweep (nothing finished lost, the same command resumes),
and every refusal in one line with nothing written."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from kuka_core.cli import main
from kuka_core.sweep.folder import JOURNAL, read_journal

SHORT = ["--robot", "iiwa14-course", "--dt", "0.001", "--segment-time", "0.3", "--hold-time", "0.2"]
# Long enough (12 s simulated each) that a signal falls inside the sweep, not after it.
LONG = ["--robot", "iiwa14-course", "--dt", "0.001", "--hold-time", "2"]


def run(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def assert_refused(code: int, err: str, words: str) -> None:
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kuka-lab: error: ") and "Traceback" not in err, err
    assert words in lines[0], lines[0]


def test_a_sweep_on_two_workers_writes_the_folder_and_a_json_summary(tmp_path, capsys):
    out = tmp_path / "pd"
    code, stdout, _err = run(capsys, "sweep", *SHORT, "--grid", "P=50,100,200", "--grid", "D=1:3:2",
                             "--workers", "2", "--out", str(out), "--json")
    assert code == 0
    obj = json.loads(stdout)
    assert obj["runs"] == obj["ran"] == obj["recorded"] == 6 and obj["skipped"] == 0 and obj["diverged"] == 0
    assert obj["study"] == "3 P × 2 D = 6 runs"
    assert sorted(Path(f).name for f in obj["files"]) == ["report.html", "results.csv", "results.parquet"]
    assert obj["best"][0]["max_goal_error_m"] == min(r["max_goal_error_m"] for r in obj["best"])
    table = pq.read_table(out / "results.parquet")
    assert table.num_rows == 6
    pids = set(table.column("worker_pid").to_pylist())
    assert 1 <= len(pids) <= 2 and os.getpid() not in pids  # two processes, each reused run after run


def test_the_same_command_again_skips_every_run(tmp_path, capsys):
    args = ["sweep", *SHORT, "--grid", "P=50,100", "--workers", "0", "--out", str(tmp_path / "d"), "--json"]
    assert run(capsys, *args)[0] == 0
    code, stdout, _ = run(capsys, *args)
    assert code == 0 and json.loads(stdout)["ran"] == 0 and json.loads(stdout)["skipped"] == 2


def test_a_row_re_runs_through_run_session_with_the_same_metrics(tmp_path, capsys):
    out = tmp_path / "d"
    assert run(capsys, "sweep", *SHORT, "--grid", "D[6]=0.5,3", "--workers", "0", "--out", str(out))[0] == 0
    row = pq.read_table(out / "results.parquet").to_pylist()[1]
    assert row["D[6]"] == 3.0
    code, stdout, _ = run(capsys, "run", "--session", str(out / "runs" / row["run_id"] / "session.json"), "--json")
    assert code == 0
    metrics = json.loads(stdout)["metrics"]
    assert metrics["rms_error_m"] == row["rms_error_m"] and metrics["effort"] == row["effort"]
    assert metrics["max_stability_margin"] == row["max_stability_margin"]


def test_pool_workers_may_start_processes_of_their_own(tmp_path, capsys):
    """A user's controller that starts a child process when it loads (as probe isolation
    would): in a daemonic pool worker multiprocessing refuses it and the run fails."""
    law = tmp_path / "spawning_pd.py"
    law.write_text("import multiprocessing, os\n"
                   "child = multiprocessing.get_context('fork').Process(target=os.getpid)\n"
                   "child.start(); child.join()\n"
                   "assert child.exitcode == 0\n"
                   "GAINS = {'P': 100.0, 'D': 2.0}\n"
                   "def controller(t, q, dq, ref, gains):\n"
                   "    return gains['P'] * (ref.q - q) + gains['D'] * (ref.dq - dq)\n")
    out = tmp_path / "d"
    code, _stdout, err = run(capsys, "sweep", *SHORT, "--controller", str(law), "--grid", "P=50,100",
                            "--workers", "2", "--out", str(out), "--json")
    assert code == 0, err
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert [r["error"] for r in rows] == [None, None]  # (a daemonic worker: "…not allowed to have children")
    assert [r["diverged"] for r in rows] == [False, False] and all(r["rms_error_m"] > 0 for r in rows)


@pytest.mark.parametrize(("args", "words"), [
    (["--grid", "Q=1,2"], "unknown gain 'Q' (pd has P, D)"),
    (["--grid", "P="], "the grid is empty"),
    (["--grid", "P=1:100:1000", "--grid", "D=1:10:10000"], "1,000 P × 10,000 D = 10,000,000 runs"),
    (["--grid", "P=1,2", "--backend", "ray", "--address", "127.0.0.1:9"], "does not answer"),
    (["--grid", "P=1,2"], "sweep needs --out DIR"),
    (["--grid", "P=50,100", "--samples", "5", "--seed", "-1"], "the seed must be a whole number ≥ 0, got -1"),
])
def test_bad_input_is_one_sentence_and_writes_nothing(tmp_path, capsys, args, words):
    out = tmp_path / "d"
    code, stdout, err = run(capsys, "sweep", *SHORT, *args, *(["--out", str(out)] if "needs --out" not in words else []))
    assert_refused(code, err, words)
    assert stdout == "" and not out.exists()


def test_a_study_above_the_limit_runs_with_yes_only(tmp_path, capsys):
    code, _, err = run(capsys, "sweep", *SHORT, "--grid", "P=1:100:100001", "--out", str(tmp_path / "d"))
    assert_refused(code, err, "more than 100,000; pass --yes")


def test_an_unwritable_folder_is_refused(tmp_path, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):  # root ignores the mode bits
            (tmp_path / "blocker").write_text("")
            target = tmp_path / "blocker" / "d"
            words = "is a file, not a directory"
        else:
            target, words = locked / "d", "no write permission"
        code, _, err = run(capsys, "sweep", *SHORT, "--grid", "P=1,2", "--out", str(target))
        assert_refused(code, err, words)
    finally:
        locked.chmod(0o700)


def test_a_folder_of_another_study_is_refused_and_left_as_it_was(tmp_path, capsys):
    out = tmp_path / "d"
    assert run(capsys, "sweep", *SHORT, "--grid", "P=50,100", "--workers", "0", "--out", str(out))[0] == 0
    before = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    code, _, err = run(capsys, "sweep", *SHORT, "--grid", "P=50,100,200", "--workers", "0", "--out", str(out))
    assert_refused(code, err, "holds the results of another study")
    assert {p: p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_results_file_without_its_study_is_refused(tmp_path, capsys):
    out = tmp_path / "d"
    out.mkdir()
    (out / "results.csv").write_text("a,b\n1,2\n")
    code, _, err = run(capsys, "sweep", *SHORT, "--grid", "P=1,2", "--out", str(out))
    assert_refused(code, err, "results.csv is there without study.json")
    assert (out / "results.csv").read_text() == "a,b\n1,2\n"


def test_a_study_file_and_flags_over_it(tmp_path, capsys):
    spec = tmp_path / "study.toml"
    spec.write_text('robot = "iiwa14-course"\ndt = 0.001\nsegment_time = 0.3\nhold_time = 0.2\n'
                    '[grid]\nP = [50, 100]\nD = [1, 2]\n')
    code, stdout, _ = run(capsys, "sweep", "--spec", str(spec), "--grid", "D=3,4,5", "--workers", "0",
                          "--out", str(tmp_path / "d"), "--json")
    assert code == 0 and json.loads(stdout)["study"] == "2 P × 3 D = 6 runs"
    rows = pq.read_table(tmp_path / "d" / "results.parquet").to_pylist()
    assert sorted({r["D"] for r in rows}) == [3.0, 4.0, 5.0]



def test_a_study_file_s_controller_paths_are_read_from_its_folder(tmp_path, capsys, monkeypatch):
    """study.toml in another folder names `my_pd.py` beside it: read from there whatever the
    working directory, recorded as written (the run ids do not depend on where the sweep
    runs), and a --controller flag's path is still read from the working directory."""
    pd_file = Path(__file__).resolve().parents[1] / "examples" / "controllers" / "pd.py"
    (tmp_path / "study").mkdir()
    (tmp_path / "study" / "my_pd.py").write_text(pd_file.read_text())
    spec = tmp_path / "study" / "study.toml"
    spec.write_text('controller = ["pd", "my_pd.py"]\nrobot = "iiwa14-course"\ndt = 0.001\n'
                    'segment_time = 0.3\nhold_time = 0.2\n[grid]\nP = [50, 100]\n')
    rows = {}
    for where in (tmp_path, tmp_path / "study"):
        monkeypatch.chdir(where)
        code, _out, err = run(capsys, "sweep", "--spec", str(spec), "--workers", "0",
                                "--out", str(tmp_path / f"d-{where.name}"), "--json")
        assert code == 0, err
        rows[where.name] = pq.read_table(tmp_path / f"d-{where.name}" / "results.parquet").to_pylist()
    assert sorted({r["controller"] for r in rows[tmp_path.name]}) == ["my_pd.py", "pd"]
    assert [r["run_id"] for r in rows[tmp_path.name]] == [r["run_id"] for r in rows["study"]]
    assert [r["max_goal_error_m"] for r in rows[tmp_path.name]] == [r["max_goal_error_m"] for r in rows["study"]]
    monkeypatch.chdir(tmp_path)  # (a flag's file, relative to here: there is no my_pd.py here)
    code, _, err = run(capsys, "sweep", "--spec", str(spec), "--controller", "my_pd.py", "--workers", "0",
                       "--out", str(tmp_path / "flag"))
    assert_refused(code, err, "controller file not found: my_pd.py")

# -- signals: a real `kuka-lab sweep` process ---------------------------------------------------
def _start(out: Path, n: int) -> subprocess.Popen[bytes]:
    cmd = [sys.executable, "-m", "kuka_core.cli", "sweep", *LONG, "--grid", f"P=50:200:{n}", "--workers", "2",
           "--out", str(out), "--json"]
    # A session of its own: the signal goes to the sweep and its workers, as a terminal's would.
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)


def _wait_for_runs(out: Path, k: int, proc: subprocess.Popen[bytes], timeout: float = 120.0) -> None:
    end = time.monotonic() + timeout
    while len(read_journal(out / JOURNAL)) < k:
        assert proc.poll() is None, proc.stderr.read().decode() if proc.stderr else ""
        assert time.monotonic() < end, f"fewer than {k} runs recorded after {timeout:g} s"
        time.sleep(0.05)


def _rerun(out: Path, n: int) -> dict:
    proc = subprocess.run([sys.executable, "-m", "kuka_core.cli", "sweep", *LONG, "--grid", f"P=50:200:{n}",
                           "--workers", "2", "--out", str(out), "--json"], check=False, capture_output=True, timeout=300)
    assert proc.returncode == 0, proc.stderr.decode()
    return json.loads(proc.stdout)


@pytest.mark.slow
def test_a_sweep_killed_mid_way_keeps_every_finished_run_and_resumes(tmp_path):
    out, n = tmp_path / "killed", 24
    proc = _start(out, n)
    try:
        _wait_for_runs(out, 4, proc)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    kept = read_journal(out / JOURNAL)
    assert 4 <= len(kept) < n
    for row in kept:  # each recorded run has its session (written before its journal line)
        assert (out / "runs" / row["run_id"] / "session.json").is_file()
    obj = _rerun(out, n)
    assert obj["skipped"] == len(kept) and obj["ran"] == n - len(kept) and obj["recorded"] == n
    table = pq.read_table(out / "results.parquet")
    assert table.column("index").to_pylist() == list(range(n))


@pytest.mark.slow
def test_ctrl_c_stops_cleanly_with_the_finished_runs_compacted(tmp_path):
    out, n = tmp_path / "stopped", 24
    proc = _start(out, n)
    try:
        _wait_for_runs(out, 3, proc)
        os.killpg(proc.pid, signal.SIGINT)
        _stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, stderr.decode()
    lines = stderr.decode().strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("kuka-lab: interrupted: stopped after "), lines
    kept = pq.read_table(out / "results.parquet")
    assert 3 <= kept.num_rows < n and kept.num_rows == len(read_journal(out / JOURNAL))
    obj = _rerun(out, n)
    assert obj["skipped"] == kept.num_rows and obj["recorded"] == n


def test_a_run_the_runner_refuses_is_a_row_with_its_error_and_exit_1(tmp_path, capsys, panda):
    """panda has no rotor data: with the rotor switch varied, its rotor-on runs cannot be
    built (known only per combination); they are rows with "error", the others run."""
    out = tmp_path / "d"
    code, stdout, err = run(capsys, "sweep", "--dt", "0.001", "--segment-time", "0.3", "--hold-time", "0.2",
                            "--grid", "robot=iiwa14-course,panda", "--grid", "rotor_inertia=off,on",
                            "--workers", "0", "--out", str(out), "--json")
    assert code == 1
    assert err.strip().startswith("kuka-lab: error: 1 run was refused by the Runner") and "no rotor inertia" in err
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert [(r["robot"], r["rotor_inertia"], r["error"] is None) for r in rows] == [
        ("iiwa14-course", False, True), ("iiwa14-course", True, True), ("panda", False, True), ("panda", True, False)]
    assert json.loads(stdout)["failed"] == 1


def test_random_samples_from_the_command_line(tmp_path, capsys):
    out = tmp_path / "d"
    code, stdout, _ = run(capsys, "sweep", *SHORT, "--log-grid", "P=10:1000", "--grid", "D=0.5:4", "--samples", "5",
                          "--seed", "2", "--workers", "0", "--out", str(out), "--json")
    assert code == 0 and json.loads(stdout)["study"] == "5 samples"
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert len(rows) == 5 and all(10 <= r["P"] <= 1000 and 0.5 <= r["D"] <= 4 for r in rows)
    assert len({r["P"] for r in rows}) == 5
    page = (out / "report.html").read_text()
    assert '"type":"scatter"' in page and "Stability map over P × D" in page  # (the axes in the order given)


def test_the_text_summary_of_a_user_file_s_sweep_says_its_margin_was_not_computed(tmp_path, capsys):
    """A user's law is not probed by default, so its rows have no margin: the summary says so
    (it raised a TypeError on formatting None, exit 1, after writing every file)."""
    pd_file = Path(__file__).resolve().parents[1] / "examples" / "controllers" / "pd.py"
    code, out, err = run(capsys, "sweep", "--controller", str(pd_file), *SHORT, "--grid", "P=50,100",
                         "--workers", "0", "--out", str(tmp_path / "user"))
    assert code == 0, err
    best = [line for line in out.splitlines() if line.strip().startswith("best ")]
    assert len(best) == 2 and all("margin not computed" in line for line in best), out


def test_the_best_runs_put_sampled_unstable_ones_last_whatever_their_error():
    """The order the CLI, report.html and the dashboard share (kuka_core/sweep/best.py): a run
    whose margin reached 2 ends near its goals with its torques chattering at the limits; it
    comes after every stable one, and one that diverged or failed is not ranked."""
    from kuka_core.sweep.best import ranked_rows, verdict

    rows = [{"run_id": "chatter", "max_goal_error_m": 1e-4, "rms_error_m": 1e-3, "max_stability_margin": 2.48,
             "saturation_time_s": 7.46},
            {"run_id": "stable", "max_goal_error_m": 3e-4, "rms_error_m": 2e-3, "max_stability_margin": 0.6},
            {"run_id": "unprobed", "max_goal_error_m": 5e-4, "rms_error_m": 2e-3, "max_stability_margin": None},
            {"run_id": "diverged", "max_goal_error_m": 1e-5, "diverged": True, "max_stability_margin": 3.0},
            {"run_id": "failed", "max_goal_error_m": None, "error": "no such gain"}]
    assert [r["run_id"] for r in ranked_rows(rows)] == ["stable", "unprobed", "chatter"]
    assert verdict(rows[0]) == "unstable: margin 2.48 ≥ 2, saturated 7.46 s"
    assert verdict(rows[1]) == "stable" and verdict(rows[2]) == "margin not computed"


def test_samples_that_repeat_a_draw_are_counted_as_the_distinct_runs_they_are(tmp_path, capsys):
    """10 draws from P ∈ {50, 100} are 2 runs: the summary says so (it said 10 runs and
    recorded 2), and the progress total is the 2."""
    code, stdout, err = run(capsys, "sweep", *SHORT, "--samples", "10", "--seed", "3", "--grid", "P=50,100",
                            "--workers", "0", "--out", str(tmp_path / "s"), "--json")
    assert code == 0, err
    obj = json.loads(stdout)
    assert obj["runs"] == obj["recorded"] == obj["ran"] == 2
    assert obj["study"] == "10 samples (2 distinct runs; the others repeated a draw)"


def test_a_gain_a_run_s_law_does_not_have_prints_as_a_dash_in_the_best_runs(tmp_path, capsys):
    code, stdout, err = run(capsys, "sweep", *SHORT, "--controller", "pd", "--controller", "computed_torque",
                            "--grid", "D=1,3", "--workers", "0", "--out", str(tmp_path / "d"))
    assert code == 0, err
    best = [line for line in stdout.splitlines() if line.strip().startswith("best ")]
    assert any("D=— controller=computed_torque" in line for line in best), stdout
    assert "None" not in stdout


def test_grid_and_log_grid_axes_keep_the_order_given(tmp_path, capsys):
    """--log-grid P … --grid D made "D × P" (every --grid axis first): the first axis given is
    the maps' x, whichever flag gives it; a second parse in the process starts afresh."""
    for first, second, words in ((["--log-grid", "P=20:500:3"], ["--grid", "D=0.5:8:2"], "3 P × 2 D = 6 runs"),
                                 (["--grid", "D=0.5:8:2"], ["--log-grid", "P=20:500:3"], "2 D × 3 P = 6 runs")):
        out = tmp_path / words[:3].replace(" ", "")
        code, stdout, _ = run(capsys, "sweep", *SHORT, *first, *second, "--workers", "0", "--out", str(out), "--json")
        assert code == 0 and json.loads(stdout)["study"] == words
