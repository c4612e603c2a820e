"""Session files: a run's `Scenario` plus what was resolved at run time, as JSON.

    {"format": "kuka-lab-session", "version": 4,
     "scenario": {…Scenario…},
     "resolved": {"dt": …, "gravity_comp": …, "gains": {…all gains…}, "engine": "native",
                  "rotor_inertia": true, "armature": [3.38176, …], "state_size": 0},
     "versions": {"kuka_lab": …, "pinocchio": …, "numpy": …, "python": …},
     "created": "2026-05-09T07:35:25+00:00"}

`resolved` pins what the scenario left to defaults (`dt=None` means "pick a stable period",
`gravity_comp=None` "the controller's course default", gains not given mean "the defaults
of this version"), so `load_session` gives a scenario that reproduces the log bit for bit
even if a later kuka-lab changes those defaults. A value written explicitly in `scenario`
wins over `resolved` (a hand edit of the scenario takes effect). `created` and `versions`
are metadata only; nothing reads them back into the physics.

Version 2 added the engine (`resolved.engine`, `scenario.engine`); a version-1 file has
none and was recorded on the Python engine, so it replays there, bit for bit.
Version 3 added the model: whether the plant had the motors' rotor inertia
(`resolved.rotor_inertia`), the armature values that "on" means (`resolved.armature`), and
the controller's model (`scenario.controller_model`). Files of versions 1 and 2 were made
before the rotor inertia existed and replay links only (rotor inertia off). Their iiwa14
runs also predate the July 2023 link 2/4 inertia correction, so an iiwa14 (not
iiwa14-course) run of a version-1/2 file differs from its recording; `version_notes` says so.
Version 4 added laws with state and per-robot tasks: `resolved.state_size` is the width of
the log's state columns (state0…, the law's state at each tick, e.g. an integral; 0 for
the pure laws), and `scenario.goals` left out means the robot's own default goals
(`RobotSpec.goals`; a written session always lists them). Files of versions 1–3 were made
when a missing `goals` meant the course's goals: migrating them fills those in. Version 4 is
this round's one format version; later additions to it are optional fields with defaults.
"""

from __future__ import annotations

import datetime as _dt
import functools
import platform
from pathlib import Path
from typing import Any, Literal

import msgspec

from .controllers import CONTROLLERS, GainError, make_controller
from .controllers.base import validate_gains
from .errors import KukaLabError
from .events import ControllerEvent, Event, GainsEvent, SwitchesEvent
from .files import write_files
from .labels import scenario_label  # (re-exported: the label of one run; `labels.run_labels` for several)
from .robot import ROBOTS, Robot
from .runner import Runner
from .scenario import COURSE_GOALS, Scenario, schema_sentence
from .sim import SimOptions

FORMAT: Literal["kuka-lab-session"] = "kuka-lab-session"
VERSION = 4  # 2: the engine that ran it; 3: the model (rotor inertia, armature, controller model); 4: law state, per-robot goals


class SessionError(KukaLabError, ValueError):
    """A session file that cannot be used; the message is one line naming the file and the problem."""


