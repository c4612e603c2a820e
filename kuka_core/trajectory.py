"""Min-jerk point-to-point motion and schedules of several goals.

s(r) = 10r³ − 15r⁴ + 6r⁵,  ṡ = (30r² − 60r³ + 30r⁴)/T,  s̈ = (60r − 180r² + 120r³)/T²,
with r = t/T clamped to [0, 1]: zero velocity and acceleration at both ends, s(1) = 1.
(The seed report prints 5r⁵ and 60r⁴; both are typos, since s(1) must be 1 and ṡ(T) 0.)
Works on any array shape: joint vectors (n,) or ee points (3,).
"""

from __future__ import annotations

from collections.abc import Callable, Hashable
from dataclasses import dataclass

import numpy as np


def min_jerk_profile(t: float, duration: float) -> tuple[float, float, float]:
    """(s, ṡ [1/s], s̈ [1/s²]) of the min-jerk time scaling at time t for duration T.

    Clamped: s = 0 for t ≤ 0, s = 1 for t ≥ T, with ṡ = s̈ = 0 outside (0, T).
    """
    if duration <= 0:
        raise ValueError(f"segment duration must be positive, got {duration}")
    if t <= 0.0:
        return 0.0, 0.0, 0.0
    if t >= duration:
        return 1.0, 0.0, 0.0
    r = t / duration
    r2 = r * r
    r3 = r2 * r
    s = r3 * (10.0 - 15.0 * r + 6.0 * r2)
    ds = r2 * (30.0 - 60.0 * r + 30.0 * r2) / duration
    dds = r * (60.0 - 180.0 * r + 120.0 * r2) / (duration * duration)
    return s, ds, dds


