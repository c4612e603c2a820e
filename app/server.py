"""`kuka-lab serve`: the viser dashboard — wiring of loop, scene, panel and plots.

Threads: the sim thread (`SimLoop`) owns the physics; viser runs its own server thread
and calls GUI callbacks on its thread pool (they only post commands); one UI thread here
reads snapshots and refreshes the scene (~`SCENE_HZ`), the status line and the plots
(~`PLOT_HZ`). A browser tab that closes only stops receiving; the loop never waits.
"""

from __future__ import annotations

import functools
import ipaddress
import logging
import socket
import sys
import threading
import time
import traceback
from dataclasses import dataclass, field

import numpy as np
import viser

from kuka_core.allocator import return_large_blocks
from kuka_core.ik import solve_ik
from kuka_core.robot import Robot, default_goals
from kuka_core.user_controller import UserCode, set_call_guard

from .loop import Settings, SimLoop
from .panel import ControlPanel
from .plots import LivePlots
from .push import unmovable_fraction
from .push_handle import PushHandle, push_offset
from .replay.replay import Replay
from .replay.sweep_view import OpenedSweep, SweepGrid, SweepView, open_any
from .scene import RobotScene
from .theme import GOAL_COLORS, apply_theme
from .ui_calls import UiCalls
from .user_code import UserFiles, Watchdog
from .world import set_initial_camera

SCENE_HZ = 40.0
PLOT_HZ = 10.0
log = logging.getLogger("kuka_lab.server")


class PortInUse(RuntimeError):
    """The requested port cannot be bound."""


