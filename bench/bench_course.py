"""kuka_lab.course's simulate_robot against the course's own loop, side by side.

    python bench/bench_course.py [--repeats 5] [--seconds 10] [--realtime]

The course's example PD controller (globals recording every call, np.diag(P) @ …, (7, 1)
columns), T = 10 s at 1 ms (10 001 calls), three ways, interleaved:
  course-loop      the course's simulate_robot with its sleep and display removed: Pinocchio's
                   ABA + semi-implicit Euler in Python, g(q) by rnea(q, 0, 0)
  simulate_robot   kuka_lab.course.simulate_robot at speed 0 (the compiled loop, per-tick callback)
  pd.py            examples/controllers/pd.py on the same robot through `kuka-lab run`'s path
                   (Runner on the compiled engine), for the time per tick outside the user's function

"outside the user's function" = (wall of the run − the time spent inside the user's function,
measured by wrapping it with perf_counter) / ticks. Targets (issue 19): simulate_robot ≤ the
course loop; its per-tick overhead ≤ 1.5 × pd.py's. `--realtime` also times one real-time
run (target: 10.0 ± 0.2 s wall for 10 s).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from kuka_core import Runner, Scenario
from kuka_core.robot import MODELS_DIR
from kuka_core.user_controller import UserCode

ROOT = Path(__file__).resolve().parents[1]
DT = 0.001


def course_pd(n: int) -> tuple[Callable[..., Any], dict[str, Any]]:
    """The course's example PD, notebook style: module-like globals recording every call."""
    g: dict[str, Any] = {"ind": 0, "save_q": np.zeros((7, n)), "save_t": np.zeros(n)}
    P = np.full(7, 100.0)
    D = np.full(7, 2.0)
    q_des = np.array([[0.5], [0.7], [-0.4], [-1.2], [0.3], [0.6], [0.2]])
    save_q, save_t = g["save_q"], g["save_t"]

    def robot_controller(t: float, joint_positions: np.ndarray, joint_velocities: np.ndarray) -> np.ndarray:
        ind = g["ind"]
        save_q[:, ind] = joint_positions[:, 0]
        save_t[ind] = t
        g["ind"] = ind + 1
        return np.diag(P) @ (q_des - joint_positions) - np.diag(D) @ joint_velocities

    return robot_controller, g


def course_loop(controller: Callable[..., Any], T: float) -> float:
    """The course's simulate_robot without its sleep and display; returns its wall time [s]."""
    model = pin.buildModelFromUrdf(str(MODELS_DIR / "course-iiwa.urdf"))
    data = model.createData()
    zeros = np.zeros([7, 1])
    start = time.perf_counter()
    t = 0.0
    q = np.zeros([7, 1])
    dq = np.zeros([7, 1])
    while t < T:
        tau = controller(t, q, dq)
        tau = tau + pin.rnea(model, data, q, zeros, zeros).reshape(7, 1)
        ddq = pin.aba(model, data, q, dq, tau).reshape(7, 1)
        dq = dq + DT * ddq
        q = q + DT * dq
        t += DT
    return time.perf_counter() - start


def timed(fn: Callable[..., Any], n_args: int = 3) -> tuple[Callable[..., Any], list[float]]:
    """`fn` with the time spent inside it summed into the returned list's one item [s]; the
    wrapper has `fn`'s arity (3 or 5: what simulate_robot and a file's check accept)."""
    inside = [0.0]
    clock = time.perf_counter

    def wrapper3(t: float, q: Any, dq: Any) -> Any:
        t0 = clock()
        out = fn(t, q, dq)
        inside[0] += clock() - t0
        return out

    def wrapper5(t: float, q: Any, dq: Any, ref: Any, gains: Any) -> Any:
        t0 = clock()
        out = fn(t, q, dq, ref, gains)
        inside[0] += clock() - t0
        return out

    wrapper = wrapper3 if n_args == 3 else wrapper5
    wrapper.__name__ = getattr(fn, "__name__", "controller")
    return wrapper, inside


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--realtime", action="store_true")
    args = ap.parse_args()
    os.environ["KUKA_LAB_SPEED"] = "0"
    from kuka_lab import course

    course.start_robot_visualizer()
    T = args.seconds
    n = course.course_ticks(T)
    pd_code = UserCode.from_file(str(ROOT / "examples" / "controllers" / "pd.py"))
    pd_scenario = Scenario(robot="iiwa14-course-exact", controller=pd_code.label, user_code=[pd_code], dt=DT,
                           duration=n * DT, saturate=False, joint_limits="ignore", engine="native")
    walls: dict[str, list[float]] = {"course-loop": [], "simulate_robot": [], "pd.py": []}
    outside: dict[str, list[float]] = {"simulate_robot": [], "pd.py": []}
    for _ in range(args.repeats):
        fn, _g = course_pd(n + 1)
        walls["course-loop"].append(course_loop(fn, T))
        fn, _g = course_pd(n + 1)
        t0 = time.perf_counter()
        course.simulate_robot(fn, T=T)
        walls["simulate_robot"].append(time.perf_counter() - t0)
        # The same run with the user's function timed from inside, for the per-tick overhead.
        fn, _g = course_pd(n + 1)
        wrapped, inside = timed(fn)
        t0 = time.perf_counter()
        course.simulate_robot(wrapped, T=T)
        outside["simulate_robot"].append((time.perf_counter() - t0 - inside[0]) / n)
        # pd.py through kuka-lab run's path (Runner.run: the loop only), its function timed the same way.
        runner = Runner(pd_scenario)
        real = runner.controller._invoke  # type: ignore[attr-defined]
        wrapped, inside = timed(real, 5)
        runner.controller._invoke = wrapped  # type: ignore[attr-defined]
        wall = runner.run().wall_s
        walls["pd.py"].append(wall)
        outside["pd.py"].append((wall - inside[0]) / n)
    med = {k: statistics.median(v) for k, v in walls.items()}
    over = {k: statistics.median(v) for k, v in outside.items()}
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores; {args.repeats} repeats; "
          f"T = {T:g} s, {n} ticks")
    for k, v in walls.items():
        print(f"  {k:<15} {med[k]:7.3f} s wall   runs: " + ", ".join(f"{x:.3f}" for x in v))
    print(f"simulate_robot / course loop = {med['simulate_robot'] / med['course-loop']:.2f}  (target ≤ 1)")
    print(f"per tick outside the user's function: simulate_robot {over['simulate_robot'] * 1e6:.2f} µs, "
          f"pd.py {over['pd.py'] * 1e6:.2f} µs, ratio {over['simulate_robot'] / over['pd.py']:.2f}  (target ≤ 1.5)")
    if args.realtime:
        fn, _g = course_pd(n + 1)
        t0 = time.perf_counter()
        course.simulate_robot(fn, T=T, speed=1.0)
        print(f"real time: {T:g} s simulated in {time.perf_counter() - t0:.3f} s wall  (target {T:g} ± 0.2 s)")
    course.stop()


if __name__ == "__main__":
    main()
