"""`kuka-lab fk Q1 … Qn [--robot] [--json]`: forward kinematics of the end effector."""

from __future__ import annotations

import argparse

from ._common import EXIT_OK, _floats, _robot, command, emit, emit_json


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


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `fk` to the kuka-lab parser."""
    from ..robot import ROBOTS

    fk = command(sub, "fk", help="forward kinematics of the end effector")
    fk.add_argument("q", nargs="+", metavar="Q", help="joint angles [rad]")
    fk.add_argument("--robot", default="iiwa14", choices=list(ROBOTS))
    fk.add_argument("--json", action="store_true")
    fk.set_defaults(func=cmd_fk)
