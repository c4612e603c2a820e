"""pid, the built-in law with state: it removes the steady error of a push that pd keeps,
its integral torque stays inside the anti-windup clamp, and the compiled engine keeps the
same state as the Python reference (across a gain event too)."""

from __future__ import annotations

import numpy as np
import pytest

from kuka_core import Runner, Scenario, make_event, native
from kuka_core.robot import ROBOTS

needs_native = pytest.mark.skipif(not native.available(), reason=f"native engine not built: {native.IMPORT_ERROR}")
PUSH_N = 100.0
PUSH_STEP = 10_500  # t = 10.5 s at 1 ms: 0.5 s after the second goal is due (segments of 5 s)


def push_scenario(controller: str, **kw) -> Scenario:
    """iiwa14 (rotor inertia on) with its defaults and its default goals at 1 ms, then a
    constant 100 N push along y at the ee from t = 10.5 s to the end (t = 16 s)."""
    return Scenario(controller=controller, dt=1e-3, hold_time=6.0,
                    events=[make_event(PUSH_STEP, "force", {"force": [0.0, PUSH_N, 0.0]})], **kw)


def steady_push_error_m(runner: Runner) -> float:
    """‖x − goal 2‖ [m] averaged over the last second of the push (the steady error)."""
    t, x = runner.log.column("t"), runner.log.column("x")
    last = t >= t[-1] - 1.0
    return float(np.mean(np.linalg.norm(x[last] - np.asarray(ROBOTS["iiwa14"].goals[-1]), axis=1)))


@pytest.fixture(scope="module")
def pushed() -> dict[str, Runner]:
    out = {}
    for name in ("pd", "pid"):
        out[name] = Runner(push_scenario(name))
        out[name].run()
    return out


def test_pid_removes_the_steady_error_of_a_100_n_push_that_pd_keeps(pushed):
    pd, pid = steady_push_error_m(pushed["pd"]), steady_push_error_m(pushed["pid"])
    assert pushed["pd"].diverged is None and pushed["pid"].diverged is None
    assert pd > 10e-3, pd  # P alone: the push bends each joint by τ_push / P
    assert pid < 0.05 * pd and pid < 0.5e-3, (pid, pd)
    # The integral holds the push: its torque is what P would otherwise need an error for.
    assert np.abs(pushed["pid"].controller.state).max() > 0


def test_the_integral_torque_never_leaves_its_clamp_and_the_clamp_binds_under_a_big_push():
    tau_i_max = 5.0  # N·m: far below what a 100 N push needs at the shoulder
    runner = Runner(push_scenario("pid", gains={"tau_i_max": tau_i_max}))
    runner.run()
    ctrl = runner.controller
    tau_i = ctrl.I * runner.log.column("state")  # [N·m] per row and joint
    assert np.all(np.abs(tau_i) <= tau_i_max * (1 + 1e-12))
    assert np.isclose(np.abs(tau_i).max(), tau_i_max)  # it bound: the integral stopped growing there
    assert steady_push_error_m(runner) > 1e-3  # and so the error is no longer removed


@needs_native
def test_pid_on_the_compiled_engine_matches_the_python_one_state_included():
    events = [make_event(2_000, "force", {"force": [0.0, PUSH_N, 0.0]}),
              make_event(3_000, "gains", {"I": 500.0, "D": 300.0}),  # the state is kept across it
              make_event(4_000, "force", {"force": [0.0, 0.0, 0.0]})]
    kw = {"controller": "pid", "dt": 1e-3, "goals": [[0.6, 0.2, 0.7]], "segment_time": 1.5, "duration": 5.0,
          "events": events}
    py, nat = Runner(Scenario(engine="python", **kw)), Runner(Scenario(engine="native", **kw))
    py.run()
    nat.run()
    assert nat.engine == "native" and py.engine == "python"
    assert len(py.log) == len(nat.log) == 5000
    dq_max = float(np.abs(py.log.column("q") - nat.log.column("q")).max())
    assert dq_max < 1e-9, dq_max
    np.testing.assert_allclose(nat.log.column("state"), py.log.column("state"), rtol=0, atol=1e-9)
    np.testing.assert_allclose(nat.controller.state, py.controller.state, rtol=1e-9, atol=1e-12)
    state = nat.log.column("state")
    assert np.abs(state[3000] - state[2999]).max() < 1e-5  # no reset at the gain event
    assert np.abs(state[3000]).max() > 1e-4


@needs_native
def test_pid_blocks_equal_ticks_bit_for_bit_on_the_compiled_engine():
    """The state written back after each block: Runner.run's blocks = tick() one by one."""
    scenario = Scenario(controller="pid", engine="native", dt=1e-3, goals=[[0.6, 0.2, 0.7]], segment_time=0.5,
                        duration=0.9, events=[make_event(300, "force", {"force": [0.0, PUSH_N, 0.0]}),
                                              make_event(600, "gains", {"P": 2000.0})])
    blocks, ticks = Runner(scenario), Runner(scenario)
    blocks.run()
    while not ticks.done:
        ticks.tick()
    for k in ("q", "dq", "tau", "state"):
        assert np.array_equal(blocks.log.column(k), ticks.log.column(k)), k
