"""The simulator's switches, limits and guard: what each does, and that it says so."""

from __future__ import annotations

import math

import numpy as np
import pytest

from kuka_core import Runner, Scenario
from kuka_core.robot import load_robot
from kuka_core.sim import Diverged, SimOptions, Simulator

Q_INSIDE = np.array([0.3, 0.5, -0.2, -1.0, 0.4, 0.6, 0.1])


@pytest.fixture(scope="module")
def robot():
    return load_robot("iiwa14", with_visuals=False)


# -- options -------------------------------------------------------------------------------

@pytest.mark.parametrize("options, message", [
    ({"dt": 0.0}, "dt must be a positive"),
    ({"dt": -1e-3}, "dt must be a positive"),
    ({"dt": math.nan}, "dt must be a positive"),
    ({"dt": math.inf}, "dt must be a positive"),
    ({"dt": 0.5}, "far too long"),
    ({"substeps": 0}, "substeps must be an integer ≥ 1"),
    ({"substeps": -2}, "substeps must be an integer ≥ 1"),
    ({"substeps": 2.5}, "substeps must be an integer ≥ 1"),
    ({"integrator": "euler"}, "unknown integrator 'euler'; choose one of semi_implicit_euler, rk4"),
    ({"joint_limits": "bounce"}, "unknown joint_limits mode 'bounce'"),
])
def test_bad_options_raise_value_error_naming_the_option(robot, options, message):
    with pytest.raises(ValueError, match=message):
        SimOptions(**options).validate()
    with pytest.raises(ValueError, match=message):
        Simulator(robot, SimOptions(**options))


def test_scenario_rejects_bad_numerics_before_running():
    for fields, message in [({"dt": 0.0}, "dt must be"), ({"substeps": 0}, "substeps"),
                            ({"integrator": "rk45"}, "unknown integrator")]:
        with pytest.raises(ValueError, match=message):
            Runner(Scenario(**fields))


def test_time_comes_from_the_step_count(robot):
    sim = Simulator(robot, SimOptions(dt=1e-3))
    for _ in range(1000):
        sim.step(np.zeros(7))
    assert sim.t == 1.0 and sim.steps == 1000


# -- saturation ----------------------------------------------------------------------------

def test_saturation_clips_at_the_effort_limits_and_flags_the_tick(robot):
    sim = Simulator(robot, SimOptions(gravity_comp=False), Q_INSIDE)
    tau = np.array([500.0, -400.0, 10.0, 0.0, -5.0, 41.0, -1000.0])
    clipped = sim.command_torque(tau)
    np.testing.assert_array_equal(clipped, np.clip(tau, -robot.tau_max, robot.tau_max))
    assert sim.flags.saturated
    flags = sim.step(tau)
    assert flags.saturated
    np.testing.assert_array_equal(sim.tau_applied, clipped)
    inside = 0.5 * robot.tau_max * np.array([1, -1, 1, -1, 1, -1, 1])
    np.testing.assert_array_equal(sim.command_torque(inside), inside)
    assert not sim.flags.saturated


def test_saturation_applies_to_the_gravity_compensated_command(robot):
    sim = Simulator(robot, SimOptions(gravity_comp=True), Q_INSIDE)
    g = robot.gravity(Q_INSIDE)
    # Just below the limit before gravity is added, beyond it after (joint 2 carries the arm).
    tau = np.zeros(7)
    tau[1] = np.sign(g[1]) * (robot.tau_max[1] - 0.5 * abs(g[1]))
    out = sim.command_torque(tau)
    assert sim.flags.saturated
    assert out[1] == np.sign(g[1]) * robot.tau_max[1]


def test_saturation_off_passes_any_torque(robot):
    sim = Simulator(robot, SimOptions(gravity_comp=False, saturate=False), Q_INSIDE)
    tau = 10.0 * robot.tau_max
    np.testing.assert_array_equal(sim.command_torque(tau), tau)
    assert not sim.flags.saturated


# -- joint limits --------------------------------------------------------------------------

