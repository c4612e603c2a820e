"""What the dashboard draws on top of the arm: a point marker (the desired ee point x_d),
the ee trail and the push-force arrow.

Scene nodes (names given by `RobotScene`): `/desired` a green sphere, `/trail` the fading
line, `/force` the arrow. Each takes points that may be missing or not finite and hides
itself then, so a diverging run never sends a NaN.
"""

from __future__ import annotations

import threading

import numpy as np
import viser

from . import theme
from .sanitize import PointLike, finite_point
from .theme import Rgb

DASH_PERIOD_M = 0.02  # one dash and its gap


def dash_segments(start: np.ndarray, end: np.ndarray, *, fill: float, max_dashes: int) -> np.ndarray:
    """A dashed line from `start` to `end` [m] as line segments, shape (n, 2, 3) float32: one
    dash per `DASH_PERIOD_M` of length (1 … `max_dashes` of them), each `fill` (0–1) of its
    period long, the first starting at `start`."""
    delta = end - start
    n = max(1, min(max_dashes, int(float(np.linalg.norm(delta)) / DASH_PERIOD_M)))
    t0 = np.arange(n) / n
    return np.stack([start + t0[:, None] * delta, start + (t0 + fill / n)[:, None] * delta], axis=1).astype(np.float32)


class PointMarker:
    """A sphere at a point that can be moved or hidden (e.g. the desired ee point x_d)."""

    def __init__(self, scene: viser.SceneApi, name: str, radius: float = 0.015,
                 color: Rgb = theme.DESIRED_GREEN, opacity: float | None = None) -> None:
        self._handle = scene.add_icosphere(name, radius=radius, color=color, opacity=opacity,
                                           cast_shadow=False, visible=False)

    def set(self, x: PointLike | None) -> None:
        """Show the marker at `x` [m]; hide it for None or a non-finite point."""
        p = finite_point(x)
        if p is None:
            self._handle.visible = False
            return
        self._handle.position = p
        self._handle.visible = True

    def remove(self) -> None:
        """Delete the marker from the scene."""
        self._handle.remove()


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
        p = finite_point(x)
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

    def set_points(self, points: np.ndarray) -> None:
        """Replace the trail by `points` (m, 3) [m], oldest first (the last `max_points`; the
        non-finite ones dropped), sent as one message (a replay redraws it every frame)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        pts = pts[np.all(np.isfinite(pts), axis=1)][-self.max_points:]
        with self._lock:
            n = self._count = len(pts)
            self._points[:n] = pts
            if n < 2:
                self._handle.visible = False
                return
            segs = np.empty((self.max_points - 1, 2, 3), np.float32)
            segs[:] = pts[0]
            segs[-(n - 1):, 0] = pts[:-1]
            segs[-(n - 1):, 1] = pts[1:]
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
        o, f = finite_point(origin), finite_point(force)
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
