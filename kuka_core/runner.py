"""The Runner: one scenario's run — its models, controller, events, engine, margin, log.

A `Runner` advances a `Scenario` one control tick at a time (`tick`) or several (`advance`),
applying its events (`events.py`) at the tick they were recorded on. The per-tick work is an `Engine`'s
(`engines.py`: the compiled one when it is built, else the Python reference), run in blocks
between the ticks where Python has work (an event, a stability-margin update every 0.1 s of
sim time); the Runner itself has no engine branches.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from itertools import pairwise
from typing import Any, ClassVar, Literal

import msgspec
import numpy as np

from . import native, strict_json
from .budget import check_log_budget
from .controllers import Controller, GainError, make_controller
from .engines import CHATTER_S, ENGINE_TYPES, Engine, NativeEngine, TickResult
from .events import ControllerEvent, DtEvent, Event, ForceEvent, GainsEvent, GoalsEvent, SwitchesEvent
from .log import Log
from .metrics import compute_metrics
from .robot import ROBOTS, Robot, RotorInertiaError, load_robot
from .scenario import Scenario, ScenarioError
from .sim import Diverged, SimOptions, Simulator
from .stability import (
    GROWTH_UNSTABLE,
    MARGIN_UNSTABLE,
    choose_control_period,
    feedback_margin,
    growth_rate,
    is_builtin_law,
    plant_derivatives,
    state_jacobians,
)
from .user_controller import UserCode, UserCodeError, UserController, discarded_prints, make_user_controller
from .user_function import FunctionSpec, function_code, make_function_controller

MARGIN_EVERY_S = 0.1  # how often the stability margin is evaluated [s of sim time]
USER_CODE_DT = 1e-3  # the control period of a user's law without dt and without probing [s] (the course's)


class Runner:
    """Owns a Simulator and a Controller for one scenario; `tick()` advances one control period."""

    def __init__(self, scenario: Scenario, robot: Robot | None = None, log_capacity: int | None = None,
                 ring: bool = False, max_log_bytes: int | None = None,
                 functions: Mapping[str, FunctionSpec] | None = None) -> None:
        """`max_log_bytes`: the cap on a headless run's log (default `budget.DEFAULT_MAX_LOG_BYTES`,
        2 GB); a scenario that needs more is refused with `budget.LogBudgetError` before allocating.
        `functions`: controllers passed from Python, by the label of the `user_code` entry that
        records their source (`with_function`): the live function runs, not the recorded source."""
        self.functions: dict[str, FunctionSpec] = dict(functions or {})
        scenario.validate()
        scenario = scenario.typed()  # (events given as dicts become typed events, checked)
        self.scenario = scenario
        # The version of each user file in use now: the scenario's, until a "controller" event
        # brings a new one (hot reload). `scenario` itself stays as given (sessions record it).
        self.user_code: dict[str, UserCode] = {c.label: c for c in scenario.user_code}
        self.robot = self._make_plant(robot)
        self.controller_robot = self._make_controller_model()
        self.q_start = self.robot.home() if scenario.q0 is None else self.robot.check_q(scenario.q0, "q0")
        outside = np.flatnonzero((self.q_start < self.robot.q_lower) | (self.q_start > self.robot.q_upper))
        if outside.size:  # the first tick would teleport the joint to its limit
            i = int(outside[0])
            raise ScenarioError(f"q0[{i}] = {self.q_start[i]:g} rad is outside joint {i + 1}'s limits "
                                f"[{self.robot.q_lower[i]:g}, {self.robot.q_upper[i]:g}] rad on {self.robot.name}")
        dq_start = None if scenario.dq0 is None else self.robot.check_q(scenario.dq0, "dq0")
        self.controller = self._make_controller(scenario.controller, scenario.gains)
        if scenario.state0 is not None:  # (a continued run: the law's memory at the tick it continues from)
            # (a log's state columns are its controllers' largest state, zero-padded for a shorter one)
            size, given = self.controller.state_size(), np.asarray(scenario.state0, dtype=float)
            if given.size < size or np.any(given[size:] != 0):
                raise ScenarioError(f"state0 has {given.size} values; controller {scenario.controller!r} has a "
                                    f"state of {size}")
            self.controller.state = given[:size].copy()
        self.initial_gains = self.controller.gains  # (immutable: set_gains makes a new Struct)
        self.initial_space = self.controller.space
        self.controller_description = self.controller.description
        self.initial_rotor_inertia = self.rotor_inertia
        goals = np.asarray(scenario.goals, dtype=float)
        gravity_comp = self.controller.sim_gravity_comp if scenario.gravity_comp is None else scenario.gravity_comp
        self.initial_gravity_comp = bool(gravity_comp)
        # A user's law is probed (extra calls of its code) only when the scenario asks for it.
        self.probe_user_code = scenario.probe_margin
        if scenario.dt is not None:
            self.dt = scenario.dt
        elif not self.may_probe(self.controller):
            self.dt = USER_CODE_DT  # the course's period: no extra calls to choose one
        else:
            with discarded_prints():
                self.dt = choose_control_period(self.robot, self.controller, goals, scenario.segment_times(),
                                                self.q_start, gravity_comp=gravity_comp, probe_user_code=True)
        self.options = SimOptions(dt=self.dt, substeps=scenario.substeps, integrator=scenario.integrator,
                                  gravity_comp=gravity_comp, joint_damping=scenario.joint_damping,
                                  saturate=scenario.saturate, joint_limits=scenario.joint_limits)
        if scenario.max_velocity is not None:
            self.options.max_velocity = float(scenario.max_velocity)
        if scenario.max_acceleration is not None:
            self.options.max_acceleration = float(scenario.max_acceleration)
        self.sim = Simulator(self.robot, self.options, self.q_start, dq_start)
        # (from q̇0 when the run starts moving, as a re-plan mid-motion does: no jump in the reference)
        self.plan = self.controller.plan(0.0, self.q_start, goals, scenario.segment_times(), dq_start)
        self.warnings: list[str] = self.plan.warnings()
        self.holding = False  # True: no task, the controller holds the pose (dashboard idle)
        self.goal_times = list(self.plan.times[1:])
        self.scenario_dt = self.dt
        self.n_steps = int(round(scenario.total_time() / self.dt))
        if not ring:  # a ring's size is fixed by its caller; a headless log grows with the ticks
            check_log_budget(scenario.total_time(), min([self.dt, *_event_dts(scenario)]), self.robot.nq,
                             max_log_bytes)
        self.events = sorted(scenario.events, key=lambda e: e.step)
        n_state = self._check_events()
        self.log = Log(self.robot.nq, log_capacity or self.n_steps, ring=ring, n_state=n_state)
        self._next_event = 0
        self.ticks = 0  # control ticks done; events are keyed by it (dt may change mid-run)
        self.force = np.zeros(3)
        self._has_force = False
        self.margin = float("nan")
        # ln ρ(A)/dt of the linearised tick map over (q, q̇, state) [1/s] (stability.py): laws
        # with state only (NaN for a pure law, whose sampled-control margin is the test).
        self.growth_rate = float("nan")
        self.max_growth_rate = float("nan")  # (max over the run; NaN: never evaluated)
        self._margin_every = max(1, int(round(MARGIN_EVERY_S / self.dt)))
        self.diverged: Diverged | None = None
        self.stopped_by: Literal["diverged", "user_code"] = "diverged"  # why `diverged` is set
        self.interrupted = False  # stopped by a Ctrl-C (interrupt.STOP) before the end: not diverged
        self.max_margin = 0.0
        self.margin_skipped = False  # a user's law ran unprobed at some point: its margin is unknown
        self._chatter_ticks = max(1, int(round(CHATTER_S / self.dt)))
        self.engine = self._pick_engine(scenario.engine)  # "native" | "python" (recorded in sessions)
        self.backend: Engine = (NativeEngine(self.sim, self.log, self.controller_robot
                                             if scenario.controller_model != "plant" else None)
                                if self.engine == "native" else ENGINE_TYPES[self.engine](self.sim, self.log))
        self.backend.sync(self.controller)
        self._update_margin()
        if not ring and self.controller.schedule is not None:  # headless: every tick time is known,
            self.controller.schedule.tabulate(0.0, self.dt, self.n_steps + 1)  # so precompute the reference

    def _check_events(self) -> int:
        """What the events' schema leaves to the robot and the controller, checked before
        simulating, not mid-run: gains events applied in order to a spare controller (a gain
        name, a per-joint list of the wrong length), a rotor switch on an arm without data.
        Returns the largest law state of the run's controllers (the log's state columns)."""
        spare: Controller | None = None
        n_state = self.controller.state_size()
        for e in self.events:
            try:
                if isinstance(e, SwitchesEvent) and e.data.rotor_inertia and self.rotor_armature is None:
                    raise RotorInertiaError(f"robot {self.robot.name!r} has no rotor inertia data (only the iiwa14 "
                                            f"arms do)")
                if isinstance(e, ControllerEvent):
                    spare = self._make_controller(e.data.name, dict(e.data.gains), e.data.code)
                    n_state = max(n_state, spare.state_size())
                elif isinstance(e, GainsEvent):
                    if spare is None:
                        spare = self._make_controller(self.scenario.controller, dict(self.scenario.gains))
                    spare.set_gains(e.data)
            except (GainError, UserCodeError, ValueError) as exc:
                raise ScenarioError(f"event at step {e.step} ({e.kind}): {exc}") from None
        return n_state

    # -- the models ------------------------------------------------------------------------
    def _make_plant(self, robot: Robot | None) -> Robot:
        """The simulated arm: this Runner's own copy (a switch never leaks into the caller's
        robot or a cache), with the rotor inertia as the scenario says."""
        sc = self.scenario
        plant = robot.clone() if robot is not None and robot.name == sc.robot else load_robot(
            sc.robot, with_visuals=False, rotor_inertia=False)
        data = plant.rotor_data
        self.rotor_armature: np.ndarray | None = (np.asarray(sc.armature, dtype=float) if sc.armature is not None
                                                  else data)
        if self.rotor_armature is not None and self.rotor_armature.shape != (plant.nq,):
            raise ScenarioError(f"armature needs {plant.nq} values for {plant.name}, got {self.rotor_armature.size}")
        spec = ROBOTS.get(sc.robot)
        on = (spec is not None and spec.rotor_inertia) if sc.rotor_inertia is None else sc.rotor_inertia
        self._set_plant_rotor(plant, on)
        return plant

    def _set_plant_rotor(self, plant: Robot, on: bool) -> None:
        if not on:
            plant.set_armature(np.zeros(plant.nq))
        elif self.rotor_armature is None:
            raise RotorInertiaError(f"robot {plant.name!r} has no rotor inertia data (only the iiwa14 arms do); "
                                    f"run it without rotor inertia")
        else:
            plant.set_armature(self.rotor_armature)
        self.rotor_inertia = bool(on)

    def _make_controller_model(self) -> Robot:
        """The model the controller computes with (`Scenario.controller_model`)."""
        kind = self.scenario.controller_model
        if kind == "course":
            return load_robot("iiwa14-course", with_visuals=False, rotor_inertia=False)
        model = self.robot.clone()
        if kind == "links_only":
            model.set_armature(np.zeros(model.nq))
        return model

    def _make_controller(self, name: str, gains: dict[str, Any], code: UserCode | None = None) -> Controller:
        """A built-in by registry name, or a user's file embedded in the scenario by label
        (or `code` itself: a hot reload's new version)."""
        # A function passed from Python runs as itself (a hot swap updates `functions` first);
        # its `code` is only the record of its source.
        spec = self.functions.get(name)
        code = code if code is not None else self.user_code.get(name)
        if code is None:
            return make_controller(name, self.controller_robot, gains, plant=self.robot)
        ctrl = (make_function_controller(self.controller_robot, spec, code, gains) if spec is not None
                else make_user_controller(self.controller_robot, code, gains))
        if isinstance(ctrl, UserController):
            ctrl.dt = self.dt if hasattr(self, "dt") else (self.scenario.dt or 1e-3)
        return ctrl

    def set_rotor_inertia(self, on: bool) -> None:
        """Switch the plant's rotor inertia now (the state is kept); a controller on the
        "plant" model follows it, the other controller models do not."""
        self._set_plant_rotor(self.robot, on)
        if self.scenario.controller_model == "plant":
            self.controller_robot.set_armature(self.robot.armature)
            self.controller.robot.set_armature(self.robot.armature)
            self.controller._kin_key = None
        self.backend.set_plant_armature(self.robot.armature)
        if self.scenario.controller_model == "plant":
            self.backend.set_controller_model(self.controller_robot)
        self.backend.sync(self.controller)

    @property
    def model_label(self) -> str:
        """The model in use, for status lines and reports: "rotor inertia on · controller: plant"."""
        return (f"rotor inertia {'on' if self.rotor_inertia else 'off'} · controller model: "
                f"{self.scenario.controller_model.replace('_', ' ')}")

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
        """Apply one event now, by the method for its kind (raises ValueError/GainError; the
        state is unchanged on error)."""
        self._APPLY[type(event)](self, event)
        if isinstance(event, GainsEvent):  # the same law with new values: to the engine as data
            self.backend.set_gains(self.controller)
        else:
            self.backend.sync(self.controller)
        if isinstance(event, (ControllerEvent, DtEvent, SwitchesEvent)):
            # Gains, goals and forces wait for the periodic update (≤ MARGIN_EVERY_S of sim
            # time): a slider sends one event per tick and the margin costs 2n torque calls.
            self._update_margin()

    def _apply_gains_event(self, event: GainsEvent) -> None:
        self.controller.set_gains(event.data)  # (the law validates and sets its gains)

    def _apply_switches(self, event: SwitchesEvent) -> None:
        changes = event.data.changes()
        if "rotor_inertia" in changes and changes["rotor_inertia"] != self.rotor_inertia:
            self.set_rotor_inertia(changes["rotor_inertia"])  # first: it can refuse (no rotor data)
        for key in ("gravity_comp", "joint_damping", "saturate"):
            if key in changes:
                setattr(self.sim.options, key, changes[key])

    def _apply_goals(self, event: GoalsEvent) -> None:
        d = event.data
        self.holding = False
        goals = np.asarray(d.goals, dtype=float)
        if d.due is not None:  # moved goals of a running task: keep the schedule's due times
            self._plan_remaining(self.controller, goals, [float(x) for x in d.due])
        else:  # follow: min-jerk from the current state, one segment per goal
            self.plan = self.controller.plan(self.sim.t, self.sim.q, goals, d.segment_time, self.sim.dq)
            self.goal_times = list(self.plan.times[1:])
            self.warnings.extend(self.plan.warnings())

    def _apply_controller(self, event: ControllerEvent) -> None:
        self.switch_controller(event.data.name, dict(event.data.gains), event.data.code)

    def _apply_dt(self, event: DtEvent) -> None:
        self.set_dt(event.data.dt)

    def _apply_force(self, event: ForceEvent) -> None:
        self.force = np.asarray(event.data.force, dtype=float).reshape(3)
        self._has_force = bool(np.any(self.force != 0))

    _APPLY: ClassVar[dict[type[Event], Any]] = {GainsEvent: _apply_gains_event, SwitchesEvent: _apply_switches,
                                      GoalsEvent: _apply_goals, ControllerEvent: _apply_controller,
                                      DtEvent: _apply_dt, ForceEvent: _apply_force}

    def switch_controller(self, name: str, gains: dict[str, Any], code: UserCode | None = None) -> None:
        """Swap the controller mid-motion: the new one plans from the current state toward
        the goals not yet due, so the reference starts where the arm is (no jump). `code`:
        a user file's new version, which replaces that label's code in `user_code` from now on."""
        new = self._make_controller(name, gains, code)
        if code is not None:
            code.check_hash()
            self.user_code[code.label] = code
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
        # strict=False keeps what a session with a `due` list of another length has always done
        # (the pairs present are used); session._check_event does not compare the two lengths.
        ahead = [(np.asarray(g, dtype=float), tg) for g, tg in zip(goals, due, strict=False) if tg > t + 1e-9]
        if ahead:
            seg = [ahead[0][1] - t] + [b[1] - a[1] for a, b in pairwise(ahead)]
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
        if isinstance(self.controller, UserController):
            self.controller.dt = self.dt
        self._margin_every = max(1, int(round(MARGIN_EVERY_S / self.dt)))
        self._chatter_ticks = max(1, int(round(CHATTER_S / self.dt)))

    def resume_after_user_code(self) -> bool:
        """Clear a stop by the user's code (`stopped_by == "user_code"`) so the run goes on from
        the tick that failed: that tick logged nothing and integrated nothing, so state and log
        are as they were before it. Call it after an event that replaces the failing code at
        this tick (the replay applies that event before the tick, so it never calls the old
        code there: the same log, bit for bit). False if the run was not stopped that way."""
        if self.diverged is None or self.stopped_by != "user_code":
            return False
        self.diverged = None
        self.stopped_by = "diverged"
        return True

    def hold(self) -> None:
        """Hold the current pose: no task (the dashboard's idle state)."""
        self.holding = True
        self.controller.hold(self.sim.t, self.sim.q)
        self.goal_times = []

    # -- stepping --------------------------------------------------------------------------
    def may_probe(self, controller: Controller) -> bool:
        """Whether the margin's finite differences may call `controller`: always for a built-in
        law (a pure function of t, q, q̇), for anything else (a user's file or class) only
        with `probe_user_code` (Scenario.probe_margin) or, for a function passed from Python,
        when its `FunctionSpec` asks for it (`probe=True`: it probes a copy of itself)."""
        asked = bool(getattr(getattr(controller, "spec", None), "probe", False))
        return self.probe_user_code or asked or is_builtin_law(controller)

    @property
    def margin_probed(self) -> bool:
        """Whether the margin shown is computed (False: a user's law, not probed; margin NaN)."""
        return self.may_probe(self.controller)

    def _update_margin(self) -> None:
        """margin = dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)) at the current state (plant's M;
        K_eff includes the simulator's held g(q) when it adds it), and the growth rate
        ln ρ(A)/dt of the linearised tick map over (q, q̇, law state) (stability.py). The
        margin is NaN for a user's law that may not be probed (`may_probe`): the run never
        calls its code for the margin."""
        sim = self.sim
        if not self.may_probe(self.controller):
            self.margin = self.max_margin = float("nan")
            self.margin_skipped = True
            self.log.mark_margin(self.margin)
            return
        try:
            # Laws with state only, which the margin cannot see (a pure law's loop is the margin's
            # business; a frozen linearisation of a task-space law along its motion is not a
            # stability test). Their state Jacobians by differences of a built-in only (user
            # code is never probed for them).
            stateful = bool(self.controller.state.size) and native.is_builtin(self.controller)
            if not stateful:  # the margin alone: one call (compiled for a compiled law)
                self.margin = self.backend.margin(self.controller, sim.t, sim.q, sim.dq, self.dt)
            else:
                M = sim.robot.mass_matrix(sim.q)
                K, D = self.backend.feedback_matrices(self.controller, sim.t, sim.q, sim.dq)
                self.margin = feedback_margin(K, D, M, self.dt)
                state = state_jacobians(self.controller, sim.t, sim.q, sim.dq, self.dt)
                self.growth_rate = growth_rate(K, D, M, self.dt, state, self._plant_derivatives())
        except np.linalg.LinAlgError:
            self.margin = float("inf")
            self.growth_rate = float("inf") if self.controller.state.size else self.growth_rate
        except UserCodeError:
            pass  # the probe failed: the real call at this tick will report it (margin kept)
        if self.growth_rate > GROWTH_UNSTABLE and not self.max_growth_rate > GROWTH_UNSTABLE:  # (NaN: never warned)
            self.warnings.append(
                f"the closed loop grows at t = {sim.t:.3f} s: growth rate ln ρ(A)/dt = {self.growth_rate:.3g} /s > "
                f"{GROWTH_UNSTABLE:g} /s (the linearised tick over q, q̇ and the law's state, e.g. an integral "
                f"too strong for the damping); lower the integral gain or raise the damping")
        self.max_growth_rate = float(np.fmax(self.max_growth_rate, self.growth_rate))  # (NaN-aware)
        self._record_margin(self.margin, sim.t)

    def _record_margin(self, margin: float, t: float, row: int | None = None) -> None:
        """A margin taken at time t [s] (before the tick that logs `row`; default: the next
        row): the current and the largest margin, the warning when it first reaches 2, and
        the log's margin column (this value from that row on)."""
        self.margin = margin
        if margin >= MARGIN_UNSTABLE and self.max_margin < MARGIN_UNSTABLE:
            self.warnings.append(
                f"sampled-control unstable at t = {t:.3f} s: dt·λmax(M⁻¹(D_eff + dt/2·K_eff)) = "
                f"{margin:.2f} ≥ 2 (dt = {self.dt * 1e3:g} ms); use a shorter control period or smaller gains")
        self.max_margin = margin if math.isnan(self.max_margin) else max(self.max_margin, margin)
        self.log.mark_margin(margin, row)

    def _plant_derivatives(self) -> tuple[np.ndarray, np.ndarray]:
        """The plant's (∂q̈/∂q, ∂q̈/∂q̇) at the torque this tick would hold (the law's τ, the
        simulator's g(q), the push), for the growth rate."""
        sim = self.sim
        tau = np.asarray(self.controller.probe_instance().compute(sim.t, sim.q, sim.dq), dtype=float)
        if sim.options.gravity_comp:
            tau = tau + sim.robot.gravity(sim.q)
        if self._has_force:
            tau = tau + sim.robot.position_jacobian(sim.q).T @ self.force
        return plant_derivatives(sim.robot, sim.q, sim.dq, tau,
                                 sim.robot.damping if sim.options.joint_damping else None)

    @property
    def done(self) -> bool:
        return self.diverged is not None or self.interrupted or self.sim.t >= self.n_steps * self.scenario_dt - 1e-12

    def tick(self) -> bool:
        """One control period: the events due, τ = controller(t, q, q̇), integrate, log.

        Returns False (and sets `diverged`) when the run is stopped; the log keeps every
        state up to the last finite one.
        """
        return self.advance(1)

    def run(self) -> RunResult:
        """Tick until the scenario's duration or a stop; returns log + metrics."""
        t0 = time.perf_counter()
        while not self.done:
            self.advance(1 << 30)
        return RunResult(self, time.perf_counter() - t0)

    def advance(self, max_ticks: int) -> bool:
        """Up to `max_ticks` ticks (fewer at the end of the run); False when it is stopped.

        The engine runs them in blocks between the ticks where Python has work (an event, a
        margin update in Python): the same ticks as `tick()` one by one, bit for bit. A
        compiled law without state has its margins taken inside the block (the same call at
        the same ticks), so a headless run of it is one block per event.
        """
        left = max_ticks
        while left > 0 and not self.done:
            self._before_tick()
            inside = self.backend.takes_margins(self.controller)  # (a built-in law: always probed)
            n = min(left, self._ticks_left())
            if not inside:
                n = min(n, self._margin_every - self.ticks % self._margin_every)
            if self._next_event < len(self.events):
                n = min(n, self.events[self._next_event].step - self.ticks)
            if not self._block(n, self._margin_every if inside else 0):
                return False
            left -= n
        return self.diverged is None

    def _block(self, n: int, margin_every: int = 0) -> bool:
        """n ticks in one engine call; with margin_every, the engine takes the margins due
        inside the block (the first at the next multiple of margin_every ticks)."""
        next_margin = margin_every - self.ticks % margin_every if margin_every else 0
        result: TickResult = self.backend.run(n, self.controller, self.force if self._has_force else None,
                                              self.margin, self._chatter_ticks, margin_every, next_margin, self.dt)
        for row, margin, t in result.margins:
            self._record_margin(margin, t, row)
        self.ticks += result.ticks
        if result.status == "ok":
            return True
        if result.status == "interrupted":
            self.interrupted = True
            return False
        self.stopped_by = "user_code" if result.status == "user_code" else "diverged"
        self.diverged = Diverged(result.reason, result.t_stop)
        return False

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
        """The CLI's run object (docs/cli.md): controller, metrics, diverged, sim_wall_s, …, as
        strict JSON: a non-finite number (an infinite stability margin) is null with a
        "<key>_reason" beside it (`strict_json.strict`), so `json.dumps(allow_nan=False)` takes it."""
        d = self.runner.diverged
        return strict_json.strict({"controller": self.scenario.controller, "robot": self.scenario.robot,
                "dt": self.runner.dt, "engine": self.runner.engine,
                "model": {"rotor_inertia": self.runner.rotor_inertia, "armature": self.runner.robot.armature.tolist(),
                          "controller_model": self.scenario.controller_model}, "metrics": self.metrics, "diverged": d is not None,
                "diverged_at_s": None if d is None else d.t, "diverged_reason": None if d is None else d.reason,
                "stopped": d is not None, "stopped_by": None if d is None else self.runner.stopped_by,
                "margin_probed": not self.runner.margin_skipped,
                "warnings": list(self.runner.warnings) + self._flag_warnings(), "sim_wall_s": self.wall_s})

    def _flag_warnings(self) -> list[str]:
        """Sentences for flags a user should not miss in a table of numbers."""
        out = []
        if self.runner.margin_skipped:
            out.append(f"the stability margin of {self.scenario.controller} was not computed: probing it calls your "
                       f"code 15 more times every {MARGIN_EVERY_S:g} s of simulated time (run --probe-margin, "
                       f"Scenario(probe_margin=True))")
        runner = self.runner
        late = runner.events[runner._next_event:] if runner.diverged is None and runner.done else []
        if late:  # the run ended before their tick: say so, a dropped change looks like one that did nothing
            out.append(f"{len(late)} event{'s' if len(late) > 1 else ''} after the end of the run {'were' if len(late) > 1 else 'was'} "
                       f"not applied (the first: {late[0].kind} at step {late[0].step}; the run ended after "
                       f"{runner.ticks} ticks)")
        if self.metrics["joint_limit_time_s"] > 0:
            out.append(f"joints were at their position limits for {self.metrics['joint_limit_time_s']:.3f} s")
        if self.metrics["saturation_time_s"] > 0:
            out.append(f"torques were saturated at the effort limits for {self.metrics['saturation_time_s']:.3f} s")
        return out


def _event_dts(scenario: Scenario) -> list[float]:
    """The positive control periods that "dt" events switch to (a shorter one means more ticks)."""
    return [e.data.dt for e in scenario.events if isinstance(e, DtEvent)]


def with_function(scenario: Scenario, controller: Callable[..., Any] | FunctionSpec,
                  gains: dict[str, Any] | None = None) -> tuple[Scenario, dict[str, FunctionSpec]]:
    """`scenario` run by a function passed from Python: (the scenario with the function's
    source embedded as `user_code` and named as its controller, {label: spec} for `Runner`).

    `controller`: a function `(t, q, dq)` or `(t, q, dq, ref, gains)`, or a `FunctionSpec`;
    `gains`: the defaults of a 5-argument function's gains (a file's GAINS)."""
    spec = controller if isinstance(controller, FunctionSpec) else FunctionSpec(controller, dict(gains or {}))
    if isinstance(controller, FunctionSpec) and gains:
        spec = FunctionSpec(spec.fn, dict(gains), spec.space, spec.gravity_comp, spec.clock, spec.probe)
    if not callable(spec.fn):
        raise ScenarioError(f"controller= must be a function (t, q, dq) or (t, q, dq, ref, gains), got "
                            f"{type(spec.fn).__name__}")
    if scenario.dt is None and not spec.probe:
        raise ScenarioError("a function passed as controller needs dt= (choosing the control period would call it "
                            "2n + 1 times per pose; or pass FunctionSpec(fn, probe=True))")
    code, _ = function_code(spec)
    others = [c for c in scenario.user_code if c.label != code.label]
    out = msgspec.structs.replace(scenario, controller=code.label, user_code=[*others, code],
                                  gravity_comp=spec.gravity_comp if scenario.gravity_comp is None
                                  else scenario.gravity_comp)
    return out, {code.label: spec}


def run_scenario(scenario: Scenario, max_log_bytes: int | None = None, *,
                 controller: Callable[..., Any] | FunctionSpec | None = None,
                 gains: dict[str, Any] | None = None) -> RunResult:
    """Build a Runner and run it to the end (`max_log_bytes`: see `Runner`). `controller`: a
    function passed from Python in place of `scenario.controller` (`with_function`), its
    source recorded in the result's scenario."""
    if controller is None:
        return Runner(scenario, max_log_bytes=max_log_bytes).run()
    scenario, functions = with_function(scenario, controller, gains)
    return Runner(scenario, max_log_bytes=max_log_bytes, functions=functions).run()


__all__ = ["MARGIN_EVERY_S", "RunResult", "Runner", "run_scenario", "with_function"]
