"""The dashboard's replay mode: a recorded run drives the scene, the plots and the status line.

Opening a run (`open_path` from `serve --open`, or the Replay tab's upload) reads it from its
files (`kuka_core.runs.open_run`) and enters replay: the live loop is paused (a command, as
the Pause button posts; "Back to live" resumes it unless it was paused before), the goals
shown are saved, and from then on the UI thread (`tick`) moves the replay clock and shows
the recorded moment (`moment.Recording.at`): the arm from the logged q, the goals and the
push from the run's events, the trail from the logged x, the status line "replay of
<name>". Nothing is simulated and no code runs. References (`compare.References`) pinned
from the replayed run (or from the live run: its session re-run headlessly, as Export does)
get a ghost arm at the same time and dashed traces; the table compares their metrics.

Threads: widget callbacks run on viser's event loop (`UiCalls.callback`); `tick` runs on the
dashboard's UI thread and hands every viser write to `UiCalls`; opening and live pins run on
a worker thread. `_lock` guards the clock and the references between them.
"""

from __future__ import annotations

import contextlib
import functools
import tempfile
import threading
import time
import traceback
from pathlib import Path
from typing import Any, Protocol

import msgspec
import numpy as np
import viser

from kuka_core.continuation import Continuation, continue_from
from kuka_core.robot import Robot, load_robot
from kuka_core.runs import OpenedRun, RunFileError, open_run
from kuka_core.scenario import Scenario

from ..goal_handle import GoalHandle
from ..loop import SimLoop
from ..notices import Notices
from ..plots import LivePlots
from ..scene import RobotScene
from ..status_view import rows_html
from ..ui_calls import UiCalls
from .clock import ReplayClock
from .compare import References, comparison_rows, table_html
from .event_list import EventRow, event_rows
from .ghost import GHOST_COLORS, GhostArm
from .moment import Moment, Recording
from .plots import ComparePlots, recording_window
from .runs_tab import SPEED_LABELS, RunsTab
from .upload import UPLOAD_CAP_BYTES, open_uploaded, refuse_oversize

PLOT_EVERY_S = 0.1  # the plots' cursor and the status line at 10 Hz; the arm at the UI thread's rate
MAX_EVENTS_LISTED = 40
LIVE_COLUMN_EVERY_S = 1.0  # how often the live run is checked for a finished task (the table's live column)
LIVE_HOLD_S = 3600.0  # a continued live run holds its last goal this long (as `Settings.scenario`'s live run)


class Host(Protocol):
    """What the replay uses of the dashboard (`server.Dashboard`)."""

    server: viser.ViserServer
    ui: UiCalls
    loop: SimLoop
    scene: RobotScene
    goals: list[GoalHandle]
    plots: LivePlots


