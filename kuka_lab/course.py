"""The course's `robot_visualizer` module, drop-in: `import kuka_lab.course as robot_visualizer`.

The course's notebooks (ROB6003) use five names from their helper module; this module has the
same names, signatures and semantics, with the arm in kuka-lab's viewer:

    start_robot_visualizer()          # the viewer (once; again: the same one)
    display_robot(q)                  # q: (7,), (7, 1) or a list of 7 [rad]
    display_ball(pos); display_ball2(pos)   # the two goal spheres [m]
    simulate_robot(robot_controller, T=10., gravity_comp=True)
    rnea(q, dq, ddq)                  # inverse dynamics, a (7, 1) column [N·m]

`simulate_robot` runs the course's loop exactly, on the course's own URDF (bundled as
`iiwa14-course-exact`, its BSD-3 licence beside it):

    t = 0; q = dq = 0 (7, 1)
    while t < T:
        τ = robot_controller(t, q, dq) + g(q)·[gravity_comp]
        q̈ = ABA(q, q̇, τ); q̇ += dt·q̈; q += dt·q̇; t += dt        (dt = 1 ms)

with no torque saturation and no joint-limit handling (the course's loop has neither), the
controller called exactly once per tick with fresh read-only (7, 1) columns (it may return a
(7, 1) column, a (7,) array or a flat list of 7; a (1, 7) row is refused with its shape named),
and t accumulated as the course does (10 001 calls for T = 10, the last at t = 9.999999999999897).
It runs on kuka-lab's compiled engine through the per-tick callback. The divergence guard
stops only a non-finite or runaway state (|q̇| > 1e4 rad/s or |q̈| > 1e9 rad/s²), saying so. The function is never
called other than once per tick: the stability margin, which would call it 2n + 1 more
times, is not computed for it (`margin=True` computes it on a copy of the function whose
globals are deep copies of the notebook's).

Real time by default (the arm drawn every 10 ticks, as the course's loop does); `speed=` or
the environment variable `KUKA_LAB_SPEED` sets the ratio of simulated to wall time, 0 = as
fast as possible. Ctrl-C (the notebook's interrupt button) stops the run at the next tick and
keeps what ran. `export(path)` writes the last run as a session that `kuka-lab run --session
PATH --allow-code` re-runs bit for bit.
"""

from __future__ import annotations

import contextlib
import math
import numbers
import os
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from kuka_core.budget import LogBudgetError, check_log_budget
from kuka_core.errors import KukaLabError
from kuka_core.robot import Robot, load_robot
from kuka_core.runner import Runner, RunResult
from kuka_core.scenario import Scenario, ScenarioError
from kuka_core.user_controller import UserCode, UserCodeError, sha256
from kuka_core.user_function import (
    NOT_PROBED,
    FunctionController,
    FunctionSource,
    FunctionSpec,
    function_source,
    snapshot,
)

ROBOT = "iiwa14-course-exact"  # the course's own URDF (kuka_core/models/course-iiwa.urdf)
VIEW_ROBOT = "iiwa14-course"  # the same kinematics, with kuka-lab's visual geometry
DT = 1e-3  # the course's control and integration period [s]
DISPLAY_EVERY = 10  # ticks between two frames in real time (the course's loop: every 10 ticks)
FAST_DISPLAY_S = 0.25  # at speed 0: at most one frame per this wall time [s] (a frame costs ~1 ms)
FAST_BLOCK = 100  # ticks per engine block at speed 0 (the Runner's margin period at 1 ms)
# The guard of the course's loop: a joint faster than this moves 10 rad per 1 ms tick, past
# anything the integration means (kuka-lab's default guard, 100 rad/s, would stop a violent but
# finite course run that the course's loop carries on with).
RUNAWAY_VELOCITY = 1e4  # [rad/s]
RUNAWAY_ACCELERATION = 1e9  # [rad/s²]
BALL_RADIUS = 0.05  # the goal spheres' radius [m]
BALL_COLORS = ((230, 40, 40), (40, 110, 230))  # display_ball red, display_ball2 blue


class CourseError(KukaLabError, ValueError):
    """Bad input to this module, or a run that stopped: one sentence. In Jupyter it is shown
    as that sentence alone (IPython's `_render_traceback_`), not a traceback of kuka-lab."""

    def _render_traceback_(self) -> list[str]:
        return [f"{type(self).__name__}: {self}"]


