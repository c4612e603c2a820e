"""Compatibility names for code written against kuka-lab 0.1, where one module held the
scenario, the log, the runner, the margin and the metrics. They now live one concept per
module: `scenario`, `log`, `runner`, `engines`, `stability`, `metrics`. New code imports
from those (or from `kuka_core` itself); this module only re-exports them.
"""

from __future__ import annotations

from typing import Any

from .engines import CHATTER_S
from .events import AnyEvent
from .log import LOG_VECTORS, Log
from .metrics import SETTLE_TOL_M, compute_metrics
from .runner import MARGIN_EVERY_S, Runner, RunResult, run_scenario
from .scenario import COURSE_GOALS, Scenario, ScenarioError, make_event
from .stability import MARGIN_UNSTABLE, MARGIN_WARN, choose_control_period, control_period_at


def Event(step: int, kind: str, data: dict[str, Any] | None = None) -> AnyEvent:
    """0.1's `Event(step=…, kind=…, data={…})`: now the typed event of that kind (`make_event`)."""
    return make_event(step, kind, data)


__all__ = [
           "CHATTER_S",
           "COURSE_GOALS",
           "LOG_VECTORS",
           "MARGIN_EVERY_S",
           "MARGIN_UNSTABLE",
           "MARGIN_WARN",
           "SETTLE_TOL_M",
           "Event",
           "Log",
           "RunResult",
           "Runner",
           "Scenario",
           "ScenarioError",
           "choose_control_period",
           "compute_metrics",
           "control_period_at",
           "run_scenario",
]
