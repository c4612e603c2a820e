"""The dashboard's simulation thread: it owns the Runner, applies commands, paces, snapshots.

Data flow (docs/architecture.md): a GUI callback only `post`s a command; `post` decodes it
into a typed command (`commands.py`; a bad one is refused there, in the caller's thread, with
one sentence) and puts it in the coalescing `Mailbox` (`mailbox.py`). The sim thread applies
pending commands at the start of a control tick, each by one method of `loop_commands.py`,
the Runner computes τ and integrates, and the UI reads `snapshot()` / `window()` at its own
rates. Only the sim thread touches the Runner. The loop never waits on a browser.

Pacing (`pacing.py`): the ticks that are due at the wall-clock time run as blocks, then the
thread sleeps on the mailbox's event until the next one (a posted command wakes it, so it is
applied at the next tick boundary). `speed=math.inf` runs as fast as possible, yielding the
GIL regularly. The clock is a parameter, so a test can drive `_cycle()` with a fake one.

Everything the user does during a task run is recorded as a typed event keyed by tick, so
`session_scenario()` replays the live run headlessly, bit for bit.

Recording: a task run's rows also go to disk as they are logged (`kuka_core.log_stream`, a
folder per task run under one temporary folder per loop, deleted when the run is replaced
and when the loop stops), so an export is a copy of them (`export_snapshot`), not a re-run.
In memory there is only the Runner's ring (the plots' window: `window_s` at down to dt =
0.125 ms, ≈ 31 MB for the iiwa14) and the writer's queue (≤ `log_stream.MAX_QUEUED_ROWS`
rows, ≈ 20 MB): the loop's memory does not grow with the length of the run.
"""

from __future__ import annotations

import copy
import math
import shutil
import tempfile
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, NamedTuple

import msgspec
import numpy as np

from kuka_core.errors import KukaLabError
from kuka_core.events import AnyEvent, ControllerEvent
from kuka_core.log_stream import LogStream, StreamCut, block_of
from kuka_core.robot import Robot
from kuka_core.runner import Runner
from kuka_core.scenario import Scenario
from kuka_core.user_controller import UserController

from .advice import stop_message
from .commands import AnyCommand, CommandError, decode_command
from .log_reads import log_window, newest_row
from .loop_commands import CommandHandlers, task_due_times
from .mailbox import Mailbox
from .pacing import Pacer, RtfMeter
from .robot_cache import ROBOT_CACHE_SIZE, RobotCache
from .settings import Settings
from .status import ResetReport, Status
from .user_code import make_any_controller

MAX_SLEEP_S = 0.002
IDLE_SLEEP_S = 0.05  # paused or stopped: how long to sleep when no command wakes the thread
FAST_BATCH_S = 0.004  # in "as fast as possible" mode, yield the GIL this often
FAST_BLOCK_TICKS = 100  # most ticks per Runner.advance call (~0.5 ms natively; the mailbox is read between)
RTF_SAMPLE_EVERY_S = 0.005  # wall seconds between the real-time factor's clock samples

# The errors a command can meet when applied (a user's input the running controller or robot
# refuses: GainError, RobotLoadError, RotorInertiaError, UserCodeError, …): a notification, and
# nothing changes. Anything else is an internal error (logged in `errors`, the run paused).
COMMAND_ERRORS = (KukaLabError, ValueError)


class Posted(NamedTuple):
    """A command in the mailbox, with when it was posted (the latency's start)."""

    command: AnyCommand
    at: float


class ExportSnapshot(NamedTuple):
    """A task run at one tick, for an export: its session, a copy of its Runner (`log` to be
    replaced by the cut's), the on-disk log's cut there (a Future) and its stream (held:
    `release` it when done), the wall time since the run started [s]."""

    scenario: Scenario
    runner: Runner
    cut: Future[StreamCut]
    stream: LogStream
    wall_s: float

    def release(self) -> None:
        self.stream.release()


