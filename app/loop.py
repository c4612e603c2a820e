"""The dashboard's simulation thread: a command mailbox, wall-clock pacing, snapshots.

Data flow (docs/architecture.md): a GUI callback only `post`s a `Command` to the `Mailbox`; the sim
thread applies pending commands at the start of a control tick, the Runner computes τ and
integrates, and the UI reads `snapshot()` / `window()` at its own rates. Only the sim thread
touches the Runner. The loop never waits on a browser.

Pacing: the sim thread keeps sim time = anchor_sim + speed·(wall − anchor_wall), running
the ticks that are due and sleeping on an Event until the next one (a posted command wakes
it, so a command is applied at the next tick boundary). If it falls more than `MAX_LAG_S`
behind, it re-anchors (the real-time factor shown drops below 1 instead of the sim racing
to catch up). `speed=math.inf` runs as fast as possible, yielding the GIL regularly.

Everything the user does during a task run is recorded as an `Event` keyed by tick, so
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
from typing import Any

import msgspec
import numpy as np

from kuka_core.controllers import GainError
from kuka_core.events import AnyEvent
from kuka_core.robot import Robot, RobotLoadError, load_robot
from kuka_core.runner import Runner
from kuka_core.scenario import Scenario, make_event
from kuka_core.stability import MARGIN_UNSTABLE, choose_control_period, control_period_at
from kuka_core.user_controller import UserCode, UserController

from .user_code import make_any_controller

MAX_LAG_S = 0.1  # wall seconds behind before re-anchoring the pacing clock
MAX_SLEEP_S = 0.002
FAST_BATCH_S = 0.004  # in "as fast as possible" mode, yield the GIL this often
FAST_BLOCK_TICKS = 100  # most ticks per Runner.advance call (~0.5 ms natively; the mailbox is read between)
AUTO_DT_EVERY_S = 0.02  # at most this often a gain change re-checks the stable period [s]
ROBOT_CACHE_SIZE = 2  # robots kept loaded for quick switching (the current one and the last one)


@dataclass
class Command:
    """A request from the UI. `key`: a newer pending command with the same key replaces
    this one (slider spam collapses to its latest value)."""

    kind: str
    data: dict[str, Any] = field(default_factory=dict)
    key: str | None = None
    posted_at: float = field(default_factory=time.perf_counter)


class Mailbox:
    """Thread-safe, coalescing command queue (many producers, one consumer)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: dict[Any, Command] = {}
        self._seq = 0
        self.wake = threading.Event()

    def post(self, command: Command) -> None:
        with self._lock:
            if command.key is not None:
                self._items.pop(command.key, None)  # re-insert at the end: keep arrival order
                self._items[command.key] = command
            else:
                self._seq += 1
                self._items[("seq", self._seq)] = command
        self.wake.set()

    def drain(self) -> list[Command]:
        """All pending commands in arrival order (and the queue emptied)."""
        if not self._items:  # unlocked peek: a miss is caught on the next tick
            return []
        with self._lock:
            items = list(self._items.values())
            self._items.clear()
        return items

    def __len__(self) -> int:
        return len(self._items)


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
    # The user's controller files by label (serve --controller-file), their newest version
    # that loaded; every run's scenario carries them (sessions embed the source).
    user_code: dict[str, UserCode] = field(default_factory=dict)


