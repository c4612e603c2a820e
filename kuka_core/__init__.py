"""kuka-lab's headless library: the iiwa14 model, IK, min-jerk plans, controllers, the
simulator (Python reference and compiled engine), scenarios, sessions and reports.

    from kuka_core import Scenario, run_scenario
    result = run_scenario(Scenario(robot="iiwa14-course", controller="pd", dt=1e-3,
                                   gains={"P": 100, "D": 2}))
    print(result.to_json()["metrics"])

The names below are the public API (viser's pattern: everything a user needs from one
import); the submodules hold the rest. Importing kuka_core never imports viser or plotly.
"""

from __future__ import annotations

from .controllers import (
    BUILTINS,
    CONTROLLERS,
    Controller,
    GainError,
    UnknownControllerError,
    make_controller,
    register_controller,
)
from .engines import Engine, NativeEngine, PythonEngine, TickResult
from .errors import KukaLabError
from .events import (
    AnyEvent,
    ControllerEvent,
    DtEvent,
    Event,
    ForceEvent,
    GainsEvent,
    GoalsEvent,
    SwitchesEvent,
)
from .ik import IKResult, solve_ik, solve_ik_nullspace
from .log import Log
from .robot import ROBOTS, Robot, RobotLoadError, RotorInertiaError, available_robots, load_robot
from .runner import Runner, RunResult, run_scenario
from .scenario import Scenario, ScenarioError, make_event
from .session import SessionError, load_session, read_session, save_session
from .sim import Diverged, SimOptions, Simulator
from .stability import choose_control_period, stability_margin
from .sweep import sweep
from .trajectory import Schedule, min_jerk_profile, point_to_point
from .user_controller import UserCode, UserCodeError, UserController
from .user_function import FunctionSpec

try:  # the installed distribution's version (pyproject.toml is the one place it is written)
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _version

    __version__ = _version("kuka-lab")
except PackageNotFoundError:  # a bare checkout on sys.path
    __version__ = "unknown"

__all__ = [
    "BUILTINS",
    "CONTROLLERS",
    "ROBOTS",
    "AnyEvent",
    "Controller",
    "ControllerEvent",
    "Diverged",
    "DtEvent",
    "Engine",
    "Event",
    "ForceEvent",
    "FunctionSpec",
    "GainError",
    "GainsEvent",
    "GoalsEvent",
    "IKResult",
    "KukaLabError",
    "Log",
    "NativeEngine",
    "PythonEngine",
    "Robot",
    "RobotLoadError",
    "RotorInertiaError",
    "RunResult",
    "Runner",
    "Scenario",
    "ScenarioError",
    "Schedule",
    "SessionError",
    "SimOptions",
    "Simulator",
    "SwitchesEvent",
    "TickResult",
    "UnknownControllerError",
    "UserCode",
    "UserCodeError",
    "UserController",
    "__version__",
    "available_robots",
    "choose_control_period",
    "load_robot",
    "load_session",
    "make_controller",
    "make_event",
    "min_jerk_profile",
    "point_to_point",
    "read_session",
    "register_controller",
    "run_scenario",
    "save_session",
    "solve_ik",
    "solve_ik_nullspace",
    "stability_margin",
    "sweep",
]
