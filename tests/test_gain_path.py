"""The gain path from the panel to the tick (issue 17, item 5), without a browser.

Who writes what: the panel posts, the sim thread applies (the gains it owns refuse any other
writer, `settings.OwnedGains`), the Runner applies the event, the compiled law takes the new
values in place (`Engine.set_controller_params`). And every call into viser from the
dashboard's own threads lands on viser's event loop (`ui_calls.UiCalls`).
"""

from __future__ import annotations

import asyncio
import threading

import msgspec
import numpy as np
import pytest
import viser
from kuka_lab_app.advice import stop_message
from kuka_lab_app.loop import SimLoop
from kuka_lab_app.panel import ControlPanel, reset_text
from kuka_lab_app.settings import OwnedGains, OwnershipError
from kuka_lab_app.status import ResetReport
from test_loop import wait_until

from kuka_core import Runner, Scenario, native
from kuka_core.events import GainsEvent

needs_native = pytest.mark.skipif(not native.available(), reason=f"native engine not built: {native.IMPORT_ERROR}")


# -- the sim thread owns the gains -----------------------------------------------------------

def test_the_gains_the_sim_thread_owns_refuse_a_write_from_another_thread():
    gains = OwnedGains({"pd": {"P": 100.0}})
    owner = threading.Thread(target=gains.claim)
    owner.start()
    owner.join()
    with pytest.raises(OwnershipError, match="post a command"):
        gains["pd"] = {"P": 200.0}
    for write in (lambda: gains.setdefault("osc", {}), lambda: gains.update(pd={}), gains.clear,
                  lambda: gains.pop("pd")):
        with pytest.raises(OwnershipError):
            write()
    with pytest.raises(TypeError):  # the inner mapping is read-only: no way around the check
        gains["pd"]["P"] = 300.0  # type: ignore[index]
    assert gains == {"pd": {"P": 100.0}}


def test_the_owning_thread_writes_and_a_plain_dict_becomes_owned():
    gains = OwnedGains()
    gains.claim()
    gains["pd"] = {"P": 1.0}
    gains.setdefault("osc", {"Kp": 2.0})
    assert gains == {"pd": {"P": 1.0}, "osc": {"Kp": 2.0}}
    from kuka_lab_app.settings import Settings

    assert isinstance(Settings(gains={"pd": {"P": 5.0}}).gains, OwnedGains)


@pytest.fixture
def panel_on_a_loop():
    """A ControlPanel on a real viser server and a loop whose thread never starts (the test
    plays the sim thread with `_cycle()`)."""
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    loop = SimLoop()
    panel = ControlPanel(server, loop, on_export=lambda client: None, on_robot_change=lambda name, viewer: None)
    yield panel, loop
    server.stop()


def test_a_hidden_controllers_gain_edit_reaches_the_settings_only_through_the_mailbox(panel_on_a_loop):
    panel, loop = panel_on_a_loop
    assert panel.controller.value == "pd"
    loop.settings.gains.claim(threading.get_ident() + 1)  # the "sim thread" is not this (GUI) thread
    panel.gains.post("impedance", {"K": [300.0, 300.0, 300.0]}, None)  # (was a direct write: OwnershipError)
    assert "impedance" not in loop.settings.gains  # nothing written from the GUI thread
    loop.settings.gains.claim()  # this thread now plays the sim thread
    loop._cycle()
    assert loop.settings.gains["impedance"] == {"K": [300.0, 300.0, 300.0]}
    loop.post("controller", {"name": "impedance"})
    loop._cycle()
    np.testing.assert_allclose(np.asarray(loop.runner.controller.gains.K, dtype=float), 300.0)


# -- viser is called on its event loop ---------------------------------------------------------

class RecordingEvent(asyncio.Event):
    """An asyncio.Event that records which thread sets it (asyncio.Event is not thread-safe)."""

    def __init__(self) -> None:
        super().__init__()
        self.setters: set[int] = set()

    def set(self) -> None:
        self.setters.add(threading.get_ident())
        super().set()


def test_the_dashboards_threads_reach_viser_only_on_its_event_loop():
    from kuka_lab_app.server import Dashboard

    dash = Dashboard(host="127.0.0.1", port=free_port())
    buffer = dash.server._websock_server._broadcast_buffer
    loop_thread = asyncio.run_coroutine_threadsafe(_ident(), buffer.event_loop).result(timeout=10)
    recorder = RecordingEvent()
    buffer.message_event = recorder
    dash.start()
    try:
        frames = dash.stats.scene_frames
        wait_until(lambda: dash.stats.scene_frames >= frames + 5 and dash.stats.plot_frames >= 3, timeout=30,
                   what="scene frames and status updates from the UI thread")
        dash.panel.notify("info", "from the test thread")  # (no tab: nothing to send, nothing called)
        dash.ui.call(setattr, dash.panel.export_status, "content", "from the test thread")  # as export_job does
        dash.loop.post("step", {"n": 0})  # refused in this thread: a notification from here
        wait_until(lambda: recorder.setters, timeout=10, what="a message")
        n = len(recorder.setters)
        wait_until(lambda: dash.stats.plot_frames >= 6, timeout=30, what="more status updates")
    finally:
        dash.stop()
    assert recorder.setters == {loop_thread}, (n, recorder.setters, loop_thread)
    assert dash.stats.errors == []