class Resolved(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Values the run resolved from defaults: control period [s], simulator gravity
    compensation, and the controller's complete initial gains."""

    dt: float
    gravity_comp: bool
    gains: dict[str, Any] = {}
    engine: str = "python"  # the engine that ran it (files before the native one: python)
    rotor_inertia: bool = False  # the plant's rotor inertia at t = 0 (files before version 3: off)
    armature: list[float] | None = None  # what rotor inertia "on" means [kg·m²] (None: no rotor data)
    state_size: int = 0  # the log's state columns (the largest law state of the run; before version 4: 0)


class Session(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """The session file's schema."""

    format: Literal["kuka-lab-session"] = FORMAT
    version: int = VERSION
    scenario: Scenario
    resolved: Resolved
    versions: dict[str, str] = {}
    created: str = ""

    def replay_scenario(self) -> Scenario:
        """The scenario with defaults pinned to what this session's run used."""
        s = self.scenario
        return msgspec.structs.replace(
            s, dt=self.resolved.dt if s.dt is None else s.dt,
            gravity_comp=self.resolved.gravity_comp if s.gravity_comp is None else s.gravity_comp,
            gains={**self.resolved.gains, **s.gains},
            engine=self.resolved.engine if s.engine == "auto" else s.engine,
            rotor_inertia=self.resolved.rotor_inertia if s.rotor_inertia is None else s.rotor_inertia,
            armature=self.resolved.armature if s.armature is None else s.armature)

    def version_notes(self) -> list[str]:
        """Differences between the recording's package versions and this environment's
        (bit-for-bit reproduction is only promised with the same versions)."""
        now = package_versions()
        notes = [f"session recorded with {k} {v}, running {now[k]}" for k, v in self.versions.items()
                 if k in now and now[k] != v]
        if self.version < 3 and self.scenario.robot == "iiwa14":
            notes.append("session version < 3: recorded on the iiwa14 before its link 2/4 inertia correction; "
                         "the re-run uses the corrected inertias (links only) and differs from the recording")
        return notes


def package_versions() -> dict[str, str]:
    """Versions that can change a run's numbers (a copy: the caller may keep or change it)."""
    return dict(_package_versions())


@functools.cache  # (importlib.metadata parses the METADATA file: ~1.5 ms, once per sweep run before)
def _package_versions() -> dict[str, str]:
    import numpy
    import pinocchio

    try:
        from importlib.metadata import PackageNotFoundError, version

        kuka_lab = version("kuka-lab")
    except PackageNotFoundError:  # not installed as a distribution (a bare checkout on sys.path)
        kuka_lab = "unknown"
    return {"kuka_lab": kuka_lab, "pinocchio": str(pinocchio.__version__), "numpy": numpy.__version__,
            "python": platform.python_version()}


def initial_gains(scenario: Scenario, robot: Robot) -> dict[str, Any]:
    """The controller's complete gains at t = 0: its defaults, the robot's own defaults,
    then the scenario's gains (exactly what the Runner builds)."""
    return msgspec.to_builtins(make_controller(scenario.controller, robot, scenario.gains).gains)


def resolved_gravity_comp(scenario: Scenario) -> bool:
    """Whether the simulator adds g(q) at t = 0 (the scenario's switch or the controller's default)."""
    if scenario.gravity_comp is not None:
        return scenario.gravity_comp
    return CONTROLLERS[scenario.controller].sim_gravity_comp


def make_session(runner: Runner) -> Session:
    """The session of a runner (run or not yet run). Only the scenario and its initial control
    period are read from the runner: its live options and dt may have been changed by events."""
    return Session(scenario=runner.scenario,
                   resolved=Resolved(dt=float(runner.scenario_dt), gravity_comp=runner.initial_gravity_comp,
                                     gains=msgspec.to_builtins(runner.initial_gains), engine=runner.engine,
                                     rotor_inertia=runner.initial_rotor_inertia,
                                     armature=None if runner.rotor_armature is None else runner.rotor_armature.tolist(),
                                     state_size=runner.log.n_state),
                   versions=package_versions(),
                   created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"))


def session_bytes(runner: Runner) -> bytes:
    """The session file's content (indented JSON, trailing newline)."""
    return msgspec.json.format(msgspec.json.encode(make_session(runner)), indent=2) + b"\n"


def save_session(path: str | Path, runner: Runner) -> Path:
    """Write the session file of `runner` to `path` (atomically; see export.write_files)."""
    path = Path(path)
    write_files({path.name: session_bytes(runner)}, path.parent)
    return path


def read_session(path: str | Path) -> Session:
    """Parse and check a session file (a directory means its session.json); SessionError on any problem."""
    p = Path(path)
    if p.is_dir():
        p = p / "session.json"
    try:
        raw = msgspec.json.decode(p.read_bytes())
    except FileNotFoundError:
        raise SessionError(f"session file not found: {p}") from None
    except OSError as exc:
        raise SessionError(f"cannot read session file {p}: {exc.strerror or exc}") from None
    except msgspec.DecodeError as exc:
        raise SessionError(f"session file {p} is not valid JSON ({exc})") from None
    except RecursionError:  # msgspec's decoder stops at its depth limit this way
        raise SessionError(f"session file {p} is nested too deeply to be a session") from None
    return parse_session(raw, str(p))


def parse_session(raw: Any, where: str = "session") -> Session:
    """Check decoded JSON against the session schema and the scenario's own rules."""
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise SessionError(f"{where} is not a kuka-lab session file (it needs \"format\": \"{FORMAT}\")")
    version = raw.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise SessionError(f"{where}: \"version\" must be a positive integer, got {version!r}")
    if version > VERSION:
        raise SessionError(f"{where} has session version {version}, newer than this kuka-lab reads "
                           f"(up to {VERSION}); upgrade kuka-lab to use it")
    raw = migrate(raw, version)
    try:
        session = msgspec.convert(raw, Session)
    except msgspec.ValidationError as exc:
        raise SessionError(f"{where}: {schema_sentence(exc, raw)}") from None
    try:
        check_scenario(session.scenario)
        try:
            SimOptions(dt=session.resolved.dt).validate()
        except ValueError as exc:
            raise ValueError(f"resolved.{exc}") from None
        check_scenario(session.replay_scenario())
    except ValueError as exc:
        raise SessionError(f"{where}: {exc}") from None
    return session


def migrate(raw: dict[str, Any], version: int) -> dict[str, Any]:
    """A decoded session of `version` in the current format's terms (a new dict; the version
    number is kept: `version_notes` reads it). 1–3 → 4: a scenario without `goals` meant the
    course's goals then (version 4 reads it as the robot's own)."""
    if version >= 4 or not isinstance(raw.get("scenario"), dict) or "goals" in raw["scenario"]:
        return raw
    return {**raw, "scenario": {**raw["scenario"], "goals": [list(g) for g in COURSE_GOALS]}}


def load_session(path: str | Path) -> Scenario:
    """The scenario of a session file, ready to re-run bit for bit (see `Session.replay_scenario`)."""
    return read_session(path).replay_scenario()


def check_scenario(scenario: Scenario) -> None:
    """`Scenario.validate` plus what it leaves to run time: robot name, gains, events.

    Raises ValueError (GainError for gains) with a sentence, before anything runs.
    """
    scenario.validate()
    scenario = scenario.typed()  # (numpy gains and events as the lists and numbers they hold)
    if scenario.robot not in ROBOTS:
        raise ValueError(f"unknown robot {scenario.robot!r}; choose one of: {', '.join(ROBOTS)}")
    # A user's controller: its gains are checked when its file is loaded (by the Runner,
    # after consent), never here — reading a session must not execute its code.
    gains_type = CONTROLLERS[scenario.controller].gains_type if scenario.controller in CONTROLLERS else None
    try:
        gains = validate_gains(gains_type, scenario.gains, gains_type()) if gains_type is not None else None
    except GainError as exc:
        raise GainError(f"{scenario.controller} gains: {exc}") from None
    spec = ROBOTS[scenario.robot]
    if scenario.rotor_inertia and spec.armature is None and scenario.armature is None:
        raise ValueError(f"robot {scenario.robot!r} has no rotor inertia data (only the iiwa14 arms do); "
                         f"run it without rotor inertia")
    for event in scenario.events:
        gains_type, gains = _check_event(event, gains_type, gains, scenario.robot, scenario)


def _check_event(event: Event, gains_type: type[msgspec.Struct] | None, gains: msgspec.Struct | None,
                 scenario_robot: str = "", scenario: Scenario | None = None
                 ) -> tuple[type[msgspec.Struct] | None, msgspec.Struct | None]:
    """What an event's schema (checked when it was decoded) leaves to the scenario: gains
    against the controller in force, rotor data on the robot, a controller's name. Returns
    the (gains type, gains) in force after it."""
    where = f"event at step {event.step} ({event.kind})"
    if isinstance(event, GainsEvent):
        if gains_type is not None:  # (a user's controller: checked when it is loaded)
            gains = validate_gains(gains_type, event.data, gains)
    elif isinstance(event, SwitchesEvent):
        spec = ROBOTS.get(scenario_robot)
        if event.data.rotor_inertia and (spec is None or spec.armature is None):
            raise ValueError(f"{where}: robot {scenario_robot!r} has no rotor inertia data")
    elif isinstance(event, ControllerEvent):
        name = event.data.name
        if scenario is not None and (scenario.user_controller(name) is not None or event.data.code is not None):
            return None, None  # a user's file (or a hot reload's new version, checked by validate)
        if name not in CONTROLLERS:
            raise ValueError(f"{where}: unknown controller {name!r}; choose one of: {', '.join(CONTROLLERS)}")
        gains_type = CONTROLLERS[name].gains_type
        gains = validate_gains(gains_type, event.data.gains, gains_type())
    return gains_type, gains


__all__ = ["FORMAT", "VERSION", "Resolved", "Session", "SessionError", "check_scenario", "initial_gains",
           "load_session", "make_session", "migrate", "package_versions", "parse_session", "read_session", "resolved_gravity_comp", "save_session",
           "scenario_label", "session_bytes"]
