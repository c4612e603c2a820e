"""Task- and joint-space metrics of a run (units in the names)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol

import numpy as np

from .controllers.base import Controller, GoalPlan
from .log import Log
from .sim import Diverged


class RunState(Protocol):
    """What the metrics read of a run (a `Runner` is one)."""

    log: Log
    dt: float
    plan: GoalPlan
    goal_times: list[float]
    diverged: Diverged | None
    margin: float
    max_margin: float
    growth_rate: float
    max_growth_rate: float
    controller: Controller


def _growth(runner: RunState) -> dict[str, float | None]:
    """growth_rate_per_s (now) and max_growth_rate_per_s (over the run): ln ρ(A)/dt of the
    linearised tick map over (q, q̇, law state), stability.growth_rate; > 0.02 is flagged.
    None (JSON null) for a pure law, which the stability margin covers."""
    now, worst = float(runner.growth_rate), float(runner.max_growth_rate)
    return {"growth_rate_per_s": None if math.isnan(now) else now,
            "max_growth_rate_per_s": None if math.isnan(worst) else worst}


SETTLE_TOL_M = 5e-3  # settling band for settling_time_s [m]


def _row_norms_sq(a: np.ndarray) -> np.ndarray:
    """Σ_j a[i, j]² per row (einsum: one pass, no (rows, width) temporary; a sweep takes the
    metrics of every run, and numpy's reductions along a 3- or 7-wide axis are slow)."""
    return np.einsum("ij,ij->i", a, a)


def compute_metrics(runner: RunState) -> dict[str, Any]:
    """The metrics of a Runner's run (see `log_metrics`)."""
    goals = np.asarray(runner.plan.requested, dtype=float)
    start = runner.plan.targets[-2] if len(goals) > 1 else None
    metrics = log_metrics(runner.log, runner.dt, goals, runner.goal_times, start, runner.diverged is not None,
                          runner.margin, runner.max_margin, runner.controller.space == "joint")
    return {**metrics, **_growth(runner)}


def log_metrics(log: Log, dt: float, goals: np.ndarray, goal_times: Sequence[float], last_start: np.ndarray | None,
                diverged: bool, margin: float, max_margin: float, joint_space: bool) -> dict[str, Any]:
    """Task- and joint-space metrics of a (possibly diverged) run's log; units in the names.

    `goals` (K, 3) [m] and `goal_times` [s] are the task the run ended with, `last_start` where
    its last segment started (None: the log's first position), `dt` the last control period [s].

    error_at_goal_m[k] = ‖x(t_k) − goal_k‖ at goal k's due time (null if the run stopped
    before); rms/max_error_m of ‖x_des − x‖; settling_time_s: from the last goal's due time
    until ‖x − goal‖ stays under 5 mm (null if never); effort = ∫‖τ‖² dt [N²·m²·s];
    overshoot_m: largest excursion past the last goal along the last segment's direction.
    """
    t, x, x_des, q, q_des, tau = (log.column(k) for k in ("t", "x", "x_des", "q", "q_des", "tau"))
    # Per-row durations: the control period may change during a run ("dt" events).
    row_dt = np.diff(t, append=t[-1] + dt) if len(t) else np.zeros(0)
    err = np.sqrt(_row_norms_sq(x_des - x))
    goals = np.asarray(goals, dtype=float)
    if len(t) == 0:  # stopped before its first tick (a non-finite torque at t = 0): nothing to measure
        return {"error_at_goal_m": [None] * len(goals), "final_error_m": None, "rms_error_m": None,
                "max_error_m": None, "effort": 0.0, "settling_time_s": None, "overshoot_m": None,
                "saturation_time_s": 0.0, "joint_limit_time_s": 0.0, "stability_margin": float(margin),
                "max_stability_margin": float(max_margin)}
    times = list(goal_times) or [float(t[-1])]
    at_goal: list[float | None] = []
    for g, tg in zip(goals, times, strict=False):  # after a hold `times` is [t_end], shorter than `goals`
        k = int(np.searchsorted(t, tg - 1e-9))
        # A goal due exactly at the end of the run is read off the last row.
        k = len(t) - 1 if k == len(t) and not diverged and tg <= t[-1] + dt + 1e-9 else k
        at_goal.append(float(np.linalg.norm(x[k] - g)) if k < len(t) else None)
    final_goal = goals[-1]
    dist_final = np.sqrt(_row_norms_sq(x - final_goal))
    after = t >= times[-1] - 1e-12
    settling = None
    if after.any() and not diverged:
        outside = np.where(after & (dist_final >= SETTLE_TOL_M))[0]
        if outside.size == 0:
            settling = 0.0
        elif outside[-1] < len(t) - 1:
            settling = float(t[outside[-1] + 1] - times[-1])
    start = x[0] if last_start is None else np.asarray(last_start, dtype=float)
    direction = final_goal - start
    overshoot = 0.0
    if np.linalg.norm(direction) > 1e-9 and after.any():
        u = direction / np.linalg.norm(direction)
        overshoot = float(max(0.0, np.max((x[after] - final_goal) @ u)))
    metrics: dict[str, Any] = {
        "error_at_goal_m": at_goal,
        "final_error_m": float(dist_final[-1]),
        "rms_error_m": float(np.sqrt(np.mean(err ** 2))),
        "max_error_m": float(np.max(err)),
        "effort": float(np.sum(_row_norms_sq(tau) * row_dt)),
        "settling_time_s": settling,
        "overshoot_m": overshoot,
        "saturation_time_s": float(np.sum(row_dt[log.column("saturated")])),
        "joint_limit_time_s": float(np.sum(row_dt[log.column("at_limit")])),
        "stability_margin": float(margin),
        "max_stability_margin": float(max_margin),
    }
    if joint_space:
        jerr = q_des - q
        metrics["joint_rms_error_rad"] = float(np.sqrt(np.mean(_row_norms_sq(jerr))))
        metrics["joint_max_error_rad"] = float(np.max(np.abs(jerr)))
    return metrics


__all__ = ["SETTLE_TOL_M", "RunState", "compute_metrics", "log_metrics"]
