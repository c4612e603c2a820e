"""The class form: a subclass of kuka_core.Controller (the richer path).

    kuka-lab run --controller examples/controllers/damped_pd_class.py:DampedPD --robot iiwa14-course --dt 0.001

A class owns its gains Struct (validated, with UI metadata when declared), its plan and
any state between ticks. Here: the course's PD plus a joint-velocity damping term
τ = P(θd − θ) + D(θ̇d − θ̇) − c·θ̇, tracking the joint plan.
"""

from typing import Annotated

import msgspec
import numpy as np

from kuka_core import Controller

NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]  # validated when the gains are set


class DampedPDGains(msgspec.Struct, forbid_unknown_fields=True):
    P: NonNegative = 100.0  # N·m/rad
    D: NonNegative = 2.0  # N·m·s/rad
    c: NonNegative = 0.5  # N·m·s/rad, extra damping


class DampedPD(Controller):
    name = "damped_pd"
    space = "joint"
    gains_type = DampedPDGains
    description = "PD with extra joint damping"

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        qd, dqd, _ = self.schedule.sample(t)
        g = self.gains
        return g.P * (qd - q) + g.D * (dqd - dq) - g.c * dq
