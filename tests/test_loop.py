"""The dashboard's sim thread without a browser: the command mailbox, the pacing, the commands.

The pacing tests drive a loop that is never started with a fake clock (`SimLoop._cycle()` is
one pass of the sim thread), so they pin the arithmetic without waiting on a wall clock; the
other tests run a real `SimLoop` thread and read it from outside, the way the UI does (`post`,
`status`, `snapshot`, `window`), and wait only for conditions, never for durations.
"""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest
from kuka_lab_app.commands import decode_command
from kuka_lab_app.loop import SimLoop
from kuka_lab_app.mailbox import Mailbox
from kuka_lab_app.pacing import MAX_LAG_S, Pacer

from kuka_core import Runner
from kuka_core.controllers import CONTROLLERS


def wait_until(predicate, timeout: float = 5.0, what: str = "condition") -> None:
    end = time.perf_counter() + timeout
    while not predicate():
        if time.perf_counter() > end:
            raise AssertionError(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.002)


def assert_running(loop: SimLoop, ticks: int = 20) -> None:
    """The sim thread is alive and advancing (`ticks` more ticks), not paused or stopped."""
    start = loop.status().ticks
    wait_until(lambda: loop.status().ticks >= start + ticks, what=f"{ticks} more ticks")
    assert loop.alive and not loop.status().paused


def start_task(loop: SimLoop) -> None:
    loop.post("run_task")
    wait_until(lambda: loop.task_running and loop.status().ticks > 0, what="the task to start")


