"""A translucent second arm that follows a reference run (a ghost), under its own scene root.

The same scene nodes as the dashboard's arm (`arm_nodes.add_arm`) with an
opacity and one colour per reference, posed by forward kinematics of the reference's logged
joint angles. Only the arm: the goals, trail and markers are the current run's.
"""

from __future__ import annotations

import contextlib

import numpy as np
import viser

from kuka_core.robot import Robot

from ..arm_nodes import add_arm, pose_arm
from ..theme import Rgb

GHOST_OPACITY = 0.35
GHOST_COLORS: tuple[Rgb, ...] = ((70, 130, 230), (60, 170, 110), (150, 90, 200))  # ref 1 blue, 2 green, 3 violet


class GhostArm:
    """The arm of `robot` at `root` (e.g. /ghost_1), translucent in `color`."""

    def __init__(self, scene: viser.SceneApi, robot: Robot, root: str, color: Rgb,
                 opacity: float = GHOST_OPACITY) -> None:
        self.root = "/" + root.strip("/")
        nodes = add_arm(scene, robot, self.root, opacity, color)  # (ValueError: loaded without visuals)
        self._model = robot.model
        self._data = robot.model.createData()  # own Data: posed on viser's event loop
        self._handles, self._frames = nodes.handles, nodes.frames
        self.q = np.full(self._model.nq, np.nan)

    def set_q(self, q: np.ndarray) -> bool:
        """Pose the ghost at joint angles `q` [rad] (False, nothing changed, if not finite)."""
        arr = np.asarray(q, dtype=float).reshape(-1)
        if not pose_arm(self._model, self._data, self._frames, arr):
            return False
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
