"""The per-tick work of a run behind one interface, in Python and compiled.

An `Engine` advances a Runner's simulation by blocks of control ticks between the ticks
where Python has work (an event, a margin update): each tick computes τ = controller(t, q,
q̇), adds the simulator's gravity compensation and saturation, logs the row (the state at t
and the torque held over [t, t + dt)), integrates, and checks the guard and the chatter stop.

- `PythonEngine`: `sim.py` + the controller's `compute` (the reference, formula by formula).
- `NativeEngine`: `native/engine.cpp` (the same tick in C++ on Pinocchio's templates, laid out
  like the Python: `native/sim.hpp`, one header per law in `native/controllers/`); the laws are compiled (with their state: `Controller.state`), any other controller (a user's file, a registered subclass) is
  called back into Python once per tick.

Both share the state holder, `Simulator` (the native engine writes its state back after each
block), so a Runner reads q, q̇, t and the flags the same way whichever engine runs. Both can
change the plant's armature mid-run (the rotor-inertia switch) and give K_eff = −∂τ/∂q and
D_eff = −∂τ/∂q̇ by finite differences for the stability margin.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import ClassVar, Literal

import msgspec
import numpy as np

from . import native
from .controllers.base import Controller
from .interrupt import STOP
from .log import Log
from .robot import Robot
from .sim import Diverged, Simulator
from .stability import (
    DAMPING_FD_EPS,
    STIFFNESS_FD_EPS,
    damping_matrix,
    feedback_margin,
    forward_feedback_matrices,
    stiffness_matrix,
)
from .user_controller import UserCodeError, discarded_prints

CHATTER_S = 0.2  # margin ≥ 2 and torques saturated this long ⇒ stopped as unstable [s]


class TickResult(msgspec.Struct, frozen=True):
    """How a block of ticks ended: `ticks` advanced (and `rows` logged: one more than ticks
    when the guard tripped inside a tick), and for a stop its sim time and one-sentence reason."""

    status: Literal["ok", "diverged", "user_code", "interrupted"]
    ticks: int
    rows: int
    t_stop: float = math.nan
    reason: str = ""
    margins: tuple[tuple[int, float, float], ...] = ()  # margins taken inside the block: (log row, margin, t [s])


def chatter_reason(margin: float) -> str:
    return (f"torques chattering at their limits for {CHATTER_S:g} s with stability margin "
            f"{margin:.2f} ≥ 2 (sampled-control instability)")


class Engine(ABC):
    """Runs blocks of ticks of one simulation; `sim` holds the state, `log` the rows."""

    name: ClassVar[str]

    def __init__(self, sim: Simulator, log: Log) -> None:
        self.sim = sim
        self.log = log
        self.saturated_ticks = 0  # consecutive saturated ticks (the chatter stop)

    @abstractmethod
    def sync(self, controller: Controller) -> None:
        """Take the simulator's options and state and the controller's parameters (after
        construction and after every event)."""

    @abstractmethod
    def run(self, n: int, controller: Controller, force: np.ndarray | None, margin: float,
            chatter_ticks: int, margin_every: int = 0, next_margin: int = 0, margin_dt: float = 0.0) -> TickResult:
        """Up to n ticks (no event is due inside the block). No margin update is due inside
        it either, unless `takes_margins(controller)` and margin_every > 0: then the engine
        takes the margin before block ticks next_margin, next_margin + margin_every, … with
        control period margin_dt [s], as `margin` would, and returns them in `margins`."""

    def takes_margins(self, controller: Controller) -> bool:
        """Whether `run` can take `controller`'s stability margins inside a block."""
        return False

    def set_gains(self, controller: Controller) -> None:
        """The controller's gains changed (a gains event; its kind, model and the simulator's
        options did not): the engine takes the new values as data. The Python engine reads
        them from the controller at each tick, so there is nothing to do."""

    def set_plant_armature(self, armature: np.ndarray) -> None:
        """The plant's joint armature (reflected rotor inertia) [kg·m²] from the next tick on."""
        self.sim.set_armature(armature)

    def set_controller_model(self, robot: Robot) -> None:
        """The controller's model changed (its own Robot already has it; compiled laws need it too)."""

    def feedback_matrices(self, controller: Controller, t: float, q: np.ndarray,
                          dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K_eff, D_eff) = (−∂τ_motor/∂q, −∂τ/∂q̇), τ_motor including the simulator's held
        g(q) when it adds it. The built-in laws by central differences (as the compiled
        engine takes them); a law that runs in Python per tick (a user's file, a registered
        class) by forward differences on its probe instance: 2n + 1 calls, not 4n."""
        probe = controller.probe_instance()
        gravity = self.sim.robot if self.sim.options.gravity_comp else None
        if not native.is_builtin(controller):  # (the Runner asks only when probing this law is allowed)
            with discarded_prints():
                return forward_feedback_matrices(probe, t, q, dq, gravity)
        return stiffness_matrix(probe, t, q, dq, gravity), damping_matrix(probe, t, q, dq)


    def margin(self, controller: Controller, t: float, q: np.ndarray, dq: np.ndarray, dt: float) -> float:
        """The stability margin dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)) at (t, q, q̇) (stability.py),
        M the plant's; raises numpy's LinAlgError for an M that is not positive definite."""
        K, D = self.feedback_matrices(controller, t, q, dq)
        return feedback_margin(K, D, self.sim.robot.mass_matrix(q), dt)


class PythonEngine(Engine):
    """The reference tick: `Controller.compute` + `Simulator` in Python."""

    name = "python"

    def sync(self, controller: Controller) -> None:
        pass  # the Simulator and the controller are the state

    def run(self, n: int, controller: Controller, force: np.ndarray | None, margin: float,
            chatter_ticks: int, margin_every: int = 0, next_margin: int = 0, margin_dt: float = 0.0) -> TickResult:
        if margin_every:
            raise ValueError("the Python engine takes no margins inside a block (takes_margins is False)")
        sim, log, stop = self.sim, self.log, STOP
        done = rows = 0
        for _ in range(n):
            if stop.requested:  # Ctrl-C (interrupt.stop_on_ctrl_c): end before this tick, the log intact
                return TickResult("interrupted", done, rows, sim.t, "interrupted")
            t, q, dq = sim.t, sim.q, sim.dq
            try:
                try:
                    tau = np.asarray(controller.compute(t, q, dq), dtype=float)
                except UserCodeError as exc:  # the user's code failed: stop here, keep the log
                    return TickResult("user_code", done, rows, t, str(exc))
                # Checked before saturation, which would clip an inf to the limit unnoticed; element
                # by element: τ·τ overflows (with a warning) for finite |τ| > 1.3e154.
                if not np.isfinite(tau).all():
                    raise Diverged("the controller returned a non-finite torque", t)
                tau = sim.command_torque(tau)
                des = controller.desired(t, q)
                x, dx = sim.ee_state()
                log.append(t, q, dq, des.q, des.dq, tau, x, des.x, dx, des.dx, sim.flags.saturated,
                           sim.flags.at_limit, controller.state)
                rows += 1
                sim.advance(tau, force)  # (rebinds sim.q, sim.dq: q, dq stay the tick's start)
                if controller.state.size:  # only an accepted step advances the law's state
                    controller.state = controller.next_state(t, q, dq, sim.options.dt)
                done += 1
                # With saturation on, a sampled-control instability does not blow up: it
                # chatters between the torque limits. Stop it rather than show a buzzing arm.
                self.saturated_ticks = self.saturated_ticks + 1 if sim.flags.saturated else 0
                if self.saturated_ticks >= chatter_ticks and margin >= 2.0:
                    raise Diverged(chatter_reason(margin), sim.t)
            except Diverged as exc:
                return TickResult("diverged", done, rows, exc.t, exc.reason)
        return TickResult("ok", done, rows)


class NativeEngine(Engine):
    """The compiled tick (`native/engine.cpp`), with checked arguments (the pattern of
    MuJoCo's rollout.py over rollout.cc): it writes rows straight into the Log's arrays."""

    name = "native"

    def __init__(self, sim: Simulator, log: Log, controller_robot: Robot | None = None) -> None:
        super().__init__(sim, log)
        self._eng = native.make_engine(sim.robot)
        if controller_robot is not None:
            native.set_controller_model(self._eng, controller_robot)
        self._log_id = 0

    def sync(self, controller: Controller) -> None:
        eng, sim, o = self._eng, self.sim, self.sim.options
        eng.set_options(dt=o.dt, substeps=int(o.substeps), integrator=o.integrator, gravity_comp=o.gravity_comp,
                        joint_damping=o.joint_damping, saturate=o.saturate,
                        clamp_joint_limits=o.joint_limits == "clamp", max_velocity=o.max_velocity,
                        max_acceleration=o.max_acceleration)
        native.configure_controller(eng, controller)
        if native.is_builtin(controller):  # (set_controller started it at zero: a gain change keeps it)
            eng.set_law_state(state=controller.state)
        eng.set_state(q=sim.q, dq=sim.dq, t0=sim.t0, steps=sim.steps)
        eng.set_flags(at_limit=sim.flags.at_limit, saturated=sim.flags.saturated, saturated_ticks=self.saturated_ticks)

    def set_gains(self, controller: Controller) -> None:
        native.update_controller_params(self._eng, controller)  # in place: no new law, no state round trip

    def set_plant_armature(self, armature: np.ndarray) -> None:
        super().set_plant_armature(armature)
        self._eng.set_plant_armature(armature=np.asarray(self.sim.robot.armature, dtype=float))

    def set_controller_model(self, robot: Robot) -> None:
        native.set_controller_model(self._eng, robot)

    def feedback_matrices(self, controller: Controller, t: float, q: np.ndarray,
                          dq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if not native.is_builtin(controller):  # a callback law: probe its probe instance in Python
            return super().feedback_matrices(controller, t, q, dq)
        assert controller.schedule is not None, "plan() or hold() first"
        p, v, a = controller.schedule.sample(t)
        return (self._eng.stiffness_matrix(q=q, dq=dq, p=p, v=v, a=a, eps=STIFFNESS_FD_EPS),
                self._eng.damping_matrix(q=q, dq=dq, p=p, v=v, a=a, eps=DAMPING_FD_EPS))

    def takes_margins(self, controller: Controller) -> bool:
        """A compiled law without state: its margin is one compiled call, made inside the block
        (a law with state has its growth rate taken in Python; a callback law is probed there)."""
        return native.is_builtin(controller) and not controller.state.size

    def margin(self, controller: Controller, t: float, q: np.ndarray, dq: np.ndarray, dt: float) -> float:
        """A compiled law's margin in one compiled call (M, K_eff, D_eff and the eigenvalues:
        a few µs instead of ~100 µs of numpy calls; equal to the Python's to ~1e-15 relative);
        a callback law's as the Python engine takes it."""
        if not native.is_builtin(controller):
            return super().margin(controller, t, q, dq, dt)
        assert controller.schedule is not None, "plan() or hold() first"
        p, v, a = controller.schedule.sample(t)
        return float(self._eng.margin(q=q, dq=dq, p=p, v=v, a=a, dt=dt, eps_q=STIFFNESS_FD_EPS, eps_dq=DAMPING_FD_EPS))

    def _desired_ee_rows(self, controller: Controller, n: int) -> np.ndarray | None:
        """The block's rows of the desired ee points (x_des, ẋ_des) of a joint-space law's
        tabulated plan, or None (a task-space law, a plan not tabulated on this grid: the
        tick computes them). The table is made by the engine with the tick's own code (the
        same bits) once per motion and arm, and shared by every run of it in this process
        (`Schedule.derived`): in a sweep over gains, ~0.7 µs of FK and Jacobian per moving
        tick done once instead of in every run."""
        sim, schedule = self.sim, controller.schedule
        if (controller.space != "joint" or schedule is None
                or not schedule.tabulated(sim.t0, sim.options.dt, sim.steps, n)):
            return None
        robot = sim.robot  # (the ee point is kinematics: the plant's joints and ee frame)
        table = schedule.derived(("desired_ee", str(robot.urdf_path), robot.ee_frame, robot.nq),
                                 lambda P, V, A: self._eng.desired_ee(p=P, v=V))
        return None if table is None else table[sim.steps:sim.steps + n]

    def run(self, n: int, controller: Controller, force: np.ndarray | None, margin: float,
            chatter_ticks: int, margin_every: int = 0, next_margin: int = 0, margin_dt: float = 0.0) -> TickResult:
        if n < 1 or chatter_ticks < 1:
            raise ValueError(f"a block needs n ≥ 1 and chatter_ticks ≥ 1, got {n}, {chatter_ticks}")
        eng, sim, log = self._eng, self.sim, self.log
        log.reserve(n)
        # The engine writes rows straight into the log's arrays; re-attach after a growth.
        if id(log.t) != self._log_id:
            cols = log.arrays
            eng.attach_log(t=log.t, q=cols["q"], dq=cols["dq"], q_des=cols["q_des"], dq_des=cols["dq_des"],
                           tau=cols["tau"], x=cols["x"], x_des=cols["x_des"], dx=cols["dx"], dx_des=cols["dx_des"],
                           saturated=log.saturated, at_limit=log.at_limit,
                           state=cols.get("state", np.zeros((log.capacity, 0))), ring=log.ring)
            self._log_id = id(log.t)
        assert controller.schedule is not None, "plan() or hold() first"
        schedule = controller.schedule
        P, V, A = schedule.samples(sim.t0, sim.options.dt, sim.steps, n)
        x_des_rows = self._desired_ee_rows(controller, n)
        if margin_every and not self.takes_margins(controller):
            raise ValueError("this law's margins are taken in Python, not inside a block (takes_margins is False)")
        r = eng.run(p=P, v=V, a=A, n=n, log_count=log.count, force=force, margin_unstable=margin >= 2.0,
                    chatter_ticks=chatter_ticks, margin_every=margin_every, next_margin=next_margin,
                    margin_dt=margin_dt, eps_q=STIFFNESS_FD_EPS, eps_dq=DAMPING_FD_EPS, x_des_rows=x_des_rows)
        margins = tuple((int(row), float(m), float(t)) for row, m, t in r.margins)
        margin = margins[-1][1] if margins else margin  # (the chatter stop's reason quotes the latest)
        log.count += r.rows
        sim.q, sim.dq, sim.ddq, sim.tau_applied = eng.q, eng.dq, eng.ddq, eng.tau_applied
        sim.steps = eng.steps
        sim.t = sim.t0 + sim.steps * sim.options.dt
        sim.flags.saturated, sim.flags.at_limit = eng.saturated, eng.at_limit
        self.saturated_ticks = eng.saturated_ticks
        if controller.state.size:  # the law's state, written back after each block
            controller.state = np.array(eng.law_state)
        status = native.STATUS_NAMES[r.status]
        if status == "ok":
            return TickResult("ok", r.ticks, r.rows, margins=margins)
        if status == "guard":  # the simulator's guard (sim.Simulator._guard's sentences)
            guard = native.GUARD_NAMES[r.guard]
            reason = ("the state became non-finite (NaN/inf)" if guard == "nonfinite" else
                      f"joint {r.guard_joint} velocity {r.guard_value:.3g} rad/s exceeds the guard "
                      f"{sim.options.max_velocity:g} rad/s" if guard == "velocity" else
                      f"joint {r.guard_joint} acceleration {r.guard_value:.3g} rad/s² exceeds the guard")
        elif status == "nonfinite_torque":
            if getattr(controller, "interrupted", False):  # a Ctrl-C seen by the callback: not the law's fault
                return TickResult("interrupted", r.ticks, r.rows, r.t_stop, "interrupted", margins)
            error = getattr(controller, "error", None)
            if error is not None:  # a user's callback failed: its sentence, file:line
                return TickResult("user_code", r.ticks, r.rows, r.t_stop, str(error), margins)
            reason = "the controller returned a non-finite torque"
        else:  # "chatter"
            reason = chatter_reason(margin)
        return TickResult("diverged", r.ticks, r.rows, r.t_stop, reason, margins)


ENGINE_TYPES: dict[str, type[Engine]] = {"python": PythonEngine, "native": NativeEngine}

__all__ = ["CHATTER_S", "ENGINE_TYPES", "Engine", "NativeEngine", "PythonEngine", "TickResult"]
