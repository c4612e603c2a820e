"""Sampled-control stability: the margin that sees every gain, and the control-period choice.

Sampled-control stability: with τ held for a control period dt (zero-order hold) and
semi-implicit Euler, one mode of stiffness k and damping d per unit inertia has the step map
[[1 − dt²k, dt(1 − dt·d)], [−dt·k, 1 − dt·d]] on (θ, θ̇), and Jury's test on it gives
stability exactly when dt·d + dt²·k/2 < 2 (with k, d ≥ 0). For the arm,

    margin = dt · λmax(M⁻¹(D_eff + (dt/2)·K_eff)) < 2,
    K_eff = −∂τ/∂q,  D_eff = −∂τ/∂q̇,

(k = 0 gives the velocity-only dt·λmax(M⁻¹D_eff)). `stability_margin` takes K_eff and D_eff
by central finite differences of `compute` (plus the simulator's held gravity compensation
g(q) where it acts), so it works unchanged for any controller, including a user's own. The
pencil is taken on the symmetric parts (skew parts, e.g. Coriolis, neither damp nor
stiffen), so for couplings that are far from symmetric it is an estimate.

Thresholds (the dashboard's colours): amber above 1, red at 1.6, unstable at 2.
"""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np

from .controllers import CONTROLLERS, make_controller
from .controllers.base import Controller
from .robot import Robot
from .user_controller import UserCodeError

MARGIN_WARN = 1.0  # amber above, red at ≥ 1.6, unstable at 2
MARGIN_UNSTABLE = 2.0
DAMPING_FD_EPS = 1e-4  # q̇ step of the central differences [rad/s]
STIFFNESS_FD_EPS = 1e-6  # q step of the central differences [rad]


def damping_matrix(controller: Controller, t: float, q: np.ndarray, dq: np.ndarray, eps: float = DAMPING_FD_EPS) -> np.ndarray:
    """D_eff = −∂τ/∂q̇ by central differences of `controller.compute` [N·m·s/rad]."""
    n = q.size
    D = np.empty((n, n))
    for i in range(n):
        dp = dq.copy()
        dm = dq.copy()
        dp[i] += eps
        dm[i] -= eps
        D[:, i] = -(controller.compute(t, q, dp) - controller.compute(t, q, dm)) / (2 * eps)
    return D


def stiffness_matrix(controller: Controller, t: float, q: np.ndarray, dq: np.ndarray,
                     gravity: Robot | None = None, eps: float = STIFFNESS_FD_EPS) -> np.ndarray:
    """K_eff = −∂τ/∂q by central differences [N·m/rad] of `controller.compute`, plus the
    held gravity compensation g(q) of `gravity` (the plant) when the simulator adds it."""
    n = q.size
    K = np.empty((n, n))
    for i in range(n):
        qp = q.copy()
        qm = q.copy()
        qp[i] += eps
        qm[i] -= eps
        tp = controller.compute(t, qp, dq)
        tm = controller.compute(t, qm, dq)
        if gravity is not None:
            tp = tp + gravity.gravity(qp)
            tm = tm + gravity.gravity(qm)
        K[:, i] = -(tp - tm) / (2 * eps)
    return K


def forward_feedback_matrices(controller: Controller, t: float, q: np.ndarray, dq: np.ndarray,
                              gravity: Robot | None = None, eps_q: float = STIFFNESS_FD_EPS,
                              eps_dq: float = DAMPING_FD_EPS) -> tuple[np.ndarray, np.ndarray]:
    """(K_eff, D_eff) by forward differences around one τ(q, q̇): 2n + 1 calls of `compute`
    instead of the central scheme's 4n, for laws that run in Python (a call there costs
    µs, not the compiled laws' ns). Error O(eps·∂²τ): 1e-6 relative for the course's laws.

        K_eff[:, i] = −(τ(q + eps_q·e_i, q̇) − τ(q, q̇)) / eps_q − ∂g/∂q[:, i]   [N·m/rad]
        D_eff[:, i] = −(τ(q, q̇ + eps_dq·e_i) − τ(q, q̇)) / eps_dq               [N·m·s/rad]

    The held gravity compensation's −∂g/∂q (when the simulator adds the plant `gravity`'s
    g(q)) is Pinocchio's analytic derivative."""
    n = q.size
    tau0 = np.asarray(controller.compute(t, q, dq), dtype=float)
    K = np.empty((n, n))
    D = np.empty((n, n))
    for i in range(n):
        qp = q.copy()
        qp[i] += eps_q
        K[:, i] = (tau0 - controller.compute(t, qp, dq)) / eps_q
        dp = dq.copy()
        dp[i] += eps_dq
        D[:, i] = (tau0 - controller.compute(t, q, dp)) / eps_dq
    if gravity is not None:
        K -= gravity.gravity_jacobian(q)
    return K, D


def stability_margin(controller: Controller, mass_matrix: np.ndarray, t: float, q: np.ndarray, dq: np.ndarray,
                     dt: float, gravity: Robot | None = None) -> float:
    """dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)): the sampled-control stability number; unstable at ≥ 2.

    `gravity`: the plant, when the simulator adds its g(q) to the held command (its −∂g/∂q
    is held stiffness too). The model's viscous damping acts continuously: not included.
    """
    probe = controller.probe_instance()
    K = stiffness_matrix(probe, t, q, dq, gravity)
    D = damping_matrix(probe, t, q, dq)
    return feedback_margin(K, D, mass_matrix, dt)


