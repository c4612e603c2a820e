"""The scenario: everything that determines a run, as a typed schema (also the session file's).

A `Scenario` (a msgspec Struct) fully determines a run: same scenario ⇒ same log, bit for
bit. Its `events` (typed, `events.py`) are changes applied at the start of a control tick
(gain changes, switches, new goals, a push force, a controller switch, a new control period),
so a live dashboard session replays exactly. Decoding through the schema is the validation: `Scenario.typed()` refuses a
wrong type with one sentence naming the field (`schema_sentence`), `Scenario.validate()`
adds the bounds; robot-dependent checks (q0 inside the limits, per-joint gain lengths) come
in a second pass when the Runner has the robot.
"""

from __future__ import annotations

import math
import typing
from typing import Any, Literal

import msgspec
import numpy as np

from .budget import INT64_TICKS, ticks_for, too_many_ticks
from .controllers import CONTROLLERS
from .errors import KukaLabError
from .events import (
    EVENT_TYPES,
    AnyEvent,
    ControllerData,
    ControllerEvent,
    DtData,
    DtEvent,
    Event,
    ForceData,
    ForceEvent,
    GainsEvent,
    GoalsData,
    GoalsEvent,
    SwitchesData,
    SwitchesEvent,
    check_goals,
    check_segment_times,
)
from .robot import COURSE_GOALS as _COURSE_GOALS
from .robot import default_goals
from .sim import SimOptions
from .user_controller import UserCode

COURSE_GOALS = [list(g) for g in _COURSE_GOALS]
"""The course's goals [m]: iiwa14's default task (each robot's own: `RobotSpec.goals`)."""


class ScenarioError(KukaLabError, ValueError):
    """A scenario (from Python, the CLI or a session file) that cannot run; one sentence."""


_FIELD_HINTS = {
    "goals": "a list of [x, y, z] goals in metres, e.g. [[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]]",
    "events": "a list of events {\"step\": tick, \"kind\": ..., \"data\": {...}}",
    "q0": "one joint angle per joint [rad], or null for home",
    "dq0": "one joint velocity per joint [rad/s], or null for at rest",
    "state0": "the controller's state, one number per state entry, or null for zeros",
}


def _at(raw: Any, field: str) -> Any:
    """The value at msgspec's path `a.b[2].c` in `raw` (None if there is none)."""
    value = raw
    for part in field.replace("[", ".[").split("."):
        try:
            value = value[int(part[1:-1])] if part.startswith("[") else (value[part] if part else value)
        except (KeyError, IndexError, TypeError, ValueError):
            return None
    return value


def schema_sentence(exc: msgspec.ValidationError, raw: Any) -> str:
    """msgspec's "Expected `float | null`, got `str` - at `$.dt`" as a user's sentence:
    "dt: expected a number or null, got 'fast'"."""
    text = str(exc)
    expected, _, where = text.partition(" - at `")
    path = where.rstrip("`") or "$"
    field = path.removeprefix("$.")
    value = _at(raw, field)
    local = field.removeprefix("scenario.")  # (a session file's scenario: the same fields)
    top = local.split(".")[0].split("[")[0]
    if (field == "kind" or field.endswith(".kind")) and expected.startswith("Invalid value"):  # an event's tag
        return f"{field}: unknown event kind {value!r}; choose one of: {', '.join(EVENT_TYPES)}"
    if not expected.startswith(("Expected", "Invalid", "Object")):  # a sentence of our own (__post_init__)
        return f"{field}: {expected}" if field != "$" else expected
    if expected.startswith("Object contains unknown field"):
        name = expected.split("`")[1] if "`" in expected else "?"
        allowed = ""
        if field.endswith(".data"):  # an event's data: name the fields its kind has
            kind = _at(raw, field.removesuffix(".data") + ".kind")
            data_type = typing.get_type_hints(EVENT_TYPES[kind]).get("data") if kind in EVENT_TYPES else None
            fields = getattr(data_type, "__struct_fields__", None)
            if fields:
                allowed = f"; a {kind} event's data has {', '.join(fields)}"
        return f"{field + ': ' if field != '$' else ''}unknown field {name!r}{allowed}"
    if expected.startswith("Object missing required field"):
        name = expected.split("`")[1] if "`" in expected else "?"
        return f"{field + ': ' if field != '$' else ''}missing field {name!r}"
    if expected.startswith("Invalid enum value"):
        choices = typing.get_args(typing.get_type_hints(Scenario).get(top, type(None)))
        if choices and local == top:
            where = "" if field == top else f"{field}: "
            return f"{where}unknown {top.replace('_', ' ')} {value!r}; choose one of: {', '.join(map(str, choices))}"
    expected = expected.split(", got ")[0]
    words = (expected.replace("Expected `", "expected ").replace("`", "").replace("float", "a number")
             .replace("int", "an integer").replace("null", "null").replace("array", "a list")
             .replace("str", "text").replace("object", "an object").replace(" | ", " or "))
    hint = f" ({top} is {_FIELD_HINTS[top]})" if top in _FIELD_HINTS and "." not in local else ""
    got = "" if value is None else f", got {value!r}"
    return f"{field}: {words}{got}{hint}" if field != "$" else f"scenario: {words}"


