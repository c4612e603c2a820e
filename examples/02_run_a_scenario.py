"""Run one scenario headless and read its metrics: the course's PD on the course's arm.

    python examples/02_run_a_scenario.py

A `Scenario` fully determines a run (same scenario ⇒ same log, bit for bit); `run_scenario`
simulates it and returns the log and the metrics (SI units, in the names).
"""

from __future__ import annotations

from kuka_core import Scenario, run_scenario


def main() -> dict:
    scenario = Scenario(robot="iiwa14-course", controller="pd", dt=1e-3, gains={"P": 100.0, "D": 2.0})
    result = run_scenario(scenario)
    m = result.metrics
    print(f"{scenario.controller} on {scenario.robot}: goal errors "
          + ", ".join(f"{e * 1e3:.3f} mm" for e in m["error_at_goal_m"])
          + f"; rms {m['rms_error_m'] * 1e3:.3f} mm; margin {m['max_stability_margin']:.3f}")
    print(f"{len(result.log)} ticks in {result.wall_s:.2f} s on the {result.runner.engine} engine")
    return m


if __name__ == "__main__":
    main()
