"""Scenario → run → Log → metrics: the headless experiment engine the dashboard also drives.

A `Scenario` (a msgspec Struct, so it is also the session file's schema) fully determines a
run: same scenario ⇒ same log, bit for bit. A `Runner` advances it one control tick at a
time (`tick`) or several (`advance`), applying timed `Event`s (gain changes, switches, new
goals, a push force, a controller switch) at the tick they were recorded on, so a live
dashboard session replays exactly. The per-tick work runs on the compiled engine
(`kuka_core.native`) when it is built, else on `sim.py` + `controllers/` (the reference).
"""

from __future__ import annotations

import math
import time
import typing
from typing import Any, Literal

import msgspec
import numpy as np

from .errors import KukaLabError
from . import native
from .controllers import (
    CONTROLLERS,
    Controller,
    GainError,
    damping_matrix,
    make_controller,
    stability_margin,
    stiffness_matrix,
)
from .controllers.base import DAMPING_FD_EPS, STIFFNESS_FD_EPS, feedback_margin
from .robot import ROBOTS, Robot, RotorInertiaError, load_robot
from .sim import Diverged, SimOptions, Simulator
from .user_controller import UserCode, UserCodeError, UserController

COURSE_GOALS = [[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]]
SETTLE_TOL_M = 5e-3  # settling band for settling_time_s [m]
MARGIN_EVERY_S = 0.1  # how often the stability margin is evaluated [s of sim time]
MARGIN_WARN = 1.0  # amber above, red at ≥ 1.6, unstable at 2
MARGIN_UNSTABLE = 2.0
CHATTER_S = 0.2  # margin ≥ 2 and torques saturated this long ⇒ stopped as unstable [s]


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
    field = path[2:] if path.startswith("$.") else path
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
    expected = expected.split(", got `")[0]
    words = (expected.replace("Expected `", "expected ").replace("`", "").replace("float", "a number")
             .replace("int", "an integer").replace("null", "null").replace("array", "a list")
             .replace("str", "text").replace("object", "an object").replace(" | ", " or "))
    hint = f" ({top} is {_FIELD_HINTS[top]})" if top in _FIELD_HINTS else ""
    got = "" if value is None else f", got {value!r}"
    return f"{field}: {words}{got}{hint}" if field != "$" else f"scenario: {words}"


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
            raise ValueError(f"unknown controller {self.controller!r}; choose one of: {', '.join(CONTROLLERS)} "
                             f"or a file path/to/controller.py")
        for code in self.embedded_code():
            code.check_hash()
        if not self.goals:
            raise ValueError("at least one goal is needed")
        for k, g in enumerate(self.goals):
            if len(g) != 3 or not all(math.isfinite(v) for v in g):
                raise ValueError(f"goal {k + 1} must be three finite numbers x y z [m], got {g}")
        seg = np.asarray(self.segment_time, dtype=float).reshape(-1)
        if seg.size not in (1, len(self.goals)) or not np.all(np.isfinite(seg)) or np.any(seg <= 0):
            raise ValueError(f"segment time must be positive seconds (one, or one per goal), got {self.segment_time}")
        if not (math.isfinite(self.hold_time) and self.hold_time >= 0):
            raise ValueError(f"hold time must be ≥ 0 s, got {self.hold_time}")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration}")
        if self.dt is not None:
            SimOptions(dt=self.dt).validate()
        if self.armature is not None and not all(isinstance(a, (int, float)) and math.isfinite(a) and a >= 0
                                                 for a in self.armature):
            raise ValueError(f"armature must be finite values ≥ 0 [kg·m²], got {self.armature}")
        if self.controller_model == "course" and not self.robot.startswith("iiwa14"):
            raise ValueError(f"controller_model 'course' needs an iiwa14 arm (the course's inertias are the "
                             f"iiwa's), got robot {self.robot!r}")
        SimOptions(substeps=self.substeps, integrator=self.integrator, joint_limits=self.joint_limits).validate()


def event_code(raw: Any) -> UserCode:
    """A "controller" event's "code" (a UserCode as a dict) decoded; ScenarioError if not."""
    if isinstance(raw, UserCode):
        return raw
    try:
        return msgspec.convert(raw, UserCode)
    except msgspec.ValidationError as exc:
        raise ScenarioError(f"a controller event's code: {exc}") from None


class Snapshot(msgspec.Struct):
    """One control tick's state for the UI (all finite by construction)."""

    step: int
    t: float
    q: list[float]
    dq: list[float]
    q_des: list[float]
    dq_des: list[float]
    tau: list[float]
    x: list[float]
    x_des: list[float]
    saturated: bool
    at_limit: bool
    margin: float


LOG_VECTORS = {"q": "n", "dq": "n", "q_des": "n", "dq_des": "n", "tau": "n", "x": 3, "x_des": 3, "dx": 3, "dx_des": 3}


