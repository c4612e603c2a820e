"""Benchmark replay.html (size, build time) on the course's 12 s task, and `kuka-lab report`'s
page for 3 recorded runs (open + build time, size).

    python bench/bench_replay.py [--robot iiwa14] [--controller pd] [--repeat 3] [--json]

The run is simulated once (not timed); then `replay_html` is built `--repeat` times (the
first build also loads the arm's meshes into the process: it is reported apart). The
report part writes 3 runs (pd, rrc, impedance) with `run --out`-equivalent folders
(without replay.html), then times `open_run` × 3 + `runs_report`.

Targets (issue 18): replay.html ≤ 15 MB for the 12 s course task.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

from kuka_core import Scenario, run_scenario
from kuka_core.export import write_run
from kuka_core.replay_html import replay_frames, replay_html
from kuka_core.runs import open_run
from kuka_core.runs_report import runs_report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="iiwa14")
    ap.add_argument("--controller", default="pd")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    result = run_scenario(Scenario(robot=args.robot, controller=args.controller))  # the course's 12 s task
    frames = len(replay_frames(result.log.column("t")))
    builds, size = [], 0
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        page = replay_html(result.scenario, result.log)
        builds.append(time.perf_counter() - t0)
        size = len(page.encode())

    with tempfile.TemporaryDirectory(prefix="bench-replay-") as tmp:
        folders = []
        for name in ("pd", "rrc", "impedance"):
            res = run_scenario(Scenario(robot=args.robot, controller=name))
            write_run(res, Path(tmp) / name, replay=False)
            folders.append(Path(tmp) / name)
        reports = []
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            runs = [open_run(f) for f in folders]
            t1 = time.perf_counter()
            page = runs_report(runs)
            reports.append((t1 - t0, time.perf_counter() - t0))
        report_size = len(page.encode())

    out = {"robot": args.robot, "controller": args.controller, "log_rows": len(result.log), "replay_frames": frames,
           "replay_mb": size / 1e6, "replay_first_build_s": builds[0],
           "replay_build_s_median": statistics.median(builds[1:] or builds),
           "report_runs": 3, "report_open_s_median": statistics.median(r[0] for r in reports),
           "report_total_s_median": statistics.median(r[1] for r in reports), "report_mb": report_size / 1e6}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"replay.html, {args.controller} on {args.robot}, 12 s task: {len(result.log)} rows → {frames} frames, "
              f"{out['replay_mb']:.2f} MB; build {builds[0]:.2f} s first, {out['replay_build_s_median']:.2f} s median "
              f"of the next {max(len(builds) - 1, 1)}")
        print(f"report of 3 runs (pd, rrc, impedance): open {out['report_open_s_median']:.2f} s, total "
              f"{out['report_total_s_median']:.2f} s (median of {args.repeat}), {out['report_mb']:.2f} MB")
    ok = out["replay_mb"] <= 15.0
    if not ok:
        print("replay.html is over the 15 MB target", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
