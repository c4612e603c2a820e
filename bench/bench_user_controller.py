"""Speed of a user's controller file against the built-in law, measured side by side.

    python bench/bench_user_controller.py [--repeats 5] [--seconds 60]

The same 60 s PD task on iiwa14-course at 1 kHz (60 000 ticks, logging on), three ways:
  builtin-native   the compiled `pd` (C++ law, C++ loop)
  file-native      examples/controllers/pd.py called once per tick from the compiled loop
  file-python      the same file on the Python engine (`--engine python`)
  file-native-cli  the same as file-native under the CLI's guards (`run --controller FILE`):
                   the call watchdog (`watchdog.CallWatchdog`, 1 s) and prints sent to stderr
Times are `sim_wall_s` (the simulation loop, not the process start-up); the script prints
the median of each and the two ratios the own-controller issue targets:
file-native / builtin-native ≤ 2.5, file-python / file-native ≥ 2; then the guards' cost per
call (the issue's target ≤ 1 µs), two ways: (file-native-cli − file-native) per tick, and a
call through `CallWatchdog.guard` against a plain call of a trivial function (timeit, best of
7 × 1e6 calls: the guard returns a Python function itself, so this is 0 by construction
unless that changes).
"""

from __future__ import annotations

import argparse
import os
import statistics
import timeit
from pathlib import Path

from kuka_core import Runner, Scenario
from kuka_core.cli._task import user_code_guard
from kuka_core.user_controller import UserCode
from kuka_core.watchdog import DEFAULT_CALL_TIMEOUT_S, CallWatchdog

ROOT = Path(__file__).resolve().parents[1]


def loop_seconds(scenario: Scenario, cli_guards: bool = False) -> float:
    if not cli_guards:
        return Runner(scenario).run().wall_s
    with user_code_guard(CallWatchdog(DEFAULT_CALL_TIMEOUT_S)):
        return Runner(scenario).run().wall_s


def guard_overhead_ns() -> tuple[float, float]:
    """(plain call, guarded call) of a 3-argument no-op [ns per call], best of 7 × 1e6."""
    def law(t: float, q: object, dq: object) -> None:
        return None

    guarded = CallWatchdog().guard(law)
    plain = min(timeit.repeat(lambda: law(0.0, None, None), number=1_000_000, repeat=7))
    wrapped = min(timeit.repeat(lambda: guarded(0.0, None, None), number=1_000_000, repeat=7))
    return plain * 1e3, wrapped * 1e3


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
        "file-native-cli": Scenario(controller=code.label, user_code=[code], engine="native", **common),
    }
    times: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(args.repeats):  # interleaved, so load changes hit every case alike
        for name, scenario in cases.items():
            times[name].append(loop_seconds(scenario, cli_guards=name.endswith("-cli")))
    ticks = int(round(args.seconds / 1e-3))
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {args.repeats} repeats, {ticks} ticks")
    for name, t in med.items():
        print(f"  {name:<15} {t:7.3f} s  ({t / ticks * 1e6:5.1f} µs/tick)  runs: "
              + ", ".join(f"{x:.3f}" for x in times[name]))
    print(f"file-native / builtin-native = {med['file-native'] / med['builtin-native']:.2f}  (target ≤ 2.5)")
    print(f"file-python / file-native    = {med['file-python'] / med['file-native']:.2f}  (target ≥ 2)")
    print(f"CLI guards per call (file-native-cli − file-native): "
          f"{(med['file-native-cli'] - med['file-native']) / ticks * 1e9:+.0f} ns (the run-to-run noise is larger)")
    plain, wrapped = guard_overhead_ns()
    print(f"guard wrapper alone: plain call {plain:.0f} ns, guarded {wrapped:.0f} ns, overhead {wrapped - plain:.0f} ns "
          f"per call (target ≤ 1000 ns)")


if __name__ == "__main__":
    main()
