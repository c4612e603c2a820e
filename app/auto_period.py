"""The "auto (stable)" control period: a gain or controller change that would push the
stability margin dt·λmax(M⁻¹(D + dt/2·K)) past its bound shortens the period first (and a
smaller gain lengthens it again), as a recorded "dt" event (`kuka_core.stability`)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from kuka_core.events import DtData, DtEvent
from kuka_core.stability import choose_control_period, control_period_at

from .loop_host import LoopHost

AUTO_DT_EVERY_S = 0.02  # at most this often a gain change re-checks the stable period [s]


class AutoPeriod:
    """Re-checks the stable control period for the loop `host` (sim thread only).

    A slider sends a gains command per tick; a full check costs IK and eigenvalues, so the
    gains-driven checks are throttled to one per AUTO_DT_EVERY_S of wall time, the trailing
    value always checked (`gains_changed` then `due` at every cycle)."""

    def __init__(self, host: LoopHost) -> None:
        self.host = host
        self._pending: tuple[str, dict[str, Any]] | None = None
        self._last = -math.inf

    def check(self, controller_name: str, gains: dict[str, Any] | None = None) -> None:
        """Record a "dt" event if the stable control period for these gains differs (with IK
        at the goals: after a controller, a period-mode or a rotor switch)."""
        h = self.host
        r = h.runner
        if gains is None:
            gains = dict(h.settings.gains.get(controller_name, {}))
        ctrl = h.make_controller(controller_name, gains)
        goals = np.asarray(h.settings.goals, dtype=float)
        dt = choose_control_period(r.robot, ctrl, goals, [h.settings.segment_time] * len(goals), r.sim.q,
                                   gravity_comp=r.sim.options.gravity_comp, probe_user_code=h.settings.probe_margin)
        if dt != r.dt:
            h.record(DtEvent(step=r.ticks, data=DtData(dt=dt)))
            h.notify("info", f"control period set to {dt * 1e3:g} ms for {controller_name} (stability margin)")

    def gains_changed(self, controller_name: str, gains: dict[str, Any]) -> None:
        """A gain changed: check the period soon (throttled), with these gains."""
        self._pending = (controller_name, gains)
        self.due()

    def due(self) -> None:
        """Run a pending gains-driven check if the throttle allows it now."""
        if self._pending is None:
            return
        now = self.host.clock()
        if now - self._last < AUTO_DT_EVERY_S:
            return
        self._last = now
        name, gains = self._pending
        self._pending = None
        if name == self.host.runner.controller.name:
            self._check_at_known_poses(name, gains)

    def _check_at_known_poses(self, controller_name: str, gains: dict[str, Any]) -> None:
        """As `check`, without IK: the margin at the current pose and at the goals' known IK
        solutions (one evaluation per slider message must fit in a tick or two)."""
        h = self.host
        r = h.runner
        ctrl = h.make_controller(controller_name, gains)
        ctrl.hold(r.sim.t, r.sim.q)
        poses = [r.sim.q, *(r.plan.q_goals if r.plan is not None else [])]
        dt = control_period_at(ctrl, r.robot, poses, t=r.sim.t, gravity_comp=r.sim.options.gravity_comp,
                               probe_user_code=h.settings.probe_margin)
        if dt != r.dt:
            h.record(DtEvent(step=r.ticks, data=DtData(dt=dt)))


__all__ = ["AUTO_DT_EVERY_S", "AutoPeriod"]
