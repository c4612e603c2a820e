"""The scenario: everything that determines a run, as a typed schema (also the session file's).

A `Scenario` (a msgspec Struct) fully determines a run: same scenario ⇒ same log, bit for
bit. `Event`s are changes applied at the start of a control tick (gain changes, switches, new
goals, a push force, a controller switch, a new control period), so a live dashboard session
replays exactly. Decoding through the schema is the validation: `Scenario.typed()` refuses a
wrong type with one sentence naming the field (`schema_sentence`), `Scenario.validate()`
adds the bounds; robot-dependent checks (q0 inside the limits, per-joint gain lengths) come
in a second pass when the Runner has the robot.
"""

from __future__ import annotations

import math
import typing
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from .controllers import CONTROLLERS
from .errors import KukaLabError
from .sim import SimOptions
from .user_controller import UserCode

COURSE_GOALS = [[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]]
MAX_GOAL_M = 1e3  # |goal coordinate| bound [m]
MIN_SEGMENT_S = 1e-6  # shortest min-jerk segment [s]


class Event(msgspec.Struct, forbid_unknown_fields=True):
    """A change applied at the start of control tick `step` (t = step·dt).

    kind: "gains" (data = gain changes), "switches" (data = gravity_comp / joint_damping /
    saturate / rotor_inertia booleans), "goals" (data = {"goals": [[x,y,z],…], "segment_time": s} to go there
    from the current state, or {"goals": …, "due": [t1, …]} to keep a task's due times),
    "controller" (data = {"name": …, "gains": {…}}, and for a user's file optionally "code": a
    `UserCode` as a dict — the file's new version, which replaces that label's code from this
    tick on: the dashboard's hot reload), "force" (data = {"force": [fx,fy,fz]} N),
    "dt" (data = {"dt": s}, a new control period from this tick on).
    """

    step: int
    kind: Literal["gains", "switches", "goals", "controller", "force", "dt"]
    data: dict[str, Any] = {}

    def typed_data(self) -> msgspec.Struct | dict[str, Any]:
        """`data` decoded through its kind's schema (`EVENT_DATA`); ScenarioError naming the
        event and the field if it does not fit. Gains stay a dict: their schema is the
        controller's, checked when they are applied to it."""
        schema = EVENT_DATA[self.kind]
        try:
            return msgspec.convert(self.data, schema)
        except msgspec.ValidationError as exc:
            raise ScenarioError(f"event at step {self.step} ({self.kind}): {schema_sentence(exc, self.data)}") from None


Finite = Annotated[float, msgspec.Meta()]  # (finiteness is checked where it matters, with its own sentence)
Vec3 = tuple[float, float, float]


class SwitchesData(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True):
    """Simulator switches turned on/off by an event (unset: unchanged)."""

    gravity_comp: bool | None = None
    joint_damping: bool | None = None
    saturate: bool | None = None
    rotor_inertia: bool | None = None


class GoalsData(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True):
    """New goals [m]: from the current state in `segment_time` [s] each, or at the task's `due` times [s]."""

    goals: Annotated[list[Vec3], msgspec.Meta(min_length=1)]
    segment_time: float | list[float] = 2.0
    due: list[float] | None = None
    target: int | None = None  # (the dashboard's Follow: which goal is being dragged)


class ControllerData(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True):
    """Switch to the controller `name` (a built-in or an embedded user file's label) with `gains`."""

    name: str
    gains: dict[str, Any] = {}
    code: UserCode | None = None  # a reloaded user file: its new source takes over at this tick


class ForceData(msgspec.Struct, forbid_unknown_fields=True):
    """A constant push on the end effector [N] from this tick on."""

    force: Vec3 = (0.0, 0.0, 0.0)


class DtData(msgspec.Struct, forbid_unknown_fields=True):
    """A new control period [s] from this tick on."""

    dt: float


EVENT_DATA: dict[str, Any] = {"gains": dict[str, Any], "switches": SwitchesData, "goals": GoalsData,
                              "controller": ControllerData, "force": ForceData, "dt": DtData}
"""The schema of each event kind's `data` (the session file's format, version 3)."""


class ScenarioError(KukaLabError, ValueError):
    """A scenario (from Python, the CLI or a session file) that cannot run; one sentence."""


