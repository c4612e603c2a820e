"""Speed of a user's controller file against the built-in law, measured side by side.

    python bench/bench_user_controller.py [--repeats 5] [--seconds 60]

The same 60 s PD task on iiwa14-course at 1 kHz (60 000 ticks, logging on), three ways:
  builtin-native   the compiled `pd` (C++ law, C++ loop)
  file-native      examples/controllers/pd.py called once per tick from the compiled loop
  file-python      the same file on the Python engine (`--engine python`)
Times are `sim_wall_s` (the simulation loop, not the process start-up); the script prints
the median of each and the two ratios the own-controller issue targets:
file-native / builtin-native ≤ 2.5, file-python / file-native ≥ 2.
"""

from __future__ import annotations

import argparse
import os
import statistics
from pathlib import Path

from kuka_core import Runner, Scenario
from kuka_core.user_controller import UserCode

ROOT = Path(__file__).resolve().parents[1]


def loop_seconds(scenario: Scenario) -> float:
    return Runner(scenario).run().wall_s


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=60.0)
    args = ap.parse_args()
    code = UserCode.from_file(str(ROOT / "examples" / "controllers" / "pd.py"))
    common = {"robot": "iiwa14-course", "dt": 1e-3, "duration": args.seconds}
    cases = {
        "builtin-native": Scenario(controller="pd", gains={"P": 100.0, "D": 2.0}, engine="native", **common),
        "file-native": Scenario(controller=code.label, user_code=[code], engine="native", **common),
        "file-python": Scenario(controller=code.label, user_code=[code], engine="python", **common),
    }
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):  # interleaved, so load changes hit every case alike
        for name, scenario in cases.items():
            times[name].append(loop_seconds(scenario))
    ticks = int(round(args.seconds / 1e-3))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {args.repeats} repeats, {ticks} ticks")
    for name, t in med.items():
        print(f"  {name:<15} {t:7.3f} s  ({t / ticks * 1e6:5.1f} µs/tick)  runs: "
              + ", ".join(f"{x:.3f}" for x in times[name]))
    print(f"file-native / builtin-native = {med['file-native'] / med['builtin-native']:.2f}  (target ≤ 2.5)")
    print(f"file-python / file-native    = {med['file-python'] / med['file-native']:.2f}  (target ≥ 2)")


if __name__ == "__main__":
    main()
