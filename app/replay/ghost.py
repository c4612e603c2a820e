"""A translucent second arm that follows a reference run (a ghost), under its own scene root.

The same visual geometry as the dashboard's arm (`robot_geometry.add_geometry`) with an
opacity and one colour per reference, posed by forward kinematics of the reference's logged
joint angles. Only the arm: the goals, trail and markers are the current run's.
"""

from __future__ import annotations

import contextlib

import numpy as np
import pinocchio as pin
import viser

from kuka_core.robot import Robot

from ..robot_geometry import add_geometry
from ..sanitize import node_name
from ..theme import Rgb

GHOST_OPACITY = 0.35
GHOST_COLORS: tuple[Rgb, ...] = ((70, 130, 230), (60, 170, 110), (150, 90, 200))  # ref 1 blue, 2 green, 3 violet


class GhostArm:
    """The arm of `robot` at `root` (e.g. /ghost_1), translucent in `color`."""

    def __init__(self, scene: viser.SceneApi, robot: Robot, root: str, color: Rgb,
                 opacity: float = GHOST_OPACITY) -> None:
        if robot.visual_model is None:
            raise ValueError(f"robot {robot.name!r} was loaded without visuals")
        self.root = "/" + root.strip("/")
        self._model = robot.model
        self._data = robot.model.createData()  # own Data: posed on viser's event loop
        self._handles: list[viser.SceneNodeHandle] = [scene.add_frame(self.root, show_axes=False)]
        self._frames: list[viser.FrameHandle] = []
        parents = {0: self.root}
        for j in range(1, self._model.njoints):
            name = f"{self.root}/{node_name(self._model.names[j])}"
            frame = scene.add_frame(name, show_axes=False)
            parents[j] = name
            self._frames.append(frame)
            self._handles.append(frame)
        for i, geom in enumerate(robot.visual_model.geometryObjects):
            parent = parents.get(int(geom.parentJoint), self.root)
            self._handles += add_geometry(scene, f"{parent}/{node_name(geom.name or f'geom_{i}')}", geom,
                                          opacity, color)
        self.q = np.full(self._model.nq, np.nan)

    def set_q(self, q: np.ndarray) -> bool:
        """Pose the ghost at joint angles `q` [rad] (False, nothing changed, if not finite)."""
        arr = np.asarray(q, dtype=float).reshape(-1)
        if arr.shape != (self._model.nq,) or not np.all(np.isfinite(arr)):
            return False
        pin.forwardKinematics(self._model, self._data, arr)
        for j, frame in enumerate(self._frames, start=1):
            v = pin.SE3ToXYZQUAT(self._data.oMi[j])
            frame.position = v[:3]
            frame.wxyz = (v[6], v[3], v[4], v[5])
        self.q = arr.copy()
        return True

    @property
    def visible(self) -> bool:
        return bool(self._handles[0].visible)

    @visible.setter
    def visible(self, on: bool) -> None:
        self._handles[0].visible = on

    def remove(self) -> None:
        for h in reversed(self._handles):
            with contextlib.suppress(Exception):  # gone with its parent
                h.remove()
        self._handles = self._handles[:0]


__all__ = ["GHOST_COLORS", "GHOST_OPACITY", "GhostArm"]
