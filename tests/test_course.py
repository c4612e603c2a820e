"""kuka_lab.course, the course's `robot_visualizer` drop-in: its loop is the course's loop
(implemented here on the course's own URDF with Pinocchio, compared at every tick to 1e-9),
the controller is called once per tick, bad input gets one sentence, the viewer is one server
that stops cleanly."""

from __future__ import annotations

import inspect
import math
import os
import signal
import socket
import threading
import urllib.request
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from course_reference import COURSE_URDF, course_loop

from kuka_core import native
from kuka_core.robot import MODELS_DIR, load_robot

course = pytest.importorskip("kuka_lab.course")

REFERENCE_URDF = Path(__file__).resolve().parents[2] / "shared" / "reference" / "course-iiwa.urdf"


@pytest.fixture(autouse=True)
def fast(monkeypatch):
    monkeypatch.setenv("KUKA_LAB_SPEED", "0")


@pytest.fixture(scope="module", autouse=True)
def viewer_stopped_after():
    yield
    course.stop()


def make_pd(n_cols, q_des):
    """The course's PD in its notebook style: globals recording every call."""
    state = {"ind": 0, "t": np.zeros(n_cols), "q": np.zeros((7, n_cols))}
    P, D = np.full(7, 100.0), np.full(7, 2.0)

    def pd(t, joint_positions, joint_velocities):
        i = state["ind"]
        state["t"][i] = t
        state["q"][:, i] = joint_positions[:, 0]
        state["ind"] = i + 1
        return np.diag(P) @ (q_des - joint_positions) - np.diag(D) @ joint_velocities

    return pd, state


Q_DES = np.array([[0.4], [0.6], [-0.3], [-1.0], [0.2], [0.5], [0.1]])


def test_bundled_course_file_is_the_reference_file_unchanged():
    if not REFERENCE_URDF.is_file():
        pytest.skip("shared/reference is not beside this checkout")
    assert COURSE_URDF.read_bytes() == REFERENCE_URDF.read_bytes()
    assert (MODELS_DIR / "course-iiwa.LICENSE").read_text().startswith("BSD 3-Clause License")


def test_course_exact_model_has_the_course_file_dynamics_and_the_course_limits():
    exact = load_robot("iiwa14-course-exact", with_visuals=False)
    ref = pin.buildModelFromUrdf(str(COURSE_URDF))
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = rng.uniform(-2, 2, 7)
        np.testing.assert_array_equal(exact.gravity(q), pin.computeGeneralizedGravity(ref, ref.createData(), q))
    rounded = load_robot("iiwa14-course", with_visuals=False)
    np.testing.assert_array_equal(exact.q_upper, rounded.q_upper)
    np.testing.assert_allclose(exact.ee_position(np.zeros(7)), [0, 0, 1.301], atol=1e-6)
    # the rounded model differs from the course's file (what the exact one is for)
    assert 1e-7 < np.max(np.abs(exact.gravity(np.full(7, 0.5)) - rounded.gravity(np.full(7, 0.5)))) < 1e-3


