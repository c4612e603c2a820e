"""`kuka-lab serve`: the viser dashboard — wiring of loop, scene, panel and plots.

Threads: the sim thread (`SimLoop`) owns the physics; viser runs its own server thread
and calls GUI callbacks on its thread pool (they only post commands); one UI thread here
reads snapshots and refreshes the scene (~`SCENE_HZ`), the status line and the plots
(~`PLOT_HZ`). A browser tab that closes only stops receiving; the loop never waits.
"""

from __future__ import annotations

import io
import ipaddress
import logging
import socket
import sys
import threading
import time
import traceback
import zipfile
from dataclasses import dataclass, field

import numpy as np
import viser

from kuka_core.ik import solve_ik
from kuka_core.robot import Robot
from kuka_core.user_controller import UserCode, set_call_guard

from .loop import Settings, SimLoop
from .panel import ControlPanel
from .plots import LivePlots
from .scene import RobotScene, set_initial_camera
from .theme import GOAL_COLORS, apply_theme
from .user_code import UserFiles, Watchdog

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
        self._ik_robot = self.loop.robot().clone()  # IK in GUI callbacks: own Data
        self.scene = RobotScene(self.server, self.loop.robot())
        self.goals = [self.scene.add_goal(f"goal {k + 1}", g, GOAL_COLORS[k % len(GOAL_COLORS)])
                      for k, g in enumerate(settings.goals)]
        for k, goal in enumerate(self.goals):
            goal.on_move(lambda p, k=k: self._goal_moved(k, p))
        self.push_handle = self.server.scene.add_transform_controls(
            "/push", scale=0.12, disable_rotations=True, visible=False, position=(0.0, 0.0, 1.301))
        self._push_dragging = False
        self.push_handle.on_update(self._push_phase)

        self.plot_panel, self.plots = self._build_plot_panel(self.loop.robot())

        self.panel = ControlPanel(self.server, self.loop, self._export, self._change_robot)
        self.panel.push_release.on_click(lambda _e: self._release_push())
        self.panel.push_enable.on_update(lambda _e: self._push_toggled())
        self.user_files.on_reload.append(self._user_code_reloaded)
        self.user_files.on_error.append(lambda label, message: self.panel.notify("error", message))
        self._last_force = np.zeros(3)
        self._generation = self.loop.generation
        self._stop = threading.Event()
        self._ui_thread = threading.Thread(target=self._ui_loop, name="kuka-lab-ui", daemon=True)
        self._export_lock = threading.Lock()
        self._robot_lock = threading.Lock()

    def _build_plot_panel(self, robot: Robot) -> tuple[viser.PanelHandle, LivePlots]:
        """The left-docked panel of live plots (rebuilt when the joint count changes)."""
        panel = self.server.gui.add_panel()
        with panel.add_tab("Live plots", viser.Icon.CHART_LINE):
            plots = LivePlots(self.server, robot.nq, robot.tau_max)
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

    def _user_code_reloaded(self, code: UserCode, gain_names: list[str]) -> None:
        """Watcher thread: a file's new version loaded; the sim thread switches to it, the
        panel rebuilds its gain widgets (GAINS may have changed)."""
        # The panel builds the widgets from the settings' version before the sim thread has
        # applied the command: set it here too (one dict item; the command sets the same).
        self.loop.settings.user_code[code.label] = code
        self.loop.post("user_code", {"code": code, "gain_names": gain_names}, key=f"user_code:{code.label}")
        self.panel.user_code_changed(code.label)

    def _goal_moved(self, k: int, p: np.ndarray) -> None:
        """Gizmo callback: reachability by IK at once, then tell the sim thread."""
        res = solve_ik(self._ik_robot, p, q_init=None, tol=1e-3, max_iters=100, restarts=2)
        self.goals[k].set_reachable(res.success, None if res.success else res.closest)
        goals = [g.position.tolist() for g in self.goals]
        if self.panel.follow.value:
            mode = "follow"
            goals = [p.tolist()]
        else:
            mode = "task"
        self.loop.post("goals", {"goals": goals, "mode": mode, "segment_time": 1.0}, key="goals")

    def _push_phase(self, event) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            self._push_dragging = True
        elif phase == "end":
            self._push_dragging = False

    def _push_toggled(self) -> None:
        on = bool(self.panel.push_enable.value)
        snap = self.loop.snapshot()
        if snap is not None:
            self.push_handle.position = tuple(float(v) for v in snap["x"])
        self.push_handle.visible = on
        if not on:
            self._release_push()

    def _release_push(self) -> None:
        snap = self.loop.snapshot()
        if snap is not None:
            self.push_handle.position = tuple(float(v) for v in snap["x"])
        self._last_force = np.zeros(3)
        self.loop.post("force", {"force": [0.0, 0.0, 0.0]}, key="force")
        self.scene.set_force(None, None)

    def _change_robot(self, name: str) -> None:
        self.loop.post("robot", {"name": name})

    def _export(self, client: viser.ClientHandle | None) -> None:
        """Re-run the recorded session headlessly and send the bundle as a zip download."""
        if not self._export_lock.acquire(blocking=False):
            self.panel.notify("warning", "an export is already running")
            return
        def work() -> None:
            try:
                from kuka_core.experiment import Runner
                from kuka_core.export import export_bundle

                self.panel.export_status.content = "re-running the session headlessly…"
                scenario = self.loop.session_scenario()
                result = Runner(scenario).run()
                files = export_bundle(result)
                buf = io.BytesIO()
                with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
                    for name, data in files.items():
                        zf.writestr(name, data)
                payload = buf.getvalue()
                stamp = time.strftime("%Y%m%d-%H%M%S")
                target = client if client is not None and client.client_id in self.server.get_clients() else None
                if target is None:
                    self.panel.export_status.content = "the browser that asked left before the export was ready"
                    return
                target.send_file_download(f"kuka-lab-session-{stamp}.zip", payload, save_immediately=True)
                self.panel.export_status.content = (f"exported {len(payload) / 1e6:.1f} MB "
                                                    f"({len(result.log)} rows, {', '.join(files)})")
            except Exception as exc:  # the UI says what happened; the server stays up
                self.stats.errors.append(traceback.format_exc(limit=4))
                self.panel.export_status.content = f"export failed: {exc}"
                self.panel.notify("error", f"export failed: {exc}")
            finally:
                self._export_lock.release()
        threading.Thread(target=work, name="kuka-lab-export", daemon=True).start()

    # -- UI thread ---------------------------------------------------------------------------
    def _rebuild_for_robot(self) -> None:
        robot = self.loop.robot()
        self._ik_robot = robot.clone()
        self.scene.set_robot(robot)
        self.scene.trail.clear()
        self.plot_panel.remove()
        self.plot_panel, self.plots = self._build_plot_panel(robot)
        self.panel.sync_model_switches(robot.name)
        self.panel.rebuild_gains(self.panel._plant_robot(bool(self.panel.rotor_inertia.value)))

    def _update_push(self, snap: dict[str, np.ndarray]) -> None:
        if not self.panel.push_enable.value:
            return
        x = snap["x"]
        anchor = np.array(self.push_handle.position, dtype=float)
        k = float(self.panel.push_stiffness.value)
        force = k * (anchor - x)
        if not self._push_dragging and np.linalg.norm(force) < 1e-9:
            return
        if np.linalg.norm(force - self._last_force) > 0.05:
            self._last_force = force
            self.loop.post("force", {"force": force.tolist()}, key="force")
        self.scene.set_force(x, force)

    def _ui_loop(self) -> None:
        next_plot = 0.0
        while not self._stop.is_set():
            t0 = time.perf_counter()
            try:
                if self.loop.generation != self._generation:
                    self._generation = self.loop.generation
                    if self.scene.robot.name != self.loop.settings.robot:
                        self._rebuild_for_robot()
                    self.scene.trail.clear()
                snap = self.loop.snapshot()
                if snap is not None and np.all(np.isfinite(snap["q"])):
                    with self.server.atomic():
                        self.scene.set_q(snap["q"])
                        self.scene.set_desired(snap["x_des"])
                        self.scene.trail.append(snap["x"])
                    self._update_push(snap)
                    self.stats.scene_frames += 1
                if t0 >= next_plot:
                    # From the due time, not from now: frames come every 1/SCENE_HZ, so
                    # "now + period" rounds every interval up and the rate drops to ~9 Hz.
                    next_plot = max(next_plot + 1.0 / PLOT_HZ, t0)
                    st = self.loop.status()
                    self.panel.update_status(st)
                    self.plots.update(self.loop.window())
                    self.stats.plot_frames += 1
            except Exception:
                self.stats.errors.append(traceback.format_exc(limit=4))
                log.exception("UI refresh failed")
            elapsed = time.perf_counter() - t0
            self._stop.wait(max(0.0, 1.0 / SCENE_HZ - elapsed))


def serve(host: str = "127.0.0.1", port: int = 8080, robot: str = "iiwa14", run_seconds: float | None = None,
          controller_files: list[str] | None = None) -> int:
    """Start the dashboard and block until Ctrl-C (or `run_seconds`). Returns an exit code."""
    check_port(host, port)
    dash = Dashboard(host, port, robot, controller_files=controller_files)
    dash.start()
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
