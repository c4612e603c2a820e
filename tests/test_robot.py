"""Robot model: kinematics checked by hand, dynamics checked against their definitions."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from kuka_core.ik import solve_ik_nullspace
from kuka_core.robot import ROBOTS, available_robots, load_robot

PI = np.pi
SHOULDER = np.array([0.0, 0.0, 0.36])  # 0.1575 + 0.2025
UPPER_ARM = 0.42  # 0.2045 + 0.2155 (shoulder → elbow)
FOREARM = 0.40  # 0.1845 + 0.2155 (elbow → wrist)
HAND = 0.121  # 0.081 + 0.04 (wrist → ee)

# The kinematic table of docs/robot.md, typed in again here (origin xyz, origin rpy) so the
# hand-made FK below shares nothing with the URDF generator.
TABLE = [
    ((0, 0, 0.1575), (0, 0, 0)),
    ((0, 0, 0.2025), (PI / 2, 0, PI)),
    ((0, 0.2045, 0), (PI / 2, 0, PI)),
    ((0, 0, 0.2155), (PI / 2, 0, 0)),
    ((0, 0.1845, 0), (-PI / 2, PI, 0)),
    ((0, 0, 0.2155), (PI / 2, 0, 0)),
    ((0, 0.081, 0), (-PI / 2, PI, 0)),
]
EE_OFFSET = np.array([0.0, 0.0, 0.04])


def rot_x(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def rot_axis(axis: np.ndarray, a: float) -> np.ndarray:
    """Rodrigues: rotation by angle a about the unit vector `axis`."""
    k = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF convention: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


def hand_fk(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """(ee position, ee rotation, joint origins, joint axes) from the table, numpy only."""
    R, p = np.eye(3), np.zeros(3)
    origins, axes = [], []
    for (xyz, angles), qi in zip(TABLE, q, strict=True):
        p = p + R @ np.array(xyz, float)
        R = R @ rpy(*angles)
        origins.append(p.copy())
        axes.append(R[:, 2].copy())
        R = R @ rot_z(qi)
    return p + R @ EE_OFFSET, R, origins, axes


def random_qs(robot, n: int, seed: int) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [robot.random_q(rng) for _ in range(n)]


# --- forward kinematics -------------------------------------------------------------------

def test_home_pose_is_straight_up_at_1_301_m(iiwa):
    pos, rot = iiwa.fk(np.zeros(7))
    np.testing.assert_allclose(pos, [0.0, 0.0, 1.301], atol=1e-9)
    np.testing.assert_allclose(rot, np.eye(3), atol=1e-9)


def test_hand_fk_agrees_with_the_table_sum_at_home():
    # Guards the hand FK itself: the link lengths along the straight arm add up.
    pos, _, _, _ = hand_fk(np.zeros(7))
    np.testing.assert_allclose(pos, [0, 0, 0.1575 + 0.2025 + 0.2045 + 0.2155 + 0.1845 + 0.2155 + 0.081 + 0.04],
                               atol=1e-12)


def test_q2_quarter_turn_tips_the_arm_horizontal_along_x(iiwa):
    # Joint 2 frame: Rz(π)Rx(π/2) maps z to +y, so joint 2 turns about world +y; the straight
    # arm above the shoulder (0.941 m along +z) turns by Ry(π/2) onto +x.
    axis2 = rpy(PI / 2, 0, PI) @ np.array([0, 0, 1.0])
    np.testing.assert_allclose(axis2, [0, 1, 0], atol=1e-12)
    expected = SHOULDER + rot_y(PI / 2) @ np.array([0, 0, UPPER_ARM + FOREARM + HAND])
    np.testing.assert_allclose(expected, [0.941, 0, 0.36], atol=1e-12)
    q = np.zeros(7)
    q[1] = PI / 2
    np.testing.assert_allclose(iiwa.ee_position(q), expected, atol=1e-9)


def test_q1_then_q2_quarter_turns_point_the_arm_along_y(iiwa):
    # Joint 1 (vertical) turns the horizontal arm of the previous test from +x to +y.
    expected = SHOULDER + rot_z(PI / 2) @ rot_y(PI / 2) @ np.array([0, 0, UPPER_ARM + FOREARM + HAND])
    np.testing.assert_allclose(expected, [0, 0.941, 0.36], atol=1e-12)
    q = np.zeros(7)
    q[0], q[1] = PI / 2, PI / 2
    np.testing.assert_allclose(iiwa.ee_position(q), expected, atol=1e-9)


def test_q4_quarter_turn_bends_the_elbow_toward_minus_x(iiwa):
    # At home the joint 4 axis is z turned by the chain rotations of joints 2, 3, 4.
    axis4 = rpy(PI / 2, 0, PI) @ rpy(PI / 2, 0, PI) @ rpy(PI / 2, 0, 0) @ np.array([0, 0, 1.0])
    np.testing.assert_allclose(axis4, [0, -1, 0], atol=1e-12)
    elbow = SHOULDER + np.array([0, 0, UPPER_ARM])
    expected = elbow + rot_axis(axis4, PI / 2) @ np.array([0, 0, FOREARM + HAND])
    np.testing.assert_allclose(expected, [-0.521, 0, 0.78], atol=1e-12)
    q = np.zeros(7)
    q[3] = PI / 2
    np.testing.assert_allclose(iiwa.ee_position(q), expected, atol=1e-9)


def test_fk_matches_hand_chain_of_rotation_matrices_on_random_q(iiwa):
    for q in random_qs(iiwa, 20, seed=1):
        pos, rot = iiwa.fk(q)
        hand_pos, hand_rot, _, _ = hand_fk(q)
        np.testing.assert_allclose(pos, hand_pos, atol=1e-12)
        np.testing.assert_allclose(rot, hand_rot, atol=1e-12)


def test_ee_position_equals_fk_position(iiwa):
    for q in random_qs(iiwa, 5, seed=2):
        np.testing.assert_allclose(iiwa.ee_position(q), iiwa.fk(q)[0], atol=1e-15)


# --- Jacobian -----------------------------------------------------------------------------

def test_position_jacobian_matches_central_finite_differences(iiwa):
    h = 1e-6
    for q in random_qs(iiwa, 10, seed=3):
        J = iiwa.position_jacobian(q)
        assert J.shape == (3, 7)
        J_fd = np.empty((3, 7))
        for i in range(7):
            dq = np.zeros(7)
            dq[i] = h
            J_fd[:, i] = (iiwa.ee_position(q + dq) - iiwa.ee_position(q - dq)) / (2 * h)
        np.testing.assert_allclose(J, J_fd, atol=1e-8)


def test_position_and_jacobian_agrees_with_separate_calls(iiwa):
    for q in random_qs(iiwa, 5, seed=4):
        x, J = iiwa.position_and_jacobian(q)
        np.testing.assert_allclose(x, iiwa.ee_position(q), atol=1e-15)
        np.testing.assert_allclose(J, iiwa.position_jacobian(q), atol=1e-15)


def test_jacobian_column_is_axis_cross_lever_arm(iiwa):
    # Revolute joint i moves the tip with velocity a_i × (x − p_i).
    for q in random_qs(iiwa, 5, seed=5):
        x, _, origins, axes = hand_fk(q)
        J_hand = np.column_stack([np.cross(a, x - p) for a, p in zip(axes, origins, strict=True)])
        np.testing.assert_allclose(iiwa.position_jacobian(q), J_hand, atol=1e-12)


def test_home_jacobian_has_rank_one(iiwa):
    sv = np.linalg.svd(iiwa.position_jacobian(np.zeros(7)), compute_uv=False)
    # Joints 1, 3, 5, 7 spin about the vertical line through the tip (no motion); joints
    # 2, 4, 6 swing it along one horizontal axis with lever arms 0.941, 0.521, 0.121 m.
    np.testing.assert_allclose(sv[0], np.sqrt(0.941 ** 2 + 0.521 ** 2 + 0.121 ** 2), atol=1e-9)
    assert sv[1] < 1e-12 and sv[2] < 1e-12


def test_random_pose_jacobian_has_full_rank(iiwa):
    for q in random_qs(iiwa, 5, seed=6):
        assert np.linalg.svd(iiwa.position_jacobian(q), compute_uv=False)[-1] > 1e-3


# --- dynamics -----------------------------------------------------------------------------

@pytest.mark.parametrize("name", available_robots())
def test_mass_matrix_is_symmetric_positive_definite(name):
    robot = load_robot(name, with_visuals=False)
    n = robot.nq
    for q in [robot.home()] + random_qs(robot, 10, seed=7):
        M = robot.mass_matrix(q)
        assert M.shape == (n, n)
        np.testing.assert_array_equal(M, M.T)
        assert np.linalg.eigvalsh(M)[0] > 0


def test_mass_matrix_gives_kinetic_energy(iiwa):
    # ½ q̇ᵀ M q̇ must equal the kinetic energy pinocchio sums link by link.
    rng = np.random.default_rng(8)
    for q in random_qs(iiwa, 5, seed=8):
        dq = rng.normal(size=7)
        energy = pin.computeKineticEnergy(iiwa.model, iiwa.model.createData(), q, dq)
        np.testing.assert_allclose(0.5 * dq @ iiwa.mass_matrix(q) @ dq, energy, rtol=1e-10)


def potential_energy_by_hand(robot, q: np.ndarray) -> float:
    """V = Σ m_i g z_com,i over the moving links, g = 9.81 m/s²."""
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, q)
    g = -robot.model.gravity.linear[2]
    return sum(robot.model.inertias[i].mass * g * (data.oMi[i] * robot.model.inertias[i].lever)[2]
               for i in range(1, robot.model.njoints))


@pytest.mark.parametrize("name", available_robots())
def test_gravity_torque_is_gradient_of_potential_energy(name):
    robot = load_robot(name, with_visuals=False)
    assert -robot.model.gravity.linear[2] == pytest.approx(9.81)
    h = 1e-6
    for q in random_qs(robot, 8, seed=9):
        grad = np.empty(robot.nq)
        for i in range(robot.nq):
            dq = np.zeros(robot.nq)
            dq[i] = h
            grad[i] = (potential_energy_by_hand(robot, q + dq) - potential_energy_by_hand(robot, q - dq)) / (2 * h)
        np.testing.assert_allclose(robot.gravity(q), grad, atol=1e-6)


def test_hand_potential_energy_matches_pinocchio(iiwa):
    for q in random_qs(iiwa, 3, seed=10):
        expected = pin.computePotentialEnergy(iiwa.model, iiwa.model.createData(), q)
        assert potential_energy_by_hand(iiwa, q) == pytest.approx(expected, rel=1e-12)


def test_gravity_at_home_loads_no_joint_of_the_vertical_axis(iiwa):
    # Straight up, joints 1, 3, 5, 7 are vertical: gravity exerts no torque about them.
    g = iiwa.gravity(np.zeros(7))
    np.testing.assert_allclose(g[[0, 2, 4, 6]], 0.0, atol=1e-12)


# --- variants and other arms --------------------------------------------------------------

PUBLISHED_MASSES = [5.76, 6.35, 3.5, 3.5, 3.5, 1.8, 1.2]
COURSE_MASSES = [4.0, 4.0, 4.0, 4.0, 3.0, 2.0, 1.057]


def test_course_variant_has_identical_kinematics(iiwa, course):
    assert course.nq == iiwa.nq == 7
    np.testing.assert_array_equal(course.q_lower, iiwa.q_lower)
    np.testing.assert_array_equal(course.q_upper, iiwa.q_upper)
    for q in random_qs(iiwa, 10, seed=11):
        np.testing.assert_allclose(course.fk(q)[0], iiwa.fk(q)[0], atol=1e-15)
        np.testing.assert_allclose(course.fk(q)[1], iiwa.fk(q)[1], atol=1e-15)


def test_variants_carry_the_two_inertial_tables(iiwa, course):
    iiwa_masses = [iiwa.model.inertias[i].mass for i in range(1, 8)]
    course_masses = [course.model.inertias[i].mass for i in range(1, 8)]
    np.testing.assert_allclose(iiwa_masses, PUBLISHED_MASSES, rtol=1e-12)
    np.testing.assert_allclose(course_masses, COURSE_MASSES, rtol=1e-12)
    q = random_qs(iiwa, 1, seed=12)[0]
    assert not np.allclose(iiwa.gravity(q), course.gravity(q))


def test_joint_limits_follow_the_table(iiwa):
    np.testing.assert_allclose(iiwa.q_upper, [2.96706, 2.09440, 2.96706, 2.09440, 2.96706, 2.09440, 3.05433])
    np.testing.assert_allclose(iiwa.q_lower, -iiwa.q_upper)
    np.testing.assert_allclose(iiwa.tau_max, [320, 320, 176, 176, 110, 40, 40])


def test_panda_loads_as_seven_dof_arm_with_ee_frame(panda):
    assert panda.nq == 7
    assert panda.model.existFrame(panda.ee_frame)
    q = panda.home()
    assert np.all(q >= panda.q_lower) and np.all(q <= panda.q_upper)
    pos, rot = panda.fk(q)
    assert np.all(np.isfinite(pos)) and pos[2] > 0.1
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)


def test_unknown_robot_name_raises_value_error():
    with pytest.raises(ValueError, match="unknown robot"):
        load_robot("iiwa15")


# --- data ownership and input checks ------------------------------------------------------

def test_clone_has_its_own_model_copy_and_independent_data(iiwa):
    twin = iiwa.clone()
    assert twin.model is not iiwa.model  # a rotor switch on one must not reach the other
    assert twin.model == iiwa.model
    assert twin.data is not iiwa.data
    q_a = np.zeros(7)
    q_b = random_qs(iiwa, 1, seed=13)[0]
    iiwa.fk(q_a)
    twin.fk(q_b)
    np.testing.assert_allclose(iiwa.data.oMf[iiwa.ee_id].translation, [0, 0, 1.301], atol=1e-12)
    np.testing.assert_allclose(twin.data.oMf[twin.ee_id].translation, hand_fk(q_b)[0], atol=1e-12)


@pytest.mark.parametrize("bad", [
    [0.0] * 6,
    [0.0] * 8,
    [0.0, 0.0, np.nan, 0.0, 0.0, 0.0, 0.0],
    [0.0, np.inf, 0.0, 0.0, 0.0, 0.0, 0.0],
])
def test_check_q_rejects_wrong_length_and_non_finite(iiwa, bad):
    with pytest.raises(ValueError):
        iiwa.check_q(np.array(bad))


def test_check_q_returns_a_flat_float_vector(iiwa):
    out = iiwa.check_q([[0, 1, 2, 3, 4, 5, 6]])
    assert out.shape == (7,) and out.dtype == float
    np.testing.assert_array_equal(out, np.arange(7.0))


@pytest.mark.parametrize("name", available_robots())
def test_every_robot_s_default_goals_are_reachable_from_home_and_within_its_reach(name):
    """Each RobotSpec carries its own default task (a Scenario without goals takes it): every
    goal has a null-space IK solution inside the joint limits, each from the previous one as
    the planner chains them, and the goals are distinct (a task, not a hold)."""
    robot = load_robot(name, with_visuals=False)
    goals = np.array(ROBOTS[name].goals, dtype=float)
    assert goals.shape[0] >= 2 and np.linalg.norm(goals[1] - goals[0]) > 0.05
    q = robot.home()
    for goal in goals:
        res = solve_ik_nullspace(robot, goal, posture=robot.default_posture(), q_init=q, tol=1e-4)
        assert res.success, (name, goal.tolist(), res.error)
        assert np.all(res.q >= robot.q_lower - 1e-9) and np.all(res.q <= robot.q_upper + 1e-9)
        np.testing.assert_allclose(robot.ee_position(res.q), goal, atol=1e-4)
        q = res.q