@pytest.mark.parametrize("gravity_comp", [True, False])
def test_simulate_robot_is_the_course_loop_at_every_tick(gravity_comp):
    T = 10.0
    n = math.ceil(T / 0.001) + 1  # the course's notebooks allocate ceil(T/dt) + 1 columns
    mine, state = make_pd(n, Q_DES)
    result = course.simulate_robot(mine, T=T, gravity_comp=gravity_comp)
    ref_fn, ref_state = make_pd(n, Q_DES)
    q_ref, dq_ref = course_loop(ref_fn, T, gravity_comp)
    assert state["ind"] == ref_state["ind"] == n == 10_001  # every column filled, once each
    np.testing.assert_array_equal(state["t"], ref_state["t"])  # the course's accumulated t, bit for bit
    # 10 000 additions of 0.001: 9.999999999999897 (the 9.99999999999983 is 1 000 additions of 0.01)
    assert state["t"][-1] == 9.999999999999897 and state["t"][0] == 0.0
    log = result.log
    assert len(log) == n and not result.diverged
    np.testing.assert_allclose(log.column("q"), q_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(log.column("dq"), dq_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(state["q"].T, q_ref, rtol=0, atol=1e-9)
    # the arm really moved (the comparison is not between two resting arms)
    assert np.max(np.abs(q_ref[-1] - q_ref[0])) > 0.3
    assert result.runner.engine == ("native" if native.available() else "python")


def test_no_saturation_and_no_joint_limits_like_the_course():
    """Joint 1 driven to 3.3 rad, past its ±2.967 rad limit, by a PD whose first torque is
    660 N·m, past its 320 N·m effort limit: kuka-lab's defaults would clip both."""
    P, D = np.diag([200.0] + [100.0] * 6), np.diag([20.0] + [2.0] * 6)
    target = np.zeros((7, 1))
    target[0, 0] = 3.3

    def swing(t, q, dq):
        return P @ (target - q) - D @ dq

    result = course.simulate_robot(swing, T=2.0)
    q_ref, _ = course_loop(swing, 2.0)
    np.testing.assert_allclose(result.log.column("q"), q_ref, rtol=0, atol=1e-9)
    assert np.max(result.log.column("q")[:, 0]) > 3.2
    assert np.max(np.abs(result.log.column("tau")[:, 0])) > 600.0


def test_controller_time_dependent_and_flat_list_return():
    def sine(t, q, dq):
        return list(100.0 * (0.3 * math.sin(2 * t) - q[:, 0]) - 2.0 * dq[:, 0])

    result = course.simulate_robot(sine, T=1.0)
    q_ref, dq_ref = course_loop(sine, 1.0)
    np.testing.assert_allclose(result.log.column("q"), q_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.log.column("dq"), dq_ref, rtol=0, atol=1e-9)


def test_controller_gets_fresh_read_only_columns():
    seen = []

    def keep(t, q, dq):
        seen.append((q, dq, q.shape, q.flags.writeable))
        return np.zeros((7, 1))

    course.simulate_robot(keep, T=0.01)
    calls = len(course_loop(lambda t, q, dq: np.zeros(7), 0.01)[0])
    assert calls == 10  # (0.001 added 10 times is 0.010000000000000002, not < 0.01)
    assert len(seen) == calls and all(s[2] == (7, 1) and not s[3] for s in seen)
    assert len({id(s[0]) for s in seen}) == calls  # a new array per call


CALLS: list[float] = []


def recording_pd(t, q, dq):
    CALLS.append(t)
    return 100.0 * (Q_DES - q) - 2.0 * dq


def test_margin_is_not_computed_unless_asked_and_then_probes_a_copy():
    CALLS.clear()
    plain = course.simulate_robot(recording_pd, T=0.3)
    assert len(CALLS) == course.course_ticks(0.3) == 300 and math.isnan(plain.runner.margin)
    CALLS.clear()
    probed = course.simulate_robot(recording_pd, T=0.3, margin=True)
    assert len(CALLS) == 300  # the probe copy appends to a deep copy of CALLS
    assert 0 < probed.runner.max_margin < 2


def test_a_closure_is_not_probed_even_when_asked():
    seen = []

    def closure(t, q, dq):
        seen.append(t)
        return np.zeros((7, 1))

    result = course.simulate_robot(closure, T=0.3, margin=True)
    assert len(seen) == 300 and math.isnan(result.runner.margin)


# -- bad input: one sentence, the viewer and the process stay usable ---------------------------

@pytest.mark.parametrize("q, words", [
    (np.zeros(6), "shape (7,) or (7, 1), got shape (6,)"),
    ([0, 0, 0, float("nan"), 0, 0, 0], "finite"),
    ("home", "text 'home'"),
    (np.zeros((1, 7)), "got shape (1, 7)"),
])
def test_display_robot_refuses_bad_q_with_one_sentence(q, words):
    with pytest.raises(course.CourseError) as info:
        course.display_robot(q)
    assert words in str(info.value) and "\n" not in str(info.value)
    course.display_robot(np.zeros((7, 1)))  # still usable
    course.display_robot([0.1] * 7)
    np.testing.assert_allclose(course.viewer().scene.q, [0.1] * 7)


def two(t, q):
    return np.zeros((7, 1))


def row(t, q, dq):
    return np.zeros((1, 7))


@pytest.mark.parametrize("args, words", [
    ((lambda t, q, dq: np.zeros(7), 0.0), "T must be a finite number of seconds > 0, got 0.0"),
    ((lambda t, q, dq: np.zeros(7), -1), "> 0, got -1"),
    ((lambda t, q, dq: np.zeros(7), math.inf), "got inf"),
    ((42, 1.0), "must be a function"),
    ((two, 1.0), "two takes 2 arguments; expected (t, q, dq)"),
])
def test_simulate_robot_refuses_bad_input_before_running(args, words):
    with pytest.raises(course.CourseError) as info:
        course.simulate_robot(*args)
    assert words in str(info.value) and "\n" not in str(info.value)


def test_a_row_return_is_refused_with_its_shape_and_line():
    with pytest.raises(course.CourseError) as info:
        course.simulate_robot(row, T=0.1)
    message = str(info.value)
    line = inspect.getsourcelines(row)[1]
    assert f"test_course.py line {line}: row returned shape (1, 7)" in message
    assert course.last_run().log.count == 0


def test_a_raising_controller_names_its_line_and_keeps_what_ran():
    def fails(t, q, dq):
        if t > 0.05:
            return np.zeros((7, 1)) + {}["missing"]
        return np.zeros((7, 1))

    with pytest.raises(course.CourseError) as info:
        course.simulate_robot(fails, T=1.0)
    line = inspect.getsourcelines(fails)[1] + 2
    message = str(info.value)
    # the 51st call: t = 0.001 added 50 times = 0.05000000000000003 > 0.05
    assert message.startswith(f"test_course.py line {line}: KeyError in fails(t = 0.0500 s): 'missing'"), message
    assert "\n" not in message and course.last_run().log.count == 50
    assert info.value._render_traceback_() == [f"CourseError: {message}"]


def test_a_nan_torque_stops_with_a_sentence():
    def nan(t, q, dq):
        return np.full((7, 1), np.nan if t > 0.01 else 0.0)

    with pytest.raises(course.CourseError, match=r"non-finite torque \(nan on joint 1\)"):
        course.simulate_robot(nan, T=1.0)


def test_divergence_is_stopped_by_the_guard_and_said():
    def wild(t, q, dq):
        return 1e5 * (Q_DES - q) - 0.0 * dq  # far beyond the sampled-control bound at 1 ms

    with pytest.raises(course.CourseError, match="diverged at t = .*(velocity|non-finite|acceleration)"):
        course.simulate_robot(wild, T=5.0)
    assert 0 < course.last_run().log.count < 5000


def test_interrupt_stops_at_the_next_tick_and_keeps_the_log():
    calls = []

    def interrupted(t, q, dq):
        calls.append(t)
        if len(calls) == 300:
            os.kill(os.getpid(), signal.SIGINT)
        return 100.0 * (Q_DES - q) - 2.0 * dq

    result = course.simulate_robot(interrupted, T=10.0)
    assert len(calls) == 300 and result.log.count == 300 and course.last_run().interrupted
    course.display_robot(np.zeros(7))  # the viewer stays up
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_rnea_is_a_column_of_the_course_model():
    q, dq, ddq = np.full(7, 0.3), np.full((7, 1), 0.1), [0.2] * 7
    model = pin.buildModelFromUrdf(str(COURSE_URDF))
    expected = pin.rnea(model, model.createData(), q, np.full(7, 0.1), np.full(7, 0.2))
    out = course.rnea(q, dq, ddq)
    assert out.shape == (7, 1)
    np.testing.assert_array_equal(out[:, 0], expected)
    with pytest.raises(course.CourseError, match="dq must have shape"):
        course.rnea(q, np.zeros(3), ddq)


# -- the viewer ----------------------------------------------------------------------------------

def port_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def test_viewer_is_one_server_answering_http_and_stop_frees_it(capsys):
    course.stop()
    before = set(threading.enumerate())
    url = course.start_robot_visualizer()
    again = course.start_robot_visualizer()
    out = capsys.readouterr().out
    assert url == again and url.startswith("http://127.0.0.1:") and "already running" in out
    with urllib.request.urlopen(url, timeout=10) as response:
        assert response.status == 200
    port = course.viewer().port
    assert not port_free(port)
    course.stop()
    assert port_free(port)
    left = [t for t in threading.enumerate() if t not in before and t.is_alive()]
    assert left == [], left


def test_simulate_robot_starts_the_viewer_itself():
    course.stop()
    course.simulate_robot(lambda t, q, dq: np.zeros((7, 1)), T=0.05)
    assert course._viewer is not None


def test_remote_url_goes_through_jupyter_server_proxy_or_the_template(monkeypatch):
    monkeypatch.setenv("KUKA_LAB_VIEWER_URL", "https://example.invalid/port/{port}/")
    assert course.browser_url(8123, "http://127.0.0.1:8123") == "https://example.invalid/port/8123/"
    monkeypatch.delenv("KUKA_LAB_VIEWER_URL")
    monkeypatch.setenv("JUPYTERHUB_SERVICE_PREFIX", "/user/ada/")
    import importlib.util

    proxied = importlib.util.find_spec("jupyter_server_proxy") is not None
    assert course.browser_url(8123, "local") == ("/user/ada/proxy/8123/" if proxied else "local")


def test_speed_is_checked():
    with pytest.raises(course.CourseError, match="speed must be a number ≥ 0"):
        course.simulate_robot(lambda t, q, dq: np.zeros(7), T=0.01, speed=-1)
    os.environ["KUKA_LAB_SPEED"] = "fast"
    with pytest.raises(course.CourseError, match="KUKA_LAB_SPEED must be a number"):
        course.simulate_robot(lambda t, q, dq: np.zeros(7), T=0.01)


# -- the viewer's replay of the last run ---------------------------------------------------------

def wait_for(predicate, timeout: float = 20.0) -> bool:
    import time

    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        time.sleep(0.01)
    return True


def test_the_viewer_replays_the_last_run_from_its_log_scrubbed_stepped_and_played():
    pd, _ = make_pd(1001, Q_DES)
    result = course.simulate_robot(pd, T=1.0)
    t, q = result.log.column("t"), result.log.column("q")
    view = course.viewer()
    replay, scene = view.replay, view.scene
    assert replay.folder.visible and math.isclose(replay.end, t[-1])
    assert wait_for(lambda: np.array_equal(scene.q, result.runner.sim.q))  # the arm as the run ended

    shown = replay.show(0.25)  # scrub: the row at or before t = 0.25 s, as the run had it
    k = int(np.searchsorted(t, 0.25, side="right")) - 1
    assert t[k] <= 0.25 < t[k + 1] and np.array_equal(shown, q[k]) and not np.allclose(q[k], q[-1])
    assert wait_for(lambda: np.array_equal(scene.q, q[k]) and math.isclose(replay.slider.value, 0.25))
    stepped = replay.step(+1)  # one displayed frame: the first row at or after the next 1/30 s
    k1 = int(np.searchsorted(t, replay.time)) 
    assert np.array_equal(stepped, q[k1]) and 0.25 < replay.time <= 0.25 + 1 / 30 + 1e-9
    back = replay.step(-2)
    assert np.array_equal(back, q[int(np.searchsorted(t, replay.time))]) and replay.time < 0.25

    replay.show(0.0)
    replay.play(speed=4.0)  # 1 s of run in ~0.25 s of wall time, to the end, then it stops
    assert replay.playing
    assert wait_for(lambda: not replay.playing, timeout=30.0)
    assert math.isclose(replay.time, t[-1]) and wait_for(lambda: np.array_equal(scene.q, q[-1]))

    replay.show(0.0)
    replay.play(speed=0.1)
    replay.pause()  # a pause ends the play: the time stays where it was
    paused_at = replay.time
    assert not replay.playing
    import time

    time.sleep(0.2)
    assert replay.time == paused_at < 0.1
    with pytest.raises(ValueError, match="between 0.1× and 4×"):
        replay.play(speed=10.0)