def test_joint_limit_clamp_stops_the_joint_at_its_limit_and_flags_it(robot):
    q0 = Q_INSIDE.copy()
    q0[3] = robot.q_upper[3] - 0.01
    dq0 = np.zeros(7)
    dq0[3] = 1.0  # heading into joint 4's upper limit, 10 ms away
    sim = Simulator(robot, SimOptions(gravity_comp=True, joint_limits="clamp"), q0, dq0)
    stops = []
    for _ in range(100):
        if sim.step(np.zeros(7)).at_limit:
            stops.append((sim.q[3], sim.dq[3]))
        assert sim.q[3] <= robot.q_upper[3]
    assert stops  # flagged on the tick it hit
    assert stops[0] == (robot.q_upper[3], 0.0)  # put on the limit, outward velocity removed
    # Pushed further into the stop, it stays there (and stays flagged).
    push = np.zeros(7)
    push[3] = 20.0
    for _ in range(100):
        assert sim.step(push).at_limit
    assert sim.q[3] == robot.q_upper[3] and sim.dq[3] == 0.0
    # Pulled back, it leaves the stop.
    for _ in range(100):
        sim.step(-push)
    assert sim.q[3] < robot.q_upper[3] and not sim.flags.at_limit


def test_joint_limit_ignore_lets_the_joint_pass_but_flags_it(robot):
    q0 = Q_INSIDE.copy()
    q0[3] = robot.q_upper[3] - 0.01
    dq0 = np.zeros(7)
    dq0[3] = 1.0
    sim = Simulator(robot, SimOptions(gravity_comp=True, joint_limits="ignore"), q0, dq0)
    flags = [sim.step(np.zeros(7)).at_limit for _ in range(100)]
    assert sim.q[3] > robot.q_upper[3]
    assert flags[-1] and not flags[0]


# -- guard ---------------------------------------------------------------------------------

@pytest.mark.parametrize("bad, saturate", [(math.nan, True), (math.nan, False), (math.inf, False)])
def test_non_finite_torque_raises_diverged_and_keeps_the_last_finite_state(robot, bad, saturate):
    """(With saturation on, an inf is clipped to the limit; the Runner checks the
    controller's output before that, see the next tests.)"""
    sim = Simulator(robot, SimOptions(saturate=saturate), Q_INSIDE)
    for _ in range(10):
        sim.step(np.zeros(7))
    q, dq, t = sim.q.copy(), sim.dq.copy(), sim.t
    tau = np.zeros(7)
    tau[2] = bad
    with pytest.raises(Diverged) as info:
        sim.step(tau)
    assert "non-finite" in info.value.reason or "exceeds the guard" in info.value.reason
    assert info.value.t == pytest.approx(t + 1e-3)
    assert "diverged at t = 0.0110 s" in str(info.value)
    np.testing.assert_array_equal(sim.q, q)
    np.testing.assert_array_equal(sim.dq, dq)
    assert sim.t == t


def test_absurd_torque_trips_the_velocity_or_acceleration_guard(robot):
    sim = Simulator(robot, SimOptions(saturate=False), Q_INSIDE)
    with pytest.raises(Diverged) as info:
        for _ in range(100):
            sim.step(np.full(7, 1e6))
    assert "exceeds the guard" in info.value.reason
    assert np.all(np.isfinite(sim.q)) and np.all(np.isfinite(sim.dq))
    assert np.abs(sim.dq).max() <= sim.options.max_velocity


@pytest.mark.parametrize("saturate", [True, False])
def test_absurd_gains_stop_the_run_with_reason_time_and_a_finite_partial_log(saturate):
    result = Runner(Scenario(controller="pd", robot="iiwa14-course", dt=1e-3, gains={"P": 1e9, "D": 0.0},
                             saturate=saturate)).run()
    assert result.diverged
    out = result.to_json()
    assert out["diverged"] is True and out["diverged_reason"] and out["diverged_at_s"] > 0.0
    assert out["diverged_at_s"] < 0.1
    log = result.log.as_dict()
    assert 0 < len(result.log) <= round(out["diverged_at_s"] / 1e-3)
    for name, column in log.items():
        assert np.all(np.isfinite(column)), name
    assert math.isfinite(result.metrics["final_error_m"])


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # the margin's finite differences of inf
@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_controller_returning_non_finite_torque_is_caught_before_it_reaches_the_log(monkeypatch, bad):
    runner = Runner(Scenario(controller="pd", robot="iiwa14-course", dt=1e-3, engine="python"))  # saturation on
    compute = runner.controller.compute
    monkeypatch.setattr(runner.controller, "compute",
                        lambda t, q, dq: compute(t, q, dq) + (bad if t >= 0.5 else 0.0))
    result = runner.run()
    assert result.diverged
    assert "non-finite torque" in runner.diverged.reason
    assert runner.diverged.t == pytest.approx(0.5)
    assert len(result.log) == 500
    assert all(np.all(np.isfinite(c)) for c in result.log.as_dict().values())


