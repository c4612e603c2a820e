"""The dashboard's sim thread and the model switch: rotor inertia off mid-run says at once
that the motor-loaded gains are unstable, "defaults" restores gains for the arm as it is
now, and the switch is recorded so the live run replays bit for bit."""

from __future__ import annotations

import numpy as np
from kuka_lab_app.loop import SimLoop
from test_loop import wait_until  # (tests/ is on sys.path under pytest's default import mode)

from kuka_core import Runner
from kuka_core.controllers.defaults import IIWA14_ROTOR_GAINS, ROBOT_DEFAULT_GAINS


def paused_task(loop: SimLoop) -> None:
    loop.settings.dt = 1e-3  # fixed period: "auto" would shorten it instead
    loop.post("run_task")
    wait_until(lambda: loop.task_running and loop.status().ticks > 0, what="the task to start")
    loop.post("pause")
    wait_until(lambda: loop.status().paused, what="pause")


def step(loop: SimLoop, n: int) -> None:
    ticks = loop.status().ticks
    loop.post("step", {"n": n})
    wait_until(lambda: loop.status().ticks == ticks + n, what=f"{n} ticks")


def test_rotor_inertia_off_with_motor_loaded_gains_warns_at_once_and_defaults_fix_it(loop, events):
    paused_task(loop)
    assert loop.status().rotor_inertia
    np.testing.assert_array_equal(loop.runner.controller.P, IIWA14_ROTOR_GAINS["pd"]["P"])
    loop.post("switches", {"rotor_inertia": False})
    step(loop, 1)
    assert not loop.status().rotor_inertia
    warning = [m for level, m in events if level == "warning" and "rotor inertia off" in m]
    assert warning, events
    assert loop.runner.margin >= 2
    assert "Restore defaults" in warning[0]
    loop.post("defaults")
    step(loop, 1)
    np.testing.assert_array_equal(loop.runner.controller.P, ROBOT_DEFAULT_GAINS["iiwa14"]["pd"]["P"])
    step(loop, 100)  # the margin is re-evaluated every 0.1 s of sim time
    assert loop.runner.margin < 2.0  # stable again (≈ 1 at this pose, the links-only defaults)
    assert "rotor inertia off" in loop.status().model


def test_live_run_with_a_rotor_switch_replays_bit_for_bit(loop):
    paused_task(loop)
    step(loop, 50)
    loop.post("switches", {"rotor_inertia": False})
    loop.post("defaults")
    step(loop, 200)
    loop.post("switches", {"rotor_inertia": True})
    step(loop, 100)
    kinds = [(e.kind, getattr(e.data, "rotor_inertia", None)) for e in loop.recorded]
    assert ("switches", False) in kinds and ("switches", True) in kinds
    live = loop.window(seconds=1e6, max_points=10**9)
    replay = Runner(loop.session_scenario()).run()
    n = loop.status().ticks
    np.testing.assert_array_equal(live["q"][:n], replay.log.column("q")[:n])
    np.testing.assert_array_equal(live["tau"][:n], replay.log.column("tau")[:n])
