"""Default gains per robot, where a controller's generic defaults do not suit the arm.

Why the iiwa14 needs its own: the sampled-control bound dt·λmax(M⁻¹D_eff) < 2 is set by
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
stays ≤ 1.2 (`experiment.choose_control_period`), so no default can start unstable.
"""

from __future__ import annotations

from typing import Any

IIWA14_D = [20.0, 40.0, 10.0, 20.0, 2.0, 2.0, 0.5]

ROBOT_DEFAULT_GAINS: dict[str, dict[str, dict[str, Any]]] = {
    "iiwa14": {
        "pd": {"P": [200.0, 400.0, 100.0, 200.0, 20.0, 20.0, 5.0], "D": IIWA14_D},
        "rrc": {"P": 20.0, "D": IIWA14_D},
    },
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


def inertia_scaled_gains(robot, controller_name: str) -> dict[str, Any]:
    """Per-joint PD / rrc gains from M(q)'s diagonal at the robot's default posture."""
    if controller_name not in ("pd", "rrc", "impedance"):
        return {}
    m = [max(float(v), MIN_GAIN_INERTIA) for v in robot.mass_matrix(robot.clamp(robot.default_posture())).diagonal()]
    if controller_name == "pd":
        return {"P": [PD_OMEGA ** 2 * mi for mi in m], "D": [2 * PD_ZETA * PD_OMEGA * mi for mi in m]}
    if controller_name == "impedance":
        return {"D": [IMPEDANCE_NULL_POLE * mi for mi in m]}
    return {"D": [RRC_VELOCITY_POLE * mi for mi in m]}


def default_gains(robot_name: str, controller_name: str, robot=None) -> dict[str, Any]:
    """The robot-specific default gains of a controller: the table above for the bundled
    iiwa, inertia-scaled ones for other arms (given `robot`), else {} (generic defaults)."""
    if robot_name in ROBOT_DEFAULT_GAINS or robot_name.startswith("iiwa14"):
        return {k: (list(v) if isinstance(v, list) else v)
                for k, v in ROBOT_DEFAULT_GAINS.get(robot_name, {}).get(controller_name, {}).items()}
    return inertia_scaled_gains(robot, controller_name) if robot is not None else {}
