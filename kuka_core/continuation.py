"""A run continued from one tick of a recorded run: the scenario that starts where row k was.

Nothing is simulated here: the settings in force at row k are read from the recorded
scenario's events (an event at step s is applied at the start of tick s, whose state is log
row s, so row k continues with every event of step ≤ k applied), and the state from the log:

- q0, dq0 = the row's q [rad] and q̇ [rad/s]; state0 = the row's law state (`state` columns),
- controller, gains (the scenario's, then each gains event merged, a controller event's
  replacing them), switches (gravity compensation, damping, saturation, rotor inertia),
  control period (the last dt event), the push in force (as a force event at step 0),
- the goals not yet due at t_k, due at the same times (segment times due − t_k, each at
  least 0.5 s, as the Runner re-plans a running task: `timeline.goal_schedules`); all past:
  the last goal in 1 s. The reference is planned from (q_k, q̇_k), like a goal move.

The continued run's clock starts at 0 (its row j is the recorded row k + j). What is not
restored is said in `Continuation.not_restored`: the plan's own trajectory (re-planned from
the state), the clock, a user file's module globals.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import msgspec
import numpy as np

from .events import ControllerEvent, DtEvent, ForceEvent, GainsEvent, SwitchesEvent
from .log import Log
from .scenario import Scenario, make_event
from .timeline import goal_schedules
from .user_controller import UserCode


@dataclass
class Continuation:
    """The scenario continuing a recorded run from `row` (time `t` [s] of that run) and the
    sentences saying what it does not restore."""

    scenario: Scenario
    row: int
    t: float
    not_restored: list[str] = field(default_factory=list)


def continue_from(scenario: Scenario, log: Log, row: int, hold_time: float | None = None,
                  duration: float | None = None) -> Continuation:
    """The run continuing `scenario`'s recorded `log` from `row` (0 ≤ row < rows).

    `duration` [s]: the continued run's length (None: what the recording had left, t_last + dt − t_k,
    unless `hold_time` is given: then the remaining segments plus `hold_time`, as the dashboard's
    live hold). ValueError with one sentence for a row outside the log."""
    rows = len(log)
    if not 0 <= row < rows:
        raise ValueError(f"row {row} is outside the log (0 … {rows - 1})")
    s = scenario.typed()
    t = log.column("t")
    t_k = float(t[row])
    controller, gains = s.controller, dict(s.gains)
    code: dict[str, UserCode] = {c.label: c for c in s.user_code}
    switches: dict[str, Any] = {"gravity_comp": s.gravity_comp, "joint_damping": s.joint_damping,
                                "saturate": s.saturate, "rotor_inertia": s.rotor_inertia}
    dt, force = s.dt, np.zeros(3)
    for event in sorted(s.events, key=lambda e: e.step):
        if event.step > row:
            break
        if isinstance(event, GainsEvent):
            gains.update(event.data)
        elif isinstance(event, ControllerEvent):
            controller, gains = event.data.name, dict(event.data.gains)
            switches["gravity_comp"] = None  # (a switch takes the new law's own default: Runner.switch_controller)
            if event.data.code is not None:
                code[event.data.code.label] = event.data.code
        elif isinstance(event, SwitchesEvent):
            switches.update(event.data.changes())
        elif isinstance(event, DtEvent):
            dt = event.data.dt
        elif isinstance(event, ForceEvent):
            force = np.asarray(event.data.force, dtype=float)
    plan = [p for at, p in goal_schedules(s, t) if at <= t_k][-1]
    ahead = [(g, due) for g, due in zip(plan.requested, plan.due, strict=False) if due > t_k + 1e-9]
    if ahead:
        dues = [due for _, due in ahead]
        segments = [max(b - a, 0.5) for a, b in zip([t_k, *dues[:-1]], dues, strict=True)]
        goals = [list(map(float, g)) for g, _ in ahead]
    else:  # every goal is past: to the last one in 1 s (Runner._plan_remaining)
        segments, goals = [1.0], [list(map(float, plan.requested[-1]))]
    state = log.column("state")[row].tolist() if log.n_state else None
    if duration is None and hold_time is None:  # to the end of the recording's last tick (its last row + one period)
        last_dt = float(t[-1] - t[-2]) if rows > 1 else float(dt or 1e-3)
        duration = float(t[-1]) + last_dt - t_k
    out = msgspec.structs.replace(
        s, controller=controller, gains=gains, goals=goals, segment_time=segments,
        hold_time=s.hold_time if hold_time is None else hold_time, duration=duration, dt=dt,
        gravity_comp=switches["gravity_comp"], joint_damping=bool(switches["joint_damping"]),
        saturate=bool(switches["saturate"]), rotor_inertia=switches["rotor_inertia"],
        user_code=list(code.values()), q0=log.column("q")[row].tolist(), dq0=log.column("dq")[row].tolist(),
        state0=state, events=[make_event(0, "force", {"force": force.tolist()})] if np.any(force != 0) else [])
    missing = ["the clock (the continued run starts at t = 0 s)",
               ("the reference's trajectory (re-planned from the arm's state toward the goals not yet due, "
                "as a goal move does)")]
    if out.user_controller(controller) is not None:
        missing.append(f"{controller}'s module globals (its file starts afresh)")
    return Continuation(out, row, t_k, missing)


__all__ = ["Continuation", "continue_from"]
