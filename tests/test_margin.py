"""The stability margin that sees every gain: dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)) < 2.

Checked against the closed form on one joint (a single revolute joint about the vertical,
so gravity does not act: M = I is a constant), against the divergence the simulator
actually shows on both sides of the bound (P and D sweeps, both integrators), and against
the observed behaviour of the course's gains and of P = 1e9 at 1 ms on the iiwa.

One mode with stiffness k and damping d per unit inertia, torque held over dt:
- semi-implicit Euler: stable ⇔ 0 < dt·d + dt²·k/2 < 2 (and k > 0, d ≥ 0) — the margin;
- RK4 (exact for a held torque on a double integrator): stable ⇔ dt·k/2 < d and dt·d < 2.
"""

from __future__ import annotations

import numpy as np
import pytest

from kuka_core import Runner, Scenario
from kuka_core.controllers import make_controller
from kuka_core.robot import load_urdf
from kuka_core.sim import Diverged, SimOptions, Simulator
from kuka_core.stability import GROWTH_UNSTABLE, growth_rate, stability_margin, tick_map

INERTIA = 0.01  # kg·m² about the joint axis
DT = 1e-3

ONE_JOINT_URDF = f"""<?xml version="1.0"?>
<robot name="one_joint">
  <link name="base"><inertial><mass value="1"/><inertia ixx="1" iyy="1" izz="1" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="arm"><inertial><origin xyz="0 0 0"/><mass value="1"/>
    <inertia ixx="0.01" iyy="0.01" izz="{INERTIA}" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="arm"/><axis xyz="0 0 1"/>
    <limit lower="-100" upper="100" effort="1e12" velocity="1e6"/></joint>
  <link name="ee"/>
  <joint name="ee_joint" type="fixed"><parent link="arm"/><child link="ee"/><origin xyz="0.1 0 0"/></joint>
</robot>
"""


@pytest.fixture(scope="module")
def one_joint(tmp_path_factory):
    path = tmp_path_factory.mktemp("urdf") / "one_joint.urdf"
    path.write_text(ONE_JOINT_URDF)
    return load_urdf(path, "ee", "one_joint", with_visuals=False)


def pd_margin(robot, P: float, D: float, dt: float = DT) -> float:
    ctrl = make_controller("pd", robot, {"P": P, "D": D})
    q = np.zeros(1)
    ctrl.hold(0.0, q)
    return stability_margin(ctrl, robot.mass_matrix(q), 0.0, q, np.zeros(1), dt)


def grows(robot, P: float, D: float, integrator: str, steps: int = 4000) -> bool:
    """Whether a 0.01 rad (and 0.01 rad/s) offset grows under the held PD (the guard
    tripping at 1e100 counts as growth)."""
    ctrl = make_controller("pd", robot, {"P": P, "D": D})
    ctrl.hold(0.0, np.zeros(1))
    sim = Simulator(robot, SimOptions(dt=DT, integrator=integrator, gravity_comp=False, saturate=False,
                                      joint_limits="ignore", max_velocity=1e100, max_acceleration=1e100),
                    q0=np.array([0.01]), dq0=np.array([0.01]))
    try:
        for _ in range(steps):
            sim.advance(ctrl.compute(sim.t, sim.q, sim.dq))
    except Diverged:
        return True
    return abs(sim.q[0]) > 0.1 or abs(sim.dq[0]) > 10.0


@pytest.mark.parametrize("P, D", [(0.0, 2.0), (100.0, 2.0), (1e4, 0.5), (3e4, 5.0), (1e5, 1.0)])
def test_margin_on_one_joint_is_the_closed_form(one_joint, P, D):
    closed = DT * (D + 0.5 * DT * P) / INERTIA
    assert pd_margin(one_joint, P, D) == pytest.approx(closed, rel=1e-6)


@pytest.mark.parametrize("P", [0.0, 1e3, 1e4, 3e4])
def test_semi_implicit_euler_diverges_exactly_past_margin_2_in_a_d_sweep(one_joint, P):
    # D at the bound: dt·(D + dt·P/2)/I = 2.
    D_bound = 2.0 * INERTIA / DT - 0.5 * DT * P
    for factor, unstable in ((0.9, False), (1.1, True)):
        D = factor * D_bound
        margin = pd_margin(one_joint, P, D)
        assert (margin >= 2.0) == unstable
        assert grows(one_joint, P, D, "semi_implicit_euler") == unstable, (P, D, margin)


