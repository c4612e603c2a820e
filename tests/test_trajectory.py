"""Min-jerk time scaling and multi-goal schedules."""

from __future__ import annotations

import numpy as np
import pytest

from kuka_core.trajectory import Schedule, min_jerk_profile, point_to_point

HOME_X = np.array([0.0, 0.0, 1.301])
GOAL_1 = np.array([0.7, 0.2, 0.7])
GOAL_2 = np.array([0.3, 0.5, 0.9])


@pytest.mark.parametrize("T", [0.5, 5.0])
def test_min_jerk_starts_at_zero_and_ends_at_one(T):
    assert min_jerk_profile(0.0, T) == (0.0, 0.0, 0.0)
    assert min_jerk_profile(T, T) == (1.0, 0.0, 0.0)
    # Just inside the ends the profile is continuous with those values.
    eps = 1e-6 * T
    s0, ds0, dds0 = min_jerk_profile(eps, T)
    s1, ds1, dds1 = min_jerk_profile(T - eps, T)
    assert s0 == pytest.approx(0.0, abs=1e-15) and s1 == pytest.approx(1.0, abs=1e-15)
    assert abs(ds0) < 1e-9 and abs(ds1) < 1e-9
    assert abs(dds0) < 1e-4 / T ** 2 and abs(dds1) < 1e-4 / T ** 2


def test_min_jerk_midpoint_is_half_by_symmetry():
    s, _ds, dds = min_jerk_profile(2.5, 5.0)
    assert s == pytest.approx(0.5, abs=1e-15)
    assert dds == pytest.approx(0.0, abs=1e-14)  # velocity peaks at the midpoint


@pytest.mark.parametrize("t", [-1.0, -1e-9, 5.0 + 1e-9, 7.0, 1e6])
def test_min_jerk_is_clamped_outside_the_segment(t):
    expected = (0.0, 0.0, 0.0) if t < 0 else (1.0, 0.0, 0.0)
    assert min_jerk_profile(t, 5.0) == expected


def test_min_jerk_polynomial_values_by_hand():
    # r = 0.25: s = 10/64 − 15/256 + 6/1024 = 0.103515625, ṡ·T = 30/16 − 60/64 + 30/256.
    s, ds, dds = min_jerk_profile(1.0, 4.0)
    assert s == pytest.approx(10 / 64 - 15 / 256 + 6 / 1024, abs=1e-15)
    assert ds == pytest.approx((30 / 16 - 60 / 64 + 30 / 256) / 4.0, abs=1e-15)
    assert dds == pytest.approx((60 / 4 - 180 / 16 + 120 / 64) / 16.0, abs=1e-15)


def test_velocity_and_acceleration_are_derivatives_of_position():
    start, end, T, h = np.array([0.1, -0.2, 0.3]), np.array([0.7, 0.2, 0.7]), 5.0, 1e-5
    for t in np.linspace(0.05, T - 0.05, 37):
        p_plus, v_plus, _ = point_to_point(start, end, T, t + h)
        p_minus, v_minus, _ = point_to_point(start, end, T, t - h)
        _, v, a = point_to_point(start, end, T, t)
        np.testing.assert_allclose(v, (p_plus - p_minus) / (2 * h), atol=1e-9)
        np.testing.assert_allclose(a, (v_plus - v_minus) / (2 * h), atol=1e-8)


def test_peak_velocity_is_1_875_delta_over_T():
    start, end, T = np.zeros(2), np.array([0.6, -0.3]), 4.0
    delta = end - start
    ts = np.linspace(0, T, 4001)
    speeds = np.array([point_to_point(start, end, T, t)[1] for t in ts])
    np.testing.assert_allclose(speeds[2000], 1.875 * delta / T, rtol=1e-12)  # t = T/2
    np.testing.assert_allclose(np.max(np.abs(speeds), axis=0), 1.875 * np.abs(delta) / T, rtol=1e-12)


def test_point_to_point_moves_along_the_straight_line():
    for t in np.linspace(0, 5, 11):
        p, v, a = point_to_point(HOME_X, GOAL_1, 5.0, t)
        direction = (GOAL_1 - HOME_X) / np.linalg.norm(GOAL_1 - HOME_X)
        np.testing.assert_allclose(np.cross(p - HOME_X, direction), 0.0, atol=1e-15)
        np.testing.assert_allclose(np.cross(v, direction), 0.0, atol=1e-15)
        np.testing.assert_allclose(np.cross(a, direction), 0.0, atol=1e-15)


