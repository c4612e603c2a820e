"""The dashboard's 3D scene: the robot, the floor and lights, goal gizmos, markers, trail.

Wiring only: the scene places the robot's *visual* geometry by forward kinematics and draws
what the dashboard hands it; it computes no dynamics. Every pose or point that is not
finite is dropped here, so no NaN ever reaches the browser.

Layout of the scene tree (names are stable, tests and other modules may rely on them)::

    /floor                       grid on z = 0
    /lights/key                  directional light (viser's default lights stay on)
    /robot/<joint>/<geometry>    one frame per joint, posed by `RobotScene.set_q`
    /goals/<name>                transform gizmo; /goals/<name>/marker its sphere
    /goals/<name>/unreachable    red diamond shown instead of the sphere when out of reach
    /goals/<name>/label          "goal 1" (and "unreachable" when it is)
    /goals/<name>_closest        grey "closest reachable" sphere; /goals/<name>_gap the dashes
    /push                        the push handle's gizmo; /push/marker its blue cube
    /push_tether                 dashed line from the end effector to the push handle
    /desired                     green sphere at the desired ee point
    /trail                       the ee trail
    /force                       the push-force arrow

`RobotScene` owns the robot and the dashboard helpers; `set_robot` swaps the arm and keeps
goals, trail and markers. The helper classes (`GoalHandle`, `PushHandle`, `PointMarker`,
`Trail`, `ForceArrow`) also work alone on any `viser.SceneApi`.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager as ContextManager
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import viser

from kuka_core.robot import Robot

from . import theme

log = logging.getLogger(__name__)

SceneTarget = viser.ViserServer | viser.ClientHandle | viser.SceneApi
Rgb = tuple[int, int, int]
PointLike = Sequence[float] | np.ndarray
Box = tuple[tuple[float, float], tuple[float, float], tuple[float, float]]  # (lo, hi) per axis [m]
NO_LIMITS: Box = ((-1000.0, 1000.0), (-1000.0, 1000.0), (-1000.0, 1000.0))  # viser's default


# ----------------------------------------------------------------------------- utilities

def _scene_and_atomic(target: SceneTarget) -> tuple[viser.SceneApi, Callable[[], ContextManager[None]]]:
    """The SceneApi of `target` and a context that batches its messages (a no-op for a
    bare SceneApi, which has no public `atomic`)."""
    if isinstance(target, viser.SceneApi):
        return target, contextlib.nullcontext
    return target.scene, target.atomic


def _finite_point(x: PointLike | None) -> np.ndarray | None:
    """`x` as a float array of shape (3,), or None if it is missing or not finite."""
    if x is None:
        return None
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        return None
    return arr


def _rgb(color: Sequence[float] | np.ndarray) -> Rgb:
    """An RGB(A) colour in 0–1 floats (URDF, coal) as 0–255 ints (viser)."""
    c = np.clip(np.asarray(color, dtype=float)[:3], 0.0, 1.0)
    return int(round(c[0] * 255)), int(round(c[1] * 255)), int(round(c[2] * 255))


def _xyz_wxyz(placement: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    """(position, wxyz quaternion) of an SE3 placement."""
    v = pin.SE3ToXYZQUAT(placement)  # x y z qx qy qz qw
    return np.array(v[:3]), np.array((v[6], v[3], v[4], v[5]))


def _corner_up_wxyz() -> tuple[float, float, float, float]:
    """The rotation that stands a cube on a corner: 45° about x, then atan(1/√2) about y."""
    R = pin.utils.rotate("y", float(np.arctan(1 / np.sqrt(2)))) @ pin.utils.rotate("x", np.pi / 4)
    q = pin.Quaternion(R)
    return float(q.w), float(q.x), float(q.y), float(q.z)


_CORNER_UP_WXYZ = _corner_up_wxyz()


def _safe_name(name: str) -> str:
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in name) or "unnamed"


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


def set_initial_camera(server: viser.ViserServer, position: PointLike = (1.8, 1.4, 1.2),
                       look_at: PointLike = (0.2, 0.1, 0.6), fov_deg: float = 50.0) -> None:
    """Camera pose for new clients and for "Reset view" (world coordinates, metres).

    The default frames the iiwa's workspace with the course's two goals; a narrower field
    of view than three.js' 75° keeps the arm from looking small and distorted.
    """
    server.initial_camera.position = tuple(float(v) for v in position)
    server.initial_camera.look_at = tuple(float(v) for v in look_at)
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
    return np.clip(arr, lo, hi)


# ----------------------------------------------------------------------------- geometry

def _load_mesh_trimesh(path: str, scale: np.ndarray) -> list[tuple[Rgb, np.ndarray, np.ndarray]] | None:
    """A mesh file as [(colour, vertices, faces)], one entry per material colour, or None.

    Parts are grouped by colour so each becomes one plain viser mesh with the same
    material model as the primitives (consistent lighting, no textures to ship).
    .dae needs the `pycollada` package; .stl/.obj load with trimesh alone.
    """
    try:
        import trimesh
    except ImportError:
        return None
    try:
        loaded = trimesh.load(path, force="scene")
        groups: dict[Rgb, list[tuple[np.ndarray, np.ndarray]]] = {}
        for mesh in loaded.dump():
            if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
                continue
            groups.setdefault(_part_color(mesh), []).append((np.asarray(mesh.vertices), np.asarray(mesh.faces)))
    except Exception as exc:  # any loader failure → next fallback, the scene must still come up
        log.info("trimesh could not load %s (%s); falling back", path, exc)
        return None
    out = []
    for color, parts in groups.items():
        offsets = np.cumsum([0] + [len(v) for v, _ in parts[:-1]])
        vertices = np.concatenate([v for v, _ in parts]) * scale
        faces = np.concatenate([f + o for (_, f), o in zip(parts, offsets, strict=False)])
        out.append((color, vertices.astype(np.float32), faces.astype(np.uint32)))
    return out or None


def _part_color(mesh: Any) -> Rgb:
    """The dominant colour of a trimesh part: its material colour, else its mean vertex or
    face colour, else light grey."""
    visual = mesh.visual
    material = getattr(visual, "material", None)
    main = getattr(material, "main_color", None)
    if visual.kind == "texture" and main is not None:
        c = np.asarray(main, dtype=float)[:3]
    elif visual.kind == "vertex":
        c = np.asarray(visual.vertex_colors, dtype=float).reshape(-1, 4)[:, :3].mean(axis=0)
    elif visual.kind == "face":
        c = np.asarray(visual.face_colors, dtype=float).reshape(-1, 4)[:, :3].mean(axis=0)
    else:
        c = np.array([200.0, 200.0, 200.0])
    return int(c[0]), int(c[1]), int(c[2])


def _bvh_arrays(shape: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(vertices, faces) of a coal BVH mesh (already loaded and scaled by pinocchio)."""
    try:
        vertices = np.asarray(shape.vertices(), dtype=np.float32)
        faces = np.array([[t[0], t[1], t[2]] for t in (shape.tri_indices(i) for i in range(shape.num_tris))],
                         dtype=np.uint32)
    except Exception:
        return None
    if len(vertices) == 0 or len(faces) == 0:
        return None
    return vertices, faces


