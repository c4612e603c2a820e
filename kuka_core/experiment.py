"""Scenario → run → Log → metrics: the headless experiment engine the dashboard also drives.

A `Scenario` (a msgspec Struct, so it is also the session file's schema) fully determines a
run: same scenario ⇒ same log, bit for bit. A `Runner` advances it one control tick at a
time (`tick`) or several (`advance`), applying timed `Event`s (gain changes, switches, new
goals, a push force, a controller switch) at the tick they were recorded on, so a live
dashboard session replays exactly. The per-tick work runs on the compiled engine
(`kuka_core.native`) when it is built, else on `sim.py` + `controllers/` (the reference).
"""

from __future__ import annotations

import math
import time
from typing import Any, Literal

import msgspec
import numpy as np

from . import native
from .budget import check_log_budget
from .controllers import (
    CONTROLLERS,
    Controller,
    GainError,
    make_controller,
    stability_margin,
)
from .controllers.base import DAMPING_FD_EPS, margin_from_damping
from .robot import Robot, load_robot
from .sim import Diverged, SimOptions, Simulator

COURSE_GOALS = [[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]]
SETTLE_TOL_M = 5e-3  # settling band for settling_time_s [m]
MARGIN_EVERY_S = 0.1  # how often the stability margin is evaluated [s of sim time]
MARGIN_WARN = 1.0  # amber above, red at ≥ 1.6, unstable at 2
MARGIN_UNSTABLE = 2.0
CHATTER_S = 0.2  # margin ≥ 2 and torques saturated this long ⇒ stopped as unstable [s]


class Event(msgspec.Struct, forbid_unknown_fields=True):
    """A change applied at the start of control tick `step` (t = step·dt).

    kind: "gains" (data = gain changes), "switches" (data = gravity_comp / joint_damping /
    saturate booleans), "goals" (data = {"goals": [[x,y,z],…], "segment_time": s} to go there
    from the current state, or {"goals": …, "due": [t1, …]} to keep a task's due times),
    "controller" (data = {"name": …, "gains": {…}}), "force" (data = {"force": [fx,fy,fz]} N),
    "dt" (data = {"dt": s}, a new control period from this tick on).
    """

    step: int
    kind: Literal["gains", "switches", "goals", "controller", "force", "dt"]
    data: dict[str, Any] = {}


class Scenario(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """Everything that determines a run (SI units). `dt=None` picks a stable period."""

    robot: str = "iiwa14"
    controller: str = "pd"
    gains: dict[str, Any] = {}
    goals: list[list[float]] = msgspec.field(default_factory=lambda: [list(g) for g in COURSE_GOALS])
    segment_time: float | list[float] = 5.0
    hold_time: float = 2.0  # simulated after the last goal is due [s]
    duration: float | None = None  # total simulated time [s]; None: segments + hold_time
    dt: float | None = None
    substeps: int = 1
    integrator: str = "semi_implicit_euler"
    gravity_comp: bool | None = None  # None: the controller's course default
    joint_damping: bool = False
    saturate: bool = True
    joint_limits: str = "clamp"
    q0: list[float] | None = None
    events: list[Event] = []
    # "auto": the compiled tick when it is built and supports the controller and robot,
    # else the Python one. A session records the engine it used (re-runs are bit for bit
    # only on the same engine; the two agree to rounding).
    engine: Literal["auto", "native", "python"] = "auto"

    def segment_times(self) -> list[float]:
        seg = np.broadcast_to(np.asarray(self.segment_time, dtype=float), (len(self.goals),))
        return [float(s) for s in seg]

    def total_time(self) -> float:
        """Simulated time of the run [s]: `duration`, or the segments plus the hold time."""
        if self.duration is not None:
            return float(self.duration)
        return float(sum(self.segment_times()) + self.hold_time)

    def validate(self) -> None:
        """Raise ValueError with a sentence naming the first bad field."""
        if self.controller not in CONTROLLERS:
            raise ValueError(f"unknown controller {self.controller!r}; choose one of: {', '.join(CONTROLLERS)}")
        if not self.goals:
            raise ValueError("at least one goal is needed")
        for k, g in enumerate(self.goals):
            if len(g) != 3 or not all(math.isfinite(v) for v in g):
                raise ValueError(f"goal {k + 1} must be three finite numbers x y z [m], got {g}")
        seg = np.asarray(self.segment_time, dtype=float).reshape(-1)
        if seg.size not in (1, len(self.goals)) or not np.all(np.isfinite(seg)) or np.any(seg <= 0):
            raise ValueError(f"segment time must be positive seconds (one, or one per goal), got {self.segment_time}")
        if not (math.isfinite(self.hold_time) and self.hold_time >= 0):
            raise ValueError(f"hold time must be ≥ 0 s, got {self.hold_time}")
        if self.duration is not None and not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"duration must be a positive number of seconds, got {self.duration}")
        if self.dt is not None:
            SimOptions(dt=self.dt).validate()
        SimOptions(substeps=self.substeps, integrator=self.integrator, joint_limits=self.joint_limits).validate()


