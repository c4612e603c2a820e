"""When a recorded run's events took effect, read from its scenario and its log's clock.

Nothing here simulates: the goals, the pushes and the task plan's due times of a finished
run are recovered from the scenario's events and the log's time column, so a run opened
from its files (`runs.open_run`) gets the same metrics as the run itself, and a replay
(`replay_html`) draws the goals and the push arrow at the right moments.

An event at step k is applied at the start of tick k, whose state is log row k (t = t[k]);
an event past the last row never happened (the run stopped before).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from itertools import pairwise

import numpy as np

from .events import AnyEvent, ControllerEvent, ForceEvent, GoalsEvent
from .scenario import Scenario

MIN_SEGMENT_AFTER_CHANGE_S = 0.5  # the Runner's shortest re-planned segment [s] (Runner._plan_remaining)


@dataclass
class GoalSchedule:
    """The task in force: goals requested [m] (K, 3) and the time each is due [s] (K,)."""

    requested: np.ndarray
    due: list[float]


def event_time(step: int, t: np.ndarray) -> float | None:
    """The time [s] at which an event of `step` was applied (None: after the log's end)."""
    return float(t[step]) if 0 <= step < len(t) else None


def initial_schedule(scenario: Scenario) -> GoalSchedule:
    """The scenario's goals, due at the cumulated segment times from t = 0."""
    return GoalSchedule(np.asarray(scenario.goals, dtype=float),
                        np.cumsum(scenario.segment_times()).tolist())


def _remaining(goals: np.ndarray, due: list[float], t: float) -> GoalSchedule:
    """What `Runner._plan_remaining` plans at t: the goals still ahead, each segment at least
    0.5 s (so a due time can move later), or the last goal in 1 s when all are past."""
    ahead = [(np.asarray(g, dtype=float), tg) for g, tg in zip(goals, due, strict=False) if tg > t + 1e-9]
    if not ahead:
        return GoalSchedule(np.asarray(goals, dtype=float)[-1:], [t + 1.0])
    seg = [ahead[0][1] - t] + [b[1] - a[1] for a, b in pairwise(ahead)]
    times = t + np.cumsum([max(s, MIN_SEGMENT_AFTER_CHANGE_S) for s in seg])
    return GoalSchedule(np.array([g for g, _ in ahead]), times.tolist())


def goal_schedules(scenario: Scenario, t: np.ndarray) -> list[tuple[float, GoalSchedule]]:
    """(time applied [s], task in force from then on) for t = 0 and every goals or controller
    event inside the log, in order; the last one is the plan the run ended with.

    Mirrors the Runner: a goals event with `due` keeps a running task's due times
    (re-planned from the current state), without `due` it starts min-jerk segments of
    `segment_time` from t; a controller switch re-plans the goals not yet due.
    """
    out = [(0.0, initial_schedule(scenario))]
    for event in sorted(scenario.typed().events, key=lambda e: e.step):
        at = event_time(event.step, t)
        if at is None:
            break
        current = out[-1][1]
        if isinstance(event, GoalsEvent):
            d = event.data
            goals = np.asarray(d.goals, dtype=float)
            if d.due is not None:
                out.append((at, _remaining(goals, [float(x) for x in d.due], at)))
            else:
                seg = np.broadcast_to(np.asarray(d.segment_time, dtype=float), (len(goals),))
                out.append((at, GoalSchedule(goals, (at + np.cumsum(seg)).tolist())))
        elif isinstance(event, ControllerEvent):
            out.append((at, _remaining(current.requested, current.due, at)))
    return out


def events_in_log(scenario: Scenario, t: np.ndarray) -> Iterator[tuple[float, AnyEvent]]:
    """(time [s], event) for the scenario's events in step order, up to the log's last row
    (a run that stopped early logged none of the later ones)."""
    for event in sorted(scenario.typed().events, key=lambda e: e.step):
        at = event_time(event.step, t)
        if at is None:
            return
        yield at, event


def goal_positions(scenario: Scenario, t: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """(time [s], goals shown (K, 3) [m]) whenever the goals move: t = 0 and each goals
    event inside the log (a controller switch keeps them where they are)."""
    return [(0.0, np.asarray(scenario.goals, dtype=float))] + [
        (at, np.asarray(e.data.goals, dtype=float)) for at, e in events_in_log(scenario, t) if isinstance(e, GoalsEvent)]


def forces(scenario: Scenario, t: np.ndarray) -> list[tuple[float, np.ndarray]]:
    """(time [s], push on the end effector [N]) at each force event inside the log."""
    return [(at, np.asarray(e.data.force, dtype=float)) for at, e in events_in_log(scenario, t)
            if isinstance(e, ForceEvent)]


def final_controller(scenario: Scenario, t: np.ndarray) -> str:
    """The name of the controller in force at the end of the log."""
    names = [e.data.name for _, e in events_in_log(scenario, t) if isinstance(e, ControllerEvent)]
    return names[-1] if names else scenario.controller


__all__ = ["GoalSchedule", "event_time", "events_in_log", "final_controller", "forces", "goal_positions", "goal_schedules",
           "initial_schedule"]
