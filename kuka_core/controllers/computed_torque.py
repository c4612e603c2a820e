"""Computed-torque (inverse dynamics) control in joint space."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np
import pinocchio as pin

from .base import Controller, Gain, per_joint
from .gain_meta import gain


class ComputedTorqueGains(msgspec.Struct, forbid_unknown_fields=True):
    """Kp [1/s²] and Kd [1/s]: the desired closed-loop error dynamics ë + Kd ė + Kp e = 0."""

    Kp: Annotated[Gain, gain("Kp (error stiffness)", "1/s²", range=(0.0, 2000.0),
                             help="ë + Kd ė + Kp e = 0: the error's natural frequency is √Kp")] = 400.0
    Kd: Annotated[Gain, gain("Kd (error damping)", "1/s", range=(0.0, 200.0),
                             help="ë + Kd ė + Kp e = 0: critical at Kd = 2√Kp; margin ≈ dt·Kd")] = 40.0


class ComputedTorque(Controller):
    """τ = M(q)(q̈d + Kp(qd − q) + Kd(q̇d − q̇)) + C(q, q̇)q̇ + g(q)  (Pinocchio RNEA).

    Linearises the arm exactly, so M⁻¹D_eff ≈ Kd·I: the margin is dt·Kd, independent of the
    wrist's small inertia. Gravity is in the law, so the simulator adds none.
    """

    name = "computed_torque"
    space = "joint"
    gains_type = ComputedTorqueGains
    gains: ComputedTorqueGains  # (typing only: what validate_gains returns for gains_type)
    sim_gravity_comp = False
    description = "inverse dynamics τ = M(q̈d + Kp e + Kd ė) + h(q, q̇)"
    # measured on iiwa14: 0.004 / 0.007 mm (the IK tolerance, 0.1 mm, is the floor of a joint-space law)
    goal_tolerance_m = 2e-4
    final_tolerance_m = 2e-4

    def _apply_gains(self) -> None:
        self.Kp = per_joint(self.gains.Kp, self.n, "Kp")
        self.Kd = per_joint(self.gains.Kd, self.n, "Kd")

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        assert self.schedule is not None, "plan() or hold() first"
        q_des, dq_des, ddq_des = self.schedule.sample(t)
        ddq_ref = ddq_des + self.Kp * (q_des - q) + self.Kd * (dq_des - dq)
        # RNEA(q, q̇, a) = M a + C q̇ + g in one pass.
        return pin.rnea(self.robot.model, self.robot.data, q, dq, ddq_ref).copy()
