"""The dashboard's commands: what a viewer asks the sim thread to do, typed and checked.

A GUI callback posts `(kind, data)`, e.g. `("step", {"n": 10})`; `decode_command` turns it into
one Struct of the tagged union `AnyCommand` (tagged by `kind`), so decoding *is* the check: the
field names and types, and every value check that needs no robot or controller (finite goals
in metres, a speed of the panel's, a step of 1…MAX_STEP_TICKS ticks), run in `__post_init__`.
A bad command is refused with one `CommandError` sentence in the poster's thread and never
reaches the sim thread. What needs the running controller (a gain's name and per-joint length,
a controller's or robot's name) is checked where it is applied, in the sim thread.

Every command carries `viewer`, the viser client id of the tab that sent it (None from code
and tests), so what the loop says about a command can name or skip its sender.

The commands that become a recorded run event carry that event's data type from
`kuka_core.events` (`SwitchesData`, `GoalsData`, `ForceData`, `DtData`), so the dashboard and
a session file check a value the same way:

    pause, resume, toggle_pause, run_task, reset, defaults    no data
    step       StepData(n)              n control ticks, then paused
    speed      SpeedData(speed)         sim seconds per wall second (one of SPEEDS)
    robot      RobotData(name)          another arm (a new idle run)
    settings   SettingsData(...)        choices for the next Run/Reset (dt, segment time, …)
    controller ControllerChoice(name)   switch now, with the gains remembered for it
    user_code  UserCodeData(code, …)    a controller file's new version loaded
    gains      dict[str, Any]           gain changes for the current controller
    remember_gains StoredGains(...)     gains for another controller, used when it is selected
    switches   SwitchesData             simulator switches
    goals      GoalsRequest(GoalsData)  the goals shown, and what to do with them (`mode`)
    force      ForceData                a push on the end effector [N]
"""

from __future__ import annotations

import math
import typing
from typing import Any, ClassVar, Literal

import msgspec

from kuka_core.events import DtData, ForceData, GoalsData, SwitchesData, check_segment_times
from kuka_core.scenario import Scenario
from kuka_core.user_controller import UserCode

SPEEDS: tuple[float, ...] = (0.1, 0.25, 0.5, 1.0, 2.0, math.inf)
"""The real-time factors a run can be paced at (inf: as fast as possible)."""
MAX_STEP_TICKS = 10_000  # most ticks one Step runs: the sim thread holds the log lock meanwhile
CONTROLLER_MODELS = ("plant", "links_only", "course")  # (Scenario.controller_model's values)


class CommandError(ValueError):
    """A command refused before it reached the sim thread (one sentence)."""


# -- what each kind carries ----------------------------------------------------------------

class NoData(msgspec.Struct, forbid_unknown_fields=True):
    """A command that takes no data (any field given is refused)."""


class StepData(msgspec.Struct, forbid_unknown_fields=True):
    """Run `n` control ticks, then stay paused."""

    n: int = 1

    def __post_init__(self) -> None:
        if not 1 <= self.n <= MAX_STEP_TICKS:
            raise ValueError(f"n must be a whole number of ticks from 1 to {MAX_STEP_TICKS}, got {self.n}")


class SpeedData(msgspec.Struct, forbid_unknown_fields=True):
    """Sim seconds per wall second (math.inf: as fast as possible)."""

    speed: float

    def __post_init__(self) -> None:
        if self.speed not in SPEEDS:
            raise ValueError(f"speed must be one of {', '.join(f'{s:g}' for s in SPEEDS)}, got {self.speed:g}")


class RobotData(msgspec.Struct, forbid_unknown_fields=True):
    """Another arm by name (whether it loads is checked by loading it, in the sim thread)."""

    name: str

    def __post_init__(self) -> None:
        if not self.name.strip():
            raise ValueError("name must name a robot, got an empty name")


class SettingsData(msgspec.Struct, forbid_unknown_fields=True, omit_defaults=True):
    """The user's choices for the next Run/Reset (unset: unchanged). `dt=None`: auto, the
    stable period for the controller; a number [s] also takes effect at once."""

    controller: str | msgspec.UnsetType = msgspec.UNSET
    dt: float | None | msgspec.UnsetType = msgspec.UNSET
    segment_time: float | msgspec.UnsetType = msgspec.UNSET
    gravity_comp: bool | None | msgspec.UnsetType = msgspec.UNSET
    controller_model: str | msgspec.UnsetType = msgspec.UNSET
    probe_margin: bool | msgspec.UnsetType = msgspec.UNSET  # probe a user file's margin (extra calls of its code)

    def __post_init__(self) -> None:
        if isinstance(self.dt, float):
            DtData(dt=self.dt)  # (its check: 0 < dt ≤ 0.1 s)
        if isinstance(self.segment_time, float):
            check_segment_times(self.segment_time, 1)
        if isinstance(self.controller_model, str) and self.controller_model not in CONTROLLER_MODELS:
            raise ValueError(f"controller_model must be one of {', '.join(CONTROLLER_MODELS)}, "
                             f"got {self.controller_model!r}")

    def changes(self) -> dict[str, Any]:
        """The settings this command sets: {name: value} (None is a value: dt auto)."""
        return {f: getattr(self, f) for f in self.__struct_fields__ if getattr(self, f) is not msgspec.UNSET}