class FakeClock:
    """Wall time [s] that moves only when the test says so."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def hand_loop():
    """A loop whose thread never starts, on a fake clock: the test runs each `_cycle()`."""
    clock = FakeClock()
    lp = SimLoop(clock=clock)
    lp._cycle()  # the first pass anchors the sim clock at (100 s, t = 0)
    return lp, clock


# -- mailbox ---------------------------------------------------------------------------------

def test_mailbox_same_key_keeps_only_the_latest_at_its_arrival_position():
    box: Mailbox[tuple[str, dict]] = Mailbox()
    box.post(("gains", {"P": 1.0}), key="P")
    box.post(("pause", {}))
    box.post(("gains", {"D": 1.0}), key="D")
    box.post(("gains", {"P": 2.0}), key="P")
    box.post(("step", {"n": 3}))
    assert len(box) == 4
    assert box.drain() == [("pause", {}), ("gains", {"D": 1.0}), ("gains", {"P": 2.0}), ("step", {"n": 3})]
    assert box.drain() == [] and len(box) == 0


def test_mailbox_loses_no_unkeyed_command_from_many_threads_while_draining():
    box: Mailbox[tuple[str | None, int, int]] = Mailbox()
    n_threads, per_thread = 8, 2500
    received: list[tuple[str | None, int, int]] = []
    done = threading.Event()

    def consumer() -> None:
        while not done.is_set() or len(box):
            received.extend(box.drain())
            time.sleep(0)

    def producer(i: int) -> None:
        for k in range(per_thread):
            box.post((None, i, k))
            box.post((f"slider{i}", i, k), key=f"slider{i}")

    reader = threading.Thread(target=consumer)
    reader.start()
    writers = [threading.Thread(target=producer, args=(i,)) for i in range(n_threads)]
    for w in writers:
        w.start()
    for w in writers:
        w.join()
    done.set()
    reader.join()
    received.extend(box.drain())

    unkeyed = [(i, k) for key, i, k in received if key is None]
    assert len(unkeyed) == n_threads * per_thread
    for i in range(n_threads):
        ks = [k for j, k in unkeyed if j == i]
        assert ks == list(range(per_thread)), f"thread {i}: lost or reordered commands"
        keyed = [k for key, _, k in received if key == f"slider{i}"]
        assert keyed == sorted(keyed) and keyed[-1] == per_thread - 1, "a keyed command lost its latest value"


# -- pacing (deterministic: a fake clock) -------------------------------------------------------

def test_pacer_runs_a_tick_once_its_midpoint_is_due():
    p = Pacer(speed=1.0)
    p.anchor(wall=10.0, sim_t=2.0)
    dt = 1e-3
    assert p.ticks_due(10.0, 2.0, dt) == 0
    assert p.ticks_due(10.0 + 0.49 * dt, 2.0, dt) == 0
    assert p.ticks_due(10.0 + 0.51 * dt, 2.0, dt) == 1
    assert p.ticks_due(10.0105, 2.0, dt) == 11  # ticks starting at 2.000 … 2.010 s
    assert p.ticks_due(10.0105, 2.011, dt) == 0  # already ahead: none
    assert p.wait_s(10.0105, 2.011, dt) == pytest.approx(0.0015)


def test_pacer_at_half_speed_is_due_half_the_wall_time():
    p = Pacer(speed=0.5)
    p.anchor(wall=0.0, sim_t=0.0)
    assert p.due(0.08) == pytest.approx(0.04)
    assert p.ticks_due(0.08, 0.0, 1e-3) == 40


def test_pacer_more_than_max_lag_behind_reanchors_and_runs_one_tick():
    p = Pacer(speed=1.0)
    p.anchor(wall=0.0, sim_t=0.0)
    assert p.ticks_due(MAX_LAG_S + 0.5, 0.0, 1e-3) == 1  # not 600: the debt is dropped
    assert (p.anchor_wall, p.anchor_sim) == (MAX_LAG_S + 0.5, 0.0)
    assert p.ticks_due(MAX_LAG_S + 0.5, 1e-3, 1e-3) == 0


@pytest.mark.parametrize("speed", [1.0, 0.5, 2.0])
def test_each_cycle_of_the_loop_brings_sim_time_to_speed_times_wall_time(hand_loop, speed):
    lp, clock = hand_loop
    lp._apply(decode_command("speed", {"speed": speed}))
    lp._cycle()  # re-anchors at the new speed
    t0, ticks0, dt = lp.runner.sim.t, lp.runner.ticks, lp.runner.dt
    for k in range(1, 9):
        clock.now += 0.04  # 40 ms of wall time between passes
        wait = lp._cycle()
        assert lp.runner.sim.t - t0 == pytest.approx(speed * 0.04 * k, abs=0.5 * dt)
        assert 0.0 < wait <= 2e-3
    assert lp.runner.ticks - ticks0 == round(speed * 0.32 / dt)
    assert lp.real_time_factor() == pytest.approx(speed, rel=0.02)


def test_a_stall_longer_than_max_lag_is_dropped_not_raced(hand_loop):
    lp, clock = hand_loop
    t0 = lp.runner.sim.t
    clock.now += 1.0  # the thread was descheduled for a second
    lp._cycle()
    assert lp.runner.sim.t - t0 == pytest.approx(lp.runner.dt)  # one tick, then on from now
    clock.now += 0.01
    lp._cycle()
    # Paced from the moment of the stall again (the one tick run then was its first).
    assert lp.runner.sim.t - t0 == pytest.approx(0.01, abs=0.5 * lp.runner.dt)


def test_pause_stops_sim_time_and_resume_does_not_catch_up_the_pause(hand_loop):
    lp, clock = hand_loop
    lp.post("pause")
    assert lp._cycle() > 0
    t_paused = lp.runner.sim.t
    for _ in range(5):
        clock.now += 0.05
        lp._cycle()
    assert lp.runner.sim.t == t_paused and lp.status().paused
    assert lp.real_time_factor() == 0.0
    lp.post("resume")
    lp._cycle()  # applies resume, re-anchors at now
    assert lp.runner.sim.t == t_paused
    clock.now += 0.02
    lp._cycle()
    assert lp.runner.sim.t - t_paused == pytest.approx(0.02, abs=0.5 * lp.runner.dt)


def test_step_advances_exactly_n_ticks_and_stays_paused(hand_loop):
    lp, clock = hand_loop
    lp.post("pause")
    lp._cycle()
    ticks = lp.status().ticks
    lp.post("step", {"n": 25})
    clock.now += 1.0
    lp._cycle()
    st = lp.status()
    assert st.ticks == ticks + 25
    assert st.paused
    assert st.t == pytest.approx(st.ticks * st.dt)


def test_speed_inf_runs_ahead_of_the_wall_clock(hand_loop):
    """As fast as possible: a pass runs blocks until its batch of wall time is over (the
    fake clock never moves, so a pass would never end: a clock that ticks per call)."""
    lp, _ = hand_loop
    lp.post("speed", {"speed": math.inf})
    calls = [0]

    def ticking() -> float:
        calls[0] += 1
        return 200.0 + 1e-3 * calls[0]  # 1 ms of wall time per clock read
    lp.clock = ticking
    t0 = lp.runner.sim.t
    assert lp._cycle() == 0.0
    assert lp.runner.sim.t - t0 > 10 * (ticking() - 200.0)  # far faster than real time
    assert lp.status().speed == -1.0  # (the status line's "as fast as possible")


# -- commands --------------------------------------------------------------------------------

def test_gain_change_takes_effect_at_the_next_tick(loop):
    """Deterministic: a paused loop stepped one tick at a time. A gain posted between ticks
    k−1 and k is recorded at step k and used by tick k. (How long "between ticks" lasts on a
    running loop — the latency — is machine load, measured by bench/bench_latency.py.)"""
    start_task(loop)
    loop.post("pause")
    wait_until(lambda: loop.status().paused, what="pause")
    for k in range(10):
        ticks = loop.status().ticks
        loop.post("gains", {"P": 100.0 + k}, key="gains:pd:P")
        loop.post("step", {"n": 1})
        wait_until(lambda ticks=ticks: loop.status().ticks == ticks + 1, what="one tick")
        event = loop.recorded[-1]
        assert (event.kind, event.data, event.step) == ("gains", {"P": 100.0 + k}, ticks)
        assert 100.0 + k == loop.runner.controller.gains.P
        # The torque logged for tick `ticks` used the new P: τ = P(θd − θ) + D(θ̇d − θ̇).
        row = loop.window(seconds=1e6, max_points=10**9)
        i = int(np.searchsorted(row["t"], ticks * loop.status().dt - 1e-12))
        c = loop.runner.controller
        expected = c.P * (row["q_des"][i] - row["q"][i]) + c.D * (row["dq_des"][i] - row["dq"][i])
        np.testing.assert_allclose(row["tau"][i] - loop.runner.robot.gravity(row["q"][i]), expected, atol=1e-9)


@pytest.mark.parametrize("bad", [{"P": float("nan")}, {"D": -1.0}, {"P": [1.0, 2.0]}, {"P": "stiff"}, {"Q": 1.0}])
def test_invalid_gains_are_reported_and_change_nothing(loop, events, bad):
    start_task(loop)
    before = loop.runner.controller.gains
    n_recorded = len(loop.recorded)
    loop.post("gains", bad, key="gains:pd:P")
    wait_until(lambda: events, what="a notification")
    level, message = events[-1]
    assert level == "error" and message
    assert loop.runner.controller.gains == before
    assert loop.settings.gains.get("pd", {}) == {}
    assert len(loop.recorded) == n_recorded, "a rejected change was recorded for the replay"
    assert_running(loop)


def test_slider_spam_collapses_to_the_last_value_and_posting_never_blocks(loop):
    """2000 posts from another thread (viser calls GUI callbacks on its own threads) while
    paused: the keyed mailbox coalesces them (the sim thread drains whatever is pending when
    it wakes), the last value wins and is what the next tick uses. Real time under spam is
    machine load: bench/bench_latency.py measures it."""
    start_task(loop)
    loop.post("pause")
    wait_until(lambda: loop.status().paused, what="pause")
    n_recorded = len(loop.recorded)
    values = 100.0 + 0.01 * np.arange(2000)

    def spam() -> None:
        for v in values:
            loop.post("gains", {"P": float(v)}, key="gains:pd:P")

    spammer = threading.Thread(target=spam)
    spammer.start()
    spammer.join(timeout=30.0)
    assert not spammer.is_alive(), "posting blocked on the sim thread"
    ticks = loop.status().ticks
    loop.post("step", {"n": 1})
    wait_until(lambda: loop.status().ticks == ticks + 1, what="one tick")
    assert values[-1] == loop.runner.controller.gains.P
    assert loop.settings.gains["pd"]["P"] == values[-1]
    gains_events = [e for e in loop.recorded[n_recorded:] if e.kind == "gains"]
    assert gains_events[-1].data == {"P": values[-1]}
    assert len(gains_events) < len(values)  # coalesced, not one event per post


def test_diverging_gains_pause_the_loop_and_reset_brings_it_back(loop, events):
    loop.settings.rotor_inertia = False  # links only: the light wrist makes D = 50 unstable at 1 ms
    loop.post("settings", {"dt": 1e-3})
    start_task(loop)
    assert loop.status().dt == 1e-3
    loop.post("gains", {"D": 50.0}, key="gains:pd:D")  # dt·λmax(M⁻¹D) ≈ 55: sampled-control unstable
    wait_until(lambda: loop.status().diverged is not None, timeout=3.0, what="the guard")
    st = loop.status()
    assert st.paused and math.isfinite(st.diverged_at) and st.diverged
    assert any(level == "error" and "Reset" in m for level, m in events)
    assert loop.alive
    snap = loop.snapshot()
    assert all(np.all(np.isfinite(v)) for v in snap.values())
    assert all(np.all(np.isfinite(v)) for k, v in loop.window().items() if k != "saturated")
    time.sleep(0.2)
    assert loop.status().t == st.t, "a diverged run must stay stopped"
    loop.post("resume")  # refused while diverged
    time.sleep(0.1)
    assert loop.status().paused

    # A controller switch while diverged: no crash, still stopped.
    for name in CONTROLLERS:
        loop.post("controller", {"name": name}, key="controller")
        time.sleep(0.02)
    loop.post("controller", {"name": "pd"}, key="controller")
    wait_until(lambda: loop.status().controller == "pd", what="the switch back to pd")
    assert loop.alive and loop.status().diverged is not None

    loop.post("gains", {"D": 2.0}, key="gains:pd:D")
    loop.post("settings", {"dt": None}, key="dt")  # back to the stable automatic period
    loop.post("reset")
    wait_until(lambda: loop.status().diverged is None, what="reset")
    st = loop.status()
    assert not st.paused and not st.task_running
    assert_running(loop)
    assert loop.status().diverged is None


def test_live_run_with_gain_changes_replays_bit_for_bit(loop):
    start_task(loop)
    time.sleep(0.4)
    loop.post("gains", {"P": 180.0, "D": 3.0}, key="gains:pd")
    time.sleep(0.3)
    loop.post("switches", {"joint_damping": True}, key="switch:joint_damping")
    time.sleep(0.2)
    loop.post("controller", {"name": "computed_torque"}, key="controller")
    time.sleep(0.4)
    loop.post("goals", {"goals": [[0.5, 0.3, 0.8]], "mode": "follow", "segment_time": 1.0}, key="goals")
    time.sleep(0.3)
    loop.post("pause")
    wait_until(lambda: loop.status().paused, what="pause")
    kinds = [e.kind for e in loop.recorded]
    assert {"gains", "switches", "controller", "goals"} <= set(kinds), kinds

    live = loop.window(seconds=1e6, max_points=10**9)
    replay = Runner(loop.session_scenario()).run()
    head = replay.log.as_dict()
    n = min(len(live["t"]), len(head["t"]))
    assert n >= 0.95 * loop.status().ticks
    np.testing.assert_array_equal(live["t"][:n], head["t"][:n])
    np.testing.assert_array_equal(live["q"][:n], head["q"][:n])
    np.testing.assert_array_equal(live["tau"][:n], head["tau"][:n])


def test_session_before_any_run_is_the_plain_task_not_the_live_hold(loop):
    scenario = loop.session_scenario()  # what Export re-runs when nothing was run (or after Reset)
    assert scenario.events == []
    assert scenario.total_time() == pytest.approx(2 * loop.settings.segment_time + 2.0)
    start_task(loop)
    loop.post("reset")
    wait_until(lambda: not loop.task_running, what="reset")
    assert loop.session_scenario().total_time() < 20.0


def test_auto_period_follows_a_gain_that_would_be_unstable_and_comes_back(loop):
    """On auto, D = 10 on every iiwa14 joint (margin ≈ 20 at 1 ms) shortens the period
    instead of diverging; back to the default gains, the period returns to 1 ms (links only)."""
    loop.settings.rotor_inertia = False
    start_task(loop)
    assert loop.status().dt == 1e-3
    loop.post("gains", {"D": 10.0})
    wait_until(lambda: loop.status().dt < 1e-3, what="a shorter control period")
    time.sleep(0.5)
    st = loop.status()
    assert st.diverged is None
    assert st.margin <= 1.2 + 1e-6  # the margin at the new period
    assert loop.recorded[-1].kind in ("gains", "dt")
    loop.post("gains", {"D": [20.0, 40.0, 10.0, 20.0, 2.0, 2.0, 0.5]})
    wait_until(lambda: loop.status().dt == 1e-3, what="the period back at 1 ms")


# -- goals and robots (issue 12) ---------------------------------------------------------------

def test_follow_command_keeps_every_goal_for_the_next_run_task(loop):
    goals = [[0.6, 0.0, 0.8], [0.3, 0.5, 0.9]]
    loop.post("goals", {"goals": goals, "mode": "follow", "target": 0, "segment_time": 1.0}, key="goals")
    wait_until(lambda: loop.settings.goals == goals, what="the follow command")
    start_task(loop)
    assert loop.status().task_end == pytest.approx(2 * loop.settings.segment_time)
    assert len(loop.runner.plan.requested) == 2


def test_restore_puts_a_running_task_back_on_its_due_times(loop):
    start_task(loop)
    goals = [list(g) for g in loop.settings.goals]
    loop.post("goals", {"goals": goals, "mode": "follow", "target": 0, "segment_time": 1.0}, key="goals")
    wait_until(lambda: loop.status().task_end is not None and loop.status().task_end < 4.0, what="following")
    loop.post("goals", {"goals": goals, "mode": "restore"}, key="goals")
    wait_until(lambda: loop.status().task_end == pytest.approx(2 * loop.settings.segment_time), what="restored")


def test_robot_cache_keeps_the_current_and_the_last_robot_only():
    lp = SimLoop()  # not started: robot() is what the sim thread calls on a switch
    for name in ("iiwa14-course", "iiwa14", "iiwa14-course"):
        lp.settings.robot = name
        lp.robot(name)
    assert lp.cached_robots == ["iiwa14", "iiwa14-course"]
    lp.robot("panda")
    assert lp.cached_robots == ["iiwa14-course", "panda"]  # the current robot is never evicted


def test_the_status_line_names_the_growth_rate_of_a_law_with_state_and_not_of_a_pure_law():
    from kuka_lab_app.settings import Settings
    from kuka_lab_app.status_view import status_rows

    lp = SimLoop(Settings(robot="iiwa14-course", controller="pid"))
    lp.start()
    try:
        end = time.perf_counter() + 10.0
        while lp.status().growth_rate is None:  # the first margin update (at t = 0) computes it
            assert time.perf_counter() < end, "no growth rate for pid"
            time.sleep(0.01)
        st = lp.status()
        assert st.growth_rate < 0.02  # the default pid is stable on the course's arm
        assert f"{st.growth_rate:.3g}/s" in status_rows(st, 1)[2]
        lp.post("controller", {"name": "pd"})
        while lp.status().controller != "pd":
            assert time.perf_counter() < end + 10.0, "the switch to pd"
            time.sleep(0.01)
        st = lp.status()
        assert st.growth_rate is None and "growth" not in status_rows(st, 1)[2]
    finally:
        lp.stop()
