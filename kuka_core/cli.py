"""The `kuka-lab` command line: fk, ik, run, compare, serve (contract in DESIGN.md).

Every user error ends as one line on stderr and exit code 2; `--json` output on stdout is
always valid JSON.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path
from typing import Callable, NoReturn, Sequence

import numpy as np

EXIT_USAGE = 2


class UsageError(Exception):
    """A user mistake; printed as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # argparse's own pattern misses exponents, so `fk … -2.6e-17` (as JSON prints q) was
        # taken for an unknown option.
        self._negative_number_matcher = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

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


def load_targets(path: str) -> np.ndarray:
    """Read IK targets as an (N, 3) array from .npy (3×N or N×3) or .csv (rows x,y,z)."""
    p = Path(path)
    if not p.is_file():
        raise UsageError(f"targets file not found: {path}")
    try:
        if p.suffix.lower() == ".npy":
            arr = np.load(p, allow_pickle=False)
        else:
            rows = []
            header_allowed = True  # the first non-comment line may be a header such as "x,y,z"
            for lineno, line in enumerate(p.read_text().splitlines(), start=1):
                line = line.strip()
                if not line or line.startswith("#"):
                    continue
                cells = [c.strip() for c in line.replace(";", ",").split(",")]
                try:
                    values = [float(c) for c in cells]
                except ValueError:
                    values = None
                first, header_allowed = header_allowed, False
                if values is None and first:
                    continue
                # Per row, or 3 rows of 2 numbers would pass as a 2×3 array after transposing.
                if values is None or len(values) != 3:
                    raise UsageError(f"{path}: line {lineno} is not three numbers: {line!r}")
                rows.append(values)
            arr = np.array(rows, dtype=float) if rows else np.zeros((0, 3))
    except UsageError:
        raise
    except Exception as exc:
        raise UsageError(f"could not read targets file {path}: {exc}") from None
    arr = np.asarray(arr, dtype=float)
    if arr.ndim != 2 or 3 not in arr.shape:
        raise UsageError(f"{path}: targets must be 3×N or N×3, got shape {arr.shape}")
    if arr.shape[1] != 3:
        arr = arr.T
    elif arr.shape == (3, 3) and p.suffix.lower() == ".npy":
        # 3×N and N×3 cannot be told apart here: say which reading was taken.
        print(f"kuka-lab: note: {path} is 3×3; read as 3 targets, one per row (save its transpose "
              "for one target per column)", file=sys.stderr)
    if arr.shape[0] == 0:
        raise UsageError(f"{path}: no targets in file")
    bad = np.where(~np.all(np.isfinite(arr), axis=1))[0]
    if bad.size:
        raise UsageError(f"{path}: target {int(bad[0])} is not finite: {arr[bad[0]].tolist()}")
    return arr


def _robot(name: str):
    from .robot import RobotLoadError, load_robot

    try:
        return load_robot(name)
    except RobotLoadError as exc:
        raise UsageError(str(exc)) from None


def cmd_fk(args: argparse.Namespace) -> int:
    robot = _robot(args.robot)
    q = _floats(args.q, "joint angles", robot.nq)
    pos, rot = robot.fk(q)
    out = {"position": pos.tolist(), "rotation": rot.tolist()}
    if args.json:
        print(json.dumps(out))
    else:
        print("position [m]: " + " ".join(f"{v:.6f}" for v in pos))
        print("rotation:\n" + "\n".join("  " + " ".join(f"{v:+.6f}" for v in row) for row in rot))
    return 0