class Replay:
    """The Replay tab and the replay mode of the dashboard `host` (see the module docstring)."""

    def __init__(self, host: Host, tab: Any, notices: Notices, status: viser.GuiHtmlHandle,
                 cap: int = UPLOAD_CAP_BYTES) -> None:
        self.host, self.notices, self.status, self.cap = host, notices, status, cap
        self.ui = host.ui
        with tab:
            self.tab = RunsTab(host.server.gui, cap)
        self.runs: list[Recording] = []
        self.current: Recording | None = None
        self.clock: ReplayClock | None = None
        self.refs = References()
        self.ghosts: list[GhostArm] = []
        self.active = False
        self._lock = threading.RLock()
        self._was_paused = False
        self._live_goals: list[np.ndarray] = []
        self._last_tick = time.perf_counter()
        self._next_plot = 0.0
        self._dirty = True
        self._events: list[EventRow] = []
        self._compare: ComparePlots | None = None
        self._robots: dict[str, Robot] = {}  # arms of recorded runs other than the live one
        self._windows: dict[int, dict[str, np.ndarray]] = {}  # id(recording) → its thinned log for the charts
        self.frames_shown = 0  # scene frames drawn in replay (the benchmark's count)
        # The live task re-run for the table's own column (`_live_column`): (loop generation, run).
        self._live_rec: tuple[int, Recording] | None = None
        self._live_pending = -1  # the generation a worker is re-running (no second one for it)
        self._next_live_check = 0.0
        self._wire()

    # -- wiring ------------------------------------------------------------------------------
    def _wire(self) -> None:
        tab, on = self.tab, self.ui.callback
        refuse_oversize(self.host.server, tab.upload, lambda: self.cap, self._refuse_upload)
        tab.upload.on_upload(on(self._uploaded))
        tab.play.on_click(on(lambda e: self.toggle_play()))
        tab.time.on_update(on(lambda e: self.seek(float(tab.time.value)) if e.client is not None else None))
        tab.speed.on_update(on(lambda e: self.set_speed(SPEED_LABELS[tab.speed.value])))
        tab.steps.on_click(on(lambda e: self.step(-1 if e.target.value.startswith("◀") else 1)))
        tab.back_to_live.on_click(on(lambda e: self.back_to_live()))
        tab.continue_here.on_click(on(lambda e: self.continue_here(e.client)))
        tab.opened.on_update(on(lambda e: self._choose(tab.opened.value) if e.client is not None else None))
        tab.pin.on_click(on(lambda e: self.pin(e.client)))
        for k, button in enumerate(tab.clear):
            button.on_click(on(functools.partial(lambda k, e: self.unpin(k), k)))

    # -- opening -----------------------------------------------------------------------------
    def open_path(self, path: str | Path) -> Recording:
        """Open the run at `path` (a zip, a run folder, a session file) and replay it;
        RunFileError with one sentence when it cannot be opened (nothing changes then)."""
        return self.open_run(open_run(path))

    def open_run(self, run: OpenedRun) -> Recording:
        """Replay an already opened run (from Python)."""
        rec = Recording(run)
        self.preload(run.scenario.robot)
        self.ui.call(self._add_and_enter, rec)
        return rec

    def _refuse_upload(self, client_id: int, sentence: str) -> None:
        client = self.host.server.get_clients().get(client_id)
        self.notices.tell(client, "error", sentence)

    def _uploaded(self, e: viser.GuiEvent[viser.GuiUploadButtonHandle]) -> None:
        """The upload arrived (viser's event loop): open it on a worker thread."""
        f = self.tab.upload.value
        client = e.client

        def work() -> None:
            try:
                rec = Recording(open_uploaded(f.name, f.content, self.cap))
                self.preload(rec.run.scenario.robot)
            except RunFileError as exc:
                self.notices.tell(client, "error", f"Cannot open {f.name}: {exc}")
                return
            except Exception as exc:  # a bug must not take the server down; say it
                self.host.ui.errors.append(traceback.format_exc(limit=4))
                self.notices.tell(client, "error", f"Cannot open {f.name}: internal error ({exc})")
                return
            self.ui.call(self._add_and_enter, rec)
            for w in rec.run.warnings:
                self.notices.tell(client, "warning", f"{rec.name}: {w}")
        threading.Thread(target=work, name="kuka-lab-open", daemon=True).start()

    def _add_and_enter(self, rec: Recording) -> None:
        self.runs.append(rec)
        names = tuple(self._names())
        self.tab.opened.options = names
        self.tab.opened.value = names[-1]  # type: ignore[misc]
        self.tab.opened.visible = len(names) > 1
        self.enter(rec)

    def _names(self) -> list[str]:
        return [f"{k + 1}: {r.name}" for k, r in enumerate(self.runs)]

    def _choose(self, label: str) -> None:
        names = self._names()
        if label in names:
            self.enter(self.runs[names.index(label)])

    # -- replay mode (viser's event loop) --------------------------------------------------------
    def enter(self, rec: Recording) -> None:
        """Show `rec` from its start, paused; the live run pauses (not lost)."""
        with self._lock:
            if not self.active:
                self._was_paused = bool(self.host.loop.paused)
                self.host.loop.post("pause")
                self._live_goals = [g.position for g in self.host.goals]
            self.active = True
            self.current = rec
            self.clock = ReplayClock(rec.t)
            self._events = event_rows(rec.run.scenario, rec.t)
            self._dirty = True
        robot = self._robot(rec.run.scenario.robot)
        if self.host.scene.robot.name != robot.name:
            self.host.scene.set_robot(robot)
        self.host.scene.trail.clear()
        tab = self.tab
        tab.set_replaying(True)
        tab.time.max = max(rec.duration, 1e-3)
        tab.time.value = 0.0  # type: ignore[misc]
        tab.play.label = "Play"
        tab.title.content = (f"<small><b>replay of {rec.name}</b>: {rec.run.label} on {rec.run.scenario.robot}, "
                             f"{rec.duration:.3f} s, {len(rec.t)} rows</small>")
        tab.events.content = self._events_html()
        tab.table.content = table_html(comparison_rows(rec.run, self.refs))
        self._show(force=True)

    def back_to_live(self, resume: bool = True, live_goals: bool = True) -> None:
        """Leave the replay: the live run's arm, goals and plots back; it resumes unless it
        was paused before the replay. (`resume`, `live_goals` False: *Continue from here*, whose
        command starts the run and whose goals are the replayed ones.)"""
        with self._lock:
            if not self.active:
                return
            self.active = False
            self.current, self.clock = None, None
        live = self.host.loop.robot()
        if self.host.scene.robot.name != live.name:
            self.host.scene.set_robot(live)
        for g, p in zip(self.host.goals, self._live_goals if live_goals else [], strict=False):
            g.position = p
        self.host.scene.trail.clear()
        self.host.scene.set_force(None, None)
        if not self.refs.items and self._compare is not None:
            self._compare.restore_live()
        tab = self.tab
        tab.set_replaying(False)
        tab.play.label = "Play"
        tab.title.content = "<small>Live run (no replay).</small>"
        tab.events.content = "<small>No events.</small>"
        tab.table.content = table_html(comparison_rows(self._live_run(), self.refs))
        if resume and not self._was_paused:
            self.host.loop.post("resume")

    def continue_here(self, client: viser.ClientHandle | None = None) -> Continuation | None:
        """*Continue from here* (viser's event loop): a live run from the replayed row, its q,
        q̇ and law state and the settings in force at that tick (`kuka_core.continuation`),
        posted as a "continue" command; the replay ends. Refused with one sentence for a run
        that embeds user code (`serve` has no --allow-code: embedded code is never run) or of
        another arm than the live one. Returns the continuation (None: refused)."""
        with self._lock:
            rec, clock = self.current, self.clock
            if rec is None or clock is None:
                return None
            row = rec.row_at(clock.time)
        scenario, live = rec.run.scenario, self.host.loop.settings.robot
        if scenario.embedded_code():
            self.notices.tell(client, "warning", f"{rec.name} embeds a user's controller code, which kuka-lab serve "
                                                 "never runs: it can be replayed, not continued.")
            return None
        if scenario.robot != live:
            self.notices.tell(client, "warning", f"{rec.name} was recorded on {scenario.robot} and the live arm is "
                                                 f"{live}: choose {scenario.robot} in the panel, then continue.")
            return None
        try:
            cont = continue_from(scenario, rec.run.log, row, hold_time=LIVE_HOLD_S)
        except ValueError as exc:
            self.notices.tell(client, "error", f"Cannot continue {rec.name}: {exc}")
            return None
        s = cont.scenario
        self.host.loop.post("continue", msgspec.to_builtins(s), viewer=None if client is None else client.client_id)
        self.back_to_live(resume=False, live_goals=False)
        restored = ["q", "q̇"] + (["the law's state"] if s.state0 else []) + [
            f"the controller ({s.controller}) and its gains", "the switches", "the control period"] + (
            ["the push in force"] if s.events else []) + [f"the {len(s.goals)} goal(s) not yet due"]
        self.notices.tell(client, "info", f"Continuing {rec.name} live from t = {cont.t:.3f} s (row {row}): "
                                          f"{', '.join(restored)} restored. Not restored: "
                                          f"{'; '.join(cont.not_restored)}.")
        return cont

    def toggle_play(self) -> None:
        with self._lock:
            if self.clock is None:
                return
            if self.clock.playing:
                self.clock.pause()
            else:
                self.clock.play()
            self._last_tick = time.perf_counter()
            playing = self.clock.playing
        self.tab.play.label = "Pause" if playing else "Play"
        self._dirty = True
        self._next_plot = 0.0  # (the status and cursor now, not at the next 10 Hz slot: paused, none may come)

    def seek(self, t: float) -> None:
        """Go to `t` [s] of the replayed run (viser's event loop; the slider follows a seek
        made from Python: its own callback ignores writes without a client)."""
        with self._lock:
            if self.clock is None:
                return
            t = self.clock.seek(t)
            self._dirty = True
            self._next_plot = 0.0
        self.tab.time.value = round(t, 3)  # type: ignore[misc]

    def step(self, n: int) -> None:
        with self._lock:
            if self.clock is None:
                return
            t = self.clock.step(n)
            self._dirty = True
            self._next_plot = 0.0
        self.tab.play.label = "Play"
        self.tab.time.value = round(t, 3)  # type: ignore[misc]

    def redraw(self) -> None:
        """Show the replayed moment again at the next frame (a goal gizmo was dragged: the
        recording's goals go back)."""
        self._dirty = True

    def set_speed(self, speed: float) -> None:
        with self._lock:
            if self.clock is not None:
                self.clock.set_speed(speed)

    # -- the UI thread ---------------------------------------------------------------------------
    def tick(self) -> None:
        """One pass of the UI thread while replaying: advance the clock, show the moment."""
        now = time.perf_counter()
        with self._lock:
            clock = self.clock
            if clock is None:
                return
            wall, self._last_tick = now - self._last_tick, now
            before = clock.time
            clock.advance(wall)
            moved = clock.time != before or self._dirty
            ended = before != clock.time and not clock.playing
            if ended:
                self._next_plot = 0.0  # (the status says paused now: no refresh comes while paused)
        if moved:
            self.ui.latest("replay-scene", self._show)
        if ended:
            self.ui.call(setattr, self.tab.play, "label", "Play")

    def follow_live(self, t: float) -> None:
        """Live (viser's event loop): the ghosts at the live run's time `t` [s]."""
        for ghost, rec in zip(self.ghosts, self.refs.items, strict=False):
            ghost.set_q(rec.q[rec.row_at(t)])  # (the row only: this runs at the scene rate beside the sim thread)
        now = time.perf_counter()
        if self.refs.items and now >= self._next_live_check:
            self._next_live_check = now + LIVE_COLUMN_EVERY_S
            self._live_column()

    def _live_run(self) -> OpenedRun | None:
        """The live task as the table's current column, when it finished and was re-run (`_live_column`)."""
        live = self._live_rec
        return live[1].run if live is not None and live[0] == self.host.loop.generation else None

    def _live_column(self) -> None:
        """Live, with references pinned: once the task has finished (its last goal due plus a
        headless run's hold time, `Scenario.hold_time`), its session is re-run headlessly on a
        worker (as Pin does: bit for bit the live run) and becomes the table's current column,
        with the references' differences to it. Once per run (loop generation)."""
        loop = self.host.loop
        st = loop.status()
        if (self.active or not st.task_running or st.task_end is None or st.generation == self._live_pending
                or st.t < st.task_end + Scenario().hold_time):
            return
        self._live_pending = generation = st.generation

        def work() -> None:
            try:
                rec = Recording(live_run(loop))
            except Exception as exc:  # say it in the table's place; the server stays up
                self.host.ui.errors.append(traceback.format_exc(limit=4))
                loop.notify("error", f"Cannot add the live run to the comparison table: {exc}")
                return
            self.ui.call(self._set_live_column, generation, rec)
        threading.Thread(target=work, name="kuka-lab-live-column", daemon=True).start()

    def _set_live_column(self, generation: int, rec: Recording) -> None:
        if generation != self.host.loop.generation:  # (another run started meanwhile)
            return
        self._live_rec = (generation, rec)
        if not self.active:
            self.tab.table.content = table_html(comparison_rows(rec.run, self.refs))

    def draw_live_plots(self, window: dict[str, np.ndarray]) -> bool:
        """Live plots with the references beside them (viser's event loop); False when
        there is no reference (the live charts draw themselves)."""
        if not self.refs.items:
            return False
        self._compare_plots().draw(window, list(zip(self.refs.labels(), self.refs.items, strict=True)), None)
        return True

    def _compare_plots(self) -> ComparePlots:
        if self._compare is None or self._compare.plots is not self.host.plots:  # (rebuilt on a robot switch)
            self._compare = ComparePlots(self.host.plots)
        return self._compare

    def _show(self, force: bool = False) -> None:
        """The replayed moment in the scene; every PLOT_EVERY_S also the plots and the status
        (viser's event loop)."""
        with self._lock:
            if self.clock is None or self.current is None:
                return
            rec, t, playing, speed = self.current, self.clock.time, self.clock.playing, self.clock.speed
            self._dirty = False
        m = rec.at(t)
        scene = self.host.scene
        with self.host.server.atomic():
            scene.set_q(m.q)
            scene.set_desired(m.x_des)
            scene.set_force(m.x if m.force is not None else None, m.force)
            for g, p in zip(self.host.goals, m.goals, strict=False):
                if not np.allclose(g.position, p):
                    g.position = p
            for ghost, ref in zip(self.ghosts, self.refs.items, strict=False):
                ghost.set_q(ref.q[ref.row_at(t)])
        self._show_trail(m)
        if playing:
            self.tab.time.value = round(m.t, 3)  # type: ignore[misc]
        self.frames_shown += 1
        now = time.perf_counter()
        if force or now >= self._next_plot:
            self._next_plot = now + PLOT_EVERY_S
            self.status.content = rows_html(self._status_rows(rec, m, playing, speed))
            if self.host.plots.arm.tau_max.shape[0] == rec.q.shape[1]:
                refs = list(zip(self.refs.labels(), self.refs.items, strict=True))
                self._compare_plots().draw(self._window(rec), refs, m.t)

    def _window(self, rec: Recording) -> dict[str, np.ndarray]:
        w = self._windows.get(id(rec))
        if w is None:
            w = self._windows[id(rec)] = recording_window(rec)
        return w

    def _show_trail(self, m: Moment) -> None:
        self.host.scene.trail.set_points(m.trail)

    def _status_rows(self, rec: Recording, m: Moment, playing: bool, speed: float) -> list[str]:
        run = rec.run
        state = f"playing {speed:g}×" if playing else "paused"
        if m.margin is None:
            margin = "<b>stability margin</b> —"
        elif m.margin_from_log:
            margin = f"<b>stability margin</b> {m.margin:.2f} at this moment (from the log)"
        else:
            margin = f"<b>stability margin</b> — here; the run's largest was {m.margin:.2f} (run.json)"
        last = [e for e in self._events if e.t <= m.t + 1e-12]
        event = (f"<b>last event</b> t = {last[-1].t:.3f} s {last[-1].kind}: {last[-1].text}" if last
                 else "<b>last event</b> none yet")
        ending = "complete" if run.stopped_at_s is None else f"stopped at {run.stopped_at_s:.3f} s"
        return [f"<b>t</b> {m.t:7.3f} s of {rec.duration:.3f} s &nbsp; <b>replay of {rec.name}</b> ({state})",
                (f"<b>{run.label}</b> @ {1.0 / run.dt:,.0f} Hz on {run.scenario.robot} · recorded, {ending}; "
                 "nothing is re-simulated"),
                margin, event,
                f"live run paused{' (it was already)' if self._was_paused else ''}: <i>Back to live</i> in Replay"]

    def _events_html(self) -> str:
        import html

        if not self._events:
            return "<small>No events in this run.</small>"
        rows = "".join(f"<tr><td style='padding:0 4px'>{e.t:.3f}</td><td style='padding:0 4px'>{html.escape(e.kind)}"
                       f"</td><td style='padding:0 4px'>{html.escape(e.text)}</td></tr>"
                       for e in self._events[:MAX_EVENTS_LISTED])
        more = (f"<div>… and {len(self._events) - MAX_EVENTS_LISTED} more</div>"
                if len(self._events) > MAX_EVENTS_LISTED else "")
        return ("<div data-testid='kuka-events' style='font-size:11px;max-height:12em;overflow-y:auto'>"
                f"<table><tr><th>t [s]</th><th>event</th><th>values</th></tr>{rows}</table>{more}</div>")

    # -- references --------------------------------------------------------------------------------
    def pin(self, client: viser.ClientHandle | None = None) -> None:
        """Pin the run shown as a reference: the replayed one at once; the live one from its
        session re-run headlessly on a worker thread (what Export does)."""
        with self._lock:
            rec = self.current if self.active else None
        if rec is not None:
            self._add_reference(rec, client)
            return
        loop = self.host.loop
        if loop.task_scenario is None:
            self.notices.tell(client, "warning", "The live run has no task to pin yet: press Run task first "
                                                 "(or open a recorded run).")
            return
        self.notices.tell(client, "info", "Pinning the live run: its session is re-run headlessly…")

        def work() -> None:
            try:
                rec = Recording(live_run(loop))
                self.preload(rec.run.scenario.robot)
            except Exception as exc:  # say it; the server stays up
                self.host.ui.errors.append(traceback.format_exc(limit=4))
                self.notices.tell(client, "error", f"Cannot pin the live run: {exc}")
                return
            self.ui.call(self._add_reference, rec, client)
        threading.Thread(target=work, name="kuka-lab-pin", daemon=True).start()

    def _add_reference(self, rec: Recording, client: viser.ClientHandle | None) -> None:
        with self._lock:
            try:
                k = self.refs.add(rec)
            except ValueError as exc:
                self.notices.tell(client, "warning", str(exc))
                return
        ghost = GhostArm(self.host.server.scene, self._robot(rec.run.scenario.robot), f"/ghost_{k + 1}",
                         GHOST_COLORS[k % len(GHOST_COLORS)])
        t = self.clock.time if self.clock is not None else 0.0
        ghost.set_q(rec.at(t).q)
        self.ghosts.append(ghost)
        self._refs_changed()

    def unpin(self, index: int) -> None:
        """Clear reference `index` (0-based): its ghost, traces and column go."""
        with self._lock:
            if self.refs.remove(index) is None:
                return
            ghost = self.ghosts.pop(index)
        ghost.remove()
        # The ghosts' roots follow the references' order (ghost k is /ghost_{k+1}'s colour no more: fine).
        if not self.refs.items and not self.active and self._compare is not None:
            self._compare.restore_live()
        self._refs_changed()

    def _refs_changed(self) -> None:
        labels = self.refs.labels()
        for k, button in enumerate(self.tab.clear):
            button.visible = k < len(labels)
            if k < len(labels):
                button.label = f"Clear {labels[k]}"
        self.tab.table.content = table_html(comparison_rows(self.current.run if self.current else self._live_run(),
                                                            self.refs))
        self._dirty = True
        if self.active:
            self._next_plot = 0.0
            self._show(force=True)

    def _robot(self, name: str) -> Robot:
        """The arm (with meshes) of a recorded run: the live one from the loop's cache, another
        one from the replay's own (`preload`: loaded on the worker, not on viser's loop)."""
        if name == self.host.loop.settings.robot:
            return self.host.loop.robot()
        robot = self._robots.get(name)
        if robot is None:
            robot = self._robots[name] = load_robot(name)
        return robot

    def preload(self, name: str) -> None:
        """Load another robot's meshes now (a worker thread: seconds for some arms)."""
        if name != self.host.loop.settings.robot and name not in self._robots:
            self._robots[name] = load_robot(name)

    def stop(self) -> None:
        for ghost in self.ghosts:
            with contextlib.suppress(Exception):
                ghost.remove()


def live_run(loop: SimLoop) -> OpenedRun:
    """The live session as a recorded run: its scenario re-run headlessly (bit for bit the
    live run, as Export does), its files written to a temporary folder and opened."""
    from kuka_core.export import write_run
    from kuka_core.runner import Runner

    result = Runner(loop.session_scenario()).run()
    with tempfile.TemporaryDirectory(prefix="kuka-lab-pin-") as folder:
        out = Path(folder) / "live"
        write_run(result, out, replay=False)
        run = open_run(out)
    run.name = f"live {time.strftime('%H:%M:%S')}"
    return run


__all__ = ["Host", "Replay", "live_run"]
