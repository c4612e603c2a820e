#!/usr/bin/env python
"""Regenerate docs/cli.md's command blocks from the live help: `python scripts/gen_cli_docs.py`.

Each "## kuka-lab CMD" section's code block is what `kuka-lab CMD -h` prints at 100 columns
(argparse wraps at $COLUMNS), one section per command of the parser, in its order; the prose
above the first section is kept as written. tests/test_docs.py checks the file against the
same help and says to run this script when they differ. `--check` only reports (exit 1 if stale).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CLI_MD = ROOT / "docs" / "cli.md"
COLUMNS = "100"


def commands() -> list[str]:
    """The CLI's commands, from its parser (the one list: a new command gets a section)."""
    from kuka_core.cli import build_parser

    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


def live_help(command: str) -> str:
    """`kuka-lab COMMAND -h` as printed at 100 columns."""
    from kuka_core.cli import main

    os.environ["COLUMNS"] = COLUMNS
    out = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.suppress(SystemExit):
        main([command, "-h"])
    return out.getvalue().strip()


def render(current: str) -> str:
    """docs/cli.md with every command block regenerated (the introduction kept)."""
    intro = current.split("\n## kuka-lab ", 1)[0].rstrip() + "\n"
    sections = [f"\n## kuka-lab {c}\n\n```\n{live_help(c)}\n```\n" for c in commands()]
    return intro + "".join(sections)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--check", action="store_true", help="only say whether docs/cli.md is current (exit 1 if not)")
    args = p.parse_args(argv)
    current = CLI_MD.read_text()
    new = render(current)
    if args.check:
        print("docs/cli.md is current" if new == current else "docs/cli.md is stale: run python scripts/gen_cli_docs.py")
        return 0 if new == current else 1
    if new != current:
        CLI_MD.write_text(new)
        print(f"wrote {CLI_MD.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