# -- input checks ------------------------------------------------------------------------------

def _vector(value: Any, what: str, n: int) -> np.ndarray:
    """`value` as n finite floats: (n,), (n, 1) or a list of n; else a CourseError sentence."""
    if isinstance(value, (str, bytes)):
        raise CourseError(f"{what} must be {n} numbers, got the text {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise CourseError(f"{what} must be {n} numbers (an array of shape ({n},) or ({n}, 1) or a list), "
                          f"got {type(value).__name__}") from None
    if arr.shape not in ((n,), (n, 1)):
        raise CourseError(f"{what} must have shape ({n},) or ({n}, 1), got shape {arr.shape}")
    flat = arr.reshape(n)
    if not np.all(np.isfinite(flat)):
        bad = int(np.flatnonzero(~np.isfinite(flat))[0])
        raise CourseError(f"{what} must be finite, got {flat[bad]} at index {bad}")
    return flat


def course_ticks(T: float, dt: float = DT) -> int:
    """How many times the course's loop calls the controller: `t = 0; while t < T: t += dt`."""
    n, t = 0, 0.0
    while t < T:
        n += 1
        t += dt
    return n


def _speed(speed: float | None) -> float:
    """Simulated seconds per wall second (0: as fast as possible), from `speed` or the
    environment variable KUKA_LAB_SPEED (default 1: real time)."""
    if speed is None:
        text = os.environ.get("KUKA_LAB_SPEED", "").strip()
        if not text:
            return 1.0
        try:
            speed = float(text)
        except ValueError:
            raise CourseError(f"KUKA_LAB_SPEED must be a number ≥ 0 (0 = as fast as possible), got {text!r}") from None
    if isinstance(speed, bool) or not isinstance(speed, (int, float)) or not (math.isfinite(speed) and speed >= 0):
        raise CourseError(f"speed must be a number ≥ 0 (1 = real time, 0 = as fast as possible), got {speed!r}")
    return float(speed)


# -- the viewer --------------------------------------------------------------------------------

def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port free on `host` now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _in_jupyter() -> bool:
    """Whether this runs in a Jupyter kernel (an IPython shell that sends rich output)."""
    ipython = sys.modules.get("IPython")
    if ipython is None:
        return False
    shell = ipython.get_ipython()
    return shell is not None and type(shell).__name__ == "ZMQInteractiveShell"


def browser_url(port: int, local: str) -> str:
    """The URL a browser uses to reach the viewer: `local` (loopback) for a kernel on this
    machine; behind JupyterHub with jupyter-server-proxy installed, the hub's proxy path
    `{JUPYTERHUB_SERVICE_PREFIX}proxy/{port}/`; `KUKA_LAB_VIEWER_URL` (with `{port}` in it)
    overrides both, for any other forwarding (an SSH tunnel, a Colab port proxy)."""
    template = os.environ.get("KUKA_LAB_VIEWER_URL", "").strip()
    if template:
        return template.replace("{port}", str(port))
    prefix = os.environ.get("JUPYTERHUB_SERVICE_PREFIX", "").strip()
    if prefix:
        import importlib.util

        if importlib.util.find_spec("jupyter_server_proxy") is not None:
            return f"{prefix.rstrip('/')}/proxy/{port}/"
    return local


