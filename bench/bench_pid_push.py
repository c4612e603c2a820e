"""pid against pd under a 100 N push: the steady error each leaves (issue 17's figure).

    .venv/bin/python bench/bench_pid_push.py [--robot iiwa14] [--force 100] [--engine auto]

iiwa14 (rotor inertia on) with each law's default gains and the robot's default goals at
1 ms; from t = 10.5 s (0.5 s after the second goal is due) a constant push along +y at the
ee until t = 16 s. Printed: ‖x − goal 2‖ averaged over the last second of the push [mm],
its maximum during the push [mm], and the run's largest growth rate [1/s]. Not a test (no
assertion); tests/test_pid.py holds the same scenario to bounds.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from kuka_core import Runner, Scenario, make_event
from kuka_core.robot import ROBOTS


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--robot", default="iiwa14")
    p.add_argument("--force", type=float, default=100.0, help="push along +y [N]")
    p.add_argument("--engine", default="auto", choices=["auto", "native", "python"])
    args = p.parse_args()
    goal = np.asarray(ROBOTS[args.robot].goals[-1], dtype=float)
    print(f"{args.robot}, {args.force:g} N along +y from t = 10.5 s, engine {args.engine}")
    for name in ("pd", "pid"):
        scenario = Scenario(controller=name, robot=args.robot, dt=1e-3, hold_time=6.0, engine=args.engine,
                            events=[make_event(10_500, "force", {"force": [0.0, args.force, 0.0]})])
        t0 = time.perf_counter()
        runner = Runner(scenario)
        result = runner.run()
        t, x = runner.log.column("t"), runner.log.column("x")
        err = np.linalg.norm(x - goal, axis=1)
        steady, pushed = err[t >= t[-1] - 1.0].mean(), err[t >= 10.5].max()
        growth = result.metrics["max_growth_rate_per_s"]  # (None for a law without state)
        print(f"  {name:4s} steady error {steady * 1e3:8.4f} mm · max during push {pushed * 1e3:8.3f} mm · "
              f"max growth rate {'—' if growth is None else f'{growth:.3g} /s'} · "
              f"engine {runner.engine} · {time.perf_counter() - t0:.1f} s wall")


if __name__ == "__main__":
    main()
