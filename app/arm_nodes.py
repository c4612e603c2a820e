"""An arm as viser scene nodes: a frame per joint under one root, the visual geometry under its
joint's frame (`robot_geometry.add_geometry`), posed by forward kinematics.

The dashboard's arm (`scene.RobotScene`) and a reference's translucent ghost
(`replay.ghost.GhostArm`) are the same nodes with another root, opacity and colour.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
import viser

from kuka_core.robot import Robot

from .robot_geometry import add_geometry
from .sanitize import node_name
from .theme import Rgb


@dataclass
class ArmNodes:
    """The nodes of one arm: every handle (the root first, removed in reverse order) and the
    joint frames in joint order (joint 1 … njoints − 1, those `pose_arm` moves)."""

    handles: list[viser.SceneNodeHandle]
    frames: list[viser.FrameHandle]


def add_arm(scene: viser.SceneApi, robot: Robot, root: str, opacity: float | None = None,
            color: Rgb | None = None) -> ArmNodes:
    """`robot`'s visual geometry under `root` (e.g. /robot, /ghost_1): a frame per joint named
    root/<joint>, each geometry under its parent joint's frame; `opacity`/`color` as
    `add_geometry` takes them (None: the model's own). ValueError if loaded without visuals."""
    if robot.visual_model is None:
        raise ValueError(f"robot {robot.name!r} was loaded without visuals (with_visuals=False)")
    model = robot.model
    handles: list[viser.SceneNodeHandle] = [scene.add_frame(root, show_axes=False)]
    frames: list[viser.FrameHandle] = []
    parents: dict[int, str] = {0: root}
    for j in range(1, model.njoints):
        name = f"{root}/{node_name(model.names[j])}"
        frames.append(scene.add_frame(name, show_axes=False))
        parents[j] = name
    handles += frames
    for i, geom in enumerate(robot.visual_model.geometryObjects):
        parent = parents.get(int(geom.parentJoint), root)
        handles += add_geometry(scene, f"{parent}/{node_name(geom.name or f'geom_{i}')}", geom, opacity, color)
    return ArmNodes(handles, frames)


def pose_arm(model: pin.Model, data: pin.Data, frames: list[viser.FrameHandle], q: np.ndarray) -> bool:
    """Place each joint frame at its world pose oMi for joint angles `q` [rad] (forward
    kinematics into `data`, the caller's own); False and nothing sent when `q` has the wrong
    size or a non-finite entry (no NaN reaches the browser)."""
    if q.shape != (model.nq,) or not np.all(np.isfinite(q)):
        return False
    pin.forwardKinematics(model, data, q)
    for j, frame in enumerate(frames, start=1):
        v = pin.SE3ToXYZQUAT(data.oMi[j])  # x y z qx qy qz qw
        frame.position = v[:3]
        frame.wxyz = (v[6], v[3], v[4], v[5])
    return True


__all__ = ["ArmNodes", "add_arm", "pose_arm"]