class Viewer:
    """A viser server on 127.0.0.1 in this process (its own daemon threads), with the arm
    and the course's two balls. Thread-safe: the run and the notebook both draw."""

    def __init__(self) -> None:
        import viser
        from kuka_lab_app.scene import RobotScene
        from kuka_lab_app.theme import apply_theme
        from kuka_lab_app.ui_calls import UiCalls
        from kuka_lab_app.world import set_initial_camera

        from .course_replay import ReplayControls

        self.host = "127.0.0.1"
        self.server = viser.ViserServer(host=self.host, port=free_port(self.host), verbose=False)
        self.port = int(self.server.get_port())
        apply_theme(self.server)
        set_initial_camera(self.server, position=(2.3, 1.8, 1.45), look_at=(0.3, 0.2, 0.6), fov_deg=50.0)
        self.scene = RobotScene(self.server, load_robot(VIEW_ROBOT, rotor_inertia=False))
        self.balls: dict[str, Any] = {}
        # Calls into viser from the notebook's thread go to viser's event loop (its writes are
        # not thread-safe); the arm's pose keeps only the newest pending frame.
        self.ui = UiCalls(self.server)
        self.replay = ReplayControls(self.server, self._pose, self.ui)

    @property
    def url(self) -> str:
        return f"http://{self.host}:{self.port}"

    def show_q(self, q: np.ndarray) -> None:
        """Pose the arm at q [rad] (a running simulation or display_robot: a replay pauses)."""
        if self.replay.playing:
            self.replay.pause()
        self._pose(q)

    def _pose(self, q: np.ndarray) -> None:
        q = np.array(q, dtype=float)
        self.ui.latest("q", lambda: self.scene.set_q(q))

    def ball(self, name: str, position: np.ndarray, color: tuple[int, int, int]) -> None:
        p = np.array(position, dtype=float)

        def draw() -> None:
            handle = self.balls.get(name)
            if handle is None:
                self.balls[name] = self.server.scene.add_icosphere(f"/course/{name}", radius=BALL_RADIUS, color=color,
                                                                   position=p)
            else:
                handle.position = p
        self.ui.call(draw)
        self.ui.wait()  # drawn when display_ball returns

    def stop(self) -> None:
        self.server.stop()


_viewer: Viewer | None = None
_viewer_lock = threading.Lock()


def start_robot_visualizer() -> str:
    """Start the viewer (once: a second call reuses it) and print its URL; in Jupyter, also
    show it live in the cell's output (an IFrame of that URL). Returns the URL."""
    global _viewer
    with _viewer_lock:
        fresh = _viewer is None
        if _viewer is None:
            _viewer = Viewer()
        viewer = _viewer
    url = browser_url(viewer.port, viewer.url)
    print(f"kuka-lab viewer: {url}" + ("" if fresh else " (already running)"))
    if _in_jupyter():
        from IPython.display import IFrame, display

        display(IFrame(url, width="100%", height=480))
    return url


def viewer() -> Viewer:
    """The running viewer, started if it is not (quietly, as `simulate_robot` does)."""
    if _viewer is None:
        start_robot_visualizer()
    assert _viewer is not None
    return _viewer


def stop() -> None:
    """Stop the viewer: its port is free and its threads have ended (a later call to any
    function here starts a new one)."""
    global _viewer
    with _viewer_lock:
        v, _viewer = _viewer, None
    if v is not None:
        v.stop()


def display_robot(q: Any) -> None:
    """Pose the arm at joint angles q [rad]: shape (7,), (7, 1) or a list of 7."""
    view = viewer()
    view.show_q(_vector(q, "q", 7))
    view.ui.wait()  # drawn when it returns (a notebook cell reads the viewer as it left it)


def display_ball(pos: Any) -> None:
    """Show (or move) the first goal sphere at pos [m] (3 values)."""
    viewer().ball("ball", _vector(pos, "the ball's position", 3), BALL_COLORS[0])


def display_ball2(pos: Any) -> None:
    """Show (or move) the second goal sphere at pos [m] (3 values)."""
    viewer().ball("ball2", _vector(pos, "the second ball's position", 3), BALL_COLORS[1])


# -- dynamics ----------------------------------------------------------------------------------

_model: Robot | None = None


def _robot() -> Robot:
    global _model
    if _model is None:
        _model = load_robot(ROBOT, with_visuals=False, rotor_inertia=False)
    return _model


def rnea(q: Any, dq: Any, ddq: Any) -> np.ndarray:
    """Inverse dynamics τ = M(q)q̈ + C(q, q̇)q̇ + g(q) [N·m] on the course's model, as a
    (7, 1) column (q [rad], q̇ [rad/s], q̈ [rad/s²]: (7,), (7, 1) or lists)."""
    robot = _robot()
    tau = pin.rnea(robot.model, robot.data, _vector(q, "q", 7), _vector(dq, "dq", 7), _vector(ddq, "ddq", 7))
    return np.array(tau, dtype=float).reshape(7, 1)


# -- the loop ----------------------------------------------------------------------------------

