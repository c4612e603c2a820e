"""Ctrl-C as the command line handles it: stop at the next tick, keep what was done.

Python's default SIGINT handler raises KeyboardInterrupt wherever the main thread happens to
be — inside a user's controller, half way through writing the files. While a run simulates,
the CLI installs `stop_on_ctrl_c` instead:

- the 1st Ctrl-C only sets `STOP.requested` (and says so at once on stderr); the engines
  look at it before every tick (the compiled loop with a Python law: before each call; a
  compiled law: between its blocks, ≤ 0.5 s of simulated time, a few ms of wall time) and
  the run ends there, its log intact;
- a 2nd Ctrl-C while it is still simulating (a tick that does not return) raises
  KeyboardInterrupt as usual.

While the files are written (`finish_writing`), a Ctrl-C is said and ignored once (the write
goes on); the next one raises KeyboardInterrupt (the write is rolled back: `files.write_files`
is all or nothing).

`STOP.presses` counts the Ctrl-Cs the handler saw, so a KeyboardInterrupt can be told apart
from one a user's code raises itself (`user_raised`): with the handler in place and no press
counted, it came from the code. Without the handler (the Python API, a notebook) a
KeyboardInterrupt is always taken as the user's interrupt and propagates.

The messages are written with os.write: a handler can run in the middle of another write to
sys.stderr (a print of the user's code, the progress bar), which a buffered write would not
survive ("reentrant call").
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from types import FrameType

from .watchdog import CallTimeout


class StopRequest:
    """The process's Ctrl-C state: `requested` (stop at the next tick), `presses` (counted
    while the CLI's handler is installed), `handled` (whether it is), `soft` (whether a first
    press may just ask for the stop: only while ticks run, which look at `requested`)."""

    __slots__ = ("handled", "presses", "requested", "soft")

    def __init__(self) -> None:
        self.requested = False
        self.presses = 0
        self.handled = False
        self.soft = False

    def reset(self) -> None:
        self.requested = False
        self.presses = 0


STOP = StopRequest()


def user_raised(exc: BaseException) -> bool:
    """Whether `exc` (a BaseException that is not an Exception) is the user's code misbehaving
    rather than the user interrupting: a SystemExit always, the watchdog's CallTimeout (a call
    that took too long); a KeyboardInterrupt when the CLI's handler is installed and counted no
    Ctrl-C (it was raised by the code itself)."""
    if isinstance(exc, (SystemExit, CallTimeout)):
        return True
    return isinstance(exc, KeyboardInterrupt) and STOP.handled and STOP.presses == 0


def _say(text: str) -> None:
    with contextlib.suppress(OSError):  # stderr closed: the exit code still says it
        os.write(2, f"kuka-lab: {text}\n".encode())


@contextmanager
def _handler(on_press: Callable[[int], None]) -> Iterator[None]:
    """Install `on_press(presses)` as the SIGINT handler (main thread only; elsewhere Python's
    default stays, as signal.signal allows no other)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handle(signum: int, frame: FrameType | None) -> None:
        STOP.presses += 1
        on_press(STOP.presses)

    previous = signal.signal(signal.SIGINT, handle)
    was_handled, STOP.handled = STOP.handled, True
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        STOP.handled = was_handled


@contextmanager
def stop_on_ctrl_c(describe: Callable[[], str]) -> Iterator[StopRequest]:
    """While a run is set up and simulated: Ctrl-Cs are counted (so `user_raised` can judge);
    while `STOP.soft` is set (the caller sets it around the ticks) the 1st asks the run to
    stop at the next tick (printing "stopping at the next tick…" and `describe()`: what will
    be kept); any other raises KeyboardInterrupt. `requested` and `soft` are cleared on entry
    and exit, `presses` on entry."""
    STOP.reset()
    STOP.soft = False

    def on_press(presses: int) -> None:
        if presses == 1 and STOP.soft:
            STOP.requested = True
            try:
                what = describe()
            except Exception:  # noqa: BLE001 — a message must never break the stop itself
                what = ""
            _say(f"Ctrl-C: stopping at the next tick… {what} (Ctrl-C again to stop at once)".replace("  ", " "))
            return
        raise KeyboardInterrupt

    try:
        with _handler(on_press):
            yield STOP
    finally:
        STOP.requested = STOP.soft = False


@contextmanager
def finish_writing(what: str) -> Iterator[None]:
    """While `what` (e.g. "the 1 234 rows done so far to out/") is written: the first Ctrl-C
    is said and ignored, the next raises KeyboardInterrupt (the caller says what was kept)."""
    ignored = [False]

    def on_press(presses: int) -> None:
        if not ignored[0]:
            ignored[0] = True
            _say(f"Ctrl-C: still writing {what}; the write goes on (Ctrl-C once more to abort it)")
            return
        raise KeyboardInterrupt

    with _handler(on_press):
        yield


__all__ = ["STOP", "StopRequest", "finish_writing", "stop_on_ctrl_c", "user_raised"]
