"""The project's modules import without cycles, imports inside functions included.

A cycle is how a layered package rots (files → session → report → export must stay one-way;
the cli package must not import back into the commands). The graph is read from the source
with `ast` (every `import`, at any depth, so a local import that dodges a cycle counts too)
and checked with the standard library's `graphlib`, which names the cycle it finds.
"""

from __future__ import annotations

import ast
import graphlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = {"kuka_core": ROOT / "kuka_core", "kuka_lab_app": ROOT / "app"}  # import name → folder


def _modules() -> dict[str, Path]:
    out = {}
    for name, folder in PACKAGES.items():
        for path in folder.rglob("*.py"):
            parts = [name, *path.relative_to(folder).with_suffix("").parts]
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _imports(module: str, path: Path, known: dict[str, Path]) -> set[str]:
    """The project modules `module` imports (the longest known prefix of each name)."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    names: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            # `from pkg import sub` imports the submodule; `from pkg import name`, the package.
            names += [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
    out = set()
    for name in names:
        while name and name not in known:
            name = name.rpartition(".")[0]
        if name and name != module:
            out.add(name)
    return out


def import_graph() -> dict[str, set[str]]:
    known = _modules()
    return {m: _imports(m, p, known) for m, p in known.items()}


def test_the_graph_sees_the_project_s_layers():
    graph = import_graph()
    assert len(graph) > 50  # both packages were found
    assert "kuka_core.files" in graph["kuka_core.session"]  # files → session → report → export
    assert "kuka_core.report" in graph["kuka_core.export"]
    assert "kuka_core.runner" in graph["kuka_lab_app.loop"]


def test_no_import_cycles():
    try:
        tuple(graphlib.TopologicalSorter(import_graph()).static_order())
    except graphlib.CycleError as exc:
        pytest.fail(f"import cycle: {' → '.join(exc.args[1])}")


def test_a_cycle_would_be_found():
    """The check itself: a two-module cycle is reported."""
    with pytest.raises(graphlib.CycleError):
        tuple(graphlib.TopologicalSorter({"a": {"b"}, "b": {"a"}}).static_order())