_FIELD_HINTS = {
    "goals": "a list of [x, y, z] goals in metres, e.g. [[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]]",
    "events": "a list of events {\"step\": tick, \"kind\": ..., \"data\": {...}}",
    "q0": "one joint angle per joint [rad], or null for home",
}


def schema_sentence(exc: msgspec.ValidationError, raw: Any) -> str:
    """msgspec's "Expected `float | null`, got `str` - at `$.dt`" as a user's sentence:
    "dt: expected a number or null, got 'fast'"."""
    text = str(exc)
    expected, _, where = text.partition(" - at `")
    path = where.rstrip("`") or "$"
    field = path.removeprefix("$.")
    value: Any = raw
    for part in field.replace("[", ".[").split("."):
        try:
            value = value[int(part[1:-1])] if part.startswith("[") else (value[part] if part else value)
        except (KeyError, IndexError, TypeError, ValueError):
            value = None
            break
    top = field.split(".")[0].split("[")[0]
    if expected.startswith("Invalid enum value"):
        allowed = typing.get_args(typing.get_type_hints(Scenario).get(top, type(None)))
        if allowed and field == top:
            return f"unknown {field.replace('_', ' ')} {value!r}; choose one of: {', '.join(map(str, allowed))}"
        if field.endswith(".kind"):  # an event's kind
            kinds = typing.get_args(typing.get_type_hints(Event)["kind"])
            return f"{field}: unknown event kind {value!r}; choose one of: {', '.join(kinds)}"
    expected = expected.split(", got `")[0]
    words = (expected.replace("Expected `", "expected ").replace("`", "").replace("float", "a number")
             .replace("int", "an integer").replace("null", "null").replace("array", "a list")
             .replace("str", "text").replace("object", "an object").replace(" | ", " or "))
    hint = f" ({top} is {_FIELD_HINTS[top]})" if top in _FIELD_HINTS else ""
    got = "" if value is None else f", got {value!r}"
    return f"{field}: {words}{got}{hint}" if field != "$" else f"scenario: {words}"


def event_code(raw: Any) -> UserCode:
    """A "controller" event's "code" (a UserCode as a dict) decoded; ScenarioError if not."""
    if isinstance(raw, UserCode):
        return raw
    try:
        return msgspec.convert(raw, UserCode)
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"a controller event's code: {exc}") from None


