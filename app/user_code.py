"""The dashboard's user controllers: files named on the command line, hot reload, a time limit.

`kuka-lab serve --controller-file my_pd.py[:fn]` (repeatable) makes a `UserFiles`: each file
is read and imported once at start (a broken file is refused then, in one sentence), appears
in the controller dropdown under its label (`my_pd.py`), and is watched with `watchfiles`.
Saving it reloads it: the new version is compiled and imported off the sim thread first; if
that fails (a syntax or import error) the old version keeps running and the user is told
why; if it works, the sim loop records a "controller" event carrying the new `UserCode`, so
the new code takes over at the next tick and a session replays the switch bit for bit.
Code is only ever read from those files, never from the browser.

`Watchdog` bounds every call into user code (import, controller call, margin probe) to
`TIME_LIMIT_S` of wall time: past it, a `CallTimeout` is raised *inside* the call's thread
with CPython's `PyThreadState_SetAsyncExc`, so an endless loop becomes an ordinary exception
with the file:line where it was looping. Limits: the exception is delivered only while the
thread runs Python bytecode, so a call stuck inside C code (a `time.sleep(60)`, a huge numpy
operation, a blocking read) is interrupted only when it comes back to Python; a user's
`except Exception:` inside the loop would swallow it, so it is raised again every
`REFIRE_S` until the call returns.
"""

from __future__ import annotations

import ctypes
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import msgspec
import watchfiles

from kuka_core.controllers import CONTROLLERS, Controller, make_controller
from kuka_core.controllers.gain_meta import GainSpec, Kind, gain_specs
from kuka_core.robot import Robot
from kuka_core.user_controller import LoadedFile, UserCode, UserCodeError, UserController, make_user_controller

TIME_LIMIT_S = 1.0  # wall time a single call into user code may take [s]
POLL_S = 0.05  # how often the watchdog looks [s]; a timeout fires within TIME_LIMIT_S + POLL_S
REFIRE_S = 0.25  # a swallowed CallTimeout is raised again this often [s]
DEBOUNCE_MS = 150  # watchfiles groups an editor's write bursts this long (its default is 1.6 s)


class CallTimeout(Exception):
    """Raised inside a call into user code that ran longer than the time limit."""

    def __init__(self, *args: object) -> None:
        # Raised asynchronously by class, i.e. with no arguments: the sentence is the default.
        super().__init__(*(args or ((f"did not return within {TIME_LIMIT_S:g} s (an endless loop?), so it was "
                                    f"interrupted"),)))


_set_async_exc = ctypes.pythonapi.PyThreadState_SetAsyncExc
_set_async_exc.argtypes = (ctypes.c_ulong, ctypes.py_object)
_set_async_exc.restype = ctypes.c_int


