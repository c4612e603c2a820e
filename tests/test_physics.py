"""Physics checked against an independent engine (MuJoCo, same URDF) and against physics
itself (energy conservation, dissipation, work, equilibrium, the response to a push).

Measured here (pin 4.1, mujoco 4.0.1), which is where the bounds below come from:
- ABA vs MuJoCo qacc on random states: ≤ 1e-13 relative; M and bias forces ≤ 4e-15.
- Energy error max|E − E0| over 5 s at dt = 1 ms, zero torque, nothing but the arm:
  semi-implicit Euler 1.9e-4 J (iiwa14, zero g), 6.2e-5 J (course, zero g),
  2.6e-4 J (iiwa14 hanging), 1.3e-2 J (course hanging: its wrist swings at ~13 rad/s);
  RK4 ≤ 3e-10 J in every case. Halving dt halves the Euler error (first order).
- A free fall from an upright pose whips the wrist to 40–100 rad/s within 0.6 s in
  MuJoCo as in kuka-lab (physical, the wrist's inertia is tiny); semi-implicit Euler at
  1 ms cannot resolve that (errors of several J), so the energy cases here are a gentle
  motion in zero gravity and a swing about the hanging pose (joint limits ignored).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from kuka_core.robot import MODELS_DIR, ROBOTS, Robot, available_robots, load_robot
from kuka_core.sim import SimOptions, Simulator

# The bundled URDFs (MuJoCo loads these files as they are; the energy bounds are theirs);
# the checks that need no bound per arm run on every available robot (`any_robot`).
# iiwa14-course-exact is the course's own file (`proxy`: limits and meshes borrowed from
# iiwa14-course); it declares no joint damping, so the damping check runs on the others and
# `test_the_damping_switch_changes_nothing_on_an_arm_without_damping` covers it.
ROBOT_NAMES = [name for name, spec in ROBOTS.items() if spec.bundled]
# (robot, rotor inertia): the iiwa14 as shipped (rotor inertia on), links only, the course's arm.
MODEL_CASES = [("iiwa14", True), ("iiwa14", False), ("iiwa14-course", False)]
# MuJoCo's URDF importer: keep every link as its own body and the inertias as written.
MUJOCO_COMPILER = '<mujoco><compiler discardvisual="true" balanceinertia="false" fusestatic="false"/></mujoco>'

Q_INSIDE = np.array([0.3, 0.5, -0.2, -1.0, 0.4, 0.6, 0.1])  # well inside every limit
DQ_GENTLE = 0.2 * np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])
Q_HANGING = np.array([0.0, np.pi, 0.0, 0.0, 0.0, 0.0, 0.0])  # stable equilibrium (beyond joint 2's limit)


@pytest.fixture(scope="module", params=ROBOT_NAMES)
def robot(request) -> Robot:
    return load_robot(request.param, with_visuals=False)


@pytest.fixture(scope="module", params=available_robots())
def any_robot(request) -> Robot:
    return load_robot(request.param, with_visuals=False)


def mujoco_model(name: str, armature: np.ndarray | None = None):
    """The same URDF in MuJoCo, with nothing MuJoCo adds that Pinocchio's ABA lacks, and
    `armature` (MuJoCo's dof_armature: the same I_rotor·N² on M's diagonal) when given."""
    mujoco = pytest.importorskip("mujoco")
    text = (MODELS_DIR / ROBOTS[name].urdf).read_text()
    head = text.index(">", text.index("<robot")) + 1
    model = mujoco.MjModel.from_xml_string(text[:head] + MUJOCO_COMPILER + text[head:])
    # The URDF's <dynamics damping="0.5"/> becomes dof_damping; the simulator applies it
    # only when asked (joint_damping), ABA never.
    model.dof_damping[:] = 0.0
    model.dof_armature[:] = 0.0 if armature is None else armature
    model.dof_frictionloss[:] = 0.0
    # Joint-limit constraints (and contacts; there are no collision geoms) off: ABA has none.
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    return model


@dataclass
class Engines:
    """One robot in both engines: Pinocchio (kuka-lab) and MuJoCo (same URDF)."""

    mujoco: Any
    robot: Robot
    model: Any  # mujoco.MjModel
    data: Any  # mujoco.MjData


@pytest.fixture(params=MODEL_CASES, ids=[f"{n}-{'rotor' if r else 'links'}" for n, r in MODEL_CASES])
def engines(request) -> Engines:
    mujoco = pytest.importorskip("mujoco")
    name, rotor = request.param
    robot = load_robot(name, with_visuals=False, rotor_inertia=rotor)
    assert robot.rotor_inertia == rotor
    model = mujoco_model(name, robot.armature)
    return Engines(mujoco, robot, model, mujoco.MjData(model))


def zero_gravity(robot: Robot) -> Robot:
    model = robot.model.copy()
    model.gravity.linear[:] = 0.0
    return Robot(robot.name, model, robot.ee_frame, robot.urdf_path)


def free_sim(robot: Robot, q0, dq0, integrator: str = "semi_implicit_euler", dt: float = 1e-3, **switches) -> Simulator:
    """The bare arm: no gravity compensation, damping, saturation or limit stops."""
    options: dict[str, Any] = {"dt": dt, "integrator": integrator, "gravity_comp": False, "joint_damping": False, "saturate": False,
               "joint_limits": "ignore"}
    options.update(switches)
    return Simulator(robot, SimOptions(**options), q0, dq0)


def energy_trace(sim: Simulator, seconds: float, tau: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """(E at every tick including the start [J], ticks flagged at a joint limit)."""
    tau = np.zeros(sim.n) if tau is None else tau
    energies = [sim.energy()]
    at_limit = 0
    for _ in range(int(round(seconds / sim.options.dt))):
        at_limit += sim.step(tau).at_limit
        energies.append(sim.energy())
    return np.array(energies), at_limit


# -- MuJoCo: the same URDF, an independent implementation -------------------------------

def test_mujoco_import_maps_joints_bodies_and_inertias_one_to_one(engines):
    mujoco, robot, model, data = engines.mujoco, engines.robot, engines.model, engines.data
    assert (model.nq, model.nv, model.nu) == (robot.nq, robot.nq, 0)
    assert [model.joint(j).name for j in range(model.njnt)] == robot.joint_names
    assert list(model.jnt_qposadr) == list(range(robot.nq)) and list(model.jnt_dofadr) == list(range(robot.nq))
    np.testing.assert_array_equal(model.jnt_axis, np.tile([0.0, 0.0, 1.0], (robot.nq, 1)))
    np.testing.assert_array_equal(model.opt.gravity, robot.model.gravity.linear)
    np.testing.assert_array_equal(model.jnt_range, np.column_stack([robot.q_lower, robot.q_upper]))
    for j in range(1, robot.model.njoints):  # moving bodies: mass, CoM, principal moments
        body = model.body(robot.model.names[j].replace("joint", "link"))
        inertia = robot.model.inertias[j]
        assert model.body_mass[body.id] == pytest.approx(inertia.mass, rel=1e-12)
        np.testing.assert_allclose(model.body_ipos[body.id], inertia.lever, atol=1e-12)
        np.testing.assert_allclose(np.sort(model.body_inertia[body.id]), np.sort(np.linalg.eigvalsh(inertia.inertia)),
                                   rtol=1e-9, atol=1e-12)
    # Same frames everywhere: every body placement at a generic pose.
    data.qpos[:] = Q_INSIDE
    mujoco.mj_forward(model, data)
    pin.framesForwardKinematics(robot.model, robot.data, Q_INSIDE)
    for b in range(1, model.nbody):
        frame = robot.data.oMf[robot.model.getFrameId(model.body(b).name)]
        np.testing.assert_allclose(data.xpos[b], frame.translation, atol=1e-12)
        np.testing.assert_allclose(data.xmat[b].reshape(3, 3), frame.rotation, atol=1e-12)


def test_aba_mass_matrix_and_bias_match_mujoco_on_random_states(engines):
    mujoco, robot, model, data = engines.mujoco, engines.robot, engines.model, engines.data
    rng = np.random.default_rng(2024)
    M_mj = np.zeros((robot.nq, robot.nq))
    worst = {"ddq": 0.0, "M": 0.0, "bias": 0.0}
    for _ in range(50):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        dq = rng.uniform(-2.0, 2.0, robot.nq)
        tau = rng.uniform(-robot.tau_max, robot.tau_max)
        data.qpos[:], data.qvel[:], data.qfrc_applied[:] = q, dq, tau
        mujoco.mj_forward(model, data)
        ddq = pin.aba(robot.model, robot.data, q, dq, tau)
        mujoco.mj_fullM(model, data, M_mj)
        M = robot.mass_matrix(q)
        h = robot.nonlinear_effects(q, dq)
        worst["ddq"] = max(worst["ddq"], np.linalg.norm(data.qacc - ddq) / np.linalg.norm(ddq))
        worst["M"] = max(worst["M"], np.linalg.norm(M_mj - M) / np.linalg.norm(M))
        worst["bias"] = max(worst["bias"], np.linalg.norm(data.qfrc_bias - h) / np.linalg.norm(h))
    assert worst["ddq"] < 1e-12, worst  # the model issue's bound, with the rotor switch on and off
    assert worst["M"] < 1e-12, worst
    assert worst["bias"] < 1e-12, worst


@pytest.mark.parametrize("integrator, mj_integrator", [("semi_implicit_euler", "mjINT_EULER"), ("rk4", "mjINT_RK4")])
def test_free_fall_trajectory_matches_mujoco_integrator(engines, integrator, mj_integrator):
    """0.3 s of a free fall (wrist already at ~6 rad/s): same integration scheme, same states."""
    mujoco, robot, model, data = engines.mujoco, engines.robot, engines.model, engines.data
    model.opt.integrator = getattr(mujoco.mjtIntegrator, mj_integrator)
    model.opt.timestep = 1e-3
    dq0 = np.full(robot.nq, 0.1)
    data.qpos[:], data.qvel[:] = Q_INSIDE, dq0
    sim = free_sim(robot, Q_INSIDE, dq0, integrator)
    for _ in range(300):
        mujoco.mj_step(model, data)
        sim.step(np.zeros(robot.nq))
    assert np.abs(sim.dq).max() > 2.0  # a real motion, not a test at rest (2.2 rad/s with rotor inertia)
    np.testing.assert_allclose(sim.q, data.qpos, atol=1e-9)
    np.testing.assert_allclose(sim.dq, data.qvel, atol=1e-8)


def test_external_force_torque_is_jacobian_transpose_like_mujoco_apply_ft(engines):
    mujoco, robot, model, data = engines.mujoco, engines.robot, engines.model, engines.data
    sim = free_sim(robot, Q_INSIDE, np.zeros(robot.nq))
    ee = model.body("ee").id
    rng = np.random.default_rng(7)
    for _ in range(10):
        q = rng.uniform(robot.q_lower, robot.q_upper)
        force = rng.uniform(-50.0, 50.0, 3)
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        tau_mj = np.zeros(robot.nq)
        mujoco.mj_applyFT(model, data, force, np.zeros(3), data.xpos[ee], ee, tau_mj)
        np.testing.assert_allclose(sim.external_torque(q, force), tau_mj, atol=1e-12)


# -- energy ---------------------------------------------------------------------------------

# max|E − E0| [J] over 5 s at 1 ms for semi-implicit Euler, ~2.5× the measured value.
EULER_ENERGY_BOUND_J = {("iiwa14", "zero_g"): 5e-4, ("iiwa14-course", "zero_g"): 2e-4,
                        ("iiwa14", "hanging"): 7e-4, ("iiwa14-course", "hanging"): 3e-2,
                        # measured 6.2e-5 and 1.3e-2 J (the course's file: iiwa14-course's links, its CoM unrounded)
                        ("iiwa14-course-exact", "zero_g"): 1.5e-4, ("iiwa14-course-exact", "hanging"): 3e-2}
RK4_ENERGY_BOUND_J = 1e-9


def _case(robot: Robot, case: str) -> tuple[Robot, np.ndarray, np.ndarray]:
    if case == "zero_g":
        return zero_gravity(robot), Q_INSIDE, DQ_GENTLE
    return robot, Q_HANGING, np.full(robot.nq, 0.3)


@pytest.mark.parametrize("case", ["zero_g", "hanging"])
def test_energy_error_per_integrator_is_bounded_and_rk4_far_smaller(robot, case):
    arm, q0, dq0 = _case(robot, case)
    E_euler, limits = energy_trace(free_sim(arm, q0, dq0, "semi_implicit_euler"), 5.0)
    E_rk4, _ = energy_trace(free_sim(arm, q0, dq0, "rk4"), 5.0)
    err_euler = np.abs(E_euler - E_euler[0]).max()
    err_rk4 = np.abs(E_rk4 - E_rk4[0]).max()
    if case == "zero_g":
        assert limits == 0  # the motion stays inside the joint limits
        assert E_euler[0] > 0.1  # enough kinetic energy for the test to mean something
    assert err_euler < EULER_ENERGY_BOUND_J[(robot.name, case)], err_euler
    assert err_rk4 < RK4_ENERGY_BOUND_J, err_rk4
    assert err_rk4 < 1e-4 * err_euler


def test_semi_implicit_euler_energy_error_is_first_order_in_dt(robot):
    arm, q0, dq0 = _case(robot, "zero_g")
    errors = []
    for dt in (1e-3, 5e-4):
        E, _ = energy_trace(free_sim(arm, q0, dq0, dt=dt), 5.0)
        errors.append(np.abs(E - E[0]).max())
    assert 1.6 < errors[0] / errors[1] < 2.5, errors


@pytest.mark.parametrize("integrator", ["semi_implicit_euler", "rk4"])
def test_viscous_damping_dissipates_energy_monotonically_as_much_as_it_removes(robot, integrator):
    """dE/dt = −q̇ᵀDq̇ with zero torque: E never rises, and the drop equals ∫q̇ᵀDq̇ dt."""
    if not robot.damping.any():
        pytest.skip(f"{robot.name}'s URDF declares no joint damping (checked by the test after this one)")
    dt = 1e-3
    sim = free_sim(robot, Q_HANGING, np.full(robot.nq, 0.5), integrator, dt=dt, joint_damping=True)
    energies, dissipated, dq_prev = [sim.energy()], 0.0, sim.dq.copy()
    for _ in range(5000):
        sim.step(np.zeros(robot.nq))
        energies.append(sim.energy())
        # trapezoid rule on the dissipated power q̇ᵀDq̇
        dissipated += 0.5 * dt * (dq_prev @ (robot.damping * dq_prev) + sim.dq @ (robot.damping * sim.dq))
        dq_prev = sim.dq.copy()
    energies = np.array(energies)
    assert np.diff(energies).max() < 0.0  # measured: every step loses ≥ 3e-6 J
    assert energies[0] - energies[-1] > 0.1
    rel = abs((energies[0] - energies[-1]) - dissipated) / dissipated
    assert rel < (1e-3 if integrator == "rk4" else 1e-2), rel  # measured 8e-5 / 2.4e-3


def test_the_damping_switch_changes_nothing_on_an_arm_without_damping():
    """The course's own URDF declares damping 0 on every joint: the switch must add nothing
    (and the arm, unforced, keeps its energy to the integrator's error, as in the test above)."""
    robot = load_robot("iiwa14-course-exact", with_visuals=False)
    assert not robot.damping.any()
    damped, free = (free_sim(robot, Q_HANGING, np.full(robot.nq, 0.5), "rk4", joint_damping=on) for on in (True, False))
    for _ in range(2000):
        damped.step(np.zeros(robot.nq))
        free.step(np.zeros(robot.nq))
    np.testing.assert_array_equal(damped.dq, free.dq)
    assert np.abs(damped.dq).max() > 0.1 and abs(damped.energy() - free_sim(robot, Q_HANGING, np.full(robot.nq, 0.5)).energy()) < 1e-8


def test_work_of_a_constant_torque_is_the_energy_gained(robot):
    """Work–energy: with τ constant, E(T) − E(0) = τᵀ(q(T) − q(0)) (RK4, 1 s)."""
    tau = np.array([1.0, -2.0, 1.0, 1.0, -0.2, 0.05, 0.005])
    sim = free_sim(robot, Q_HANGING, np.zeros(robot.nq), "rk4")
    E0, q0 = sim.energy(), sim.q.copy()
    for _ in range(1000):
        sim.step(tau)
    work = tau @ (sim.q - q0)
    assert abs(work) > 0.3  # a real motion (0.43 J on the rotor-loaded iiwa14, more links only)
    assert sim.energy() - E0 == pytest.approx(work, rel=1e-5)  # measured 1e-7


# -- equilibrium and a push ----------------------------------------------------------------

@pytest.mark.parametrize("pose", ["home", "posture", "bent", "random"])
def test_gravity_compensation_holds_the_arm_still_for_10_s(any_robot, pose):
    robot = any_robot
    mid, span = 0.5 * (robot.q_lower + robot.q_upper), robot.q_upper - robot.q_lower
    q0 = {"home": robot.home(), "posture": robot.default_posture(), "bent": mid + 0.3 * (robot.q_upper - mid),
          "random": robot.random_q(np.random.default_rng(3))}[pose]
    # Off the limit stops (panda's home is on joint 4's): the test is about gravity, not contact.
    q0 = np.clip(q0, robot.q_lower + 0.05 * span, robot.q_upper - 0.05 * span)
    sim = Simulator(robot, SimOptions(dt=1e-3, gravity_comp=True), q0)
    zero = np.zeros(robot.nq)
    for _ in range(10_000):
        flags = sim.step(zero)
        assert not flags.saturated and not flags.at_limit
    assert sim.t == pytest.approx(10.0)
    assert np.abs(sim.q - q0).max() < 1e-6
    assert np.abs(sim.dq).max() < 1e-6


def test_constant_ee_force_accelerates_the_ee_along_the_force(any_robot):
    """At rest with gravity compensated: ẍ = J M⁻¹ Jᵀ f, so ẍ·f = fᵀΛ⁻¹f > 0, and the ee
    keeps moving along f for the first instants."""
    robot = any_robot
    q0 = robot.clamp(robot.default_posture())
    force = np.array([0.0, 20.0, -10.0])
    sim = Simulator(robot, SimOptions(dt=1e-3, gravity_comp=True), q0)
    x0 = robot.ee_position(q0)
    sim.step(np.zeros(robot.nq), force)
    J = robot.position_jacobian(q0)
    xdd = J @ sim.ddq
    np.testing.assert_allclose(sim.ddq, np.linalg.solve(robot.mass_matrix(q0), J.T @ force), rtol=1e-9, atol=1e-9)
    assert xdd @ force > 0.0
    for _ in range(49):
        sim.step(np.zeros(robot.nq), force)
    assert (robot.ee_position(sim.q) - x0) @ force > 0.0


def test_push_through_the_simulator_matches_mujoco_with_the_same_force(engines):
    """The whole path (gravity comp + Jᵀf + ABA) vs MuJoCo with mj_applyFT at the ee."""
    mujoco, robot, model, data = engines.mujoco, engines.robot, engines.model, engines.data
    q0, dq0 = Q_INSIDE, 0.3 * DQ_GENTLE
    force = np.array([15.0, -5.0, 30.0])
    sim = Simulator(robot, SimOptions(dt=1e-3, gravity_comp=True), q0, dq0)
    sim.step(np.zeros(robot.nq), force)
    data.qpos[:], data.qvel[:] = q0, dq0
    mujoco.mj_forward(model, data)
    ee = model.body("ee").id
    qfrc = np.zeros(robot.nq)
    mujoco.mj_applyFT(model, data, force, np.zeros(3), data.xpos[ee], ee, qfrc)
    data.qfrc_applied[:] = qfrc + robot.gravity(q0)
    mujoco.mj_forward(model, data)
    np.testing.assert_allclose(sim.ddq, data.qacc, rtol=1e-9, atol=1e-9)