@pytest.mark.parametrize("D", [0.5, 5.0])
def test_semi_implicit_euler_diverges_exactly_past_margin_2_in_a_p_sweep(one_joint, D):
    P_bound = (2.0 * INERTIA / DT - D) * 2.0 / DT
    for factor, unstable in ((0.9, False), (1.1, True)):
        P = factor * P_bound
        assert (pd_margin(one_joint, P, D) >= 2.0) == unstable
        assert grows(one_joint, P, D, "semi_implicit_euler") == unstable, (P, D)


def test_velocity_only_margin_missed_the_stiffness(one_joint):
    """The old number dt·λmax(M⁻¹D) sees 0.2 here; the held stiffness makes it 2.2."""
    P, D = 4e4, 2.0
    assert pytest.approx(0.2) == DT * D / INERTIA
    assert pd_margin(one_joint, P, D) == pytest.approx(2.2, rel=1e-6)
    assert grows(one_joint, P, D, "semi_implicit_euler")


@pytest.mark.parametrize("P, D, stable", [
    (1e3, 10.0, True),     # dt·P/2 = 0.5 < D = 10 < 2/dt·I = 20
    (1e3, 21.0, False),    # dt·D/I = 2.1 ≥ 2
    (4e4, 10.0, False),    # dt·P/2 = 20 > D: too little damping for that stiffness
    (3e4, 19.0, True),     # dt·P/2 = 15 < 19 < 20 (semi-implicit Euler: margin 3.4, unstable)
])
def test_rk4_bound_is_dt_k_over_2_below_d_below_2_over_dt(one_joint, P, D, stable):
    k, d = P / INERTIA, D / INERTIA
    assert (DT * k / 2 < d < 2 / DT) == stable
    assert grows(one_joint, P, D, "rk4") == (not stable)


# -- the iiwa ------------------------------------------------------------------------------------

def test_p_1e9_at_1_ms_reads_unstable_and_diverges():
    runner = Runner(Scenario(robot="iiwa14", controller="pd", gains={"P": 1e9}, dt=1e-3, duration=1.0))
    assert runner.margin > 2.0  # (the velocity-only margin read 1.21 here)
    result = runner.run()
    assert result.diverged and result.metrics["max_stability_margin"] > 2.0


@pytest.mark.parametrize("rotor, unstable", [(False, True), (True, False)])
def test_course_pd_margin_predicts_what_the_run_does(rotor, unstable):
    result = Runner(Scenario(robot="iiwa14", controller="pd", gains={"P": 100.0, "D": 2.0}, dt=1e-3,
                             rotor_inertia=rotor)).run()
    assert result.diverged == unstable
    assert (result.metrics["max_stability_margin"] >= 2.0) == unstable


def test_automatic_period_shortens_for_a_stiff_gain_the_old_margin_missed():
    # P = 1e7 (D the default): dt·D/M ≈ 0.04 at 1 ms, dt²P/2M ≈ 4.3 is not small.
    runner = Runner(Scenario(robot="iiwa14", controller="pd", gains={"P": 1e7}))
    assert runner.dt < 1e-3
    assert runner.margin <= 1.2 + 1e-9


# -- the growth rate: the linearised tick over (q, q̇, law state) ----------------------------

def test_growth_rate_flags_the_integral_instability_the_margin_misses_before_10_mm():
    """pid with P = 100, I = 200, D = 2 on iiwa14-course: per joint m s³ + D s² + P s + I has
    a right-half-plane root where m > D·P/I = 1 kg·m² (the shoulder), a continuous-time
    instability the sampled-control margin cannot see. The growth rate must say so before
    the tracking error ‖x_des − x‖ passes 10 mm."""
    runner = Runner(Scenario(controller="pid", robot="iiwa14-course", dt=1e-3, duration=30.0,
                             gains={"P": 100.0, "I": 200.0, "D": 2.0, "tau_i_max": 1e6}))
    result = runner.run()
    err = np.linalg.norm(runner.log.column("x_des") - runner.log.column("x"), axis=1)
    t = runner.log.column("t")
    assert err.max() > 0.1  # it really drifts away (measured: see the docs' figure)
    t_10mm = float(t[np.argmax(err > 0.01)])
    warned = [w for w in runner.warnings if "grows" in w]
    assert warned, runner.warnings
    t_warned = float(warned[0].split("t = ")[1].split(" s")[0])
    assert t_warned < t_10mm, (t_warned, t_10mm)
    assert result.metrics["max_growth_rate_per_s"] > GROWTH_UNSTABLE
    assert result.metrics["max_stability_margin"] < 2.0  # the margin alone says "stable"