def feedback_margin(K: np.ndarray, D: np.ndarray, mass_matrix: np.ndarray, dt: float) -> float:
    """dt·λmax(M⁻¹(D + (dt/2)·K)) (dimensionless) for K [N·m/rad], D [N·m·s/rad] (both
    symmetrised), M [kg·m²], dt [s]; NaN/inf in K or D (a law that blows up under a small
    perturbation) give inf."""
    if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D))):
        return math.inf
    return margin_from_damping(D + 0.5 * dt * K, mass_matrix, dt)


def margin_from_damping(D: np.ndarray, mass_matrix: np.ndarray, dt: float) -> float:
    """dt·λmax(M⁻¹D) (dimensionless) for D [N·m·s/rad] (symmetrised here), M [kg·m²], dt [s]."""
    D = 0.5 * (D + D.T)
    L = np.linalg.cholesky(mass_matrix)
    Linv = np.linalg.inv(L)
    lam = np.linalg.eigvalsh(Linv @ D @ Linv.T)
    return float(dt * max(lam.max(), 0.0))


CONTROL_PERIODS = tuple(1e-3 / 2 ** k for k in range(5))  # 1, 1/2, 1/4, 1/8, 1/16 ms


def is_builtin_law(controller: Controller) -> bool:
    """A built-in law exactly (not a subclass, not a user's class under a built-in's name):
    a pure function of (t, q, q̇) that finite differences may call as often as they like."""
    return type(controller) is CONTROLLERS.get(controller.name)


def choose_control_period(robot: Robot, controller: Controller, goals: np.ndarray, segment_times: list[float],
                          q0: np.ndarray, target_margin: float = 1.2, gravity_comp: bool | None = None,
                          probe_user_code: bool = False) -> float:
    """The longest dt in {1, 1/2, 1/4, 1/8, 1/16} ms whose margin
    dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)) is ≤ `target_margin` (the shortest if none is).

    The margin is evaluated at rest at the start and at each goal's IK solution (the poses
    the arm passes through) and between; target 1.2 leaves a factor 1.7 to the bound.
    `robot` is the plant (its M decides); the controller computes with its own model.
    A user's law (not `is_builtin_law`) is probed only with `probe_user_code` (extra calls
    of its code); otherwise the answer is the course's 1 ms, without calling it.
    """
    if not (probe_user_code or is_builtin_law(controller)):
        return CONTROL_PERIODS[0]
    # An independent instance to plan (a user's file: its probe instance, never the real one).
    ctrl = (make_controller(controller.name, controller.robot, controller.gains) if controller.name in CONTROLLERS
            and type(controller) is CONTROLLERS[controller.name] else controller.probe_instance())
    info = ctrl.plan(0.0, q0, goals, segment_times)  # (planning never calls the law itself)
    poses = [q0, *info.q_goals]
    poses += [0.5 * (a + b) for a, b in pairwise(poses)]
    return control_period_at(ctrl, robot, poses, target_margin, gravity_comp=gravity_comp,
                             probe_user_code=probe_user_code)


def control_period_at(controller: Controller, robot: Robot, poses: list[np.ndarray], target_margin: float = 1.2,
                      t: float = 0.0, gravity_comp: bool | None = None, probe_user_code: bool = False) -> float:
    """`choose_control_period` for given poses (at rest), for a controller already planned
    or holding — cheap enough for a slider callback (no IK). K_eff and D_eff are taken once
    per pose; the margin, not linear in dt, is then evaluated per candidate period. A
    user's law: 1 ms without calling it, unless `probe_user_code`."""
    if not (probe_user_code or is_builtin_law(controller)):
        return CONTROL_PERIODS[0]
    dq0 = np.zeros(robot.nq)
    held_g = controller.sim_gravity_comp if gravity_comp is None else gravity_comp
    controller = controller.probe_instance()
    feedback = []
    for q in poses:
        try:
            K = stiffness_matrix(controller, t, q, dq0, robot if held_g else None)
            D = damping_matrix(controller, t, q, dq0)
        except UserCodeError:  # a user's law that fails when probed: its first real tick reports it
            continue
        feedback.append((K, D, robot.mass_matrix(q)))
    if not feedback:
        return CONTROL_PERIODS[0]
    for dt in CONTROL_PERIODS:
        try:
            worst = max(feedback_margin(K, D, M, dt) for K, D, M in feedback)
        except np.linalg.LinAlgError:
            worst = math.inf
        if worst <= target_margin:
            return dt
    return CONTROL_PERIODS[-1]


__all__ = [
    "CONTROL_PERIODS",
    "DAMPING_FD_EPS",
    "MARGIN_UNSTABLE",
    "MARGIN_WARN",
    "STIFFNESS_FD_EPS",
    "choose_control_period",
    "control_period_at",
    "damping_matrix",
    "feedback_margin",
    "is_builtin_law",
    "margin_from_damping",
    "stability_margin",
    "stiffness_matrix",
]
