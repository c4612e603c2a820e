"""Cartesian impedance control with gravity compensation by the controller (question 4)."""

from __future__ import annotations

import math

import msgspec
import numpy as np

from .base import Controller, Gain, per_joint


class ImpedanceGains(msgspec.Struct, forbid_unknown_fields=True):
    """K: task stiffness [N/m]; d: task damping [N·s/m] (default 2√K, critical for unit mass);
    D: joint damping [N·m·s/rad]; joint_damping: the −Dθ̇ term on/off (the seed's two cases)."""

    K: Gain = 1000.0
    d: Gain = 2.0 * math.sqrt(1000.0)
    D: Gain = 0.1
    joint_damping: bool = True


class Impedance(Controller):
    """τ = Jᵀ(K(xd − x) + d(ẋd − ẋ)) + g(θ) − Dθ̇, with ẋ = Jθ̇.

    The simulator adds no gravity compensation (the course's question 4): g(θ) is the
    controller's. D_eff = d·JᵀJ + D·I.
    """

    name = "impedance"
    space = "task"
    gains_type = ImpedanceGains
    sim_gravity_comp = False
    description = "Cartesian impedance τ = Jᵀ(K(xd−x)+d(ẋd−ẋ)) + g − Dθ̇"

    def _apply_gains(self) -> None:
        self.K = per_joint(self.gains.K, 3, "K")
        self.d = per_joint(self.gains.d, 3, "d")
        self.D = per_joint(self.gains.D, self.n, "D")

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        x_des, dx_des, _ = self.schedule.sample(t)
        x, J = self.kinematics(q)
        force = self.K * (x_des - x) + self.d * (dx_des - J @ dq)
        tau = J.T @ force + self.robot.gravity(q)
        if self.gains.joint_damping:
            tau -= self.D * dq
        return tau
