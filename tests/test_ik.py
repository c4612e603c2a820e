"""Position IK: reaches the course's goals from the singular home pose, fails honestly."""

from __future__ import annotations

from itertools import pairwise

import numpy as np
import pytest

from kuka_core.ik import COURSE_POSTURE, damped_pinv, solve_ik, solve_ik_nullspace
from kuka_core.robot import load_robot

GOAL_1 = np.array([0.7, 0.2, 0.7])
GOAL_2 = np.array([0.3, 0.5, 0.9])
SHOULDER = np.array([0.0, 0.0, 0.36])
REACH = 0.42 + 0.40 + 0.121  # shoulder → wrist, wrist → ee
SEVERAL_TARGETS = [GOAL_1, GOAL_2, np.array([0.5, -0.3, 0.4]), np.array([0.4, 0.4, 1.0]),
                   np.array([-0.5, 0.2, 0.6])]


def within_limits(robot, q: np.ndarray) -> bool:
    return bool(np.all(q >= robot.q_lower) and np.all(q <= robot.q_upper))


@pytest.mark.parametrize("goal", [GOAL_1, GOAL_2], ids=["goal1", "goal2"])
@pytest.mark.parametrize("tol", [1e-3, 1e-4])
def test_reaches_course_goals_from_singular_home(iiwa, goal, tol):
    res = solve_ik(iiwa, goal, q_init=np.zeros(7), tol=tol)
    assert res.success
    assert res.error < tol
    # The reported error and closest point describe the returned q, not a stale iterate.
    np.testing.assert_allclose(res.closest, iiwa.ee_position(res.q), atol=1e-12)
    assert np.linalg.norm(iiwa.ee_position(res.q) - goal) == pytest.approx(res.error, abs=1e-12)
    assert within_limits(iiwa, res.q)


def test_unreachable_target_reports_failure_and_closest_point_on_reach_sphere(iiwa):
    target = np.array([2.0, 0.0, 0.0])
    res = solve_ik(iiwa, target)
    assert not res.success
    # Geometry: the nearest reachable point is where the shoulder→target ray meets the
    # reach sphere (the straightened arm points there; joint 2 only tilts it ~100°).
    to_target = target - SHOULDER
    distance_to_sphere = np.linalg.norm(to_target) - REACH
    nearest_on_sphere = SHOULDER + REACH * to_target / np.linalg.norm(to_target)
    assert res.error >= distance_to_sphere - 1e-9
    assert res.error <= distance_to_sphere + 0.005
    assert np.linalg.norm(res.closest - nearest_on_sphere) < 0.05
    np.testing.assert_allclose(res.closest, iiwa.ee_position(res.q), atol=1e-12)
    assert within_limits(iiwa, res.q)


@pytest.mark.parametrize("target", SEVERAL_TARGETS + [np.array([2.0, 0.0, 0.0]), np.array([0.0, 0.0, -0.5])],
                         ids=lambda t: "_".join(f"{v:g}" for v in t))
def test_returned_q_is_within_joint_limits(iiwa, target):
    for solver in (solve_ik, solve_ik_nullspace):
        assert within_limits(iiwa, solver(iiwa, target).q)


@pytest.mark.parametrize("target", SEVERAL_TARGETS, ids=lambda t: "_".join(f"{v:g}" for v in t))
def test_nullspace_solution_lands_closer_to_posture_than_plain(iiwa, target):
    plain = solve_ik(iiwa, target)
    nullspace = solve_ik_nullspace(iiwa, target, posture=COURSE_POSTURE)
    assert plain.success and nullspace.success
    assert np.linalg.norm(nullspace.q - COURSE_POSTURE) < np.linalg.norm(plain.q - COURSE_POSTURE)


def test_nullspace_default_posture_is_the_course_posture(iiwa):
    np.testing.assert_array_equal(COURSE_POSTURE, [1, 1, -1, -1, 1, 1, 1])
    a = solve_ik_nullspace(iiwa, GOAL_1)
    b = solve_ik(iiwa, GOAL_1, posture=np.array([1.0, 1, -1, -1, 1, 1, 1]))
    np.testing.assert_array_equal(a.q, b.q)


def test_panda_solves_a_reachable_target(panda):
    rng = np.random.default_rng(3)
    for _ in range(3):
        target = panda.ee_position(panda.random_q(rng))
        res = solve_ik(panda, target, tol=1e-4)
        assert res.success, res
        assert np.linalg.norm(panda.ee_position(res.q) - target) < 1e-4
        assert within_limits(panda, res.q)


@pytest.mark.parametrize("kwargs", [
    {"target": [np.nan, 0.0, 0.5]},
    {"target": [0.5, np.inf, 0.5]},
    {"target": [0.5, 0.5]},
    {"tol": -1e-3},
    {"tol": 0.0},
    {"step": 0.0},
    {"max_iters": 0},
    {"q_init": np.zeros(6)},
    {"q_init": np.full(7, np.nan)},
    {"posture": np.zeros(8)},
], ids=["nan-target", "inf-target", "short-target", "negative-tol", "zero-tol", "zero-step", "zero-iters",
        "short-q-init", "nan-q-init", "long-posture"])
