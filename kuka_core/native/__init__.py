"""The compiled control tick: the same controller + simulator + logging as the Python engine,
in C++ on Pinocchio's templates (`engine.cpp`), for headless runs at full speed.

The Python engine (`sim.py`, `controllers/*.py`) is the reference and stays in use where the
native one cannot run: a controller it does not know (a user's own subclass), a joint type
other than revolute, or an install where the extension did not compile. `Runner` picks the
engine (``engine="auto"``) and records it in the session, so a re-run uses the same one and
reproduces its log bit for bit (across engines the logs agree to rounding, not bit for bit:
2e-16 … 4e-12 over whole runs of the five controllers, see tests/test_native.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..controllers import BUILTINS, Controller
from ..robot import Robot

try:
    from . import _engine  # type: ignore[attr-defined]
except ImportError as exc:  # not compiled (see setup.py): the Python engine is used
    _engine = None
    IMPORT_ERROR: str | None = f"{type(exc).__name__}: {exc}"
else:
    IMPORT_ERROR = None

ENGINES = ("auto", "native", "python")


def available() -> bool:
    """Whether the compiled engine was built and imports."""
    return _engine is not None


BUILTIN_KINDS = ("pd", "rrc", "impedance", "computed_torque", "osc")
"""The laws compiled in engine.cpp; every other controller runs through the per-tick callback."""


def is_builtin(controller: Controller) -> bool:
    """Whether `controller` is exactly one of the compiled laws (not a subclass, not a
    user's law registered under a built-in's name: those take the callback)."""
    cls = BUILTINS.get(controller.name)
    return cls is not None and type(controller) is cls


def unsupported_reason(robot: Robot, controller: Controller) -> str | None:
    """Why the native engine cannot run this pair (None: it can; a controller that is not a
    compiled law runs natively through the per-tick Python callback)."""
    if _engine is None:
        return f"the native engine is not built ({IMPORT_ERROR})"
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
        [int(m.parents[i + 1]) for i in range(n)], [j.shortname() for j in joints], axes,
        [np.array(p.rotation) for p in placements], np.array([p.translation for p in placements]),
        np.array([Y.mass for Y in inertias]), np.array([Y.lever for Y in inertias]),
        [np.array(Y.inertia) for Y in inertias], np.array(m.armature, dtype=float),
        int(frame.parentJoint), np.array(frame.placement.rotation), np.array(frame.placement.translation),
        np.array(m.gravity.linear), robot.tau_max, robot.q_lower, robot.q_upper, robot.damping)


def set_controller_model(engine: Any, robot: Robot) -> None:
    """Give the engine's controller `robot`'s link inertias and armature (same kinematics as
    the plant it was built from: a model mismatch experiment)."""
    m = robot.model
    inertias = [m.inertias[i + 1] for i in range(robot.nq)]
    engine.set_controller_model(np.array([Y.mass for Y in inertias]), np.array([Y.lever for Y in inertias]),
                                [np.array(Y.inertia) for Y in inertias], np.array(m.armature, dtype=float))


def configure_controller(engine: Any, controller: Controller) -> None:
    """Give the engine its controller: a compiled law's parameters, or a per-tick callback
    into Python for any other controller (a user's file, a registered subclass)."""
    if is_builtin(controller):
        engine.set_controller(*controller_params(controller))
        return
    callbacks = getattr(controller, "native_callbacks", None)
    if callbacks is not None:  # a user's file: its own checks and sentences
        fn, check = callbacks()
    else:  # a Python Controller class: its compute(), converted by the loop
        def fn(t: float, q: np.ndarray, dq: np.ndarray, p: Any, v: Any, a: Any) -> Any:
            return controller.compute(t, q, dq)

        def check(t: float, out: Any) -> np.ndarray:
            return np.asarray(out, dtype=float).reshape(-1)
    engine.set_user_controller(fn, check, controller.space == "joint")


def controller_params(controller: Controller) -> tuple[int, dict[str, Any]]:
    """(kind, parameters) of a built-in controller, from the arrays its `_apply_gains` made."""
    assert _engine is not None
    name = controller.name
    c: Any = controller
    g: Any = controller.gains
    if name == "pd":
        params = {"P": c.P, "D": c.D}
    elif name == "computed_torque":
        params = {"Kp": c.Kp, "Kd": c.Kd}
    elif name == "rrc":
        params = {"P": c.P, "D": c.D, "k_null": g.k_null, "nullspace": g.nullspace, "theta0": c.theta0,
                  "damping": g.damping}
    elif name == "impedance":
        params = {"K": c.K, "d": c.d, "D": c.D, "joint_damping": g.joint_damping}
    elif name == "osc":
        params = {"Kp": c.Kp, "Kd": c.Kd, "k_null": g.k_null, "d_null": g.d_null, "nullspace": g.nullspace,
                  "theta0": c.theta0, "reg": g.reg, "max_posture_error": g.max_posture_error}
    else:
        raise ValueError(f"controller {name!r} has no native implementation")
    return int(_engine.KINDS[name]), {k: (np.asarray(v, dtype=float) if isinstance(v, np.ndarray) else v)
                                      for k, v in params.items()}


__all__ = ["BUILTIN_KINDS", "ENGINES", "IMPORT_ERROR", "available", "configure_controller", "controller_params",
           "is_builtin", "make_engine", "set_controller_model", "unsupported_reason"]
