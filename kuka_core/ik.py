"""Position inverse kinematics of the end effector, as in the course, made robust.

The update is the course's: Δθ = J⁺(x_des − x), θ ← θ + αΔθ, optionally with the null-space
posture term (I − J⁺J)(θ0 − θ). Two changes make it dependable:

* J⁺ is **damped least squares** (`damped_pinv`), because the home pose q = 0 is singular
  (the 3×7 Jacobian has rank 1 there) and a bare pseudo-inverse either stalls or jumps.
* θ is projected into the joint limits after each step, and if the iteration stalls
  (a limit or a local minimum) it restarts from seeded random postures — deterministic, so
  the same call always returns the same θ.

An unreachable target is not an error: the result says `success=False` and gives the
closest position reached and its distance.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .robot import COURSE_POSTURE as _COURSE_POSTURE
from .robot import Robot

STALL_WINDOW = 20
FAR_ERROR_M = 1e3  # task errors beyond this are scaled down for the step (no arm reaches 1 km)
COURSE_POSTURE = np.array(_COURSE_POSTURE)
"""The course's null-space posture θ0 [rad] for the iiwa."""


@dataclass(frozen=True)
class IKResult:
    """Outcome of an IK solve.

    Attributes:
        q: best joint vector found (inside the joint limits) [rad].
        success: the error reached `tol`.
        error: ‖x_des − x(q)‖ at `q` [m].
        iterations: update steps used, over all restarts.
        closest: x(q), the closest position reached [m].
        time_ms: wall time of the solve [ms].
    """

    target: np.ndarray
    q: np.ndarray
    success: bool
    error: float
    iterations: int
    closest: np.ndarray
    time_ms: float

    def to_json(self) -> dict[str, Any]:
        """The CLI's JSON object: target, q, success, error, iterations, closest, time_ms."""
        return {"target": self.target.tolist(), "q": self.q.tolist(), "success": bool(self.success),
                "error": float(self.error), "iterations": int(self.iterations),
                "closest": self.closest.tolist(), "time_ms": float(self.time_ms)}


def damped_pinv(J: np.ndarray, damping: float) -> np.ndarray:
    """Damped least-squares inverse J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹ (λ = `damping`).

    Equals the Moore–Penrose pseudo-inverse as λ → 0 away from singularities and stays
    bounded (‖J⁺‖ ≤ 1/(2λ)) at them, so a singular pose gives a finite, useful step.
    """
    m = J.shape[0]
    A = J @ J.T
    if m == 3:
        return J.T @ _inv_sym3(A, damping * damping)
    return J.T @ np.linalg.solve(A + (damping * damping) * np.eye(m), np.eye(m))


def _inv_sym3(A: np.ndarray, shift: float) -> np.ndarray:
    """(A + shift·I)⁻¹ for a symmetric positive semi-definite 3×3 A, shift > 0, by the
    adjugate: ~10× faster than numpy.linalg for this size (it runs at 1 kHz in rrc)."""
    a, b, c = A[0, 0] + shift, A[0, 1], A[0, 2]
    d, e = A[1, 1] + shift, A[1, 2]
    f = A[2, 2] + shift
    c00, c01, c02 = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * c00 + b * c01 + c * c02
    if not det > 1e-300:  # not SPD (shift ≤ 0 at a singularity): the general solver says so
        return np.linalg.inv(A + shift * np.eye(3))
    return np.array([[c00, c01, c02],
                     [c01, a * f - c * c, b * c - a * e],
                     [c02, b * c - a * e, a * d - b * b]]) / det


def ik_step(J: np.ndarray, error: np.ndarray, q: np.ndarray, damping: float,
            posture: np.ndarray | None = None, nullspace_gain: float = 1.0) -> np.ndarray:
    """One course IK step Δθ = J⁺(x_des − x) [+ k(I − J⁺J)(θ0 − θ)] [rad].

    Args:
        J: 3×n position Jacobian at q. error: x_des − x(q) [m].
        posture: θ0; when given, the null-space term pulls θ toward it with gain k.
    """
    J_pinv = damped_pinv(J, damping)
    dq = J_pinv @ error
    if posture is not None:
        dq += nullspace_gain * ((np.eye(q.size) - J_pinv @ J) @ (posture - q))
    return dq


