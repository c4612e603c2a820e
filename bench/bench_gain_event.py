"""Cost of one gain event on the compiled engine (issue 17, item 5).

A dashboard slider sends one gains event per control tick while it is dragged, so what one
event costs is paid up to 1000 times a second. This applies `--events` gains events to a
holding iiwa14 run (pd by default) through `Runner.apply_event`, alternating two P vectors,
with one tick between events (so each event lands on a live engine), and prints µs per
event: the event alone (timed around `apply_event`) and the tick for reference.

    python bench/bench_gain_event.py [--controller pd] [--events 2000] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def run(controller: str, events: int) -> dict[str, float | str | int]:
    from kuka_core import native
    from kuka_core.events import GainsEvent
    from kuka_core.runner import Runner
    from kuka_core.scenario import Scenario

    if not native.available():
        raise SystemExit(f"the native engine is not built: {native.IMPORT_ERROR}")
    runner = Runner(Scenario(robot="iiwa14", controller=controller, engine="native", dt=1e-3, hold_time=3600.0),
                    log_capacity=events * 2 + 16, ring=True)
    runner.hold()
    key = "P" if controller in ("pd", "computed_torque") else next(iter(runner.controller.gains.__struct_fields__))
    base = np.atleast_1d(np.asarray(getattr(runner.controller.gains, key), dtype=float))
    variants = [(base * 1.1).tolist(), base.tolist()]
    if base.size == 1:
        variants = [float(v[0]) for v in variants]  # type: ignore[index]
    gains_s = tick_s = 0.0
    for i in range(events):
        event = GainsEvent(step=runner.ticks, data={key: variants[i % 2]})
        t0 = time.perf_counter()
        runner.apply_event(event)
        t1 = time.perf_counter()
        runner.advance(1)
        t2 = time.perf_counter()
        gains_s += t1 - t0
        tick_s += t2 - t1
    assert runner.diverged is None, runner.diverged
    return {"controller": controller, "gain": key, "events": events, "engine": runner.engine,
            "us_per_gain_event": 1e6 * gains_s / events, "us_per_tick": 1e6 * tick_s / events}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--controller", default="pd")
    ap.add_argument("--events", type=int, default=2000)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = run(args.controller, args.events)
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{out['controller']} ({out['engine']} engine, gain {out['gain']}): "
              f"{out['us_per_gain_event']:.1f} µs per gain event, {out['us_per_tick']:.1f} µs per tick "
              f"({out['events']} events)")


if __name__ == "__main__":
    main()