class SimLoop:
    """Owns the Runner on a background thread; the UI posts commands and reads snapshots.

    `on_event(level, message)`: a notification for the viewers (from the sim thread, or from
    the poster's thread when `post` refuses a command). `on_applied(command)`: called in the
    sim thread after a command took effect (never for a refused one); `command.viewer` says
    which tab sent it, so the dashboard can tell the others what changed. `clock`: wall time
    [s] (monotonic), so tests can drive `_cycle()` without waiting. Commands: `CommandHandlers`."""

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
        self.reset_report: ResetReport | None = None  # what the last Reset did (the panel's note)
        self.latencies: deque[tuple[float, float]] = deque(maxlen=10000)  # (latency s, dt s)
        self.errors: deque[str] = deque(maxlen=50)
        self.rtf = RtfMeter(RTF_SAMPLE_EVERY_S)
        self._rtf_samples = self.rtf.samples  # (wall s, sim t s)
        self.robots = RobotCache(lambda: self.settings.robot, ROBOT_CACHE_SIZE)
        self.handlers = CommandHandlers(self)
        self.stream: LogStream | None = None  # the task run's on-disk log (None: idle hold)
        self._streamed = 0  # rows of the runner's log handed to `stream`
        self._stream_root: str | None = None  # the loop's temporary folder (made at the first task run)
        self._next_stream: LogStream | None = None  # (made by _new_runner, swapped in by replace_runner)
        self._run_started = 0.0  # wall clock at the task run's start [s]
        # The largest law state of the run's controllers (what a re-run's log has: Runner._check_events).
        self.session_state_size = 0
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
        if self.stream is not None:
            self.stream.retire()
        if self._stream_root is not None:
            shutil.rmtree(self._stream_root, ignore_errors=True)

    def export_snapshot(self) -> ExportSnapshot | None:
        """The task run as it is now, for an export from its on-disk log (any thread); None
        when no task has run (or the log on disk cannot serve it: a controller switch to a
        law with a larger state than the log's columns), then the export re-runs the session."""
        with self._lock:
            stream, runner = self.stream, self.runner
            if stream is None or self.task_scenario is None or self.session_state_size != stream.n_state:
                return None
            if self._streamed < runner.log.count:  # (rows of a step logged since the last hand-over)
                stream.put(block_of(runner.log, self._streamed, runner.log.count))
                self._streamed = runner.log.count
            scenario = msgspec.structs.replace(self.task_scenario, events=list(self.recorded),
                                               duration=max(float(runner.sim.t), runner.dt))
            shadow = copy.copy(runner)  # (scalars as of now; the lists the live run appends to are copied)
            shadow.warnings = list(runner.warnings)
            shadow.scenario = scenario.typed()
            stream.hold()
            return ExportSnapshot(scenario, shadow, stream.cut(), stream, time.perf_counter() - self._run_started)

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
            self.notify("error", str(exc))
            return
        self.mailbox.post(Posted(command, self.clock()), key)

    def snapshot(self) -> dict[str, np.ndarray] | None:
        """The newest logged row (copies), or None before the first tick."""
        with self._lock:
            return newest_row(self.runner.log)

    def window(self, seconds: float | None = None, max_points: int = 300) -> dict[str, np.ndarray]:
        """The last `seconds` of the log in time order, decimated to ≤ `max_points` rows
        (`log_reads.log_window`)."""
        with self._lock:
            return log_window(self.runner.log, seconds or self.window_s, self.runner.dt, max_points)

    def status(self) -> Status:
        r = self.runner
        d = r.diverged
        # −1: a user's law whose margin is not probed (the status line says so); 99: inf/NaN
        margin = r.margin if math.isfinite(r.margin) else (99.0 if r.margin_probed else -1.0)
        return Status(robot=self.settings.robot, controller=r.controller.name, t=float(r.sim.t), dt=float(r.dt),
                      engine=r.engine, model=r.model_label, rotor_inertia=r.rotor_inertia,
                      rtf=self.real_time_factor(), speed=self.speed if math.isfinite(self.speed) else -1.0,
                      margin=float(margin), saturated=bool(r.sim.flags.saturated), at_limit=bool(r.sim.flags.at_limit),
                      # (a stopped run is paused: the sim thread idles from the tick it stopped, and
                      # `paused` is only set once the lock is released; a reader in between saw both)
                      paused=self.paused or d is not None, task_running=self.task_running,
                      diverged=None if d is None else d.reason, diverged_at=None if d is None else float(d.t),
                      stopped_by=r.stopped_by, dt_auto=self.settings.dt is None,
                      controller_model=r.scenario.controller_model,
                      growth_rate=(float(r.growth_rate) if r.controller.state.size and math.isfinite(r.growth_rate)
                                   else None),  # (a pure law: the margin covers it)
                      warnings=list(r.warnings[-5:]), generation=self.generation, ticks=int(r.ticks),
                      task_end=float(r.goal_times[-1]) if self.task_running and r.goal_times else None)

    def real_time_factor(self) -> float:
        """Sim seconds per wall second over the last ~2 s (0 when paused)."""
        return 0.0 if self.paused else self.rtf.factor()

    def robot(self, name: str | None = None) -> Robot:
        """A cached Robot (with visuals) — the UI's scene uses its own clone (`RobotCache`)."""
        return self.robots.get(name)

    @property
    def cached_robots(self) -> list[str]:
        """Names of the robots kept loaded, least recently used first."""
        return self.robots.names

    def session_scenario(self) -> Scenario:
        """The scenario that replays what was run (task run + recorded events), or the
        current settings as a fresh task if nothing has been run."""
        with self._lock:
            if self.task_scenario is None:
                # A fresh task ends like a headless run, not after the live hold (an hour).
                return msgspec.structs.replace(self.settings.scenario(), hold_time=Scenario().hold_time)
            return msgspec.structs.replace(self.task_scenario, events=list(self.recorded),
                                           duration=max(float(self.runner.sim.t), self.runner.dt))

    # -- construction ----------------------------------------------------------------------
    def _new_runner(self, task: bool, scenario: Scenario | None = None) -> Runner:
        scenario = self.settings.scenario() if scenario is None else scenario
        # The full window down to dt = 0.125 ms (8 kHz); at 16 kHz the plots show the last half.
        capacity = int(math.ceil(self.window_s / 1.25e-4)) + 8
        runner = Runner(scenario, self.robot(scenario.robot), log_capacity=capacity, ring=True)
        # (made before the flags below change: a reader must not see task_running before its run)
        self._next_stream = self._new_stream(runner) if task else None
        # Freeze the resolved dt into the recorded scenario so the replay uses the same one.
        self.task_scenario = msgspec.structs.replace(scenario, dt=runner.dt, engine=runner.engine) if task else None
        self.recorded = []
        self.task_running = task
        if not task:
            runner.hold()
        self.generation += 1
        return runner

    def _new_stream(self, runner: Runner) -> LogStream:
        """An on-disk log for a task run, in a folder of its own under the loop's."""
        if self._stream_root is None:
            self._stream_root = tempfile.mkdtemp(prefix="kuka-lab-runs-")
        folder = tempfile.mkdtemp(prefix=f"run-{self.generation}-", dir=self._stream_root)
        return LogStream(folder, runner.log.n, runner.log.n_state)

    def _hand_over_rows(self) -> tuple[LogStream, dict[str, np.ndarray]] | None:
        """The rows logged since the last call, for the on-disk log (under the lock; `put`
        outside it: it may wait for the writer)."""
        log, stream = self.runner.log, self.stream
        if stream is None or self._streamed >= log.count:
            return None
        block = block_of(log, self._streamed, log.count)
        self._streamed = log.count
        return stream, block

    # -- what the command handlers use (sim thread; `loop_host.LoopHost`) ----------------------
    def notify(self, level: str, message: str) -> None:
        """A notification for the viewers (`on_event`); a failing UI callback is logged."""
        if self.on_event is not None:
            try:
                self.on_event(level, message)
            except Exception:  # a UI callback must never kill the sim thread
                self.errors.append(traceback.format_exc(limit=3))

    def record(self, event: AnyEvent, apply: bool = True) -> None:
        """Apply `event` to the run now, and record it when a task runs (the session replays it)."""
        if apply:
            self.runner.apply_event(event)
        if self.task_scenario is not None:
            self.recorded.append(event)
            if isinstance(event, ControllerEvent):  # (a re-run's log has the largest state of its controllers)
                self.session_state_size = max(self.session_state_size, self.runner.controller.state_size())

    def replace_runner(self, task: bool, scenario: Scenario | None = None) -> None:
        """A new run from the settings: a recorded task run, or (task=False) an idle hold;
        `scenario`: a task run of that scenario instead (a run continued from a replay)."""
        new = self._new_runner(task, scenario)
        stream, self._next_stream = self._next_stream, None
        with self._lock:  # (runner and stream swap together: an export never sees one without the other)
            self.runner = new
            old, self.stream, self._streamed = self.stream, stream, 0
            self.session_state_size = new.log.n_state
            self._run_started = time.perf_counter()
        if old is not None:
            old.retire()  # (deleted once no export holds it)
        self.rtf.clear()
        self._idle = True  # the new run's clock starts now

    def make_controller(self, name: str, gains: dict[str, Any]) -> Any:
        """A spare controller (built-in or user file) on the runner's models, for checks."""
        r = self.runner
        ctrl = make_any_controller(name, r.controller_robot, gains, self.settings.user_code, plant=r.robot)
        if isinstance(ctrl, UserController):
            ctrl.dt = r.dt
        return ctrl

    def reanchor(self) -> None:
        self._idle = True  # the wall-clock pacing restarts from the next cycle

    def _apply(self, cmd: AnyCommand) -> None:
        """Apply one command in the sim thread (`CommandHandlers`); what the running
        controller or robot refuses becomes a notification, and nothing changes."""
        try:
            self.handlers.apply(cmd)
        except COMMAND_ERRORS as exc:
            self.notify("error", str(exc))
            return
        if self.on_applied is not None:
            try:
                self.on_applied(cmd)
            except Exception:  # a UI callback must never kill the sim thread
                self.errors.append(traceback.format_exc(limit=3))

    def _advance(self, ticks: int) -> bool:
        """`ticks` control ticks under the lock (the native engine runs them as one block);
        False when the run stopped (diverged, or a user file failed): paused, and said why."""
        with self._lock:
            ok = self.runner.advance(ticks)
            rows = self._hand_over_rows()
        if not ok and self.runner.diverged is not None:  # (at once: readers see `diverged` already)
            self.paused = True
            self.notify("error", stop_message(self.runner, dt_auto=self.settings.dt is None))
        if rows is not None:  # (outside the lock: it may wait for the writer)
            rows[0].put(rows[1])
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
        self.handlers.auto_period.due()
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
        self.rtf.sample(wall, self.runner.sim.t)

    def _run(self) -> None:
        self.settings.gains.claim()  # from now on only this thread writes the gains (settings.OwnedGains)
        while not self._stop.is_set():
            try:
                wait = self._cycle()
            except Exception:  # never let the sim thread die: report, pause, carry on
                self.errors.append(traceback.format_exc(limit=5))
                self.paused = True
                self.notify("error", "internal error in the simulation thread (paused): "
                            + self.errors[-1].strip().splitlines()[-1])
                continue
            if wait > 0:
                self.mailbox.wake.wait(wait)
                self.mailbox.wake.clear()


__all__ = ["COMMAND_ERRORS", "ExportSnapshot", "Posted", "Settings", "SimLoop", "Status", "task_due_times"]
