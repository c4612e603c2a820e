"""Joint-space PD tracking of a min-jerk joint trajectory (the course's question 2)."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np

from .base import Controller, Gain, per_joint
from .gain_meta import gain


class PDGains(msgspec.Struct, forbid_unknown_fields=True):
    """P [N·m/rad] and D [N·m·s/rad], one value for all joints or one per joint."""

    P: Annotated[Gain, gain("P (joint stiffness)", "N·m/rad", range=(0.0, 10000.0),
                            help="τ = P(θd − θ) + …: pulls each joint to its reference")] = 100.0
    D: Annotated[Gain, gain("D (joint velocity gain)", "N·m·s/rad", range=(0.0, 1000.0),
                            help="τ = … + D(θ̇d − θ̇): damps each joint; dt·λmax(M⁻¹D) < 2 for stability")] = 2.0


class PD(Controller):
    """τ = P(θd − θ) + D(θ̇d − θ̇); θd is min-jerk between null-space IK solutions of the goals.

    Gravity is compensated by the simulator (the course's setting), so D_eff = D·I.
    """

    name = "pd"
    space = "joint"
    gains_type = PDGains
    gains: PDGains  # (typing only: what validate_gains returns for gains_type)
    sim_gravity_comp = True
    description = "joint PD on a min-jerk joint trajectory (IK of the goals)"
    # measured on iiwa14: 0.56 / 0.26 mm at the goals, 0.006 mm final (about half of these)
    goal_tolerance_m = 1.2e-3
    final_tolerance_m = 2e-4

    def _apply_gains(self) -> None:
        self.P = per_joint(self.gains.P, self.n, "P")
        self.D = per_joint(self.gains.D, self.n, "D")

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        assert self.schedule is not None, "plan() or hold() first"
        q_des, dq_des, _ = self.schedule.sample(t)
        return pd_torque(self.P, self.D, q_des, q, dq_des, dq)


def pd_torque(P: np.ndarray, D: np.ndarray, q_des: np.ndarray, q: np.ndarray, dq_des: np.ndarray, dq: np.ndarray) -> np.ndarray:
    """τ = P(θd − θ) + D(θ̇d − θ̇) [N·m]."""
    return P * (q_des - q) + D * (dq_des - dq)