class SimLoop:
    """Owns the Runner on a background thread; the UI posts commands and reads snapshots."""

    def __init__(self, settings: Settings | None = None, window_s: float = 10.0,
                 on_event: Callable[[str, str], None] | None = None) -> None:
        self.settings = settings or Settings()
        self.window_s = window_s
        self.mailbox = Mailbox()
        self.on_event = on_event  # (level, message) → UI notification; called from the sim thread
        self._lock = threading.Lock()  # guards runner swaps and log reads
        self._stop = threading.Event()
        self.paused = False
        self.speed = 1.0
        self.generation = 0
        self.task_running = False
        self.task_scenario: Scenario | None = None
        self.recorded: list[AnyEvent] = []
        self.latencies: deque[tuple[float, float]] = deque(maxlen=10000)  # (latency s, dt s)
        self.errors: deque[str] = deque(maxlen=50)
        self._rtf_samples: deque[tuple[float, float]] = deque(maxlen=400)
        self._robots: OrderedDict[str, Robot] = OrderedDict()  # least recently used first
        self._auto_dt_pending: tuple[str, dict[str, Any]] | None = None
        self._auto_dt_last = 0.0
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

    def post(self, kind: str, data: dict[str, Any] | None = None, key: str | None = None) -> None:
        self.mailbox.post(Command(kind, data or {}, key))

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
        margin = r.margin if math.isfinite(r.margin) else 99.0
        return Status(robot=self.settings.robot, controller=r.controller.name, t=float(r.sim.t), dt=float(r.dt),
                      engine=r.engine, model=r.model_label, rotor_inertia=r.rotor_inertia,
                      rtf=self.real_time_factor(), speed=self.speed if math.isfinite(self.speed) else -1.0,
                      margin=float(margin), saturated=bool(r.sim.flags.saturated), at_limit=bool(r.sim.flags.at_limit),
                      paused=self.paused, task_running=self.task_running,
                      diverged=None if d is None else d.reason, diverged_at=None if d is None else float(d.t),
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
                        user_code=list(s.user_code.values()), hold_time=3600.0)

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

    # -- sim thread ------------------------------------------------------------------------
    def _notify(self, level: str, message: str) -> None:
        if self.on_event is not None:
            try:
                self.on_event(level, message)
            except Exception:  # a UI callback must never kill the sim thread
                self.errors.append(traceback.format_exc(limit=3))

    def _apply(self, cmd: Command) -> None:
        """Apply one command in the sim thread; user errors become notifications."""
        r = self.runner
        k, d = cmd.kind, cmd.data
        # Latency from post (UI thread) to the moment the sim thread starts applying it.
        self.latencies.append((time.perf_counter() - cmd.posted_at, r.dt))
        try:
            if k == "pause":
                self.paused = True
            elif k == "resume":
                if r.diverged is None:
                    self.paused = False
            elif k == "toggle_pause":
                self.paused = not self.paused if r.diverged is None else True
            elif k == "step":
                if r.diverged is None:
                    self.paused = True
                    self._advance(max(1, int(d.get("n", 1))))
            elif k == "speed":
                self.speed = float(d["speed"])
            elif k in ("run_task", "reset"):
                # A run the guard stopped was paused by the guard, not by the user: Reset resumes.
                self.paused = False if k == "run_task" or r.diverged is not None else self.paused
                self._replace_runner(task=(k == "run_task"))
            elif k == "robot":
                name = str(d["name"])
                self.robot(name)  # raises RobotLoadError before anything changes
                self.settings.robot = name
                self.settings.rotor_inertia = None  # the new arm's default (others have no rotor data)
                if self.settings.controller_model == "course" and not name.startswith("iiwa14"):
                    self.settings.controller_model = "plant"
                self._replace_runner(task=False)
            elif k == "settings":
                # Changes that take effect on the next Run/Reset (dt mode, segment time, goals).
                for key, value in d.items():
                    setattr(self.settings, key, value)
                if "dt" in d and d["dt"] is not None:
                    self._record(make_event(r.ticks, "dt", {"dt": float(d["dt"])}))
                elif "dt" in d:
                    self._auto_dt(r.controller.name)
            elif k == "controller":
                name = str(d["name"])
                gains = self.settings.gains.get(name, {})
                self._make_controller(name, gains)  # validate before recording
                if self.settings.dt is None:  # new period first: the margin is never shown over 2 by mistake
                    self._auto_dt(name)
                self.settings.controller = name
                data: dict[str, Any] = {"name": name, "gains": gains}
                code = self.settings.user_code.get(name)
                if code is not None and r.user_code.get(name) != code:
                    data["code"] = msgspec.to_builtins(code)  # a version this run has not seen yet
                self._record(make_event(r.ticks, "controller", data))
            elif k == "user_code":
                self._user_code_reloaded(d["code"], list(d["gain_names"]))
            elif k == "gains":
                name = r.controller.name
                merged = {**self.settings.gains.get(name, {}), **d}
                self._record(make_event(r.ticks, "gains", dict(d)))  # GainError: nothing changes
                self.settings.gains[name] = merged
                if self.settings.dt is None:
                    # "auto (stable)": a gain that would push dt·λmax(M⁻¹D) past 1.2 shortens
                    # the control period first (and a smaller gain lengthens it again).
                    # Throttled to one check per AUTO_DT_EVERY_S (slider spam would otherwise
                    # starve the GUI threads); the trailing value is always checked.
                    self._auto_dt_pending = (name, merged)
                    self._auto_dt_due()
            elif k == "switches":
                self._record(make_event(r.ticks, "switches", dict(d)))  # RotorInertiaError: nothing changes
                for key in ("gravity_comp", "joint_damping", "saturate", "rotor_inertia"):
                    if key in d:
                        setattr(self.settings, key, bool(d[key]))
                if "rotor_inertia" in d:
                    self._rotor_switched(r)
            elif k == "goals":
                # `goals` is always every goal shown (the next Run task runs them all).
                # mode "settings": only remembered for the next Run; "task": a running task's
                # goals moved (keep due times); "follow": go to goals[target] now from the
                # current state; "restore" (Follow switched off): a running task goes back
                # to its schedule — the goals not yet due, at their due times.
                goals = [list(map(float, g)) for g in d["goals"]]
                if not goals or not all(len(g) == 3 and all(math.isfinite(v) for v in g) for g in goals):
                    raise ValueError(f"goals must be finite x y z triples, got {goals}")
                mode = d.get("mode", "settings")
                self.settings.goals = goals
                if mode in ("task", "restore") and self.task_running and (mode == "restore" or not r.holding):
                    due = [(k + 1) * float(self.task_scenario.segment_time) for k in range(len(goals))]
                    self._record(make_event(r.ticks, "goals", {"goals": goals, "due": due}))
                elif mode == "follow":
                    target = int(d.get("target", len(goals) - 1))
                    if not 0 <= target < len(goals):
                        raise ValueError(f"follow target must be a goal number 1…{len(goals)}, got {target + 1}")
                    self._record(make_event(r.ticks, "goals", {"goals": [goals[target]], "segment_time": float(d.get("segment_time", 1.0))}))
            elif k == "force":
                self._record(make_event(r.ticks, "force", {"force": [float(v) for v in d["force"]]}))
            elif k == "defaults":  # "Restore defaults": the defaults for the plant as it is now
                self._record(self._defaults_event(r))
                self.settings.gains[r.controller.name] = {}
                if self.settings.dt is None:
                    self._auto_dt(r.controller.name)
            else:
                raise ValueError(f"unknown command {k!r}")
        except (ValueError, GainError, RobotLoadError, KeyError, TypeError) as exc:
            self._notify("error", str(exc))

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
        self._record(make_event(r.ticks, "controller", {"name": label, "gains": kept, "code": msgspec.to_builtins(code)}))
        if r.controller.sim_gravity_comp == old_gravity and r.sim.options.gravity_comp != held_gravity:
            # GRAVITY_COMP did not change: keep the user's switch (a switch event, so it replays).
            self._record(make_event(r.ticks, "switches", {"gravity_comp": held_gravity}))
        if stopped and r.resume_after_user_code():
            self.paused = False
            self._notify("info", f"reloaded {label}: the run goes on from t = {r.sim.t:.3f} s with the new version")
        else:
            self._notify("info", f"reloaded {label}: the new version runs from t = {r.sim.t:.3f} s")

    def _defaults_event(self, r: Runner) -> AnyEvent:
        """A gains event that restores the controller's defaults for the plant as it is now."""
        gains = self._make_controller(r.controller.name, {}).gains
        return make_event(r.ticks, "gains", msgspec.to_builtins(gains))

    def _auto_dt(self, controller_name: str, gains: dict[str, Any] | None = None) -> None:
        """Record a "dt" event if the stable control period for these gains differs."""
        r = self.runner
        if gains is None:
            gains = self.settings.gains.get(controller_name, {})
        ctrl = self._make_controller(controller_name, gains)
        goals = np.asarray(self.settings.goals, dtype=float)
        dt = choose_control_period(r.robot, ctrl, goals, [self.settings.segment_time] * len(goals), r.sim.q,
                                   gravity_comp=r.sim.options.gravity_comp)
        if dt != r.dt:
            self._record(make_event(r.ticks, "dt", {"dt": dt}))
            self._notify("info", f"control period set to {dt * 1e3:g} ms for {controller_name} (stability margin)")

    def _auto_dt_due(self) -> None:
        """Run a pending gains-driven period check if the throttle allows it now."""
        if self._auto_dt_pending is None:
            return
        now = time.perf_counter()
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
        dt = control_period_at(ctrl, r.robot, poses, t=r.sim.t, gravity_comp=r.sim.options.gravity_comp)
        if dt != r.dt:
            self._record(make_event(r.ticks, "dt", {"dt": dt}))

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
        self._anchor()

    def _anchor(self) -> None:
        self._anchor_wall = time.perf_counter()
        self._anchor_sim = self.runner.sim.t

    def _advance(self, ticks: int) -> bool:
        """`ticks` control ticks under the lock (the native engine runs them as one block)."""
        with self._lock:
            ok = self.runner.advance(ticks)
        if not ok:
            self.paused = True
            d = self.runner.diverged
            if self.runner.stopped_by == "user_code":  # nothing is lost: the failing tick did nothing
                self._notify("error", f"Paused at t = {d.t:.3f} s: {d.reason}. Save a fixed file to go on from "
                                      f"this tick, or press Reset.")
                return ok
            hint = ""
            if self.runner.margin >= 2.0:
                hint = (f" The stability margin is {self.runner.margin:.2f} ≥ 2 at dt = {self.runner.dt * 1e3:g} ms: "
                        "lower the damping gains or shorten the control period (or set it to auto) first, "
                        "or the next run diverges too.")
            self._notify("error", f"Stopped: {d.reason} at t = {d.t:.3f} s. Press Reset to start again.{hint}")
        return ok

    def _run(self) -> None:
        self._anchor()
        last_sample = 0.0
        while not self._stop.is_set():
            try:
                for cmd in self.mailbox.drain():
                    self._apply(cmd)
                self._auto_dt_due()
                r = self.runner
                now = time.perf_counter()
                if now - last_sample > 0.005:
                    self._rtf_samples.append((now, r.sim.t))
                    last_sample = now
                if self.paused or r.diverged is not None:
                    self.mailbox.wake.wait(0.05)
                    self.mailbox.wake.clear()
                    self._anchor()
                    continue
                if math.isinf(self.speed):
                    end = now + FAST_BATCH_S
                    while time.perf_counter() < end and not len(self.mailbox):
                        if not self._advance(FAST_BLOCK_TICKS):
                            break
                    time.sleep(0)  # let the UI threads have the GIL
                    self._anchor()
                    continue
                due = self._anchor_sim + (now - self._anchor_wall) * self.speed
                if due - r.sim.t > MAX_LAG_S * self.speed:
                    self._anchor()  # too far behind: drop the debt rather than race
                    due = r.sim.t + r.dt
                while r.sim.t + 0.5 * r.dt <= due and not len(self.mailbox):
                    # The ticks whose start t satisfies t + dt/2 ≤ due, as one block (capped so a
                    # command waits at most a block's wall time, ≤ 0.5 ms natively).
                    k = min(FAST_BLOCK_TICKS, max(1, int(math.floor((due - r.sim.t) / r.dt + 0.5))))
                    if not self._advance(k):
                        break
                if len(self.mailbox):
                    continue
                wait = (r.sim.t + r.dt - self._anchor_sim) / self.speed + self._anchor_wall - time.perf_counter()
                if wait > 0:
                    self.mailbox.wake.wait(min(wait, MAX_SLEEP_S))
                    self.mailbox.wake.clear()
            except Exception:  # never let the sim thread die: report, pause, carry on
                self.errors.append(traceback.format_exc(limit=5))
                self.paused = True
                self._notify("error", "internal error in the simulation thread (paused): "
                             + self.errors[-1].strip().splitlines()[-1])
