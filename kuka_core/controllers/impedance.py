"""Cartesian impedance control with gravity compensation by the controller (question 4)."""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np

from .base import Controller, Gain, per_joint
from .gain_meta import gain


class ImpedanceGains(msgspec.Struct, forbid_unknown_fields=True):
    """K: task stiffness [N/m]; d: task damping [N·s/m] (default 2√K, critical for unit mass);
    D: joint damping [N·m·s/rad]; joint_damping: the −Dθ̇ term on/off (the seed's two cases)."""

    K: Annotated[Gain, gain("K (task stiffness)", "N/m", axes="task", range=(0.0, 500000.0),
                            help="the spring pulling the end effector to xd")] = 1000.0
    d: Annotated[Gain, gain("d (task damping)", "N·s/m", axes="task", range=(0.0, 10000.0),
                            help="damps the end effector's velocity error")] = 2.0 * math.sqrt(1000.0)
    D: Annotated[Gain, gain("Controller joint damping −Dθ̇", "N·m·s/rad", range=(0.0, 100.0),
                            help="the law's own −Dθ̇ term (not the model's joint friction)")] = 0.1
    joint_damping: Annotated[bool, gain("Controller joint damping term −Dθ̇ on", "", kind="switch",
                                        help="the seed's two cases: with and without −Dθ̇")] = True


class Impedance(Controller):
    """τ = Jᵀ(K(xd − x) + d(ẋd − ẋ)) + g(θ) − Dθ̇, with ẋ = Jθ̇.

    The simulator adds no gravity compensation (the course's question 4): g(θ) is the
    controller's. D_eff = d·JᵀJ + D·I.
    """

    name = "impedance"
    space = "task"
    gains_type = ImpedanceGains
    gains: ImpedanceGains  # (typing only: what validate_gains returns for gains_type)
    sim_gravity_comp = False
    description = "Cartesian impedance τ = Jᵀ(K(xd−x)+d(ẋd−ẋ)) + g − Dθ̇"
    # measured on iiwa14: 0.47 / 0.22 mm at the goals, 0.08 mm final
    goal_tolerance_m = 1e-3
    final_tolerance_m = 2e-4
    compare_rows = ({}, {"joint_damping": False})  # with and without its −Dθ̇ term (the seed's two cases)

    def _apply_gains(self) -> None:
        self.K = per_joint(self.gains.K, 3, "K")
        self.d = per_joint(self.gains.d, 3, "d")
        self.D = per_joint(self.gains.D, self.n, "D")

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        assert self.schedule is not None, "plan() or hold() first"
        x_des, dx_des, _ = self.schedule.sample(t)
        x, J = self.kinematics(q)
        force = self.K * (x_des - x) + self.d * (dx_des - J @ dq)
        tau = J.T @ force + self.robot.gravity(q)
        if self.gains.joint_damping:
            tau -= self.D * dq
        return tau
