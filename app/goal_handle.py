"""A goal in the 3D view: a draggable gizmo with a sphere and a label that says, three ways
(colour, shape, text), when the goal cannot be reached and where the closest reachable
point is.

Scene nodes, under `/goals/<name>`: the gizmo; `/marker` its sphere; `/unreachable` the red
diamond shown instead of the sphere when out of reach; `/label` "goal 1" (and
"unreachable" when it is); `<name>_closest` the grey closest-reachable sphere and
`<name>_gap` the dashes to it.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

import numpy as np
import pinocchio as pin
import viser

from . import theme
from .markers import dash_segments
from .sanitize import PointLike, finite_point, node_name
from .theme import Rgb
from .ui_calls import on_event_loop
from .world import NO_LIMITS, Box, clamp_to_box

log = logging.getLogger(__name__)


def _corner_up_wxyz() -> tuple[float, float, float, float]:
    """The rotation that stands a cube on a corner: 45° about x, then atan(1/√2) about y."""
    R = pin.utils.rotate("y", float(np.arctan(1 / np.sqrt(2)))) @ pin.utils.rotate("x", np.pi / 4)
    q = pin.Quaternion(R)
    return float(q.w), float(q.x), float(q.y), float(q.z)


_CORNER_UP_WXYZ = _corner_up_wxyz()


def _int_rgb(color: Rgb) -> Rgb:
    """`color` as plain ints (a numpy row or floats would not compare or serialise alike)."""
    r, g, b = (int(c) for c in color)
    return r, g, b


def _same_point(a: np.ndarray | None, b: np.ndarray | None) -> bool:
    """Both None, or both points and equal to within `np.allclose`."""
    if a is None or b is None:
        return a is None and b is None
    return bool(np.allclose(a, b))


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
        self.color: Rgb = _int_rgb(color)
        self.limits: Box = limits
        p = finite_point(position)
        if p is None:
            raise ValueError(f"goal {name!r} needs a finite 3D position, got {position!r}")
        p = clamp_to_box(p, limits)
        base = f"/goals/{node_name(name)}"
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
        self._controls.on_update(on_event_loop(self._on_gizmo))  # (ui_calls: viser writes on its loop)

    @property
    def position(self) -> np.ndarray:
        """The goal position [m] (a copy)."""
        return np.array(self._controls.position, dtype=float)

    @position.setter
    def position(self, value: PointLike) -> None:
        p = finite_point(value)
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
        works as a decorator. Runs on viser's event loop (`ui_calls`): post a command, compute little."""
        self._callbacks.append((callback, final_only))
        return callback

    def _on_gizmo(self, event: viser.TransformControlsEvent) -> None:
        phase = getattr(event, "phase", "update")
        if phase == "start":
            return
        p = finite_point(self._controls.position)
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
        c = None if ok else finite_point(closest)
        with self._lock:
            if ok == self._reachable and _same_point(c, self._closest):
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
        if float(np.linalg.norm(closest - goal)) < 1e-6:
            self._gap.visible = False
            return
        self._gap.points = dash_segments(goal, closest, fill=0.55, max_dashes=60)
        self._gap.visible = True

    def remove(self) -> None:
        """Delete the goal, its gizmo and its hints from the scene."""
        self._callbacks.clear()
        for handle in (self._gap, self._closest_marker, self._label, self._unreachable_marker, self._marker,
                       self._controls):
            handle.remove()
