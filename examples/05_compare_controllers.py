"""Every controller on the same task, one table: what `kuka-lab compare` prints.

    python examples/05_compare_controllers.py [--no-rotor-inertia]

On the iiwa14 with its motors' rotor inertia (the default) every default controller reaches
both goals within 0.2 mm at 1 kHz.
"""

from __future__ import annotations

import sys

from kuka_core import Scenario, run_scenario

CONTROLLERS = ["pd", "rrc", "impedance", "computed_torque", "osc"]


def main(rotor_inertia: bool = True) -> dict[str, dict]:
    out = {}
    print(f"{'controller':<16} {'goal 1 mm':>9} {'goal 2 mm':>9} {'rms mm':>8} {'margin':>7}")
    for name in CONTROLLERS:
        m = run_scenario(Scenario(robot="iiwa14", controller=name, dt=1e-3, rotor_inertia=rotor_inertia)).metrics
        out[name] = m
        g1, g2 = (e * 1e3 for e in m["error_at_goal_m"])
        print(f"{name:<16} {g1:9.3f} {g2:9.3f} {m['rms_error_m'] * 1e3:8.3f} {m['max_stability_margin']:7.3f}")
    return out


if __name__ == "__main__":
    main(rotor_inertia="--no-rotor-inertia" not in sys.argv)
