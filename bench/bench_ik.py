"""Benchmark position IK on random reachable targets against the course's plain loop.

Targets are FK of uniformly random joint vectors inside the limits (fixed seed), so every
one is reachable. Both solvers start at home (q = 0, a singular pose) with tol 1e-4 m:

* `solve_ik`: kuka_core's damped least squares with limit clamping and seeded restarts.
* course loop: Δθ = pinv(J)(x_des − x), θ += Δθ, no damping, no clamping, ≤ 200 iterations.

    python bench/bench_ik.py [--n 500] [--seed 0] [--robot iiwa14] [--unreachable 30] [--json]

Issue targets for `solve_ik`: success ≥ 99.5 %, median solve time ≤ 1 ms.

`--unreachable N` adds N targets out of reach (1.2–1.6 m from the shoulder, above it): the null-space
IK the planner uses, against a long reference solve (3000 iterations × 41 starts), for
time, how much farther from the target its closest point is, and how far apart the two
closest points lie (they can differ along the sphere of equal distance).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass

import numpy as np

from kuka_core.ik import solve_ik, solve_ik_nullspace
from kuka_core.robot import Robot, load_robot

TOL_M = 1e-4
COURSE_MAX_ITERS = 200


@dataclass
class Trial:
    success: bool
    time_ms: float
    iterations: int
    within_limits: bool


def course_ik(robot: Robot, target: np.ndarray, q_init: np.ndarray, tol: float = TOL_M,
              max_iters: int = COURSE_MAX_ITERS) -> tuple[np.ndarray, bool, int]:
    """The course's loop: θ += pinv(J)(x_des − x) until ‖x_des − x‖ < tol; (θ, success, iterations)."""
    q = q_init.copy()
    for k in range(max_iters + 1):
        x, J = robot.position_and_jacobian(q)
        e = target - x
        if np.linalg.norm(e) < tol:
            return q, True, k
        if k == max_iters or not np.all(np.isfinite(q)):
            break
        q = q + np.linalg.pinv(J) @ e
    return q, False, k


def _within_limits(robot: Robot, q: np.ndarray) -> bool:
    return bool(np.all(np.isfinite(q)) and np.all(q >= robot.q_lower) and np.all(q <= robot.q_upper))


def run_kuka_ik(robot: Robot, target: np.ndarray, q_init: np.ndarray) -> Trial:
    t0 = time.perf_counter()
    res = solve_ik(robot, target, q_init=q_init, tol=TOL_M)
    elapsed = (time.perf_counter() - t0) * 1e3
    return Trial(res.success, elapsed, res.iterations, _within_limits(robot, res.q))


def run_course_ik(robot: Robot, target: np.ndarray, q_init: np.ndarray) -> Trial:
    t0 = time.perf_counter()
    q, success, iterations = course_ik(robot, target, q_init)
    elapsed = (time.perf_counter() - t0) * 1e3
    return Trial(success, elapsed, iterations, _within_limits(robot, q))


def summarise(trials: list[Trial]) -> dict:
    times = np.array([t.time_ms for t in trials])
    return {
        "n": len(trials),
        "success_rate": float(np.mean([t.success for t in trials])),
        "median_ms": float(np.median(times)),
        "p95_ms": float(np.percentile(times, 95)),
        "median_iterations": float(np.median([t.iterations for t in trials])),
        "limit_violation_rate": float(np.mean([not t.within_limits for t in trials])),
    }


def random_targets(robot: Robot, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.array([robot.ee_position(robot.random_q(rng)) for _ in range(n)])


def unreachable(robot: Robot, n: int, seed: int) -> dict:
    """Closest points for out-of-reach targets: the planner's IK vs a long reference solve."""
    rng = np.random.default_rng(seed + 1)
    shoulder = np.array([0.0, 0.0, 0.36])
    rows = []
    for _ in range(n):
        d = rng.normal(size=3)
        d[2] = abs(d[2])  # above the shoulder: where a user drags a goal (below the base there
        # are several limit-bound local minima; see the note in README's IK figures)
        target = shoulder + rng.uniform(1.2, 1.6) * d / np.linalg.norm(d)
        fast = solve_ik_nullspace(robot, target)
        ref = solve_ik(robot, target, max_iters=3000, restarts=40)
        rows.append((fast.time_ms, fast.error - ref.error, float(np.linalg.norm(fast.closest - ref.closest))))
    t, excess, gap = (np.array(c) for c in zip(*rows, strict=True))
    return {"n": n, "median_ms": float(np.median(t)), "max_ms": float(t.max()),
            "median_excess_mm": float(np.median(excess) * 1e3), "max_excess_mm": float(excess.max() * 1e3),
            "median_gap_mm": float(np.median(gap) * 1e3), "max_gap_mm": float(gap.max() * 1e3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=500, help="number of random targets (default 500)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the random joint vectors (default 0)")
    parser.add_argument("--robot", default="iiwa14", help="robot name (default iiwa14)")
    parser.add_argument("--unreachable", type=int, default=0, metavar="N", help="also N out-of-reach targets")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    args = parser.parse_args(argv)
    if args.n < 1:
        parser.error("--n must be at least 1")

    robot = load_robot(args.robot, with_visuals=False)
    q_home = robot.home()
    targets = random_targets(robot, args.n, args.seed)
    for target in targets[:5]:  # warm up caches and lazy imports before timing
        run_kuka_ik(robot, target, q_home)
        run_course_ik(robot, target, q_home)

    report = {
        "robot": args.robot, "n": args.n, "seed": args.seed, "tol_m": TOL_M,
        "kuka_ik": summarise([run_kuka_ik(robot, t, q_home) for t in targets]),
        "course_loop": summarise([run_course_ik(robot, t, q_home) for t in targets]),
    }
    if args.unreachable > 0:
        report["unreachable"] = unreachable(robot, args.unreachable, args.seed)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{args.n} random reachable targets on {args.robot} (seed {args.seed}), from q = 0, tol {TOL_M:g} m")
        print(f"{'solver':<12} {'success':>8} {'median ms':>10} {'p95 ms':>8} {'median it':>10} {'limit viol.':>12}")
        for name, key in (("kuka_ik", "kuka_ik"), ("course loop", "course_loop")):
            s = report[key]
            print(f"{name:<12} {s['success_rate']:>8.1%} {s['median_ms']:>10.3f} {s['p95_ms']:>8.3f} "
                  f"{s['median_iterations']:>10.0f} {s['limit_violation_rate']:>12.1%}")
        if "unreachable" in report:
            u = report["unreachable"]
            print(f"{u['n']} out-of-reach targets: {u['median_ms']:.1f} ms median ({u['max_ms']:.1f} max); closest point "
                  f"{u['median_excess_mm']:.2f} mm median ({u['max_excess_mm']:.2f} max) farther from the target than "
                  f"the reference's, {u['median_gap_mm']:.1f} mm median ({u['max_gap_mm']:.1f} max) away from it")
    return 0


if __name__ == "__main__":
    sys.exit(main())