class Snapshot(msgspec.Struct):
    """One control tick's state for the UI (all finite by construction)."""

    step: int
    t: float
    q: list[float]
    dq: list[float]
    q_des: list[float]
    dq_des: list[float]
    tau: list[float]
    x: list[float]
    x_des: list[float]
    saturated: bool
    at_limit: bool
    margin: float


LOG_VECTORS = {"q": "n", "dq": "n", "q_des": "n", "dq_des": "n", "tau": "n", "x": 3, "x_des": 3, "dx": 3, "dx_des": 3}


class Log:
    """Per-tick arrays, preallocated (`capacity` ticks); `ring=True` keeps the newest only.

    Memory: (1 + 5n + 12) float64 + 2 bools per tick: for n = 7, 386 bytes per tick,
    23.2 MB for 60 s at 1 kHz (a headless run also tabulates its reference: 3 × 7 or 3 × 3
    float64 more per tick, 168 / 72 bytes).
    """

    def __init__(self, n: int, capacity: int, ring: bool = False) -> None:
        self.n, self.capacity, self.ring = n, int(capacity), ring
        self.t = np.zeros(self.capacity)
        self.arrays: dict[str, np.ndarray] = {k: np.zeros((self.capacity, n if d == "n" else d))
                                              for k, d in LOG_VECTORS.items()}
        self.saturated = np.zeros(self.capacity, dtype=bool)
        self.at_limit = np.zeros(self.capacity, dtype=bool)
        self.count = 0  # ticks appended in total

    def append(self, t: float, q, dq, q_des, dq_des, tau, x, x_des, dx, dx_des, saturated: bool, at_limit: bool) -> None:
        i = self.count % self.capacity if self.ring else self.count
        if i >= self.capacity:
            self._grow()  # a mid-run dt change can need more rows than planned
        a = self.arrays
        self.t[i] = t
        a["q"][i] = q
        a["dq"][i] = dq
        a["q_des"][i] = q_des
        a["dq_des"][i] = dq_des
        a["tau"][i] = tau
        a["x"][i] = x
        a["x_des"][i] = x_des
        a["dx"][i] = dx
        a["dx_des"][i] = dx_des
        self.saturated[i] = saturated
        self.at_limit[i] = at_limit
        self.count += 1

    def reserve(self, n: int) -> None:
        """Make room for n more rows (no-op for a ring, which overwrites its oldest)."""
        while not self.ring and self.count + n > self.capacity:
            self._grow()

    def _grow(self) -> None:
        extra = max(self.capacity, 1)
        self.t = np.concatenate([self.t, np.zeros(extra)])
        self.arrays = {k: np.concatenate([a, np.zeros((extra, a.shape[1]))]) for k, a in self.arrays.items()}
        self.saturated = np.concatenate([self.saturated, np.zeros(extra, dtype=bool)])
        self.at_limit = np.concatenate([self.at_limit, np.zeros(extra, dtype=bool)])
        self.capacity += extra

    def __len__(self) -> int:
        return min(self.count, self.capacity)

    def _order(self) -> np.ndarray | slice:
        if not self.ring or self.count <= self.capacity:
            return slice(0, len(self))
        start = self.count % self.capacity
        return np.r_[start:self.capacity, 0:start]

    def column(self, name: str) -> np.ndarray:
        """A field in time order (a copy for rings, a view otherwise)."""
        src = {"t": self.t, "saturated": self.saturated, "at_limit": self.at_limit}.get(name)
        if src is None:
            src = self.arrays[name]
        return src[self._order()]

    def as_dict(self) -> dict[str, np.ndarray]:
        """All fields in time order."""
        return {k: self.column(k) for k in ["t", *LOG_VECTORS, "saturated", "at_limit"]}

    @property
    def nbytes(self) -> int:
        return int(self.t.nbytes + sum(a.nbytes for a in self.arrays.values()) + self.saturated.nbytes + self.at_limit.nbytes)


