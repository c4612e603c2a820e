"""Sampled-control stability: the margin that sees every gain, and the control-period choice.

Sampled-control stability: with τ held for a control period dt (zero-order hold) and
semi-implicit Euler, one mode of stiffness k and damping d per unit inertia has the step map
[[1 − dt²k, dt(1 − dt·d)], [−dt·k, 1 − dt·d]] on (θ, θ̇), and Jury's test on it gives
stability exactly when dt·d + dt²·k/2 < 2 (with k, d ≥ 0). For the arm,

    margin = dt · λmax(M⁻¹(D_eff + (dt/2)·K_eff)) < 2,
    K_eff = −∂τ/∂q,  D_eff = −∂τ/∂q̇,

(k = 0 gives the velocity-only dt·λmax(M⁻¹D_eff)). `stability_margin` takes K_eff and D_eff
by central finite differences of `compute` (minus the analytic ∂g/∂q of the simulator's held
gravity compensation g(q) where it acts), so it works unchanged for any controller, including a user's own. The
pencil is taken on the symmetric parts (skew parts, e.g. Coriolis, neither damp nor
stiffen), so for couplings that are far from symmetric it is an estimate.

Thresholds (the dashboard's colours): amber above 1, red at 1.6, unstable at 2.

The margin is a sampled-control bound: it cannot see a loop that is unstable in continuous
time, e.g. an integral term too strong for its damping (pid with P = 100, I = 200, D = 2 on
iiwa14-course: each joint's s³m + s²D + sP + I has a root in the right half-plane when
m > D·P/I = 1 kg·m², and the error drifts to 1.5 m at margin 1.35). The second number,
`growth_rate`, is the linearised closed loop over (q, q̇, law state) for one tick:

    δq̇' = δq̇ + dt·M⁻¹(−K δq − D_eff δq̇ + T δs)           (semi-implicit Euler, τ held)
    δq'  = δq + dt·δq̇'
    δs'  = S_q δq + S_q̇ δq̇ + S_s δs                          (the law's next_state)
    growth_rate = ln ρ(A) / dt  [1/s]                          ρ: spectral radius of A

with the plant's own ∂q̈/∂q, ∂q̈/∂q̇ (gravity, Coriolis: Pinocchio's ABA derivatives at the
held torque) added to the δq̇' row (δq̇' = … + dt(∂q̈/∂q δq + ∂q̈/∂q̇ δq̇)), T = ∂τ/∂s and S by
central differences of the law (built-ins only: a user's file has no state hooks and is never probed for them).
A growth rate above `GROWTH_UNSTABLE` (0.02/s: the error doubles in < 35 s) means the
linearised loop diverges. It is evaluated for laws with state only: for a pure law the
margin is the test (a joint PD with P, D > 0 is stable in continuous time), and a frozen
linearisation of a task-space law along its motion is no stability test (leaving the
singular home, impedance's JᵀF has a negative geometric stiffness for a moment: 0.5–68 /s
for rrc, impedance and osc on runs that converge).
"""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np
import pinocchio as pin

from .controllers import CONTROLLERS, make_controller
from .controllers.base import Controller
from .robot import Robot, symmetrize_upper
from .user_controller import UserCodeError

MARGIN_WARN = 1.0  # amber above, red at ≥ 1.6, unstable at 2
MARGIN_UNSTABLE = 2.0
GROWTH_UNSTABLE = 0.02  # growth rate of the linearised tick map above which a run is flagged [1/s]
STATE_FD_EPS = 1e-6  # state step of the central differences (units of the state)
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
    """K_eff = −∂τ/∂q [N·m/rad]: central differences of `controller.compute`, minus ∂g/∂q of
    the held gravity compensation g(q) of `gravity` (the plant) when the simulator adds it,
    which is Pinocchio's analytic derivative (as in the compiled engine's margin):

        K_eff[:, i] = −(τ(q + eps·e_i, q̇) − τ(q − eps·e_i, q̇)) / 2eps − ∂g/∂q[:, i]
    """
    n = q.size
    K = np.empty((n, n))
    for i in range(n):
        qp = q.copy()
        qm = q.copy()
        qp[i] += eps
        qm[i] -= eps
        K[:, i] = -(controller.compute(t, qp, dq) - controller.compute(t, qm, dq)) / (2 * eps)
    if gravity is not None:
        K -= gravity.gravity_jacobian(q)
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


