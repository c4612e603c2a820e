"""Joint PID with an anti-windup clamp: PD plus an integral that removes a steady error
(a constant push, a model error in g) — the worked example of a law with state."""

from __future__ import annotations

from typing import Annotated, Any

import msgspec
import numpy as np

from ..robot import Robot
from .base import Controller, Gain, per_joint
from .gain_meta import gain
from .pd import PD

PID_INTEGRAL_POLE = 2.0  # ω_I [1/s]: the default I = ω_I·P, an integral time constant P/I of 0.5 s
PID_ROUTH_SHARE = 0.05  # the default I stays under this share of each joint's bound D·P/M_ii
PID_INTEGRAL_SHARE = 0.5  # the integral torque's clamp as a share of each joint's effort limit
MIN_GAIN_INERTIA = 1e-3  # kg·m²: floor for M_ii so a near-massless joint still gets a gain


class PIDGains(msgspec.Struct, forbid_unknown_fields=True):
    """P [N·m/rad], I [N·m/(rad·s)], D [N·m·s/rad] and the integral torque's clamp
    tau_i_max [N·m], one value for all joints or one per joint."""

    P: Annotated[Gain, gain("P (joint stiffness)", "N·m/rad", range=(0.0, 10000.0),
                            help="τ = P(θd − θ) + …: pulls each joint to its reference")] = 100.0
    I: Annotated[Gain, gain("I (integral gain)", "N·m/(rad·s)", range=(0.0, 100000.0),
                            help="τ = … + clamp(I∫(θd − θ)dt): removes a steady error; stable while "
                                 "D·P > M·I per joint")] = 50.0
    D: Annotated[Gain, gain("D (joint velocity gain)", "N·m·s/rad", range=(0.0, 1000.0),
                            help="τ = … + D(θ̇d − θ̇): damps each joint")] = 10.0
    tau_i_max: Annotated[Gain, gain("Integral torque limit", "N·m", range=(0.0, 500.0),
                                    help="anti-windup: |I∫e dt| ≤ tau_i_max, the integral stops growing there")] = 50.0


class PID(Controller):
    """τ = P(θd − θ) + D(θ̇d − θ̇) + clamp(I·s, ±τ_I,max),  s = ∫(θd − θ)dt [rad·s].

    State s (one per joint), advanced once per tick with anti-windup (the integral stops
    where its torque reaches the clamp): s' = clamp(s + dt(θd − θ), ±τ_I,max / I) (joints
    with I = 0: not clamped). Gravity is compensated by the simulator, as for pd.
    """

    name = "pid"
    space = "joint"
    gains_type = PIDGains
    gains: PIDGains  # (typing only: what validate_gains returns for gains_type)
    sim_gravity_comp = True
    description = "joint PID with an anti-windup clamp on the integral torque"
    # measured on iiwa14: 0.18 / 0.17 mm at the goals, 0.003 mm final
    goal_tolerance_m = 1e-3
    final_tolerance_m = 2e-4

    @classmethod
    def robot_default_gains(cls, robot: Robot) -> dict[str, Any]:
        """pd's defaults for the arm (its tables or inertia scaling: `PD.robot_default_gains`)
        for P and D, and per joint I_i = min(ω_I·P_i, D_i·P_i / (20·M_ii)) (ω_I = 2 1/s):
        a 0.5 s integral time constant, kept 20× under the Routh–Hurwitz bound of
        M_ii·s³ + D_i·s² + P_i·s + I_i (stable while D·P > M·I; M_ii at the default
        posture: on iiwa14-course the course's light damping D = 2 caps the shoulder's I at
        2.9, where a quarter of the bound left a switch ringing at 10 mm). The integral
        torque's clamp: half of each joint's effort limit."""
        n = robot.nq
        pd = {**msgspec.structs.asdict(PD.gains_type()), **PD.robot_default_gains(robot)}
        P, D = per_joint(pd["P"], n, "P"), per_joint(pd["D"], n, "D")
        m = np.maximum(robot.mass_matrix(robot.clamp(robot.default_posture())).diagonal(), MIN_GAIN_INERTIA)
        I = np.minimum(PID_INTEGRAL_POLE * P, PID_ROUTH_SHARE * D * P / m)
        return {"P": P.tolist(), "D": D.tolist(), "I": I.tolist(),
                "tau_i_max": (PID_INTEGRAL_SHARE * robot.tau_max).tolist()}

    def _apply_gains(self) -> None:
        self.P = per_joint(self.gains.P, self.n, "P")
        self.I = per_joint(self.gains.I, self.n, "I")
        self.D = per_joint(self.gains.D, self.n, "D")
        self.tau_i_max = per_joint(self.gains.tau_i_max, self.n, "tau_i_max")
        with np.errstate(divide="ignore"):  # I = 0: no bound on that joint's (unused) integral
            self._s_max = np.where(self.I > 0, self.tau_i_max / np.where(self.I > 0, self.I, 1.0), np.inf)

    def state_size(self) -> int:
        return self.n

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        assert self.schedule is not None, "plan() or hold() first"
        q_des, dq_des, _ = self.schedule.sample(t)
        tau_i = np.minimum(np.maximum(self.I * self.state, -self.tau_i_max), self.tau_i_max)
        return self.P * (q_des - q) + self.D * (dq_des - dq) + tau_i

    def next_state(self, t: float, q: np.ndarray, dq: np.ndarray, dt: float) -> np.ndarray:
        """s' = clamp(s + dt(θd − θ), ±τ_I,max / I) [rad·s]."""
        assert self.schedule is not None, "plan() or hold() first"
        q_des, _, _ = self.schedule.sample(t)
        return np.minimum(np.maximum(self.state + dt * (q_des - q), -self._s_max), self._s_max)
