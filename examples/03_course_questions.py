"""The course's four questions end to end: IK of the goals, PD (Q2), resolved rate (Q3),
impedance with and without joint damping (Q4), on the course's arm at 1 kHz.

    python examples/03_course_questions.py
"""

from __future__ import annotations

import numpy as np

from kuka_core import Scenario, load_robot, run_scenario, solve_ik_nullspace
from kuka_core.robot import COURSE_POSTURE
from kuka_core.scenario import COURSE_GOALS


def main() -> dict[str, dict]:
    robot = load_robot("iiwa14-course", with_visuals=False)
    # Q1: inverse kinematics of both goals with the course's null-space posture.
    for goal in COURSE_GOALS:
        ik = solve_ik_nullspace(robot, np.array(goal), posture=np.array(COURSE_POSTURE))
        print(f"IK {goal}: error {ik.error * 1e3:.3f} mm, q = {np.round(ik.q, 3).tolist()}")
    runs = {  # (controller, gains, control period): rrc needs 2 kHz on this arm (D = 4 at 1 kHz diverges)
        "Q2 pd": ("pd", {"P": 100.0, "D": 2.0}, 1e-3),
        "Q3 rrc": ("rrc", {"D": 4.0}, 5e-4),
        "Q4 impedance": ("impedance", {"K": 1000.0, "d": 2 * 1000**0.5, "D": 0.1}, 1e-3),
        "Q4 impedance, no joint damping": ("impedance", {"joint_damping": False}, 1e-3),
    }
    out = {}
    for label, (name, gains, dt) in runs.items():
        m = run_scenario(Scenario(robot="iiwa14-course", controller=name, gains=gains, dt=dt)).metrics
        out[label] = m
        goals = ", ".join("—" if e is None else f"{e * 1e3:.2f}" for e in m["error_at_goal_m"])
        print(f"{label:<32} goal errors [mm] {goals:<14} rms {m['rms_error_m'] * 1e3:7.3f} mm")
    return out


if __name__ == "__main__":
    main()