def _norm(e: np.ndarray) -> float:
    """‖e‖ [m]; math.hypot where the plain sum of squares would overflow (|e| ≳ 1e154)."""
    if float(np.max(np.abs(e))) < 1e150:
        return float(np.linalg.norm(e))
    return math.hypot(*e)


def _check_inputs(robot: Robot, target: np.ndarray, tol: float, step: float, max_iters: int) -> np.ndarray:
    target = np.asarray(target, dtype=float).reshape(-1)
    if target.shape != (3,):
        raise ValueError(f"target must have 3 values (x y z in m), got {target.size}")
    if not np.all(np.isfinite(target)):
        raise ValueError(f"target contains a non-finite value: {target.tolist()}")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tolerance must be a positive number of metres, got {tol}")
    if not (np.isfinite(step) and step > 0):
        raise ValueError(f"step must be a positive number, got {step}")
    if int(max_iters) < 1:
        raise ValueError(f"max iterations must be at least 1, got {max_iters}")
    return target


def solve_ik(robot: Robot, target: np.ndarray, q_init: np.ndarray | None = None, tol: float = 1e-3,
             step: float = 1.0, max_iters: int = 200, posture: np.ndarray | None = None,
             nullspace_gain: float = 1.0, damping: float = 0.02, restarts: int = 8,
             max_step_rad: float = 0.5, seed: int = 0) -> IKResult:
    """Solve x(θ) = target for θ, starting at `q_init` (default: home, q = 0).

    Iterates θ ← clip(θ + α·Δθ) with Δθ from `ik_step`; Δθ is capped at `max_step_rad`
    (infinity norm) so a far target near a singularity cannot fling the arm around.
    With `posture` it is the course's null-space IK. Stops when ‖x_des − x‖ < tol; if the
    first start fails within `max_iters`, up to `restarts` seeded random starts follow and
    the best θ over all is returned.

    Raises ValueError for non-finite/wrong-length inputs or non-positive tol/step/max_iters.
    """
    t0 = time.perf_counter()
    target = _check_inputs(robot, target, tol, step, max_iters)
    q = robot.home() if q_init is None else robot.clamp(robot.check_q(q_init, "initial q"))
    if posture is not None:
        posture = robot.check_q(posture, "posture")
    rng = np.random.default_rng(seed)
    best_q, best_x, best_err = q, robot.ee_position(q), np.inf
    iterations = 0
    for attempt in range(restarts + 1):
        if attempt > 0:
            q = robot.random_q(rng)
        err_window_start = np.inf
        use_posture = posture is not None
        for k in range(int(max_iters)):
            x, J = robot.position_and_jacobian(q)
            e = target - x
            err = _norm(e)
            if err < best_err:
                best_q, best_x, best_err = q, x, err
            if err < tol:
                break
            # Stalled (unreachable target, or pinned at a limit): <0.1 % progress in 20 steps.
            if k % STALL_WINDOW == 0:
                if err > (1.0 - 1e-3) * err_window_start:
                    if not use_posture:
                        break
                    # The damped J⁺ leaks a little of the posture pull into the task, so
                    # null-space IK plateaus just short of the target (~0.4 mm on the
                    # course's goals): finish with plain steps, which barely move the posture.
                    use_posture = False
                err_window_start = err
            # A target kilometres away (1e200 is a finite number) would overflow J⁺e; the
            # step is capped below anyway, so only the error's direction matters there.
            e_step = e if err <= FAR_ERROR_M else e * (FAR_ERROR_M / err)
            dq = step * ik_step(J, e_step, q, damping, posture if use_posture else None, nullspace_gain)
            peak = np.max(np.abs(dq))
            if peak > max_step_rad:
                dq *= max_step_rad / peak
            q = robot.clamp(q + dq)
            iterations += 1
        else:
            x = robot.ee_position(q)
            err = _norm(target - x)
            if err < best_err:
                best_q, best_x, best_err = q, x, err
        if best_err < tol:
            break
    return IKResult(target, best_q.copy(), bool(best_err < tol), best_err, iterations, best_x,
                    (time.perf_counter() - t0) * 1e3)


def solve_ik_nullspace(robot: Robot, target: np.ndarray, posture: np.ndarray | None = None, **kwargs: Any) -> IKResult:
    """Null-space IK: as `solve_ik`, pulling θ toward `posture` (default the robot's,
    `Robot.default_posture`: the course's θ0 on the iiwa)."""
    if posture is None:
        posture = robot.default_posture()
    return solve_ik(robot, target, posture=posture, **kwargs)
