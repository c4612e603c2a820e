"""The numbered examples run and say what their docstrings claim (each ≤ 60 lines)."""

from __future__ import annotations

import importlib.util
import json
import re
import socket
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name: str):
    path = EXAMPLES / name
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None, path
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("0*.py")), ids=lambda p: p.name)
def test_every_numbered_example_is_short_and_documented(path):
    text = path.read_text()
    assert len(text.splitlines()) <= 60
    assert text.startswith('"""')


@pytest.mark.slow
def test_01_show_robot_serves_the_page_sweeps_the_shoulder_and_exits_0_after_its_seconds() -> None:
    port = free_port()
    proc = subprocess.Popen([sys.executable, str(EXAMPLES / "01_show_robot.py"), str(port), "--seconds", "5"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        status, deadline = None, time.monotonic() + 60.0
        while status is None and proc.poll() is None and time.monotonic() < deadline:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=2.0) as reply:
                    status = reply.status
            except (urllib.error.URLError, ConnectionError):
                time.sleep(0.1)
        out, _ = proc.communicate(timeout=60.0)
    finally:
        proc.kill()
    assert status == 200, out
    assert proc.returncode == 0, out
    shown = re.search(r"showed iiwa14 with goal 1, goal 2; trail (\d+) points, ee x (\S+) … (\S+) m", out)
    assert shown is not None, out
    # q2 = 0.6·sin(0.5 t) rad from home (x = 0): the tip, 0.941 m from the shoulder, swings out to
    # x = 0.941·sin(q2), 0.531 m at the peak (t = π s); a frame within 1 s of it is past 0.45 m.
    assert int(shown[1]) >= 2 and float(shown[2]) == pytest.approx(0.0, abs=0.02)
    assert 0.45 < float(shown[3]) <= 0.532


def test_02_run_a_scenario_reaches_both_goals_within_2_mm():
    m = load("02_run_a_scenario.py").main()
    assert max(m["error_at_goal_m"]) < 2e-3


def test_03_course_questions_reproduce_the_course_table():
    out = load("03_course_questions.py").main()
    assert max(out["Q2 pd"]["error_at_goal_m"]) < 2e-3
    assert out["Q3 rrc"]["error_at_goal_m"][0] > 10e-3  # resolved rate lags at goal 1 (14 mm)
    assert max(out["Q4 impedance"]["error_at_goal_m"]) < 1e-3
    assert out["Q4 impedance, no joint damping"]["error_at_goal_m"][0] > 50e-3


def test_04_your_own_controller_matches_the_built_in():
    assert load("04_your_own_controller.py").main() < 1e-9


def test_05_compare_every_default_within_a_fifth_of_a_millimetre():
    out = load("05_compare_controllers.py").main()
    assert all(max(m["error_at_goal_m"]) < 2e-4 for m in out.values())


def test_06_a_wrong_model_degrades_computed_torque_by_orders_of_magnitude():
    out = load("06_model_mismatch.py").main()
    assert out["plant"] < 1e-4 and out["links_only"] > 100 * out["plant"] and out["course"] > 100 * out["plant"]


def test_the_readme_s_targets_file_runs_reachable_ones_within_1_mm_and_the_far_one_unreachable(capsys):
    """README: `kuka-lab ik --targets examples/targets.csv` (the file ships with the repository)."""
    from kuka_core.cli import main

    assert main(["ik", "--targets", str(EXAMPLES / "targets.csv"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["success"] for r in rows] == [True, True, True, True, False]
    assert all(r["error"] < 1e-3 for r in rows[:4]) and rows[4]["error"] > 0.2  # 1.2 m out: ~0.26 m short
