"""The controller interface every kuka-lab controller implements.

A controller is the course's function τ = controller(t, q, q̇) plus what an experiment
needs around it: typed, validated gains (a msgspec Struct), a plan (reference motion built
from the current state toward the goals, so re-planning mid-motion never jumps), the
desired values to log, and its stability margin.

The stability margin of any controller (its finite differences in q and q̇) is in
`kuka_core.stability`.
"""

from __future__ import annotations

import contextlib
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Annotated, Any, ClassVar

import msgspec
import numpy as np

from ..errors import KukaLabError
from ..ik import COURSE_POSTURE, damped_pinv, solve_ik_nullspace
from ..robot import Robot
from ..trajectory import Schedule
from .defaults import default_gains

NonNegative = Annotated[float, msgspec.Meta(ge=0.0)]
Gain = NonNegative | list[NonNegative]
"""A gain: one non-negative number for every joint/axis, or one per joint/axis."""


class GainError(KukaLabError, ValueError):
    """Gains that are not valid for a controller (negative, NaN, unknown name, wrong length)."""


def validate_gains(gains_type: type[msgspec.Struct], values: dict[str, Any] | msgspec.Struct | None,
                   base: msgspec.Struct | None = None) -> msgspec.Struct:
    """Return `gains_type` from a dict (merged over `base`), or raise GainError naming the field."""
    if isinstance(values, msgspec.Struct):
        values = msgspec.structs.asdict(values)
    merged = msgspec.structs.asdict(base) if base is not None else {}
    merged.update(values or {})
    for name, value in merged.items():  # msgspec would call NaN "not >= 0": say what it is
        for v in (value if isinstance(value, (list, tuple)) else [value]):
            if isinstance(v, float) and not math.isfinite(v):
                raise GainError(f"invalid {gains_type.__name__}: {name} must be a finite number, got {v}")
    try:
        gains = msgspec.convert(merged, gains_type)
    except msgspec.ValidationError as exc:
        raise GainError(_gain_sentence(exc, merged, gains_type)) from None
    for name, value in msgspec.structs.asdict(gains).items():
        for v in np.atleast_1d(np.asarray(value, dtype=object)).ravel():
            if isinstance(v, float) and not math.isfinite(v):
                raise GainError(f"invalid {gains_type.__name__}: {name} must be finite, got {v}")
    return gains


def _gain_sentence(exc: msgspec.ValidationError, merged: dict[str, Any], gains_type: type[msgspec.Struct]) -> str:
    """msgspec's "Expected `float` >= 0.0 - at `$.P`" as "P must be a number ≥ 0, got -1";
    an unknown name lists the gains there are."""
    expected, _, where = str(exc).partition(" - at `")
    field = where.rstrip("`").removeprefix("$.").removeprefix("$")
    if expected.startswith("Object contains unknown field"):
        name = expected.split("`")[1] if "`" in expected else "?"
        return f"unknown gain {name!r} (the gains are {', '.join(gains_type.__struct_fields__)})"
    value = merged.get(field.split("[")[0]) if field else merged
    if "[" in field and isinstance(value, (list, tuple)):
        with contextlib.suppress(ValueError, IndexError):
            value = value[int(field.split("[")[1].rstrip("]"))]
    words = expected.removeprefix("Expected ").split(", got")[0].replace("`", "")
    for old, new in (("float", "a number"), ("int", "an integer"), ("array", "a list of numbers"),
                     ("bool", "true or false"), ("str", "text"), (" | ", " or "), (">= 0.0", "≥ 0"), (">=", "≥"),
                     ("<=", "≤")):
        words = words.replace(old, new)
    return f"{field or 'gains'} must be {words}, got {value!r}"