def choose_control_period(robot: Robot, controller: Controller, goals: np.ndarray, segment_times: list[float],
                          q0: np.ndarray, target_margin: float = 1.2) -> float:
    """The longest dt in {1, 1/2, 1/4, 1/8, 1/16} ms with dt·λmax(M⁻¹D_eff) ≤ `target_margin`.

    The margin is evaluated at rest at the start and at each goal's IK solution (the poses
    the arm passes through); target 1.2 leaves a factor 1.7 to the instability bound.
    """
    ctrl = make_controller(controller.name, robot, controller.gains)
    ctrl.plan(0.0, q0, goals, segment_times)
    poses = [q0, *ctrl.plan_info.q_goals]
    poses += [0.5 * (a + b) for a, b in zip(poses[:-1], poses[1:])]
    return control_period_at(ctrl, robot, poses, target_margin)


def control_period_at(controller: Controller, robot: Robot, poses: list[np.ndarray], target_margin: float = 1.2,
                      t: float = 0.0) -> float:
    """`choose_control_period` for given poses (at rest), for a controller already planned
    or holding — cheap enough for a slider callback (no IK)."""
    dq0 = np.zeros(robot.nq)
    worst_per_s = 0.0
    for q in poses:
        worst_per_s = max(worst_per_s, stability_margin(controller, robot.mass_matrix(q), t, q, dq0, 1.0))
    dt = 1e-3
    while dt * worst_per_s > target_margin and dt > 1e-3 / 16:
        dt /= 2
    return dt


