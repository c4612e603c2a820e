"""The rebuild sees every native source: scripts/_setup.sh's staleness key is setup.py's
`native_sources()`, and that list covers everything the extension is compiled from (no compile
needed: the #include graph of engine.cpp is read as text)."""

from __future__ import annotations

import re
import runpy
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
NATIVE = ROOT / "kuka_core" / "native"


def _setup_namespace(monkeypatch) -> dict:
    monkeypatch.chdir(ROOT)  # setup.py's paths are relative to the checkout, as pip runs it
    return runpy.run_path(str(ROOT / "setup.py"), run_name="kuka_sources")


def _included(path: Path, seen: set[Path]) -> set[Path]:
    """`path` and every local header it #includes "…", transitively."""
    if path in seen:
        return seen
    seen.add(path)
    for name in re.findall(r'^\s*#include\s+"([^"]+)"', path.read_text(), re.MULTILINE):
        _included((path.parent / name).resolve(), seen)
    return seen


def test_the_staleness_key_covers_every_file_engine_cpp_compiles_from(monkeypatch):
    key = {(ROOT / f).resolve() for f in _setup_namespace(monkeypatch)["native_sources"]()}
    compiled = _included((NATIVE / "engine.cpp").resolve(), set())
    assert len(compiled) >= 10  # engine.cpp, the simulator, the registry, each law's header, ...
    assert compiled <= key, sorted(str(p) for p in compiled - key)
    every_source = {p.resolve() for p in NATIVE.rglob("*") if p.suffix in (".cpp", ".hpp")}
    assert every_source <= key, sorted(str(p) for p in every_source - key)
    assert {ROOT / "setup.py", ROOT / "pyproject.toml"} <= key


def test_setup_py_compiles_and_depends_on_exactly_the_keyed_files(monkeypatch):
    ns = _setup_namespace(monkeypatch)
    exts = ns["_extensions"]()
    if not exts:  # (no pybind11/Pinocchio headers here: the list is still checked above)
        return
    (ext,) = exts
    built = {(ROOT / f).resolve() for f in [*ext.sources, *ext.depends]}
    # (setup.py and pyproject.toml are in `depends` too: a change of the build's flags rebuilds)
    key = {(ROOT / f).resolve() for f in ns["native_sources"]()}
    assert built == key


def test_setup_sh_reads_the_same_list_as_setup_py(monkeypatch):
    out = subprocess.run(["bash", "-c", ". scripts/_setup.sh && _kuka_sources"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout.split()
    assert out == _setup_namespace(monkeypatch)["native_sources"]()
    assert "kuka_core/native/controllers/pd.hpp" in out  # the header issue 17 found unkeyed