def test_point_to_point_works_on_joint_vectors():
    q0, q1 = np.zeros(7), np.array([1.0, 1, -1, -1, 1, 1, 1])
    p, v, a = point_to_point(q0, q1, 2.0, 1.0)
    assert p.shape == v.shape == a.shape == (7,)
    np.testing.assert_allclose(p, 0.5 * q1, atol=1e-15)


# --- schedules ----------------------------------------------------------------------------

@pytest.fixture
def course_schedule() -> Schedule:
    return Schedule.through(HOME_X, [GOAL_1, GOAL_2], 5.0)


def test_course_schedule_hits_each_waypoint_at_its_time(course_schedule):
    np.testing.assert_array_equal(course_schedule.times, [0.0, 5.0, 10.0])
    assert course_schedule.end_time == 10.0
    for t, point in [(0.0, HOME_X), (5.0, GOAL_1), (10.0, GOAL_2)]:
        p, v, a = course_schedule.sample(t)
        np.testing.assert_allclose(p, point, atol=1e-15)
        np.testing.assert_allclose(v, 0.0, atol=1e-15)
        np.testing.assert_allclose(a, 0.0, atol=1e-15)


def test_course_schedule_holds_start_before_and_last_goal_after(course_schedule):
    np.testing.assert_allclose(course_schedule.sample(-1.0)[0], HOME_X, atol=1e-15)
    np.testing.assert_allclose(course_schedule.sample(12.0)[0], GOAL_2, atol=1e-15)
    np.testing.assert_allclose(course_schedule.sample(12.0)[1], 0.0, atol=1e-15)


def test_course_schedule_mid_segments_are_halfway(course_schedule):
    np.testing.assert_allclose(course_schedule.sample(2.5)[0], (HOME_X + GOAL_1) / 2, atol=1e-15)
    np.testing.assert_allclose(course_schedule.sample(7.5)[0], (GOAL_1 + GOAL_2) / 2, atol=1e-15)
    np.testing.assert_allclose(course_schedule.sample(7.5)[1], 1.875 * (GOAL_2 - GOAL_1) / 5.0, atol=1e-15)


def test_schedule_position_is_continuous_across_waypoints(course_schedule):
    eps = 1e-9
    for t in (5.0, 10.0):
        before, after = course_schedule.sample(t - eps)[0], course_schedule.sample(t + eps)[0]
        assert np.linalg.norm(before - after) < 1e-9


def test_schedule_with_uneven_segment_times():
    sched = Schedule.through(HOME_X, [GOAL_1, GOAL_2], [2.0, 3.0], t_start=1.0)
    np.testing.assert_array_equal(sched.times, [1.0, 3.0, 6.0])
    np.testing.assert_allclose(sched.sample(3.0)[0], GOAL_1, atol=1e-15)
    np.testing.assert_allclose(sched.sample(2.0)[0], (HOME_X + GOAL_1) / 2, atol=1e-15)


def test_single_point_schedule_holds_it():
    sched = Schedule(np.array([GOAL_1]), np.array([0.0]))
    p, v, _a = sched.sample(3.0)
    np.testing.assert_array_equal(p, GOAL_1)
    np.testing.assert_array_equal(v, 0.0)


@pytest.mark.parametrize("times", [[0.0, 5.0, 5.0], [0.0, 5.0, 4.0], [0.0, np.nan, 10.0]])
def test_schedule_rejects_non_increasing_or_non_finite_times(times):
    with pytest.raises(ValueError):
        Schedule(np.array([HOME_X, GOAL_1, GOAL_2]), np.array(times))


def test_schedule_rejects_mismatched_points_and_times():
    with pytest.raises(ValueError):
        Schedule(np.array([HOME_X, GOAL_1]), np.array([0.0, 5.0, 10.0]))


@pytest.mark.parametrize("segment_time", [0.0, -5.0, np.inf, [5.0, 0.0]])
def test_schedule_rejects_non_positive_segment_time(segment_time):
    with pytest.raises(ValueError):
        Schedule.through(HOME_X, [GOAL_1, GOAL_2], segment_time)


@pytest.mark.parametrize("T", [0.0, -1.0])
def test_min_jerk_rejects_zero_or_negative_duration(T):
    with pytest.raises(ValueError):
        min_jerk_profile(0.5, T)
    with pytest.raises(ValueError):
        point_to_point(HOME_X, GOAL_1, T, 0.5)