@dataclass
class CourseRun:
    """The last `simulate_robot`: its result (log, metrics, how it ended), the function's
    spec and, for `export`, the module written from its source and its globals before the run."""

    result: RunResult
    spec: FunctionSpec
    source: FunctionSource | None
    source_error: str = ""
    interrupted: bool = False

    @property
    def log(self) -> Any:
        return self.result.log


_last: CourseRun | None = None


def last_run() -> CourseRun | None:
    """The last run of `simulate_robot` (also after it stopped on an error or an interrupt)."""
    return _last


def _course_source(spec: FunctionSpec, values: dict[str, Any], dt: float) -> FunctionSource:
    """The module a session embeds: the function, its globals' values before the run, and
    the same name rebound to a wrapper that calls it on the course's clock (t = 0, then
    t += dt after each call), so the file path's t = k·dt does not reach it."""
    name = getattr(spec.fn, "__name__", "robot_controller")
    shim = (f"\n\n_course_{name} = {name}\n_course_t = 0.0\n\n\n"
            f"def {name}(t, q, dq):  # the course's clock: its loop accumulates t += dt\n"
            f"    global _course_t\n"
            f"    out = _course_{name}(_course_t, q, dq)\n"
            f"    _course_t = _course_t + {dt!r}\n"
            f"    return out\n")
    if not spec.gravity_comp:
        shim += "\n\nGRAVITY_COMP = False\n"
    return function_source(spec.fn, values, shim)


def _check_controller(fn: Any) -> None:
    if not callable(fn):
        raise CourseError(f"robot_controller must be a function (t, q, dq) -> torques, got {type(fn).__name__}")


@contextlib.contextmanager
def _interrupt_stops(controller: FunctionController) -> Iterator[list[bool]]:
    """While the run lasts, Ctrl-C (SIGINT: the notebook's interrupt button) asks the
    controller's next tick to stop the run instead of raising KeyboardInterrupt wherever the
    interpreter happens to be (inside the compiled loop, between blocks)."""
    hit = [False]
    if threading.current_thread() is not threading.main_thread():
        yield hit
        return

    def handler(signum: int, frame: Any) -> None:
        hit[0] = True
        controller.stop_requested = True

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield hit
    finally:
        signal.signal(signal.SIGINT, previous)


def simulate_robot(robot_controller: Callable[..., Any], T: float = 10., gravity_comp: bool = True, *,
                   speed: float | None = None, margin: bool = False) -> RunResult:
    """Run the course's loop for T seconds of simulated time (see the module's docstring)
    with `robot_controller(t, q, dq)`, animating the arm; returns the run's result (`.log`:
    t, q, dq, τ per tick). `speed`: simulated per wall second (default KUKA_LAB_SPEED or 1;
    0 = as fast as possible). `margin`: compute the stability margin on a copy of the
    function (its globals deep-copied every 0.1 s). Raises CourseError with one sentence if the
    controller fails or the state diverges (what ran is kept: `last_run()`)."""
    global _last
    _check_controller(robot_controller)
    if isinstance(T, bool) or not isinstance(T, numbers.Real) or not (math.isfinite(T) and T > 0):
        raise CourseError(f"T must be a finite number of seconds > 0, got {T!r}")
    try:  # before counting the ticks (a loop of T/dt additions)
        check_log_budget(float(T), DT, 7, None)
    except LogBudgetError as exc:
        raise CourseError(f"simulate_robot(T = {T!r}): {exc}") from None
    if not isinstance(gravity_comp, bool):
        raise CourseError(f"gravity_comp must be True or False, got {gravity_comp!r}")
    rate = _speed(speed)
    spec = FunctionSpec(robot_controller, gravity_comp=gravity_comp, clock="accumulated", probe=bool(margin))
    n = course_ticks(float(T))
    values = snapshot(robot_controller)  # the globals before the run (export writes these)
    source: FunctionSource | None = None
    source_error = ""
    try:
        source = _course_source(spec, values, DT)
    except UserCodeError as exc:  # no source (exec'd code): the run goes on; export will say why
        source_error = str(exc)
    name = getattr(robot_controller, "__name__", "robot_controller")
    text = source.source if source is not None else f"# {source_error}\n"
    code = UserCode(filename=f"{name}.py", function=name, source=text, sha256=sha256(text))
    # The course's loop has no task: the one goal is where the arm starts (its plan costs no
    # IK iterations; q_des and x_des in the log are then the home pose).
    home = [float(v) for v in _robot().ee_position(np.zeros(7))]
    scenario = Scenario(robot=ROBOT, controller=code.label, user_code=[code], dt=DT, duration=n * DT,
                        goals=[home], segment_time=n * DT, hold_time=0.0, saturate=False, joint_limits="ignore",
                        gravity_comp=gravity_comp, rotor_inertia=False,
                        # The course's loop has no guard: stop only a runaway state, far past any
                        # arm's motion (recorded in the session: its re-run stops where this did).
                        max_velocity=RUNAWAY_VELOCITY, max_acceleration=RUNAWAY_ACCELERATION)
    try:
        runner = Runner(scenario, functions={code.label: spec})
    except UserCodeError as exc:
        raise CourseError(str(exc)) from None
    except (ScenarioError, LogBudgetError) as exc:
        raise CourseError(f"simulate_robot(T = {T!r}): {exc}") from None
    ctrl = runner.controller
    assert isinstance(ctrl, FunctionController)
    runner.backend.sync(ctrl)
    view = viewer()
    wall0 = time.perf_counter()
    with _interrupt_stops(ctrl) as hit:
        _loop(runner, view, rate, wall0)
    result = RunResult(runner, time.perf_counter() - wall0)
    view.show_q(runner.sim.q)
    if len(runner.log):  # the viewer's timeline replays what ran (also a run that stopped)
        view.replay.load(runner.log.column("t"), runner.log.column("q"), name)
    interrupted = hit[0] and runner.stopped_by == "user_code"
    _last = CourseRun(result, spec, source, source_error, interrupted)
    d = runner.diverged
    if d is None:
        return result
    kept = f"{len(runner.log)} ticks are kept in kuka_lab.course.last_run()"
    if interrupted:
        print(f"simulate_robot: interrupted at t = {d.t:.4f} s; {kept}", file=sys.stderr)
        return result
    if runner.stopped_by == "user_code":
        raise CourseError(f"{d.reason} (the run stopped there; {kept})")
    raise CourseError(f"the simulation diverged at t = {d.t:.4f} s: {d.reason} (the course's loop would blow up "
                      f"here too; {kept})")


