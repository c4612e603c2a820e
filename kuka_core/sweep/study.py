"""A study: the scenario fields fixed for every run, the axes varied, and how they are combined.

    Study(fixed={"robot": "iiwa14-course", "controller": "pd", "dt": 0.001},
          axes=[make_axis("P", "50:200:4"), make_axis("D", [0.5, 1, 2])])

is 4 × 3 = 12 runs. A grid is the full product of its axes (the first axis outermost); with
`samples=N` it is N random draws instead (each axis: uniform in its range, log-uniform for a
log axis, or one of its listed values; numpy's default generator seeded with `seed`). An axis
naming a gain applies to the controllers that have that gain (`P` varies pd and rrc, not
impedance, whose runs then do not repeat for each P). Every run is a `Scenario` (`jobs`), named
by `ids.run_id`: the sweep adds no physics of its own.
"""

from __future__ import annotations

import functools
import hashlib
import itertools
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from ..controllers import CONTROLLERS
from ..controllers.base import GainError, per_joint, validate_gains
from ..robot import ROBOTS
from ..scenario import Scenario
from ..user_controller import UserCode, UserCodeError
from .errors import SweepError
from .grid import Axis
from .ids import run_id
from .robots import robot

CONFIRM_ABOVE = 100_000  # a study with more runs needs an explicit yes (--yes)
_FIXED_FIELDS = set(Scenario.__struct_fields__) - {"events", "user_code"}


class Study(msgspec.Struct, frozen=True, forbid_unknown_fields=True, kw_only=True):
    """What a sweep runs. `fixed`: Scenario fields for every run (`gains` a dict of fixed gains;
    `controller` may be a file `my_pd.py[:fn]`); `axes`: what varies; `samples`/`seed`: random
    sampling instead of the full grid; `files`: the user files named, read once (by spec)."""

    fixed: dict[str, Any] = {}
    axes: list[Axis] = []
    samples: int | None = None
    seed: int = 0
    files: dict[str, UserCode] = {}

    def study_id(self) -> str:
        """A hash of the study as canonical JSON: the same study ⇒ the same id, however it was
        written (flags or a study file; `1:3:3` or `[1, 2, 3]`). A results folder belongs to one
        study id."""
        same = self
        if self.samples is None:  # a grid is its points: the range they came from does not matter
            same = msgspec.structs.replace(self, axes=[msgspec.structs.replace(a, low=None, high=None)
                                                       for a in self.axes])
        return hashlib.sha256(msgspec.json.encode(same, order="sorted")).hexdigest()[:16]

    def drawn(self, axis: Axis) -> bool:
        """Whether every run draws its own value of `axis` from a range (random samples): no
        two runs share one, so a map does not slice by it (report.html, the dashboard)."""
        return self.samples is not None and axis.low is not None

    @property
    def gain_axes(self) -> list[Axis]:
        return [a for a in self.axes if a.is_gain]

    @property
    def field_axes(self) -> list[Axis]:
        return [a for a in self.axes if not a.is_gain]

    def controllers(self) -> list[str]:
        """The controllers of the study (as given: names or file specs)."""
        axis = next((a for a in self.axes if a.name == "controller"), None)
        return list(axis.values) if axis is not None else [self.fixed.get("controller", "pd")]

    def robots(self) -> list[str]:
        axis = next((a for a in self.axes if a.name == "robot"), None)
        return list(axis.values) if axis is not None else [self.fixed.get("robot", "iiwa14")]

    def count(self) -> int:
        """How many runs the study has (without making them): for a grid, per controller the
        product of the field axes and of the gain axes that controller has; else `samples`."""
        if self.samples is not None:
            return self.samples
        return sum(self._count_for(c) for c in self.controllers())

    def _count_for(self, controller: str) -> int:
        """A grid's runs of one controller: the field axes (but the controller's) times the gain
        axes that controller has."""
        names = gain_names(controller, self)
        return (math.prod(len(a.values) for a in self.field_axes if a.name != "controller")
                * math.prod(len(a.values) for a in self.gain_axes if a.gain in names))

    def describe_count(self) -> str:
        """"4 P × 3 D = 12 runs" (or "200 samples"), for messages. Where a gain axis does not
        apply to every controller the product is not the count: "3 D × 2 controller → 4 runs
        (pd 3, rrc 1: …)"."""
        if self.samples is not None:
            return f"{self.samples:,} sample{'' if self.samples == 1 else 's'}"
        parts = [f"{len(a.values):,} {a.name}" for a in self.axes]
        n = self.count()
        runs = f"{n:,} run{'' if n == 1 else 's'}"
        if not parts:
            return runs
        if math.prod(len(a.values) for a in self.axes) == n:
            return " × ".join(parts) + " = " + runs
        per = ", ".join(f"{c} {self._count_for(c):,}" for c in self.controllers())
        return f"{' × '.join(parts)} → {runs} ({per}: a gain is varied only for the controllers that have it)"

    def describe_recorded(self, recorded: int) -> str:
        """The study's count with how many of its runs a folder holds, for titles: "4 P × 3 D =
        12 runs" when all are there, else "7 recorded of 4 P × 3 D = 12 runs"."""
        described = self.describe_count()
        return described if recorded == self.count() else f"{recorded:,} recorded of {described}"


