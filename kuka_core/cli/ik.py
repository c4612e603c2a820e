"""`kuka-lab ik X Y Z | --targets FILE [options]`: position IK (damped least squares)."""

from __future__ import annotations

import argparse
import math

from ..targets import far_coordinate, far_sentence
from ._common import (
    EXIT_OK,
    MAX_IK_STEP,
    Interrupted,
    UsageError,
    _floats,
    _fmt,
    _joint_vector,
    _robot,
    command,
    emit,
    emit_json,
    load_targets,
)


def cmd_ik(args: argparse.Namespace) -> int:
    from .. import progress
    from ..ik import solve_ik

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
        far = far_coordinate(targets[0])
        if far is not None:
            raise UsageError(f"target X Y Z: {far_sentence(far, 'targets')}")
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


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `ik` to the kuka-lab parser."""
    from ..robot import ROBOTS

    ik = command(sub, "ik", help="position inverse kinematics (damped least squares)")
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
