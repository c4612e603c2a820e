"""docs/cli.md is the CLI's own help: each command's block is what `kuka-lab CMD -h` prints
(argparse wraps at $COLUMNS; the file is written at 100), so an option cannot go undocumented."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from kuka_core.cli import main

CLI_MD = Path(__file__).resolve().parents[1] / "docs" / "cli.md"


@pytest.mark.parametrize("command", ["fk", "ik", "run", "compare", "report", "sweep", "serve"])
def test_each_command_s_help_in_docs_cli_md_is_the_live_help(command, capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "100")
    with pytest.raises(SystemExit) as exc:
        main([command, "-h"])
    assert exc.value.code == 0
    live = capsys.readouterr().out
    block = re.search(rf"## kuka-lab {command}\n\n```\n(.*?)```", CLI_MD.read_text(), re.DOTALL)
    assert block is not None, f"docs/cli.md has no block for kuka-lab {command}"
    assert block.group(1).strip() == live.strip(), f"docs/cli.md's kuka-lab {command} block is stale"
