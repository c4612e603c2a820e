"""`kuka-lab serve [--host] [--port] [--robot]`: the browser dashboard (binds 127.0.0.1)."""

from __future__ import annotations

import argparse

from ._common import EXIT_CODES, UsageError, check_host


def cmd_serve(args: argparse.Namespace) -> int:
    # Imported here: kuka_core never imports viser at import time (docs/architecture.md).
    from kuka_lab_app.server import PortInUse, serve

    from ..runs import RunFileError
    from ..user_controller import UserCodeError

    if not (0 <= args.port <= 65535):
        raise UsageError(f"--port must be 0…65535, got {args.port}")
    check_host(args.host)
    try:
        return serve(args.host, args.port, args.robot, args.run_seconds, controller_files=args.controller_file,
                     open_paths=args.open)
    except (PortInUse, UserCodeError, RunFileError) as exc:
        raise UsageError(str(exc)) from None


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `serve` to the kuka-lab parser."""
    from ..robot import ROBOTS

    sv = sub.add_parser("serve", help="start the browser dashboard", epilog=EXIT_CODES,
                        formatter_class=argparse.RawDescriptionHelpFormatter)
    sv.add_argument("--host", default="127.0.0.1", help="interface to bind (default 127.0.0.1, this machine only)")
    sv.add_argument("--port", type=int, default=8080, help="the port to serve on (default 8080)")
    sv.add_argument("--robot", default="iiwa14", choices=list(ROBOTS))
    sv.add_argument("--controller-file", action="append", default=[], metavar="FILE.py[:NAME]",
                    help="your own controller file (repeatable): in the controller dropdown under its name, "
                         "reloaded when you save it")
    sv.add_argument("--open", action="append", default=[], metavar="PATH",
                    help="a recorded run to replay (repeatable): an exported zip, a run folder from run --out, or "
                         "a session file with its log beside it; or a sweep's folder from sweep --out (its "
                         "heatmap, a cell's gains loaded into the live controller); recognised by content; "
                         "nothing is re-simulated")
    sv.add_argument("--run-seconds", type=float, default=None, help=argparse.SUPPRESS)  # tests and benchmarks
    sv.set_defaults(func=cmd_serve)
