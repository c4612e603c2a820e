"""A controller passed from Python as a function (a notebook cell's), not read from a file.

    def robot_controller(t, q, dq): ...            # the course's signature, (n, 1) columns
    def law(t, q, dq, ref, gains): ...              # or the richer one, with gains=
    run_scenario(Scenario(robot="iiwa14-course", dt=1e-3), controller=law, gains={"P": 100.0})

The function is the user's live object: it runs with its own module's globals (the
notebook's), which kuka-lab never copies back, resets or writes. It goes through the same
checks as a controller file (`user_controller.py`: the arity, the GAINS-like defaults, the
returned torques, one sentence naming the line), and is called **exactly once per control
tick** — and never otherwise: a function has no second module instance to probe, so the
stability margin (2n + 1 extra calls) is *not computed* for it unless the caller asks with
`probe=True`, which probes a copy of the function whose globals are deep copies of the ones
it reads (the notebook's values are then copied, never written).

`clock="accumulated"` gives the function the course's time, t accumulated `t += dt` from 0
(the course's `while t < T` loop), instead of the engine's t = k·dt: the two differ by
rounding only (≈ 1.7e-13 s after 10 s at 1 ms), but a course notebook records t, and its
arrays must equal the course's.

The scenario records the function as embedded code (`UserCode`): `function_source` makes a
module from the function's source and the globals it reads (numbers, numpy arrays, modules by
name, other functions of the same module), so a session re-runs it from the file path; a
global that cannot be written as source is named in `FunctionSource.unrecordable` (such a
session is for replay only).
"""

from __future__ import annotations

import base64
import builtins
import copy
import dis
import inspect
import math
import textwrap
import traceback
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import msgspec
import numpy as np

from . import live_functions
from .robot import Robot
from .user_controller import (
    LoadedFile,
    Reference,
    UserCode,
    UserCodeError,
    UserController,
    _arity,
    _declared_gains,
    sha256,
)

NOT_PROBED = ("the stability margin of a function passed from Python is not computed (it would call the "
              "function 2n + 1 more times per update); pass probe=True to probe a copy of it")

Clock = Literal["steps", "accumulated"]


@dataclass(frozen=True)
class FunctionSpec:
    """A function as a controller: the callable and what a file would declare beside it.

    `gains`: the defaults of a 5-argument function's gains (a file's GAINS); `space`: which
    plan `ref` tracks (a file's SPACE); `gravity_comp`: the simulator adds g(q) (a file's
    GRAVITY_COMP); `clock`: the t it is given; `probe`: compute the margin on a copy."""

    fn: Callable[..., Any]
    gains: dict[str, Any] = field(default_factory=dict)
    space: str = "joint"
    gravity_comp: bool = True
    clock: Clock = "steps"
    probe: bool = False


# -- what the function reads -----------------------------------------------------------------------

def global_names(fn: Callable[..., Any]) -> list[str]:
    """The global names `fn`'s code loads (its nested functions', lambdas' and
    comprehensions' too), in first-use order; builtins that are not shadowed are left out."""
    code = getattr(fn, "__code__", None)
    if code is None:
        return []
    seen: dict[str, None] = {}
    todo = [code]
    while todo:
        c = todo.pop(0)
        for ins in dis.get_instructions(c):
            if ins.opname in ("LOAD_GLOBAL", "LOAD_NAME", "STORE_GLOBAL", "DELETE_GLOBAL") and isinstance(ins.argval, str):
                seen.setdefault(ins.argval, None)
        todo.extend(k for k in c.co_consts if isinstance(k, types.CodeType))
    g = getattr(fn, "__globals__", {})
    return [n for n in seen if n in g or not hasattr(builtins, n)]


def _array_source(a: np.ndarray) -> str | None:
    """An exact literal for a numeric array: its bytes in base64 (bit for bit), or None."""
    if a.dtype.kind not in "biufc" or a.dtype.hasobject:
        return None
    if not a.any() and not (a.dtype.kind in "fc" and np.signbit(a.view(float) if a.dtype.kind == "c" else a).any()):
        return f"_np.zeros({a.shape!r}, dtype={a.dtype.str!r})"  # (a course notebook's empty save_* arrays)
    data = base64.b64encode(np.ascontiguousarray(a).tobytes()).decode("ascii")
    return (f"_np.frombuffer(_b64decode({data!r}), dtype={a.dtype.str!r}).reshape({a.shape!r}).copy()")