def _loop(runner: Runner, view: Viewer, rate: float, wall0: float) -> None:
    """Advance `runner` to its end, paced to `rate` × real time, drawing the arm."""
    dt = runner.dt
    if rate == 0:
        shown = wall0
        while not runner.done:
            if not runner.advance(FAST_BLOCK):
                return
            now = time.perf_counter()
            if now - shown >= FAST_DISPLAY_S:
                view.show_q(runner.sim.q)
                shown = now
        return
    while not runner.done:
        if not runner.advance(DISPLAY_EVERY):
            return
        ahead = wall0 + runner.ticks * dt / rate - time.perf_counter()
        if ahead > 0:  # on time: draw this frame (behind: skip it, catch up on the ticks first)
            view.show_q(runner.sim.q)
            ahead = wall0 + runner.ticks * dt / rate - time.perf_counter()
            if ahead > 0:
                time.sleep(ahead)


# -- export ------------------------------------------------------------------------------------

def export(path: str | os.PathLike[str]) -> Path:
    """Write the last `simulate_robot` run as a session file: the scenario with the function's
    module (its source, a wrapper giving it the course's clock, and the globals it read at their
    values before the run), so `kuka-lab run --session PATH --allow-code` re-runs it bit for
    bit. A function reading a global that cannot be written as source is exported for replay
    only, with a sentence naming the global (printed, and raised by the session's module if it is
    run: its log is `last_run().log`). Returns the path."""
    from kuka_core.session import save_session

    run = _last
    if run is None:
        raise CourseError("nothing to export yet: run simulate_robot(...) first")
    if run.source is None:
        raise CourseError(f"this run cannot be exported: {run.source_error}")
    out = Path(path)
    why = run.source.sentence(run.source.function)
    save_session(out, run.result.runner)
    if why:
        print(f"export: {why}", file=sys.stderr)
    return out


__all__ = ["NOT_PROBED", "CourseError", "CourseRun", "Viewer", "browser_url", "course_ticks", "display_ball",
           "display_ball2", "display_robot", "export", "last_run", "rnea", "simulate_robot", "start_robot_visualizer",
           "stop", "viewer"]