class ControllerChoice(msgspec.Struct, forbid_unknown_fields=True):
    """Switch to the controller `name` (a built-in or a user file's label) now."""

    name: str


class StoredGains(msgspec.Struct, forbid_unknown_fields=True):
    """Gain changes for `controller`, which is not the one running: remembered in the sim
    thread's settings and checked when that controller is selected."""

    controller: str
    gains: dict[str, Any]


class UserCodeData(msgspec.Struct, forbid_unknown_fields=True):
    """A controller file's new version that loaded, and the names its GAINS has now."""

    code: UserCode
    gain_names: list[str]


class GoalsRequest(GoalsData, forbid_unknown_fields=True, omit_defaults=True):
    """Every goal shown [m] (the next Run task runs them all) and what to do now (`mode`):
    "settings" only remembers them; "task" moves a running task's goals (keeping their due
    times); "follow" goes to goals[target] now from the current state in `segment_time` [s];
    "restore" (Follow switched off) puts a running task back on its schedule."""

    mode: Literal["settings", "task", "follow", "restore"] = "settings"
    segment_time: float | list[float] = 1.0  # (a Follow move's; GoalsData's default is a task's)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.due is not None:
            raise ValueError("due is set by the loop from the running task's schedule; leave it out")
        if self.target is not None and not 0 <= self.target < len(self.goals):
            raise ValueError(f"target must be a goal index from 0 to {len(self.goals) - 1}, got {self.target}")

    def follow_target(self) -> int:
        """The goal Follow goes to: `target`, else the last one."""
        return len(self.goals) - 1 if self.target is None else self.target


# -- the commands --------------------------------------------------------------------------

class Command(msgspec.Struct, tag_field="kind", forbid_unknown_fields=True, kw_only=True):
    """A request from a viewer (abstract: one of the subclasses). `viewer`: the viser client
    id of the tab that sent it, None from code."""

    kind: ClassVar[str]
    viewer: int | None = None


class NoDataCommand(Command, kw_only=True):
    """A command without data (abstract)."""

    data: NoData = msgspec.field(default_factory=NoData)


class PauseCommand(NoDataCommand, tag="pause", kw_only=True):
    kind: ClassVar[str] = "pause"


class ResumeCommand(NoDataCommand, tag="resume", kw_only=True):
    """Resume (refused while a diverged run stays stopped)."""

    kind: ClassVar[str] = "resume"


class TogglePauseCommand(NoDataCommand, tag="toggle_pause", kw_only=True):
    kind: ClassVar[str] = "toggle_pause"


class StepCommand(Command, tag="step", kw_only=True):
    kind: ClassVar[str] = "step"
    data: StepData = msgspec.field(default_factory=StepData)


class SpeedCommand(Command, tag="speed", kw_only=True):
    kind: ClassVar[str] = "speed"
    data: SpeedData


class RunTaskCommand(NoDataCommand, tag="run_task", kw_only=True):
    """A new recorded task run from the settings."""

    kind: ClassVar[str] = "run_task"


class ContinueCommand(Command, tag="continue", kw_only=True):
    """A new recorded task run of `data`: a replayed run continued from one of its ticks
    (`kuka_core.continuation`; checked by the Runner when applied)."""

    kind: ClassVar[str] = "continue"
    data: Scenario


class ResetCommand(NoDataCommand, tag="reset", kw_only=True):
    """A new idle run holding home (a run the guard stopped resumes)."""

    kind: ClassVar[str] = "reset"


class RobotCommand(Command, tag="robot", kw_only=True):
    kind: ClassVar[str] = "robot"
    data: RobotData


class SettingsCommand(Command, tag="settings", kw_only=True):
    kind: ClassVar[str] = "settings"
    data: SettingsData = msgspec.field(default_factory=SettingsData)


class ControllerCommand(Command, tag="controller", kw_only=True):
    kind: ClassVar[str] = "controller"
    data: ControllerChoice


class UserCodeCommand(Command, tag="user_code", kw_only=True):
    kind: ClassVar[str] = "user_code"
    data: UserCodeData


class GainsCommand(Command, tag="gains", kw_only=True):
    """Gain changes for the current controller (checked against its schema when applied)."""

    kind: ClassVar[str] = "gains"
    data: dict[str, Any] = {}


class RememberGainsCommand(Command, tag="remember_gains", kw_only=True):
    kind: ClassVar[str] = "remember_gains"
    data: StoredGains


class SwitchesCommand(Command, tag="switches", kw_only=True):
    kind: ClassVar[str] = "switches"
    data: SwitchesData = msgspec.field(default_factory=SwitchesData)


class GoalsCommand(Command, tag="goals", kw_only=True):
    kind: ClassVar[str] = "goals"
    data: GoalsRequest