class Runner:
    """Owns a Simulator and a Controller for one scenario; `tick()` advances one control period."""

    def __init__(self, scenario: Scenario, robot: Robot | None = None, log_capacity: int | None = None,
                 ring: bool = False, max_log_bytes: int | None = None) -> None:
        """`max_log_bytes`: the cap on a headless run's log (default `budget.DEFAULT_MAX_LOG_BYTES`,
        2 GB); a scenario that needs more is refused with `budget.LogBudgetError` before allocating."""
        scenario.validate()
        self.scenario = scenario
        self.robot = robot if robot is not None and robot.name == scenario.robot else load_robot(scenario.robot, with_visuals=False)
        self.q_start = self.robot.home() if scenario.q0 is None else self.robot.check_q(scenario.q0, "q0")
        self.controller = make_controller(scenario.controller, self.robot, scenario.gains)
        goals = np.asarray(scenario.goals, dtype=float)
        self.dt = scenario.dt if scenario.dt is not None else choose_control_period(
            self.robot, self.controller, goals, scenario.segment_times(), self.q_start)
        gravity_comp = self.controller.sim_gravity_comp if scenario.gravity_comp is None else scenario.gravity_comp
        self.options = SimOptions(dt=self.dt, substeps=scenario.substeps, integrator=scenario.integrator,
                                  gravity_comp=gravity_comp, joint_damping=scenario.joint_damping,
                                  saturate=scenario.saturate, joint_limits=scenario.joint_limits)
        self.sim = Simulator(self.robot, self.options, self.q_start)
        self.plan = self.controller.plan(0.0, self.q_start, goals, scenario.segment_times())
        self.warnings: list[str] = self.plan.warnings()
        self.holding = False  # True: no task, the controller holds the pose (dashboard idle)
        self.goal_times = list(self.plan.times[1:])
        self.scenario_dt = self.dt
        self.n_steps = int(round(scenario.total_time() / self.dt))
        if not ring:  # a ring's size is fixed by its caller; a headless log grows with the ticks
            check_log_budget(scenario.total_time(), min([self.dt, *_event_dts(scenario)]), self.robot.nq,
                             max_log_bytes)
        self.log = Log(self.robot.nq, log_capacity or self.n_steps, ring=ring)
        self.events = sorted(scenario.events, key=lambda e: e.step)
        self._next_event = 0
        self.ticks = 0  # control ticks done; events are keyed by it (dt may change mid-run)
        self.force = np.zeros(3)
        self._has_force = False
        self.margin = float("nan")
        self._margin_every = max(1, int(round(MARGIN_EVERY_S / self.dt)))
        self.diverged: Diverged | None = None
        self.max_margin = 0.0
        self._saturated_ticks = 0
        self._chatter_ticks = max(1, int(round(CHATTER_S / self.dt)))
        self.engine = self._pick_engine(scenario.engine)
        self._native = None
        self._native_log_id = 0
        if self.engine == "native":
            self._native = native.make_engine(self.robot)
            self._native_sync()
        self._update_margin()
        if not ring:  # headless: every tick time is known, so precompute the reference
            self.controller.schedule.tabulate(0.0, self.dt, self.n_steps + 1)

    def _pick_engine(self, requested: str) -> str:
        """"native" or "python" for `requested` ("auto" | "native" | "python")."""
        if requested not in native.ENGINES:
            raise ValueError(f"unknown engine {requested!r}; choose one of {', '.join(native.ENGINES)}")
        if requested == "python":
            return "python"
        why = native.unsupported_reason(self.robot, self.controller)
        if why is None:
            return "native"
        if requested == "native":
            raise ValueError(f"engine 'native' is not possible here: {why}")
        return "python"

    # -- events ----------------------------------------------------------------------------
    def apply_event(self, event: Event) -> None:
        """Apply one change now (raises ValueError/GainError; the state is unchanged on error)."""
        d = event.data
        if event.kind == "gains":
            self.controller.set_gains(d)
        elif event.kind == "switches":
            for key in ("gravity_comp", "joint_damping", "saturate"):
                if key in d:
                    setattr(self.sim.options, key, bool(d[key]))
        elif event.kind == "goals":
            self.holding = False
            goals = np.asarray(d["goals"], dtype=float)
            if "due" in d:  # moved goals of a running task: keep the schedule's due times
                self._plan_remaining(self.controller, goals, [float(x) for x in d["due"]])
            else:  # follow: min-jerk from the current state, one segment per goal
                self.plan = self.controller.plan(self.sim.t, self.sim.q, goals, d.get("segment_time", 2.0), self.sim.dq)
                self.goal_times = list(self.plan.times[1:])
                self.warnings.extend(self.plan.warnings())
        elif event.kind == "controller":
            self.switch_controller(d["name"], d.get("gains") or {})
        elif event.kind == "dt":
            self.set_dt(float(d["dt"]))
        elif event.kind == "force":
            self.force = np.asarray(d.get("force", [0, 0, 0]), dtype=float).reshape(3)
            self._has_force = bool(np.any(self.force != 0))
        if self._native is not None:
            self._native_sync()
        if event.kind in ("controller", "dt", "switches"):
            # Gains, goals and forces wait for the periodic update (≤ MARGIN_EVERY_S of sim
            # time): a slider sends one event per tick and the margin costs 2n torque calls.
            self._update_margin()

    def switch_controller(self, name: str, gains: dict[str, Any]) -> None:
        """Swap the controller mid-motion: the new one plans from the current state toward
        the goals not yet due, so the reference starts where the arm is (no jump)."""
        new = make_controller(name, self.robot, gains)
        if self.holding:
            new.hold(self.sim.t, self.sim.q)
        else:
            self._plan_remaining(new, self.plan.requested, self.goal_times)
        self.controller = new
        self.sim.options.gravity_comp = new.sim_gravity_comp

    def _plan_remaining(self, controller: Controller, goals: np.ndarray, due: list[float]) -> None:
        """Plan `controller` from the current state (position and velocity) through the goals
        whose due time is still ahead, keeping their due times (each segment at least 0.5 s);
        if all are past, go to the last goal in 1 s."""
        t = self.sim.t
        ahead = [(np.asarray(g, dtype=float), tg) for g, tg in zip(goals, due) if tg > t + 1e-9]
        if ahead:
            seg = [ahead[0][1] - t] + [b[1] - a[1] for a, b in zip(ahead[:-1], ahead[1:])]
            plan = controller.plan(t, self.sim.q, np.array([g for g, _ in ahead]), [max(x, 0.5) for x in seg],
                                   self.sim.dq)
        else:
            plan = controller.plan(t, self.sim.q, np.asarray(goals, dtype=float)[-1:], 1.0, self.sim.dq)
        self.plan = plan
        self.goal_times = list(plan.times[1:])
        self.warnings.extend(plan.warnings())

    def set_dt(self, dt: float) -> None:
        """Change the control period from the current tick on (ticks keep counting)."""
        self.sim.set_dt(dt)
        self.dt = float(dt)
        self._margin_every = max(1, int(round(MARGIN_EVERY_S / self.dt)))
        self._chatter_ticks = max(1, int(round(CHATTER_S / self.dt)))

    def hold(self) -> None:
        """Hold the current pose: no task (the dashboard's idle state)."""
        self.holding = True
        self.controller.hold(self.sim.t, self.sim.q)
        self.goal_times = []

    # -- stepping --------------------------------------------------------------------------
    def _update_margin(self) -> None:
        try:
            M = self.sim.robot.mass_matrix(self.sim.q)
            if self._native is None:
                self.margin = stability_margin(self.controller, M, self.sim.t, self.sim.q, self.sim.dq, self.dt)
            else:  # the same finite differences, of the compiled controller
                p, v, a = self.controller.schedule.sample(self.sim.t)
                D = self._native.damping_matrix(self.sim.q, self.sim.dq, p, v, a, DAMPING_FD_EPS)
                self.margin = margin_from_damping(D, M, self.dt)
        except np.linalg.LinAlgError:
            self.margin = float("inf")
        if self.margin >= MARGIN_UNSTABLE and self.max_margin < MARGIN_UNSTABLE:
            self.warnings.append(
                f"sampled-control unstable at t = {self.sim.t:.3f} s: dt·λmax(M⁻¹D_eff) = {self.margin:.2f} ≥ 2 "
                f"(dt = {self.dt * 1e3:g} ms); use a shorter control period or smaller damping gains")
        self.max_margin = max(self.max_margin, self.margin)


    @property
    def done(self) -> bool:
        return self.diverged is not None or self.sim.t >= self.n_steps * self.scenario_dt - 1e-12

    def tick(self) -> bool:
        """One control period: events due, τ = controller(t, q, q̇), integrate, log
        (on the native engine, one tick of it; the same steps in C++).

        Returns False (and sets `diverged`) when the guard stops the run; the log keeps
        every state up to the last finite one.
        """
        sim = self.sim
        self._before_tick()
        if self._native is not None:
            return self._native_block(1)
        t, q, dq = sim.t, sim.q, sim.dq
        try:
            tau = np.asarray(self.controller.compute(t, q, dq), dtype=float)
            # Checked before saturation, which would clip an inf to the limit unnoticed.
            if not float(tau @ tau) < math.inf:  # NaN or inf from a controller
                raise Diverged("the controller returned a non-finite torque", t)
            tau = sim.command_torque(tau)
            des = self.controller.desired(t, q)
            x, dx = sim.ee_state()
            # Row k: the state at t_k and the torque held over [t_k, t_k + dt).
            self.log.append(t, q, dq, des.q, des.dq, tau, x, des.x, dx, des.dx, sim.flags.saturated, sim.flags.at_limit)
            sim.advance(tau, self.force if self._has_force else None)
            self.ticks += 1
            # With saturation on, a sampled-control instability does not blow up: it
            # chatters between the torque limits. Stop it rather than show a buzzing arm.
            self._saturated_ticks = self._saturated_ticks + 1 if sim.flags.saturated else 0
            if self._saturated_ticks >= self._chatter_ticks and self.margin >= MARGIN_UNSTABLE:
                raise Diverged(f"torques chattering at their limits for {CHATTER_S:g} s with stability margin "
                               f"{self.margin:.2f} ≥ 2 (sampled-control instability)", sim.t)
        except Diverged as exc:
            self.diverged = exc
            return False
        return True

    def run(self) -> "RunResult":
        """Tick until the scenario's duration or divergence; returns log + metrics."""
        t0 = time.perf_counter()
        while not self.done:
            self.advance(1 << 30)
        return RunResult(self, time.perf_counter() - t0)

    def advance(self, max_ticks: int) -> bool:
        """Up to `max_ticks` ticks (fewer at the end of the run); False when it is stopped.

        The native engine runs them in blocks between the ticks where Python has work (an
        event, a margin update): the same ticks as `tick()` one by one, bit for bit.
        """
        if self._native is None:
            for _ in range(max_ticks):
                if self.done or not self.tick():
                    break
            return self.diverged is None
        left = max_ticks
        while left > 0 and not self.done:
            self._before_tick()
            n = min(left, self._margin_every - self.ticks % self._margin_every, self._ticks_left())
            if self._next_event < len(self.events):
                n = min(n, self.events[self._next_event].step - self.ticks)
            if not self._native_block(n):
                return False
            left -= n
        return self.diverged is None

    def _before_tick(self) -> None:
        """Python's work at the start of a tick: the events due now, the periodic margin."""
        while self._next_event < len(self.events) and self.events[self._next_event].step <= self.ticks:
            self.apply_event(self.events[self._next_event])
            self._next_event += 1
        if self.ticks % self._margin_every == 0:
            self._update_margin()

    def _ticks_left(self) -> int:
        """Ticks until `done` (≥ 1 while not done), from the same t formula as the simulator."""
        sim, end = self.sim, self.n_steps * self.scenario_dt - 1e-12
        k = max(1, int(math.ceil((end - sim.t) / self.dt)))
        while k > 1 and sim.t0 + (sim.steps + k - 1) * self.dt >= end:
            k -= 1
        while sim.t0 + (sim.steps + k) * self.dt < end:
            k += 1
        return k

    # -- the native engine -----------------------------------------------------------------
    def _native_sync(self) -> None:
        """Push options, controller parameters and state to the compiled engine (after
        construction and every event; state and flags stay the engine's between events)."""
        eng, sim, o = self._native, self.sim, self.sim.options
        eng.set_options(o.dt, int(o.substeps), o.integrator, o.gravity_comp, o.joint_damping, o.saturate,
                        o.joint_limits == "clamp", o.max_velocity, o.max_acceleration)
        eng.set_controller(*native.controller_params(self.controller))
        eng.set_state(sim.q, sim.dq, sim.t0, sim.steps)
        eng.set_flags(sim.flags.at_limit, sim.flags.saturated, self._saturated_ticks)

    def _native_block(self, n: int) -> bool:
        """Run n ticks natively (no event or margin update due inside); like `tick`, False
        and `diverged` set when the run is stopped."""
        eng, sim, log = self._native, self.sim, self.log
        log.reserve(n)
        # The engine writes rows straight into the log's arrays; re-attach after a growth.
        if id(log.t) != self._native_log_id:
            a = log.arrays
            eng.attach_log(log.t, a["q"], a["dq"], a["q_des"], a["dq_des"], a["tau"], a["x"], a["x_des"], a["dx"],
                           a["dx_des"], log.saturated, log.at_limit, log.ring)
            self._native_log_id = id(log.t)
        P, V, A = self.controller.schedule.samples(sim.t0, self.dt, sim.steps, n)
        status, done, rows, t_stop, code, joint, value = eng.run(
            P, V, A, n, log.count, self.force if self._has_force else None, self.margin >= MARGIN_UNSTABLE,
            self._chatter_ticks)
        log.count += rows
        self.ticks += done
        sim.q, sim.dq, sim.ddq, sim.tau_applied = eng.q, eng.dq, eng.ddq, eng.tau_applied
        sim.steps = eng.steps
        sim.t = sim.t0 + sim.steps * sim.options.dt
        sim.flags.saturated, sim.flags.at_limit = eng.saturated, eng.at_limit
        self._saturated_ticks = eng.saturated_ticks
        if status == 0:
            return True
        if status == 1:  # the simulator's guard (sim.Simulator._guard's sentences)
            reason = ("the state became non-finite (NaN/inf)" if code == 1 else
                      f"joint {joint} velocity {value:.3g} rad/s exceeds the guard {sim.options.max_velocity:g} rad/s"
                      if code == 2 else f"joint {joint} acceleration {value:.3g} rad/s² exceeds the guard")
        elif status == 2:
            reason = "the controller returned a non-finite torque"
        else:
            reason = (f"torques chattering at their limits for {CHATTER_S:g} s with stability margin "
                      f"{self.margin:.2f} ≥ 2 (sampled-control instability)")
        self.diverged = Diverged(reason, t_stop)
        return False


