"""Your own controller: a file with the course's signature, run like a built-in.

    python examples/04_your_own_controller.py
    # the same from the shell:
    kuka-lab run --controller examples/controllers/pd.py --robot iiwa14-course --dt 0.001

`examples/controllers/pd.py` is `controller(t, q, dq, ref, gains)` with GAINS; it gives the
built-in PD's log to rounding (here compared on the joint torques).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from kuka_core import Scenario, UserCode, run_scenario

HERE = Path(__file__).resolve().parent


def main() -> float:
    code = UserCode.from_file(str(HERE / "controllers" / "pd.py"))  # you name the file: consent to run it
    common = {"robot": "iiwa14-course", "dt": 1e-3, "hold_time": 1.0}
    mine = run_scenario(Scenario(controller=code.label, user_code=[code], **common))
    builtin = run_scenario(Scenario(controller="pd", gains={"P": 100.0, "D": 2.0}, **common))
    diff = float(np.max(np.abs(mine.log.column("tau") - builtin.log.column("tau"))))
    print(f"{code.label}: rms error {mine.metrics['rms_error_m'] * 1e3:.3f} mm on the {mine.runner.engine} engine; "
          f"largest torque difference to the built-in pd: {diff:.1e} N·m")
    return diff


if __name__ == "__main__":
    main()
