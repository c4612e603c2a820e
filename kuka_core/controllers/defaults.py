"""Default gains per robot, where a controller's generic defaults do not suit the arm.

The iiwa14 has two tables, one per plant: with the motors' rotor inertia (the default, the
real arm) and links only (`rotor_inertia=False`).

**With rotor inertia** (`IIWA14_ROTOR_GAINS`): the reflected rotor inertia I_rotor·N²
(3.38 kg·m² on joints 1–4, 1.32 on 5, 1.16 on 6–7) dominates M's diagonal, so the joints are
far heavier than the links alone make them and the sampled-control bound is far away
(course D = 2 at 1 kHz: margin 0.0017). The links-only gains are then far too soft (PD's
wrist P = 5 on 1.16 kg·m² is ω = 2 rad/s). The table is inertia-scaled from M(q)'s diagonal
at the course posture, M_ii = [6.96, 7.05, 4.03, 4.21, 1.34, 1.18, 1.16] kg·m², rounded to
two significant figures:

    pd:   P_i = ω²·M_ii, D_i = 2ζω·M_ii   (ω = 20 rad/s, ζ = 1)
    rrc:  D_i = b·M_ii (velocity-loop pole b = 60 rad/s), task gain P = 20 1/s
    impedance: K = 150 000 N/m, d = 4000 N·s/m, joint damping D_i = 2·M_ii [N·m·s/rad]
          (the heavy joints make the task-space inertia Λ large: the course's K = 1000 lags
          16 mm at goal 1; stiffer than this saturates the torques leaving the singular home)
    osc:  Λ regularisation reg = 2e-6 m²/kg (the links-only 1e-3 is large next to the
          smaller JM⁻¹Jᵀ of the heavier arm and makes Λ too small: 1.2 mm rms instead of
          0.016), and a gentler null-space posture pull k_null = 1 1/s², d_null = 2 1/s (its
          torque M·(k·e − d·q̇) on 3.4 kg·m² joints disturbs the task leaving the singular home)

Measured on the course's task at 1 kHz (`kuka-lab compare`; figures in the README): every
controller reaches both goals within 0.1 mm, stability margin ≤ 0.6.

**Links only** — why the iiwa14 needs its own: the sampled-control bound dt·λmax(M⁻¹D_eff) < 2 is set by
the smallest joint inertia, and the iiwa's wrist (joint 7: M77 ≈ 0.001 kg·m²) is ~1000×
lighter than its shoulder (M22 ≈ 4–5 kg·m²). One D for all joints must then be tiny (slow,
sagging shoulder) or it goes unstable at the wrist: the course's D = 2 at 1 kHz gives a
margin of ≈ 2.0 and diverges in 0.1 s. Inertia-scaled per-joint gains keep 1 kHz (the
course's rate) with a margin ≤ 0.7 on the course's task:

    D = [20, 40, 10, 20, 2, 2, 0.5] N·m·s/rad
    (joint 7: dt·D7/M77 = 0.5; the roll joints 1, 3, 5, 7 share one vertical axis at the
    straight-up home pose, where their coupled inertia is smallest, hence their lower D)
    P = 10·D for PD except the wrist (joint 7: P = 5, ζ ≈ 1.1)

`iiwa14-course` keeps the course's own gains (that is its purpose), and other arms use the
controller defaults; on every robot the Runner still picks a control period whose margin
stays ≤ 1.2 (`stability.choose_control_period`), so no default can start unstable.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # typing only
    from ..robot import Robot

IIWA14_D = [20.0, 40.0, 10.0, 20.0, 2.0, 2.0, 0.5]

ROBOT_DEFAULT_GAINS: dict[str, dict[str, dict[str, Any]]] = {
    "iiwa14": {  # links only (rotor inertia off)
        "pd": {"P": [200.0, 400.0, 100.0, 200.0, 20.0, 20.0, 5.0], "D": IIWA14_D},
        "rrc": {"P": 20.0, "D": IIWA14_D},
    },
}

IIWA14_ROTOR_GAINS: dict[str, dict[str, Any]] = {
    "pd": {"P": [2800.0, 2800.0, 1600.0, 1700.0, 540.0, 470.0, 470.0],
           "D": [280.0, 280.0, 160.0, 170.0, 54.0, 47.0, 47.0]},
    "rrc": {"P": 20.0, "D": [420.0, 420.0, 240.0, 250.0, 80.0, 71.0, 70.0]},
    "impedance": {"K": 150000.0, "d": 4000.0, "D": [14.0, 14.0, 8.1, 8.4, 2.7, 2.4, 2.3]},
    "osc": {"reg": 2e-6, "k_null": 1.0, "d_null": 2.0},
}


# Other arms: joint gains from the diagonal of M at the posture, M_ii [kg·m²], so every joint
# gets the same closed-loop bandwidth (the same reasoning as the iiwa table, automated):
#   pd:  P_i = ω²·M_ii, D_i = 2ζω·M_ii   (ω = 10 rad/s, ζ = 1)
#   rrc: D_i = b·M_ii                      (velocity-loop pole b = 20 rad/s)
#   impedance: joint damping D_i = c·M_ii  (c = 10 rad/s: damps the null space, which the
#              course's D = 0.1 leaves free to drift into the limits on other arms)
# A single course-style D = 2 leaves a UR5's shoulder (M ≈ 3 kg·m²) at ζ ≈ 0.06: it rings.
PD_OMEGA = 10.0
PD_ZETA = 1.0
RRC_VELOCITY_POLE = 20.0
IMPEDANCE_NULL_POLE = 10.0
MIN_GAIN_INERTIA = 1e-3  # kg·m²: floor for M_ii so a near-massless joint still gets a gain


def inertia_scaled_gains(robot: Robot, controller_name: str) -> dict[str, Any]:
    """Per-joint PD / rrc gains from M(q)'s diagonal at the robot's default posture."""
    if controller_name not in ("pd", "rrc", "impedance"):
        return {}
    m = [max(float(v), MIN_GAIN_INERTIA) for v in robot.mass_matrix(robot.clamp(robot.default_posture())).diagonal()]
    if controller_name == "pd":
        return {"P": [PD_OMEGA ** 2 * mi for mi in m], "D": [2 * PD_ZETA * PD_OMEGA * mi for mi in m]}
    if controller_name == "impedance":
        return {"D": [IMPEDANCE_NULL_POLE * mi for mi in m]}
    return {"D": [RRC_VELOCITY_POLE * mi for mi in m]}


def default_gains(robot_name: str, controller_name: str, robot: Robot | None = None) -> dict[str, Any]:
    """The robot-specific default gains of a controller: the tables above for the bundled
    iiwa (`robot`'s rotor inertia picks the table), inertia-scaled ones for other arms
    (given `robot`), else {} (generic defaults)."""
    if robot_name.startswith("iiwa14") and robot is not None and robot.rotor_inertia:
        return {k: (list(v) if isinstance(v, list) else v)
                for k, v in IIWA14_ROTOR_GAINS.get(controller_name, {}).items()}
    if robot_name in ROBOT_DEFAULT_GAINS or robot_name.startswith("iiwa14"):
        return {k: (list(v) if isinstance(v, list) else v)
                for k, v in ROBOT_DEFAULT_GAINS.get(robot_name, {}).get(controller_name, {}).items()}
    return inertia_scaled_gains(robot, controller_name) if robot is not None else {}
