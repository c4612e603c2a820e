"""The dashboard's simulation thread: it owns the Runner, applies commands, paces, snapshots.

Data flow (docs/architecture.md): a GUI callback only `post`s a command; `post` decodes it
into a typed command (`commands.py`; a bad one is refused there, in the caller's thread, with
one sentence) and puts it in the coalescing `Mailbox` (`mailbox.py`). The sim thread applies
pending commands at the start of a control tick, each by one `_apply_*` method (`_APPLY`),
the Runner computes τ and integrates, and the UI reads `snapshot()` / `window()` at its own
rates. Only the sim thread touches the Runner. The loop never waits on a browser.

Pacing (`pacing.py`): the ticks that are due at the wall-clock time run as blocks, then the
thread sleeps on the mailbox's event until the next one (a posted command wakes it, so it is
applied at the next tick boundary). `speed=math.inf` runs as fast as possible, yielding the
GIL regularly. The clock is a parameter, so a test can drive `_cycle()` with a fake one.

Everything the user does during a task run is recorded as a typed event keyed by tick, so
`session_scenario()` replays the live run headlessly, bit for bit.
"""

from __future__ import annotations

import math
import threading
import time
import traceback
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import accumulate
from typing import Any, ClassVar, NamedTuple

import msgspec
import numpy as np

from kuka_core.errors import KukaLabError
from kuka_core.events import (
    AnyEvent,
    ControllerData,
    ControllerEvent,
    DtData,
    DtEvent,
    ForceEvent,
    GainsEvent,
    GoalsData,
    GoalsEvent,
    SwitchesData,
    SwitchesEvent,
)
from kuka_core.robot import Robot, load_robot
from kuka_core.runner import Runner
from kuka_core.scenario import Scenario
from kuka_core.stability import MARGIN_UNSTABLE, choose_control_period, control_period_at
from kuka_core.user_controller import UserCode, UserController

from .commands import (
    AnyCommand,
    Command,
    CommandError,
    ControllerCommand,
    DefaultsCommand,
    ForceCommand,
    GainsCommand,
    GoalsCommand,
    PauseCommand,
    ResetCommand,
    ResumeCommand,
    RobotCommand,
    RunTaskCommand,
    SettingsCommand,
    SpeedCommand,
    StepCommand,
    SwitchesCommand,
    TogglePauseCommand,
    UserCodeCommand,
    decode_command,
)
from .mailbox import Mailbox
from .pacing import Pacer
from .user_code import make_any_controller

MAX_SLEEP_S = 0.002
IDLE_SLEEP_S = 0.05  # paused or stopped: how long to sleep when no command wakes the thread
FAST_BATCH_S = 0.004  # in "as fast as possible" mode, yield the GIL this often
FAST_BLOCK_TICKS = 100  # most ticks per Runner.advance call (~0.5 ms natively; the mailbox is read between)
AUTO_DT_EVERY_S = 0.02  # at most this often a gain change re-checks the stable period [s]
ROBOT_CACHE_SIZE = 2  # robots kept loaded for quick switching (the current one and the last one)
RTF_SAMPLE_EVERY_S = 0.005  # wall seconds between the real-time factor's clock samples

# The errors a command can meet when applied (a user's input the running controller or robot
# refuses: GainError, RobotLoadError, RotorInertiaError, UserCodeError, …): a notification, and
# nothing changes. Anything else is an internal error (logged in `errors`, the run paused).
COMMAND_ERRORS = (KukaLabError, ValueError)


class Posted(NamedTuple):
    """A command in the mailbox, with when it was posted (the latency's start)."""

    command: AnyCommand
    at: float


class Status(msgspec.Struct):
    """What the status line shows; all numbers finite."""

    robot: str
    controller: str
    t: float
    dt: float
    rtf: float
    speed: float
    margin: float
    saturated: bool
    at_limit: bool
    paused: bool
    task_running: bool
    diverged: str | None
    diverged_at: float | None
    warnings: list[str]
    generation: int  # bumps when the robot or run is replaced (UI rebuilds what it must)
    task_end: float | None  # when the running task's last goal is due [s]
    ticks: int
    engine: str = "python"  # "native" (compiled tick) or "python"
    model: str = ""  # the model in use: "rotor inertia on · controller model: plant"
    rotor_inertia: bool = False
    stopped_by: str = "diverged"  # why `diverged` is set: "diverged" (a guard) or "user_code" (a user file failed)


