"""Joint PD, the course's question 2:  τ = P(θd − θ) + D(θ̇d − θ̇).

θd is the joint plan: min-jerk between the goals' null-space IK solutions. The simulator
adds g(q) (GRAVITY_COMP, the default), as in the course.

    kuka-lab run --controller examples/controllers/pd.py --robot iiwa14-course --dt 0.001
"""

GAINS = {"P": 100.0, "D": 2.0}  # N·m/rad, N·m·s/rad; a number, or a list of 7
SPACE = "joint"  # track (and log) the joint plan


def controller(t, q, dq, ref, gains):
    return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)