@dataclass(frozen=True)
class Job:
    """One run of a study: its place in the study's order, id, scenario and varied values."""

    index: int
    run_id: str
    scenario: Scenario
    varied: dict[str, Any]


def gain_names(controller: str, study: Study) -> tuple[str, ...]:
    """The gain names of a controller (a registry name or a study's user file)."""
    if controller in CONTROLLERS:
        return tuple(CONTROLLERS[controller].gains_type.__struct_fields__)
    code = study.files.get(controller)
    if code is None:
        raise SweepError(f"unknown controller {controller!r}; choose one of: {', '.join(CONTROLLERS)} or a file "
                         f"path/to/controller.py")
    return _file_gains(code)


@functools.cache
def _file_gains(code: UserCode) -> tuple[str, ...]:
    """The gains a user's file declares (its GAINS), by loading it once (the user named it)."""
    from ..user_controller import make_user_controller

    try:
        ctrl = make_user_controller(robot("iiwa14-course"), code)
    except UserCodeError as exc:
        raise SweepError(str(exc)) from None
    return tuple(ctrl.gains_type.__struct_fields__)


def check_study(study: Study) -> None:
    """Refuse a study that cannot run, before anything runs: unknown gain names, per-joint axes
    beyond a robot's joints, values a scenario or a controller would refuse (each value is
    checked once, on its own, not each run). SweepError with one sentence."""
    if study.samples is not None and study.samples < 1:
        raise SweepError(f"--samples must be at least 1, got {study.samples}")
    names = [a.name for a in study.axes]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        raise SweepError(f"{dup} is varied twice; give each name one --grid")
    for axis in study.axes:
        if study.samples is None and not axis.values:
            raise SweepError(f"{axis.name} is a range ({axis.low:g} to {axis.high:g}) without a count: give "
                             f"{axis.name}={axis.low:g}:{axis.high:g}:n for a grid, or --samples N to draw from it")
        if axis.name in study.fixed:
            raise SweepError(f"{axis.name} is both fixed and varied; drop one of the two")
    robots = study.robots()
    for r in robots:
        if r not in ROBOTS:
            raise SweepError(f"unknown robot {r!r}; choose one of: {', '.join(ROBOTS)}")
    controllers = study.controllers()
    per_controller = {c: gain_names(c, study) for c in controllers}
    fixed_gains = dict(study.fixed.get("gains", {}))
    for axis in study.gain_axes:
        having = [c for c, g in per_controller.items() if axis.gain in g]
        if not having:
            lists = "; ".join(f"{c} has {', '.join(g) or 'none'}" for c, g in per_controller.items())
            raise SweepError(f"unknown gain {axis.gain!r} ({lists})")
        if axis.joint is not None:
            for r in robots:
                nq = _nq(r)
                if axis.joint >= nq:
                    raise SweepError(f"{axis.name}: {r} has {nq} joints, so a joint index is 0 … {nq - 1}")
        for c in having:
            if c not in CONTROLLERS:  # a user's file: its gains are checked when it is loaded, per run
                continue
            gains_type = CONTROLLERS[c].gains_type
            for v in axis.values or [axis.low, axis.high]:
                try:
                    validate_gains(gains_type, {**fixed_gains, axis.gain: v}, gains_type())
                except GainError as exc:
                    raise SweepError(f"{axis.name}={v}: {c} gains: {exc}") from None
    from ..session import check_scenario

    first = {a.name: a.values[0] if a.values else a.draw(np.random.default_rng(0)) for a in study.field_axes}
    for axis in study.field_axes:
        for v in axis.values:
            try:
                check_scenario(_base_scenario(study, {**first, axis.name: v}))
            except (ValueError, TypeError) as exc:
                raise SweepError(f"{axis.name}={_show(v)}: {exc}") from None
    # What only a built Runner can judge (per-joint gain lengths on this arm, rotor data, a
    # user's file loading): one Runner per controller and robot, before any run.
    for c, r in itertools.product(controllers, robots):
        probe(_base_scenario(study, {**first, "controller": c, "robot": r}))


def _show(v: Any) -> str:
    return "on" if v is True else "off" if v is False else str(v)


def _nq(name: str) -> int:
    return robot(name).nq


def _base_scenario(study: Study, field_values: dict[str, Any]) -> Scenario:
    """The scenario of the fixed fields and `field_values` (a combination of the field axes),
    with the study's fixed gains only."""
    fixed = {k: v for k, v in study.fixed.items() if k in _FIXED_FIELDS}
    fixed.update(_field_changes(study, field_values))
    try:
        return msgspec.convert(fixed, Scenario).typed()
    except (msgspec.ValidationError, ValueError) as exc:
        raise SweepError(f"study: {exc}") from None


