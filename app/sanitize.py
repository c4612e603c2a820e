"""What the scene accepts from its callers, made safe before it reaches the browser.

Points that are missing, of the wrong size or not finite become None, which every scene
object reads as "hide it" (the invariant: no NaN ever reaches the scene); names from a
URDF become names viser's scene tree can hold (`/` separates nodes there).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

PointLike = Sequence[float] | np.ndarray  # a point or vector in 3D [m, N, …]


def finite_point(x: PointLike | None) -> np.ndarray | None:
    """`x` as a float array of shape (3,), or None if it is missing, not 3D or not finite."""
    if x is None:
        return None
    arr = np.asarray(x, dtype=float).reshape(-1)
    if arr.shape != (3,) or not np.all(np.isfinite(arr)):
        return None
    return arr


def node_name(name: str) -> str:
    """`name` with every character but letters, digits and `_-.` replaced by `_` (so a
    link called "a/b" stays one node), or "unnamed" for an empty name."""
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in name) or "unnamed"
