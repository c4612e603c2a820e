"""The command line's time limit on calls into user code (`run --call-timeout S`, default 1 s).

A call that takes longer than the limit (an endless loop, a `time.sleep(60)`) is interrupted
with a `CallTimeout` raised inside it, so it fails like any exception in the user's code:
one sentence with the file and line it was at, exit 3 (2 while importing the file).

How, at no cost per call: `guard(fn)` returns the user's function itself and only notes its
file. A periodic SIGALRM (every `POLL_S`, `setitimer`) runs a handler in the main thread
between two bytecodes; it walks the interrupted stack for the outermost frame of a noted
file — the call into user code in progress — and if that same frame object has been there
for more than the limit, raises CallTimeout right there. (The handler keeps a reference to
the frame it saw, so a later call cannot get the same object: a new call is a new frame.)
The handler runs *in* the thread it interrupts, so "is the call still running?" and the
raise cannot race (the dashboard's thread-based `app.user_code.Watchdog` must cancel a late
async exception; this one need not). The signal also ends a blocking sleep or read at once
(EINTR, then the handler); a call stuck inside one long C function (a huge numpy operation)
is interrupted when it returns to Python. `except Exception:` does not catch a CallTimeout
(a BaseException); a bare `except:` that swallows it gets it again every `REFIRE_S` while
the call goes on.

Main thread only (signal handlers run nowhere else); elsewhere `CallWatchdog` is a no-op.
The user's own use of SIGALRM / `signal.alarm` would replace it while their code runs.
"""

from __future__ import annotations

import math
import signal
import threading
import time
import types
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType
from typing import Any

DEFAULT_CALL_TIMEOUT_S = 1.0  # wall time one call into user code may take [s]
POLL_S = 0.05  # the handler's period [s]: a timeout fires within limit + POLL_S
REFIRE_S = 0.25  # a swallowed CallTimeout is raised again this often [s]


class CallTimeout(BaseException):
    """Raised inside a call into user code that ran longer than the limit. A BaseException
    (like KeyboardInterrupt), so a user's `except Exception:` inside the loop cannot swallow
    it; `user_controller` reports it as the code's failure with its file and line."""


class CallWatchdog:
    """Interrupts a call into user code (`guard(fn)`) that runs longer than `limit_s` [s]."""

    def __init__(self, limit_s: float = DEFAULT_CALL_TIMEOUT_S) -> None:
        if not (math.isfinite(limit_s) and limit_s > 0):
            raise ValueError(f"the call time limit must be a positive number of seconds, got {limit_s:g}")
        self.limit_s = float(limit_s)
        self.files: set[str] = set()  # the co_filename of user code (its frames are "a call")
        self.fired = 0  # CallTimeouts raised so far
        self._seen: FrameType | None = None  # the call seen at the last look, and since when
        self._since = 0.0

    def guard(self, fn: Callable[..., Any]) -> Callable[..., Any]:
        """`fn` under the limit. A Python function is returned as it is (its file noted); for
        `exec` (importing a file), the file of the code object it is given is noted first."""
        code = getattr(fn, "__code__", None)
        if code is not None:
            self.files.add(code.co_filename)
            return fn

        def call(*args: Any) -> Any:
            if args and isinstance(args[0], types.CodeType):
                self.files.add(args[0].co_filename)
            return fn(*args)

        return call

    def sentence(self) -> str:
        return (f"did not return within {self.limit_s:g} s (an endless loop? a long sleep?), so it was interrupted; "
                f"allow longer calls with --call-timeout")

    def _on_alarm(self, signum: int, frame: FrameType | None) -> None:
        call, files, f = None, self.files, frame
        while f is not None:  # the outermost frame of user code on the stack: the call in progress
            if f.f_code.co_filename in files:
                call = f
            f = f.f_back
        if call is None:
            self._seen = None
            return
        now = time.monotonic()
        if call is not self._seen:  # a new call since the last look: its clock starts (≤ POLL_S late)
            self._seen, self._since = call, now
            return
        if now - self._since >= self.limit_s:
            self._since = now - self.limit_s + REFIRE_S
            self.fired += 1
            raise CallTimeout(self.sentence())

    @contextmanager
    def armed(self) -> Iterator[CallWatchdog]:
        """The handler and the periodic timer installed for the block (main thread only)."""
        if threading.current_thread() is not threading.main_thread():
            yield self
            return
        previous = signal.signal(signal.SIGALRM, self._on_alarm)
        signal.setitimer(signal.ITIMER_REAL, POLL_S, POLL_S)
        try:
            yield self
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, previous)
            self._seen = None


__all__ = ["DEFAULT_CALL_TIMEOUT_S", "CallTimeout", "CallWatchdog"]
