"""Benchmark the written-out chain dynamics (kuka_core/native/chain.hpp) against Pinocchio.

The fused tick's ABA and g(q) for a chain of RX/RY/RZ joints, timed in C++ against
`pinocchio::aba` and `pinocchio::computeGeneralizedGravity` on the same model: the arms are
written out of `kuka_core.robot.load_robot` (joint placements, inertias, armature, gravity)
into `arms.inc`, and `bench/chain/main.cpp` is compiled with the engine's flags (setup.py:
-O3, the same Pinocchio and Eigen headers) and run. Prints, per arm, the worst relative
difference over 200 random states and µs per call (200 000 calls on 64 states, three times).
Needs a C++ compiler, and the headers of the `libpinocchio` and `cmeel-eigen` wheels (as the
build of the engine; `pip install cmeel-eigen` if Eigen is missing). ~40 s to compile.

    python bench/bench_chain.py [--arms iiwa14,ur5,z1]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

from kuka_core.robot import load_robot

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def include_dir() -> Path:
    """`<site>/cmeel.prefix/include` holding pinocchio and eigen3 (setup.py's _find_include)."""
    for d in [*sys.path, sysconfig.get_paths()["purelib"]]:
        inc = Path(d or ".") / "cmeel.prefix" / "include"
        if (inc / "pinocchio").is_dir() and (inc / "eigen3" / "Eigen").is_dir():
            return inc
    raise SystemExit("bench_chain: Pinocchio or Eigen headers not found (pip install cmeel-eigen)")


def arm_source(name: str) -> str:
    """A C++ function make_<name>() building the arm's model with kuka::build_model."""
    m = load_robot(name, with_visuals=False).model
    n = m.njoints - 1
    ident = name.replace("-", "_")
    out = [f"static Model make_{ident}() {{",
           "  std::vector<int> par; std::vector<std::string> types; std::vector<Mat> rots, inert;",
           f"  Mat tr({n}, 3), lev({n}, 3), axes = Mat::Zero({n}, 3); Vec mass({n}), arm({n}), grav(3);"]
    for i in range(1, m.njoints):
        pl, inertia = m.jointPlacements[i], m.inertias[i]
        out += [f"  par.push_back({m.parents[i]}); types.push_back(\"{m.joints[i].shortname()}\");",
                "  { Mat R(3, 3); R << " + ", ".join(repr(float(x)) for x in pl.rotation.flatten()) + "; rots.push_back(R); }",
                f"  tr.row({i - 1}) << " + ", ".join(repr(float(x)) for x in pl.translation) + ";",
                f"  lev.row({i - 1}) << " + ", ".join(repr(float(x)) for x in inertia.lever) + ";",
                f"  mass[{i - 1}] = {float(inertia.mass)!r};",
                "  { Mat J(3, 3); J << " + ", ".join(repr(float(x)) for x in inertia.inertia.flatten()) + "; inert.push_back(J); }",
                f"  arm[{i - 1}] = {float(m.armature[i - 1])!r};"]
    out += ["  grav << " + ", ".join(repr(float(x)) for x in m.gravity.linear) + ";",
            "  return build_model(par, types, axes, rots, tr, mass, lev, inert, arm, grav);", "}"]
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", default="iiwa14,ur5,z1", help="comma list of bundled arms")
    args = ap.parse_args()
    arms = args.arms.split(",")
    inc = include_dir()
    with tempfile.TemporaryDirectory(prefix="bench-chain-") as tmp:
        t = Path(tmp)
        calls = " ".join(f'check("{a}", make_{a.replace("-", "_")}());' for a in arms)
        (t / "arms.inc").write_text("\n".join(arm_source(a) for a in arms) + f"\n#define ARMS {calls}\n")
        exe = t / "bench_chain"
        flags = ["-std=c++17", "-O3", "-DNDEBUG", "-DBOOST_MPL_LIMIT_LIST_SIZE=30", "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30",
                 "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "-DBOOST_FUSION_INVOKE_MAX_ARITY=12",
                 "-Wno-deprecated-declarations"]
        cxx = os.environ.get("CXX", "g++")
        cmd = [cxx, *flags, f"-I{inc}", f"-I{inc / 'eigen3'}", f"-I{ROOT / 'kuka_core' / 'native'}", f"-I{t}",
               str(HERE / "chain" / "main.cpp"), "-o", str(exe)]
        print(f"compiling with {cxx} -O3 (~40 s) ...", flush=True)
        subprocess.run(cmd, check=True)
        print(f"load average {[round(v, 2) for v in os.getloadavg()]} on {os.cpu_count()} CPUs", flush=True)
        subprocess.run([str(exe)], check=True)


if __name__ == "__main__":
    main()
