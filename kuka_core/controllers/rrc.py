"""Resolved-rate control: task-space velocity resolved into joints (the course's question 3)."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np

from ..ik import damped_pinv
from .base import Controller, Desired, Gain, NonNegative, per_joint, posture_target
from .gain_meta import gain


class RRCGains(msgspec.Struct, forbid_unknown_fields=True):
    """P: task-space position gain [1/s]; D: joint velocity gain [N·m·s/rad];
    k_null: null-space posture gain [1/s]; nullspace: the posture term on/off;
    posture: θ0 [rad]; damping: DLS damping λ of J⁺ [m]."""

    P: Annotated[Gain, gain("P (task position gain)", "1/s", axes="task", range=(0.0, 100.0),
                            help="θ̇d = J⁺(P(xd − x) + ẋd) + …")] = 10.0
    D: Annotated[Gain, gain("D (joint velocity gain)", "N·m·s/rad", range=(0.0, 1000.0),
                            help="τ = D(θ̇d − θ̇); dt·λmax(M⁻¹D) < 2 for stability")] = 4.0
    k_null: Annotated[NonNegative, gain("k (null-space posture gain)", "1/s", kind="scalar", range=(0.0, 10.0),
                                        help="pulls toward θ0 in the null space of J")] = 1.0
    nullspace: Annotated[bool, gain("null-space posture term on", "", kind="switch")] = True
    posture: Annotated[list[float], gain("posture θ0", "rad", kind="posture", range=(-3.2, 3.2), minimum=None,
                                         help="the joint configuration the null-space term pulls toward")] = \
        msgspec.field(default_factory=lambda: [1.0, 1.0, -1.0, -1.0, 1.0, 1.0, 1.0])
    damping: Annotated[NonNegative, gain("DLS damping λ of J⁺", "m", kind="scalar", range=(0.0, 0.2),
                                         help="J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹: larger is smoother near singularities")] = 0.02


class ResolvedRate(Controller):
    """θ̇d = J⁺(P(xd − x) + ẋd) + k(I − J⁺J)(θ0 − θ);  τ = D(θ̇d − θ̇).

    xd is min-jerk in task space from the current ee position; J⁺ is damped least squares
    (the start, home, is singular). Gravity is compensated by the simulator. D_eff = D·I.
    """

    name = "rrc"
    space = "task"
    gains_type = RRCGains
    gains: RRCGains  # (typing only: what validate_gains returns for gains_type)
    sim_gravity_comp = True
    description = "resolved rate: θ̇d = J⁺(P(xd−x)+ẋd) + null-space posture, τ = D(θ̇d−θ̇)"
    # measured on iiwa14: 0.22 / 0.08 mm at the goals, 0.04 mm final
    goal_tolerance_m = 5e-4
    final_tolerance_m = 1e-4

    def _apply_gains(self) -> None:
        self.P = per_joint(self.gains.P, 3, "P")
        self.D = per_joint(self.gains.D, self.n, "D")
        self.theta0 = posture_target(self.gains.posture, self.robot)
        self.eye = np.eye(self.n)
        self._cmd_key: tuple[float, bytes] | None = None
        self._cmd: np.ndarray = np.zeros(self.n)

    def joint_velocity_command(self, t: float, q: np.ndarray) -> np.ndarray:
        """θ̇d = J⁺(P(xd − x) + ẋd) + k(I − J⁺J)(θ0 − θ) [rad/s] (cached per (t, q))."""
        key = (t, q.tobytes())
        if key == self._cmd_key:
            return self._cmd
        assert self.schedule is not None, "plan() or hold() first"
        x_des, dx_des, _ = self.schedule.sample(t)
        x, J = self.kinematics(q)
        J_pinv = damped_pinv(J, self.gains.damping)
        dq_des = J_pinv @ (self.P * (x_des - x) + dx_des)
        if self.gains.nullspace:
            dq_des += self.gains.k_null * ((self.eye - J_pinv @ J) @ (self.theta0 - q))
        self._cmd_key, self._cmd = key, dq_des
        return dq_des

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        return self.D * (self.joint_velocity_command(t, q) - dq)

    def desired(self, t: float, q: np.ndarray) -> Desired:
        d = super().desired(t, q)
        d.dq = self.joint_velocity_command(t, q)
        return d
