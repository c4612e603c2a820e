"""Controllers on the course's task: they reach the goals, report (in)stability honestly,
validate their gains, switch and re-plan without a jump, and run deterministically.

Tolerances on ‖x(t_goal) − goal‖, the ee error at each goal's due time (course goals from
home), about twice what was measured: with the defaults on iiwa14, each law's own
`goal_tolerance_m` / `final_tolerance_m` (its class, beside the measured figures), so a new
law brings its own and no table here lists the laws. Course gains (mm, goal 1 / goal 2):

  course gains, iiwa14-course pd (1 ms) 0.35 / 1.13   impedance (1 ms) 0.45 / 0.12
                              rrc D = 4 (0.5 ms) 14.1 / 1.9: the joint-velocity loop lags

Joint-space controllers track the IK solution of each goal, which is only within the IK
tolerance (0.1 mm) of it; their tolerances never go below that.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from kuka_core import Runner, Scenario, make_event
from kuka_core.controllers import BUILTINS, CONTROLLERS, GainError, UnknownControllerError, make_controller
from kuka_core.controllers.gain_meta import strict_gain_specs
from kuka_core.robot import load_robot
from kuka_core.scenario import COURSE_GOALS
from kuka_core.stability import stability_margin

COURSE_GOAL_TOL_M = {"pd": 2.5e-3, "impedance": 1e-3, "rrc": 30e-3}
LOG_COLUMNS = ["t", "q", "dq", "q_des", "dq_des", "tau", "x", "x_des", "dx", "dx_des", "saturated", "at_limit"]


def run(**fields):
    return Runner(Scenario(**fields)).run()


@pytest.fixture(scope="module")
def default_runs():
    """Every controller with its defaults (gains and auto control period) on iiwa14."""
    return {name: run(controller=name) for name in CONTROLLERS}


def hold_velocity_rms(result, after_s: float) -> float:
    """RMS of ‖q̇‖ [rad/s] over the log rows at t ≥ after_s (the hold after the last goal)."""
    t, dq = result.log.column("t"), result.log.column("dq")
    return float(np.sqrt(np.mean(np.sum(dq[t >= after_s] ** 2, axis=1))))


# -- the course's task ---------------------------------------------------------------------

@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_every_controller_reaches_both_course_goals_with_its_defaults(default_runs, name):
    result = default_runs[name]
    assert not result.diverged, result.runner.diverged
    assert result.runner.warnings == []
    errors = result.metrics["error_at_goal_m"]
    assert len(errors) == len(COURSE_GOALS)
    assert max(errors) <= CONTROLLERS[name].goal_tolerance_m, errors
    assert result.metrics["final_error_m"] <= CONTROLLERS[name].final_tolerance_m
    assert result.metrics["max_stability_margin"] < 2.0


def test_course_pd_and_impedance_reproduce_the_course_at_1_khz():
    pd = run(controller="pd", robot="iiwa14-course", dt=1e-3, gains={"P": 100.0, "D": 2.0})
    imp = run(controller="impedance", robot="iiwa14-course", dt=1e-3, gains={"D": 0.1}, gravity_comp=False)
    for result, tol in ((pd, COURSE_GOAL_TOL_M["pd"]), (imp, COURSE_GOAL_TOL_M["impedance"])):
        assert not result.diverged
        assert max(result.metrics["error_at_goal_m"]) <= tol, result.metrics["error_at_goal_m"]
        assert result.metrics["max_stability_margin"] < 2.0


def test_course_resolved_rate_at_1_khz_is_reported_unstable_and_fine_at_2_khz():
    course = {"controller": "rrc", "robot": "iiwa14-course", "gains": {"D": 4.0, "nullspace": True}}
    unstable = run(dt=1e-3, **course)
    warned = [w for w in unstable.runner.warnings if "stability" in w or "λmax" in w]
    assert unstable.diverged or warned
    assert unstable.diverged  # measured: stopped at 2.35 s, torques chattering at their limits
    assert "stability margin" in unstable.runner.diverged.reason
    assert warned and "≥ 2" in warned[0]
    assert unstable.metrics["max_stability_margin"] >= 2.0
    assert unstable.to_json()["diverged"] is True
    stable = run(dt=5e-4, **course)
    assert not stable.diverged
    assert stable.metrics["max_stability_margin"] < 2.0
    assert max(stable.metrics["error_at_goal_m"]) <= COURSE_GOAL_TOL_M["rrc"]


def test_course_pd_gains_at_1_khz_on_the_links_only_wrist_are_reported_unstable():
    """docs/robot.md: on iiwa14 links only, PD D = 2 at 1 kHz has dt·λmax(M⁻¹D) > 2 at home."""
    result = run(controller="pd", robot="iiwa14", dt=1e-3, gains={"P": 100.0, "D": 2.0}, rotor_inertia=False)
    assert result.diverged
    assert result.metrics["max_stability_margin"] > 2.0
    assert any("unstable" in w for w in result.runner.warnings)


def test_course_pd_gains_at_1_khz_are_far_from_the_bound_with_rotor_inertia():
    """With the motors' 1.16–3.38 kg·m² on M's diagonal the same D = 2 has margin ≈ 0.0017."""
    result = run(controller="pd", robot="iiwa14", dt=1e-3, gains={"P": 100.0, "D": 2.0})
    assert not result.diverged
    assert result.metrics["max_stability_margin"] == pytest.approx(0.0017, abs=2e-4)


@pytest.mark.parametrize("robot", ["iiwa14-course", "iiwa14"])
def test_impedance_without_joint_damping_oscillates_more_in_the_hold(robot):
    """Residual motion = RMS ‖q̇‖ over the 3 s hold after the last goal (t ≥ 10 s).

    Measured (rad/s): course 0.017 with damping vs 6.8 without; iiwa14 0.21 vs 4.9 — the
    undamped null space keeps swinging (the seed's "damping not allowed" case)."""
    common = {"controller": "impedance", "robot": robot, "dt": 1e-3, "hold_time": 3.0}
    damped = run(gains={"joint_damping": True}, **common)
    undamped = run(gains={"joint_damping": False}, **common)
    assert not damped.diverged and not undamped.diverged
    t_last = damped.runner.goal_times[-1]
    assert hold_velocity_rms(undamped, t_last) > 10.0 * hold_velocity_rms(damped, t_last)


# -- stability margin ----------------------------------------------------------------------

def test_stability_margin_of_pd_is_dt_lambda_max_of_m_inverse_d_plus_dt_p_over_2():
    robot = load_robot("iiwa14", with_visuals=False, rotor_inertia=False)
    rng = np.random.default_rng(11)
    for D in (2.0, [1.0, 2.0, 3.0, 4.0, 0.5, 0.2, 0.1]):
        ctrl = make_controller("pd", robot, {"D": D})
        for _ in range(5):
            q = robot.random_q(rng)
            ctrl.hold(0.0, q)
            M = robot.mass_matrix(q)
            held = np.diag(ctrl.D) + 0.5e-3 * np.diag(ctrl.P)  # D_eff + (dt/2)·K_eff, K_eff = P
            analytic = 1e-3 * np.linalg.eigvals(np.linalg.solve(M, held)).real.max()
            margin = stability_margin(ctrl, M, 0.0, q, rng.uniform(-1, 1, robot.nq), 1e-3)
            assert margin == pytest.approx(analytic, rel=1e-7)
    # The docs/robot.md figure: λmin(M) ≈ 0.001 at home, so D = 2 at 1 kHz is past the bound.
    ctrl = make_controller("pd", robot, {"D": 2.0})
    ctrl.hold(0.0, robot.home())
    assert stability_margin(ctrl, robot.mass_matrix(robot.home()), 0.0, robot.home(), np.zeros(7), 1e-3) > 2.0


def test_stability_margin_of_computed_torque_is_dt_kd_plus_dt2_kp_over_2():
    robot = load_robot("iiwa14", with_visuals=False)
    ctrl = make_controller("computed_torque", robot, {"Kd": 40.0})
    rng = np.random.default_rng(12)
    for _ in range(5):
        q = robot.random_q(rng)
        ctrl.hold(0.0, q)
        M = robot.mass_matrix(q)
        # At rest D_eff = M·Kd and K_eff = M·Kp − ∂g/∂q: dt·Kd + dt²·Kp/2 = 0.0402 up to the
        # gravity stiffness (< 0.1 % here); moving, the Coriolis part adds a little.
        expected = 1e-3 * 40.0 + 0.5e-6 * 400.0
        assert stability_margin(ctrl, M, 0.0, q, np.zeros(7), 1e-3) == pytest.approx(expected, rel=1e-3)
        moving = stability_margin(ctrl, M, 0.0, q, rng.uniform(-1, 1, 7), 1e-3)
        assert moving == pytest.approx(expected, rel=0.15)


def test_stability_margin_of_impedance_sees_d_jtj_plus_d_and_the_held_k_jtj_and_gravity():
    robot = load_robot("iiwa14", with_visuals=False)
    ctrl = make_controller("impedance", robot)
    q = np.array([0.3, 0.5, -0.2, -1.0, 0.4, 0.6, 0.1])
    ctrl.hold(0.0, q)
    J = robot.position_jacobian(q)
    D_eff = J.T @ np.diag(ctrl.d) @ J + np.diag(ctrl.D)
    # K_eff = JᵀKJ − ∂g/∂q (the law adds g itself); ∂g/∂q by central differences of g.
    eps = 1e-6
    dg = np.column_stack([(robot.gravity(q + eps * e) - robot.gravity(q - eps * e)) / (2 * eps) for e in np.eye(7)])
    K_eff = J.T @ np.diag(ctrl.K) @ J - dg
    M = robot.mass_matrix(q)
    held = D_eff + 0.5e-3 * 0.5 * (K_eff + K_eff.T)
    analytic = 1e-3 * np.linalg.eigvals(np.linalg.solve(M, held)).real.max()
    assert stability_margin(ctrl, M, 0.0, q, np.zeros(7), 1e-3) == pytest.approx(analytic, rel=1e-6)


# -- gains ---------------------------------------------------------------------------------

def bad_gains(name: str, n: int = 7) -> list[dict]:
    """Gains every law must refuse, made from its gain metadata (`gain_specs`): an unknown
    name, and per gain a NaN, an inf, text, a value under its minimum, a list one too long,
    a switch that is not a bool, a posture with a NaN — so a new law needs no entry here."""
    out: list[dict] = [{"no_such_gain": 1.0}]
    for spec in strict_gain_specs(CONTROLLERS[name].gains_type):
        if spec.kind == "switch":
            out.append({spec.name: 3})
            continue
        out += [{spec.name: math.nan}, {spec.name: math.inf}, {spec.name: "high"}]
        if spec.minimum is not None:
            out.append({spec.name: spec.minimum - 1.0})
        if spec.kind in ("vector", "posture"):
            out.append({spec.name: [0.5] * (spec.size(n) + 1)})
        if spec.kind == "posture":
            out.append({spec.name: [0.0] * (n - 1) + [math.nan]})
    return out


@pytest.mark.parametrize("name, gains, sentence", [
    ("pd", {"Q": 1.0}, "unknown gain 'Q' (the gains are P, D)"),
    ("pd", {"P": -1.0}, "P must be a number ≥ 0, got -1.0"),
    ("pd", {"P": "x"}, "P must be a number or a list of numbers, got 'x'"),
    ("pd", {"D": [1.0, "a", 3.0, 4.0, 5.0, 6.0, 7.0]}, "D[1] must be a number, got 'a'"),
    ("rrc", {"nullspace": 3}, "nullspace must be true or false, got 3"),
])
def test_a_bad_gain_is_one_sentence_naming_it(name, gains, sentence):
    with pytest.raises(GainError) as exc:
        make_controller(name, load_robot("iiwa14", with_visuals=False), gains)
    assert str(exc.value) == sentence


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_bad_gains_raise_gain_error_and_set_gains_keeps_the_old_ones(name):
    robot = load_robot("iiwa14", with_visuals=False)
    for bad in bad_gains(name):
        with pytest.raises(GainError):
            make_controller(name, robot, bad)
    ctrl = make_controller(name, robot)
    ctrl.hold(0.0, robot.home())
    q, dq = np.full(7, 0.2), np.full(7, 0.1)
    gains_before, tau_before = ctrl.gains, ctrl.compute(0.0, q, dq)
    for bad in bad_gains(name):
        with pytest.raises(GainError):
            ctrl.set_gains(bad)
        assert ctrl.gains == gains_before
        np.testing.assert_array_equal(ctrl.compute(0.0, q, dq), tau_before)


def test_unknown_controller_name_is_an_error_naming_the_choices():
    robot = load_robot("iiwa14", with_visuals=False)
    with pytest.raises(UnknownControllerError, match="pd"):
        make_controller("no_such_law", robot)
    with pytest.raises(ValueError, match="unknown controller"):
        Scenario(controller="no_such_law").validate()


# -- events: switching, re-planning --------------------------------------------------------

# Every built-in to the next in the registry and back round (each law is left and entered once),
# plus the course's pd ↔ impedance pair.
_NAMES = list(BUILTINS)
SWITCHES = sorted({*zip(_NAMES, _NAMES[1:] + _NAMES[:1], strict=True), ("pd", "impedance"), ("impedance", "pd")})


@pytest.mark.parametrize("before, after", SWITCHES)
def test_switching_controller_mid_motion_does_not_make_the_reference_jump(before, after):
    step = 5000  # t = 2.5 s, halfway to goal 1, the arm moving
    result = run(controller=before, robot="iiwa14-course", dt=5e-4,
                 events=[make_event(step, "controller", {"name": after})])
    assert not result.diverged
    assert type(result.runner.controller) is CONTROLLERS[after]
    x, x_des = result.log.column("x"), result.log.column("x_des")
    assert np.linalg.norm(x[step] - x_des[step]) < 1e-3
    assert np.linalg.norm(result.log.column("dq")[step]) > 0.05  # it really was mid-motion
    # The new controller keeps the goals and their due times, and still gets there (its
    # plan starts at rest while the arm moves, so it arrives later than it would alone).
    assert result.runner.goal_times[-1] == pytest.approx(10.0)
    assert result.metrics["final_error_m"] < 1e-2


@pytest.mark.parametrize("name", ["pd", "impedance"])
def test_goals_event_replans_from_the_current_state(name):
    dt, step = 1e-3, 3000
    new_goal = [0.5, -0.3, 0.8]
    result = run(controller=name, robot="iiwa14-course", dt=dt, hold_time=3.0,
                 events=[make_event(step, "goals", {"goals": [new_goal], "segment_time": 2.0})])
    assert not result.diverged
    x, x_des = result.log.column("x"), result.log.column("x_des")
    assert np.linalg.norm(x[step] - x_des[step]) < 1e-3  # starts where the arm is
    assert result.runner.goal_times == pytest.approx([5.0])
    due = int(round(5.0 / dt))
    np.testing.assert_allclose(x_des[due], new_goal, atol=1e-4)  # the new goal's reference arrives on time
    assert np.linalg.norm(x[due] - new_goal) < 5e-2  # measured 32 mm (pd, a fast 2 s motion), 2.6 mm (impedance)
    # After the 3 s hold. The course's PD (P = 100, D = 2) has ζ ≈ 0.05 at the shoulder of
    # iiwa14-course, so it is still ringing: 2–6 mm for holds of 2.5–6 s (measured).
    assert result.metrics["final_error_m"] < 1e-2


@pytest.mark.parametrize("name", ["impedance", "computed_torque"])
def test_unreachable_goal_warns_and_tracks_the_closest_point(name):
    goal = np.array([2.0, 0.0, 0.5])  # 2 m out; the arm reaches 0.94 m from its shoulder
    result = run(controller=name, robot="iiwa14-course", dt=1e-3, goals=[goal.tolist()], segment_time=3.0)
    assert not result.diverged
    assert any("out of reach" in w and "closest point" in w for w in result.runner.warnings)
    plan = result.runner.plan
    assert plan.reachable == [False]
    closest = plan.targets[0]
    shoulder = np.array([0.0, 0.0, 0.36])
    assert np.linalg.norm(closest - shoulder) == pytest.approx(0.941, abs=5e-3)
    # Within a few mm of the best possible distance |goal − shoulder| − reach.
    assert np.linalg.norm(goal - closest) < np.linalg.norm(goal - shoulder) - 0.941 + 5e-3
    assert np.linalg.norm(result.log.column("x")[-1] - closest) < 1e-2


# -- determinism ---------------------------------------------------------------------------

@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_same_scenario_gives_bit_identical_logs(name):
    scenario = {"controller": name, "robot": "iiwa14-course", "dt": 1e-3, "segment_time": 1.5, "hold_time": 0.5,
                "events": [make_event(800, "force", {"force": [0.0, 5.0, 0.0]}),
                           make_event(1200, "force", {"force": [0.0, 0.0, 0.0]})]}
    first, second = run(**scenario), run(**scenario)
    a, b = first.log.as_dict(), second.log.as_dict()
    assert set(LOG_COLUMNS) <= set(a)
    for column in a:
        assert np.array_equal(a[column], b[column]), column
    assert first.metrics == second.metrics


def test_a_controller_switch_mid_motion_continues_at_the_current_velocity():
    """The new plan starts where the arm is *and* how fast it moves (no braking to rest)."""
    step = 2500  # mid-way to goal 1, ee moving at ~0.15 m/s
    result = run(controller="impedance", robot="iiwa14", dt=1e-3, hold_time=1.0,
                 events=[make_event(step, "controller", {"name": "osc"})])
    assert not result.diverged
    dx, dx_des = result.log.column("dx"), result.log.column("dx_des")
    speed = np.linalg.norm(dx[step])
    assert speed > 0.05
    assert np.linalg.norm(dx_des[step] - dx[step]) < 0.02 * speed


@pytest.mark.parametrize("robot", ["iiwa14", "iiwa14-course", "panda"])
def test_osc_from_the_singular_home_keeps_joint_speeds_physical(robot):
    """From home the posture is ~1 rad off on every joint; at that singular pose OSC's
    null-space projector is only approximate, and an unsaturated posture pull whipped the
    iiwa14-course wrist to 11 rad/s and into its limit (panda: the iiwa's posture broke
    its joint-4 limit). Measured now: ≤ 4.8 rad/s, no limit contact."""
    if robot == "panda":
        pytest.importorskip("pinocchio")
        from kuka_core.robot import available_robots
        if "panda" not in available_robots():
            pytest.skip("example-robot-data is not installed")
    result = run(controller="osc", robot=robot, dt=1e-3)
    assert not result.diverged
    assert result.metrics["joint_limit_time_s"] == 0.0
    assert np.abs(result.log.column("dq")).max() < 6.0
    assert max(result.metrics["error_at_goal_m"]) < 1e-3


@pytest.mark.parametrize("controller", ["pd", "rrc", "impedance"])
@pytest.mark.parametrize("robot", ["ur5", "panda"])
def test_other_arms_settle_on_their_goals_with_inertia_scaled_defaults(robot, controller):
    """A course-style single D = 2 left the UR5 ringing at 49 mm on goal 2; gains scaled by
    M_ii settle every arm (measured: ≤ 0.5 mm final error, ≤ 7 mm at the due times)."""
    from kuka_core.robot import available_robots

    if robot not in available_robots():
        pytest.skip("example-robot-data is not installed")
    result = run(controller=controller, robot=robot)  # (each arm's own default goals)
    assert not result.diverged
    assert max(result.metrics["error_at_goal_m"]) < 1.5e-2
    assert result.metrics["final_error_m"] < 2e-3
