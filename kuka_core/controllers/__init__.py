"""Controllers, one per file, all implementing `base.Controller`; `make_controller` by name."""

from __future__ import annotations

from typing import Any

from ..robot import Robot
from .base import Controller, GainError, damping_matrix, stability_margin
from .computed_torque import ComputedTorque
from .defaults import default_gains
from .impedance import Impedance
from .osc import OperationalSpace
from .pd import PD
from .rrc import ResolvedRate

CONTROLLERS: dict[str, type[Controller]] = {c.name: c for c in (PD, ResolvedRate, Impedance, ComputedTorque, OperationalSpace)}


class UnknownControllerError(ValueError):
    """A controller name that is not registered."""


def make_controller(name: str, robot: Robot, gains: dict[str, Any] | Any | None = None,
                    plant: Robot | None = None) -> Controller:
    """Instantiate a controller by registry name: generic defaults, then the robot's own
    defaults (`defaults.py`), then `gains` (a dict of overrides or a full gains Struct).

    `robot` is the controller's model (what its M, g and J come from); `plant` (default:
    the same) is the simulated arm, whose inertia decides which default gains are stable.
    """
    if name not in CONTROLLERS:
        raise UnknownControllerError(f"unknown controller {name!r}; choose one of: {', '.join(CONTROLLERS)}")
    cls = CONTROLLERS[name]
    if gains is not None and not isinstance(gains, dict):
        return cls(robot, gains)
    plant = robot if plant is None else plant
    merged = default_gains(plant.name, name, plant)
    if "posture" in cls.gains_type.__struct_fields__:
        merged["posture"] = robot.default_posture().tolist()
    merged.update(gains or {})
    return cls(robot, merged)


__all__ = ["CONTROLLERS", "Controller", "GainError", "UnknownControllerError", "make_controller",
           "damping_matrix", "stability_margin", "PD", "ResolvedRate", "Impedance", "ComputedTorque", "OperationalSpace"]
