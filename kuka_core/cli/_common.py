"""What every kuka-lab command shares: exit codes, the one error type per outcome,
output that never fails silently, and the argument checks (numbers, joint vectors, hosts).
"""

from __future__ import annotations

import argparse
import functools
import ipaddress
import math
import os
import re
import socket
import sys
import warnings
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any, NoReturn, overload

import numpy as np

from .. import strict_json
from ..targets import TargetsError, read_targets

if TYPE_CHECKING:  # typing only: the robot module (Pinocchio) loads on first use
    from ..robot import Robot

MAX_IK_STEP = 2.0  # the IK step size α: above 2 the linearised iteration diverges
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 2, 3, 130

EXIT_CODES = """exit codes:
  0  done (compare: every run finished, diverged or not; see its diverged column)
  1  the input was accepted but not all could be delivered: --out could not be written
     after the run (the results are still printed; the JSON has "export_error"), stdout
     could not be written ("could not write output: …"), or an internal error (a bug)
  2  refused before simulating: bad input, one line on stderr naming the field, the value
     and what is allowed; nothing is written or overwritten (a session event that proves
     invalid only when it is due is refused the same way, when it is due)
  3  run: the simulation diverged, or your controller's code failed (an exception,
     sys.exit, a bad return, a call over --call-timeout: the file and line are named),
     i.e. the run started and was stopped; the JSON still has "diverged": true with the
     time and reason, and --out keeps the log up to the last finite state
  130  interrupted (Ctrl-C); one line on stderr says what was kept"""

class UsageError(Exception):
    """A user mistake; printed as one line, exit code 2."""


class OutputError(Exception):
    """stdout could not be written (a full disk, a closed pipe); printed as one line, exit 1."""


class Interrupted(Exception):
    """Ctrl-C, caught where the command knows what it kept; the message says it (exit 130)."""


def emit(text: str = "") -> None:
    """Print `text` and a newline to stdout now; OutputError if that fails.

    Flushed at once so a full disk or a closed pipe is noticed here, where it can be said in
    one line, and not by the interpreter's final flush, which prints a traceback-like note.
    """
    try:
        sys.stdout.write(text + "\n")
        sys.stdout.flush()
    except OSError as exc:
        raise OutputError(exc.strerror or str(exc)) from None


def emit_json(value: Any) -> None:
    """Print `value` as strict JSON (non-finite numbers as null with a reason field)."""
    emit(strict_json.dumps(value))


def note(text: str) -> None:
    """One line on stderr for the user (`kuka-lab: note: …`)."""
    print(f"kuka-lab: note: {text}", file=sys.stderr)


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # argparse's own pattern misses exponents, so `fk … -2.6e-17` (as JSON prints q) was
        # taken for an unknown option.
        # -inf / -nan are values too: parsed here, then refused as non-finite with a sentence
        # (instead of "unrecognized arguments").
        self._negative_number_matcher = re.compile(
            r"^-((\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|inf|infinity|nan)$", re.IGNORECASE)

    def error(self, message: str) -> NoReturn:  # one line instead of usage + message
        raise UsageError(f"{message} (see `{self.prog} --help`)")


@overload
def _floats(values: Sequence[str], what: str, n: int | None = None) -> np.ndarray: ...
@overload
def _floats(values: None, what: str, n: int | None = None) -> None: ...


def _floats(values: Sequence[str] | None, what: str, n: int | None = None) -> np.ndarray | None:
    """The command-line numbers `values` as an array (None when the option was not given)."""
    if values is None:
        return None
    out = []
    for v in values:
        try:
            f = float(v)
        except ValueError:
            raise UsageError(f"{what}: {v!r} is not a number") from None
        if not math.isfinite(f):
            raise UsageError(f"{what}: {v!r} is not a finite number")
        out.append(f)
    if n is not None and len(out) != n:
        raise UsageError(f"{what} needs {n} values, got {len(out)}")
    return np.array(out)


@overload
def _joint_vector(values: Sequence[str], what: str, robot: Robot) -> np.ndarray: ...
@overload
def _joint_vector(values: None, what: str, robot: Robot) -> None: ...