def state_jacobians(controller: Controller, t: float, q: np.ndarray, dq: np.ndarray, dt: float,
                    eps_q: float = STIFFNESS_FD_EPS, eps_dq: float = DAMPING_FD_EPS,
                    eps_s: float = STATE_FD_EPS) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(T, S_q, S_q̇, S_s) of a law with state s (m = s.size) by central differences:
    T = ∂τ/∂s [N·m per unit of s] (n×m), and ∂s'/∂q, ∂s'/∂q̇, ∂s'/∂s of s' = next_state
    (m×n, m×n, m×m). The controller's state is restored (a built-in's compute and
    next_state read it, never write it)."""
    s0 = controller.state
    n, m = q.size, s0.size
    T, Sq, Sdq, Ss = np.empty((n, m)), np.empty((m, n)), np.empty((m, n)), np.empty((m, m))
    try:
        for j in range(m):
            sp, sm = s0.copy(), s0.copy()
            sp[j] += eps_s
            sm[j] -= eps_s
            controller.state = sp
            tp, np_ = controller.compute(t, q, dq), controller.next_state(t, q, dq, dt)
            controller.state = sm
            tm, nm = controller.compute(t, q, dq), controller.next_state(t, q, dq, dt)
            T[:, j] = (tp - tm) / (2 * eps_s)
            Ss[:, j] = (np_ - nm) / (2 * eps_s)
        controller.state = s0
        for i in range(n):
            e = np.zeros(n)
            e[i] = 1.0
            Sq[:, i] = (controller.next_state(t, q + eps_q * e, dq, dt)
                        - controller.next_state(t, q - eps_q * e, dq, dt)) / (2 * eps_q)
            Sdq[:, i] = (controller.next_state(t, q, dq + eps_dq * e, dt)
                         - controller.next_state(t, q, dq - eps_dq * e, dt)) / (2 * eps_dq)
    finally:
        controller.state = s0
    return T, Sq, Sdq, Ss


def tick_map(K: np.ndarray, D: np.ndarray, mass_matrix: np.ndarray, dt: float,
             state: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
             plant: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """A, the linearised one-tick map of (δq, δq̇, δs) (module docstring): K = K_eff
    [N·m/rad], D = D_eff [N·m·s/rad] of the command, M [kg·m²], dt [s], `state` the law's
    (T, S_q, S_q̇, S_s) from `state_jacobians` (None: a pure law), `plant` the plant's own
    (∂q̈/∂q, ∂q̈/∂q̇) at the held torque (Pinocchio's ABA derivatives: gravity, Coriolis;
    None: a bare inertia)."""
    n = K.shape[0]
    Minv = np.linalg.inv(mass_matrix)
    T, Sq, Sdq, Ss = state if state is not None else (np.zeros((n, 0)), np.zeros((0, n)), np.zeros((0, n)),
                                                      np.zeros((0, 0)))
    Aq, Av = plant if plant is not None else (np.zeros((n, n)), np.zeros((n, n)))
    m = Ss.shape[0]
    eye = np.eye(n)
    vel = np.hstack([dt * (Aq - Minv @ K), eye + dt * (Av - Minv @ D), dt * Minv @ T])  # δq̇' row
    pos = np.hstack([eye, np.zeros((n, n)), np.zeros((n, m))]) + dt * vel  # δq' = δq + dt·δq̇'
    return np.vstack([pos, vel, np.hstack([Sq, Sdq, Ss])])


def growth_rate(K: np.ndarray, D: np.ndarray, mass_matrix: np.ndarray, dt: float,
                state: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None,
                plant: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """ln ρ(A) / dt [1/s] of the linearised tick map A (`tick_map`): > 0 means a mode grows
    (by e per 1/growth seconds); inf for non-finite inputs."""
    if not all(np.all(np.isfinite(a)) for a in (K, D, *(state or ()), *(plant or ()))):
        return math.inf
    rho = float(np.max(np.abs(np.linalg.eigvals(tick_map(K, D, mass_matrix, dt, state, plant)))))
    return math.log(rho) / dt if rho > 0 else -math.inf


def plant_derivatives(robot: Robot, q: np.ndarray, dq: np.ndarray, tau: np.ndarray,
                      damping: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(∂q̈/∂q, ∂q̈/∂q̇) of the plant's q̈ = ABA(q, q̇, τ − damping·q̇) at the held motor
    torque τ [N·m] (Pinocchio's analytic ABA derivatives; `damping` [N·m·s/rad] when the
    simulator applies the model's viscous damping)."""
    tau_total = tau if damping is None else tau - damping * dq
    ddq_dq, ddq_dv, Minv = pin.computeABADerivatives(robot.model, robot.data, q, dq, tau_total)
    ddq_dv = np.array(ddq_dv)
    if damping is not None:
        Minv = symmetrize_upper(np.asarray(Minv))
        ddq_dv -= Minv * damping  # (Minv·diag(damping))
    return np.array(ddq_dq), ddq_dv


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


__all__ = ["CONTROL_PERIODS", "DAMPING_FD_EPS", "GROWTH_UNSTABLE", "MARGIN_UNSTABLE", "MARGIN_WARN", "STATE_FD_EPS",
           "STIFFNESS_FD_EPS", "choose_control_period", "control_period_at", "damping_matrix", "feedback_margin",
           "growth_rate", "is_builtin_law", "margin_from_damping", "plant_derivatives", "stability_margin",
           "state_jacobians", "stiffness_matrix", "tick_map"]
