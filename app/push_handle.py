"""The push handle: a small blue gizmo next to the end effector that pulls it by a spring,
and where to park it so it never sits on a goal.

Scene nodes: `/push` the gizmo, `/push/marker` its blue cube, `/push_tether` the dashes
from the end effector to it. The spring itself (f = k·(anchor − x)) is the dashboard's;
this module only says where the anchor is.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import viser

from . import theme
from .markers import dash_segments
from .sanitize import PointLike, finite_point
from .theme import Rgb

# Where the handle may be parked, in order of preference: up, left, right, front, back, down.
PARK_DIRECTIONS = ((0, 0, 1), (0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0), (0, 0, -1))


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
        p = finite_point(value)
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
        e = finite_point(ee)
        if e is None or not self.visible:
            self._tether.visible = False
            return
        self._tether.points = dash_segments(e, self.position, fill=0.5, max_dashes=40)
        self._tether.visible = True

    def remove(self) -> None:
        """Delete the handle, its cube and its tether from the scene."""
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
    offsets = [length * np.asarray(d, dtype=float) for d in PARK_DIRECTIONS]
    if len(g) == 0:
        return offsets[0]
    gaps = [float(np.min(np.linalg.norm(g - (e + off), axis=1))) for off in offsets]
    for off, gap in zip(offsets, gaps, strict=True):
        if gap >= clearance:
            return off
    return offsets[int(np.argmax(gaps))]  # argmax takes the first of equal gaps, as the order above
