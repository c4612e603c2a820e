"""docs/cli.md is the CLI's own help: each command's block is what `kuka-lab CMD -h` prints
(argparse wraps at $COLUMNS; the file is written at 100), so an option cannot go undocumented."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

from kuka_core.cli import build_parser, main

CLI_MD = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


def _commands() -> list[str]:
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return list(sub.choices)


@pytest.mark.parametrize("command", _commands())
def test_each_command_s_help_in_docs_cli_md_is_the_live_help(command, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit) as exc:
        main([command, "-h"])
    assert exc.value.code == 0
    live = capsys.readouterr().out
    block = re.search(rf"## kuka-lab {command}\n\n```\n(.*?)```", CLI_MD.read_text(), re.DOTALL)
    assert block is not None, f"docs/cli.md has no block for kuka-lab {command}: run `python scripts/gen_cli_docs.py`"
    assert block.group(1).strip() == live.strip(), (
        f"docs/cli.md's kuka-lab {command} block is stale: run `python scripts/gen_cli_docs.py` to regenerate it")
