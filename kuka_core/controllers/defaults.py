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


def default_gains(robot_name: str, controller_name: str) -> dict[str, Any]:
    """The robot-specific default gains of a controller ({} when the generic ones apply)."""
    return {k: (list(v) if isinstance(v, list) else v)
            for k, v in ROBOT_DEFAULT_GAINS.get(robot_name, {}).get(controller_name, {}).items()}
