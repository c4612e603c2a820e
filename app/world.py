"""The static world around the arm: floor, lights, the initial camera, and the box goals
live in (the arm's reach, cut at the floor).

Nothing here moves with the simulation; `RobotScene` adds the environment once and sizes
the goals' box from the robot it shows.
"""

from __future__ import annotations

import itertools

import numpy as np
import pinocchio as pin
import viser

from kuka_core.robot import Robot

from . import theme
from .sanitize import PointLike

Box = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]  # (lo, hi) per axis [m]
NO_LIMITS: Box = ((-1000.0, 1000.0), (-1000.0, 1000.0), (-1000.0, 1000.0))  # viser's default


def add_environment(scene: viser.SceneApi) -> None:
    """Floor grid on z = 0, +z up, an environment map and a key light.

    White links need both: the environment map gives soft shading on every side, the
    directional key light gives the highlight/shadow contrast that makes cylinders read
    as round. Safe to call again (nodes with the same name are replaced).
    """
    scene.set_up_direction("+z")
    scene.add_grid(
        "/floor", width=4.0, height=4.0, plane="xy", cell_size=0.1, section_size=0.5,
        cell_color=theme.FLOOR_CELL, section_color=theme.FLOOR_SECTION,
        cell_thickness=0.8, section_thickness=1.2, shadow_opacity=0.25,
        plane_color=(246, 246, 244), plane_opacity=0.6,
    )
    scene.configure_environment_map("studio", environment_intensity=0.55)
    scene.configure_default_lights(enabled=True, cast_shadow=True)
    scene.add_light_directional("/lights/key", intensity=1.2, position=(2.0, 1.5, 3.0), cast_shadow=False)


def _xyz(p: PointLike) -> tuple[float, float, float]:
    """A 3D point as the plain float triple viser's camera properties take."""
    x, y, z = (float(v) for v in np.asarray(p, dtype=float).reshape(3))
    return x, y, z


def set_initial_camera(server: viser.ViserServer, position: PointLike = (1.8, 1.4, 1.2),
                       look_at: PointLike = (0.2, 0.1, 0.6), fov_deg: float = 50.0) -> None:
    """Camera pose for new clients and for "Reset view" (world coordinates, metres).

    The default frames the iiwa's workspace with the course's two goals; a narrower field
    of view than three.js' 75° keeps the arm from looking small and distorted.
    """
    server.initial_camera.position = _xyz(position)
    server.initial_camera.look_at = _xyz(look_at)
    server.initial_camera.up = (0.0, 0.0, 1.0)
    server.initial_camera.fov = float(np.deg2rad(fov_deg))


def workspace_box(robot: Robot, margin: float = 0.2) -> Box:
    """The box goals may be dragged in: the arm's reach sphere plus `margin` [m], cut at
    the floor (z ≥ 0).

    The sphere is centred on the shoulder (the origin of the second joint, where the first
    axis that moves the end effector off the base axis sits) with radius R = the sum of the
    distances between consecutive joint origins from there on, plus the last joint to the
    ee frame, at home — an upper bound of the reach. A goal outside the box cannot be
    reached by any pose, and a gizmo dragged there would leave the picture.
    """
    model, data = robot.model, robot.model.createData()
    q = robot.home()
    pin.forwardKinematics(model, data, q)
    pin.updateFramePlacements(model, data)
    origins = [np.array(data.oMi[j].translation) for j in range(1, model.njoints)]
    origins.append(np.array(data.oMf[robot.ee_id].translation))
    shoulder = origins[1] if len(origins) > 2 else origins[0]
    reach = float(sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(origins[1:])))
    r = reach + float(margin)
    return ((float(shoulder[0] - r), float(shoulder[0] + r)), (float(shoulder[1] - r), float(shoulder[1] + r)),
            (0.0, float(shoulder[2] + r)))


def clamp_to_box(p: PointLike, box: Box) -> np.ndarray:
    """`p` [m] moved onto the nearest point of `box` (unchanged when inside)."""
    arr = np.asarray(p, dtype=float).reshape(3)
    lo = np.array([b[0] for b in box])
    hi = np.array([b[1] for b in box])
    clamped: np.ndarray = np.clip(arr, lo, hi)
    return clamped
