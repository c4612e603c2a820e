"""A user's own controller: a Python file with the course's signature.

    # my_pd.py — the course's exact signature works as it is:
    def controller(t, q, dq): ...                 # -> n joint torques [N·m]
    # or, with the task's reference and live-tunable gains:
    GAINS = {"P": 100.0, "D": 2.0}                # defaults; sliders, --gains
    SPACE = "joint"                               # or "task": which plan is tracked and logged
    GRAVITY_COMP = True                           # the simulator adds g(q) (course Q2/Q3)
    def controller(t, q, dq, ref, gains): ...

The 3-argument form receives q and q̇ as (n, 1) columns, as the course's notebook gives them,
and may return (n,) or (n, 1); the 5-argument form receives (n,) vectors. Everything handed
to user code is read-only (writing raises). `ref` is the reference at t from the same plans
the built-ins use — `ref.q, ref.dq, ref.ddq` of the joint plan (min-jerk between the goals'
null-space IK solutions), `ref.x, ref.dx, ref.ddx` of the task plan (min-jerk in Cartesian
space) — plus `ref.t`, `ref.dt` and `ref.model` (FK, J, M, g of the controller's model).

The function is called **exactly once per control tick with the real state**, and nothing
else calls it: by default user code is never probed (no stability margin, the control
period the one given or 1 ms). Only when asked (`Scenario.probe_margin`, `run
--probe-margin`) do the margin's finite differences (and the automatic period) call a
second instance of the module — imported again on first use, its globals copied from the
real one before each probe, its prints discarded. Those are extra calls of the user's code:
what they do to files or other modules is not undone, and a stateful law's margin is an
estimate from its state at the probe.

The user's code cannot end the run's process by accident of Python: a SystemExit (sys.exit)
or a KeyboardInterrupt it raises itself is a failure of that code, with its file and line,
like any exception (`interrupt.user_raised`: a real Ctrl-C stays an interrupt). `os._exit`,
`os.fork` and a crash inside C code take the process itself: nothing in it can catch them.
While the file is imported, its folder is first on `sys.path`, so it can import a module
beside it.

Code is only ever executed from a `UserCode` the user made from a file they named
(`UserCode.from_file`, the CLI's `--controller FILE.py`) or a session they allowed
(`--allow-code`); the source and its SHA-256 travel in the session, so a re-run needs no file.
"""

from __future__ import annotations

import ast
import contextlib
import copy
import hashlib
import inspect
import math
import os
import sys
import traceback
import types
from collections.abc import Callable
from pathlib import Path
from typing import Any, ClassVar

import msgspec
import numpy as np

from . import live_functions
from .controllers.base import Controller, Gain, GainError, per_joint
from .errors import KukaLabError
from .interrupt import STOP, user_raised
from .robot import Robot
from .trajectory import Schedule


class UserCodeError(KukaLabError, ValueError):
    """A user's controller file that cannot be used, or that failed while running; the
    message is one sentence naming the file, the line and what was expected."""


