"""Gain metadata declared with the gains (`kuka_core.controllers.gain_meta`)."""

from __future__ import annotations

from typing import Annotated

import msgspec
import numpy as np
import pytest

from kuka_core.controllers import CONTROLLERS, make_controller
from kuka_core.controllers.base import Gain
from kuka_core.controllers.gain_meta import GainSpec, MissingGainSpec, check_value, gain, gain_specs, strict_gain_specs
from kuka_core.robot import available_robots, load_robot


@pytest.fixture(scope="module")
def robots():
    return {name: load_robot(name) for name in available_robots()}


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_every_builtin_gain_declares_its_metadata(name):
    gains_type = CONTROLLERS[name].gains_type
    specs = strict_gain_specs(gains_type)  # raises if one field has no gain(...)
    assert [s.name for s in specs] == list(gains_type.__struct_fields__)
    for s in specs:
        assert s.label and (s.unit or s.kind == "switch"), s  # words and a unit for every number
        assert s.range[0] < s.range[1]


@pytest.mark.parametrize("name", list(CONTROLLERS))
def test_every_robots_default_gains_lie_within_the_declared_ranges(name, robots):
    specs = {s.name: s for s in gain_specs(CONTROLLERS[name].gains_type)}
    for robot in robots.values():
        gains = msgspec.structs.asdict(make_controller(name, robot).gains)
        for key, value in gains.items():
            spec = specs[key]
            if spec.kind == "switch":
                assert isinstance(value, bool)
                continue
            values = np.atleast_1d(np.asarray(value, dtype=float))
            lo, hi = spec.range
            assert np.all(values >= lo) and np.all(values <= hi), \
                f"{name}.{key} on {robot.name}: {values} outside {spec.range}"
            assert values.size in (1, spec.size(robot.nq)), f"{name}.{key} on {robot.name} has {values.size} values"


def test_kinds_say_what_a_scale_slider_may_act_on():
    pd = {s.name: s for s in gain_specs(CONTROLLERS["pd"].gains_type)}
    rrc = {s.name: s for s in gain_specs(CONTROLLERS["rrc"].gains_type)}
    imp = {s.name: s for s in gain_specs(CONTROLLERS["impedance"].gains_type)}
    assert pd["P"].scalable and pd["D"].scalable and pd["D"].axes == "joint"
    assert rrc["P"].axes == "task" and rrc["P"].size(7) == 3 and rrc["D"].size(6) == 6
    assert not rrc["posture"].scalable and rrc["posture"].minimum is None
    assert not rrc["k_null"].scalable and rrc["k_null"].size(7) == 1
    assert imp["joint_damping"].kind == "switch" and not imp["joint_damping"].scalable
    # The two damping terms a student can confuse have distinct names.
    assert "−Dθ̇" in imp["D"].label and "joint friction" in imp["D"].help


def test_messages_name_the_gain_the_joint_and_the_bound():
    D = {s.name: s for s in gain_specs(CONTROLLERS["pd"].gains_type)}["D"]
    assert check_value(D, -5.0, 6) == "D of joint 7 must be ≥ 0, got -5"
    assert check_value(D, float("nan"), 0) == "D of joint 1 must be a finite number, got nan"
    assert check_value(D, 3.0, 2) is None
    K = {s.name: s for s in gain_specs(CONTROLLERS["impedance"].gains_type)}["K"]
    assert check_value(K, -1.0, 2) == "K of axis z must be ≥ 0, got -1"
    posture = {s.name: s for s in gain_specs(CONTROLLERS["rrc"].gains_type)}["posture"]
    assert check_value(posture, -1.5, 3) is None  # a posture may be negative


def test_a_user_struct_without_metadata_gets_guessed_specs_and_strict_refuses_it():
    class Mine(msgspec.Struct):
        P: Annotated[Gain, gain("stiffness", "N·m/rad", group="pd")] = 1.0
        on: bool = True
        k: float = 2.0
        v: list[float] = msgspec.field(default_factory=lambda: [1.0, 2.0])

    specs = {s.name: s for s in gain_specs(Mine)}
    assert specs["P"] == GainSpec("P", "stiffness", "N·m/rad", "vector", "joint", (0.0, 100.0), 0.0, "pd")
    assert specs["on"].kind == "switch" and specs["k"].kind == "scalar" and specs["v"].kind == "vector"
    with pytest.raises(MissingGainSpec, match="on, k, v"):
        strict_gain_specs(Mine)
