"""The course's notebook form, pasted as it is: robot_controller(t, q, dq) with (7, 1) columns.

It keeps module globals that record every call, sized for the 10 s task at 1 ms: kuka-lab
calls it exactly once per control tick (the stability margin probes a copy of this module),
so `--duration 10 --dt 0.001` fills the arrays exactly.

    kuka-lab run --controller examples/controllers/course_notebook.py:robot_controller \\
        --robot iiwa14-course --dt 0.001 --duration 10
"""

import numpy as np

P, D = 100.0, 2.0
q_hold = np.zeros((7, 1))  # hold home (the simulator adds g(q))
save_joint_positions = np.zeros((7, 10000))
save_t = np.zeros(10000)
ind = 0


def robot_controller(t, joint_positions, joint_velocities):
    global ind
    save_joint_positions[:, ind] = joint_positions[:, 0]
    save_t[ind] = t
    ind += 1
    return P * (q_hold - joint_positions) - D * joint_velocities