class UserCode(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A user's controller as a session records it: file name, function, source, hash."""

    filename: str  # the file's name as the user gave it (for messages; never re-read)
    function: str = "controller"
    source: str = ""
    sha256: str = ""

    @classmethod
    def from_file(cls, spec: str, base: Path | None = None) -> UserCode:
        """Read `path.py` or `path.py:function` (the user named it: this is consent to run it).
        `base`: the folder a relative path is read from (a study file's own; default: the
        working directory); the path is recorded as given, so a study's run ids do not depend
        on where it is run from."""
        path_text, _, function = spec.partition(".py:")
        path = Path(path_text + ".py" if function else spec)
        function = function or "controller"
        if not function.isidentifier():
            raise UserCodeError(f"{spec}: {function!r} is not a Python function name")
        if path.suffix != ".py":
            raise UserCodeError(f"{spec}: a controller file must be a .py file")
        read = path if base is None or path.is_absolute() else base / path
        try:
            source = read.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise UserCodeError(f"controller file not found: {read}") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise UserCodeError(f"cannot read controller file {read}: {getattr(exc, 'strerror', None) or exc}") from None
        return cls(filename=str(path), function=function, source=source, sha256=sha256(source))

    @property
    def label(self) -> str:
        """The name shown in tables and the dashboard: `my_pd.py`, or `my_pd.py:law`."""
        name = Path(self.filename).name
        return name if self.function == "controller" else f"{name}:{self.function}"

    def check_hash(self) -> None:
        if self.sha256 != sha256(self.source):
            raise UserCodeError(f"the embedded source of {self.label} does not match its sha256 (edited by hand?)")


def sha256(source: str) -> str:
    return hashlib.sha256(source.encode("utf-8")).hexdigest()


CallGuard = Callable[[Callable[..., Any]], Callable[..., Any]]
_call_guard: CallGuard | None = None


def set_call_guard(guard: CallGuard | None) -> None:
    """Wrap every later call into user code (its import, each controller call) with
    `guard(fn) -> fn'`: the dashboard's time limit (app/user_code.py). None: direct calls."""
    global _call_guard
    _call_guard = guard


def _guarded(fn: Callable[..., Any]) -> Callable[..., Any]:
    return fn if _call_guard is None else _call_guard(fn)


# -- loading -----------------------------------------------------------------------------------

def _where(filename: str, tb: types.TracebackType | None) -> str:
    """`file.py:LINE` of the innermost frame in the user's file (else just the file)."""
    line = None
    for frame, lineno in traceback.walk_tb(tb):
        if frame.f_code.co_filename == filename:
            line = lineno
    return f"{Path(filename).name}:{line}" if line is not None else Path(filename).name


def _what_failed(exc: BaseException) -> tuple[str, str]:
    """(name, text) of a BaseException from user code for a sentence: `sys.exit(k)` said as
    what it is, a self-raised KeyboardInterrupt as not a Ctrl-C, a CallTimeout's own text."""
    if isinstance(exc, SystemExit):
        return "SystemExit", (f"sys.exit({'' if exc.code is None else repr(exc.code)}) was called; user code cannot "
                              f"end the run (raise an exception or return torques)")
    if isinstance(exc, KeyboardInterrupt):
        return "KeyboardInterrupt", "raised by the code itself (not a Ctrl-C)"
    return type(exc).__name__, str(exc)


@contextlib.contextmanager
def _folder_on_path(filename: str) -> Any:
    """The file's folder first on sys.path while it imports (a helper module beside it)."""
    folder = os.path.dirname(os.path.abspath(filename))
    added = os.path.isdir(folder) and folder not in sys.path
    if added:
        sys.path.insert(0, folder)
    try:
        yield
    finally:
        if added:
            with contextlib.suppress(ValueError):
                sys.path.remove(folder)


def _exec_module(code: UserCode, compiled: types.CodeType, name: str) -> dict[str, Any]:
    namespace: dict[str, Any] = {"__name__": name, "__file__": code.filename, "__builtins__": __builtins__}
    try:
        with _folder_on_path(code.filename):
            _guarded(exec)(compiled, namespace)
    except Exception as exc:  # noqa: BLE001 — the user's module may raise anything: one sentence, no traceback
        raise UserCodeError(f"{_where(code.filename, exc.__traceback__)} {type(exc).__name__} while importing "
                            f"{code.label}: {exc}") from None
    except BaseException as exc:  # sys.exit() at import; a KeyboardInterrupt the file raises itself
        if not user_raised(exc):
            raise  # a real Ctrl-C
        name, text = _what_failed(exc)
        raise UserCodeError(f"{_where(code.filename, exc.__traceback__)} {name} while importing {code.label}: "
                            f"{text}") from None
    return namespace


class LoadedFile:
    """A user's file compiled and imported: the real module namespace and the probe copy."""

    def __init__(self, code: UserCode) -> None:
        self.code = code
        try:
            # dont_inherit: the user's file must not get this module's `from __future__ import annotations`.
            self.compiled = compile(code.source, code.filename, "exec", dont_inherit=True)
        except SyntaxError as exc:
            raise UserCodeError(f"{Path(code.filename).name}:{exc.lineno} syntax error: {exc.msg}") from None
        self._stem = Path(code.filename).stem
        self.real = _exec_module(code, self.compiled, f"kuka_user_{self._stem}")
        self._probe_ns: dict[str, Any] | None = None  # imported on first use only (a probe is asked for)
        fn = self.real.get(code.function)
        if not callable(fn):
            module = self.real.get("__name__")
            defined = sorted(k for k, v in self.real.items() if not k.startswith("_") and (
                inspect.isfunction(v) or (isinstance(v, type) and issubclass(v, Controller)
                                          and v.__module__ == module)))
            name = Path(code.filename).name
            raise UserCodeError(f"{name}: no function {code.function!r}"
                                + (f" (it defines: {', '.join(defined)}; pick one with {name}:NAME)" if defined else ""))
        # The richer path: FILE.py:ClassName naming a subclass of kuka_core.Controller.
        self.controller_class: type[Controller] | None = (
            fn if isinstance(fn, type) and issubclass(fn, Controller) else None)
        if self.controller_class is not None:
            self.n_args, self.gains, self.gravity_comp = 0, {}, fn.sim_gravity_comp
            self.space: str = fn.space
            self._probe_names = []
            return
        self.n_args = _arity(fn, code)
        self.gains = _declared_gains(self.real.get("GAINS", {}), code)
        space = self.real.get("SPACE", "joint")
        if space not in ("joint", "task"):
            raise UserCodeError(f"{code.label}: SPACE must be \"joint\" or \"task\", got {space!r}")
        self.space = space
        gravity = self.real.get("GRAVITY_COMP", True)
        if not isinstance(gravity, bool):
            raise UserCodeError(f"{code.label}: GRAVITY_COMP must be True or False, got {gravity!r}")
        self.gravity_comp = gravity
        self._probe_names = [k for k in self.real if not k.startswith("__")]

    @property
    def probe(self) -> dict[str, Any]:
        """The probe instance of the module: the file imported a second time (its prints
        discarded), on the first probe only — an unprobed run imports the file once."""
        if self._probe_ns is None:
            with discarded_prints():
                self._probe_ns = _exec_module(self.code, self.compiled, f"kuka_user_{self._stem}_probe")
        return self._probe_ns

    def function(self, which: str = "real") -> Callable[..., Any]:
        return (self.real if which == "real" else self.probe)[self.code.function]

    def sync_probe(self) -> None:
        """Copy the real module's state into the probe instance (before each probe)."""
        for k in self._probe_names:
            v = self.real.get(k)
            if isinstance(v, (types.FunctionType, types.ModuleType, type)) or callable(v):
                continue  # the probe has its own functions, bound to its own globals
            try:
                self.probe[k] = copy.deepcopy(v)
            except Exception:  # noqa: BLE001 — an object that cannot be copied: share it (documented estimate)
                self.probe[k] = v


@contextlib.contextmanager
def discarded_prints() -> Any:
    """sys.stdout and sys.stderr to /dev/null for the block (the probes' extra calls)."""
    with open(os.devnull, "w") as devnull, contextlib.redirect_stdout(devnull), contextlib.redirect_stderr(devnull):
        yield


def _arity(fn: Callable[..., Any], code: UserCode) -> int:
    try:
        params = list(inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        raise UserCodeError(f"{code.label}: {code.function} is not a Python function") from None
    positional = [p for p in params if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)]
    if len(positional) not in (3, 5):
        line = getattr(getattr(fn, "__code__", None), "co_firstlineno", "?")
        raise UserCodeError(f"{Path(code.filename).name}:{line} {code.function} takes {len(positional)} arguments; "
                            f"expected (t, q, dq) or (t, q, dq, ref, gains)")
    return len(positional)


def _declared_gains(gains: Any, code: UserCode) -> dict[str, Any]:
    if not isinstance(gains, dict) or not all(isinstance(k, str) and k.isidentifier() for k in gains):
        raise UserCodeError(f"{code.label}: GAINS must be a dict of names to numbers, e.g. {{\"P\": 100.0}}")
    for k, v in gains.items():
        values = v if isinstance(v, (list, tuple)) else [v]
        if not values or not all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                                 and x >= 0 for x in values):
            raise UserCodeError(f"{code.label}: GAINS[{k!r}] must be a number ≥ 0 or a list of them, got {v!r}")
    return {k: (list(map(float, v)) if isinstance(v, (list, tuple)) else float(v)) for k, v in gains.items()}