def make_event(step: int, kind: str, data: Any = None) -> AnyEvent:
    """The typed event of `kind` at control tick `step` with `data` (a dict, as a session file
    has it, or the kind's data Struct): decoded through its schema, so ScenarioError names the
    field if it does not fit. E.g. `make_event(1200, "gains", {"P": 150.0})`."""
    try:  # (numpy numbers and arrays, a student's natural input, as the numbers and lists they hold)
        raw = msgspec.to_builtins({"step": step, "kind": kind, "data": {} if data is None else data},
                                  enc_hook=_builtin)
    except TypeError as exc:
        raise ScenarioError(f"event at step {step} ({kind}): {exc}") from None
    try:
        return msgspec.convert(raw, AnyEvent)
    except msgspec.ValidationError as exc:
        sentence = schema_sentence(exc, raw).removeprefix("data: ")
        raise ScenarioError(f"event at step {step} ({kind}): {sentence}") from None


class Scenario(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Everything that determines a run (SI units). `dt=None` picks a stable period."""

    robot: str = "iiwa14"
    controller: str = "pd"
    gains: dict[str, Any] = {}
    # [] (the default): the robot's own default task, `RobotSpec.goals`, filled in at
    # construction, so a scenario (and the session that records it) always lists its goals.
    goals: list[list[float]] = []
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
    # The starting joint velocities [rad/s] (None: at rest) and the starting law's state
    # (`Controller.state`, None: zeros): a run continued from a recorded tick (the dashboard's
    # *Continue from here*) starts from that row's (q, q̇, state). Optional: older sessions read as before.
    dq0: list[float] | None = None
    state0: list[float] | None = None
    events: list[AnyEvent] = []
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
    # Whether the stability margin (and, without dt, the automatic control period) of a user's
    # law is computed: that calls its code more than once per tick (a second module instance,
    # prints discarded). Off by default: user code is called exactly once per tick. Built-in
    # laws are always probed. (Optional, so sessions without it read as before.)
    probe_margin: bool = False
    # The divergence guard's bounds: a run stops when |q̇| > max_velocity [rad/s] or |q̈| >
    # max_acceleration [rad/s²] (or a value is non-finite). None: the simulator's defaults
    # (SimOptions: 100 rad/s, 1e6 rad/s²). kuka_lab.course widens them to a runaway-only
    # guard, as its loop has none; the session records them so a re-run stops where it did.
    max_velocity: float | None = None
    max_acceleration: float | None = None

    def __post_init__(self) -> None:
        # (len(), not truth: goals may be a numpy array, checked like the list it holds by typed())
        if len(self.goals) == 0:  # (an unknown robot gets the course's: validation names the robot)
            self.goals = default_goals(self.robot)

    def user_controller(self, label: str) -> UserCode | None:
        """The embedded user controller named `label`, if any."""
        return next((c for c in self.user_code if c.label == label), None)

    def embedded_code(self) -> list[UserCode]:
        """Every user source this scenario would execute: `user_code` and the new versions
        carried by "controller" events (hot reloads). ScenarioError if one is malformed."""
        # (Events given as dicts are typed first; typed ones are read as they are: no second decode.)
        events = self.events if all(isinstance(e, Event) for e in self.events) else self.typed().events
        out = list(self.user_code)
        out.extend(e.data.code for e in events if isinstance(e, ControllerEvent) and e.data.code)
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
        in a session file is), events given as dicts become typed events, numpy arrays and
        numbers become lists and numbers (checked as those are). ScenarioError if not."""
        try:
            raw = msgspec.to_builtins(self, enc_hook=_builtin)
        except TypeError as exc:  # e.g. a complex number or an object no JSON file can hold
            raise ScenarioError(f"scenario: {exc} (every value is a number, text, a list or a dict)") from None
        try:
            return msgspec.convert(raw, type(self))
        except msgspec.ValidationError as exc:
            raise ScenarioError(schema_sentence(exc, raw)) from None

    def validate(self) -> None:
        """Raise ValueError with a sentence naming the first bad field (checked on `typed()`,
        so numpy values get the same verdict as the lists and numbers they hold)."""
        s = self.typed()
        if s.controller not in CONTROLLERS and s.user_controller(s.controller) is None:
            raise ScenarioError(f"unknown controller {s.controller!r}; choose one of: {', '.join(CONTROLLERS)} "
                             f"or a file path/to/controller.py")
        for code in s.embedded_code():
            code.check_hash()
        try:
            check_goals(s.goals)
            check_segment_times(s.segment_time, len(s.goals))
        except ValueError as exc:
            raise ScenarioError(str(exc)) from None
        if not (math.isfinite(s.hold_time) and s.hold_time >= 0):
            raise ScenarioError(f"hold time must be ≥ 0 s, got {s.hold_time}")
        if s.duration is not None and not (math.isfinite(s.duration) and s.duration > 0):
            raise ScenarioError(f"duration must be a positive number of seconds, got {s.duration}")
        if not math.isfinite(s.total_time()):  # (segments and hold each finite, their sum overflowed)
            raise ScenarioError(f"the run's segment times and hold time add up to {s.total_time()} s; give finite "
                                "durations")
        if s.dt is not None:
            SimOptions(dt=s.dt).validate()
        # A tick count past int64 (dt = 1e-320, or 1e300 s) is no run: refused here, not overflowed later.
        for dt in [d for d in (s.dt,) if d is not None] + [e.data.dt for e in s.events if isinstance(e, DtEvent)]:
            if ticks_for(s.total_time(), dt) >= INT64_TICKS:
                raise ScenarioError(f"{too_many_ticks(s.total_time(), dt)}; use a larger control period (dt) or "
                                    "a shorter run")
        for name, values in (("dq0", s.dq0), ("state0", s.state0)):
            if values is not None and not all(math.isfinite(v) for v in values):
                raise ScenarioError(f"{name} must be finite numbers, got {values}")
        if s.armature is not None and not all(isinstance(a, (int, float)) and math.isfinite(a) and a >= 0
                                              for a in s.armature):
            raise ScenarioError(f"armature must be finite values ≥ 0 [kg·m²], got {s.armature}")
        if s.controller_model == "course" and not s.robot.startswith("iiwa14"):
            raise ScenarioError(f"controller_model 'course' needs an iiwa14 arm (the course's inertias are the "
                             f"iiwa's), got robot {s.robot!r}")
        SimOptions(substeps=s.substeps, integrator=s.integrator, joint_limits=s.joint_limits).validate()
        for name, bound, unit in (("max_velocity", s.max_velocity, "rad/s"), ("max_acceleration", s.max_acceleration,
                                                                              "rad/s²")):
            if bound is not None and not (math.isfinite(bound) and bound > 0):
                raise ScenarioError(f"{name} (the divergence guard) must be a finite number > 0 {unit}, got {bound}")


def _builtin(value: Any) -> Any:
    """msgspec's hook for what it cannot encode: numpy arrays and numbers as lists and numbers."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise NotImplementedError  # (msgspec then raises TypeError naming the type)


__all__ = [
    "COURSE_GOALS",
    "EVENT_TYPES",
    "AnyEvent",
    "ControllerData",
    "ControllerEvent",
    "DtData",
    "DtEvent",
    "Event",
    "ForceData",
    "ForceEvent",
    "GainsEvent",
    "GoalsData",
    "GoalsEvent",
    "Scenario",
    "ScenarioError",
    "SwitchesData",
    "SwitchesEvent",
    "make_event",
    "schema_sentence",
]
