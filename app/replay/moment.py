"""What a recorded run shows at a moment of its replay (no viser, no simulation).

`Recording` wraps an opened run (`kuka_core.runs.OpenedRun`): the arm from the logged joint
angles q, the desired point x_des and the end-effector trail from the logged x, the goals
and the push from the scenario's events (`kuka_core.timeline`: in force from the row the
event was applied at), and the stability margin from the log's `margin` column when the log
has one, else the run's largest margin from its run.json (None: not known).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kuka_core.runs import OpenedRun
from kuka_core.timeline import forces, goal_positions

TRAIL_POINTS = 300  # the dashboard's trail length (markers.Trail's default)
TRAIL_SPACING_S = 0.02  # one trail point per 20 ms of the run: the trail spans the last 6 s


@dataclass
class Moment:
    """A run at one log row: joint angles [rad], ee position and desired point [m], the goals
    shown (K, 3) [m], the push on the ee [N] (None: none), the trail (m, 3) [m], the margin."""

    row: int
    t: float
    q: np.ndarray
    x: np.ndarray
    x_des: np.ndarray
    goals: np.ndarray
    force: np.ndarray | None
    trail: np.ndarray
    margin: float | None
    margin_from_log: bool


class Recording:
    """An opened run's arrays and timeline, for replaying it."""

    def __init__(self, run: OpenedRun) -> None:
        self.run = run
        log = run.log
        self.t = log.column("t")
        self.q, self.x, self.x_des = log.column("q"), log.column("x"), log.column("x_des")
        self.margin_column: np.ndarray | None = run.margin  # (None: a log from before the margin column)
        sc = run.scenario
        moves = goal_positions(sc, self.t)
        self._goal_t = np.array([m[0] for m in moves])
        self._goals = [m[1] for m in moves]
        pushes = forces(sc, self.t)
        self._push_t = np.array([p[0] for p in pushes])
        self._pushes = [p[1] for p in pushes]
        dt = float(np.median(np.diff(self.t))) if len(self.t) > 1 else run.dt
        self._trail_stride = max(1, round(TRAIL_SPACING_S / max(dt, 1e-9)))

    @property
    def name(self) -> str:
        return self.run.name

    @property
    def duration(self) -> float:
        return float(self.t[-1]) if len(self.t) else 0.0

    def row_at(self, time: float) -> int:
        """The last row recorded at or before `time` [s] (0 before the start)."""
        k = int(np.searchsorted(self.t, time + 1e-12, side="right")) - 1
        return min(max(k, 0), len(self.t) - 1)

    def goals_at(self, time: float) -> np.ndarray:
        """The goals shown at `time` [s]: those of the last goals event applied by then."""
        i = int(np.searchsorted(self._goal_t, time + 1e-12, side="right")) - 1
        return self._goals[max(i, 0)]

    def force_at(self, time: float) -> np.ndarray | None:
        """The push in force at `time` [N] (None: no push, or a zero one)."""
        i = int(np.searchsorted(self._push_t, time + 1e-12, side="right")) - 1
        if i < 0:
            return None
        f = self._pushes[i]
        return f if np.any(f != 0) else None

    def margin_at(self, row: int) -> tuple[float | None, bool]:
        """(margin, True) from the log's margin column; else (the run's max margin, False)."""
        if self.margin_column is not None:
            v = float(np.asarray(self.margin_column[row]).reshape(-1)[0])
            return (v if np.isfinite(v) else None), True
        m = self.run.metrics.get("max_stability_margin")
        return (float(m) if isinstance(m, (int, float)) else None), False

    def at(self, time: float) -> Moment:
        """The run at the replay time `time` [s] (its row: `row_at`)."""
        k = self.row_at(time)
        tk = float(self.t[k])
        trail = self.x[k::-self._trail_stride][:TRAIL_POINTS][::-1]  # rows k, k − stride, …: it ends at the arm
        margin, from_log = self.margin_at(k)
        return Moment(row=k, t=tk, q=self.q[k], x=self.x[k], x_des=self.x_des[k], goals=self.goals_at(tk),
                      force=self.force_at(tk), trail=trail, margin=margin, margin_from_log=from_log)


__all__ = ["TRAIL_POINTS", "Moment", "Recording"]
