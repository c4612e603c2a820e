"""The simulator: forward dynamics (Pinocchio ABA), integration, switches and a guard.

One control tick holds the commanded torque for `dt` seconds (zero-order hold) split into
`substeps` physics steps of h = dt/substeps. Per physics step:

    τ_total = sat(τ_ctrl + g(q)·[gravity_comp]) + Jᵀf_ext − D_model·q̇·[joint_damping]
    q̈ = ABA(q, q̇, τ_total)

Integrators (`integrator=`):
* ``"semi_implicit_euler"`` (default, the course's): q̇ += h·q̈; q += h·q̇. Symplectic for the
  unforced arm: energy oscillates but does not drift.
* ``"rk4"``: classical Runge–Kutta on (q, q̇) with τ held; 4 ABA calls per step, far smaller
  energy error per step, but *not* a cure for sampled-control instability (the torque is
  still held for dt; see docs/architecture.md).

Joint limits (``joint_limits="clamp"``, default): a joint that crosses a limit is put back on
it and its outward velocity is zeroed (an inelastic stop), and the step is flagged.
``"ignore"`` leaves the state alone (still flagged).

Guard: if q, q̇ or q̈ is non-finite, |q̇| > `max_velocity` or |q̈| > `max_acceleration`, the
step is rejected, the state stays at the last finite values and `Diverged` is raised with
the reason and time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import KukaLabError
from .robot import Robot

INTEGRATORS = ("semi_implicit_euler", "rk4")
JOINT_LIMIT_MODES = ("clamp", "ignore")
# max of a small vector without ndarray.max()'s Python-level wrapper (a tick calls it twice;
# NaN propagates the same way).
_vmax = np.maximum.reduce


class Diverged(KukaLabError, RuntimeError):
    """The state stopped being finite or physical; carries the reason and the sim time."""

    def __init__(self, reason: str, t: float) -> None:
        super().__init__(f"simulation diverged at t = {t:.4f} s: {reason}")
        self.reason = reason
        self.t = t


MAX_SUBSTEPS = 10_000  # physics steps per control tick; more would run for hours


@dataclass
class SimOptions:
    """Switches and numerics of the simulator (SI units)."""

    dt: float = 1e-3  # control period [s]
    substeps: int = 1
    integrator: str = "semi_implicit_euler"
    gravity_comp: bool = True  # the simulator adds g(q) to the command (course Q2/Q3)
    joint_damping: bool = False  # model's viscous damping −D·q̇ (0.5 N·m·s/rad on the iiwa)
    saturate: bool = True  # clip the commanded torque at the model's effort limits
    joint_limits: str = "clamp"
    max_velocity: float = 100.0  # guard [rad/s]: ~40× the iiwa's fastest joint
    max_acceleration: float = 1e6  # guard [rad/s²]

    def validate(self) -> None:
        """Raise ValueError with a sentence naming the bad option."""
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {self.dt}")
        if self.dt > 0.1:
            raise ValueError(f"dt = {self.dt} s is far too long for a control period (use ≤ 0.1 s)")
        if int(self.substeps) != self.substeps or self.substeps < 1:
            raise ValueError(f"substeps must be an integer ≥ 1, got {self.substeps}")
        if self.substeps > MAX_SUBSTEPS:
            # Not a memory risk but a time one: every sub-step is an ABA call (and the native
            # engine takes a C int).
            raise ValueError(f"substeps must be 1…{MAX_SUBSTEPS} physics steps per control tick, got {self.substeps}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator {self.integrator!r}; choose one of {', '.join(INTEGRATORS)}")
        if self.joint_limits not in JOINT_LIMIT_MODES:
            raise ValueError(f"unknown joint_limits mode {self.joint_limits!r}; choose one of {', '.join(JOINT_LIMIT_MODES)}")


@dataclass
class StepFlags:
    """What happened during the last control tick."""

    saturated: bool = False  # a commanded torque was clipped
    at_limit: bool = False  # a joint hit a position limit


class Simulator:
    """State (t, q, q̇) of one arm and the dynamics that advance it. Single-threaded."""

    def __init__(self, robot: Robot, options: SimOptions | None = None, q0: np.ndarray | None = None,
                 dq0: np.ndarray | None = None) -> None:
        self.robot = robot.clone()
        self.model, self.data = self.robot.model, self.robot.data
        self.options = options or SimOptions()
        self.options.validate()
        self.n = robot.nq
        self._inv_tau_max = 1.0 / self.robot.tau_max
        self._q_mid = 0.5 * (self.robot.q_upper + self.robot.q_lower)
        self._q_half = 0.5 * (self.robot.q_upper - self.robot.q_lower)
        self._v2_max = self.options.max_velocity ** 2
        self._a2_max = self.options.max_acceleration ** 2
        self.reset(q0, dq0)

    def set_armature(self, armature: np.ndarray) -> None:
        """Change the plant's joint armature (reflected rotor inertia) [kg·m²] from the next
        step on; the state is kept (a mid-run rotor-inertia switch)."""
        self.robot.set_armature(armature)
        self.model, self.data = self.robot.model, self.robot.data

    def reset(self, q0: np.ndarray | None = None, dq0: np.ndarray | None = None, t0: float = 0.0) -> None:
        """Back to (q0, dq0) at t0 (default: home at rest)."""
        self.q = self.robot.home() if q0 is None else self.robot.check_q(q0, "q0").copy()
        self.dq = np.zeros(self.n) if dq0 is None else self.robot.check_q(dq0, "dq0").copy()
        self.t0 = float(t0)
        self.t = float(t0)
        self.ddq = np.zeros(self.n)
        self.tau_applied = np.zeros(self.n)
        self.flags = StepFlags()
        self.steps = 0

    # -- physics -------------------------------------------------------------------------
    def command_torque(self, tau_ctrl: np.ndarray) -> np.ndarray:
        """The motor torque held over the tick: sat(τ_ctrl + g(q)·[gravity_comp]) [N·m].

        Sets `flags.saturated`. (Also leaves FK of the current q in `data`.)
        """
        if self.options.gravity_comp:  # (pin returns a new array: no copy needed)
            tau = tau_ctrl + pin.computeGeneralizedGravity(self.model, self.data, self.q)
        else:
            tau = np.array(tau_ctrl, dtype=float)
        saturated = False
        if self.options.saturate and _vmax(np.abs(tau) * self._inv_tau_max) > 1.0:
            saturated = True
            tau = np.minimum(np.maximum(tau, -self.robot.tau_max), self.robot.tau_max)
        self.flags.saturated = saturated
        return tau

    def external_torque(self, q: np.ndarray, force: np.ndarray | None) -> np.ndarray | None:
        """τ_ext = Jᵀ(q)·f for a world-frame force f [N] at the ee point."""
        if force is None:
            return None
        return self.robot.position_jacobian(q).T @ force

    def acceleration(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """q̈ = ABA(q, q̇, τ − D·q̇·[joint_damping]) [rad/s²]."""
        if self.options.joint_damping:
            tau = tau - self.robot.damping * dq
        return pin.aba(self.model, self.data, q, dq, tau)

    def step(self, tau_ctrl: np.ndarray, force: np.ndarray | None = None) -> StepFlags:
        """One control tick: `advance(command_torque(τ_ctrl), force)`."""
        return self.advance(self.command_torque(np.asarray(tau_ctrl, dtype=float)), force)

    def advance(self, tau_motor: np.ndarray, force: np.ndarray | None = None) -> StepFlags:
        """Integrate one control tick with the motor torque held; on blow-up raise Diverged
        and leave the state at its last finite value."""
        self.tau_applied = tau_motor
        h = self.options.dt / self.options.substeps
        q, dq = self.q, self.dq
        at_limit = False
        rk4 = self.options.integrator == "rk4"
        for _ in range(int(self.options.substeps)):
            tau_total = tau_motor
            if force is not None:
                tau_total = tau_motor + self.external_torque(q, force)
            if rk4:
                q, dq, ddq = self._rk4(q, dq, tau_total, h)
            else:
                ddq = self.acceleration(q, dq, tau_total)
                dq = dq + h * ddq
                q = q + h * dq
            # Cheap guard first (NaN fails every comparison); details only when it trips.
            if not (dq @ dq <= self._v2_max and ddq @ ddq <= self._a2_max):
                self._guard(q, dq, ddq)
            if _vmax(np.abs(q - self._q_mid) - self._q_half) > 0.0:
                q, dq = self._limits(q, dq)
                at_limit = True
        self.q, self.dq, self.ddq = q, dq, ddq
        self.steps += 1
        # t from the step count, not by accumulation: identical runs give identical t.
        self.t = self.t0 + self.steps * self.options.dt
        self.flags.at_limit = at_limit
        return self.flags

    def ee_state(self) -> tuple[np.ndarray, np.ndarray]:
        """(x [m], ẋ [m/s]) of the ee point at the current state, world frame."""
        pin.forwardKinematics(self.model, self.data, self.q, self.dq)
        x = pin.updateFramePlacement(self.model, self.data, self.robot.ee_id).translation
        dx = pin.getFrameVelocity(self.model, self.data, self.robot.ee_id, pin.LOCAL_WORLD_ALIGNED).linear
        return x, dx

    def _rk4(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q, q̇) ← RK4 step of ẋ = (q̇, q̈(q, q̇, τ)) with τ constant."""
        a1 = self.acceleration(q, dq, tau)
        v2 = dq + 0.5 * h * a1
        a2 = self.acceleration(q + 0.5 * h * dq, v2, tau)
        v3 = dq + 0.5 * h * a2
        a3 = self.acceleration(q + 0.5 * h * v2, v3, tau)
        v4 = dq + h * a3
        a4 = self.acceleration(q + h * v3, v4, tau)
        q_new = q + (h / 6.0) * (dq + 2 * v2 + 2 * v3 + v4)
        dq_new = dq + (h / 6.0) * (a1 + 2 * a2 + 2 * a3 + a4)
        return q_new, dq_new, a1

    def _limits(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Inelastic stop at the joint limits (mode "clamp"); "ignore" leaves the state."""
        if self.options.joint_limits != "clamp":
            return q, dq
        lo, hi = self.robot.q_lower, self.robot.q_upper
        below, above = q < lo, q > hi
        q = np.clip(q, lo, hi)
        dq = dq.copy()
        dq[below & (dq < 0)] = 0.0
        dq[above & (dq > 0)] = 0.0
        return q, dq

    def set_dt(self, dt: float) -> None:
        """Change the control period from now on (time restarts its count at the current t)."""
        SimOptions(dt=dt).validate()
        self.options.dt = float(dt)
        self.t0, self.steps = self.t, 0

    def _guard(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> None:
        t = self.t + self.options.dt
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq)) and np.all(np.isfinite(ddq))):
            raise Diverged("the state became non-finite (NaN/inf)", t)
        vmax = float(np.max(np.abs(dq)))
        if vmax > self.options.max_velocity:
            j = int(np.argmax(np.abs(dq)))
            raise Diverged(f"joint {j + 1} velocity {vmax:.3g} rad/s exceeds the guard {self.options.max_velocity:g} rad/s", t)
        amax = float(np.max(np.abs(ddq)))
        if amax > self.options.max_acceleration:
            j = int(np.argmax(np.abs(ddq)))
            raise Diverged(f"joint {j + 1} acceleration {amax:.3g} rad/s² exceeds the guard", t)

    # -- diagnostics -----------------------------------------------------------------------
    def energy(self) -> float:
        """Total mechanical energy ½q̇ᵀM q̇ + potential [J] of the current state."""
        kin = pin.computeKineticEnergy(self.model, self.data, self.q, self.dq)
        pot = pin.computePotentialEnergy(self.model, self.data, self.q)
        return float(kin + pot)
