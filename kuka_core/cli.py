"""The `kuka-lab` command line: fk, ik, run, compare, serve (contract in DESIGN.md).

Every refusal is one line on stderr and exit code 2 (`EXIT_CODES` lists them all);
`--json` output on stdout is always strict JSON (`strict_json`: no NaN/Infinity). Whatever
goes wrong after the input was accepted — stdout cannot be written, Ctrl-C, a numerical
warning — is also said in one line, never as a traceback.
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
from typing import Any, Callable, NoReturn, Sequence

import numpy as np

from . import strict_json
from .targets import TargetsError, read_targets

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
  3  run: the simulation diverged, i.e. the run started and was stopped; the JSON still
     has "diverged": true with the time and reason, and --out keeps the log up to the
     last finite state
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
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # argparse's own pattern misses exponents, so `fk … -2.6e-17` (as JSON prints q) was
        # taken for an unknown option.
        # -inf / -nan are values too: parsed here, then refused as non-finite with a sentence
        # (instead of "unrecognized arguments").
        self._negative_number_matcher = re.compile(
            r"^-((\d+\.?\d*|\.\d+)([eE][-+]?\d+)?|inf|infinity|nan)$", re.IGNORECASE)

    def error(self, message: str) -> NoReturn:  # one line instead of usage + message
        raise UsageError(f"{message} (see `{self.prog} --help`)")


def _floats(values: Sequence[str] | None, what: str, n: int | None = None) -> np.ndarray | None:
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


def _joint_vector(values: Sequence[str] | None, what: str, robot) -> np.ndarray | None:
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


@functools.lru_cache(maxsize=None)
def _robot(name: str):
    """The robot `name`, loaded once per process (main() may be called many times in one)."""
    from .robot import RobotLoadError, load_robot

    try:
        return load_robot(name, with_visuals=False)
    except RobotLoadError as exc:
        raise UsageError(str(exc)) from None


def cmd_fk(args: argparse.Namespace) -> int:
    robot = _robot(args.robot)
    q = _floats(args.q, "joint angles", robot.nq)
    pos, rot = robot.fk(q)
    if args.json:
        emit_json({"position": pos, "rotation": rot})
    else:
        emit("position [m]: " + " ".join(f"{v:.6f}" for v in pos))
        emit("rotation:\n" + "\n".join("  " + " ".join(f"{v:+.6f}" for v in row) for row in rot))
    return EXIT_OK


def cmd_ik(args: argparse.Namespace) -> int:
    from . import progress
    from .ik import solve_ik

    robot = _robot(args.robot)
    if args.targets and args.xyz:
        raise UsageError("give either X Y Z or --targets FILE, not both")
    if not (math.isfinite(args.tol) and args.tol > 0):
        raise UsageError(f"--tol must be a positive number of metres, got {args.tol:g}")
    if not (0 < args.step <= MAX_IK_STEP):
        # The linearised error is scaled by (1 − α) per step: beyond 2 it grows (and 1e308 overflows).
        raise UsageError(f"--step must be in (0, {MAX_IK_STEP:g}], got {args.step:g}")
    if args.max_iters < 1:
        raise UsageError(f"--max-iters must be at least 1, got {args.max_iters}")
    posture = _joint_vector(args.posture, "--posture", robot)
    q_init = _joint_vector(args.q_init, "--q-init", robot)
    if args.targets:
        targets = load_targets(args.targets)
    elif args.xyz:
        targets = _floats(args.xyz, "target X Y Z", 3)[None, :]
    else:
        raise UsageError("give a target X Y Z or --targets FILE")
    results = []
    with progress.bar(len(targets), "ik", "target", forced=args.progress) as bar:
        try:
            for t in targets:
                results.append(solve_ik(robot, t, q_init=q_init, tol=args.tol, step=args.step,
                                        max_iters=args.max_iters, posture=posture).to_json())
                bar.update(1)
        except KeyboardInterrupt:
            raise Interrupted(f"stopped after {len(results)} of {len(targets)} targets; nothing was printed") from None
    if args.json:
        emit_json(results if args.targets else results[0])
    else:
        for r in results:
            status = "reached" if r["success"] else "UNREACHABLE, closest"
            emit(f"target {_fmt(r['target'])}: {status} {_fmt(r['closest'])}  error {r['error'] * 1e3:.3f} mm  "
                 f"({r['iterations']} it, {r['time_ms']:.2f} ms)\n  q = {_fmt(r['q'])}")
        if args.targets:
            n_ok = sum(r["success"] for r in results)
            emit(f"{n_ok}/{len(results)} targets reachable within {args.tol * 1e3:g} mm")
    return EXIT_OK


def _fmt(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in v) + "]"


@functools.lru_cache(maxsize=1)
def build_parser() -> argparse.ArgumentParser:
    """The kuka-lab parser (built once: argparse parsers can be reused, and building one
    costs more than a whole fk)."""
    from .robot import ROBOTS

    def command(name: str, **kwargs: Any) -> argparse.ArgumentParser:
        return sub.add_parser(name, epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter,
                              **kwargs)

    p = _Parser(prog="kuka-lab", description="Interactive control experiments on a KUKA LBR iiwa 14.",
                epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    fk = command("fk", help="forward kinematics of the end effector")
    fk.add_argument("q", nargs="+", metavar="Q", help="joint angles [rad]")
    fk.add_argument("--robot", default="iiwa14", choices=list(ROBOTS))
    fk.add_argument("--json", action="store_true")
    fk.set_defaults(func=cmd_fk)

    ik = command("ik", help="position inverse kinematics (damped least squares)")
    ik.add_argument("xyz", nargs="*", metavar="X Y Z", help="target position [m]")
    ik.add_argument("--targets", metavar="FILE", help=".npy (3×N or N×3) or a text file of rows x,y,z (header row "
                    "exactly x,y,z, optional; blank and # lines skipped)")
    ik.add_argument("--posture", nargs="+", metavar="Q", help="null-space posture θ0 [rad], inside the joint limits")
    ik.add_argument("--q-init", nargs="+", metavar="Q", help="initial joint angles (default: home, zeros)")
    ik.add_argument("--tol", type=float, default=1e-3, help="error threshold [m] (default 1e-3)")
    ik.add_argument("--step", type=float, default=1.0, help="step size α, 0 < α ≤ 2 (default 1.0)")
    ik.add_argument("--max-iters", type=int, default=200, help="iterations per start (default 200)")
    ik.add_argument("--robot", default="iiwa14", choices=list(ROBOTS))
    ik.add_argument("--json", action="store_true")
    ik.add_argument("--progress", action="store_true", help="show progress on stderr even when it is not a terminal")
    ik.set_defaults(func=cmd_ik)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return p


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


def cmd_serve(args: argparse.Namespace) -> int:
    # Imported here: kuka_core never imports viser at import time (DESIGN.md).
    from app.server import PortInUse, serve

    if not (0 <= args.port <= 65535):
        raise UsageError(f"--port must be 0…65535, got {args.port}")
    check_host(args.host)
    try:
        return serve(args.host, args.port, args.robot, args.run_seconds)
    except PortInUse as exc:
        raise UsageError(str(exc)) from None


def _register_serve(sub: argparse._SubParsersAction) -> None:
    from .robot import ROBOTS

    sv = sub.add_parser("serve", help="start the browser dashboard", epilog=EXIT_CODES,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sv.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1, this machine only)")
    sv.add_argument("--port", type=int, default=8080)
    sv.add_argument("--robot", default="iiwa14", choices=list(ROBOTS))
    sv.add_argument("--run-seconds", type=float, default=None, help=argparse.SUPPRESS)  # tests and benchmarks
    sv.set_defaults(func=cmd_serve)


# Later subcommands (run, compare) register themselves here.
_EXTRA_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_register_serve]
_EXTRA_COMMANDS.append(lambda sub: __import__("kuka_core.cli_run", fromlist=["register"]).register(sub))


def _one_line(text: str) -> str:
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
    if sys.stdout is not sys.__stdout__:
        return  # captured (tests) or replaced by the caller: leave it alone
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError, AttributeError):
        pass


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "serve":  # long-lived: its warnings go to the server's log as they come
        return int(args.func(args))
    # Recorded (under the usual filters) and said once: a raw numpy warning is two lines of
    # source and a path, and would break "one line" on stderr.
    with warnings.catch_warnings(record=True) as caught:
        code = int(args.func(args))
    if caught:
        print(_warning_summary(caught), file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run one kuka-lab command; returns the exit code (see `EXIT_CODES`)."""
    try:
        return _dispatch(build_parser().parse_args(argv))
    except UsageError as exc:
        print(f"kuka-lab: error: {_one_line(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except OutputError as exc:
        _silence_stdout()
        print(f"kuka-lab: error: could not write output: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except Interrupted as exc:
        print(f"kuka-lab: interrupted: {_one_line(exc)}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except KeyboardInterrupt:
        print("kuka-lab: interrupted: nothing was written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # a bug: one line for the user, the traceback on request
        if os.environ.get("KUKA_LAB_DEBUG"):
            raise
        print(f"kuka-lab: internal error: {type(exc).__name__}: {_one_line(exc)} (a bug; please report this line, "
              "or set KUKA_LAB_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_FAILED


if __name__ == "__main__":
    # Run the package's module, not this copy named __main__, so cli_run (which imports
    # kuka_core.cli) raises the very exception classes main catches.
    from kuka_core.cli import main as _main

    sys.exit(_main())