def _joint_vector(values: Sequence[str] | None, what: str, robot: Robot) -> np.ndarray | None:
    """`_floats` for a joint vector of `robot` that must lie inside its position limits [rad]."""
    q = _floats(values, what, robot.nq)
    if q is not None:
        outside = np.where((q < robot.q_lower) | (q > robot.q_upper))[0]
        if outside.size:
            j = int(outside[0])
            raise UsageError(f"{what}: joint {j + 1} value {q[j]:g} rad is outside its limits "
                             f"[{robot.q_lower[j]:.4g}, {robot.q_upper[j]:.4g}] rad")
    return q


def load_targets(path: str) -> np.ndarray:
    """IK targets (N, 3) from .npy (3×N or N×3) or a text file of x,y,z rows (see `kuka_core.targets`)."""
    try:
        arr, notes = read_targets(path)
    except TargetsError as exc:
        raise UsageError(str(exc)) from None
    for text in notes:
        note(text)
    return arr


@functools.cache
def _robot(name: str) -> Robot:
    """The robot `name`, loaded once per process (main() may be called many times in one)."""
    from ..robot import RobotLoadError, load_robot

    try:
        return load_robot(name, with_visuals=False)
    except RobotLoadError as exc:
        raise UsageError(str(exc)) from None


_DOTTED_NUMBERS = re.compile(r"[0-9.]+")
_HOST_NAME = re.compile(r"(?=.{1,253}$)([A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}"
                        r"[A-Za-z0-9])?)*\.?")


def check_host(host: str) -> None:
    """UsageError unless `host` is an IP address or host name of this machine (bindable now).

    Binding port 0 tests the host alone, so a bad host is not reported as a busy port.
    """
    try:
        family = socket.AF_INET6 if ipaddress.ip_address(host).version == 6 else socket.AF_INET
    except ValueError:
        if _DOTTED_NUMBERS.fullmatch(host):
            raise UsageError(f"--host {host!r} is not a valid IPv4 address (four numbers 0…255 separated by dots, "
                             "e.g. 127.0.0.1)") from None
        if not _HOST_NAME.fullmatch(host):
            raise UsageError(f"--host {host!r} is neither an IP address nor a host name (e.g. 127.0.0.1, ::1, "
                             "localhost)") from None
        try:
            family = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)[0][0]
        except (socket.gaierror, UnicodeError) as exc:
            raise UsageError(f"--host {host!r} cannot be resolved to an address "
                             f"({getattr(exc, 'strerror', None) or exc})") from None
    try:
        with socket.socket(family, socket.SOCK_STREAM) as sock:
            sock.bind((host, 0))
    except OSError as exc:
        raise UsageError(f"--host {host!r} is not an address of this machine ({exc.strerror}); use 127.0.0.1 "
                         "(this machine only) or 0.0.0.0 (every interface)") from None


def _one_line(text: object) -> str:
    """Anything printed as an error is one line (an exception text may hold newlines)."""
    return " ".join(str(text).split())


def _warning_summary(caught: list[warnings.WarningMessage]) -> str:
    """Numerical (and other) warnings as one line: the first one and how many more."""
    first = caught[0]
    # numpy's floating-point warnings are RuntimeWarnings (overflow, invalid value, …).
    origin = "numerical" if issubclass(first.category, RuntimeWarning) else first.category.__name__
    more = f" (and {len(caught) - 1} more warning{'s' if len(caught) > 2 else ''})" if len(caught) > 1 else ""
    return f"kuka-lab: warning: {origin}: {_one_line(first.message)}{more}"


def _silence_stdout() -> None:
    """After a failed write to the real stdout, point fd 1 at /dev/null so the interpreter's
    final flush of what is still buffered cannot fail again (Python's documented recipe)."""
    if sys.stdout is not sys.__stdout__ or sys.stdout is None:
        return  # captured (tests) or replaced by the caller, or no stdout at all: leave it alone
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass


def _fmt(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in v) + "]"


def command(sub: argparse._SubParsersAction[argparse.ArgumentParser], name: str,
            **kwargs: Any) -> argparse.ArgumentParser:
    """A subcommand parser with the exit codes in its --help."""
    return sub.add_parser(name, epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter, **kwargs)
