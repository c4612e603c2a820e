"""The numbered examples run and say what their docstrings claim (each ≤ 60 lines)."""

from __future__ import annotations

import importlib.util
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


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("0*.py")), ids=lambda p: p.name)
def test_every_numbered_example_is_short_and_documented(path):
    text = path.read_text()
    assert len(text.splitlines()) <= 60
    assert text.startswith('"""')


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