class Scenario(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Everything that determines a run (SI units). `dt=None` picks a stable period."""

    robot: str = "iiwa14"
    controller: str = "pd"
    gains: dict[str, Any] = {}
    goals: list[list[float]] = msgspec.field(default_factory=lambda: [list(g) for g in COURSE_GOALS])
    segment_time: float | list[float] = 5.0
    hold_time: float = 2.0  # simulated after the last goal is due [s]
    duration: float | None = None  # total simulated time [s]; None: segments + hold_time
    dt: float | None = None
    substeps: int = 1
    integrator: str = "semi_implicit_euler"
    gravity_comp: bool | None = None  # None: the controller's course default
    joint_damping: bool = False
    saturate: bool = True
    joint_limits: str = "clamp"
    q0: list[float] | None = None
    events: list[Event] = []
    # "auto": the compiled tick when it is built and supports the controller and robot,
    # else the Python one. A session records the engine it used (re-runs are bit for bit
    # only on the same engine; the two agree to rounding).
    engine: Literal["auto", "native", "python"] = "auto"
    # The motors' reflected rotor inertia in the plant (Pinocchio's model.armature). None: the
    # robot's default (on for iiwa14, off for iiwa14-course and arms without rotor data).
    rotor_inertia: bool | None = None
    # The armature applied when the rotor inertia is on [kg·m², one per joint]; None: the
    # robot's data (Drake's figures for the iiwa). Sessions record it, so a re-run does not
    # depend on a later version's figures.
    armature: list[float] | None = None
    # The model the controller computes with (computed torque's M, osc's M⁻¹, impedance's g):
    # "plant" = the simulated arm as it is now (follows the rotor switch), "links_only" = the
    # plant without rotor inertia, "course" = the iiwa14-course inertias (iiwa arms only).
    controller_model: Literal["plant", "links_only", "course"] = "plant"
    # Users' own controllers available in this run (`controller` may name one by its label,
    # e.g. "my_pd.py"). The source travels in the session: running it is code execution,
    # so `kuka-lab run --session` asks for --allow-code (see user_controller.py).
    user_code: list[UserCode] = []

    def user_controller(self, label: str) -> UserCode | None:
        """The embedded user controller named `label`, if any."""
        return next((c for c in self.user_code if c.label == label), None)

    def embedded_code(self) -> list[UserCode]:
        """Every user source this scenario would execute: `user_code` and the new versions
        carried by "controller" events (hot reloads). ScenarioError if one is malformed."""
        out = list(self.user_code)
        for e in self.events:
            data = e.data if isinstance(e, Event) else dict(e).get("data", {})
            if isinstance(data, dict) and data.get("code") is not None:
                out.append(event_code(data["code"]))
        return out

    def segment_times(self) -> list[float]:
        seg = np.broadcast_to(np.asarray(self.segment_time, dtype=float), (len(self.goals),))
        return [float(s) for s in seg]

    def total_time(self) -> float:
        """Simulated time of the run [s]: `duration`, or the segments plus the hold time."""
        if self.duration is not None:
            return float(self.duration)
        return float(sum(self.segment_times()) + self.hold_time)

    def typed(self) -> Scenario:
        """This scenario decoded through its own schema: types checked (a `Scenario(dt="fast")`
        or `goals=[0.7, 0.2, 0.7]` made in Python is refused here with a sentence, as the same
        in a session file is), events given as dicts become `Event`s. ScenarioError if not."""
        raw = msgspec.to_builtins(self)
        try:
            return msgspec.convert(raw, type(self))
        except msgspec.ValidationError as exc:
            raise ScenarioError(schema_sentence(exc, raw)) from None

    def validate(self) -> None:
        """Raise ValueError with a sentence naming the first bad field."""
        self.typed()
        if self.controller not in CONTROLLERS and self.user_controller(self.controller) is None:
            raise ScenarioError(f"unknown controller {self.controller!r}; choose one of: {', '.join(CONTROLLERS)} "
                             f"or a file path/to/controller.py")
        for code in self.embedded_code():
            code.check_hash()
        if not self.goals:
            raise ScenarioError("at least one goal is needed")
        for k, g in enumerate(self.goals):
            if len(g) != 3 or not all(math.isfinite(v) for v in g):
                raise ScenarioError(f"goal {k + 1} must be three finite numbers x y z [m], got {g}")
            if max(abs(v) for v in g) > MAX_GOAL_M:  # a typo, not an experiment: the arms reach ~1.3 m
                raise ScenarioError(f"goal {k + 1} {g} is more than {MAX_GOAL_M:g} m from the base; goals are in metres")
        seg = np.asarray(self.segment_time, dtype=float).reshape(-1)
        if seg.size not in (1, len(self.goals)) or not np.all(np.isfinite(seg)) or np.any(seg <= 0):
            raise ScenarioError(f"segment time must be positive seconds (one, or one per goal), got {self.segment_time}")
        if np.any(seg < MIN_SEGMENT_S):  # min-jerk's 1/T⁵ overflows, and it would be a jump anyway
            raise ScenarioError(f"segment time must be at least {MIN_SEGMENT_S:g} s, got {self.segment_time}")
        if not (math.isfinite(self.hold_time) and self.hold_time >= 0):
            raise ScenarioError(f"hold time must be ≥ 0 s, got {self.hold_time}")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ScenarioError(f"duration must be a positive number of seconds, got {self.duration}")
        if self.dt is not None:
            SimOptions(dt=self.dt).validate()
        if self.armature is not None and not all(isinstance(a, (int, float)) and math.isfinite(a) and a >= 0
                                                 for a in self.armature):
            raise ScenarioError(f"armature must be finite values ≥ 0 [kg·m²], got {self.armature}")
        if self.controller_model == "course" and not self.robot.startswith("iiwa14"):
            raise ScenarioError(f"controller_model 'course' needs an iiwa14 arm (the course's inertias are the "
                             f"iiwa's), got robot {self.robot!r}")
        SimOptions(substeps=self.substeps, integrator=self.integrator, joint_limits=self.joint_limits).validate()


__all__ = [
    "COURSE_GOALS",
    "EVENT_DATA",
    "ControllerData",
    "DtData",
    "Event",
    "ForceData",
    "GoalsData",
    "Scenario",
    "ScenarioError",
    "SwitchesData",
    "event_code",
    "schema_sentence",
]