def _value_source(v: Any) -> str | None:
    """Python source that rebuilds `v` exactly, or None when it cannot be written as source."""
    if v is None or isinstance(v, (bool, str, bytes)):
        return repr(v)
    if isinstance(v, int):
        return repr(int(v))
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else f"float({repr(v)!r})"  # repr round-trips a float exactly
    if isinstance(v, complex):
        return f"complex({_value_source(v.real)}, {_value_source(v.imag)})"
    if isinstance(v, np.generic) and v.dtype.kind in "biufc":
        return f"_np.{v.dtype.name}({_value_source(v.item())})"
    if isinstance(v, np.ndarray):
        return _array_source(v)
    if isinstance(v, (list, tuple)):
        items = [_value_source(x) for x in v]
        if any(s is None for s in items):
            return None
        body = ", ".join(s for s in items if s is not None)
        return f"[{body}]" if isinstance(v, list) else f"({body}{',' if len(items) == 1 else ''})"
    if isinstance(v, dict) and all(isinstance(k, (str, int, float, bool)) for k in v):
        pairs = [(repr(k), _value_source(x)) for k, x in v.items()]
        if any(s is None for _, s in pairs):
            return None
        return "{" + ", ".join(f"{k}: {s}" for k, s in pairs) + "}"
    return None


class FunctionSource(msgspec.Struct, frozen=True):
    """A function written out as a module: `source` defines `function` (and, when
    `unrecordable` is empty, every global it reads, at the values they had)."""

    source: str
    function: str
    unrecordable: list[str] = []

    def sentence(self, name: str) -> str:
        """Why a session of this function is for replay only ("" when it re-runs)."""
        if not self.unrecordable:
            return ""
        names = ", ".join(repr(n) for n in self.unrecordable)
        return (f"{name} reads {names}, which cannot be written into a session (only numbers, numpy arrays, "
                f"modules and functions of the same module can): the session replays its log but cannot re-run it")


def _import_line(name: str, v: Any) -> str | None:
    """`from MODULE import QUALNAME as name` when `v` is that importable object (a library's
    function or class, not the user's), else None."""
    import sys

    mod_name, qual = getattr(v, "__module__", None), getattr(v, "__qualname__", None)
    if not (isinstance(mod_name, str) and isinstance(qual, str)) or "." in qual or "<" in qual:
        return None
    mod = sys.modules.get(mod_name)
    if mod is None or mod_name == "__main__" or getattr(mod, qual, None) is not v:
        return None
    # numpy's functions say "numpy" but some live in submodules: the public name is what counts.
    return f"from {mod_name} import {qual}" + (f" as {name}" if name != qual else "")


def _function_def(fn: Callable[..., Any]) -> str:
    try:
        return textwrap.dedent(inspect.getsource(fn))
    except (OSError, TypeError):
        raise UserCodeError(f"the source of {getattr(fn, '__name__', fn)!r} cannot be found (define it in a file "
                            f"or a notebook cell, not with exec or a lambda at the prompt)") from None


def function_source(fn: Callable[..., Any], values: dict[str, Any] | None = None,
                    extra: str = "") -> FunctionSource:
    """`fn` as a module's source: imports for the modules it reads (by name), the other
    globals it reads at their values now (or as given in `values`: a snapshot taken before a
    run), the functions of its module it calls (recursively), then `fn`'s own source and
    `extra` (more source, e.g. a shim). Closures are not supported (their cells are unnamed)."""
    name = getattr(fn, "__name__", "controller")
    if getattr(fn, "__closure__", None):
        raise UserCodeError(f"{name} is a closure (it reads variables of an enclosing function); define it at the "
                            f"top level of the cell or file")
    header = ["import numpy as _np", "from base64 import b64decode as _b64decode", ""]
    lines: list[str] = []
    defs: list[str] = []
    unrecordable: list[str] = []
    done: set[str] = {name}
    todo: list[Callable[..., Any]] = [fn]
    module = getattr(fn, "__module__", None)
    while todo:
        f = todo.pop(0)
        g = f.__globals__
        for n in global_names(f):
            if n in done:
                continue
            done.add(n)
            if n not in g:
                continue  # a global the function defines itself (`global ind; ind = 0`) or a typo: NameError as usual
            v = values[n] if values is not None and n in values else g[n]
            if isinstance(v, types.ModuleType):
                lines.append(f"import {v.__name__} as {n}" if v.__name__ != n else f"import {n}")
            elif inspect.isfunction(v) and v.__module__ == module and not v.__closure__:
                defs.append(_function_def(v))
                todo.append(v)
            elif (imported := _import_line(n, v)) is not None:  # `from numpy import diag`, `from math import sin`
                lines.append(imported)
            else:
                s = _value_source(v)
                if s is None:
                    unrecordable.append(n)
                else:
                    lines.append(f"{n} = {s}")
    result = FunctionSource("", name, unrecordable)
    if unrecordable:  # importing the module says why it cannot re-run (a NameError would not)
        header.append(f"raise RuntimeError({result.sentence(name)!r})")
    body = "\n".join(header + lines + [""] + [d.rstrip() + "\n\n" for d in defs] + [_function_def(fn).rstrip(), ""])
    return FunctionSource(body + extra, name, unrecordable)