def free_port() -> int:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


async def _ident() -> int:
    return threading.get_ident()


# -- the compiled law takes gains as data ----------------------------------------------------------

@needs_native
def test_a_gains_event_reaches_the_compiled_law_in_place_without_a_full_resync(monkeypatch):
    runner = Runner(Scenario(controller="pd", engine="native", dt=1e-3), log_capacity=100, ring=True)
    runner.hold()
    runner.advance(3)
    monkeypatch.setattr(runner.backend, "sync", lambda controller: pytest.fail("a gains event re-synced the engine"))
    P = np.full(7, 321.0)
    runner.apply_event(GainsEvent(step=runner.ticks, data={"P": P.tolist()}))
    eng = runner.backend._eng
    q, dq = runner.sim.q + 0.01, runner.sim.dq + 0.02
    p, v, a = runner.controller.schedule.sample(runner.sim.t)
    tau = eng.torque(q=q, dq=dq, p=p, v=v, a=a)
    expected = runner.controller.compute(runner.sim.t, q, dq)  # the Python law with the same gains
    np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(tau, P * (p - q) + np.asarray(runner.controller.D) * (v - dq), atol=1e-9)


@needs_native
def test_a_bad_parameter_leaves_the_compiled_law_as_it_was():
    runner = Runner(Scenario(controller="pd", engine="native", dt=1e-3), log_capacity=100, ring=True)
    runner.hold()
    eng = runner.backend._eng
    q, dq = runner.sim.q + 0.01, runner.sim.dq
    p, v, a = runner.controller.schedule.sample(0.0)
    before = eng.torque(q=q, dq=dq, p=p, v=v, a=a)
    with pytest.raises(ValueError, match="P has 3 values, expected 7"):
        eng.set_controller_params(params={"P": np.ones(3), "D": np.ones(7)})
    np.testing.assert_array_equal(eng.torque(q=q, dq=dq, p=p, v=v, a=a), before)


# -- what a stop and a Reset say ----------------------------------------------------------------

def _diverged(gains: dict) -> Runner:
    r = Runner(Scenario(robot="iiwa14-course", controller="pd", gains=gains, dt=1e-3, engine="python",
                        rotor_inertia=False), log_capacity=20000, ring=True)
    r.hold()
    r.advance(5000)
    assert r.diverged is not None and r.margin >= 2.0
    return r


def test_the_stop_advice_names_the_stiffness_when_p_is_too_high_and_the_period_is_already_auto():
    text = stop_message(_diverged({"P": 2e5}), dt_auto=True)
    assert "stiffness part" in text and "lower the stiffness gains (P" in text
    assert "damping gains" not in text and "set it to auto" not in text and "on auto" in text


def test_the_stop_advice_names_the_damping_when_d_is_too_high_on_a_fixed_period():
    text = stop_message(_diverged({"D": 60.0}), dt_auto=False)
    assert "damping part" in text and "lower the damping gains (D" in text and "set it to auto" in text


def test_reset_says_whose_gains_it_runs_with():
    base = {"generation": 3, "controller": "pd", "robot": "iiwa14", "dt": 1e-3, "dt_auto": False}
    assert reset_text(ResetReport(defaults=True, changed=(), margin=0.4, **base)).startswith(
        "Reset runs with pd's default gains for iiwa14: stable at dt = 1 ms (stability margin 0.40 < 2)")
    mine = reset_text(ResetReport(defaults=False, changed=("D",), margin=5.0, **base))
    assert "your pd gains (D set by you" in mine and "**unstable** at dt = 1 ms: stability margin 5.00" in mine
    assert "Restore default gains and reset" in mine and "kept" not in mine
    assert msgspec.json.decode(msgspec.json.encode(ResetReport(defaults=True, changed=(), margin=0.1, **base)),
                               type=ResetReport).defaults


# -- each arm's own default task -----------------------------------------------------------------

def test_the_dashboard_starts_on_the_arms_own_goals_and_a_switch_moves_only_untouched_goals():
    from kuka_lab_app.server import Dashboard

    from kuka_core.robot import ROBOTS

    dash = Dashboard(host="127.0.0.1", port=free_port(), robot="ur5")
    dash.start()
    try:
        ur5 = np.array(ROBOTS["ur5"].goals)
        assert np.allclose([g.position for g in dash.goals], ur5)
        assert np.allclose(dash.loop.settings.goals, ur5)  # what the next Run task runs
        dash._change_robot("z1")
        z1 = np.array(ROBOTS["z1"].goals)
        wait_until(lambda: dash.loop.robot().name == "z1" and np.allclose([g.position for g in dash.goals], z1),
                   timeout=60, what="the z1's goals after the switch")
        wait_until(lambda: np.allclose(dash.loop.settings.goals, z1), timeout=30, what="the goals sent to the loop")
        moved = np.array([0.2, 0.1, 0.35])
        dash.goals[0].position = moved
        dash._goal_moved(0, moved)
        dash._change_robot("xarm7")
        wait_until(lambda: dash.loop.robot().name == "xarm7"
                   and np.allclose(dash.loop.settings.goals, [moved, z1[1]]), timeout=60,
                   what="the moved goal kept on the xarm7")
    finally:
        dash.stop()
    assert dash.stats.errors == []