# -- what user code sees -------------------------------------------------------------------------

def _frozen(a: np.ndarray) -> np.ndarray:
    """A read-only copy (user code may keep it; it must never alias the simulator's state)."""
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _seal(a: np.ndarray) -> np.ndarray:
    """Make a fresh array read-only in place (arrays the compiled loop just created for this
    call: no copy needed, nothing else holds them)."""
    a.setflags(write=False)
    return a


class ModelView:
    """The controller's robot model, read-only: FK, J, M, g, h as the switches make them."""

    __slots__ = ("_robot",)
    _robot: Robot

    def __init__(self, robot: Robot) -> None:
        object.__setattr__(self, "_robot", robot)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError("the robot model given to a controller is read-only")

    @property
    def nq(self) -> int:
        return self._robot.nq

    def fk(self, q: np.ndarray) -> np.ndarray:
        """End-effector position x(q) [m]."""
        return _frozen(self._robot.ee_position(np.asarray(q, dtype=float).reshape(-1)))

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """3×n position Jacobian J(q) [m/rad] (world-aligned)."""
        return _frozen(self._robot.position_jacobian(np.asarray(q, dtype=float).reshape(-1)))

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """M(q) [kg·m²] (with the rotor inertia when the controller's model has it)."""
        return _frozen(self._robot.mass_matrix(np.asarray(q, dtype=float).reshape(-1)))

    def gravity(self, q: np.ndarray) -> np.ndarray:
        """g(q) [N·m], the torque that holds the arm still."""
        return _frozen(self._robot.gravity(np.asarray(q, dtype=float).reshape(-1)))

    def nonlinear_effects(self, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """h(q, q̇) = C(q, q̇)q̇ + g(q) [N·m]."""
        return _frozen(self._robot.nonlinear_effects(np.asarray(q, dtype=float).reshape(-1),
                                                     np.asarray(dq, dtype=float).reshape(-1)))


class Reference(msgspec.Struct, frozen=True):
    """The task's reference at t (read-only): joint plan q, dq, ddq [rad, rad/s, rad/s²],
    task plan x, dx, ddx [m, m/s, m/s²], t [s], dt [s] and the controller's `model`.

    One is made per tick (a frozen msgspec Struct: ~0.2 µs, a fifth of a slotted class with a
    guarding __setattr__). It holds the tracked plan's sample; the other plan is sampled on
    first use, cached by the owner for this t."""

    _owner: UserController
    t: float
    _tracked: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _plan(self, which: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        owner = self._owner
        if which == owner.space and self._tracked is not None:
            return self._tracked
        return owner.frozen_sample(which, self.t)

    @property
    def dt(self) -> float:
        return self._owner.dt

    @property
    def model(self) -> ModelView:
        return self._owner.model_view

    @property
    def q(self) -> np.ndarray:
        return self._plan("joint")[0]

    @property
    def dq(self) -> np.ndarray:
        return self._plan("joint")[1]

    @property
    def ddq(self) -> np.ndarray:
        return self._plan("joint")[2]

    @property
    def x(self) -> np.ndarray:
        return self._plan("task")[0]

    @property
    def dx(self) -> np.ndarray:
        return self._plan("task")[1]

    @property
    def ddx(self) -> np.ndarray:
        return self._plan("task")[2]


# -- the controller -------------------------------------------------------------------------------

def make_user_controller(robot: Robot, code: UserCode, gains: dict[str, Any] | None = None) -> Controller:
    """The controller a user's file defines: its function wrapped as a `UserController`, or
    an instance of the `Controller` subclass it names (FILE.py:ClassName)."""
    live = live_functions.lookup(code.sha256)  # a function passed from Python runs as itself (user_function.py)
    if live is not None:
        return live(robot, code, gains)
    loaded = LoadedFile(code)
    if loaded.controller_class is not None:
        try:
            return loaded.controller_class(robot, gains)
        except Exception as exc:
            if isinstance(exc, (GainError, UserCodeError)):
                raise
            raise UserCodeError(f"{_where(code.filename, exc.__traceback__)} {type(exc).__name__} while creating "
                                f"{code.label}: {exc}") from None
    return UserController(robot, code, gains, loaded)


class UserController(Controller):
    """A user's file as a kuka-lab Controller (runs on either engine; natively through a
    per-tick callback). Failures raise UserCodeError with file:line; `error` keeps the last."""

    name: ClassVar[str] = "user"
    space: ClassVar[str] = "joint"
    sim_gravity_comp: ClassVar[bool] = True
    description: ClassVar[str] = "your own controller"

    def __init__(self, robot: Robot, code: UserCode, gains: dict[str, Any] | None = None,
                 loaded: LoadedFile | None = None, probing: bool = False) -> None:
        self.code = code
        self.file = loaded if loaded is not None else LoadedFile(code)
        self._probing = probing
        # Per instance: the class variables the base class reads, from the file.
        self.name = code.label  # type: ignore[misc]
        self.space = self.file.space  # type: ignore[misc]
        self.sim_gravity_comp = self.file.gravity_comp  # type: ignore[misc]
        self.description = f"your controller {code.label}"  # type: ignore[misc]
        self.gains_type = _gains_type(code.label, self.file.gains)  # type: ignore[misc]
        self.dt = 0.0
        self.error: UserCodeError | None = None
        self.interrupted = False  # the compiled loop stopped at a Ctrl-C (native_callbacks)
        self._shape = (robot.nq,)
        self._probe: UserController | None = None
        self._tracked_t: float | None = None
        self._tracked: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._sampled_key: tuple[str, float] | None = None  # frozen_sample's cache
        self._sampled: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._fn = self.file.function("probe" if probing else "real")
        self._result_line: int | None = None  # (`_line`, found on the first bad result)
        self._invoke = _guarded(self._fn)
        super().__init__(robot, gains)
        self.model_view = ModelView(self.robot)
        self.joint_schedule: Schedule | None = None
        self.task_schedule: Schedule | None = None

    def _apply_gains(self) -> None:
        g = msgspec.structs.asdict(self.gains)
        view = {k: (_frozen(np.asarray(v, dtype=float)) if isinstance(v, list) else float(v)) for k, v in g.items()}
        self.gains_view = types.MappingProxyType(view)

    def plan(self, t0, q0, goals, segment_times, dq0=None):  # type: ignore[no-untyped-def]
        """Both plans: the joint one (min-jerk between IK solutions) and the task one."""
        info = super().plan(t0, q0, goals, segment_times, dq0)
        self._tracked = self._sampled = None  # a new schedule: the kept samples are stale
        q0 = np.asarray(q0, dtype=float)
        x0, J0 = self.robot.position_and_jacobian(q0)
        v0 = None if dq0 is None else np.asarray(dq0, dtype=float)
        times = info.times
        self.joint_schedule = Schedule(np.vstack([q0[None, :], info.q_goals]), times, v0)
        self.task_schedule = Schedule(np.vstack([x0[None, :], info.targets]), times, None if v0 is None else J0 @ v0)
        return info

    def hold(self, t0: float, q0: np.ndarray) -> None:
        super().hold(t0, q0)
        self._tracked = self._sampled = None  # a new schedule: the kept samples are stale
        q0 = np.asarray(q0, dtype=float)
        self.joint_schedule = Schedule(q0[None, :], np.array([t0]))
        self.task_schedule = Schedule(self.robot.ee_position(q0)[None, :], np.array([t0]))

    def sample_plan(self, which: str, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # The tracked plan is `schedule` itself (tabulated by headless runs: cheaper).
        schedule = self.schedule if which == self.space else (
            self.joint_schedule if which == "joint" else self.task_schedule)
        if schedule is None:
            raise UserCodeError(f"{self.code.label}: no plan yet (plan() or hold() first)")
        return schedule.sample(t)

    def frozen_sample(self, which: str, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`sample_plan(which, t)` as read-only copies, kept for the calls at the same t."""
        key = (which, t)
        if self._sampled_key != key or self._sampled is None:
            p, v, a = self.sample_plan(which, t)
            self._sampled = (_frozen(p), _frozen(v), _frozen(a))
            self._sampled_key = key
        return self._sampled

    def compute(self, t: float, q: np.ndarray, dq: np.ndarray) -> np.ndarray:
        """τ [N·m] from the user's function; raises UserCodeError (file:line) on any failure."""
        return self._call(t, _frozen(q), _frozen(dq), self._tracked_at(t))

    def _tracked_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The tracked plan's sample at t as read-only copies, kept for the calls at the same t
        (the margin's finite differences call the law 28 times at one t)."""
        if self.schedule is None:
            return None
        if self._tracked_t != t or self._tracked is None:
            p, v, a = self.schedule.sample(t)
            self._tracked = (_frozen(p), _frozen(v), _frozen(a))
            self._tracked_t = t
        return self._tracked

    def _call(self, t: float, q: np.ndarray, dq: np.ndarray, tracked: tuple[Any, Any, Any] | None) -> np.ndarray:
        """The user's call with q, q̇ already read-only and not aliasing any state, checked."""
        return self._checked(t, self._raw_call(t, q, dq, tracked))

    def _raw_call(self, t: float, q: np.ndarray, dq: np.ndarray, tracked: tuple[Any, Any, Any] | None) -> Any:
        """What the user's function returns (unchecked); its exception as one UserCodeError."""
        try:
            if self.file.n_args == 3:  # the course's notebook: (n, 1) columns
                n = self.n
                return self._invoke(t, q.reshape(n, 1), dq.reshape(n, 1))
            return self._invoke(t, q, dq, Reference(self, t, tracked), self.gains_view)
        except Exception as exc:  # noqa: BLE001 — the user's controller may raise anything: one sentence
            raise self._fail(f"{_where(self.code.filename, exc.__traceback__)} {type(exc).__name__} in "
                             f"{self.code.function}(t = {t:.4f} s): {exc}{self._hint(exc)}") from None
        except BaseException as exc:  # sys.exit(); a KeyboardInterrupt the code raises itself
            if not user_raised(exc):
                raise  # a real Ctrl-C: the run is interrupted, not failed
            name, text = _what_failed(exc)
            raise self._fail(f"{_where(self.code.filename, exc.__traceback__)} {name} in "
                             f"{self.code.function}(t = {t:.4f} s): {text}") from None

    def _hint(self, exc: Exception) -> str:
        """What a KeyError on `gains` most likely means: a gain the file's GAINS does not declare."""
        if isinstance(exc, KeyError) and exc.args and isinstance(exc.args[0], str) and self.file.n_args == 5 \
                and exc.args[0] not in self.gains_view:
            declared = (f"the file's GAINS has only {', '.join(self.gains_view)}" if self.gains_view
                        else "the file declares no GAINS")
            return f" ({declared}; declare it, e.g. GAINS = {{{exc.args[0]!r}: 1.0}})"
        return ""

    def _checked(self, t: float, out: Any) -> np.ndarray:
        """`out` as n finite torques [N·m]: a list, an (n,) or an (n, 1) array; else a UserCodeError."""
        n = self.n
        if (type(out) is np.ndarray and out.dtype == np.float64 and out.shape == self._shape
                and np.isfinite(out).all()):  # the common case (element-wise: out·out overflows above 1.3e154)
            return out
        if out is None or isinstance(out, (str, bytes, dict, set)):  # (np.asarray would make NaN, or fail vaguely)
            what = "None (no return statement, or a bare return?)" if out is None else f"a {type(out).__name__} ({out!r:.40})"
            raise self._fail(f"{self._line()} {self.code.function} returned {what}; return {n} torques (a list or "
                             f"an array of shape ({n},) or ({n}, 1))")
        kind = getattr(out, "dtype", None)
        kind = kind.kind if isinstance(kind, np.dtype) else None
        if kind is None and isinstance(out, (list, tuple)):
            kind = "c" if any(isinstance(v, complex) for v in out) else None
        if kind in ("c", "O", "U", "S", "V", "M", "m"):  # float() would drop an imaginary part, or guess
            what = {"c": "complex", "O": "object"}.get(kind, "non-numeric")
            raise self._fail(f"{self._line()} {self.code.function} returned {what} values "
                             f"({type(out).__name__}{f' of dtype {out.dtype}' if hasattr(out, 'dtype') else ''}), "
                             f"expected {n} real torques (floats)")
        try:
            tau = np.asarray(out, dtype=float)
        except (TypeError, ValueError):
            raise self._fail(f"{self._line()} {self.code.function} returned {type(out).__name__}, expected {n} "
                             f"torques (a list or an array of shape ({n},) or ({n}, 1))") from None
        if tau.shape not in ((n,), (n, 1)):
            raise self._fail(f"{self._line()} {self.code.function} returned shape {tau.shape}, expected {n} torques "
                             f"(shape ({n},) or ({n}, 1))")
        tau = tau.reshape(n)
        if not np.all(np.isfinite(tau)):
            bad = int(np.flatnonzero(~np.isfinite(tau))[0])
            raise self._fail(f"{self._line()} {self.code.function} returned a non-finite torque "
                             f"({tau[bad]} on joint {bad + 1}) at t = {t:.4f} s")
        return tau

    def _line(self) -> str:
        """`file.py:LINE` for what the function returned: its one `return` statement's line,
        else (several returns, or none found) the `def` line."""
        if self._result_line is None:
            self._result_line = _return_line(self._fn, self.code.source) or 0
        line = self._result_line
        return f"{Path(self.code.filename).name}:{line}" if line else Path(self.code.filename).name

    def _fail(self, message: str) -> UserCodeError:
        self.error = UserCodeError(message)
        return self.error

    def native_callbacks(self) -> tuple[Callable[..., Any], Callable[[float, Any], np.ndarray]]:
        """(fn, check) for the compiled loop, neither of which raises (NaN + `error` instead):
        fn(t, q, dq, p, v, a) returns what the user's function returns; the loop takes n finite
        float64 values as they are and hands anything else to check(t, out) (`_checked`)."""
        nan = np.full(self.n, np.nan)
        failed = object()  # what `call` returns when `error` already holds the sentence
        raw_call = self._raw_call
        checked = self._checked

        stop = STOP
        self.interrupted = False

        def call(t: float, q: np.ndarray, dq: np.ndarray, p: Any, v: Any, a: Any) -> Any:
            if stop.requested:  # Ctrl-C: this tick is not run (NaN stops the loop; `interrupted` says why)
                self.interrupted = True
                return failed
            try:  # q, dq, p, v, a: fresh read-only arrays the compiled loop made for this call
                return raw_call(t, q, dq, (p, v, a))
            except UserCodeError:
                return failed
            except BaseException:  # noqa: BLE001 — a real Ctrl-C (raw_call re-raises only those): not into C++
                self.interrupted = True
                return failed

        def check(t: float, out: Any) -> np.ndarray:
            if out is failed:
                return nan
            try:
                return checked(t, out)
            except UserCodeError:
                return nan
            except BaseException:  # noqa: BLE001 — as above
                self.interrupted = True
                return nan

        return call, check

    def probe_instance(self) -> UserController:
        """A controller on the probe module, its globals copied from the real one now."""
        self.file.sync_probe()
        other = self._probe
        if (other is None or other.gains is not self.gains  # made once; again when the gains or the model change
                or not np.array_equal(other.robot.model.armature, self.robot.model.armature)):
            other = UserController(self.robot, self.code, msgspec.structs.asdict(self.gains), self.file, probing=True)
            other.gains = self.gains  # (the same immutable Struct: the identity test above holds)
            self._probe = other
        other.schedule, other.plan_info = self.schedule, self.plan_info
        other._tracked = other._sampled = None
        other.joint_schedule, other.task_schedule = self.joint_schedule, self.task_schedule
        other.dt = self.dt
        return other


def _return_line(fn: Callable[..., Any], source: str) -> int | None:
    """The line of `fn`'s only `return` in `source` (nested functions' returns not counted);
    else its `def` line. None if the function is not found in the source."""
    first = getattr(getattr(fn, "__code__", None), "co_firstlineno", None)
    if first is None:
        return None
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return first
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and first in (
                node.lineno, *(d.lineno for d in node.decorator_list)):
            returns: list[ast.Return] = []
            todo: list[ast.AST] = list(node.body)
            while todo:
                child = todo.pop()
                if isinstance(child, ast.Return):
                    returns.append(child)
                if not isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda, ast.ClassDef)):
                    todo.extend(ast.iter_child_nodes(child))
            return returns[0].lineno if len(returns) == 1 else node.lineno
    return first


def _gains_type(label: str, gains: dict[str, Any]) -> type[msgspec.Struct]:
    """A msgspec Struct of the file's GAINS (defaults as declared; each a number ≥ 0 or a list)."""
    def default(v: Any) -> Any:
        return msgspec.field(default_factory=lambda: list(v)) if isinstance(v, list) else v

    fields = [(k, Gain, default(v)) for k, v in gains.items()]
    return msgspec.defstruct(f"Gains[{label}]", fields, forbid_unknown_fields=True)


def check_per_joint(gains: dict[str, Any], n: int, label: str) -> None:
    """A per-joint gain list must have n values (a GainError naming it otherwise)."""
    for k, v in gains.items():
        if isinstance(v, list):
            try:
                per_joint(v, n, k)
            except GainError as exc:
                raise GainError(f"{label}: {exc}") from None


__all__ = [
    "LoadedFile",
    "ModelView",
    "Reference",
    "UserCode",
    "UserCodeError",
    "UserController",
    "discarded_prints",
    "make_user_controller",
    "set_call_guard",
    "sha256",
]
