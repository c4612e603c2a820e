"""The `kuka-lab` command line: fk, ik, run, compare, report, sweep, serve — one module per command.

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
from collections.abc import Sequence
from pathlib import Path

from . import compare, fk, ik, report, run, serve, sweep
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


def engine_line() -> str:
    """One line saying which engine runs the simulations and why (pip hides build output)."""
    from .. import native

    if native.available():
        return "kuka-lab: engine: native (the compiled tick, kuka_core/native/engine.cpp)"
    return (f"kuka-lab: engine: python (the native engine is not built: {native.IMPORT_ERROR}; every run works, "
            "about 4× slower; reinstall with a C++ compiler to build it)")


def _note_engine_once() -> None:
    """Where the native engine is missing, say so on the first command after an install
    (a marker in the user's cache folder); where it is built, stay silent."""
    from .. import __version__, native

    if native.available():
        return
    cache = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "kuka-lab"
    marker = cache / f"engine-noted-{__version__}"
    try:
        if marker.exists():
            return
        cache.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except OSError:
        pass  # a read-only home: say it every time rather than never
    print(engine_line(), file=sys.stderr)


class _VersionAction(argparse.Action):
    def __call__(self, parser, namespace, values, option_string=None):  # type: ignore[no-untyped-def]
        from .. import __version__

        print(f"kuka-lab {__version__}")
        print(engine_line(), file=sys.stderr)
        parser.exit(0)


@functools.lru_cache(maxsize=1)
def build_parser() -> argparse.ArgumentParser:
    """The kuka-lab parser (built once: argparse parsers can be reused, and building one
    costs more than a whole fk)."""
    p = _Parser(prog="kuka-lab", description="Interactive control experiments on a KUKA LBR iiwa 14.",
                epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--version", action=_VersionAction, nargs=0, help="print the version (and, on stderr, the engine)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for module in (fk, ik, run, compare, report, sweep, serve):
        module.register(sub)
    return p


def _dispatch(args: argparse.Namespace) -> int:
    if args.command == "serve":  # long-lived: its warnings go to the server's log as they come
        return int(args.func(args))
    # Recorded (under the usual filters) and said once: a raw numpy warning is two lines of
    # source and a path, and would break "one line" on stderr.
    with warnings.catch_warnings(record=True) as caught:
        try:
            code = int(args.func(args))
        except SystemExit as exc:  # sys.exit() from code the user gave that no narrower handler saw
            print(f"kuka-lab: error: sys.exit({exc.code!r}) was called during the command (by your controller's "
                  "code?); it did not finish", file=sys.stderr)
            code = EXIT_DIVERGED
    if caught:
        print(_warning_summary(caught), file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run one kuka-lab command; returns the exit code (see `EXIT_CODES`)."""
    try:
        _note_engine_once()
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