@dataclass
class Settings:
    """The user's current choices; a Run/Reset builds a Runner from them."""

    robot: str = "iiwa14"
    controller: str = "pd"
    gains: dict[str, dict[str, Any]] = field(default_factory=dict)  # per controller
    goals: list[list[float]] = field(default_factory=lambda: [[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]])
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


class SimLoop:
    """Owns the Runner on a background thread; the UI posts commands and reads snapshots.

    `on_event(level, message)`: a notification for the viewers (from the sim thread, or from
    the poster's thread when `post` refuses a command). `on_applied(command)`: called in the
    sim thread after a command took effect (never for a refused one); `command.viewer` says
    which tab sent it, so the dashboard can tell the others what changed. `clock`: wall time
    [s] (monotonic), a parameter so tests can drive `_cycle()` without waiting."""

    def __init__(self, settings: Settings | None = None, window_s: float = 10.0,
                 on_event: Callable[[str, str], None] | None = None,
                 on_applied: Callable[[AnyCommand], None] | None = None,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        self.settings = settings or Settings()
        self.window_s = window_s
        self.mailbox: Mailbox[Posted] = Mailbox()
        self.on_event = on_event
        self.on_applied = on_applied
        self.clock = clock
        self._lock = threading.Lock()  # guards runner swaps and log reads
        self._stop = threading.Event()
        self.paused = False
        self.pacer = Pacer()
        self._idle = True  # the last cycle ran no paced ticks: re-anchor before the next ones
        self.generation = 0
        self.task_running = False
        self.task_scenario: Scenario | None = None
        self.recorded: list[AnyEvent] = []
        self.latencies: deque[tuple[float, float]] = deque(maxlen=10000)  # (latency s, dt s)
        self.errors: deque[str] = deque(maxlen=50)
        self._rtf_samples: deque[tuple[float, float]] = deque(maxlen=400)  # (wall s, sim t s)
        self._last_sample = -math.inf
        self._robots: OrderedDict[str, Robot] = OrderedDict()  # least recently used first
        self._auto_dt_pending: tuple[str, dict[str, Any]] | None = None
        self._auto_dt_last = -math.inf
        self.runner = self._new_runner(task=False)
        self._thread = threading.Thread(target=self._run, name="kuka-lab-sim", daemon=True)

    # -- public API (any thread) -----------------------------------------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self.mailbox.wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    @property
    def speed(self) -> float:
        """Sim seconds per wall second (math.inf: as fast as possible)."""
        return self.pacer.speed

    def post(self, kind: str, data: dict[str, Any] | None = None, key: str | None = None,
             viewer: int | None = None) -> None:
        """Ask the sim thread to apply the command `kind` with `data` at the next tick
        (`commands.py` lists them); `viewer`: the viser client id of the tab asking.

        The command is decoded here, in the caller's thread: a bad one is refused with one
        sentence (a notification) and never reaches the sim thread. `key`: a newer pending
        command with the same key replaces this one."""
        try:
            command = decode_command(kind, data, viewer)
        except CommandError as exc:
            self._notify("error", str(exc))
            return
        self.mailbox.post(Posted(command, self.clock()), key)

    def snapshot(self) -> dict[str, np.ndarray] | None:
        """The newest logged row (copies), or None before the first tick."""
        with self._lock:
            log = self.runner.log
            if len(log) == 0:
                return None
            i = (log.count - 1) % log.capacity
            out = {k: a[i].copy() for k, a in log.arrays.items()}
            out["t"] = np.array(log.t[i])
            return out

    def window(self, seconds: float | None = None, max_points: int = 300) -> dict[str, np.ndarray]:
        """The last `seconds` of the log in time order, decimated to ≤ `max_points` rows
        (300: about one per pixel of a docked chart; the plots' websocket traffic is
        proportional to it, and a slow browser falls behind when it is too much)."""
        with self._lock:
            log = self.runner.log
            n = len(log)
            if n == 0:
                return {}
            keep = min(n, int(math.ceil((seconds or self.window_s) / self.runner.dt)))
            order = log._order()
            idx = np.arange(n)[order][-keep:] if isinstance(order, slice) else order[-keep:]
            step = max(1, int(math.ceil(keep / max_points)))
            idx = idx[::-1][::step][::-1]  # keep the newest row
            out = {k: a[idx] for k, a in log.arrays.items()}
            out["t"] = log.t[idx]
            out["saturated"] = log.saturated[idx]
            return out

    def status(self) -> Status:
        r = self.runner
        d = r.diverged
        # −1: a user's law whose margin is not probed (the status line says so); 99: inf/NaN
        margin = r.margin if math.isfinite(r.margin) else (99.0 if r.margin_probed else -1.0)
        return Status(robot=self.settings.robot, controller=r.controller.name, t=float(r.sim.t), dt=float(r.dt),
                      engine=r.engine, model=r.model_label, rotor_inertia=r.rotor_inertia,
                      rtf=self.real_time_factor(), speed=self.speed if math.isfinite(self.speed) else -1.0,
                      margin=float(margin), saturated=bool(r.sim.flags.saturated), at_limit=bool(r.sim.flags.at_limit),
                      paused=self.paused, task_running=self.task_running,
                      diverged=None if d is None else d.reason, diverged_at=None if d is None else float(d.t),
                      stopped_by=r.stopped_by,
                      warnings=list(r.warnings[-5:]), generation=self.generation, ticks=int(r.ticks),
                      task_end=float(r.goal_times[-1]) if self.task_running and r.goal_times else None)

    def real_time_factor(self) -> float:
        """Sim seconds per wall second over the last ~2 s (0 when paused)."""
        s = list(self._rtf_samples)
        if len(s) < 2 or self.paused:
            return 0.0
        (w0, t0), (w1, t1) = s[0], s[-1]
        return float((t1 - t0) / (w1 - w0)) if w1 > w0 else 0.0

    def robot(self, name: str | None = None) -> Robot:
        """A cached Robot (with visuals) — the UI's scene uses its own clone.

        At most `ROBOT_CACHE_SIZE` robots stay loaded (least recently used go first, never
        the current one): a robot with meshes costs tens of MB, and a student switching
        through every arm must not keep them all (issue 12, item 10)."""
        name = name or self.settings.robot
        if name in self._robots:
            self._robots.move_to_end(name)
        else:
            self._robots[name] = load_robot(name)
            for old in list(self._robots):
                if len(self._robots) <= ROBOT_CACHE_SIZE:
                    break
                if old not in (name, self.settings.robot):
                    del self._robots[old]
        return self._robots[name]

    @property
    def cached_robots(self) -> list[str]:
        """Names of the robots kept loaded, least recently used first."""
        return list(self._robots)

    def session_scenario(self) -> Scenario:
        """The scenario that replays what was run (task run + recorded events), or the
        current settings as a fresh task if nothing has been run."""
        with self._lock:
            if self.task_scenario is None:
                # A fresh task ends like a headless run, not after the live hold (an hour).
                return msgspec.structs.replace(self._scenario(), hold_time=Scenario().hold_time)
            return msgspec.structs.replace(self.task_scenario, events=list(self.recorded),
                                           duration=max(float(self.runner.sim.t), self.runner.dt))

    # -- construction ----------------------------------------------------------------------
    def _scenario(self) -> Scenario:
        s = self.settings
        return Scenario(robot=s.robot, controller=s.controller, gains=dict(s.gains.get(s.controller, {})),
                        goals=[list(map(float, g)) for g in s.goals], segment_time=float(s.segment_time),
                        dt=s.dt, gravity_comp=s.gravity_comp, joint_damping=s.joint_damping, saturate=s.saturate,
                        rotor_inertia=s.rotor_inertia, controller_model=s.controller_model,  # type: ignore[arg-type]
                        user_code=list(s.user_code.values()), probe_margin=s.probe_margin, hold_time=3600.0)

    def _new_runner(self, task: bool) -> Runner:
        scenario = self._scenario()
        # The full window down to dt = 0.125 ms (8 kHz); at 16 kHz the plots show the last half.
        capacity = int(math.ceil(self.window_s / 1.25e-4)) + 8
        runner = Runner(scenario, self.robot(scenario.robot), log_capacity=capacity, ring=True)
        # Freeze the resolved dt into the recorded scenario so the replay uses the same one.
        self.task_scenario = msgspec.structs.replace(scenario, dt=runner.dt, engine=runner.engine) if task else None
        self.recorded = []
        self.task_running = task
        if not task:
            runner.hold()
        self.generation += 1
        return runner

    # -- applying commands (sim thread) ----------------------------------------------------
    def _notify(self, level: str, message: str) -> None:
        if self.on_event is not None:
            try:
                self.on_event(level, message)
            except Exception:  # a UI callback must never kill the sim thread
                self.errors.append(traceback.format_exc(limit=3))

    def _apply(self, cmd: AnyCommand) -> None:
        """Apply one command in the sim thread, by its kind's method; what the running
        controller or robot refuses becomes a notification, and nothing changes."""
        try:
            self._APPLY[type(cmd)](self, cmd)
        except COMMAND_ERRORS as exc:
            self._notify("error", str(exc))
            return
        if self.on_applied is not None:
            try:
                self.on_applied(cmd)
            except Exception:  # a UI callback must never kill the sim thread
                self.errors.append(traceback.format_exc(limit=3))

    def _apply_pause(self, cmd: PauseCommand) -> None:
        self.paused = True

    def _apply_resume(self, cmd: ResumeCommand) -> None:
        if self.runner.diverged is None:  # a run the guard stopped stays stopped until Reset
            self.paused = False

    def _apply_toggle_pause(self, cmd: TogglePauseCommand) -> None:
        self.paused = not self.paused if self.runner.diverged is None else True

    def _apply_step(self, cmd: StepCommand) -> None:
        if self.runner.diverged is None:
            self.paused = True
            self._advance(cmd.data.n)

    def _apply_speed(self, cmd: SpeedCommand) -> None:
        self.pacer.speed = cmd.data.speed
        self._idle = True  # re-anchor: the new speed counts from now

    def _apply_run_task(self, cmd: RunTaskCommand) -> None:
        self.paused = False
        self._replace_runner(task=True)

    def _apply_reset(self, cmd: ResetCommand) -> None:
        # A run the guard stopped was paused by the guard, not by the user: Reset resumes.
        if self.runner.diverged is not None:
            self.paused = False
        self._replace_runner(task=False)

    def _apply_robot(self, cmd: RobotCommand) -> None:
        name = cmd.data.name
        self.robot(name)  # raises RobotLoadError before anything changes
        self.settings.robot = name
        self.settings.rotor_inertia = None  # the new arm's default (others have no rotor data)
        if self.settings.controller_model == "course" and not name.startswith("iiwa14"):
            self.settings.controller_model = "plant"
        self._replace_runner(task=False)

    def _apply_settings(self, cmd: SettingsCommand) -> None:
        """Changes that take effect on the next Run/Reset (dt mode, segment time, …); a
        fixed dt also at once (a recorded event), dt auto re-checks the stable period."""
        changes = cmd.data.changes()
        for key, value in changes.items():
            setattr(self.settings, key, value)
        if "dt" in changes and changes["dt"] is not None:
            self._record(DtEvent(step=self.runner.ticks, data=DtData(dt=changes["dt"])))
        elif "dt" in changes:
            self._auto_dt(self.runner.controller.name)

    def _apply_controller(self, cmd: ControllerCommand) -> None:
        r, name = self.runner, cmd.data.name
        gains = self.settings.gains.get(name, {})
        self._make_controller(name, gains)  # validate before recording
        if self.settings.dt is None:  # new period first: the margin is never shown over 2 by mistake
            self._auto_dt(name)
        self.settings.controller = name
        code = self.settings.user_code.get(name)
        new_code = code if code is not None and r.user_code.get(name) != code else None  # a version not seen yet
        self._record(ControllerEvent(step=r.ticks, data=ControllerData(name=name, gains=gains, code=new_code)))

    def _apply_user_code(self, cmd: UserCodeCommand) -> None:
        self._user_code_reloaded(cmd.data.code, cmd.data.gain_names)

    def _apply_gains(self, cmd: GainsCommand) -> None:
        r = self.runner
        name = r.controller.name
        merged = {**self.settings.gains.get(name, {}), **cmd.data}
        self._record(GainsEvent(step=r.ticks, data=dict(cmd.data)))  # GainError: nothing changes
        self.settings.gains[name] = merged
        if self.settings.dt is None:
            # "auto (stable)": a gain that would push dt·λmax(M⁻¹D) past 1.2 shortens
            # the control period first (and a smaller gain lengthens it again).
            # Throttled to one check per AUTO_DT_EVERY_S (slider spam would otherwise
            # starve the GUI threads); the trailing value is always checked.
            self._auto_dt_pending = (name, merged)
            self._auto_dt_due()

    def _apply_switches(self, cmd: SwitchesCommand) -> None:
        r = self.runner
        changes = cmd.data.changes()
        self._record(SwitchesEvent(step=r.ticks, data=cmd.data))  # RotorInertiaError: nothing changes
        for key, on in changes.items():
            setattr(self.settings, key, on)
        if "rotor_inertia" in changes:
            self._rotor_switched(r)

    def _apply_goals(self, cmd: GoalsCommand) -> None:
        """`goals` is always every goal shown (the next Run task runs them all); what else
        happens is the request's `mode` (commands.GoalsRequest)."""
        r, d = self.runner, cmd.data
        goals = [list(g) for g in d.goals]
        self.settings.goals = goals
        task = self.task_scenario
        if d.mode in ("task", "restore") and self.task_running and task is not None \
                and (d.mode == "restore" or not r.holding):
            self._record(GoalsEvent(step=r.ticks, data=GoalsData(goals=d.goals, due=task_due_times(task, len(goals)))))
        elif d.mode == "follow":
            self._record(GoalsEvent(step=r.ticks, data=GoalsData(goals=[d.goals[d.follow_target()]],
                                                                 segment_time=d.segment_time)))

    def _apply_force(self, cmd: ForceCommand) -> None:
        self._record(ForceEvent(step=self.runner.ticks, data=cmd.data))

    def _apply_defaults(self, cmd: DefaultsCommand) -> None:
        """"Restore defaults": the defaults for the plant as it is now."""
        r = self.runner
        self._record(self._defaults_event(r))
        self.settings.gains[r.controller.name] = {}
        if self.settings.dt is None:
            self._auto_dt(r.controller.name)

    _APPLY: ClassVar[dict[type[Command], Callable[[SimLoop, Any], None]]] = {
        PauseCommand: _apply_pause, ResumeCommand: _apply_resume, TogglePauseCommand: _apply_toggle_pause,
        StepCommand: _apply_step, SpeedCommand: _apply_speed, RunTaskCommand: _apply_run_task,
        ResetCommand: _apply_reset, RobotCommand: _apply_robot, SettingsCommand: _apply_settings,
        ControllerCommand: _apply_controller, UserCodeCommand: _apply_user_code, GainsCommand: _apply_gains,
        SwitchesCommand: _apply_switches, GoalsCommand: _apply_goals, ForceCommand: _apply_force,
        DefaultsCommand: _apply_defaults}

    def _rotor_switched(self, r: Runner) -> None:
        """Say at once what a rotor-inertia switch does to stability (the margin was just
        re-evaluated by the event): gains tuned for the motor-loaded arm are unstable links
        only (dt·D/M in the hundreds on the 0.001 kg·m² wrist)."""
        if self.settings.dt is None:
            self._auto_dt(r.controller.name)
        state = "on" if r.rotor_inertia else "off (links only)"
        if r.margin >= MARGIN_UNSTABLE:
            self._notify("warning", f"Motor rotor inertia {state}: with the current gains the stability margin is "
                                    f"{r.margin:.3g} ≥ 2, so this run is unstable. Press 'Restore defaults' (Gains) "
                                    f"for gains tuned for this arm.")
        else:
            self._notify("info", f"Motor rotor inertia {state}; stability margin {r.margin:.3g}.")

    def _make_controller(self, name: str, gains: dict[str, Any]) -> Any:
        """A spare controller (built-in or user file) on the runner's models, for checks."""
        r = self.runner
        ctrl = make_any_controller(name, r.controller_robot, gains, self.settings.user_code, plant=r.robot)
        if isinstance(ctrl, UserController):
            ctrl.dt = r.dt
        return ctrl

    def _user_code_reloaded(self, code: UserCode, gain_names: list[str]) -> None:
        """A controller file changed and its new version loaded (app/user_code.py): it takes
        over at this tick as a recorded "controller" event with the code; a run the old
        version had stopped resumes from the tick that failed."""
        s, r, label = self.settings, self.runner, code.label
        s.user_code[label] = code
        kept = {k: v for k, v in s.gains.get(label, {}).items() if k in gain_names}  # GAINS may have changed
        s.gains[label] = kept
        if r.controller.name != label:
            self._notify("info", f"reloaded {label} (it runs when you select it)")
            return
        stopped = r.diverged is not None and r.stopped_by == "user_code"
        if r.diverged is not None and not stopped:
            self._notify("info", f"reloaded {label}; the run had stopped: press Reset to run it")
            return
        old_gravity, held_gravity = r.controller.sim_gravity_comp, r.sim.options.gravity_comp
        self._record(ControllerEvent(step=r.ticks, data=ControllerData(name=label, gains=kept, code=code)))
        if r.controller.sim_gravity_comp == old_gravity and r.sim.options.gravity_comp != held_gravity:
            # GRAVITY_COMP did not change: keep the user's switch (a switch event, so it replays).
            self._record(SwitchesEvent(step=r.ticks, data=SwitchesData(gravity_comp=held_gravity)))
        if stopped and r.resume_after_user_code():
            self.paused = False
            self._notify("info", f"reloaded {label}: the run goes on from t = {r.sim.t:.3f} s with the new version")
        else:
            self._notify("info", f"reloaded {label}: the new version runs from t = {r.sim.t:.3f} s")

    def _defaults_event(self, r: Runner) -> GainsEvent:
        """A gains event that restores the controller's defaults for the plant as it is now."""
        gains = self._make_controller(r.controller.name, {}).gains
        return GainsEvent(step=r.ticks, data=msgspec.to_builtins(gains))

    def _auto_dt(self, controller_name: str, gains: dict[str, Any] | None = None) -> None:
        """Record a "dt" event if the stable control period for these gains differs."""
        r = self.runner
        if gains is None:
            gains = self.settings.gains.get(controller_name, {})
        ctrl = self._make_controller(controller_name, gains)
        goals = np.asarray(self.settings.goals, dtype=float)
        dt = choose_control_period(r.robot, ctrl, goals, [self.settings.segment_time] * len(goals), r.sim.q,
                                   gravity_comp=r.sim.options.gravity_comp, probe_user_code=self.settings.probe_margin)
        if dt != r.dt:
            self._record(DtEvent(step=r.ticks, data=DtData(dt=dt)))
            self._notify("info", f"control period set to {dt * 1e3:g} ms for {controller_name} (stability margin)")

    def _auto_dt_due(self) -> None:
        """Run a pending gains-driven period check if the throttle allows it now."""
        if self._auto_dt_pending is None:
            return
        now = self.clock()
        if now - self._auto_dt_last < AUTO_DT_EVERY_S:
            return
        self._auto_dt_last = now
        name, gains = self._auto_dt_pending
        self._auto_dt_pending = None
        if name == self.runner.controller.name:
            self._auto_dt_for_gains(name, gains)

    def _auto_dt_for_gains(self, controller_name: str, gains: dict[str, Any]) -> None:
        """As `_auto_dt`, without IK: the margin at the current pose and at the goals' known
        IK solutions (one evaluation per slider message must fit in a tick or two)."""
        r = self.runner
        ctrl = self._make_controller(controller_name, gains)
        ctrl.hold(r.sim.t, r.sim.q)
        poses = [r.sim.q, *(r.plan.q_goals if r.plan is not None else [])]
        dt = control_period_at(ctrl, r.robot, poses, t=r.sim.t, gravity_comp=r.sim.options.gravity_comp,
                               probe_user_code=self.settings.probe_margin)
        if dt != r.dt:
            self._record(DtEvent(step=r.ticks, data=DtData(dt=dt)))

    def _record(self, event: AnyEvent, apply: bool = True) -> None:
        if apply:
            self.runner.apply_event(event)
        if self.task_scenario is not None:
            self.recorded.append(event)

    def _replace_runner(self, task: bool) -> None:
        new = self._new_runner(task)
        with self._lock:
            self.runner = new
        self._rtf_samples.clear()
        self._idle = True  # the new run's clock starts now

    def _advance(self, ticks: int) -> bool:
        """`ticks` control ticks under the lock (the native engine runs them as one block);
        False when the run stopped (diverged, or a user file failed): paused, and said why."""
        with self._lock:
            ok = self.runner.advance(ticks)
        d = self.runner.diverged
        if ok or d is None:
            return ok
        self.paused = True
        if self.runner.stopped_by == "user_code":  # nothing is lost: the failing tick did nothing
            self._notify("error", f"Paused at t = {d.t:.3f} s: {d.reason}. Save a fixed file to go on from "
                                  f"this tick, or press Reset.")
            return ok
        hint = ""
        if self.runner.margin >= MARGIN_UNSTABLE:
            hint = (f" The stability margin is {self.runner.margin:.2f} ≥ 2 at dt = {self.runner.dt * 1e3:g} ms: "
                    "lower the damping gains or shorten the control period (or set it to auto) first, "
                    "or the next run diverges too.")
        self._notify("error", f"Stopped: {d.reason} at t = {d.t:.3f} s. Press Reset to start again.{hint}")
        return ok

    # -- the sim thread --------------------------------------------------------------------
    def _cycle(self) -> float:
        """One pass of the sim thread: apply the pending commands, then run the ticks that
        are due (`pacing.Pacer`; all it can for FAST_BATCH_S at speed inf). Returns how long
        to sleep [s] unless a command arrives (0: go on at once)."""
        for posted in self.mailbox.drain():
            # Latency from post (UI thread) to the moment the sim thread starts applying it.
            self.latencies.append((self.clock() - posted.at, self.runner.dt))
            self._apply(posted.command)
        self._auto_dt_due()
        r = self.runner
        now = self.clock()
        if self.paused or r.diverged is not None:
            self._sample(now)
            self._idle = True
            return IDLE_SLEEP_S
        if math.isinf(self.speed):
            end = now + FAST_BATCH_S
            while self.clock() < end and not len(self.mailbox):
                if not self._advance(FAST_BLOCK_TICKS):
                    break
            self._sample(self.clock())
            self._idle = True  # back at a finite speed, the pacing starts from then
            return 0.0
        if self._idle:
            self.pacer.anchor(now, r.sim.t)
            self._idle = False
        # The ticks whose start t satisfies t + dt/2 ≤ due, in blocks (capped so a command
        # waits at most a block's wall time, ≤ 0.5 ms natively).
        while not len(self.mailbox) and (k := self.pacer.ticks_due(now, r.sim.t, r.dt)) > 0:
            if not self._advance(min(FAST_BLOCK_TICKS, k)):
                break
        self._sample(now)  # (the sim time caught up with `now`)
        if len(self.mailbox):
            return 0.0
        return min(self.pacer.wait_s(self.clock(), r.sim.t, r.dt), MAX_SLEEP_S)

    def _sample(self, wall: float) -> None:
        """A (wall, sim t) sample for the real-time factor, at most every RTF_SAMPLE_EVERY_S."""
        if wall - self._last_sample > RTF_SAMPLE_EVERY_S:
            self._rtf_samples.append((wall, self.runner.sim.t))
            self._last_sample = wall

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                wait = self._cycle()
            except Exception:  # never let the sim thread die: report, pause, carry on
                self.errors.append(traceback.format_exc(limit=5))
                self.paused = True
                self._notify("error", "internal error in the simulation thread (paused): "
                             + self.errors[-1].strip().splitlines()[-1])
                continue
            if wait > 0:
                self.mailbox.wake.wait(wait)
                self.mailbox.wake.clear()


def task_due_times(task: Scenario, n_goals: int) -> list[float]:
    """When each of `n_goals` goals is due in the task run `task` [s]: the running sums of
    its segment times (one per goal, the last one repeated for goals the task did not have)."""
    seg = task.segment_times()
    seg = (seg + [seg[-1]] * n_goals)[:n_goals]
    return list(accumulate(seg))
