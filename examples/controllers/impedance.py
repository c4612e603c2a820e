"""Cartesian impedance, the course's question 4:

    τ = Jᵀ(K(xd − x) + d(ẋd − ẋ)) + g(θ) − Dθ̇,   ẋ = Jθ̇

The controller adds g(θ) itself: the simulator's gravity compensation is off.

    kuka-lab run --controller examples/controllers/impedance.py --robot iiwa14-course --dt 0.001
"""

GAINS = {"K": 1000.0, "d": 2.0 * 1000.0**0.5, "D": 0.1}  # N/m, N·s/m, N·m·s/rad
SPACE = "task"
GRAVITY_COMP = False


def controller(t, q, dq, ref, gains):
    x, J = ref.model.fk(q), ref.model.jacobian(q)
    force = gains["K"] * (ref.x - x) + gains["d"] * (ref.dx - J @ dq)
    return J.T @ force + ref.model.gravity(q) - gains["D"] * dq