class Log:
    """Per-tick arrays, preallocated (`capacity` ticks); `ring=True` keeps the newest only.

    Memory: (1 + 5n + 12) float64 + 2 bools per tick: for n = 7, 386 bytes per tick,
    23.2 MB for 60 s at 1 kHz (a headless run also tabulates its reference: 3 × 7 or 3 × 3
    float64 more per tick, 168 / 72 bytes).
    """

    def __init__(self, n: int, capacity: int, ring: bool = False) -> None:
        self.n, self.capacity, self.ring = n, int(capacity), ring
        self.t = np.zeros(self.capacity)
        self.arrays: dict[str, np.ndarray] = {k: np.zeros((self.capacity, n if d == "n" else d))
                                              for k, d in LOG_VECTORS.items()}
        self.saturated = np.zeros(self.capacity, dtype=bool)
        self.at_limit = np.zeros(self.capacity, dtype=bool)
        self.count = 0  # ticks appended in total

    def append(self, t: float, q, dq, q_des, dq_des, tau, x, x_des, dx, dx_des, saturated: bool, at_limit: bool) -> None:
        i = self.count % self.capacity if self.ring else self.count
        if i >= self.capacity:
            self._grow()  # a mid-run dt change can need more rows than planned
        a = self.arrays
        self.t[i] = t
        a["q"][i] = q
        a["dq"][i] = dq
        a["q_des"][i] = q_des
        a["dq_des"][i] = dq_des
        a["tau"][i] = tau
        a["x"][i] = x
        a["x_des"][i] = x_des
        a["dx"][i] = dx
        a["dx_des"][i] = dx_des
        self.saturated[i] = saturated
        self.at_limit[i] = at_limit
        self.count += 1

    def reserve(self, n: int) -> None:
        """Make room for n more rows (no-op for a ring, which overwrites its oldest)."""
        while not self.ring and self.count + n > self.capacity:
            self._grow()

    def _grow(self) -> None:
        extra = max(self.capacity, 1)
        self.t = np.concatenate([self.t, np.zeros(extra)])
        self.arrays = {k: np.concatenate([a, np.zeros((extra, a.shape[1]))]) for k, a in self.arrays.items()}
        self.saturated = np.concatenate([self.saturated, np.zeros(extra, dtype=bool)])
        self.at_limit = np.concatenate([self.at_limit, np.zeros(extra, dtype=bool)])
        self.capacity += extra

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def _order(self) -> np.ndarray | slice:
        if not self.ring or self.count <= self.capacity:
            return slice(0, len(self))
        start = self.count % self.capacity
        return np.r_[start:self.capacity, 0:start]

    def column(self, name: str) -> np.ndarray:
        """A field in time order (a copy for rings, a view otherwise)."""
        src = {"t": self.t, "saturated": self.saturated, "at_limit": self.at_limit}.get(name)
        if src is None:
            src = self.arrays[name]
        return src[self._order()]

    def as_dict(self) -> dict[str, np.ndarray]:
        """All fields in time order."""
        return {k: self.column(k) for k in ["t", *LOG_VECTORS, "saturated", "at_limit"]}

    @property
    def nbytes(self) -> int:
        return int(self.t.nbytes + sum(a.nbytes for a in self.arrays.values()) + self.saturated.nbytes + self.at_limit.nbytes)


CONTROL_PERIODS = tuple(1e-3 / 2 ** k for k in range(5))  # 1, 1/2, 1/4, 1/8, 1/16 ms


def choose_control_period(robot: Robot, controller: Controller, goals: np.ndarray, segment_times: list[float],
                          q0: np.ndarray, target_margin: float = 1.2, gravity_comp: bool | None = None) -> float:
    """The longest dt in {1, 1/2, 1/4, 1/8, 1/16} ms whose margin
    dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)) is ≤ `target_margin` (the shortest if none is).

    The margin is evaluated at rest at the start and at each goal's IK solution (the poses
    the arm passes through) and between; target 1.2 leaves a factor 1.7 to the bound.
    `robot` is the plant (its M decides); the controller computes with its own model.
    """
    # An independent instance to plan (a user's file: its probe instance, never the real one).
    ctrl = (make_controller(controller.name, controller.robot, controller.gains) if controller.name in CONTROLLERS
            and type(controller) is CONTROLLERS[controller.name] else controller.probe_instance())
    ctrl.plan(0.0, q0, goals, segment_times)  # (planning never calls the law itself)
    poses = [q0, *ctrl.plan_info.q_goals]
    poses += [0.5 * (a + b) for a, b in zip(poses[:-1], poses[1:])]
    return control_period_at(ctrl, robot, poses, target_margin, gravity_comp=gravity_comp)


