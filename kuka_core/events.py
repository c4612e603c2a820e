"""Events: the typed changes a run applies at the start of a control tick.

A scenario's `events` replay a live session exactly: each event is one msgspec Struct of a
tagged union (`AnyEvent`), tagged by `kind`, so the session file keeps its shape

    {"kind": "gains", "step": 1200, "data": {"P": 150.0}}

and decoding a file (or `Scenario.typed()` for one built in Python) *is* the validation:
the types, the field names and every value check that needs no robot (finite goals in
metres, positive segment times and control periods, finite forces) run in `__post_init__`,
which msgspec reports with the path (`events[3].data: …`). What needs the robot or the
controller (a gain's name and per-joint length, rotor data, a controller's name) is checked
by the Runner before the first tick. The Runner applies each kind with one method.

    GainsEvent       data = gain changes for the current controller (its Gains schema)
    SwitchesEvent    data = SwitchesData: gravity_comp / joint_damping / saturate / rotor_inertia
    GoalsEvent       data = GoalsData: go to `goals` from the current state in `segment_time`
                     each, or keep a running task's `due` times [s]
    ControllerEvent  data = ControllerData: switch to `name` with `gains`; `code`: a user
                     file's new version from this tick on (the dashboard's hot reload)
    ForceEvent       data = ForceData: a constant push on the end effector [N]
    DtEvent          data = DtData: a new control period [s]
"""

from __future__ import annotations

import math
from typing import Annotated, Any, ClassVar

import msgspec

from .sim import SimOptions
from .targets import MAX_POSITION_M, far_coordinate
from .user_controller import UserCode

MAX_GOAL_M = MAX_POSITION_M  # |goal coordinate| bound [m] (targets.far_coordinate: the rule goals and IK share)
MIN_SEGMENT_S = 1e-6  # shortest min-jerk segment [s] (its 1/T⁵ overflows below)

Vec3 = tuple[float, float, float]
Step = Annotated[int, msgspec.Meta(ge=0)]


def _finite(values: Any) -> bool:
    return all(math.isfinite(v) for v in values)


def check_segment_times(segment_time: float | list[float], n_goals: int) -> None:
    """Positive seconds ≥ MIN_SEGMENT_S, one or one per goal (ValueError otherwise)."""
    seg = segment_time if isinstance(segment_time, list) else [segment_time]
    if len(seg) not in (1, n_goals):
        raise ValueError(f"segment time has {len(seg)} value{'s' if len(seg) != 1 else ''} for {n_goals} "
                         f"goal{'s' if n_goals != 1 else ''}: give one for all, or one per goal, got {segment_time}")
    if not _finite(seg) or min(seg) <= 0:
        raise ValueError(f"segment time must be positive seconds (one, or one per goal), got {segment_time}")
    if min(seg) < MIN_SEGMENT_S:
        raise ValueError(f"segment time must be at least {MIN_SEGMENT_S:g} s, got {segment_time}")


def check_goals(goals: list[Any]) -> None:
    """Finite x y z [m] within MAX_GOAL_M of the base (ValueError naming the goal otherwise)."""
    for k, g in enumerate(goals):
        if len(g) != 3 or not _finite(g):
            raise ValueError(f"goal {k + 1} must be three finite numbers x y z [m], got {list(g)}")
        if far_coordinate(g) is not None:
            raise ValueError(f"goal {k + 1} {list(g)} is more than {MAX_GOAL_M:g} m from the base; goals are in metres")


# -- what each kind carries ----------------------------------------------------------------

class SwitchesData(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True):
    """Simulator switches turned on/off (unset: unchanged)."""

    gravity_comp: bool | None = None
    joint_damping: bool | None = None
    saturate: bool | None = None
    rotor_inertia: bool | None = None

    def changes(self) -> dict[str, bool]:
        """The switches this event sets: {name: on}."""
        return {k: v for k, v in msgspec.structs.asdict(self).items() if v is not None}