def _capsule_arrays(radius: float, length: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices/faces of a capsule along z: cylinder part `length`, hemispherical caps."""
    import trimesh

    mesh = trimesh.creation.capsule(height=length, radius=radius, count=[24, 24])
    return np.asarray(mesh.vertices, dtype=np.float32), np.asarray(mesh.faces, dtype=np.uint32)


def _add_geometry(scene: viser.SceneApi, name: str, geom: pin.GeometryObject,
                  opacity: float | None, color_override: Rgb | None) -> list[viser.SceneNodeHandle]:
    """One visual geometry as viser nodes (one per colour), placed in its parent-joint frame."""
    shape = geom.geometry
    kind = type(shape).__name__
    position, wxyz = _xyz_wxyz(geom.placement)
    color = color_override or _rgb(geom.meshColor)
    if opacity is None and float(geom.meshColor[3]) < 0.999:
        opacity = float(geom.meshColor[3])
    common: dict[str, Any] = {"position": position, "wxyz": wxyz, "opacity": opacity,
                                  "cast_shadow": opacity is None, "receive_shadow": opacity is None}

    if kind == "Cylinder":
        return [scene.add_cylinder(name, radius=float(shape.radius), height=2.0 * float(shape.halfLength),
                                   color=color, radial_segments=48, **common)]
    if kind == "Sphere":
        return [scene.add_icosphere(name, radius=float(shape.radius), color=color, subdivisions=4, **common)]
    if kind == "Box":
        return [scene.add_box(name, color=color, dimensions=2.0 * np.asarray(shape.halfSide, dtype=float),
                              flat_shading=False, **common)]
    if kind == "Capsule":
        v, f = _capsule_arrays(float(shape.radius), 2.0 * float(shape.halfLength))
        return [scene.add_mesh_simple(name, v, f, color=color, **common)]

    # A mesh file (panda & co.): trimesh keeps the file's colours; else coal's copy of the
    # triangles in the URDF colour; else a cylinder the size of the mesh.
    mesh_path = str(getattr(geom, "meshPath", "") or "")
    scale = np.asarray(getattr(geom, "meshScale", np.ones(3)), dtype=float)
    if mesh_path and Path(mesh_path).is_file():
        parts = _load_mesh_trimesh(mesh_path, scale)
        if parts is not None:
            return [scene.add_mesh_simple(f"{name}_{k}" if len(parts) > 1 else name, v, f,
                                          color=color_override or part_color, **common)
                    for k, (part_color, v, f) in enumerate(parts)]
    arrays = _bvh_arrays(shape)
    if arrays is not None:
        v, f = arrays
        return [scene.add_mesh_simple(name, v, f, color=color, **common)]
    # Nothing to draw from: a capsule-ish stand-in so the link is at least visible.
    return [scene.add_cylinder(name, radius=0.04, height=0.1, color=color, **common)]


# ----------------------------------------------------------------------------- helpers

class PointMarker:
    """A sphere at a point that can be moved or hidden (e.g. the desired ee point x_d)."""

    def __init__(self, scene: viser.SceneApi, name: str, radius: float = 0.015,
                 color: Rgb = theme.DESIRED_GREEN, opacity: float | None = None) -> None:
        self._handle = scene.add_icosphere(name, radius=radius, color=color, opacity=opacity,
                                           cast_shadow=False, visible=False)

    def set(self, x: PointLike | None) -> None:
        """Show the marker at `x` [m]; hide it for None or a non-finite point."""
        p = _finite_point(x)
        if p is None:
            self._handle.visible = False
            return
        self._handle.position = p
        self._handle.visible = True

    def remove(self) -> None:
        """Delete the marker from the scene."""
        self._handle.remove()


class GoalHandle:
    """A draggable goal: a translation-only gizmo carrying a sphere in the goal colour and
    a "goal 1" label.

    When `set_reachable(False, closest)` is called the goal says so three ways — colour,
    shape and text (a colour alone is lost on a colour-blind student and next to goal 1's
    pink): the sphere is replaced by a red diamond, the label reads "goal 1 · unreachable",
    and a small grey sphere at the closest reachable point appears, joined to the goal by
    a dashed line. `limits` keeps the gizmo in a box (see `workspace_box`): the browser
    stops the drag at its faces, and any position set from Python is clamped to it.
    """

    def __init__(self, scene: viser.SceneApi, name: str, position: PointLike, color: Rgb,
                 *, gizmo_scale: float = 0.15, radius: float = 0.03, limits: Box = NO_LIMITS) -> None:
        self.name = name
        self.color: Rgb = tuple(int(c) for c in color)  # type: ignore[assignment]
        self.limits: Box = limits
        p = _finite_point(position)
        if p is None:
            raise ValueError(f"goal {name!r} needs a finite 3D position, got {position!r}")
        p = clamp_to_box(p, limits)
        base = f"/goals/{_safe_name(name)}"
        self._scene = scene
        self._lock = threading.Lock()
        self._controls = scene.add_transform_controls(
            base, scale=gizmo_scale, disable_rotations=True, position=p, line_width=2.0,
            translation_limits=limits)
        self._marker = scene.add_icosphere(f"{base}/marker", radius=radius, color=self.color, cast_shadow=True)
        # A diamond (a cube on its corner): a different outline from the sphere at a glance.
        self._unreachable_marker = scene.add_box(
            f"{base}/unreachable", color=theme.UNREACHABLE_RED, dimensions=(1.5 * radius,) * 3,
            wxyz=_CORNER_UP_WXYZ, visible=False, cast_shadow=True)
        self._label = scene.add_label(f"{base}/label", name, position=(0.0, 0.0, 1.6 * radius),
                                      anchor="bottom-center", font_screen_scale=0.9)
        self._closest_marker = scene.add_icosphere(f"{base}_closest", radius=radius * 0.55,
                                                   color=theme.CLOSEST_GREY, visible=False, cast_shadow=False)
        self._gap = scene.add_line_segments(f"{base}_gap", points=np.zeros((1, 2, 3), np.float32),
                                            colors=theme.CLOSEST_GREY, thickness=0.004, visible=False)
        self._reachable = True
        self._closest: np.ndarray | None = None
        self._callbacks: list[tuple[Callable[[np.ndarray], None], bool]] = []
        self._controls.on_update(self._on_gizmo)

    @property
    def position(self) -> np.ndarray:
        """The goal position [m] (a copy)."""
        return np.array(self._controls.position, dtype=float)

    @position.setter
    def position(self, value: PointLike) -> None:
        p = _finite_point(value)
        if p is None:
            return
        self._controls.position = clamp_to_box(p, self.limits)
        self._refresh_gap()

    @property
    def label_text(self) -> str:
        """What the goal's label in the 3D view says."""
        return self._label.text

    @property
    def marker_shape(self) -> str:
        """"sphere" while reachable, "diamond" while not."""
        return "sphere" if self._marker.visible else "diamond"

    def set_limits(self, limits: Box) -> None:
        """Keep the gizmo in `limits` from now on (moves it inside if it is out)."""
        self.limits = limits
        self._controls.translation_limits = limits
        inside = clamp_to_box(self.position, limits)
        if not np.allclose(inside, self.position):
            self._controls.position = inside
            self._refresh_gap()

    @property
    def reachable(self) -> bool:
        """The last value given to `set_reachable`."""
        return self._reachable

    def on_move(self, callback: Callable[[np.ndarray], None], *, final_only: bool = False) -> Callable[[np.ndarray], None]:
        """Call `callback(position)` while the user drags the gizmo (every pose update and
        the release), or only on release with `final_only=True`. Returns `callback`, so it
        works as a decorator. Runs on viser's thread pool: post a command, don't compute."""
        self._callbacks.append((callback, final_only))
        return callback

    def _on_gizmo(self, event: Any) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            return
        p = _finite_point(self._controls.position)
        if p is None:
            return
        inside = clamp_to_box(p, self.limits)
        if not np.array_equal(inside, p):  # the browser clamps a drag; this catches anything else
            p = inside
            self._controls.position = p
        self._refresh_gap()
        for callback, final_only in list(self._callbacks):
            if final_only and phase != "end":
                continue
            try:
                callback(p.copy())
            except Exception:  # a bad callback must not kill the gizmo
                log.exception("goal %s: on_move callback failed", self.name)

    def set_reachable(self, ok: bool, closest: PointLike | None = None) -> None:
        """Mark the goal reachable (its own colour) or not (red, with the closest
        reachable point `closest` [m] shown in grey and joined by a dashed line)."""
        c = None if ok else _finite_point(closest)
        with self._lock:
            if ok == self._reachable and (c is None) == (self._closest is None) and (
                    c is None or np.allclose(c, self._closest)):  # type: ignore[arg-type]
                return
            self._reachable = bool(ok)
            self._closest = c
        self._marker.visible = ok
        self._unreachable_marker.visible = not ok
        if ok:
            self._label.text = self.name
        elif c is None:
            self._label.text = f"{self.name} · unreachable"
        else:
            gap_mm = 1e3 * float(np.linalg.norm(c - self.position))
            self._label.text = f"{self.name} · unreachable ({gap_mm:.0f} mm out)"
        if c is None:
            self._closest_marker.visible = False
            self._gap.visible = False
        else:
            self._closest_marker.position = c
            self._closest_marker.visible = True
        self._refresh_gap()

    def _refresh_gap(self) -> None:
        closest = self._closest
        if self._reachable or closest is None:
            return
        goal = self.position
        delta = closest - goal
        length = float(np.linalg.norm(delta))
        if length < 1e-6:
            self._gap.visible = False
            return
        n = max(1, min(60, int(length / 0.02)))  # 2 cm per dash + gap
        t0 = np.arange(n) / n
        t1 = t0 + 0.55 / n
        pts = np.stack([goal + t0[:, None] * delta, goal + t1[:, None] * delta], axis=1).astype(np.float32)
        self._gap.points = pts
        self._gap.visible = True

    def set_color(self, color: Rgb) -> None:
        """Change the goal colour (shown while the goal is reachable)."""
        self.color = tuple(int(c) for c in color)  # type: ignore[assignment]
        if self._reachable:
            self._marker.color = self.color

    def set_visible(self, visible: bool) -> None:
        """Show or hide the goal with its gizmo and reachability hints."""
        self._controls.visible = visible  # the markers and the label are its children
        self._closest_marker.visible = visible and self._closest is not None and not self._reachable
        self._gap.visible = self._closest_marker.visible

    def remove(self) -> None:
        """Delete the goal, its gizmo and its hints from the scene."""
        self._callbacks.clear()
        for handle in (self._gap, self._closest_marker, self._label, self._unreachable_marker, self._marker,
                       self._controls):
            handle.remove()


class PushHandle:
    """The push handle: a small translation gizmo carrying a blue cube, kept `offset` [m]
    away from the end effector, and a dashed tether from the end effector to it.

    It is deliberately unlike a goal (a cube, not a sphere; blue, not pink/yellow; smaller
    arrows; never on a goal — the dashboard picks the offset), so grabbing it never drags
    a goal by mistake. The spring's anchor is `position − offset`: with the handle at rest
    next to the end effector the spring force is zero.
    """

    def __init__(self, scene: viser.SceneApi, name: str = "/push", *, gizmo_scale: float = 0.1,
                 size: float = 0.04, color: Rgb = theme.FORCE_COLOR) -> None:
        self._controls = scene.add_transform_controls(name, scale=gizmo_scale, disable_rotations=True,
                                                      line_width=2.0, visible=False)
        self._marker = scene.add_box(f"{name}/marker", color=color, dimensions=(size, size, size), cast_shadow=False)
        self._tether = scene.add_line_segments(f"{name}_tether", points=np.zeros((1, 2, 3), np.float32),
                                               colors=color, thickness=0.002, visible=False)
        self.offset = np.array([0.0, 0.0, 0.2])

    @property
    def controls(self) -> viser.TransformControlsHandle:
        """The gizmo (for `on_update` callbacks)."""
        return self._controls

    @property
    def position(self) -> np.ndarray:
        """Where the handle is [m] (a copy)."""
        return np.array(self._controls.position, dtype=float)

    @position.setter
    def position(self, value: PointLike) -> None:
        p = _finite_point(value)
        if p is not None:
            self._controls.position = p

    @property
    def visible(self) -> bool:
        return bool(self._controls.visible)

    @visible.setter
    def visible(self, on: bool) -> None:
        self._controls.visible = bool(on)
        if not on:
            self._tether.visible = False

    def anchor(self) -> np.ndarray:
        """The spring's anchor: the handle position minus the offset [m]."""
        return self.position - self.offset

    def set_tether(self, ee: PointLike | None) -> None:
        """Dashes from the end effector `ee` [m] to the handle (None hides them)."""
        e = _finite_point(ee)
        if e is None or not self.visible:
            self._tether.visible = False
            return
        delta = self.position - e
        length = float(np.linalg.norm(delta))
        n = max(1, min(40, int(length / 0.02)))
        t0 = np.arange(n) / n
        pts = np.stack([e + t0[:, None] * delta, e + (t0 + 0.5 / n)[:, None] * delta], axis=1)
        self._tether.points = pts.astype(np.float32)
        self._tether.visible = True

    def remove(self) -> None:
        for handle in (self._tether, self._marker, self._controls):
            handle.remove()


def push_offset(ee: PointLike, goals: Sequence[PointLike], length: float = 0.2, clearance: float = 0.18) -> np.ndarray:
    """Where to put the push handle relative to the end effector `ee` [m]: the first of
    up, left, right, front, back, down (each `length` long) whose handle point is at least
    `clearance` from every goal; if none is, the one farthest from the nearest goal.

    After a task the end effector sits on the last goal, so a handle placed on the end
    effector would sit on that goal's gizmo (issue 12, item 6)."""
    e = np.asarray(ee, dtype=float).reshape(3)
    g = np.asarray(goals, dtype=float).reshape(-1, 3)
    best, best_gap = None, -1.0
    for d in ((0, 0, 1), (0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0), (0, 0, -1)):
        off = length * np.asarray(d, dtype=float)
        gap = float(np.min(np.linalg.norm(g - (e + off), axis=1))) if len(g) else np.inf
        if gap >= clearance:
            return off
        if gap > best_gap:
            best, best_gap = off, gap
    return best  # type: ignore[return-value]


class Trail:
    """The ee path over the last `max_points` points, drawn as line segments fading from
    pale (old) to `color` (new). Points closer than `min_spacing` [m] to the previous one
    are skipped, so a resting arm adds nothing and the browser is not flooded."""

    def __init__(self, scene: viser.SceneApi, name: str = "/trail", max_points: int = 300,
                 min_spacing: float = 0.002, color: Rgb = theme.TRAIL_COLOR, thickness: float = 0.004) -> None:
        if max_points < 2:
            raise ValueError("a trail needs max_points >= 2")
        self.max_points = int(max_points)
        self.min_spacing = float(min_spacing)
        self._points = np.zeros((self.max_points, 3))
        self._count = 0
        self._lock = threading.Lock()
        # Fixed-size arrays: the live segments sit at the end, unused ones collapse onto
        # the oldest point, so the colour ramp never has to be resent.
        n_seg = self.max_points - 1
        ramp = np.linspace(0.0, 1.0, n_seg + 1)[:, None]
        pale = np.array([245, 240, 235], dtype=float)
        shade = (pale * (1 - ramp) + np.asarray(color, dtype=float) * ramp).astype(np.uint8)
        colors = np.stack([shade[:-1], shade[1:]], axis=1)
        self._handle = scene.add_line_segments(name, points=np.zeros((n_seg, 2, 3), np.float32), colors=colors,
                                               thickness=thickness, visible=False)

    @property
    def points(self) -> np.ndarray:
        """The stored points, oldest first, shape (n, 3) [m]."""
        with self._lock:
            return self._points[: self._count].copy()

    def append(self, x: PointLike) -> None:
        """Add the ee position `x` [m] (ignored if not finite or too close to the last)."""
        p = _finite_point(x)
        if p is None:
            return
        with self._lock:
            if self._count and np.linalg.norm(p - self._points[self._count - 1]) < self.min_spacing:
                return
            if self._count == self.max_points:
                self._points[:-1] = self._points[1:]
                self._points[-1] = p
            else:
                self._points[self._count] = p
                self._count += 1
            n = self._count
            if n < 2:
                return
            segs = np.empty((self.max_points - 1, 2, 3), np.float32)
            live = self._points[:n]
            segs[:] = live[0]
            segs[-(n - 1):, 0] = live[:-1]
            segs[-(n - 1):, 1] = live[1:]
        self._handle.points = segs
        self._handle.visible = True

    def clear(self) -> None:
        """Forget all points and hide the trail."""
        with self._lock:
            self._count = 0
        self._handle.visible = False

    def remove(self) -> None:
        """Delete the trail from the scene."""
        self._handle.remove()


class ForceArrow:
    """An arrow for an applied force: starts at the point pushed, length ∝ |F|
    (`metres_per_newton`), capped at `max_length` [m]; hidden when the force is ~0."""

    def __init__(self, scene: viser.SceneApi, name: str = "/force", metres_per_newton: float = 0.005,
                 max_length: float = 0.6, color: Rgb = theme.FORCE_COLOR) -> None:
        self.metres_per_newton = float(metres_per_newton)
        self.max_length = float(max_length)
        self._handle = scene.add_arrows(name, points=np.array([[[0, 0, 0], [0, 0, 0.1]]], np.float32), colors=color,
                                        shaft_radius=0.008, head_radius=0.02, head_length=0.04, visible=False)

    def set(self, origin: PointLike | None, force: PointLike | None) -> None:
        """Draw force `force` [N] acting at `origin` [m]; None/non-finite/~0 hides it."""
        o, f = _finite_point(origin), _finite_point(force)
        if o is None or f is None:
            self._handle.visible = False
            return
        magnitude = float(np.linalg.norm(f))
        length = min(magnitude * self.metres_per_newton, self.max_length)
        if length < 1e-3:
            self._handle.visible = False
            return
        tip = o + f / magnitude * length
        self._handle.points = np.array([[o, tip]], np.float32)
        self._handle.visible = True

    def remove(self) -> None:
        """Delete the arrow from the scene."""
        self._handle.remove()


# ----------------------------------------------------------------------------- the scene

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
        if robot.visual_model is None:
            raise ValueError(f"robot {robot.name!r} was loaded without visuals (with_visuals=False)")
        self.robot = robot
        self.workspace: Box = workspace_box(robot)
        self._model = robot.model
        self._data = robot.model.createData()  # own Data: set_q runs on the UI thread
        self._visual_model = robot.visual_model
        scene = self.scene
        root = scene.add_frame(self.root, show_axes=False)
        self._robot_handles = [root]
        self._joint_frames = []
        parents: dict[int, str] = {0: self.root}
        for j in range(1, self._model.njoints):
            name = f"{self.root}/{_safe_name(self._model.names[j])}"
            frame = scene.add_frame(name, show_axes=False)
            parents[j] = name
            self._joint_frames.append(frame)
            self._robot_handles.append(frame)
        for i, geom in enumerate(self._visual_model.geometryObjects):
            parent = parents.get(int(geom.parentJoint), self.root)
            self._robot_handles += _add_geometry(scene, f"{parent}/{_safe_name(geom.name or f'geom_{i}')}",
                                                 geom, self._opacity, self._color_override)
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
        if arr.shape != (self._model.nq,) or not np.all(np.isfinite(arr)):
            return False
        with self._lock:
            pin.forwardKinematics(self._model, self._data, arr)
            poses = [pin.SE3ToXYZQUAT(self._data.oMi[j]) for j in range(1, self._model.njoints)]
            self._q = arr.copy()
            with self._atomic():
                for frame, v in zip(self._joint_frames, poses, strict=False):
                    frame.position = v[:3]
                    frame.wxyz = (v[6], v[3], v[4], v[5])
        return True

    @property
    def q(self) -> np.ndarray:
        """The joint vector last shown [rad] (a copy)."""
        return self._q.copy()

    def link_poses(self) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
        """(joint name, position, wxyz) of every joint frame as last shown."""
        for j, frame in enumerate(self._joint_frames, start=1):
            yield str(self._model.names[j]), np.array(frame.position), np.array(frame.wxyz)

    def set_visible(self, visible: bool) -> None:
        """Show or hide the arm (not the goals and markers)."""
        if self._robot_handles:
            self._robot_handles[0].visible = visible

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