def test_moving_start_keeps_position_and_velocity_continuous_and_ends_at_rest():
    from kuka_core.trajectory import moving_start

    p0, v0, p1, T = np.array([0.0, 1.0, 0.2]), np.array([0.5, -0.2, 0.0]), np.array([1.0, 0.0, 0.4]), 2.0
    pos, vel, acc = moving_start(p0, v0, p1, T, 1e-12)
    np.testing.assert_allclose(pos, p0, atol=1e-9)
    np.testing.assert_allclose(vel, v0, atol=1e-9)
    np.testing.assert_allclose(acc, 0.0, atol=1e-9)
    pos, vel, acc = moving_start(p0, v0, p1, T, T - 1e-12)
    np.testing.assert_allclose(pos, p1, atol=1e-9)
    np.testing.assert_allclose(vel, 0.0, atol=1e-9)
    np.testing.assert_allclose(acc, 0.0, atol=1e-7)
    h = 1e-6
    for t in (0.3, 1.1, 1.7):  # velocity and acceleration are the derivatives
        dp = (moving_start(p0, v0, p1, T, t + h)[0] - moving_start(p0, v0, p1, T, t - h)[0]) / (2 * h)
        dv = (moving_start(p0, v0, p1, T, t + h)[1] - moving_start(p0, v0, p1, T, t - h)[1]) / (2 * h)
        np.testing.assert_allclose(dp, moving_start(p0, v0, p1, T, t)[1], atol=1e-6)
        np.testing.assert_allclose(dv, moving_start(p0, v0, p1, T, t)[2], atol=1e-5)


def test_moving_start_from_rest_is_min_jerk():
    from kuka_core.trajectory import moving_start

    p0, p1 = np.array([0.0, 1.0]), np.array([1.0, 0.0])
    for t in (0.2, 0.9, 1.6):
        for a, b in zip(moving_start(p0, np.zeros(2), p1, 2.0, t), point_to_point(p0, p1, 2.0, t), strict=True):
            np.testing.assert_allclose(a, b, atol=1e-12)


def test_block_samples_are_bitwise_the_per_call_samples():
    """`Schedule.samples` (vectorised, the native engine's reference blocks) gives the same
    bits as `sample` at each tick time t0 + k·dt: a live run and its replay must agree."""
    rng = np.random.default_rng(0)
    for _ in range(100):
        k = int(rng.integers(1, 4))
        points = rng.normal(size=(k + 1, 3))
        times = np.concatenate([[rng.uniform(0, 1)], rng.uniform(0.3, 2, k)]).cumsum()
        dt, t0, k0, n = float(rng.choice([1e-3, 5e-4, 2.5e-4])), rng.uniform(0, 2), int(rng.integers(0, 5000)), 200
        P, V, A = Schedule(points, times).samples(t0, dt, k0, n)
        reference = Schedule(points, times)
        for i in range(n):
            p, v, a = reference.sample(t0 + (k0 + i) * dt)
            assert np.array_equal(p, P[i]) and np.array_equal(v, V[i]) and np.array_equal(a, A[i])


def test_a_derived_table_is_made_once_per_table_and_dropped_with_it():
    """`Schedule.derived`: one table per (motion, grid, name), shared; dropped when its plan
    table is (four kept), and never kept for a plan table already dropped."""
    from kuka_core import trajectory

    trajectory._TABLES.clear()
    trajectory._DERIVED.clear()
    calls = []

    def make(P, V, A):
        calls.append(1)
        return P * 2.0

    def schedule(end: float) -> Schedule:
        s = Schedule(np.array([[0.0, 0.0], [end, 1.0]]), np.array([0.0, 1.0]))
        s.tabulate(0.0, 0.1, 11)
        return s

    first, again = schedule(1.0), schedule(1.0)
    np.testing.assert_array_equal(first.derived("twice", make), 2.0 * first.samples(0.0, 0.1, 0, 11)[0])
    assert again.derived("twice", make) is first.derived("twice", make) and len(calls) == 1
    for k in range(4):  # four newer motions: the first one's table and its derived table go
        schedule(2.0 + k).derived("twice", make)
    assert len(trajectory._TABLES) == 4 and len(trajectory._DERIVED) == 4
    first.derived("twice", make)  # (still computed for it, not kept)
    assert len(trajectory._DERIVED) == 4 and len(calls) == 6
    assert Schedule(np.zeros((1, 2)), np.zeros(1)).derived("twice", make) is None  # not tabulated