class Watchdog:
    """Interrupts calls (`guard(fn)`) that run longer than `limit_s` in whatever thread."""

    def __init__(self, limit_s: float = TIME_LIMIT_S) -> None:
        self.limit_s = limit_s
        self._lock = threading.Lock()
        self._armed: dict[int, list[float]] = {}  # thread id → [next fire time (monotonic), times fired]
        self._thread: threading.Thread | None = None
        self.fired = 0  # CallTimeouts raised so far (tests, diagnostics)

    def guard(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """`fn` with the time limit (a nested guarded call runs under the outer one's)."""
        armed = self._armed

        def call(*args: Any, **kwargs: Any) -> Any:
            tid = threading.get_ident()
            if tid in armed:
                return fn(*args, **kwargs)
            with self._lock:
                armed[tid] = [time.monotonic() + self.limit_s, 0.0]
            if self._thread is None:
                self._start()
            try:
                return fn(*args, **kwargs)
            finally:
                self._disarm(tid)

        return call

    def _disarm(self, tid: int) -> None:
        with self._lock:
            entry = self._armed.pop(tid, None)
            if entry is not None and entry[1]:
                # Fired, but the call returned first: cancel a CallTimeout not yet delivered, so
                # it can never surface later in the caller's own code.
                _set_async_exc(tid, ctypes.py_object())

    def _start(self) -> None:
        with self._lock:
            if self._thread is None:
                self._thread = threading.Thread(target=self._watch, name="kuka-lab-user-watchdog", daemon=True)
                self._thread.start()

    def _watch(self) -> None:
        while True:
            time.sleep(POLL_S)
            now = time.monotonic()
            with self._lock:
                for tid, entry in self._armed.items():
                    if now >= entry[0]:
                        entry[0], entry[1] = now + REFIRE_S, entry[1] + 1
                        _set_async_exc(tid, ctypes.py_object(CallTimeout))
                        self.fired += 1


# -- controllers by name: the built-ins and the user's files -------------------------------------

def make_any_controller(name: str, robot: Robot, gains: dict[str, Any] | None = None,
                        codes: dict[str, UserCode] | None = None, plant: Robot | None = None) -> Controller:
    """A built-in by registry name, or the user's file with that label (`codes`)."""
    code = (codes or {}).get(name)
    if code is None:
        return make_controller(name, robot, gains or {}, plant=plant)
    return make_user_controller(robot, code, gains or {})


def user_gain_specs(controller: UserController) -> list[GainSpec]:
    """Widget specs for a file's GAINS: a list default is one value per joint, a number one
    scalar; the usual range reaches 10× the default (GAINS are ≥ 0, user_controller.py)."""
    defaults = msgspec.structs.asdict(controller.gains)
    specs = []
    for spec in gain_specs(type(controller.gains)):
        value = defaults[spec.name]
        top = max(100.0, 10.0 * max(value if isinstance(value, list) else [value]))
        kind: Kind = "vector" if isinstance(value, list) else "scalar"
        specs.append(GainSpec(spec.name, spec.name, "", kind, "joint" if kind == "vector" else "none",
                              (0.0, top), 0.0, spec.name, help=f"GAINS[{spec.name!r}] in {controller.code.label}"))
    return specs


def source_markdown(code: UserCode) -> str:
    """The read-only Code view of one file: its name, hash and source as a code block."""
    fence = "````" if "```" in code.source else "```"
    return (f"**{code.label}** · `{code.filename}` · sha256 `{code.sha256[:12]}…`\n\n"
            f"{fence}python\n{code.source.rstrip()}\n{fence}")


# -- the files and their watcher ---------------------------------------------------------------------

@dataclass
class WatchedFile:
    spec: str  # as given on the command line: path.py or path.py:function
    path: Path  # resolved, to match the watcher's paths
    code: UserCode  # the version in use (the last one that loaded)


class UserFiles:
    """The controller files named on the server's command line, each loaded once now
    (UserCodeError: a sentence naming the file) and watched for changes after `start`."""

    def __init__(self, specs: list[str]) -> None:
        self.files: dict[str, WatchedFile] = {}
        for spec in specs:
            code = UserCode.from_file(spec)
            LoadedFile(code)  # compile + import now: a broken file is refused at start
            if code.label in self.files or code.label in CONTROLLERS:
                raise UserCodeError(f"{spec}: two controllers would both be called {code.label!r} in the dropdown; "
                                    f"rename one of the files")
            self.files[code.label] = WatchedFile(spec, Path(code.filename).resolve(), code)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.on_reload: list[Callable[[UserCode, list[str]], None]] = []  # (new code, its gain names)
        self.on_error: list[Callable[[str, str], None]] = []  # (label, sentence)

    @property
    def codes(self) -> dict[str, UserCode]:
        return {label: f.code for label, f in self.files.items()}

    def start(self) -> None:
        if self.files and self._thread is None:
            self._thread = threading.Thread(target=self._watch, name="kuka-lab-file-watcher", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)

    def reload(self, label: str) -> UserCode | None:
        """Read `label`'s file again; if its source changed and it loads, make it the file's
        version and call `on_reload`; if it does not load, keep the old one and call
        `on_error`. Returns the new code (None: unchanged, unreadable or refused)."""
        f = self.files[label]
        try:
            code = UserCode.from_file(f.spec)
        except UserCodeError:
            return None  # mid-save (an editor's rename) or gone: the next change event retries
        if code.sha256 == f.code.sha256:
            return None
        try:
            loaded = LoadedFile(code)
        except UserCodeError as exc:
            for cb in self.on_error:
                cb(label, f"{exc}. The previous version of {label} keeps running.")
            return None
        f.code = code
        for reloaded in self.on_reload:
            reloaded(code, list(loaded.gains))
        return code

    def _watch(self) -> None:
        by_path = {f.path: label for label, f in self.files.items()}
        # The folders, not the files: editors save by writing a new file and renaming it over
        # the old one, which a watch on the old file's inode would miss.
        folders = sorted({str(p.parent) for p in by_path})

        def ours(_change: watchfiles.Change, path: str) -> bool:
            return Path(path).resolve() in by_path

        for changes in watchfiles.watch(*folders, watch_filter=ours, debounce=DEBOUNCE_MS, step=50,
                                        stop_event=self._stop, raise_interrupt=False):
            for label in sorted({by_path[Path(p).resolve()] for _c, p in changes}):
                try:
                    self.reload(label)
                except Exception as exc:  # a callback's bug must not stop the watcher
                    for cb in self.on_error:
                        cb(label, f"reloading {label} failed: {exc}")