def snapshot(fn: Callable[..., Any]) -> dict[str, Any]:
    """Deep copies of the globals `fn` reads, and the functions of its module it calls read
    (not modules or functions): their values before a run, for `function_source` afterwards
    (the run changes a course notebook's arrays)."""
    out: dict[str, Any] = {}
    module = getattr(fn, "__module__", None)
    seen: set[int] = set()
    todo = [fn]
    while todo:
        f = todo.pop()
        if id(f) in seen:
            continue
        seen.add(id(f))
        g = getattr(f, "__globals__", {})
        for n in global_names(f):
            v = g.get(n, _MISSING)
            if v is _MISSING or n in out:
                continue
            if inspect.isfunction(v):
                if v.__module__ == module:
                    todo.append(v)
                continue
            if isinstance(v, (types.ModuleType, type)) or callable(v):
                continue
            try:
                out[n] = copy.deepcopy(v)
            except Exception:  # noqa: BLE001 — an object deepcopy refuses: recorded as it is now (named if unrecordable)
                out[n] = v
    return out


_MISSING = object()


def function_code(spec: FunctionSpec, values: dict[str, Any] | None = None) -> tuple[UserCode, FunctionSource]:
    """The `UserCode` a scenario embeds for `spec` (label `NAME.py:NAME`) and its source."""
    src = function_source(spec.fn, values, _declarations(spec))
    name = src.function
    return UserCode(filename=f"{name}.py", function=name, source=src.source, sha256=sha256(src.source)), src


def _declarations(spec: FunctionSpec) -> str:
    """What a file declares beside its function, from the spec (so a re-run from the session
    reads the same GAINS, SPACE and GRAVITY_COMP)."""
    out = ""
    if spec.gains:
        out += f"\nGAINS = {_value_source(dict(spec.gains))}\n"
    if spec.space != "joint":
        out += f"\nSPACE = {spec.space!r}\n"
    if not spec.gravity_comp:
        out += "\nGRAVITY_COMP = False\n"
    return out


# -- the controller ------------------------------------------------------------------------------