def per_joint(value: float | list[float], n: int, name: str) -> np.ndarray:
    """Broadcast a gain to n values; a list must have exactly n entries."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size == 1:
        return np.full(n, float(arr[0]))
    if arr.size != n:
        raise GainError(f"gain {name} needs 1 or {n} values, got {arr.size}")
    return arr


def posture_target(posture: list[float], robot: Robot) -> np.ndarray:
    """θ0 [rad] from a `posture` gain: one value per joint, or home where the course's
    7-value default meets an arm with another joint count; any other length is a GainError."""
    if len(posture) == robot.nq:
        return np.asarray(posture, dtype=float)
    if np.array_equal(posture, COURSE_POSTURE):
        return robot.default_posture()
    raise GainError(f"gain posture needs {robot.nq} values for {robot.name}, got {len(posture)}")


@dataclass
class GoalPlan:
    """Where the plan goes: the requested goals, what is reachable, joint solutions."""

    requested: np.ndarray  # (K, 3) [m]
    targets: np.ndarray  # (K, 3) reachable targets actually tracked (closest point if unreachable) [m]
    reachable: list[bool]
    distance_m: list[float]  # distance from requested goal to what is tracked
    q_goals: np.ndarray  # (K, n) null-space IK solutions [rad]
    times: np.ndarray  # (K+1,) waypoint times [s], times[0] = plan start

    def warnings(self) -> list[str]:
        return [f"goal {k + 1} {self.requested[k].round(4).tolist()} is out of reach; tracking the closest "
                f"point {self.targets[k].round(4).tolist()} ({self.distance_m[k] * 1e3:.1f} mm away)"
                for k in range(len(self.reachable)) if not self.reachable[k]]


_IK_CACHE: dict[bytes, tuple[np.ndarray, np.ndarray, list[bool], list[float]]] = {}
_IK_CACHE_SIZE = 64  # distinct (arm, start, goals, posture) plans kept per process


def _ik_key(robot: Robot, q_start: np.ndarray, goals: np.ndarray, posture: np.ndarray | None, ik_tol: float) -> bytes:
    """Everything the goals' IK solutions depend on, as bytes: the arm's kinematics (joint
    placements and types, the ee frame) and limits (the IK clamps to them and restarts from
    seeded random poses between them), the start, the goals, the posture and the tolerance.
    (Not the inertias, gravity or the rotor: IK is kinematics only.)"""
    m = robot.model
    frame = m.frames[robot.ee_id]
    parts = [np.asarray(q_start, dtype=float).tobytes(), goals.tobytes(),
             b"-" if posture is None else np.asarray(posture, dtype=float).tobytes(), repr(float(ik_tol)).encode(),
             robot.name.encode(), robot.q_lower.tobytes(), robot.q_upper.tobytes(),
             np.asarray(frame.placement.homogeneous).tobytes(), str(int(frame.parentJoint)).encode()]
    for i in range(1, m.njoints):
        parts += [m.joints[i].shortname().encode(), str(int(m.parents[i])).encode(),
                  np.asarray(m.jointPlacements[i].homogeneous).tobytes()]
    return b"|".join(parts)


def plan_goals(robot: Robot, q_start: np.ndarray, goals: np.ndarray, times: np.ndarray,
               posture: np.ndarray | None = None, ik_tol: float = 1e-4) -> GoalPlan:
    """Null-space IK for each goal (each from the previous solution, for continuity).

    `times` holds K+1 waypoint times: the start and the time each goal is reached. The
    solutions are kept per process by everything they depend on (`_ik_key`): a sweep's runs
    that differ in gains, dt or switches only (the same arm, start and goals) solve the same
    IK once per worker instead of once per run (a few ms each); IK is deterministic (its
    restarts are seeded), so a kept solution is the one a new solve would give, bit for bit.
    """
    goals = np.atleast_2d(np.asarray(goals, dtype=float))
    q_prev = np.asarray(q_start, dtype=float)
    key = _ik_key(robot, q_prev, goals, posture, ik_tol)
    kept = _IK_CACHE.get(key)
    if kept is None:
        q_goals, targets, ok, dist = [], [], [], []
        for goal in goals:
            res = solve_ik_nullspace(robot, goal, posture=posture, q_init=q_prev, tol=ik_tol)
            q_goals.append(res.q)
            targets.append(goal if res.success else res.closest)
            ok.append(res.success)
            dist.append(0.0 if res.success else res.error)
            q_prev = res.q
        kept = (np.array(targets), np.array(q_goals), ok, dist)
        if len(_IK_CACHE) >= _IK_CACHE_SIZE:
            _IK_CACHE.pop(next(iter(_IK_CACHE)))  # the oldest
        _IK_CACHE[key] = kept
    targets_a, q_goals_a, ok_l, dist_l = kept
    return GoalPlan(goals, targets_a.copy(), list(ok_l), list(dist_l), q_goals_a.copy(), np.asarray(times, dtype=float))


@dataclass
class Desired:
    """The reference at one instant (for logging and plots)."""

    q: np.ndarray
    dq: np.ndarray
    x: np.ndarray
    dx: np.ndarray


class Controller(ABC):
    """Base class: subclasses set the class variables and implement `compute` (and, for a
    law with state, `state_size` and `next_state`).

    Class variables:
        name: CLI/registry name.
        space: "joint" (tracks a joint-space min-jerk between IK solutions) or "task".
        gains_type: msgspec Struct of the gains, with defaults.
        sim_gravity_comp: whether the course's simulator adds g(q) for this controller.
        goal_tolerance_m / final_tolerance_m: what the law promises with its default gains on
            iiwa14's default task: ‖x − goal‖ at each goal's due time and after the hold [m]
            (tests/test_controllers.py checks every law against its own figures).
        compare_rows: the gains overrides of each row `kuka-lab compare` runs it with ({}:
            its defaults; a second entry adds a variant row, e.g. impedance without damping).

    State (a law with memory, e.g. an integral): `state` holds `state_size()` floats, zero
    at construction (a Reset builds a new controller), kept across gain changes and
    re-plans. `compute` reads it and stays a pure function of (t, q, q̇, state); once per
    tick, after τ was applied and the step accepted, the engine sets
    `state = next_state(t, q, q̇, dt)` (both engines: the compiled one writes its state back
    after each block). The log records `state` at each tick (columns state0…).
    """

    name: ClassVar[str]
    space: ClassVar[str]
    gains_type: ClassVar[type[msgspec.Struct]]
    sim_gravity_comp: ClassVar[bool] = True
    description: ClassVar[str] = ""
    goal_tolerance_m: ClassVar[float] = 1e-3
    final_tolerance_m: ClassVar[float] = 2e-4
    compare_rows: ClassVar[tuple[dict[str, Any], ...]] = ({},)

    def __init__(self, robot: Robot, gains: dict[str, Any] | msgspec.Struct | None = None) -> None:
        self.robot = robot.clone()  # own pinocchio Data: the controller is used from the sim thread
        self.n = robot.nq
        self._kin_key: bytes | None = None
        self._kin_val: tuple[np.ndarray, np.ndarray] = (np.zeros(3), np.zeros((3, self.n)))
        self.gains = validate_gains(self.gains_type, gains, self.gains_type())
        self._apply_gains()
        self.plan_info: GoalPlan | None = None
        self.schedule: Schedule | None = None
        self.posture = robot.default_posture()
        self.state = np.zeros(self.state_size())

    @classmethod
    def robot_default_gains(cls, robot: Robot) -> dict[str, Any]:
        """This law's default gains for the arm `robot` (the plant: its inertia decides what
        is stable), over the gains Struct's generic defaults. The built-ins of the course
        read the tables in `defaults.py`; a new law overrides this beside its formula."""
        return default_gains(robot.name, cls.name, robot)

    def state_size(self) -> int:
        """How many floats the law's state has (0: a pure law of (t, q, q̇))."""
        return 0

    def next_state(self, t: float, q: np.ndarray, dq: np.ndarray, dt: float) -> np.ndarray:
        """The state after the tick [t, t + dt) from (t, q [rad], q̇ [rad/s]) at its start;
        must not mutate anything (the stability readout differentiates it)."""
        return self.state

    def reset_state(self) -> None:
        """The state back to zero (what a new controller starts with)."""
        self.state = np.zeros(self.state_size())

    def kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x(q), J(q)) of the ee, cached for the last q: one tick asks several times
        (torque, logging, the margin's finite differences in q̇)."""
        key = q.tobytes()
        if key != self._kin_key:
            self._kin_key = key
            self._kin_val = self.robot.position_and_jacobian(q)
        return self._kin_val

    def set_gains(self, changes: dict[str, Any]) -> None:
        """Change some gains (validated first: on error nothing changes)."""
        new = validate_gains(self.gains_type, changes, self.gains)
        old = self.gains
        self.gains = new
        try:
            self._apply_gains()
        except GainError:
            self.gains = old
            self._apply_gains()
            raise

    def _apply_gains(self) -> None:
        """Turn `self.gains` into the arrays `compute` uses (override to precompute)."""

    def plan(self, t0: float, q0: np.ndarray, goals: np.ndarray, segment_times: float | list[float],
             dq0: np.ndarray | None = None) -> GoalPlan:
        """Build the reference from the state (q0, q̇0) at t0 through `goals` (min-jerk
        segments; the first starts at the current velocity when q̇0 ≠ 0)."""
        goals = np.atleast_2d(np.asarray(goals, dtype=float))
        seg = np.broadcast_to(np.asarray(segment_times, dtype=float), (goals.shape[0],))
        times = t0 + np.concatenate([[0.0], np.cumsum(seg)])
        posture = posture_target(self.gains.posture, self.robot) if hasattr(self.gains, "posture") else self.posture
        self.plan_info = plan_goals(self.robot, q0, goals, times, posture)
        x0, J0 = self.robot.position_and_jacobian(np.asarray(q0, dtype=float))
        v0 = None if dq0 is None else np.asarray(dq0, dtype=float)
        if self.space == "joint":
            self.schedule = Schedule(np.vstack([q0[None, :], self.plan_info.q_goals]), times, v0)
        else:
            self.schedule = Schedule(np.vstack([x0[None, :], self.plan_info.targets]), times,
                                     None if v0 is None else J0 @ v0)
        self._replan(t0, np.asarray(q0, dtype=float))
        return self.plan_info

    def hold(self, t0: float, q0: np.ndarray) -> None:
        """Hold the current pose (no goals): a one-point schedule."""
        q0 = np.asarray(q0, dtype=float)
        x0 = self.robot.ee_position(q0)
        self.plan_info = None
        self.schedule = Schedule((q0 if self.space == "joint" else x0)[None, :], np.array([t0]))
        self._replan(t0, q0)

    def _replan(self, t0: float, q0: np.ndarray) -> None:
        """Hook after a new schedule (reset integrators etc.)."""

    @abstractmethod
    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """Joint torque τ [N·m] at time t for state (q [rad], q̇ [rad/s]); must not mutate state."""

    def __call__(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        return self.compute(t, q, dq)

    def probe_instance(self) -> Controller:
        """The instance that finite differences call (the margin, the automatic period).
        Built-in laws are pure functions of (t, q, q̇, state): themselves (the state is read,
        never written, by `compute` and `next_state`). A user's file returns a second module
        instance so its own globals see exactly one call per tick."""
        return self

    def desired(self, t: float, q: np.ndarray) -> Desired:
        """Reference at t. Joint-space controllers: x_des = FK(q_des), ẋ_des = J(q_des)q̇_des.
        Task-space controllers: q_des = q (there is no joint reference), q̇_des = J⁺ẋ_des."""
        assert self.schedule is not None, "plan() or hold() first"
        p, v, _ = self.schedule.sample(t)
        if self.space == "joint":
            # Cached on q_des: a hold (most of a long run) repeats the same q_des every tick.
            x, J = self.kinematics(p)
            return Desired(p, v, x, J @ v)
        _, J = self.kinematics(q)
        return Desired(q, damped_pinv(J, 0.02) @ v, p, v)
