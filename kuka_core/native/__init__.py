"""The compiled control tick: the same controller + simulator + logging as the Python engine,
in C++ on Pinocchio's templates (`engine.cpp` and the headers beside it, laid out like the
Python: `sim.hpp`, `controllers/<name>.hpp`, `user.hpp`), for headless runs at full speed.

The Python engine (`sim.py`, `controllers/*.py`) is the reference and stays in use where the
native one cannot run: a controller it does not know (a user's own subclass), a joint type
other than revolute, or an install where the extension did not compile. `Runner` picks the
engine (``engine="auto"``) and records it in the session, so a re-run uses the same one and
reproduces its log bit for bit (across engines the logs agree to rounding, not bit for bit:
2e-16 … 4e-12 over whole runs of the built-in controllers, see tests/test_native.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..controllers import BUILTINS, Controller
from ..robot import Robot

API_VERSION = 8
"""The bindings this wrapper calls (engine.cpp's API_VERSION): an extension built from older
sources (a checkout updated without a rebuild) is reported as such and not used."""

try:
    from . import _engine  # type: ignore[attr-defined,unused-ignore]  # (found when tests import it by name)
except ImportError as exc:  # not compiled (see setup.py): the Python engine is used
    _engine = None
    IMPORT_ERROR: str | None = f"{type(exc).__name__}: {exc}"
else:
    IMPORT_ERROR = None
    if getattr(_engine, "API_VERSION", 1) != API_VERSION:
        IMPORT_ERROR = (f"the compiled engine {_engine.__file__} was built from other sources (API version "
                        f"{getattr(_engine, 'API_VERSION', 1)}, this kuka_core needs {API_VERSION}); rebuild it "
                        f"with `python setup.py build_ext --inplace` or reinstall kuka-lab")
        _engine = None

ENGINES = ("auto", "native", "python")


def available() -> bool:
    """Whether the compiled engine was built and imports."""
    return _engine is not None


LAWS: dict[str, dict[str, Any]] = dict(_engine.LAWS) if _engine is not None else {}
"""The compiled laws by name (`controllers/registry.hpp`): {"kind": int, "space": "joint" |
"task", "params": the parameter names the law reads, "stateful": whether it has a state};
empty where the engine is not built."""
BUILTIN_KINDS: tuple[str, ...] = tuple(LAWS) if _engine is not None else tuple(BUILTINS)
"""The names of the compiled laws (the built-ins' names where the engine is not built); every
other controller runs through the per-tick callback."""
STATUS_NAMES: dict[int, str] = {v: k for k, v in _engine.STATUS.items()} if _engine is not None else {}
"""Engine.run's status codes by value: "ok", "guard", "nonfinite_torque", "chatter"."""
GUARD_NAMES: dict[int, str] = {v: k for k, v in _engine.GUARDS.items()} if _engine is not None else {}
"""The guard's codes by value: "none", "nonfinite", "velocity", "acceleration"."""


def is_builtin(controller: Controller) -> bool:
    """Whether `controller` is exactly one of the compiled laws (not a subclass, not a
    user's law registered under a built-in's name, not a built-in with no compiled twin:
    those take the callback)."""
    cls = BUILTINS.get(controller.name)
    return cls is not None and type(controller) is cls and controller.name in BUILTIN_KINDS


def unsupported_reason(robot: Robot, controller: Controller) -> str | None:
    """Why the native engine cannot run this pair (None: it can; a controller that is not a
    compiled law runs natively through the per-tick Python callback)."""
    if _engine is None:
        return f"the native engine is not built ({IMPORT_ERROR})"
    if controller.state.size and not is_builtin(controller):  # the callback has no state hook
        return f"controller {controller.name!r} has a state, which only the compiled laws keep natively"
    for joint in robot.model.joints[1:]:
        if joint.shortname() not in ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned"):
            return f"joint type {joint.shortname()} is not supported natively"
    return None


def make_engine(robot: Robot) -> Any:
    """A native Engine holding a copy of `robot`'s dynamic model (joints, inertias, ee frame,
    gravity, limits). Raises RuntimeError if the extension is missing."""
    if _engine is None:
        raise RuntimeError(f"the native engine is not built ({IMPORT_ERROR})")
    m = robot.model
    joints = list(m.joints)[1:]
    n = len(joints)
    axes = np.zeros((n, 3))
    for i, j in enumerate(joints):
        if j.shortname() == "JointModelRevoluteUnaligned":
            axes[i] = np.asarray(j.extract().axis, dtype=float)
    placements = [m.jointPlacements[i + 1] for i in range(n)]
    inertias = [m.inertias[i + 1] for i in range(n)]
    frame = m.frames[robot.ee_id]
    return _engine.Engine(
        parents=[int(m.parents[i + 1]) for i in range(n)], joint_types=[j.shortname() for j in joints], axes=axes,
        rotations=[np.array(p.rotation) for p in placements],
        translations=np.array([p.translation for p in placements]),
        masses=np.array([Y.mass for Y in inertias]), levers=np.array([Y.lever for Y in inertias]),
        inertias=[np.array(Y.inertia) for Y in inertias], armature=np.array(m.armature, dtype=float),
        ee_parent=int(frame.parentJoint), ee_rotation=np.array(frame.placement.rotation),
        ee_translation=np.array(frame.placement.translation), gravity=np.array(m.gravity.linear),
        tau_max=robot.tau_max, q_lower=robot.q_lower, q_upper=robot.q_upper, damping=robot.damping)


def set_controller_model(engine: Any, robot: Robot) -> None:
    """Give the engine's controller `robot`'s link inertias and armature (same kinematics as
    the plant it was built from: a model mismatch experiment)."""
    m = robot.model
    inertias = [m.inertias[i + 1] for i in range(robot.nq)]
    engine.set_controller_model(masses=np.array([Y.mass for Y in inertias]), levers=np.array([Y.lever for Y in inertias]),
                                inertias=[np.array(Y.inertia) for Y in inertias],
                                armature=np.array(m.armature, dtype=float))


def configure_controller(engine: Any, controller: Controller) -> None:
    """Give the engine its controller: a compiled law's parameters, or a per-tick callback
    into Python for any other controller (a user's file, a registered subclass)."""
    if is_builtin(controller):
        kind, params = controller_params(controller)
        engine.set_controller(kind=kind, params=params)
        return
    callbacks = getattr(controller, "native_callbacks", None)
    if callbacks is not None:  # a user's file: its own checks and sentences
        fn, check = callbacks()
    else:  # a Python Controller class: its compute(), converted by the loop
        def fn(t: float, q: np.ndarray, dq: np.ndarray, p: Any, v: Any, a: Any) -> Any:
            # Writable copies, as the Python engine's compute() gets them (the loop's are read-only).
            return controller.compute(t, q.copy(), dq.copy())

        def check(t: float, out: Any) -> np.ndarray:
            return np.asarray(out, dtype=float).reshape(-1)
    # A course notebook function takes (n, 1) columns and reads no plan row (user_function.py).
    engine.set_user_controller(fn=fn, check=check, joint_space=controller.space == "joint",
                               columns=bool(getattr(controller, "native_columns", False)),
                               plan_rows=bool(getattr(controller, "native_plan_rows", True)))


def update_controller_params(engine: Any, controller: Controller) -> None:
    """A gains event: give a compiled law its new parameter values in place (the law's kind,
    its plan rows and any state it keeps stay); a callback law reads its gains from Python
    at each call, so nothing is sent."""
    if is_builtin(controller):
        engine.set_controller_params(params=controller_params(controller)[1])


def controller_params(controller: Controller) -> tuple[int, dict[str, Any]]:
    """(kind, parameters) of a compiled law, for Engine.set_controller.

    The names come from the law's header (`LAWS[name]["params"]`); each is the controller's
    attribute of that name (the per-joint or per-axis arrays its `_apply_gains` made, e.g.
    `P`, `theta0`) or else its gains field (`k_null`, `nullspace`, ...), so the Python and the
    C++ law share their parameter names and no table maps one to the other.
    """
    law = LAWS.get(controller.name)
    if law is None:
        raise ValueError(f"controller {controller.name!r} has no native implementation; compiled: "
                         f"{', '.join(BUILTIN_KINDS) or 'none (the native engine is not built)'}")
    params: dict[str, Any] = {}
    for key in law["params"]:
        source: Any = controller if hasattr(controller, key) else controller.gains
        if not hasattr(source, key):  # the header and the Python class disagree: a developer's slip
            raise ValueError(f"the compiled law {controller.name!r} reads the parameter {key!r}, which "
                             f"{type(controller).__name__} has neither as an attribute nor as a gain")
        value = getattr(source, key)
        params[key] = np.asarray(value, dtype=float) if isinstance(value, np.ndarray) else value
    return int(law["kind"]), params


__all__ = ["BUILTIN_KINDS", "ENGINES", "GUARD_NAMES", "IMPORT_ERROR", "LAWS", "STATUS_NAMES", "available", "configure_controller", "controller_params",
           "is_builtin", "make_engine", "set_controller_model", "unsupported_reason", "update_controller_params"]