class LoadedFunction(LoadedFile):
    """A function in place of a loaded file: nothing is compiled or executed; `real` is the
    function's own module namespace (read, never written)."""

    def __init__(self, code: UserCode, spec: FunctionSpec) -> None:  # (no super(): nothing to import)
        fn = spec.fn
        if not callable(fn):
            raise UserCodeError(f"the controller must be a function, got {type(fn).__name__}")
        self.code = code
        self.spec = spec
        co = getattr(fn, "__code__", None)
        # Messages name the function's own cell or file (`place`), not the recorded label.
        where = UserCode(filename=place(co.co_filename) if co is not None else code.filename,
                         function=getattr(fn, "__name__", code.function))
        self.real = getattr(fn, "__globals__", {})
        self._probe_ns: dict[str, Any] | None = {}  # (a function probes a copy of itself, `function("probe")`)
        self.controller_class = None
        self.n_args = _arity(fn, where)
        self.gains = _declared_gains(dict(spec.gains), where)
        if spec.space not in ("joint", "task"):
            raise UserCodeError(f"{code.function}: space must be \"joint\" or \"task\", got {spec.space!r}")
        self.space = spec.space
        if not isinstance(spec.gravity_comp, bool):
            raise UserCodeError(f"{code.function}: gravity_comp must be True or False, got {spec.gravity_comp!r}")
        self.gravity_comp = spec.gravity_comp
        self._probe_names = []
        self._probe_fn: types.FunctionType | None = None
        self._probe_globals: dict[str, Any] = {}

    def function(self, which: str = "real") -> Callable[..., Any]:
        if which == "real":
            return self.spec.fn
        if self._probe_fn is None:
            fn = self.spec.fn
            if not isinstance(fn, types.FunctionType) or fn.__closure__:
                # (a closure's cells would be shared with the probe: its calls would show)
                raise UserCodeError(f"{self.code.function} cannot be probed (not a plain top-level Python function); "
                                    f"{NOT_PROBED.split('; ')[0]}")
            self._probe_globals = dict(fn.__globals__)  # a shallow copy: modules and functions shared
            self._probe_fn = types.FunctionType(fn.__code__, self._probe_globals, fn.__name__, fn.__defaults__,
                                                fn.__closure__)
            self.sync_probe()
        return self._probe_fn

    def sync_probe(self) -> None:
        """Deep copies of the globals the function reads, into the probe's namespace."""
        if self._probe_fn is not None:
            self._probe_globals.update(snapshot(self.spec.fn))


def _line_of(fn: Callable[..., Any], tb: types.TracebackType | None) -> tuple[str, int | None]:
    """(where, line): the innermost frame of `tb` in `fn`'s file (a notebook cell or a .py)."""
    code = getattr(fn, "__code__", None)
    filename = code.co_filename if code is not None else ""
    line = None
    for frame, lineno in traceback.walk_tb(tb):
        if frame.f_code.co_filename == filename:
            line = lineno
    return place(filename), line


def place(filename: str) -> str:
    """How a message names the function's file: "cell" for a notebook cell, else its name."""
    if "ipykernel_" in filename or filename.startswith("<ipython-input"):
        return "cell"
    return Path(filename).name or filename


