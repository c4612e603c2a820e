"""What the sim loop's parts (`loop_commands.py`, `auto_period.py`) use of the loop: a Protocol,
so they depend on this seam rather than on `loop.py` (which builds them: no import cycle)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

from kuka_core.events import AnyEvent
from kuka_core.runner import Runner
from kuka_core.scenario import Scenario

from .pacing import Pacer
from .robot_cache import RobotCache
from .settings import Settings
from .status import ResetReport


class LoopHost(Protocol):
    """The sim loop as its command handlers and its automatic period see it (sim thread)."""

    settings: Settings
    runner: Runner
    task_scenario: Scenario | None
    task_running: bool
    paused: bool
    pacer: Pacer
    generation: int
    clock: Callable[[], float]
    robots: RobotCache
    reset_report: ResetReport | None

    def notify(self, level: str, message: str) -> None:
        """A notification for every viewer."""

    def record(self, event: AnyEvent, apply: bool = True) -> None:
        """Apply `event` now and record it (when a task is running)."""

    def replace_runner(self, task: bool, scenario: Scenario | None = None) -> None:
        """A new run from the settings (a recorded task run, or an idle hold), or a task run
        of `scenario`."""

    def make_controller(self, name: str, gains: dict[str, Any]) -> Any:
        """A spare controller (built-in or user file) on the runner's models, for checks."""

    def reanchor(self) -> None:
        """Restart the wall-clock pacing from now (a new speed)."""

    def _advance(self, ticks: int) -> bool:
        """`ticks` control ticks now (False: the run stopped)."""