def _field_changes(study: Study, field_values: dict[str, Any]) -> dict[str, Any]:
    """Scenario fields from a combination of field axes; a user's file as its label + code."""
    out = dict(field_values)
    controller = out.get("controller", study.fixed.get("controller", "pd"))
    code = study.files.get(controller)
    if code is not None:
        out["controller"] = code.label
        out["user_code"] = [code]
    return out


class _Builder:
    """Makes the scenarios of a study. The full gains a per-joint axis starts from (`D[6]` on
    the controller's default D for that robot and plant) come from one Runner per distinct
    (controller, robot, model) — which also checks, before any run, what only a robot can
    judge (gain lengths, rotor data, a user's file loading)."""

    def __init__(self, study: Study) -> None:
        self.study = study
        self._full_gains: dict[bytes, dict[str, Any]] = {}

    def job(self, index: int, field_values: dict[str, Any], gain_values: list[tuple[Axis, Any]]) -> Job:
        study = self.study
        base = _base_scenario(study, field_values)
        gains = dict(base.gains)
        gains.update({a.gain: v for a, v in gain_values if a.joint is None})
        joints = [(a, v) for a, v in gain_values if a.joint is not None]
        if joints:
            full = self.full_gains(base)
            for axis, v in joints:
                current = gains.get(axis.gain, full[axis.gain])
                vector = per_joint(current, _nq(base.robot), axis.gain).tolist()
                vector[axis.joint] = v
                gains[axis.gain] = vector
        scenario = msgspec.structs.replace(base, gains=gains)
        varied = {**field_values, **{a.name: v for a, v in gain_values}}
        return Job(index=index, run_id=run_id(scenario), scenario=scenario, varied=varied)

    def full_gains(self, base: Scenario) -> dict[str, Any]:
        """The controller's complete initial gains in `base` (what its Runner starts with)."""
        # (what the defaults depend on: the controller, the arm, its model, the fixed gains)
        key = msgspec.json.encode([base.controller, base.robot, base.rotor_inertia, base.armature,
                                   base.controller_model, base.user_code, base.gains], order="sorted")
        if key not in self._full_gains:
            self._full_gains[key] = probe(base)
        return self._full_gains[key]


def probe(scenario: Scenario) -> dict[str, Any]:
    """Build (not run) the Runner of `scenario`, as every run will: SweepError if it refuses;
    else the controller's complete initial gains. (dt = 1 ms when the scenario picks its own:
    the defaults do not depend on it, and choosing a period costs many margin evaluations.)"""
    from ..runner import Runner

    try:
        runner = Runner(msgspec.structs.replace(scenario, dt=scenario.dt or 1e-3), log_capacity=1)
    except (ValueError, GainError) as exc:
        raise SweepError(f"{scenario.controller} on {scenario.robot}: {exc}") from None
    return dict(msgspec.to_builtins(runner.initial_gains))


def jobs(study: Study) -> Iterator[Job]:
    """The study's runs in order, each made when it is needed (a grid of 10⁷ runs is never held
    in memory). A grid: field axes outermost, then the gain axes the run's controller has."""
    builder = _Builder(study)
    if study.samples is not None:
        yield from _samples(study, builder)
        return
    field_axes, gain_axes = study.field_axes, study.gain_axes
    index = 0
    for combo in itertools.product(*(a.values for a in field_axes)):
        field_values = {a.name: v for a, v in zip(field_axes, combo, strict=True)}
        names = gain_names(field_values.get("controller", study.fixed.get("controller", "pd")), study)
        applicable = [a for a in gain_axes if a.gain in names]
        for gains in itertools.product(*(a.values for a in applicable)):
            yield builder.job(index, field_values, list(zip(applicable, gains, strict=True)))
            index += 1


def _samples(study: Study, builder: _Builder) -> Iterator[Job]:
    """`samples` random draws (every axis drawn each time, so one axis's values do not depend
    on which controller was drawn); a draw equal to an earlier one is the same run, made once."""
    rng = np.random.default_rng(study.seed)
    seen: set[str] = set()
    for k in range(study.samples or 0):
        draw = [(a, a.draw(rng)) for a in study.axes]
        field_values = {a.name: v for a, v in draw if not a.is_gain}
        names = gain_names(field_values.get("controller", study.fixed.get("controller", "pd")), study)
        job = builder.job(k, field_values, [(a, v) for a, v in draw if a.is_gain and a.gain in names])
        if job.run_id not in seen:
            seen.add(job.run_id)
            yield job


__all__ = ["CONFIRM_ABOVE", "Job", "Study", "check_study", "gain_names", "jobs", "probe"]
