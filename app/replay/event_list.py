"""A recorded run's events as rows for the timeline's list: (time [s], kind, values in words).

An event at step k took effect at the start of tick k, at t[k] of the log
(`kuka_core.timeline.event_time`); an event after the log's end never happened and is not
listed. Nothing is simulated: the values are the event's own data.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kuka_core.events import ControllerEvent, DtEvent, ForceEvent, GainsEvent, GoalsEvent, SwitchesEvent
from kuka_core.scenario import Scenario
from kuka_core.timeline import event_time

MAX_VALUE_CHARS = 90  # one line of the list; the rest is cut with an ellipsis


@dataclass(frozen=True)
class EventRow:
    """One event: when it took effect [s], its kind ("gains", "goals", …) and its values."""

    t: float
    kind: str
    text: str


def _vec(v: object) -> str:
    a = np.asarray(v, dtype=float).reshape(-1)
    return "(" + ", ".join(f"{x:.3g}" for x in a) + ")"


def _gain(v: object) -> str:
    if isinstance(v, (list, tuple)):
        return _vec(v)
    return f"{v:.4g}" if isinstance(v, (int, float)) and not isinstance(v, bool) else str(v)


def describe(event: object) -> tuple[str, str]:
    """(kind label, values) of one event, in words."""
    if isinstance(event, GainsEvent):
        return "gains", ", ".join(f"{k} = {_gain(v)}" for k, v in event.data.items())
    if isinstance(event, SwitchesEvent):
        return "switches", ", ".join(f"{k} {'on' if on else 'off'}" for k, on in event.data.changes().items())
    if isinstance(event, GoalsEvent):
        goals = "; ".join(f"goal {k + 1} {_vec(g)} m" for k, g in enumerate(event.data.goals))
        return "goal move", goals
    if isinstance(event, ControllerEvent):
        if event.data.code is not None:
            return "code reload", f"{event.data.name} (new source of {event.data.code.filename})"
        return "switch", f"controller {event.data.name}"
    if isinstance(event, ForceEvent):
        f = np.asarray(event.data.force, dtype=float)
        return ("push", f"{_vec(f)} N, |f| = {np.linalg.norm(f):.3g} N") if np.any(f != 0) else ("push", "released")
    if isinstance(event, DtEvent):
        return "period", f"dt = {event.data.dt * 1e3:g} ms"
    return type(event).__name__, ""


def event_rows(scenario: Scenario, t: np.ndarray) -> list[EventRow]:
    """The events that took effect inside the log `t` [s], in time order."""
    rows = []
    for event in sorted(scenario.typed().events, key=lambda e: e.step):
        at = event_time(event.step, t)
        if at is None:
            break
        kind, text = describe(event)
        if len(text) > MAX_VALUE_CHARS:
            text = text[:MAX_VALUE_CHARS - 1] + "…"
        rows.append(EventRow(at, kind, text))
    return rows


__all__ = ["EventRow", "describe", "event_rows"]
