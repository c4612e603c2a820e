"""The user's choices a Run/Reset builds from (`Settings`), and the part of them only the sim
thread may write.

The gains the user set, per controller, are read by the sim thread at every gains command
and Reset; before this module a GUI callback wrote them too (the panel remembering a hidden
controller's gains), a race past the mailbox. `OwnedGains` makes the rule checkable: once the
sim thread has claimed it (`SimLoop._run`), a write from any other thread raises
`OwnershipError`, deterministically, at the write, instead of corrupting a dict now and then.
The per-controller values are read-only mappings, so a write cannot go around the check by
mutating an inner dict either. GUI code posts a command instead (`commands.py`).
"""

from __future__ import annotations

import threading
import types
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from kuka_core.robot import default_goals
from kuka_core.scenario import Scenario
from kuka_core.user_controller import UserCode

"""The course's two goals [m] (what the dashboard starts with)."""


class OwnershipError(RuntimeError):
    """State of the sim thread written from another thread (a programming error)."""


class OwnedGains(dict[str, Mapping[str, Any]]):
    """{controller: {gain: value}}, the overrides of each controller's defaults; writable by
    one thread once `claim`ed (before that, by whoever builds it). Values are stored as
    read-only mappings (`types.MappingProxyType`): replace a controller's entry, never edit it."""

    def __init__(self, items: Mapping[str, Mapping[str, Any]] | Iterable[tuple[str, Mapping[str, Any]]] = ()) -> None:
        super().__init__()
        self.owner: int | None = None
        for key, value in dict(items).items():
            self[key] = value

    def claim(self, thread_id: int | None = None) -> None:
        """From now on only thread `thread_id` (default: the calling thread) may write."""
        self.owner = threading.get_ident() if thread_id is None else thread_id

    def _check(self, what: str) -> None:
        if self.owner is not None and threading.get_ident() != self.owner:
            raise OwnershipError(f"{what} on the gains the simulation thread owns, from thread "
                                 f"{threading.current_thread().name!r}: post a command (SimLoop.post) instead")

    def __setitem__(self, key: str, value: Mapping[str, Any]) -> None:
        self._check(f"setting {key!r}")
        super().__setitem__(key, types.MappingProxyType(dict(value)))

    def __delitem__(self, key: str) -> None:
        self._check(f"deleting {key!r}")
        super().__delitem__(key)

    def setdefault(self, key: str, default: Mapping[str, Any] | None = None) -> Mapping[str, Any]:  # type: ignore[override]
        self._check(f"setdefault({key!r})")
        if key not in self:
            self[key] = default or {}
        return self[key]

    def update(self, *args: Any, **kwargs: Any) -> None:
        self._check("update()")
        for key, value in dict(*args, **kwargs).items():
            self[key] = value

    def pop(self, key: str, *default: Any) -> Any:  # type: ignore[override]
        self._check(f"pop({key!r})")
        return super().pop(key, *default)

    def popitem(self) -> tuple[str, Mapping[str, Any]]:
        self._check("popitem()")
        return super().popitem()

    def clear(self) -> None:
        self._check("clear()")
        super().clear()



@dataclass
class Settings:
    """The user's current choices; a Run/Reset builds a Runner from them. Only the sim thread
    changes them once the loop runs (the gains enforce it: `OwnedGains`)."""

    robot: str = "iiwa14"
    controller: str = "pd"
    gains: OwnedGains = field(default_factory=OwnedGains)  # per controller: the user's overrides
    goals: list[list[float]] = field(default_factory=list)  # []: the robot's own (RobotSpec.goals)
    segment_time: float = 5.0
    dt: float | None = None  # None: auto (stable period for the controller)
    gravity_comp: bool | None = None
    joint_damping: bool = False
    saturate: bool = True
    rotor_inertia: bool | None = None  # None: the robot's default (on for iiwa14)
    controller_model: str = "plant"
    probe_margin: bool = False  # compute a user file's stability margin by extra calls of its code
    # The user's controller files by label (serve --controller-file), their newest version
    # that loaded; every run's scenario carries them (sessions embed the source).
    user_code: dict[str, UserCode] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.gains, OwnedGains):  # (a plain dict given by a caller)
            self.gains = OwnedGains(self.gains)
        if len(self.goals) == 0:
            self.goals = default_goals(self.robot)

    def scenario(self) -> Scenario:
        """The scenario a Run task / Reset builds from these choices (a live hold of an hour)."""
        return Scenario(robot=self.robot, controller=self.controller,
                        gains=dict(self.gains.get(self.controller, {})),
                        goals=[list(map(float, g)) for g in self.goals], segment_time=float(self.segment_time),
                        dt=self.dt, gravity_comp=self.gravity_comp, joint_damping=self.joint_damping,
                        saturate=self.saturate, rotor_inertia=self.rotor_inertia,
                        controller_model=self.controller_model,  # type: ignore[arg-type]
                        user_code=list(self.user_code.values()), probe_margin=self.probe_margin, hold_time=3600.0)


__all__ = ["OwnedGains", "OwnershipError", "Settings"]
