"""The robots the dashboard keeps loaded: the current arm and the last one (quick switching)."""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

from kuka_core.robot import Robot, load_robot

ROBOT_CACHE_SIZE = 2  # robots kept loaded for quick switching (the current one and the last one)


class RobotCache:
    """Loaded robots (with visuals) by name, least recently used first.

    At most `size` robots stay loaded (least recently used go first, never the current one):
    a robot with meshes costs tens of MB, and a student switching through every arm must not
    keep them all (issue 12, item 10). `current()`: the name of the arm in use now."""

    def __init__(self, current: Callable[[], str], size: int = ROBOT_CACHE_SIZE) -> None:
        self._current = current
        self.size = size
        self._robots: OrderedDict[str, Robot] = OrderedDict()

    def get(self, name: str | None = None) -> Robot:
        """The robot `name` (default: the current one), loaded if it is not cached."""
        name = name or self._current()
        if name in self._robots:
            self._robots.move_to_end(name)
        else:
            self._robots[name] = load_robot(name)
            for old in list(self._robots):
                if len(self._robots) <= self.size:
                    break
                if old not in (name, self._current()):
                    del self._robots[old]
        return self._robots[name]

    @property
    def names(self) -> list[str]:
        """Names of the robots kept loaded, least recently used first."""
        return list(self._robots)
