"""Resolved rate, the course's question 3:

    θ̇d = J⁺(P(xd − x) + ẋd) + k(I − J⁺J)(θ0 − θ),   τ = D(θ̇d − θ̇)

J⁺ = Jᵀ(JJᵀ + λ²I)⁻¹, damped least squares (home is singular). The simulator adds g(q).

    kuka-lab run --controller examples/controllers/rrc.py --robot iiwa14-course --dt 0.0005
"""

import numpy as np

GAINS = {"P": 10.0, "D": 4.0, "k_null": 1.0}
SPACE = "task"  # track (and log) the Cartesian plan
POSTURE = np.array([1.0, 1.0, -1.0, -1.0, 1.0, 1.0, 1.0])  # θ0 [rad]
DLS = 0.02  # λ [m]


def controller(t, q, dq, ref, gains):
    x, J = ref.model.fk(q), ref.model.jacobian(q)
    J_pinv = J.T @ np.linalg.inv(J @ J.T + DLS**2 * np.eye(3))
    dq_des = J_pinv @ (gains["P"] * (ref.x - x) + ref.dx)
    dq_des = dq_des + gains["k_null"] * (np.eye(len(q)) - J_pinv @ J) @ (POSTURE - q)
    return gains["D"] * (dq_des - dq)
