"""Model mismatch: computed torque on the motor-loaded iiwa14 with a wrong model of it.

    python examples/06_model_mismatch.py

The plant has the motors' rotor inertia (3.4 kg·m² per big joint); the controller computes
τ = M(q)(θ̈d + Kp e + Kd ė) + h with M from the plant, from the links only, or from the
course's inertias (`controller_model`). A wrong M is a gain error per joint: tracking
degrades by orders of magnitude.
"""

from __future__ import annotations

from kuka_core import Scenario, run_scenario


def main() -> dict[str, float]:
    out = {}
    for model in ("plant", "links_only", "course"):
        m = run_scenario(Scenario(robot="iiwa14", controller="computed_torque", dt=1e-3,
                                  controller_model=model)).metrics
        out[model] = m["rms_error_m"]
        print(f"controller's model {model:<11}: rms error {m['rms_error_m'] * 1e3:8.3f} mm, "
              f"max {m['max_error_m'] * 1e3:8.3f} mm")
    return out


if __name__ == "__main__":
    main()