def control_period_at(controller: Controller, robot: Robot, poses: list[np.ndarray], target_margin: float = 1.2,
                      t: float = 0.0, gravity_comp: bool | None = None) -> float:
    """`choose_control_period` for given poses (at rest), for a controller already planned
    or holding — cheap enough for a slider callback (no IK). K_eff and D_eff are taken once
    per pose; the margin, not linear in dt, is then evaluated per candidate period."""
    dq0 = np.zeros(robot.nq)
    held_g = controller.sim_gravity_comp if gravity_comp is None else gravity_comp
    controller = controller.probe_instance()
    feedback = []
    for q in poses:
        try:
            K = stiffness_matrix(controller, t, q, dq0, robot if held_g else None)
            D = damping_matrix(controller, t, q, dq0)
        except UserCodeError:  # a user's law that fails when probed: its first real tick reports it
            continue
        feedback.append((K, D, robot.mass_matrix(q)))
    if not feedback:
        return CONTROL_PERIODS[0]
    for dt in CONTROL_PERIODS:
        try:
            worst = max(feedback_margin(K, D, M, dt) for K, D, M in feedback)
        except np.linalg.LinAlgError:
            worst = math.inf
        if worst <= target_margin:
            return dt
    return CONTROL_PERIODS[-1]


class Runner:
    """Owns a Simulator and a Controller for one scenario; `tick()` advances one control period."""

    def __init__(self, scenario: Scenario, robot: Robot | None = None, log_capacity: int | None = None,
                 ring: bool = False) -> None:
        scenario.validate()
        scenario = scenario.typed()  # (events given as dicts become Events)
        self.scenario = scenario
        # The version of each user file in use now: the scenario's, until a "controller" event
        # brings a new one (hot reload). `scenario` itself stays as given (sessions record it).
        self.user_code: dict[str, UserCode] = {c.label: c for c in scenario.user_code}
        self.robot = self._make_plant(robot)
        self.controller_robot = self._make_controller_model()
        self.q_start = self.robot.home() if scenario.q0 is None else self.robot.check_q(scenario.q0, "q0")
        outside = np.flatnonzero((self.q_start < self.robot.q_lower) | (self.q_start > self.robot.q_upper))
        if outside.size:  # the first tick would teleport the joint to its limit
            i = int(outside[0])
            raise ScenarioError(f"q0[{i}] = {self.q_start[i]:g} rad is outside joint {i + 1}'s limits "
                                f"[{self.robot.q_lower[i]:g}, {self.robot.q_upper[i]:g}] rad on {self.robot.name}")
        self.controller = self._make_controller(scenario.controller, scenario.gains)
        self.initial_gains = self.controller.gains  # (immutable: set_gains makes a new Struct)
        self.initial_space = self.controller.space
        self.controller_description = self.controller.description
        self.initial_rotor_inertia = self.rotor_inertia
        goals = np.asarray(scenario.goals, dtype=float)
        gravity_comp = self.controller.sim_gravity_comp if scenario.gravity_comp is None else scenario.gravity_comp
        self.initial_gravity_comp = bool(gravity_comp)
        self.dt = scenario.dt if scenario.dt is not None else choose_control_period(
            self.robot, self.controller, goals, scenario.segment_times(), self.q_start, gravity_comp=gravity_comp)
        self.options = SimOptions(dt=self.dt, substeps=scenario.substeps, integrator=scenario.integrator,
                                  gravity_comp=gravity_comp, joint_damping=scenario.joint_damping,
                                  saturate=scenario.saturate, joint_limits=scenario.joint_limits)
        self.sim = Simulator(self.robot, self.options, self.q_start)
        self.plan = self.controller.plan(0.0, self.q_start, goals, scenario.segment_times())
        self.warnings: list[str] = self.plan.warnings()
        self.holding = False  # True: no task, the controller holds the pose (dashboard idle)
        self.goal_times = list(self.plan.times[1:])
        self.scenario_dt = self.dt
        self.n_steps = int(round(scenario.total_time() / self.dt))
        self.log = Log(self.robot.nq, log_capacity or self.n_steps, ring=ring)
        self.events = sorted(scenario.events, key=lambda e: e.step)
        self._check_event_gains()
        self._next_event = 0
        self.ticks = 0  # control ticks done; events are keyed by it (dt may change mid-run)
        self.force = np.zeros(3)
        self._has_force = False
        self.margin = float("nan")
        self._margin_every = max(1, int(round(MARGIN_EVERY_S / self.dt)))
        self.diverged: Diverged | None = None
        self.stopped_by: Literal["diverged", "user_code"] = "diverged"  # why `diverged` is set
        self.max_margin = 0.0
        self._saturated_ticks = 0
        self._chatter_ticks = max(1, int(round(CHATTER_S / self.dt)))
        self.engine = self._pick_engine(scenario.engine)
        self._native = None
        self._native_log_id = 0
        if self.engine == "native":
            self._native = native.make_engine(self.robot)
            if self.scenario.controller_model != "plant":
                native.set_controller_model(self._native, self.controller_robot)
            self._native_sync()
        self._update_margin()
        if not ring:  # headless: every tick time is known, so precompute the reference
            self.controller.schedule.tabulate(0.0, self.dt, self.n_steps + 1)

    def _check_event_gains(self) -> None:
        """Gains events applied in order to a spare controller now, so that a bad one (a
        per-joint list of the wrong length) is refused before simulating, not mid-run."""
        spare: Controller | None = None
        for e in self.events:
            try:
                if e.kind == "controller":
                    code = e.data.get("code")
                    spare = self._make_controller(str(e.data.get("name")), dict(e.data.get("gains") or {}),
                                                  None if code is None else event_code(code))
                elif e.kind == "gains":
                    if spare is None:
                        spare = self._make_controller(self.scenario.controller, dict(self.scenario.gains))
                    spare.set_gains(e.data)
            except (GainError, UserCodeError, ValueError) as exc:
                raise ScenarioError(f"event at step {e.step} ({e.kind}): {exc}") from None

    # -- the models ------------------------------------------------------------------------
    def _make_plant(self, robot: Robot | None) -> Robot:
        """The simulated arm: this Runner's own copy (a switch never leaks into the caller's
        robot or a cache), with the rotor inertia as the scenario says."""
        sc = self.scenario
        plant = robot.clone() if robot is not None and robot.name == sc.robot else load_robot(
            sc.robot, with_visuals=False, rotor_inertia=False)
        data = plant.rotor_data
        self.rotor_armature: np.ndarray | None = (np.asarray(sc.armature, dtype=float) if sc.armature is not None
                                                  else data)
        if self.rotor_armature is not None and self.rotor_armature.shape != (plant.nq,):
            raise ValueError(f"armature needs {plant.nq} values for {plant.name}, got {self.rotor_armature.size}")
        spec = ROBOTS.get(sc.robot)
        on = (spec is not None and spec.rotor_inertia) if sc.rotor_inertia is None else sc.rotor_inertia
        self._set_plant_rotor(plant, on)
        return plant

    def _set_plant_rotor(self, plant: Robot, on: bool) -> None:
        if on and self.rotor_armature is None:
            raise RotorInertiaError(f"robot {plant.name!r} has no rotor inertia data (only the iiwa14 arms do); "
                                    f"run it without rotor inertia")
        plant.set_armature(self.rotor_armature if on else np.zeros(plant.nq))
        self.rotor_inertia = bool(on)

    def _make_controller_model(self) -> Robot:
        """The model the controller computes with (`Scenario.controller_model`)."""
        kind = self.scenario.controller_model
        if kind == "course":
            return load_robot("iiwa14-course", with_visuals=False, rotor_inertia=False)
        model = self.robot.clone()
        if kind == "links_only":
            model.set_armature(np.zeros(model.nq))
        return model

    def _make_controller(self, name: str, gains: dict[str, Any], code: UserCode | None = None) -> Controller:
        """A built-in by registry name, or a user's file embedded in the scenario by label
        (or `code` itself: a hot reload's new version)."""
        code = code if code is not None else self.user_code.get(name)
        if code is None:
            return make_controller(name, self.controller_robot, gains, plant=self.robot)
        ctrl = UserController(self.controller_robot, code, gains)
        ctrl.dt = self.dt if hasattr(self, "dt") else (self.scenario.dt or 1e-3)
        return ctrl

    def set_rotor_inertia(self, on: bool) -> None:
        """Switch the plant's rotor inertia now (the state is kept); a controller on the
        "plant" model follows it, the other controller models do not."""
        self._set_plant_rotor(self.robot, on)
        self.sim.set_armature(self.robot.armature)
        if self.scenario.controller_model == "plant":
            self.controller_robot.set_armature(self.robot.armature)
            self.controller.robot.set_armature(self.robot.armature)
            self.controller._kin_key = None
        if self._native is not None:
            self._native.set_plant_armature(self.robot.armature)
            if self.scenario.controller_model == "plant":
                native.set_controller_model(self._native, self.controller_robot)

    @property
    def model_label(self) -> str:
        """The model in use, for status lines and reports: "rotor inertia on · controller: plant"."""
        return (f"rotor inertia {'on' if self.rotor_inertia else 'off'} · controller model: "
                f"{self.scenario.controller_model.replace('_', ' ')}")

    def _pick_engine(self, requested: str) -> str:
        """"native" or "python" for `requested` ("auto" | "native" | "python")."""
        if requested not in native.ENGINES:
            raise ValueError(f"unknown engine {requested!r}; choose one of {', '.join(native.ENGINES)}")
        if requested == "python":
            return "python"
        why = native.unsupported_reason(self.robot, self.controller)
        if why is None:
            return "native"
        if requested == "native":
            raise ValueError(f"engine 'native' is not possible here: {why}")
        return "python"

    # -- events ----------------------------------------------------------------------------
    def apply_event(self, event: Event) -> None:
        """Apply one change now (raises ValueError/GainError; the state is unchanged on error)."""
        d = event.data
        if event.kind == "gains":
            self.controller.set_gains(d)
        elif event.kind == "switches":
            if "rotor_inertia" in d and bool(d["rotor_inertia"]) != self.rotor_inertia:
                self.set_rotor_inertia(bool(d["rotor_inertia"]))  # first: it can refuse (no rotor data)
            for key in ("gravity_comp", "joint_damping", "saturate"):
                if key in d:
                    setattr(self.sim.options, key, bool(d[key]))
        elif event.kind == "goals":
            self.holding = False
            goals = np.asarray(d["goals"], dtype=float)
            if "due" in d:  # moved goals of a running task: keep the schedule's due times
                self._plan_remaining(self.controller, goals, [float(x) for x in d["due"]])
            else:  # follow: min-jerk from the current state, one segment per goal
                self.plan = self.controller.plan(self.sim.t, self.sim.q, goals, d.get("segment_time", 2.0), self.sim.dq)
                self.goal_times = list(self.plan.times[1:])
                self.warnings.extend(self.plan.warnings())
        elif event.kind == "controller":
            code = None if d.get("code") is None else event_code(d["code"])
            if code is not None and code.label != d["name"]:
                raise ScenarioError(f"a controller event for {d['name']!r} carries the code of {code.label!r}")
            self.switch_controller(d["name"], d.get("gains") or {}, code)
        elif event.kind == "dt":
            self.set_dt(float(d["dt"]))
        elif event.kind == "force":
            self.force = np.asarray(d.get("force", [0, 0, 0]), dtype=float).reshape(3)
            self._has_force = bool(np.any(self.force != 0))
        if self._native is not None:
            self._native_sync()
        if event.kind in ("controller", "dt", "switches"):
            # Gains, goals and forces wait for the periodic update (≤ MARGIN_EVERY_S of sim
            # time): a slider sends one event per tick and the margin costs 2n torque calls.
            self._update_margin()

    def switch_controller(self, name: str, gains: dict[str, Any], code: UserCode | None = None) -> None:
        """Swap the controller mid-motion: the new one plans from the current state toward
        the goals not yet due, so the reference starts where the arm is (no jump). `code`:
        a user file's new version, which replaces that label's code in `user_code` from now on."""
        new = self._make_controller(name, gains, code)
        if code is not None:
            code.check_hash()
            self.user_code[code.label] = code
        if self.holding:
            new.hold(self.sim.t, self.sim.q)
        else:
            self._plan_remaining(new, self.plan.requested, self.goal_times)
        self.controller = new
        self.sim.options.gravity_comp = new.sim_gravity_comp

    def _plan_remaining(self, controller: Controller, goals: np.ndarray, due: list[float]) -> None:
        """Plan `controller` from the current state (position and velocity) through the goals
        whose due time is still ahead, keeping their due times (each segment at least 0.5 s);
        if all are past, go to the last goal in 1 s."""
        t = self.sim.t
        ahead = [(np.asarray(g, dtype=float), tg) for g, tg in zip(goals, due) if tg > t + 1e-9]
        if ahead:
            seg = [ahead[0][1] - t] + [b[1] - a[1] for a, b in zip(ahead[:-1], ahead[1:])]
            plan = controller.plan(t, self.sim.q, np.array([g for g, _ in ahead]), [max(x, 0.5) for x in seg],
                                   self.sim.dq)
        else:
            plan = controller.plan(t, self.sim.q, np.asarray(goals, dtype=float)[-1:], 1.0, self.sim.dq)
        self.plan = plan
        self.goal_times = list(plan.times[1:])
        self.warnings.extend(plan.warnings())

    def set_dt(self, dt: float) -> None:
        """Change the control period from the current tick on (ticks keep counting)."""
        self.sim.set_dt(dt)
        self.dt = float(dt)
        if isinstance(self.controller, UserController):
            self.controller.dt = self.dt
        self._margin_every = max(1, int(round(MARGIN_EVERY_S / self.dt)))
        self._chatter_ticks = max(1, int(round(CHATTER_S / self.dt)))

    def resume_after_user_code(self) -> bool:
        """Clear a stop by the user's code (`stopped_by == "user_code"`) so the run goes on from
        the tick that failed: that tick logged nothing and integrated nothing, so state and log
        are as they were before it. Call it after an event that replaces the failing code at
        this tick (the replay applies that event before the tick, so it never calls the old
        code there: the same log, bit for bit). False if the run was not stopped that way."""
        if self.diverged is None or self.stopped_by != "user_code":
            return False
        self.diverged = None
        self.stopped_by = "diverged"
        return True

    def hold(self) -> None:
        """Hold the current pose: no task (the dashboard's idle state)."""
        self.holding = True
        self.controller.hold(self.sim.t, self.sim.q)
        self.goal_times = []

    # -- stepping --------------------------------------------------------------------------
    def _update_margin(self) -> None:
        """margin = dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)) at the current state (plant's M;
        K_eff includes the simulator's held g(q) when it adds it)."""
        sim = self.sim
        held_g = sim.options.gravity_comp
        try:
            M = sim.robot.mass_matrix(sim.q)
            if self._native is None or not native.is_builtin(self.controller):
                self.margin = stability_margin(self.controller, M, sim.t, sim.q, sim.dq, self.dt,
                                               sim.robot if held_g else None)
            else:  # the same finite differences, of the compiled controller (and g)
                p, v, a = self.controller.schedule.sample(sim.t)
                K = self._native.stiffness_matrix(sim.q, sim.dq, p, v, a, STIFFNESS_FD_EPS)
                D = self._native.damping_matrix(sim.q, sim.dq, p, v, a, DAMPING_FD_EPS)
                self.margin = feedback_margin(K, D, M, self.dt)
        except np.linalg.LinAlgError:
            self.margin = float("inf")
        except UserCodeError:
            pass  # the probe failed: the real call at this tick will report it (margin kept)
        if self.margin >= MARGIN_UNSTABLE and self.max_margin < MARGIN_UNSTABLE:
            self.warnings.append(
                f"sampled-control unstable at t = {sim.t:.3f} s: dt·λmax(M⁻¹(D_eff + dt/2·K_eff)) = "
                f"{self.margin:.2f} ≥ 2 (dt = {self.dt * 1e3:g} ms); use a shorter control period or smaller gains")
        self.max_margin = max(self.max_margin, self.margin)

    @property
    def done(self) -> bool:
        return self.diverged is not None or self.sim.t >= self.n_steps * self.scenario_dt - 1e-12

    def tick(self) -> bool:
        """One control period: events due, τ = controller(t, q, q̇), integrate, log
        (on the native engine, one tick of it; the same steps in C++).

        Returns False (and sets `diverged`) when the guard stops the run; the log keeps
        every state up to the last finite one.
        """
        sim = self.sim
        self._before_tick()
        if self._native is not None:
            return self._native_block(1)
        t, q, dq = sim.t, sim.q, sim.dq
        try:
            try:
                tau = np.asarray(self.controller.compute(t, q, dq), dtype=float)
            except UserCodeError as exc:  # the user's code failed: stop here, keep the log
                self.stopped_by = "user_code"
                raise Diverged(str(exc), t) from None
            # Checked before saturation, which would clip an inf to the limit unnoticed.
            if not float(tau @ tau) < math.inf:  # NaN or inf from a controller
                raise Diverged("the controller returned a non-finite torque", t)
            tau = sim.command_torque(tau)
            des = self.controller.desired(t, q)
            x, dx = sim.ee_state()
            # Row k: the state at t_k and the torque held over [t_k, t_k + dt).
            self.log.append(t, q, dq, des.q, des.dq, tau, x, des.x, dx, des.dx, sim.flags.saturated, sim.flags.at_limit)
            sim.advance(tau, self.force if self._has_force else None)
            self.ticks += 1
            # With saturation on, a sampled-control instability does not blow up: it
            # chatters between the torque limits. Stop it rather than show a buzzing arm.
            self._saturated_ticks = self._saturated_ticks + 1 if sim.flags.saturated else 0
            if self._saturated_ticks >= self._chatter_ticks and self.margin >= MARGIN_UNSTABLE:
                raise Diverged(f"torques chattering at their limits for {CHATTER_S:g} s with stability margin "
                               f"{self.margin:.2f} ≥ 2 (sampled-control instability)", sim.t)
        except Diverged as exc:
            self.diverged = exc
            return False
        return True

    def run(self) -> "RunResult":
        """Tick until the scenario's duration or divergence; returns log + metrics."""
        t0 = time.perf_counter()
        while not self.done:
            self.advance(1 << 30)
        return RunResult(self, time.perf_counter() - t0)

    def advance(self, max_ticks: int) -> bool:
        """Up to `max_ticks` ticks (fewer at the end of the run); False when it is stopped.

        The native engine runs them in blocks between the ticks where Python has work (an
        event, a margin update): the same ticks as `tick()` one by one, bit for bit.
        """
        if self._native is None:
            for _ in range(max_ticks):
                if self.done or not self.tick():
                    break
            return self.diverged is None
        left = max_ticks
        while left > 0 and not self.done:
            self._before_tick()
            n = min(left, self._margin_every - self.ticks % self._margin_every, self._ticks_left())
            if self._next_event < len(self.events):
                n = min(n, self.events[self._next_event].step - self.ticks)
            if not self._native_block(n):
                return False
            left -= n
        return self.diverged is None

    def _before_tick(self) -> None:
        """Python's work at the start of a tick: the events due now, the periodic margin."""
        while self._next_event < len(self.events) and self.events[self._next_event].step <= self.ticks:
            self.apply_event(self.events[self._next_event])
            self._next_event += 1
        if self.ticks % self._margin_every == 0:
            self._update_margin()

    def _ticks_left(self) -> int:
        """Ticks until `done` (≥ 1 while not done), from the same t formula as the simulator."""
        sim, end = self.sim, self.n_steps * self.scenario_dt - 1e-12
        k = max(1, int(math.ceil((end - sim.t) / self.dt)))
        while k > 1 and sim.t0 + (sim.steps + k - 1) * self.dt >= end:
            k -= 1
        while sim.t0 + (sim.steps + k) * self.dt < end:
            k += 1
        return k

    # -- the native engine -----------------------------------------------------------------
    def _native_sync(self) -> None:
        """Push options, controller parameters and state to the compiled engine (after
        construction and every event; state and flags stay the engine's between events)."""
        eng, sim, o = self._native, self.sim, self.sim.options
        eng.set_options(o.dt, int(o.substeps), o.integrator, o.gravity_comp, o.joint_damping, o.saturate,
                        o.joint_limits == "clamp", o.max_velocity, o.max_acceleration)
        native.configure_controller(eng, self.controller)
        eng.set_state(sim.q, sim.dq, sim.t0, sim.steps)
        eng.set_flags(sim.flags.at_limit, sim.flags.saturated, self._saturated_ticks)

    def _native_block(self, n: int) -> bool:
        """Run n ticks natively (no event or margin update due inside); like `tick`, False
        and `diverged` set when the run is stopped."""
        eng, sim, log = self._native, self.sim, self.log
        log.reserve(n)
        # The engine writes rows straight into the log's arrays; re-attach after a growth.
        if id(log.t) != self._native_log_id:
            a = log.arrays
            eng.attach_log(log.t, a["q"], a["dq"], a["q_des"], a["dq_des"], a["tau"], a["x"], a["x_des"], a["dx"],
                           a["dx_des"], log.saturated, log.at_limit, log.ring)
            self._native_log_id = id(log.t)
        P, V, A = self.controller.schedule.samples(sim.t0, self.dt, sim.steps, n)
        status, done, rows, t_stop, code, joint, value = eng.run(
            P, V, A, n, log.count, self.force if self._has_force else None, self.margin >= MARGIN_UNSTABLE,
            self._chatter_ticks)
        log.count += rows
        self.ticks += done
        sim.q, sim.dq, sim.ddq, sim.tau_applied = eng.q, eng.dq, eng.ddq, eng.tau_applied
        sim.steps = eng.steps
        sim.t = sim.t0 + sim.steps * sim.options.dt
        sim.flags.saturated, sim.flags.at_limit = eng.saturated, eng.at_limit
        self._saturated_ticks = eng.saturated_ticks
        if status == 0:
            return True
        if status == 1:  # the simulator's guard (sim.Simulator._guard's sentences)
            reason = ("the state became non-finite (NaN/inf)" if code == 1 else
                      f"joint {joint} velocity {value:.3g} rad/s exceeds the guard {sim.options.max_velocity:g} rad/s"
                      if code == 2 else f"joint {joint} acceleration {value:.3g} rad/s² exceeds the guard")
        elif status == 2:
            error = getattr(self.controller, "error", None)
            if error is not None:  # a user's callback failed (its sentence, file:line)
                self.stopped_by = "user_code"
            reason = str(error) if error is not None else "the controller returned a non-finite torque"
        else:
            reason = (f"torques chattering at their limits for {CHATTER_S:g} s with stability margin "
                      f"{self.margin:.2f} ≥ 2 (sampled-control instability)")
        self.diverged = Diverged(reason, t_stop)
        return False


