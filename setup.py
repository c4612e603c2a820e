"""Build of kuka-lab's optional compiled control tick (`kuka_core.native._engine`).

Everything else is in pyproject.toml. The extension is header-only against Pinocchio
(headers from the `libpinocchio` wheel, Eigen from `cmeel-eigen`, pybind11): nothing links
against the pin wheel's libraries, so any pin at run time works with it. It is optional: if
it does not compile, kuka-lab still installs and runs every experiment on the Python engine
(slower; `kuka-lab info` / `kuka_core.native.available()` say which is in use).
Set KUKA_LAB_NO_NATIVE=1 to skip it.
"""

from __future__ import annotations

import os
import sys
import sysconfig
from pathlib import Path

NATIVE_ROOT = Path("kuka_core/native")


def native_sources() -> list[str]:
    """Every file the compiled engine is built from, the one list: the extension's sources
    and `depends` (every .cpp and .hpp under kuka_core/native) plus this file and
    pyproject.toml (the build's flags and pins). scripts/_setup.sh calls it to decide whether
    the editable install is stale (`python setup.py` is not run for that: `native_sources`
    is read with runpy, which leaves `setup()` uncalled), and tests/test_native_sources.py
    checks that it covers everything engine.cpp includes."""
    native = sorted(str(p) for p in NATIVE_ROOT.rglob("*") if p.suffix in (".cpp", ".hpp"))
    return [*native, "setup.py", "pyproject.toml"]


def _find_include(sub: str) -> str | None:
    """The first `<site dir>/cmeel.prefix/include/<sub>` on this interpreter's paths."""
    dirs = [*sys.path, sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    for d in dirs:
        inc = Path(d or ".") / "cmeel.prefix" / "include"
        if (inc / sub).is_dir():
            return str(inc)
    return None


def _extensions() -> list:
    if os.environ.get("KUKA_LAB_NO_NATIVE"):
        return []
    try:
        from pybind11.setup_helpers import Pybind11Extension
    except ImportError:
        print("kuka-lab: pybind11 missing, building without the native engine", file=sys.stderr)
        return []
    pinocchio_inc = _find_include("pinocchio")
    eigen_inc = _find_include("eigen3/Eigen")
    if pinocchio_inc is None or eigen_inc is None:
        print("kuka-lab: Pinocchio or Eigen headers not found, building without the native engine",
              file=sys.stderr)
        return []
    # One translation unit; the laws, the simulator etc. are headers beside it (engine.cpp
    # lists them). `depends` makes a header change rebuild it (setuptools compares mtimes),
    # and MANIFEST.in puts the headers into the sdist the wheel is built from.
    engine = str(NATIVE_ROOT / "engine.cpp")
    ext = Pybind11Extension(
        "kuka_core.native._engine",
        [engine],
        depends=[f for f in native_sources() if f != engine],
        include_dirs=[pinocchio_inc, str(Path(eigen_inc) / "eigen3")],
        define_macros=[("NDEBUG", "1"), ("BOOST_MPL_LIMIT_LIST_SIZE", "30"), ("BOOST_MPL_LIMIT_VECTOR_SIZE", "30"),
                       ("BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", None), ("BOOST_FUSION_INVOKE_MAX_ARITY", "12")],
        extra_compile_args=["-O3", "-Wno-deprecated-declarations"],  # (-O3: 7 % off a tick, same bits as -O2)
        cxx_std=17,
    )
    ext.optional = True  # a compile error leaves the Python engine, not a failed install
    return [ext]


if __name__ == "__main__":  # (pip's setuptools backend runs this file as __main__ too)
    from setuptools import setup

    setup(ext_modules=_extensions())
