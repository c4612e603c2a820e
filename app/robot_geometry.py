"""A robot's visual geometry as viser scene nodes: primitives, mesh files, their colours.

One Pinocchio `GeometryObject` becomes one node per colour, placed in its parent joint's
frame (`RobotScene` moves the joint frames). Mesh files load through trimesh (keeping the
file's colours), else through coal's copy of the triangles, else a stand-in cylinder:
a missing or broken mesh never stops the scene from coming up.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import viser

from .theme import Rgb

log = logging.getLogger(__name__)


def _rgb(color: Sequence[float] | np.ndarray) -> Rgb:
    """An RGB(A) colour in 0–1 floats (URDF, coal) as 0–255 ints (viser)."""
    c = np.clip(np.asarray(color, dtype=float)[:3], 0.0, 1.0)
    return int(round(c[0] * 255)), int(round(c[1] * 255)), int(round(c[2] * 255))


def _xyz_wxyz(placement: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
    """(position, wxyz quaternion) of an SE3 placement."""
    v = pin.SE3ToXYZQUAT(placement)  # x y z qx qy qz qw
    return np.array(v[:3]), np.array((v[6], v[3], v[4], v[5]))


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
        if not isinstance(loaded, trimesh.Scene):  # force="scene" promises one; the stubs do not
            return None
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


def add_geometry(scene: viser.SceneApi, name: str, geom: pin.GeometryObject,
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
