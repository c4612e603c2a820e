"""The per-tick log of a run: preallocated arrays (or a ring for the dashboard)."""

from __future__ import annotations

import math

import numpy as np

LOG_VECTORS: dict[str, str | int] = {"q": "n", "dq": "n", "q_des": "n", "dq_des": "n", "tau": "n", "x": 3, "x_des": 3, "dx": 3, "dx_des": 3}


class Log:
    """Per-tick arrays, preallocated (`capacity` ticks); `ring=True` keeps the newest only.

    Memory: (1 + 5n + 12) float64 + 2 bools per tick: for n = 7, 386 bytes per tick,
    23.2 MB for 60 s at 1 kHz (a headless run also tabulates its reference: 3 × 7 or 3 × 3
    float64 more per tick, 168 / 72 bytes). `n_state` > 0 adds a "state" array: a law's
    state at each tick (`Controller.state`, columns state0…; 8·n_state bytes per tick),
    zero-padded for a law with a shorter state.

    The stability margin (`stability.feedback_margin`, what the status line shows) is a
    piecewise-constant column: the Runner calls `mark_margin` each time it recomputes it
    (every `runner.MARGIN_EVERY_S` of sim time and after a switch, controller or period
    change), and row i holds the value marked last at or before it (NaN before any mark, and
    for a user's law that is not probed). It costs one (row, value) pair per update, not a
    float per tick; `column("margin")` expands it.
    """

    def __init__(self, n: int, capacity: int, ring: bool = False, n_state: int = 0) -> None:
        self.n, self.capacity, self.ring, self.n_state = n, int(capacity), ring, int(n_state)
        # A headless log is read only up to its count (`column`), and every row below it is
        # written whole (by `append` or the engine), so its arrays start uninitialised: zeroing
        # 12 000 rows is a 4.6 MB memset per run where a sweep worker reuses freed blocks
        # (~0.4 ms). A ring (the dashboard) is read by index too: it starts at zero.
        alloc = np.zeros if ring else np.empty
        self.t = alloc(self.capacity)
        widths = {**LOG_VECTORS, **({"state": self.n_state} if self.n_state else {})}
        self.arrays: dict[str, np.ndarray] = {k: alloc((self.capacity, n if isinstance(d, str) else d))
                                              for k, d in widths.items()}
        self.saturated = alloc(self.capacity, dtype=bool)
        self.at_limit = alloc(self.capacity, dtype=bool)
        self.count = 0  # ticks appended in total
        # (row from which it holds, margin): rows are absolute tick counts, so a ring keeps
        # the marks of its window only (the last one before it included).
        self.margin_marks: list[tuple[int, float]] = []

    @classmethod
    def over(cls, n: int, t: np.ndarray, arrays: dict[str, np.ndarray], saturated: np.ndarray, at_limit: np.ndarray,
             marks: list[tuple[int, float]] | None = None) -> Log:
        """A full (not ring) log over existing arrays, not copied (memory-mapped files:
        `log_stream.StreamCut.log`); `arrays` holds LOG_VECTORS' fields (and "state")."""
        log = cls.__new__(cls)
        log.n, log.capacity, log.ring = int(n), len(t), False
        log.n_state = int(arrays["state"].shape[1]) if "state" in arrays else 0
        log.t, log.arrays, log.saturated, log.at_limit = t, dict(arrays), saturated, at_limit
        log.count = len(t)
        log.margin_marks = list(marks or [])
        return log

    def mark_margin(self, margin: float, row: int | None = None) -> None:
        """The stability margin from absolute row `row` on (default: the next row appended; rows
        in ascending order). A new value replaces one marked at the same row; an unchanged
        value adds nothing."""
        marks, value = self.margin_marks, float(margin)
        at = self.count if row is None else int(row)
        if marks and marks[-1][0] == at:
            marks.pop()
        if marks and (marks[-1][1] == value or (math.isnan(marks[-1][1]) and math.isnan(value))):
            return
        marks.append((at, value))
        if self.ring and len(marks) > 1 and marks[1][0] <= at - self.capacity:
            oldest = at - self.capacity  # (the first row still in the window)
            keep = next(k for k in range(len(marks) - 1, -1, -1) if marks[k][0] <= oldest)
            del marks[:keep]

    def margin_rows(self, start: int, stop: int) -> np.ndarray:
        """The margin of the absolute rows start … stop − 1 (piecewise constant, see the class)."""
        rows = np.arange(int(start), int(stop))
        marks = self.margin_marks
        if not marks:
            return np.full(rows.size, np.nan)
        at = np.array([m[0] for m in marks])
        values = np.array([m[1] for m in marks] + [np.nan])  # (index −1: before the first mark)
        return values[np.searchsorted(at, rows, side="right") - 1]

    def append(self, t: float, q: np.ndarray, dq: np.ndarray, q_des: np.ndarray, dq_des: np.ndarray, tau: np.ndarray,
               x: np.ndarray, x_des: np.ndarray, dx: np.ndarray, dx_des: np.ndarray, saturated: bool,
               at_limit: bool, state: np.ndarray | None = None) -> None:
        i = self.count % self.capacity if self.ring else self.count
        if i >= self.capacity:
            self._grow()  # a mid-run dt change can need more rows than planned
        a = self.arrays
        self.t[i] = t
        a["q"][i] = q
        a["dq"][i] = dq
        a["q_des"][i] = q_des
        a["dq_des"][i] = dq_des
        a["tau"][i] = tau
        a["x"][i] = x
        a["x_des"][i] = x_des
        a["dx"][i] = dx
        a["dx_des"][i] = dx_des
        if self.n_state:  # (a row holds the first n_state values; the rest stay zero)
            k = min(self.n_state, 0 if state is None else state.size)
            a["state"][i, :k] = state[:k] if state is not None else ()
            a["state"][i, k:] = 0.0
        self.saturated[i] = saturated
        self.at_limit[i] = at_limit
        self.count += 1

    def reserve(self, n: int) -> None:
        """Make room for n more rows (no-op for a ring, which overwrites its oldest)."""
        while not self.ring and self.count + n > self.capacity:
            self._grow()

    def _grow(self) -> None:
        extra = max(self.capacity, 1)
        self.t = np.concatenate([self.t, np.zeros(extra)])
        self.arrays = {k: np.concatenate([a, np.zeros((extra, a.shape[1]))]) for k, a in self.arrays.items()}
        self.saturated = np.concatenate([self.saturated, np.zeros(extra, dtype=bool)])
        self.at_limit = np.concatenate([self.at_limit, np.zeros(extra, dtype=bool)])
        self.capacity += extra

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def _order(self) -> np.ndarray | slice:
        if not self.ring or self.count <= self.capacity:
            return slice(0, len(self))
        start = self.count % self.capacity
        return np.r_[start:self.capacity, 0:start]

    def column(self, name: str) -> np.ndarray:
        """A field in time order (a copy for rings, a view otherwise; "margin" always a copy)."""
        if name == "margin":
            return self.margin_rows(self.count - len(self), self.count)
        src = {"t": self.t, "saturated": self.saturated, "at_limit": self.at_limit}.get(name)
        if src is None:
            src = self.arrays[name]
        return src[self._order()]

    def as_dict(self) -> dict[str, np.ndarray]:
        """All fields in time order."""
        return {k: self.column(k) for k in ["t", *self.arrays, "saturated", "at_limit", "margin"]}

    @property
    def nbytes(self) -> int:
        return int(self.t.nbytes + sum(a.nbytes for a in self.arrays.values()) + self.saturated.nbytes + self.at_limit.nbytes)


def margin_marks(margin: np.ndarray) -> list[tuple[int, float]]:
    """A per-row margin column back as `Log.margin_marks`: (row, value) where it changes
    (NaN equal to NaN)."""
    m = np.asarray(margin, dtype=float)
    if m.size == 0:
        return []
    same = (m[1:] == m[:-1]) | (np.isnan(m[1:]) & np.isnan(m[:-1]))
    return [(int(k), float(m[k])) for k in np.flatnonzero(np.r_[True, ~same])]


__all__ = ["LOG_VECTORS", "Log", "margin_marks"]
