"""Command latency of the dashboard's sim thread without a browser on the same cores.

    python bench/bench_latency.py [--n 300] [--period-ms 20]

Starts the Dashboard in-process (no browser attached), runs the course's task and posts a
gain change every `period` ms from another thread, as viser's GUI callbacks do; prints
posted → applied latency percentiles and the share within one control tick (dt = 1 ms),
then the real-time factor of the Speed menu's "max".
`bench_dashboard.py` measures the same through a real headless Chromium, whose software
WebGL competes for this machine's 2 cores; the two together separate the loop's own
latency from CPU contention.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=300)
    parser.add_argument("--period-ms", type=float, default=20.0)
    parser.add_argument("--port", type=int, default=0, help="0: a free port")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    from kuka_lab_app.server import Dashboard

    dash = Dashboard(port=args.port)
    dash.start()
    try:
        time.sleep(1.0)
        dash.loop.post("run_task")
        time.sleep(0.5)
        n0 = len(dash.loop.latencies)
        for i in range(args.n):
            dash.loop.post("gains", {"P": 100.0 + 0.01 * i}, key="bench")
            time.sleep(args.period_ms / 1e3)
        time.sleep(0.1)
        records = list(dash.loop.latencies)[n0:]
        # Then "as fast as possible" (the Speed menu's max): sim seconds per wall second.
        dash.loop.post("speed", {"speed": float("inf")})
        time.sleep(0.3)
        w0, s0 = time.perf_counter(), dash.loop.status().t
        time.sleep(2.0)
        max_rtf = (dash.loop.status().t - s0) / (time.perf_counter() - w0)
    finally:
        dash.stop()
    lat_ms = np.array([lat for lat, _ in records]) * 1e3
    dt_ms = np.array([dt for _, dt in records]) * 1e3
    out = {"n": int(lat_ms.size), "median_ms": float(np.median(lat_ms)), "p90_ms": float(np.percentile(lat_ms, 90)),
           "p99_ms": float(np.percentile(lat_ms, 99)), "max_ms": float(lat_ms.max()),
           "within_one_tick": float(np.mean(lat_ms <= dt_ms)), "max_speed_rtf": max_rtf,
           "load_average": list(os.getloadavg())}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['n']} gain commands, load {out['load_average']}: median {out['median_ms']:.3f} ms, "
              f"p90 {out['p90_ms']:.3f}, p99 {out['p99_ms']:.3f}, max {out['max_ms']:.3f}; "
              f"{100 * out['within_one_tick']:.1f} % within one tick; speed 'max': {out['max_speed_rtf']:.0f}× real time")


if __name__ == "__main__":
    main()
