"""What the UI reads of a run's ring-buffer log: the newest row, and a decimated window
(copies, taken under the loop's lock by `SimLoop.snapshot` / `SimLoop.window`)."""

from __future__ import annotations

import math

import numpy as np

from kuka_core.log import Log


def newest_row(log: Log) -> dict[str, np.ndarray] | None:
    """The newest logged row (copies), or None before the first tick."""
    if len(log) == 0:
        return None
    i = (log.count - 1) % log.capacity
    out = {k: a[i].copy() for k, a in log.arrays.items()}
    out["t"] = np.array(log.t[i])
    return out


def log_window(log: Log, seconds: float, dt: float, max_points: int = 300) -> dict[str, np.ndarray]:
    """The last `seconds` [s] of the log (ticks of `dt` [s]) in time order, decimated to ≤
    `max_points` rows, the newest kept (300: about one per pixel of a docked chart; the plots'
    websocket traffic is proportional to it, and a slow browser falls behind when it is too much)."""
    n = len(log)
    if n == 0:
        return {}
    keep = min(n, int(math.ceil(seconds / dt)))
    order = log._order()
    idx = np.arange(n)[order][-keep:] if isinstance(order, slice) else order[-keep:]
    step = max(1, int(math.ceil(keep / max_points)))
    idx = idx[::-1][::step][::-1]  # keep the newest row
    out = {k: a[idx] for k, a in log.arrays.items()}
    out["t"] = log.t[idx]
    out["saturated"] = log.saturated[idx]
    return out
