"""What the dashboard says when a run stops: what stopped it, and what to change (sim thread).

The margin dt·λmax(M⁻¹(D + dt/2·K)) has a damping part dt·λmax(M⁻¹D) and a stiffness part
(dt²/2)·λmax(M⁻¹K) (both from the controller's finite-difference K_eff, D_eff; `kuka_core.stability`),
so the advice names the one that dominates (the P-like gains or the D-like ones) instead of
always blaming the damping, and offers "set the period to auto" only when it is not on auto.
"""

from __future__ import annotations

import numpy as np

from kuka_core.runner import Runner
from kuka_core.stability import CONTROL_PERIODS, MARGIN_UNSTABLE, margin_from_damping


def margin_parts(r: Runner) -> tuple[float, float] | None:
    """(damping part dt·λmax(M⁻¹D), stiffness part (dt²/2)·λmax(M⁻¹K)) at the last logged
    state that is finite (the state at the stop may not be); None when none can be had."""
    q = None
    if len(r.log):
        q = np.asarray(r.log.arrays["q"][(r.log.count - 1) % r.log.capacity], dtype=float)
    if q is None or not np.all(np.isfinite(q)):
        q = r.q_start
    try:
        K, D = r.backend.feedback_matrices(r.controller, r.sim.t, q, np.zeros_like(q))
        M = r.robot.mass_matrix(q)
        if not (np.all(np.isfinite(K)) and np.all(np.isfinite(D))):
            return None
        return margin_from_damping(D, M, r.dt), margin_from_damping(0.5 * r.dt * K, M, r.dt)
    except (np.linalg.LinAlgError, ValueError, ArithmeticError):
        return None


def stop_message(r: Runner, dt_auto: bool) -> str:
    """The notification for a run the guard (or the chatter stop) ended: what happened, and
    what to change before the next run, from the margin and its two parts."""
    d = r.diverged
    assert d is not None, "stop_message is for a stopped run"
    if r.stopped_by == "user_code":  # nothing is lost: the failing tick did nothing
        return (f"Paused at t = {d.t:.3f} s: {d.reason}. Save a fixed file to go on from this tick, "
                f"or press Reset.")
    text = f"Stopped: {d.reason} at t = {d.t:.3f} s. Press Reset to start again."
    if r.margin < MARGIN_UNSTABLE:
        return text + (f" The stability margin was {r.margin:.2f} < 2, so the gains are not what stopped it "
                       f"(a push, a joint limit or a goal out of reach can).")
    where = f"{r.margin:.2f} ≥ 2 at dt = {r.dt * 1e3:g} ms"
    parts = margin_parts(r)
    if parts is None:
        cause, lower = "", "the gains"
    else:
        damping, stiffness = parts
        if stiffness >= damping:
            cause = f" (its stiffness part (dt²/2)·λmax(M⁻¹K) = {stiffness:.2f} outweighs the damping part {damping:.2f})"
            lower = "the stiffness gains (P, K: the ones on the position error)"
        else:
            cause = f" (its damping part dt·λmax(M⁻¹D) = {damping:.2f} outweighs the stiffness part {stiffness:.2f})"
            lower = "the damping gains (D: the ones on the velocity error)"
    if not dt_auto:
        period = "or shorten the control period (or set it to auto)"
    elif r.dt <= min(CONTROL_PERIODS):
        period = (f"the period is on auto and already at its shortest ({r.dt * 1e3:g} ms), so only smaller gains help"
                  " (or Restore defaults)")
    else:
        period = "the period is on auto (it shortens for the gains it is told about), or press Restore defaults"
    return f"{text} The stability margin is {where}{cause}: lower {lower} first; {period}, or the next run diverges too."


__all__ = ["margin_parts", "stop_message"]
