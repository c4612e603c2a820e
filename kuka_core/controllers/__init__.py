"""Controllers, one per file, all implementing `base.Controller`; `make_controller` by name."""

from __future__ import annotations

from typing import Any

from ..errors import KukaLabError
from ..robot import Robot
from .base import Controller, GainError
from .computed_torque import ComputedTorque
from .impedance import Impedance
from .osc import OperationalSpace
from .pd import PD
from .pid import PID
from .rrc import ResolvedRate

BUILTINS: dict[str, type[Controller]] = {c.name: c for c in (PD, ResolvedRate, Impedance, ComputedTorque, OperationalSpace,
                                                          PID)}
"""The built-in laws, compiled in the native engine too (`native/controllers/registry.hpp`):
the one list everything else reads (compare's rows, the CLI's choices, the tests)."""
CONTROLLERS: dict[str, type[Controller]] = dict(BUILTINS)
"""Every controller by name: the built-ins and those added with `register_controller`."""


def register_controller(cls: type[Controller], replace: bool = False) -> type[Controller]:
    """Add a Controller subclass under `cls.name` (usable as a decorator). It runs on the
    Python engine, or natively through the per-tick callback; a built-in's name needs
    `replace=True` and then runs the subclass, never the compiled built-in."""
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise TypeError(f"register_controller needs a Controller subclass, got {cls!r}")
    name = getattr(cls, "name", None)
    if not isinstance(name, str) or not name:
        raise ValueError(f"{cls.__name__} needs a class attribute name = \"...\"")
    if name in CONTROLLERS and not replace and CONTROLLERS[name] is not cls:
        raise ValueError(f"a controller named {name!r} is already registered; pass replace=True to replace it")
    CONTROLLERS[name] = cls
    return cls


class UnknownControllerError(KukaLabError, ValueError):
    """A controller name that is not registered."""


def make_controller(name: str, robot: Robot, gains: dict[str, Any] | Any | None = None,
                    plant: Robot | None = None) -> Controller:
    """Instantiate a controller by registry name: generic defaults, then the robot's own
    defaults (`Controller.robot_default_gains`), then `gains` (a dict of overrides or a full
    gains Struct).

    `robot` is the controller's model (what its M, g and J come from); `plant` (default:
    the same) is the simulated arm, whose inertia decides which default gains are stable.
    """
    if name not in CONTROLLERS:
        raise UnknownControllerError(f"unknown controller {name!r}; choose one of: {', '.join(CONTROLLERS)}")
    cls = CONTROLLERS[name]
    if gains is not None and not isinstance(gains, dict):
        return cls(robot, gains)
    plant = robot if plant is None else plant
    merged = cls.robot_default_gains(plant)
    if "posture" in cls.gains_type.__struct_fields__:
        merged["posture"] = robot.default_posture().tolist()
    merged.update(gains or {})
    return cls(robot, merged)


__all__ = [
    "BUILTINS",
    "CONTROLLERS",
    "PD",
    "PID",
    "ComputedTorque",
    "Controller",
    "GainError",
    "Impedance",
    "OperationalSpace",
    "ResolvedRate",
    "UnknownControllerError",
    "make_controller",
    "register_controller",
]
