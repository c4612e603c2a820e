"""The course's simulate_robot, written here from its description as an independent oracle:
Pinocchio's ABA on the course's own URDF, semi-implicit Euler at 1 ms from q = dq = 0,
g(q) = rnea(q, 0, 0) added when gravity_comp, t accumulated `t += dt` while t < T, the
controller called once per tick with (7, 1) columns. Shared by tests/test_course.py and
tests/test_course_notebook.py (imported by name: tests/ is on sys.path under pytest)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from kuka_core.robot import MODELS_DIR

COURSE_URDF = MODELS_DIR / "course-iiwa.urdf"
DT = 0.001


def course_loop(controller: Callable[..., Any], T: float = 10.0,
                gravity_comp: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Run the course's loop; the state (q, dq) each call saw, shape (calls, 7) each."""
    model = pin.buildModelFromUrdf(str(COURSE_URDF))
    data = model.createData()
    t = 0.0
    q, dq = np.zeros((7, 1)), np.zeros((7, 1))
    zero = np.zeros(7)
    qs, dqs = [], []
    while t < T:
        qs.append(q[:, 0].copy())
        dqs.append(dq[:, 0].copy())
        tau = np.asarray(controller(t, q.copy(), dq.copy()), dtype=float).reshape(7, 1)
        if gravity_comp:
            tau = tau + pin.rnea(model, data, q[:, 0], zero, zero).reshape(7, 1)
        ddq = pin.aba(model, data, q[:, 0], dq[:, 0], tau[:, 0]).reshape(7, 1)
        dq = dq + DT * ddq
        q = q + DT * dq
        t += DT
    return np.array(qs), np.array(dqs)


class Stub:
    """A stand-in for the course's helper module that runs `course_loop` (for executing a
    notebook's cells in the test process as the oracle)."""

    def __init__(self) -> None:
        model = pin.buildModelFromUrdf(str(COURSE_URDF))
        self._model, self._data = model, model.createData()

    def start_robot_visualizer(self) -> None:
        pass

    def display_robot(self, q: Any) -> None:
        pass

    def display_ball(self, pos: Any) -> None:
        pass

    def display_ball2(self, pos: Any) -> None:
        pass

    def stop(self) -> None:
        pass

    def simulate_robot(self, controller: Callable[..., Any], T: float = 10.0, gravity_comp: bool = True) -> None:
        course_loop(controller, T, gravity_comp)

    def rnea(self, q: Any, dq: Any, ddq: Any) -> np.ndarray:
        flat = [np.asarray(v, dtype=float).reshape(7) for v in (q, dq, ddq)]
        return np.array(pin.rnea(self._model, self._data, *flat)).reshape(7, 1)