def test_bad_inputs_raise_value_error(iiwa, kwargs):
    args = {"target": GOAL_1, **kwargs}
    with pytest.raises(ValueError):
        solve_ik(iiwa, **args)


def test_damped_pinv_approaches_pinv_away_from_singularity(iiwa):
    rng = np.random.default_rng(4)
    checked = 0
    while checked < 5:
        J = iiwa.position_jacobian(iiwa.random_q(rng))
        if np.linalg.svd(J, compute_uv=False)[-1] < 0.1:  # near a singularity: not this test
            continue
        checked += 1
        exact = np.linalg.pinv(J)
        gaps = [np.linalg.norm(damped_pinv(J, lam) - exact) for lam in (1e-1, 1e-2, 1e-3, 1e-5)]
        assert all(a > b for a, b in pairwise(gaps))  # shrinks as λ → 0
        assert gaps[-1] < 1e-6 * np.linalg.norm(exact)
        # Damped least squares is still a right inverse up to O(λ²/σ²).
        np.testing.assert_allclose(J @ damped_pinv(J, 1e-5), np.eye(3), atol=1e-6)


@pytest.mark.parametrize("lam", [0.02, 0.1])
def test_damped_pinv_stays_bounded_at_singular_home(iiwa, lam):
    J = iiwa.position_jacobian(np.zeros(7))
    Jp = damped_pinv(J, lam)
    assert np.all(np.isfinite(Jp))
    # σ/(σ² + λ²) ≤ 1/(2λ) for every singular value σ.
    assert np.linalg.norm(Jp, 2) <= 1 / (2 * lam) + 1e-12
    # A nearly-singular Jacobian makes the bare pseudo-inverse explode, the damped one not.
    J_near = J + 1e-9 * np.array([[0, 0, 0, 0, 0, 0, 0], [1, 0, 0, 0, 0, 0, 0], [0, 0, 1, 0, 0, 0, 0]])
    assert np.linalg.norm(np.linalg.pinv(J_near), 2) > 1e6
    assert np.linalg.norm(damped_pinv(J_near, lam), 2) <= 1 / (2 * lam) + 1e-12


@pytest.mark.parametrize("target", [GOAL_1, np.array([2.0, 0.0, 0.0])], ids=["reachable", "unreachable"])
def test_same_call_gives_same_q_bit_for_bit(iiwa, target):
    a = solve_ik(iiwa, target, tol=1e-4)
    b = solve_ik(iiwa, target, tol=1e-4)
    c = solve_ik(iiwa.clone(), target, tol=1e-4)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.q, c.q)
    assert a.iterations == b.iterations == c.iterations
    assert a.error == b.error


def test_result_json_has_the_cli_keys(iiwa):
    out = solve_ik(iiwa, GOAL_2).to_json()
    assert set(out) == {"target", "q", "success", "error", "iterations", "closest", "time_ms"}
    assert len(out["q"]) == 7 and len(out["closest"]) == 3
    assert out["target"] == GOAL_2.tolist()


def test_plan_goals_keeps_its_ik_solutions_and_gives_them_back_bit_for_bit(monkeypatch):
    """A sweep's runs on one arm and one task solve the goals' IK once per process: the
    second plan is the first's, bit for bit, without an IK call; another goal, start or
    joint limit solves again."""
    from kuka_core.controllers import base

    robot = load_robot("iiwa14", with_visuals=False)
    goals = np.array([[0.6, 0.2, 0.7], [0.3, 0.5, 0.9]])
    base._IK_CACHE.clear()
    first = base.plan_goals(robot, np.zeros(7), goals, np.array([0.0, 5.0, 10.0]))
    calls = []
    real = base.solve_ik_nullspace

    def counted(*args, **kwargs):
        calls.append(args[1])
        return real(*args, **kwargs)

    monkeypatch.setattr(base, "solve_ik_nullspace", counted)
    again = base.plan_goals(robot.clone(), np.zeros(7), goals.copy(), np.array([0.0, 2.0, 4.0]))
    assert calls == []
    assert np.array_equal(again.q_goals, first.q_goals) and np.array_equal(again.targets, first.targets)
    assert np.array_equal(again.times, [0.0, 2.0, 4.0])  # (the times are the new plan's own)
    again.q_goals[0, 0] += 1.0  # a plan's arrays are its own: the kept solution is unchanged
    assert np.array_equal(base.plan_goals(robot, np.zeros(7), goals, np.array([0.0, 5.0, 10.0])).q_goals,
                          first.q_goals)
    base.plan_goals(robot, np.zeros(7), goals + [0.0, 0.0, 0.01], np.array([0.0, 5.0, 10.0]))
    assert len(calls) == 2
    narrower = robot.clone()
    narrower.q_upper = narrower.q_upper - 0.1
    base.plan_goals(narrower, np.zeros(7), goals, np.array([0.0, 5.0, 10.0]))
    assert len(calls) == 4