def cmd_ik(args: argparse.Namespace) -> int:
    from .ik import solve_ik

    robot = _robot(args.robot)
    if args.targets and args.xyz:
        raise UsageError("give either X Y Z or --targets FILE, not both")
    if args.targets:
        targets = load_targets(args.targets)
    elif args.xyz:
        targets = _floats(args.xyz, "target X Y Z", 3)[None, :]
    else:
        raise UsageError("give a target X Y Z or --targets FILE")
    if not (math.isfinite(args.tol) and args.tol > 0):
        raise UsageError(f"--tol must be a positive number of metres, got {args.tol}")
    if not (math.isfinite(args.step) and args.step > 0):
        raise UsageError(f"--step must be positive, got {args.step}")
    if args.max_iters < 1:
        raise UsageError(f"--max-iters must be at least 1, got {args.max_iters}")
    posture = _floats(args.posture, "--posture", robot.nq)
    q_init = _floats(args.q_init, "--q-init", robot.nq)
    results = [solve_ik(robot, t, q_init=q_init, tol=args.tol, step=args.step, max_iters=args.max_iters,
                        posture=posture).to_json() for t in targets]
    if args.json:
        print(json.dumps(results if args.targets else results[0]))
    else:
        for r in results:
            status = "reached" if r["success"] else "UNREACHABLE, closest"
            print(f"target {_fmt(r['target'])}: {status} {_fmt(r['closest'])}  error {r['error'] * 1e3:.3f} mm  "
                  f"({r['iterations']} it, {r['time_ms']:.2f} ms)\n  q = {_fmt(r['q'])}")
        if args.targets:
            n_ok = sum(r["success"] for r in results)
            print(f"{n_ok}/{len(results)} targets reachable within {args.tol * 1e3:g} mm")
    return 0


def _fmt(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.4f}" for x in v) + "]"


def build_parser() -> argparse.ArgumentParser:
    from .robot import ROBOTS

    p = _Parser(prog="kuka-lab", description="Interactive control experiments on a KUKA LBR iiwa 14.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    fk = sub.add_parser("fk", help="forward kinematics of the end effector")
    fk.add_argument("q", nargs="+", metavar="Q", help="joint angles [rad]")
    fk.add_argument("--robot", default="iiwa14", choices=list(ROBOTS))
    fk.add_argument("--json", action="store_true")
    fk.set_defaults(func=cmd_fk)

    ik = sub.add_parser("ik", help="position inverse kinematics (damped least squares)")
    ik.add_argument("xyz", nargs="*", metavar="X Y Z", help="target position [m]")
    ik.add_argument("--targets", metavar="FILE", help=".npy (3×N or N×3) or .csv with rows x,y,z")
    ik.add_argument("--posture", nargs="+", metavar="Q", help="null-space posture θ0 [rad]")
    ik.add_argument("--q-init", nargs="+", metavar="Q", help="initial joint angles (default: home, zeros)")
    ik.add_argument("--tol", type=float, default=1e-3, help="error threshold [m] (default 1e-3)")
    ik.add_argument("--step", type=float, default=1.0, help="step size α (default 1.0)")
    ik.add_argument("--max-iters", type=int, default=200, help="iterations per start (default 200)")
    ik.add_argument("--robot", default="iiwa14", choices=list(ROBOTS))
    ik.add_argument("--json", action="store_true")
    ik.set_defaults(func=cmd_ik)

    for register in _EXTRA_COMMANDS:
        register(sub)
    return p


def cmd_serve(args: argparse.Namespace) -> int:
    # Imported here: kuka_core never imports viser at import time (DESIGN.md).
    from app.server import PortInUse, serve

    from .user_controller import UserCodeError

    if not (0 <= args.port <= 65535):
        raise UsageError(f"--port must be 0…65535, got {args.port}")
    try:
        return serve(args.host, args.port, args.robot, args.run_seconds, controller_files=args.controller_file)
    except (PortInUse, UserCodeError) as exc:
        raise UsageError(str(exc)) from None


def _register_serve(sub: argparse._SubParsersAction) -> None:
    from .robot import ROBOTS

    sv = sub.add_parser("serve", help="start the browser dashboard")
    sv.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1, this machine only)")
    sv.add_argument("--port", type=int, default=8080)
    sv.add_argument("--robot", default="iiwa14", choices=list(ROBOTS))
    sv.add_argument("--controller-file", action="append", default=[], metavar="FILE.py[:NAME]",
                    help="your own controller file (repeatable): in the controller dropdown under its name, "
                         "reloaded when you save it")
    sv.add_argument("--run-seconds", type=float, default=None, help=argparse.SUPPRESS)  # tests and benchmarks
    sv.set_defaults(func=cmd_serve)


# Later subcommands (run, compare) register themselves here.
_EXTRA_COMMANDS: list[Callable[[argparse._SubParsersAction], None]] = [_register_serve]
_EXTRA_COMMANDS.append(lambda sub: __import__("kuka_core.cli_run", fromlist=["register"]).register(sub))


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args))
    except UsageError as exc:
        print(f"kuka-lab: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