def point_to_point(start: np.ndarray, end: np.ndarray, duration: float, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Min-jerk motion from `start` to `end` in `duration` seconds, at time `t`.

    Returns (position, velocity, acceleration): p = p0 + s(r)(p1 − p0), v = ṡ(p1 − p0),
    a = s̈(p1 − p0); clamped outside [0, T].
    """
    start = np.asarray(start, dtype=float)
    delta = np.asarray(end, dtype=float) - start
    s, ds, dds = min_jerk_profile(t, duration)
    return start + s * delta, ds * delta, dds * delta


# Quintic from a moving start: p(τ) = p0 + V·τ + c3τ³ + c4τ⁴ + c5τ⁵ (τ = t/T, V = v0·T),
# with p(1) = p1 and zero velocity/acceleration at τ = 1 and zero acceleration at τ = 0:
#   [1 1 1; 3 4 5; 6 12 20]·[c3 c4 c5]ᵀ = [Δ, −V, 0]ᵀ,  Δ = p1 − p0 − V.
# For V = 0 this is exactly min-jerk (10Δ, −15Δ, 6Δ).
_QUINTIC_INV = np.linalg.inv(np.array([[1.0, 1.0, 1.0], [3.0, 4.0, 5.0], [6.0, 12.0, 20.0]]))


def moving_start(start: np.ndarray, velocity: np.ndarray, end: np.ndarray, duration: float,
                 t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Quintic from `start` moving at `velocity` (zero acceleration) to rest at `end` in
    `duration` s: (position, velocity, acceleration) at t, clamped outside [0, T].

    Used when a plan is replaced mid-motion (new goal, controller switch): position *and*
    velocity stay continuous, so a moving arm is not braked to rest by the new plan.
    """
    if duration <= 0:
        raise ValueError(f"segment duration must be positive, got {duration}")
    p0, v0, p1 = (np.asarray(a, dtype=float) for a in (start, velocity, end))
    if t >= duration:
        return p1.copy(), np.zeros_like(p1), np.zeros_like(p1)
    if t <= 0.0:
        return p0.copy(), v0.copy(), np.zeros_like(p0)
    V = v0 * duration
    c3, c4, c5 = _QUINTIC_INV @ np.vstack([p1 - p0 - V, -V, np.zeros_like(V)])
    r = t / duration
    pos = p0 + V * r + c3 * r ** 3 + c4 * r ** 4 + c5 * r ** 5
    vel = (V + 3 * c3 * r ** 2 + 4 * c4 * r ** 3 + 5 * c5 * r ** 4) / duration
    acc = (6 * c3 * r + 12 * c4 * r ** 2 + 20 * c5 * r ** 3) / (duration * duration)
    return pos, vel, acc


# Tabulated plans by (waypoints, times, tick grid): `Schedule.tabulate`'s, a few kept per process.
_TABLES: dict[tuple[object, ...], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
_TABLES_KEPT = 4
# Tables derived from a tabulated (P, V, A) (`Schedule.derived`: the ee points a joint-space
# plan implies), by (table key, name); dropped with their table.
_DERIVED: dict[tuple[tuple[object, ...], Hashable], np.ndarray] = {}


@dataclass
class Schedule:
    """Min-jerk segments through a sequence of waypoints: waypoint k reached at `times[k]`.

    `points[0]` is the start (held until `times[0]`, usually 0), then each segment k runs
    from `points[k]` at `times[k]` to `points[k+1]` at `times[k+1]`. After the last time the
    last point is held. The course's task: points = [home, goal 1, goal 2], times = [0, 5, 10].
    With a non-zero `start_velocity` the first segment is `moving_start`'s quintic instead.
    """

    points: np.ndarray  # (K+1, d)
    times: np.ndarray  # (K+1,), strictly increasing
    start_velocity: np.ndarray | None = None  # (d,) velocity at points[0] [unit/s]

    def __post_init__(self) -> None:
        self._cache_t: float | None = None
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._table: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._table_key: tuple[object, ...] = ()
        self._table_t0, self._table_dt, self._table_n = 0.0, 1.0, 0
        self.points = np.atleast_2d(np.asarray(self.points, dtype=float))
        self.times = np.asarray(self.times, dtype=float).reshape(-1)
        if self.points.shape[0] != self.times.size or self.times.size < 1:
            raise ValueError("a schedule needs one time per point")
        if not (np.all(np.isfinite(self.points)) and np.all(np.isfinite(self.times))):
            raise ValueError("schedule points and times must be finite")
        if np.any(np.diff(self.times) <= 0):
            raise ValueError(f"waypoint times must increase strictly, got {self.times.tolist()}")
        if self.start_velocity is not None:
            v = np.asarray(self.start_velocity, dtype=float).reshape(-1)
            if v.shape != self.points.shape[1:] or not np.all(np.isfinite(v)):
                raise ValueError("start velocity must be finite, one value per coordinate")
            # A start at rest is plain min-jerk (and stays tabulable, bit for bit).
            self.start_velocity = v if np.any(v != 0.0) and self.times.size > 1 else None

    @classmethod
    def through(cls, start: np.ndarray, goals: list[np.ndarray] | np.ndarray, segment_time: float | list[float],
                t_start: float = 0.0) -> Schedule:
        """Start at `start` at `t_start`, then each goal after `segment_time` seconds more."""
        goals = np.atleast_2d(np.asarray(goals, dtype=float))
        seg = np.broadcast_to(np.asarray(segment_time, dtype=float), (goals.shape[0],))
        if np.any(~np.isfinite(seg)) or np.any(seg <= 0):
            raise ValueError(f"segment times must be positive seconds, got {np.asarray(segment_time).tolist()}")
        times = t_start + np.concatenate([[0.0], np.cumsum(seg)])
        return cls(np.vstack([np.asarray(start, dtype=float)[None, :], goals]), times)

    @property
    def end_time(self) -> float:
        """Time the last waypoint is reached [s]."""
        return float(self.times[-1])

    def tabulate(self, t0: float, dt: float, n: int) -> None:
        """Precompute samples at t0 + k·dt, k < n (vectorised), so `sample` is a lookup there.

        Used by headless runs, where every tick time is known in advance; values are the
        same as `sample` computes (same formula, evaluated on arrays). The table is shared,
        read-only, by every schedule of the same waypoints, times and tick grid (a sweep over
        gains plans the same motion for every run: ~1.5 ms of 12 000 rows, once per process).
        """
        if self.start_velocity is not None:
            return  # the quintic first segment is evaluated per call (only live re-plans use it)
        key = (self.points.tobytes(), self.points.shape, self.times.tobytes(), float(t0), float(dt), int(n))
        table = _TABLES.get(key)
        if table is None:
            table = self._evaluate(t0 + np.arange(n) * dt)
            for column in table:
                column.flags.writeable = False
            _TABLES[key] = table
            while len(_TABLES) > _TABLES_KEPT:  # (oldest first: dicts keep insertion order)
                old = next(iter(_TABLES))
                del _TABLES[old]
                for k in [k for k in _DERIVED if k[0] == old]:
                    del _DERIVED[k]
        self._table, self._table_key = table, key
        self._table_t0, self._table_dt, self._table_n = float(t0), float(dt), int(n)

    def tabulated(self, t0: float, dt: float, k0: int, n: int) -> bool:
        """Whether the samples at t0 + k·dt, k0 ≤ k < k0 + n, are rows of the table."""
        return (self._table is not None and t0 == self._table_t0 and dt == self._table_dt
                and k0 + n <= self._table_n)

    def derived(self, name: Hashable, make: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]
                ) -> np.ndarray | None:
        """A table computed from the tabulated (P, V, A) by `make` (row k from row k), made once
        and shared read-only like the table itself by every schedule of the same motion and
        grid, under `name` (which says what `make` computes: the same name, the same table);
        None when this schedule is not tabulated."""
        if self._table is None:
            return None
        key = (self._table_key, name)
        out = _DERIVED.get(key)
        if out is None:
            out = make(*self._table)
            out.flags.writeable = False
            if self._table_key in _TABLES:  # (a table already dropped keeps no derived one: it would never be)
                _DERIVED[key] = out
        return out

    def _evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, V, A) at the ascending times t, vectorised; the same expressions, in the same
        order, as `point_to_point` (so the same bits as `sample`). Not for a moving start.

        Segment k covers times[k] ≤ t < times[k+1] (the first one also every t before it, the
        last one every t after it): with t ascending, a slice of rows each, found by
        searchsorted (slices rather than boolean masks)."""
        # Worked on (d, rows): each joint's row is a contiguous run, where numpy's loops are
        # fast (a (rows, 1)·(d,) broadcast runs its inner loop over d = 7); the same products.
        d = self.points.shape[1]
        P = np.empty((d, t.size))
        V = np.zeros((d, t.size))
        A = np.zeros((d, t.size))
        last = self.times.size - 2
        if last < 0:  # one point: a hold
            P[:] = self.points[-1][:, None]
            return P.T.copy(), V.T.copy(), A.T.copy()
        starts = np.searchsorted(t, self.times, side="left")  # first row at or after each waypoint
        for k in range(last + 1):
            i0 = 0 if k == 0 else int(starts[k])
            i1 = t.size if k == last else int(starts[k + 1])
            if i1 <= i0:
                continue
            ta, tb = self.times[k], self.times[k + 1]
            T = tb - ta
            r = np.clip((t[i0:i1] - ta) / T, 0.0, 1.0)
            inside = (r > 0) & (r < 1)
            r2 = r * r
            s = np.where(r >= 1, 1.0, np.where(inside, r2 * r * (10.0 - 15.0 * r + 6.0 * r2), 0.0))
            ds = np.where(inside, r2 * (30.0 - 60.0 * r + 30.0 * r2) / T, 0.0)
            dds = np.where(inside, r * (60.0 - 180.0 * r + 120.0 * r2) / (T * T), 0.0)
            delta = (self.points[k + 1] - self.points[k])[:, None]
            P[:, i0:i1] = self.points[k][:, None] + s * delta
            V[:, i0:i1] = ds * delta
            A[:, i0:i1] = dds * delta
        return P.T.copy(), V.T.copy(), A.T.copy()  # (rows, d), C order: what the engine reads

    def samples(self, t0: float, dt: float, k0: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(P, V, A), each (n, d): `sample` at t0 + k·dt for k0 ≤ k < k0 + n — rows of the
        table when it was tabulated on that grid, else evaluated (the same values)."""
        if self._table is not None and self.tabulated(t0, dt, k0, n):
            P, V, A = self._table
            return P[k0:k0 + n], V[k0:k0 + n], A[k0:k0 + n]
        if n > 1 and self.start_velocity is None:
            return self._evaluate(t0 + np.arange(k0, k0 + n) * dt)
        rows = [self.sample(t0 + (k0 + i) * dt) for i in range(n)]
        if n == 1:
            return rows[0][0][None, :], rows[0][1][None, :], rows[0][2][None, :]
        return tuple(np.array(c) for c in zip(*rows, strict=True))  # type: ignore[return-value]

    def segment_index(self, t: float) -> int:
        """Index k of the segment active at t (0 … K−1), clamped at both ends."""
        times = self.times
        last = times.size - 2
        if last <= 0 or t < times[1]:
            return 0
        if t >= times[last]:
            return last
        return int(np.searchsorted(times, t, side="right")) - 1

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Desired (position, velocity, acceleration) at time t.

        The last sample is cached: a control tick asks for the same t several times
        (torque, logging, stability margin). Treat the returned arrays as read-only.
        """
        if t == self._cache_t:
            return self._cache  # type: ignore[return-value]
        if self._table is not None:
            k = int(round((t - self._table_t0) / self._table_dt))
            if 0 <= k < self._table_n and t == self._table_t0 + k * self._table_dt:
                P, V, A = self._table
                out = (P[k], V[k], A[k])
                self._cache_t, self._cache = t, out
                return out
        if self.times.size == 1:
            p = self.points[0]
            out = (p.copy(), np.zeros_like(p), np.zeros_like(p))
        else:
            k = self.segment_index(t)
            t0, t1 = self.times[k], self.times[k + 1]
            if k == 0 and self.start_velocity is not None and t >= t0:
                out = moving_start(self.points[0], self.start_velocity, self.points[1], t1 - t0, t - t0)
            else:
                out = point_to_point(self.points[k], self.points[k + 1], t1 - t0, t - t0)
        self._cache_t, self._cache = t, out
        return out