class RunResult:
    """A finished run: the log, the metrics and how it ended."""

    def __init__(self, runner: Runner, wall_s: float) -> None:
        self.runner = runner
        self.scenario = runner.scenario
        self.log = runner.log
        self.wall_s = wall_s
        self.metrics = compute_metrics(runner)

    @property
    def diverged(self) -> bool:
        return self.runner.diverged is not None

    def to_json(self) -> dict[str, Any]:
        """The CLI's run object (DESIGN.md): controller, metrics, diverged, sim_wall_s, …"""
        d = self.runner.diverged
        return {"controller": self.scenario.controller, "robot": self.scenario.robot,
                "dt": self.runner.dt, "engine": self.runner.engine, "metrics": self.metrics, "diverged": d is not None,
                "diverged_at_s": None if d is None else d.t, "diverged_reason": None if d is None else d.reason,
                "warnings": list(self.runner.warnings) + self._flag_warnings(), "sim_wall_s": self.wall_s}

    def _flag_warnings(self) -> list[str]:
        """Sentences for flags a user should not miss in a table of numbers."""
        out = []
        if self.metrics["joint_limit_time_s"] > 0:
            out.append(f"joints were at their position limits for {self.metrics['joint_limit_time_s']:.3f} s")
        if self.metrics["saturation_time_s"] > 0:
            out.append(f"torques were saturated at the effort limits for {self.metrics['saturation_time_s']:.3f} s")
        return out