class GoalsData(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True):
    """New goals [m]: from the current state in `segment_time` [s] each, or at a running
    task's `due` times [s] (absolute, one per goal)."""

    goals: Annotated[list[Vec3], msgspec.Meta(min_length=1)]
    segment_time: float | list[float] = 2.0
    due: list[float] | None = None
    target: int | None = None  # (the dashboard's Follow: which goal is being dragged)

    def __post_init__(self) -> None:
        check_goals(self.goals)
        check_segment_times(self.segment_time, len(self.goals))
        # (The lengths of `due` and `goals` are not compared: the pairs present are used,
        # which is what sessions of every version have done.)
        if self.due is not None and not _finite(self.due):
            raise ValueError(f"due must be finite times [s], got {self.due}")


class ControllerData(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True):
    """Switch to the controller `name` (a built-in or a user file's label) with `gains`."""

    name: str
    gains: dict[str, Any] = {}
    code: UserCode | None = None  # a reloaded user file: its new source takes over at this tick

    def __post_init__(self) -> None:
        if self.code is not None and self.code.label != self.name:
            raise ValueError(f"a controller event for {self.name!r} carries the code of {self.code.label!r}")


class ForceData(msgspec.Struct, forbid_unknown_fields=True):
    """A constant push on the end effector [N] from this tick on (zero: none)."""

    force: Vec3 = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if not _finite(self.force):
            raise ValueError(f"force must be three finite numbers [N], got {list(self.force)}")


class DtData(msgspec.Struct, forbid_unknown_fields=True):
    """A new control period [s] from this tick on."""

    dt: float

    def __post_init__(self) -> None:
        SimOptions(dt=self.dt).validate()


# -- the events ----------------------------------------------------------------------------

class Event(msgspec.Struct, tag_field="kind", forbid_unknown_fields=True, kw_only=True):
    """A change applied at the start of control tick `step` (t = step·dt). Abstract: one of
    the subclasses below; `kind` is the tag the session file carries."""

    kind: ClassVar[str]
    step: Step


class GainsEvent(Event, tag="gains", kw_only=True):
    """New values for some of the current controller's gains (unnamed ones are kept)."""

    kind: ClassVar[str] = "gains"
    data: dict[str, Any] = {}


class SwitchesEvent(Event, tag="switches", kw_only=True):
    """Simulator switches on/off."""

    kind: ClassVar[str] = "switches"
    data: SwitchesData = msgspec.field(default_factory=SwitchesData)


class GoalsEvent(Event, tag="goals", kw_only=True):
    """New goals (follow from the current state, or a running task's moved goals)."""

    kind: ClassVar[str] = "goals"
    data: GoalsData


class ControllerEvent(Event, tag="controller", kw_only=True):
    """Another controller (or a user file's new version) from this tick on."""

    kind: ClassVar[str] = "controller"
    data: ControllerData


class ForceEvent(Event, tag="force", kw_only=True):
    """A push on the end effector from this tick on."""

    kind: ClassVar[str] = "force"
    data: ForceData = msgspec.field(default_factory=ForceData)


class DtEvent(Event, tag="dt", kw_only=True):
    """A new control period from this tick on."""

    kind: ClassVar[str] = "dt"
    data: DtData


AnyEvent = GainsEvent | SwitchesEvent | GoalsEvent | ControllerEvent | ForceEvent | DtEvent
"""Every event kind (the session file's `events`, format version 4)."""

EVENT_TYPES: dict[str, type[Event]] = {cls.kind: cls for cls in
                                       (GainsEvent, SwitchesEvent, GoalsEvent, ControllerEvent, ForceEvent, DtEvent)}
"""The event class of each `kind`."""


__all__ = ["EVENT_TYPES", "MAX_GOAL_M", "MIN_SEGMENT_S", "AnyEvent", "ControllerData", "ControllerEvent", "DtData",
           "DtEvent", "Event", "ForceData", "ForceEvent", "GainsEvent", "GoalsData", "GoalsEvent", "SwitchesData",
           "SwitchesEvent", "check_goals", "check_segment_times"]