# -- sub-steps -----------------------------------------------------------------------------

def test_substeps_match_the_same_number_of_shorter_steps(robot):
    """With nothing held but a zero torque, 4 sub-steps of 1 ms = 4 steps of 0.25 ms."""
    free = {"gravity_comp": False, "saturate": False, "joint_limits": "ignore"}
    coarse = Simulator(robot, SimOptions(dt=1e-3, substeps=4, **free), Q_INSIDE)
    fine = Simulator(robot, SimOptions(dt=2.5e-4, **free), Q_INSIDE)
    for _ in range(200):
        coarse.step(np.zeros(7))
    for _ in range(800):
        fine.step(np.zeros(7))
    assert coarse.t == pytest.approx(fine.t)
    np.testing.assert_allclose(coarse.q, fine.q, atol=1e-9)
    np.testing.assert_allclose(coarse.dq, fine.dq, atol=1e-8)


def test_substeps_bring_a_held_torque_run_closer_to_the_fine_solution(robot):
    """A PD torque held for 1 ms: sub-steps only refine the physics, so they land near an
    RK4 reference with the same 1 ms hold, and nearer than a single step does."""
    def run(substeps, integrator="semi_implicit_euler"):
        sim = Simulator(robot, SimOptions(dt=1e-3, substeps=substeps, integrator=integrator), Q_INSIDE)
        target = Q_INSIDE + 0.2
        for _ in range(300):
            sim.step(20.0 * (target - sim.q) - 0.5 * sim.dq)
        return sim.q

    reference = run(8, "rk4")
    err = {n: np.abs(run(n) - reference).max() for n in (1, 4)}
    assert err[4] < 0.5 * err[1]
    assert err[1] < 1e-2  # roughly the same motion either way


def test_external_force_none_and_zero_give_the_same_motion(robot):
    a = Simulator(robot, SimOptions(), Q_INSIDE)
    b = Simulator(robot, SimOptions(), Q_INSIDE)
    for _ in range(50):
        a.step(np.full(7, 0.5))
        b.step(np.full(7, 0.5), np.zeros(3))
    np.testing.assert_allclose(a.q, b.q, atol=1e-14)


def test_energy_is_kinetic_plus_potential(robot):
    dq = np.linspace(-0.5, 0.5, 7)
    sim = Simulator(robot, SimOptions(), Q_INSIDE, dq)
    kinetic = 0.5 * dq @ robot.mass_matrix(Q_INSIDE) @ dq
    sim_rest = Simulator(robot, SimOptions(), Q_INSIDE)
    assert sim.energy() - sim_rest.energy() == pytest.approx(kinetic, rel=1e-12)
    # Potential: lifting the arm's mass raises it by m·g·Δz_com.
    high = Simulator(robot, SimOptions(), np.zeros(7)).energy()
    assert high > sim_rest.energy()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_run_stopped_at_its_first_tick_has_metrics_and_exports(monkeypatch):
    """A non-finite torque at t = 0 leaves an empty log: metrics say "nothing measured"
    (null) instead of crashing, and the bundle (session, log, report) is still written."""
    from kuka_core.export import export_bundle, run_object

    runner = Runner(Scenario(controller="pd", duration=1.0, engine="python"))
    monkeypatch.setattr(runner.controller, "compute", lambda t, q, dq: np.full(7, math.nan))
    result = runner.run()
    assert result.diverged and len(result.log) == 0
    assert result.metrics["final_error_m"] is None and result.metrics["error_at_goal_m"] == [None, None]
    files = export_bundle(result)
    assert files["log.csv"].count(b"\n") == 1  # the header only
    assert run_object(result)["diverged_at_s"] == 0.0