def check_port(host: str, port: int) -> None:
    """Raise PortInUse with a sentence if (host, port) cannot be bound right now."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, port))
        except OSError as exc:
            raise PortInUse(f"port {port} on {host} is already in use or not available ({exc.strerror}); "
                            f"pick another with --port") from None


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass
class UiStats:
    """Measured UI rates (for the benchmark and the status)."""

    scene_frames: int = 0
    plot_frames: int = 0
    started: float = field(default_factory=time.perf_counter)
    errors: list[str] = field(default_factory=list)


class Dashboard:
    """The running dashboard: a viser server with scene, panel, plots and the sim loop."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8080, robot: str = "iiwa14",
                 settings: Settings | None = None, controller_files: list[str] | None = None) -> None:
        return_large_blocks()  # before the meshes are loaded (item 10 of issue 12; kuka_core/allocator.py)
        settings = settings or Settings(robot=robot)
        settings.robot = robot
        # The user's files (read and imported now: UserCodeError if one is broken); the first
        # is the initial controller. Every call into them is time-limited (an endless loop).
        self.user_files = UserFiles(list(controller_files or []))
        if self.user_files.files:
            set_call_guard(Watchdog().guard)
            settings.user_code = self.user_files.codes
            settings.controller = next(iter(self.user_files.files))
        self.loop = SimLoop(settings, on_event=self._on_loop_event)
        self.server = viser.ViserServer(host=host, port=port, verbose=False)
        self.host, self.port = host, self.server.get_port()
        apply_theme(self.server)
        set_initial_camera(self.server, position=(2.3, 1.8, 1.45), look_at=(0.3, 0.2, 0.6), fov_deg=50.0)
        self.stats = UiStats()
        self.ui = UiCalls(self.server, self.stats.errors)  # every call into viser from our threads
        self._ik_robot = self.loop.robot().clone()  # IK in GUI callbacks: own Data
        self.scene = RobotScene(self.server, self.loop.robot())
        self._default_goals = [list(map(float, g)) for g in settings.goals]  # what "Reset goals" restores
        self.goals = [self.scene.add_goal(f"goal {k + 1}", g, GOAL_COLORS[k % len(GOAL_COLORS)])
                      for k, g in enumerate(settings.goals)]
        for k, goal in enumerate(self.goals):
            goal.on_move(functools.partial(self._goal_moved, k))
        # The push spring: engaged from the first drag until Release (or Push off). While
        # not engaged the handle rides along next to the end effector with zero force.
        self.push = PushHandle(self.server.scene, "/push")
        self.push_handle = self.push.controls
        self._push_dragging = False
        self._push_engaged = False
        self._push_warned = False  # one "cannot move that way" notice per drag
        self._push_robot = self.loop.robot().clone()  # Jacobians on the UI thread: own Data
        self.push_handle.on_update(self.ui.callback(self._push_phase))

        self.plot_panel, self.plots = self._build_plot_panel(self.loop.robot())

        self.panel = ControlPanel(self.server, self.loop, self._export, self._change_robot, self.ui)
        self.loop.on_applied = self.panel.on_command_applied  # "Another viewer …" once a command took effect
        self.panel.push_release.on_click(self.ui.callback(lambda _e: self._release_push()))
        self.panel.push_enable.on_update(self.ui.callback(lambda _e: self._push_toggled()))
        self.panel.follow.on_update(self.ui.callback(lambda e: self._follow_toggled(e.client is not None)))
        goals_panel = self.panel.goals_panel
        goals_panel.on_submit(self._goal_typed)
        goals_panel.on_reset(self._reset_goals)
        for k, goal in enumerate(self.goals):
            goals_panel.show(k, goal.position, True)
        self.replay = Replay(self, self.panel.runs_tab, self.panel.notices, self.panel.status)  # the Runs tab
        self.panel.status_taken = lambda: self.replay.active
        self.sweeps: list[SweepView] = []  # sweeps opened with serve --open
        self.user_files.on_reload.append(self._user_code_reloaded)
        self.user_files.on_error.append(lambda label, message: self.panel.notify("error", message))
        self._last_force = np.zeros(3)
        self._generation = self.loop.generation
        self._stop = threading.Event()
        self._ui_thread = threading.Thread(target=self._ui_loop, name="kuka-lab-ui", daemon=True)
        self._robot_lock = threading.Lock()

    def _build_plot_panel(self, robot: Robot) -> tuple[viser.PanelHandle, LivePlots]:
        """The left-docked panel of live plots (rebuilt when the joint count changes)."""
        panel = self.server.gui.add_panel()
        with panel.add_tab("Live plots", viser.Icon.CHART_LINE):
            plots = LivePlots(self.server, robot.nq, robot.tau_max, joint_names=robot.joint_names)
        panel.dock_left()
        panel.set_width(440)
        return panel, plots

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self.loop.start()
        self._ui_thread.start()
        self.user_files.start()

    def stop(self) -> None:
        self._stop.set()
        self.user_files.stop()
        self.loop.stop()
        if self._ui_thread.is_alive():
            self._ui_thread.join(2.0)
        self.server.stop()

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}"

    # -- events from the loop and the GUI ------------------------------------------------------
    def _on_loop_event(self, level: str, message: str) -> None:
        self.panel.notify(level, message)

    def add_user_code(self, code: UserCode, gain_names: list[str]) -> None:
        """A controller's new code from Python (`kuka_lab.Lab`: a function, recorded as a
        module): as a file's reload, and a new label joins the dropdown."""
        self._user_code_reloaded(code, gain_names)

    def _user_code_reloaded(self, code: UserCode, gain_names: list[str]) -> None:
        """Watcher thread: a file's new version loaded; the sim thread switches to it, the
        panel rebuilds its gain widgets (GAINS may have changed)."""
        # The panel builds the widgets from its own copy of the files (the sim thread's settings
        # are the sim thread's: the command sets them there).
        self.loop.post("user_code", {"code": code, "gain_names": gain_names}, key=f"user_code:{code.label}")
        self.panel.user_code_changed(code)

    def _goal_moved(self, k: int, p: np.ndarray) -> None:
        """Gizmo callback (or a typed position): reachability by IK at once, then tell the
        sim thread. The command always carries every goal shown, so the next Run task runs
        them all from where they are now; with Follow on the arm also goes to goal k now."""
        if self.replay.active:  # the goals shown are the recording's: the paused live run keeps its own
            self.replay.redraw()
            return
        res = solve_ik(self._ik_robot, p, q_init=None, tol=1e-3, max_iters=100, restarts=2)
        self.goals[k].set_reachable(res.success, None if res.success else res.closest)
        self.panel.goals_panel.show(k, self.goals[k].position, res.success,
                                    None if res.success else float(np.linalg.norm(res.closest - p)))
        goals = [g.position.tolist() for g in self.goals]
        if self.panel.follow.value:
            self.loop.post("goals", {"goals": goals, "mode": "follow", "target": k, "segment_time": 1.0},
                           key="goals")
        else:
            self.loop.post("goals", {"goals": goals, "mode": "task"}, key="goals")

    def _goal_typed(self, k: int, p: np.ndarray) -> str | None:
        """A position typed into goal k's field: refused with a sentence when outside the
        workspace box, else applied like a drag. Returns the refusal or None."""
        box = self.goals[k].limits
        for axis, v, (lo, hi) in zip("xyz", p, box, strict=False):
            if not lo <= v <= hi:
                return (f"goal {k + 1} {axis} must be between {lo:.2f} and {hi:.2f} m "
                        f"(the arm's reach plus a margin, above the floor), got {v:g}")
        self.goals[k].position = p
        self._goal_moved(k, self.goals[k].position)
        return None

    def _reset_goals(self) -> None:
        """Put every goal back to its default: where the dashboard started (the arm's own
        task, `RobotSpec.goals`, unless it was given goals), after an arm switch that arm's."""
        for k, g in enumerate(self._default_goals[:len(self.goals)]):
            self.goals[k].position = g
            res = solve_ik(self._ik_robot, self.goals[k].position, q_init=None, tol=1e-3, max_iters=100, restarts=2)
            self.goals[k].set_reachable(res.success, None if res.success else res.closest)
            self.panel.goals_panel.show(k, self.goals[k].position, res.success,
                                        None if res.success else float(np.linalg.norm(res.closest - self.goals[k].position)))
        goals = [g.position.tolist() for g in self.goals]
        self.loop.post("goals", {"goals": goals, "mode": "task"}, key="goals")

    def _refresh_goals(self) -> None:
        """After a robot switch: reachability on the new arm, and the goals as the new
        workspace box left them (it may have moved a goal inside)."""
        for k, goal in enumerate(self.goals):
            res = solve_ik(self._ik_robot, goal.position, q_init=None, tol=1e-3, max_iters=100, restarts=2)
            goal.set_reachable(res.success, None if res.success else res.closest)
            self.panel.goals_panel.show(k, goal.position, res.success,
                                        None if res.success else float(np.linalg.norm(res.closest - goal.position)))
        self.loop.post("goals", {"goals": [g.position.tolist() for g in self.goals], "mode": "settings"}, key="goals")

    def _follow_toggled(self, by_user: bool) -> None:
        """Leaving Follow puts a running task back on its schedule (the goals not yet due,
        at their due times, from where the goals are now)."""
        if by_user and not self.panel.follow.value:
            goals = [g.position.tolist() for g in self.goals]
            self.loop.post("goals", {"goals": goals, "mode": "restore"}, key="goals")

    # -- the push spring -----------------------------------------------------------------------
    def _push_phase(self, event: viser.TransformControlsEvent) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self._push_dragging = True
            self._push_engaged = True
            self._push_warned = False
        elif phase == "end":
            self._push_dragging = False
        elif self.panel.push_enable.value:
            self._push_engaged = True  # an update without a start (a scripted move) engages too

    def _push_toggled(self) -> None:
        on = bool(self.panel.push_enable.value)
        self._release_push()
        self.push.visible = on

    def _park_push_handle(self, x: np.ndarray) -> None:
        """Put the handle next to the end effector `x`, clear of every goal (zero force)."""
        self.push.offset = push_offset(x, [g.position for g in self.goals])
        target = x + self.push.offset
        if np.linalg.norm(self.push.position - target) > 1e-3:  # a resting arm sends nothing
            self.push.position = target

    def _release_push(self) -> None:
        """Release: no spring (zero force), the handle back next to the end effector."""
        self._push_engaged = False
        self._push_dragging = False
        self._last_force = np.zeros(3)
        self.loop.post("force", {"force": [0.0, 0.0, 0.0]}, key="force")
        self.scene.set_force(None, None)
        snap = self.loop.snapshot()
        if snap is not None:
            self._park_push_handle(np.asarray(snap["x"], dtype=float))
        self.push.set_tether(None)

    def _change_robot(self, name: str, viewer: int | None = None) -> None:
        self.loop.post("robot", {"name": name}, viewer=viewer)

    def _export(self, client: viser.ClientHandle | None) -> None:
        """One tab's export, on its own thread (`export_job`): the task run's on-disk log as a
        zip download, with a progress notification in that tab; every tab that asks gets its file."""
        from .export_job import start_export

        start_export(self, client)

    # -- UI thread ---------------------------------------------------------------------------
    def _rebuild_for_robot(self) -> None:
        robot = self.loop.robot()
        self._ik_robot = robot.clone()
        self._push_robot = robot.clone()
        self.scene.set_robot(robot)
        self.scene.trail.clear()
        # Goals the user has not moved become the new arm's own default task (another arm's
        # may be out of its reach); moved ones stay where the user put them.
        untouched = all(np.allclose(g.position, d) for g, d in zip(self.goals, self._default_goals, strict=False))
        self._default_goals = default_goals(robot.name)
        if untouched:
            for goal, g in zip(self.goals, self._default_goals, strict=False):
                goal.position = np.asarray(g, dtype=float)
        self._refresh_goals()
        self.plot_panel.remove()
        self.plot_panel, self.plots = self._build_plot_panel(robot)
        self.panel.rebuild_for_robot(robot.name)

    def _update_push(self, snap: dict[str, np.ndarray]) -> None:
        """The spring force f = k·(anchor − x) [N], anchor = handle − offset, while engaged;
        otherwise the handle follows the end effector with no force."""
        if not self.panel.push_enable.value:
            return
        x = np.asarray(snap["x"], dtype=float)
        if not self._push_engaged:
            self._park_push_handle(x)
            self.push.set_tether(None)
            return
        k = float(self.panel.push_stiffness.value)
        force = k * (self.push.anchor() - x)
        if np.linalg.norm(force - self._last_force) > 0.05:
            self._last_force = force
            self.loop.post("force", {"force": force.tolist()}, key="force")
        self.scene.set_force(x, force)
        self.push.set_tether(x)
        self._warn_if_unmovable(snap["q"], force)

    def _warn_if_unmovable(self, q: np.ndarray, force: np.ndarray) -> None:
        """Say so once per drag when most of the push acts along a direction the end
        effector cannot move in at this pose (a singular direction of J_pos): there the
        joints feel no torque τ = Jᵀf and nothing happens."""
        magnitude = float(np.linalg.norm(force))
        if self._push_warned or magnitude < 1.0:  # < 1 N: still settling on the handle
            return
        J = self._push_robot.position_jacobian(np.asarray(q, dtype=float))
        stuck = unmovable_fraction(J, force)
        if stuck > 0.7:
            self._push_warned = True
            d = force / magnitude
            self.panel.notify(
                "warning",
                f"The arm cannot move its end effector along this push ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}) "
                f"at this pose: {100 * stuck:.0f} % of the force acts along a singular direction, where the "
                "joints feel no torque. Push sideways, or move the arm out of the stretched pose first.")

    def _ui_loop(self) -> None:
        """The UI refresh thread: reads the loop's newest rows at its own rates and hands the
        writes to viser's event loop (`UiCalls.latest`: a frame not shown yet is replaced by
        the newer one, never queued behind it)."""
        next_plot = 0.0
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                if self.replay.active:  # a recorded run is shown: the live one is paused, not drawn
                    self.replay.tick()
                    self._stop.wait(1.0 / SCENE_HZ)
                    continue
                if self.loop.generation != self._generation:
                    self._generation = self.loop.generation
                    if self.scene.robot.name != self.loop.settings.robot:
                        self.ui.call(self._rebuild_for_robot)
                    self.ui.call(self.scene.trail.clear)
                snap = self.loop.snapshot()
                if snap is not None and np.all(np.isfinite(snap["q"])):
                    self.ui.latest("scene", functools.partial(self._show_frame, snap))
                if t0 >= next_plot:
                    # From the due time, not from now: frames come every 1/SCENE_HZ, so
                    # "now + period" rounds every interval up and the rate drops to ~9 Hz.
                    next_plot = max(next_plot + 1.0 / PLOT_HZ, t0)
                    self.panel.update_status(self.loop.status())
                    window = self.loop.window()
                    self.ui.latest("plots", functools.partial(self._show_plots, window))
                    self.stats.plot_frames += 1
            except Exception:
                self.stats.errors.append(traceback.format_exc(limit=4))
                log.exception("UI refresh failed")
            elapsed = time.perf_counter() - t0
            self._stop.wait(max(0.0, 1.0 / SCENE_HZ - elapsed))

    def _show_plots(self, window: dict[str, np.ndarray]) -> None:
        """The plots from a log window (viser's event loop); a window of the arm being
        replaced is dropped (its plots may already be gone, or have another joint count)."""
        robot = self.scene.robot
        if robot.name != self.loop.settings.robot or (window and window["q"].shape[1] != robot.nq) or self.replay.active:
            return
        if not self.replay.draw_live_plots(window):  # (with references: dashed beside the live traces)
            self.plots.update(window)

    def _show_frame(self, snap: dict[str, np.ndarray]) -> None:
        """One scene frame from the newest row (viser's event loop)."""
        if self.scene.robot.name != self.loop.settings.robot or self.replay.active:
            return  # the arm is being replaced (this row is the new arm's), or a replay took over
        with self.server.atomic():
            self.scene.set_q(snap["q"])
            self.scene.set_desired(snap["x_des"])
            self.scene.trail.append(snap["x"])
            self.replay.follow_live(float(snap["t"]))  # the references' ghost arms at the live time
        self._update_push(snap)
        self.stats.scene_frames += 1