class RunResult:
    """A finished run: the log, the metrics and how it ended."""

    def __init__(self, runner: Runner, wall_s: float) -> None:
        self.runner = runner
        self.scenario = runner.scenario
        self.log = runner.log
        self.wall_s = wall_s
        self.metrics = compute_metrics(runner)

    @property
    def diverged(self) -> bool:
        return self.runner.diverged is not None

    def to_json(self) -> dict[str, Any]:
        """The CLI's run object (DESIGN.md): controller, metrics, diverged, sim_wall_s, …"""
        d = self.runner.diverged
        return {"controller": self.scenario.controller, "robot": self.scenario.robot,
                "dt": self.runner.dt, "engine": self.runner.engine,
                "model": {"rotor_inertia": self.runner.rotor_inertia, "armature": self.runner.robot.armature.tolist(),
                          "controller_model": self.scenario.controller_model}, "metrics": self.metrics, "diverged": d is not None,
                "diverged_at_s": None if d is None else d.t, "diverged_reason": None if d is None else d.reason,
                "stopped": d is not None, "stopped_by": None if d is None else self.runner.stopped_by,
                "warnings": list(self.runner.warnings) + self._flag_warnings(), "sim_wall_s": self.wall_s}

    def _flag_warnings(self) -> list[str]:
        """Sentences for flags a user should not miss in a table of numbers."""
        out = []
        if self.metrics["joint_limit_time_s"] > 0:
            out.append(f"joints were at their position limits for {self.metrics['joint_limit_time_s']:.3f} s")
        if self.metrics["saturation_time_s"] > 0:
            out.append(f"torques were saturated at the effort limits for {self.metrics['saturation_time_s']:.3f} s")
        return out