class FunctionController(UserController):
    """A `FunctionSpec` as a kuka-lab Controller: `UserController`'s checks and sentences
    (the line named in the function's cell or file), no probes unless `spec.probe`."""

    def __init__(self, robot: Robot, code: UserCode, spec: FunctionSpec, gains: dict[str, Any] | None = None,
                 loaded: LoadedFunction | None = None, probing: bool = False) -> None:
        self.spec = spec
        self.stop_requested = False  # set from a signal handler: the next tick stops (kuka_lab.course)
        self.calls = 0  # calls of the real function (a probe copy's are not counted)
        self._clock_t = 0.0
        self._accumulate = spec.clock == "accumulated" and not probing
        # How the compiled loop calls it (native.configure_controller; set by native_callbacks):
        # q, dq as (n, 1) columns, and whether it is given the plan row.
        self.native_columns = False
        self.native_plan_rows = True
        super().__init__(robot, code, gains, loaded if loaded is not None else LoadedFunction(code, spec), probing)
        self._column = (robot.nq, 1)

    def probe_instance(self) -> UserController:
        if not self.spec.probe:
            raise UserCodeError(NOT_PROBED)
        self.file.sync_probe()
        other = self._probe
        if other is None or other.gains is not self.gains:
            assert isinstance(self.file, LoadedFunction)
            other = FunctionController(self.robot, self.code, self.spec, msgspec.structs.asdict(self.gains),
                                       self.file, probing=True)
            other.gains = self.gains
            self._probe = other
        other.schedule, other.plan_info = self.schedule, self.plan_info
        other._tracked = other._sampled = None
        other.joint_schedule, other.task_schedule = self.joint_schedule, self.task_schedule
        other.dt = self.dt
        return other

    def _where_line(self, tb: types.TracebackType | None) -> str:
        where, line = _line_of(self.spec.fn, tb)
        return f"{where} line {line}" if line is not None else where

    def _raw_call(self, t: float, q: np.ndarray, dq: np.ndarray, tracked: tuple[Any, Any, Any] | None) -> Any:
        if self.stop_requested:
            raise self._fail(f"interrupted at t = {t:.4f} s")
        if self._accumulate:
            t = self._clock_t
        try:
            if self.file.n_args == 3:  # the course's notebook: (n, 1) columns
                n = self.n
                out = self._invoke(t, q.reshape(n, 1), dq.reshape(n, 1))
            else:
                out = self._invoke(t, q, dq, Reference(self, t, tracked), self.gains_view)
        except Exception as exc:  # noqa: BLE001 — the user's function may raise anything: one sentence
            raise self._fail(f"{self._where_line(exc.__traceback__)}: {type(exc).__name__} in "
                             f"{self.code.function}(t = {t:.4f} s): {exc}{self._hint(exc)}") from None
        if not self._probing:
            self.calls += 1
        if self._accumulate:
            self._clock_t = t + self.dt  # the course's `t += dt`
        # A float64 (n, 1) column as an (n,) view: the compiled loop's fast path takes (n,) only.
        if type(out) is np.ndarray and out.shape == self._column and out.dtype == np.float64:
            return out.reshape(self.n)
        return out

    def native_callbacks(self) -> tuple[Callable[..., Any], Callable[[float, Any], np.ndarray]]:
        """`UserController.native_callbacks`, with the course's 3-argument call inlined: the
        compiled loop calls the function through one Python frame, not three (what per-tick
        time a notebook's function costs beyond its own body is mostly these frames)."""
        fn, check = super().native_callbacks()
        self.native_columns = self.native_plan_rows = False
        if self.file.n_args != 3 or self._probing:
            self.native_plan_rows = True
            return fn, check
        # The compiled loop gives q, dq as fresh (n, 1) columns, no plan row (the function
        # reads none), and takes an (n, 1) float64 result itself: no reshapes here.
        self.native_columns = True
        user = self._invoke
        n = self.n
        failed = object()
        accumulate = self._accumulate

        def call(t: float, q: np.ndarray, dq: np.ndarray, p: Any, v: Any, a: Any) -> Any:
            if self.stop_requested:
                self._fail(f"interrupted at t = {t:.4f} s")
                return failed
            if accumulate:
                t = self._clock_t
            try:
                out = user(t, q, dq)
            except Exception as exc:  # noqa: BLE001 — the user's function may raise anything: one sentence
                self._fail(f"{self._where_line(exc.__traceback__)}: {type(exc).__name__} in "
                           f"{self.code.function}(t = {t:.4f} s): {exc}")
                return failed
            except BaseException as exc:  # noqa: BLE001 — a KeyboardInterrupt must not unwind C++
                self._fail(f"{self.code.function} interrupted: {type(exc).__name__}")
                return failed
            self.calls += 1
            if accumulate:
                self._clock_t = t + self.dt  # the course's `t += dt`
            return out  # (an (n, 1) float64 column: the compiled loop's fast path)

        def checked(t: float, out: Any) -> np.ndarray:
            return np.full(n, np.nan) if out is failed else check(t, out)

        return call, checked

    def _line(self) -> str:
        """Where a bad result comes from: the function's `def` line in its cell or file."""
        code = getattr(self.spec.fn, "__code__", None)
        if code is None:
            return f"{self.code.function}:"
        return f"{place(code.co_filename)} line {code.co_firstlineno}:"


def register_live(code: UserCode, spec: FunctionSpec) -> None:
    """From now on, a controller made from `code` (same source hash) in this process is
    `spec`'s live function, not the recorded source executed as a file (`live_functions`):
    how the dashboard started from Python (`kuka_lab.lab.Lab`) runs a notebook's function.
    A session file of it, re-run in another process, executes the recorded source."""
    def factory(robot: Robot, recorded: UserCode, gains: dict[str, Any] | None) -> FunctionController:
        return FunctionController(robot, recorded, spec, gains)

    live_functions.register(code.sha256, factory)


def make_function_controller(robot: Robot, spec: FunctionSpec, code: UserCode,
                             gains: dict[str, Any] | None = None) -> FunctionController:
    """The controller for `spec` on `robot` (the scenario embeds `code`, its source)."""
    return FunctionController(robot, code, spec, gains)


__all__ = ["NOT_PROBED", "FunctionController", "FunctionSource", "FunctionSpec", "LoadedFunction", "function_code",
           "function_source", "global_names", "make_function_controller", "place", "register_live",
           "snapshot"]