class ForceCommand(Command, tag="force", kw_only=True):
    kind: ClassVar[str] = "force"
    data: ForceData = msgspec.field(default_factory=ForceData)


class DefaultsCommand(NoDataCommand, tag="defaults", kw_only=True):
    """"Restore defaults": the current controller's default gains for the plant as it is now."""

    kind: ClassVar[str] = "defaults"


AnyCommand = (PauseCommand | ResumeCommand | TogglePauseCommand | StepCommand | SpeedCommand | RunTaskCommand
              | ContinueCommand | ResetCommand | RobotCommand | SettingsCommand | ControllerCommand | UserCodeCommand | GainsCommand
              | RememberGainsCommand | SwitchesCommand | GoalsCommand | ForceCommand | DefaultsCommand)
"""Every command the dashboard posts."""

COMMAND_TYPES: dict[str, type[Command]] = {
    cls.kind: cls for cls in (PauseCommand, ResumeCommand, TogglePauseCommand, StepCommand, SpeedCommand,
                              RunTaskCommand, ContinueCommand, ResetCommand, RobotCommand, SettingsCommand, ControllerCommand,
                              UserCodeCommand, GainsCommand, RememberGainsCommand, SwitchesCommand, GoalsCommand, ForceCommand,
                              DefaultsCommand)}
"""The command class of each `kind`."""


def decode_command(kind: str, data: dict[str, Any] | None = None, viewer: int | None = None) -> AnyCommand:
    """The typed command of `kind` with `data` (as a GUI callback posts it), or CommandError
    with one sentence naming the field, the value and what is allowed."""
    if kind not in COMMAND_TYPES:
        raise CommandError(f"unknown command {kind!r}; choose one of: {', '.join(COMMAND_TYPES)}")
    raw = {"kind": kind, "viewer": viewer, "data": {} if data is None else data}
    try:
        return msgspec.convert(raw, AnyCommand)
    except msgspec.ValidationError as exc:
        raise CommandError(f"{kind} command: {_sentence(kind, str(exc), raw)}") from None


def _sentence(kind: str, text: str, raw: dict[str, Any]) -> str:
    """msgspec's "Expected `int`, got `str` - at `$.data.n`" as "n: expected an integer, got 'x'"."""
    message, _, where = text.partition(" - at `")
    path = where.rstrip("`").removeprefix("$").removeprefix(".")
    field = path.removeprefix("data").removeprefix(".") or ("data" if path else "")
    value = _value_at(raw, path)
    data_type = typing.get_type_hints(COMMAND_TYPES[kind]).get("data")
    if message.startswith("Invalid enum value") and isinstance(data_type, type):
        choices = typing.get_args(typing.get_type_hints(data_type).get(field))
        return f"{field} must be one of {', '.join(map(str, choices))}, got {value!r}"
    if message.startswith("Object contains unknown field"):
        fields = getattr(data_type, "__struct_fields__", None)
        allowed = f"; a {kind} command takes {', '.join(fields)}" if fields else ""
        if fields == ():
            allowed = f"; a {kind} command takes no data"
        return f"unknown field {message.split('`')[1]!r}{allowed}"
    if message.startswith("Object missing required field"):
        return f"missing field {message.split('`')[1]!r}"
    if message.startswith("Expected"):
        expected = message.split(", got ")[0].removeprefix("Expected ").replace("`", "")
        words = (expected.replace("float", "a number").replace("int", "a whole number").replace("str", "text")
                 .replace("array", "a list").replace("object", "an object").replace("bool", "true or false")
                 .replace("null", "none").replace(" | ", " or "))
        return f"{field}: expected {words}, got {value!r}" if field else f"expected {words}"
    return f"{field}: {message}" if field and field != "data" else message  # a sentence of __post_init__'s


def _value_at(raw: Any, path: str) -> Any:
    """The value at msgspec's path `data.goals[0][1]` in `raw` (None when it is not there)."""
    node = raw
    for part in path.replace("]", "").replace("[", ".").split("."):
        if not part:
            continue
        try:
            node = node[int(part)] if isinstance(node, list | tuple) else node[part]
        except (KeyError, IndexError, ValueError, TypeError):
            return None
    return node


__all__ = ["COMMAND_TYPES", "MAX_STEP_TICKS", "SPEEDS", "AnyCommand", "Command", "CommandError", "ControllerChoice",
           "ControllerCommand", "DefaultsCommand", "ForceCommand", "GainsCommand", "GoalsCommand", "GoalsRequest",
           "NoData", "NoDataCommand", "PauseCommand", "RememberGainsCommand", "ResetCommand", "ResumeCommand", "RobotCommand", "RobotData",
           "RunTaskCommand", "SettingsCommand", "SettingsData", "SpeedCommand", "SpeedData", "StepCommand", "StepData", "StoredGains",
           "SwitchesCommand", "TogglePauseCommand", "UserCodeCommand", "UserCodeData", "decode_command"]