def compute_metrics(runner: Runner) -> dict[str, Any]:
    """Task- and joint-space metrics of a (possibly diverged) run; units in the names.

    error_at_goal_m[k] = ‖x(t_k) − goal_k‖ at goal k's due time (null if the run stopped
    before); rms/max_error_m of ‖x_des − x‖; settling_time_s: from the last goal's due time
    until ‖x − goal‖ stays under 5 mm (null if never); effort = ∫‖τ‖² dt [N²·m²·s];
    overshoot_m: largest excursion past the last goal along the last segment's direction.
    """
    log = runner.log
    t, x, x_des, q, q_des, tau = (log.column(k) for k in ("t", "x", "x_des", "q", "q_des", "tau"))
    # Per-row durations: the control period may change during a run ("dt" events).
    row_dt = np.diff(t, append=t[-1] + runner.dt) if len(t) else np.zeros(0)
    err = np.linalg.norm(x_des - x, axis=1)
    goals = np.asarray(runner.plan.requested, dtype=float)
    if len(t) == 0:  # stopped before its first tick (a non-finite torque at t = 0): nothing to measure
        return {"error_at_goal_m": [None] * len(goals), "final_error_m": None, "rms_error_m": None,
                "max_error_m": None, "effort": 0.0, "settling_time_s": None, "overshoot_m": None,
                "saturation_time_s": 0.0, "joint_limit_time_s": 0.0, "stability_margin": float(runner.margin),
                "max_stability_margin": float(runner.max_margin)}
    times = runner.goal_times or [float(t[-1])]
    at_goal: list[float | None] = []
    for g, tg in zip(goals, times):
        k = int(np.searchsorted(t, tg - 1e-9))
        # A goal due exactly at the end of the run is read off the last row.
        k = len(t) - 1 if k == len(t) and not runner.diverged and tg <= t[-1] + runner.dt + 1e-9 else k
        at_goal.append(float(np.linalg.norm(x[k] - g)) if k < len(t) else None)
    final_goal = goals[-1]
    dist_final = np.linalg.norm(x - final_goal, axis=1)
    after = t >= times[-1] - 1e-12
    settling = None
    if after.any() and not runner.diverged:
        outside = np.where(after & (dist_final >= SETTLE_TOL_M))[0]
        if outside.size == 0:
            settling = 0.0
        elif outside[-1] < len(t) - 1:
            settling = float(t[outside[-1] + 1] - times[-1])
    start = runner.plan.targets[-2] if len(goals) > 1 else x[0]
    direction = final_goal - start
    overshoot = 0.0
    if np.linalg.norm(direction) > 1e-9 and after.any():
        u = direction / np.linalg.norm(direction)
        overshoot = float(max(0.0, np.max((x[after] - final_goal) @ u)))
    metrics: dict[str, Any] = {
        "error_at_goal_m": at_goal,
        "final_error_m": float(dist_final[-1]),
        "rms_error_m": float(np.sqrt(np.mean(err ** 2))),
        "max_error_m": float(np.max(err)),
        "effort": float(np.sum(np.sum(tau ** 2, axis=1) * row_dt)),
        "settling_time_s": settling,
        "overshoot_m": overshoot,
        "saturation_time_s": float(np.sum(row_dt[log.column("saturated")])),
        "joint_limit_time_s": float(np.sum(row_dt[log.column("at_limit")])),
        "stability_margin": float(runner.margin),
        "max_stability_margin": float(runner.max_margin),
    }
    if runner.controller.space == "joint":
        jerr = q_des - q
        metrics["joint_rms_error_rad"] = float(np.sqrt(np.mean(np.sum(jerr ** 2, axis=1))))
        metrics["joint_max_error_rad"] = float(np.max(np.abs(jerr)))
    return metrics


def _event_dts(scenario: Scenario) -> list[float]:
    """The positive control periods that "dt" events switch to (a shorter one means more ticks)."""
    out = []
    for e in scenario.events:
        dt = e.data.get("dt") if e.kind == "dt" else None
        if isinstance(dt, (int, float)) and not isinstance(dt, bool) and math.isfinite(dt) and dt > 0:
            out.append(float(dt))
    return out


def run_scenario(scenario: Scenario, max_log_bytes: int | None = None) -> RunResult:
    """Build a Runner and run it to the end (`max_log_bytes`: see `Runner`)."""
    return Runner(scenario, max_log_bytes=max_log_bytes).run()


__all__ = ["COURSE_GOALS", "Event", "GainError", "Log", "RunResult", "Runner", "Scenario", "Snapshot",
           "choose_control_period", "compute_metrics", "run_scenario"]