def compute_metrics(runner: Runner) -> dict[str, Any]:
    """Task- and joint-space metrics of a (possibly diverged) run; units in the names.

    error_at_goal_m[k] = ‖x(t_k) − goal_k‖ at goal k's due time (null if the run stopped
    before); rms/max_error_m of ‖x_des − x‖; settling_time_s: from the last goal's due time
    until ‖x − goal‖ stays under 5 mm (null if never); effort = ∫‖τ‖² dt [N²·m²·s];
    overshoot_m: largest excursion past the last goal along the last segment's direction.
    """
    log = runner.log
    t, x, x_des, q, q_des, tau = (log.column(k) for k in ("t", "x", "x_des", "q", "q_des", "tau"))
    # Per-row durations: the control period may change during a run ("dt" events).
    row_dt = np.diff(t, append=t[-1] + runner.dt) if len(t) else np.zeros(0)
    err = np.linalg.norm(x_des - x, axis=1)
    goals = np.asarray(runner.plan.requested, dtype=float)
    if len(t) == 0:  # stopped before its first tick (a non-finite torque at t = 0): nothing to measure
        return {"error_at_goal_m": [None] * len(goals), "final_error_m": None, "rms_error_m": None,
                "max_error_m": None, "effort": 0.0, "settling_time_s": None, "overshoot_m": None,
                "saturation_time_s": 0.0, "joint_limit_time_s": 0.0, "stability_margin": float(runner.margin),
                "max_stability_margin": float(runner.max_margin)}
    times = runner.goal_times or [float(t[-1])]
    at_goal: list[float | None] = []
    for g, tg in zip(goals, times):
        k = int(np.searchsorted(t, tg - 1e-9))
        # A goal due exactly at the end of the run is read off the last row.
        k = len(t) - 1 if k == len(t) and not runner.diverged and tg <= t[-1] + runner.dt + 1e-9 else k
        at_goal.append(float(np.linalg.norm(x[k] - g)) if k < len(t) else None)
    final_goal = goals[-1]
    dist_final = np.linalg.norm(x - final_goal, axis=1)
    after = t >= times[-1] - 1e-12
    settling = None
    if after.any() and not runner.diverged:
        outside = np.where(after & (dist_final >= SETTLE_TOL_M))[0]
        if outside.size == 0:
            settling = 0.0
        elif outside[-1] < len(t) - 1:
            settling = float(t[outside[-1] + 1] - times[-1])
    start = runner.plan.targets[-2] if len(goals) > 1 else x[0]
    direction = final_goal - start
    overshoot = 0.0
    if np.linalg.norm(direction) > 1e-9 and after.any():
        u = direction / np.linalg.norm(direction)
        overshoot = float(max(0.0, np.max((x[after] - final_goal) @ u)))
    metrics: dict[str, Any] = {
        "error_at_goal_m": at_goal,
        "final_error_m": float(dist_final[-1]),
        "rms_error_m": float(np.sqrt(np.mean(err ** 2))),
        "max_error_m": float(np.max(err)),
        "effort": float(np.sum(np.sum(tau ** 2, axis=1) * row_dt)),
        "settling_time_s": settling,
        "overshoot_m": overshoot,
        "saturation_time_s": float(np.sum(row_dt[log.column("saturated")])),
        "joint_limit_time_s": float(np.sum(row_dt[log.column("at_limit")])),
        "stability_margin": float(runner.margin),
        "max_stability_margin": float(runner.max_margin),
    }
    if runner.controller.space == "joint":
        jerr = q_des - q
        metrics["joint_rms_error_rad"] = float(np.sqrt(np.mean(np.sum(jerr ** 2, axis=1))))
        metrics["joint_max_error_rad"] = float(np.max(np.abs(jerr)))
    return metrics


def run_scenario(scenario: Scenario) -> RunResult:
    """Build a Runner and run it to the end."""
    return Runner(scenario).run()


__all__ = ["COURSE_GOALS", "Event", "ScenarioError", "GainError", "Log", "RunResult", "Runner", "Scenario", "Snapshot",
           "choose_control_period", "compute_metrics", "run_scenario"]
