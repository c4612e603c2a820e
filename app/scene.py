"""The dashboard's 3D scene: the robot posed by forward kinematics, with the world around it
and the goals, markers and trail the dashboard hands it.

Wiring only: the scene places the robot's *visual* geometry by forward kinematics and draws
what the dashboard hands it; it computes no dynamics. Every pose or point that is not
finite is dropped (`sanitize`), so no NaN ever reaches the browser.

Layout of the scene tree (names are stable, tests and other modules may rely on them)::

    /floor, /lights/key          the static world (`world`)
    /robot/<joint>/<geometry>    one frame per joint, posed by `RobotScene.set_q` (`robot_geometry`)
    /goals/<name>, …             a goal's gizmo, marker, label and hints (`goal_handle`)
    /push, /push_tether          the push handle (`push_handle`; made by the dashboard)
    /desired, /trail, /force     the desired ee point, the ee trail, the push-force arrow (`markers`)

`RobotScene` owns the robot and the dashboard's goals and markers; `set_robot` swaps the
arm and keeps goals, trail and markers. The helper classes also work alone on any
`viser.SceneApi`.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from contextlib import AbstractContextManager as ContextManager

import numpy as np
import viser

from kuka_core.robot import Robot

from . import theme
from .arm_nodes import add_arm, pose_arm
from .goal_handle import GoalHandle
from .markers import ForceArrow, PointMarker, Trail
from .sanitize import PointLike
from .theme import Rgb
from .world import Box, add_environment, workspace_box

SceneTarget = viser.ViserServer | viser.ClientHandle | viser.SceneApi


def _scene_and_atomic(target: SceneTarget) -> tuple[viser.SceneApi, Callable[[], ContextManager[None]]]:
    """The SceneApi of `target` and a context that batches its messages (a no-op for a
    bare SceneApi, which has no public `atomic`)."""
    if isinstance(target, viser.SceneApi):
        return target, contextlib.nullcontext
    return target.scene, target.atomic


class RobotScene:
    """The robot in the browser, plus the dashboard's goals, markers, trail and force arrow.

    `target` is a `viser.ViserServer` (everyone sees the same scene), a `ClientHandle`
    (one browser tab) or a bare `SceneApi` (no message batching). `set_q` may be called
    from any thread at the scene rate (≥ 60 Hz is fine): it only sends one pose per joint.
    """

    def __init__(self, target: SceneTarget, robot: Robot, *, root: str = "/robot",
                 environment: bool = True, opacity: float | None = None,
                 color_override: Rgb | None = None) -> None:
        """Build the scene; `opacity`/`color_override` make a ghost arm (e.g. an IK preview
        under another `root`), `environment=False` skips floor and lights."""
        self.scene, self._atomic = _scene_and_atomic(target)
        self.root = "/" + root.strip("/")
        self._opacity = opacity
        self._color_override = color_override
        self._lock = threading.RLock()  # set_robot → _build → set_q re-enters
        if environment:
            add_environment(self.scene)
        self.goals: dict[str, GoalHandle] = {}
        self.desired = PointMarker(self.scene, "/desired", radius=0.015, color=theme.DESIRED_GREEN)
        self.trail = Trail(self.scene, "/trail")
        self.force = ForceArrow(self.scene, "/force")
        self._robot_handles: list[viser.SceneNodeHandle] = []
        self._joint_frames: list[viser.FrameHandle] = []
        self.robot: Robot
        self._build(robot)

    # -- robot ---------------------------------------------------------------

    def _build(self, robot: Robot) -> None:
        nodes = add_arm(self.scene, robot, self.root, self._opacity, self._color_override)  # (ValueError: no visuals)
        self.robot = robot
        self.workspace: Box = workspace_box(robot)
        self._model = robot.model
        self._data = robot.model.createData()  # own Data: set_q runs on the UI thread
        self._robot_handles, self._joint_frames = nodes.handles, nodes.frames
        self._q = robot.home()
        self.set_q(self._q)

    def set_robot(self, robot: Robot) -> None:
        """Replace the arm (goals, trail and markers stay; the goals' box follows the arm)."""
        with self._lock:
            self._remove_robot()
            self._build(robot)
        for goal in self.goals.values():
            goal.set_limits(self.workspace)

    def set_q(self, q: PointLike) -> bool:
        """Pose every link for joint vector `q` [rad]; returns False (and changes nothing)
        when `q` has the wrong size or a non-finite entry."""
        arr = np.asarray(q, dtype=float).reshape(-1)
        with self._lock, self._atomic():
            if not pose_arm(self._model, self._data, self._joint_frames, arr):
                return False
            self._q = arr.copy()
        return True

    @property
    def q(self) -> np.ndarray:
        """The joint vector last shown [rad] (a copy)."""
        return self._q.copy()

    def _remove_robot(self) -> None:
        for handle in reversed(self._robot_handles):
            with contextlib.suppress(Exception):  # already gone with its parent
                handle.remove()
        self._robot_handles = []
        self._joint_frames = []

    # -- dashboard helpers ---------------------------------------------------

    def add_goal(self, name: str, position: PointLike, color: Rgb | None = None) -> GoalHandle:
        """A draggable goal (replaces one of the same name), kept inside the robot's
        `workspace_box`. Default colours: the first goal pink, the second yellow
        (`theme.GOAL_COLORS`)."""
        if name in self.goals:
            self.goals.pop(name).remove()
        if color is None:
            color = theme.GOAL_COLORS[len(self.goals) % len(theme.GOAL_COLORS)]
        goal = GoalHandle(self.scene, name, position, color, limits=self.workspace)
        self.goals[name] = goal
        return goal

    def remove_goal(self, name: str) -> None:
        """Delete a goal by name (no error if absent)."""
        goal = self.goals.pop(name, None)
        if goal is not None:
            goal.remove()

    def set_desired(self, x: PointLike | None) -> None:
        """Show the desired ee point x_d [m] as a small green sphere (None hides it)."""
        self.desired.set(x)

    def set_force(self, origin: PointLike | None, force: PointLike | None) -> None:
        """Show the push force `force` [N] at `origin` [m] (None hides it)."""
        self.force.set(origin, force)

    def remove(self) -> None:
        """Tear everything down: the arm, goals, desired marker, trail and force arrow.
        (Floor and lights stay; they are shared by whatever is drawn next.)"""
        with self._lock:
            self._remove_robot()
        for name in list(self.goals):
            self.remove_goal(name)
        self.desired.remove()
        self.trail.remove()
        self.force.remove()
