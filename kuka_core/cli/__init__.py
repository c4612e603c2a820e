"""The `kuka-lab` command line: fk, ik, run, compare, serve — one module per command.

Every refusal is one line on stderr and exit code 2 (`EXIT_CODES` lists them all);
`--json` output on stdout is always strict JSON (`strict_json`: no NaN/Infinity). Whatever
goes wrong after the input was accepted — stdout cannot be written, Ctrl-C, a numerical
warning — is also said in one line, never as a traceback. The reference is docs/cli.md.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import warnings
from typing import Sequence

from . import compare, fk, ik, run, serve
from ._common import (
    EXIT_CODES,
    EXIT_DIVERGED,
    EXIT_FAILED,
    EXIT_INTERRUPTED,
    EXIT_OK,
    EXIT_USAGE,
    Interrupted,
    OutputError,
    UsageError,
    _one_line,
    _Parser,
    _silence_stdout,
    _warning_summary,
    check_host,
    load_targets,
)


@functools.lru_cache(maxsize=1)
def build_parser() -> argparse.ArgumentParser:
    """The kuka-lab parser (built once: argparse parsers can be reused, and building one
    costs more than a whole fk)."""
    p = _Parser(prog="kuka-lab", description="Interactive control experiments on a KUKA LBR iiwa 14.",
                epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in (fk, ik, run, compare, serve):
        module.register(sub)
    return p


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


__all__ = ["EXIT_CODES", "EXIT_DIVERGED", "EXIT_FAILED", "EXIT_INTERRUPTED", "EXIT_OK", "EXIT_USAGE", "Interrupted",
           "OutputError", "UsageError", "build_parser", "check_host", "load_targets", "main"]
