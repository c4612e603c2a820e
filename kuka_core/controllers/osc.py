"""Operational-space control of the ee position (Khatib), with null-space posture."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np
import pinocchio as pin

from ..ik import _inv_sym3
from ..robot import symmetrize_upper
from .base import Controller, Gain, NonNegative, per_joint, posture_target
from .gain_meta import gain


class OSCGains(msgspec.Struct, forbid_unknown_fields=True):
    """Kp [1/s²], Kd [1/s] of the task error dynamics; k_null [1/s²], d_null [1/s] of the
    posture task in the null space; reg: regularisation of Λ⁻¹ near singularities [m²/kg]."""

    Kp: Annotated[Gain, gain("Kp (task error stiffness)", "1/s²", axes="task", range=(0.0, 2000.0))] = 400.0
    Kd: Annotated[Gain, gain("Kd (task error damping)", "1/s", axes="task", range=(0.0, 200.0))] = 40.0
    k_null: Annotated[NonNegative, gain("k_null (posture stiffness)", "1/s²", kind="scalar", range=(0.0, 100.0))] = 10.0
    d_null: Annotated[NonNegative, gain("d_null (posture damping)", "1/s", kind="scalar", range=(0.0, 50.0))] = 5.0
    nullspace: Annotated[bool, gain("null-space posture term on", "", kind="switch")] = True
    posture: Annotated[list[float], gain("posture θ0", "rad", kind="posture", range=(-3.2, 3.2), minimum=None)] = \
        msgspec.field(default_factory=lambda: [1.0, 1.0, -1.0, -1.0, 1.0, 1.0, 1.0])
    reg: Annotated[NonNegative, gain("Λ regularisation", "m²/kg", kind="scalar", range=(0.0, 0.1),
                                     help="Λ = (JM⁻¹Jᵀ + reg·I)⁻¹ near singularities")] = 1e-3
    # [rad] the posture pull saturates beyond this
    max_posture_error: Annotated[NonNegative, gain("posture error limit", "rad", kind="scalar",
                                                   range=(0.0, 3.2))] = 0.2


class OperationalSpace(Controller):
    """τ = JᵀΛ(ẍd + Kp(xd − x) + Kd(ẋd − ẋ) − J̇q̇) + h(q, q̇) + (I − JᵀJ̄ᵀ)M(k_n(θ0 − θ) − d_n θ̇),

    Λ = (JM⁻¹Jᵀ + reg·I)⁻¹ (regularised: home is singular), J̄ = M⁻¹JᵀΛ.
    h = Cq̇ + g from Pinocchio, so the simulator adds no gravity compensation.
    """

    name = "osc"
    space = "task"
    gains_type = OSCGains
    gains: OSCGains  # (typing only: what validate_gains returns for gains_type)
    sim_gravity_comp = False
    description = "operational space: Λ = (JM⁻¹Jᵀ)⁻¹, null-space posture"
    # measured on iiwa14: 0.13 / 0.05 mm at the goals, 0.05 mm final
    goal_tolerance_m = 3e-4
    final_tolerance_m = 1e-4

    def _apply_gains(self) -> None:
        self.Kp = per_joint(self.gains.Kp, 3, "Kp")
        self.Kd = per_joint(self.gains.Kd, 3, "Kd")
        self.theta0 = posture_target(self.gains.posture, self.robot)

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        model, data, ee = self.robot.model, self.robot.data, self.robot.ee_id
        assert self.schedule is not None, "plan() or hold() first"
        x_des, dx_des, ddx_des = self.schedule.sample(t)
        # One kinematics pass with zero acceleration gives x, J and J̇q̇ (classical).
        pin.forwardKinematics(model, data, q, dq, np.zeros(self.n))
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacements(model, data)
        J = pin.getFrameJacobian(model, data, ee, pin.LOCAL_WORLD_ALIGNED)[:3]
        dJdq = pin.getFrameClassicalAcceleration(model, data, ee, pin.LOCAL_WORLD_ALIGNED).linear
        x = data.oMf[ee].translation
        # M⁻¹ directly (Pinocchio's O(n²) algorithm fills the upper triangle).
        Minv = pin.computeMinverse(model, data, q)
        Minv = symmetrize_upper(Minv)
        Minv_JT = Minv @ J.T
        Lambda = _inv_sym3(J @ Minv_JT, self.gains.reg) if J.shape[0] == 3 else \
            np.linalg.inv(J @ Minv_JT + self.gains.reg * np.eye(J.shape[0]))
        acc = ddx_des + self.Kp * (x_des - x) + self.Kd * (dx_des - J @ dq) - dJdq
        tau = J.T @ (Lambda @ acc) + pin.nonLinearEffects(model, data, q, dq)
        if self.gains.nullspace:
            J_bar = Minv_JT @ Lambda  # dynamically consistent inverse, n×3
            M = pin.crba(model, data, q)
            M = symmetrize_upper(M)
            # Saturated posture error: from home the posture is ~1 rad away on every joint, and
            # a full-strength pull there (a singular pose, where the projector is only
            # approximate) whips the light wrist roll joints to 10+ rad/s.
            lim = self.gains.max_posture_error
            err = np.clip(self.theta0 - q, -lim, lim)
            tau0 = M @ (self.gains.k_null * err - self.gains.d_null * dq)
            tau += tau0 - J.T @ (J_bar.T @ tau0)
        return tau