def serve(host: str = "127.0.0.1", port: int = 8080, robot: str = "iiwa14", run_seconds: float | None = None,
          controller_files: list[str] | None = None, open_paths: list[str] | None = None) -> int:
    """Start the dashboard and block until Ctrl-C (or `run_seconds`). Returns an exit code.

    `open_paths`: recorded runs and sweeps' results folders opened first (RunFileError before
    the server starts); the last run is replayed, each sweep is shown (`app/replay`)."""
    check_port(host, port)
    opened = [open_any(p) for p in open_paths or []]
    for item in opened:  # (a sweep without two numeric axes is refused now, not in the browser)
        if isinstance(item, OpenedSweep):
            SweepGrid.build(item)
    dash = Dashboard(host, port, robot, controller_files=controller_files)
    dash.start()
    for run in opened:
        if isinstance(run, OpenedSweep):
            dash.sweeps.append(SweepView(dash, run))
            print(f"  opened the sweep {run.path} ({len(run.rows)} runs): its heatmap is in the Replay tab",
                  flush=True)
            continue
        dash.replay.open_run(run)
        print(f"  opened {run.name} ({run.label} on {run.session.scenario.robot}, {len(run.log)} rows): "
              f"replaying it (Replay tab; Back to live returns)", flush=True)
        for w in run.warnings:  # (what an upload shows as a warning card: no tab is open yet)
            print(f"kuka-lab: warning: {run.name}: {w}", file=sys.stderr, flush=True)
    print(f"kuka-lab dashboard: {dash.url}   (robot {robot}; Ctrl-C to stop)", flush=True)
    for label, f in dash.user_files.files.items():
        print(f"  your controller {label}: {f.path} (reloads when you save it)", flush=True)
    if not is_loopback(host):
        print(f"warning: serving on {host}, reachable from other machines on your network; "
              f"there is no authentication", file=sys.stderr, flush=True)
    try:
        if run_seconds is None:
            while True:
                time.sleep(3600)
        else:
            time.sleep(run_seconds)
    except KeyboardInterrupt:
        pass
    finally:
        dash.stop()
    return 0