def test_growth_rate_is_negative_for_pid_s_defaults_and_not_taken_for_a_pure_law():
    """A stable loop decays: pid's defaults on iiwa14 hold the growth rate below zero; pd
    (no state) leaves it to the margin: None, null in the JSON."""
    runner = Runner(Scenario(controller="pid", goals=[[0.6, 0.2, 0.7]], segment_time=0.5, duration=0.6))
    assert runner.growth_rate < 0.0, runner.growth_rate
    runner.run()
    assert runner.max_growth_rate < 0.0 and not any("grows" in w for w in runner.warnings)
    pd = Runner(Scenario(controller="pd", goals=[[0.6, 0.2, 0.7]], segment_time=0.5, duration=0.6)).run()
    assert pd.metrics["max_growth_rate_per_s"] is None


def test_growth_rate_of_a_pure_pd_joint_is_the_log_of_its_step_map_s_spectral_radius():
    """One joint, k = P/m, d = D/m: the tick map's eigenvalues are the closed form's."""
    K, D, M, dt = np.array([[400.0]]), np.array([[4.0]]), np.array([[0.01]]), 1e-3
    k, d = 400.0 / 0.01, 4.0 / 0.01
    A = np.array([[1 - dt * dt * k, dt * (1 - dt * d)], [-dt * k, 1 - dt * d]])
    rho = np.abs(np.linalg.eigvals(A)).max()
    assert growth_rate(K, D, M, dt) == pytest.approx(np.log(rho) / dt, rel=1e-12)
    assert np.allclose(tick_map(K, D, M, dt), A)


@pytest.mark.skipif(not __import__("kuka_core").native.available(), reason="needs the compiled engine")
@pytest.mark.parametrize("case", [
    {"controller": "pd"},
    {"controller": "impedance", "events": [{"step": 777, "kind": "dt", "data": {"dt": 0.002}}]},
    # D raised mid-run at 10 ms: the margin crosses 2 at the update after the event (t = 0.6 s),
    # inside what is now one block, and the chatter stop quotes the margin of that update.
    {"controller": "pd", "dt": 0.01, "events": [{"step": 55, "kind": "gains", "data": {"D": 400.0}}]},
])
def test_margins_taken_inside_a_block_are_those_of_the_tick_by_tick_run(case):
    """A compiled law without state has its margins taken by the engine inside a block (one
    engine call per event for a headless run). Its margin column, largest margin, warnings
    and stop are bit for bit those of the same run ticked one by one, where every margin is
    the Python-side call between ticks."""
    from kuka_core import engines

    calls = []
    original = engines.NativeEngine.run

    def counted(self, n, *args, **kwargs):
        calls.append(n)
        return original(self, n, *args, **kwargs)

    engines.NativeEngine.run = counted
    try:
        whole = Runner(Scenario(**case)).run().runner
    finally:
        engines.NativeEngine.run = original
    one_by_one = Runner(Scenario(**case))
    while not one_by_one.done:
        one_by_one.tick()
    assert whole.log.margin_marks == one_by_one.log.margin_marks
    assert len(whole.log.margin_marks) > 3
    assert whole.max_margin == one_by_one.max_margin
    assert whole.warnings == one_by_one.warnings
    assert (whole.diverged is None) == (one_by_one.diverged is None)
    if whole.diverged is not None:
        assert whole.diverged.reason == one_by_one.diverged.reason
        assert "3.46 ≥ 2" in whole.diverged.reason
        assert any("at t = 0.600 s" in w for w in whole.warnings)
    assert np.array_equal(whole.log.column("q"), one_by_one.log.column("q"))
    assert len(calls) == len(case.get("events", [])) + 1  # one block per event, none per margin


def test_an_engine_without_margins_inside_refuses_to_take_them():
    """The Python engine (and a law with state on the compiled one) take their margins in
    Python between blocks: asking the block to take them is a usage error, not a silent skip."""
    runner = Runner(Scenario(controller="pd", engine="python", dt=1e-3))
    with pytest.raises(ValueError, match="takes no margins inside a block"):
        runner.backend.run(10, runner.controller, None, runner.margin, 200, 100, 50, runner.dt)
    if __import__("kuka_core").native.available():
        pid = Runner(Scenario(controller="pid", engine="native"))
        assert not pid.backend.takes_margins(pid.controller)
        with pytest.raises(ValueError, match="taken in Python"):
            pid.backend.run(10, pid.controller, None, pid.margin, 200, 100, 50, pid.dt)
