"""Cost of one gain event on the compiled engine (issue 17, item 5).

A dashboard slider sends one gains event per control tick while it is dragged, so what one
event costs is paid up to 1000 times a second. This applies `--events` gains events to a
holding iiwa14 run (pd by default) through `Runner.apply_event`, alternating two P vectors,
with one tick between events (so each event lands on a live engine), and prints µs per
event: the event alone (timed around `apply_event`), the tick for reference, and the engine's
share in isolation — the full re-sync a gains event did before issue 17 (`Engine.sync`:
options, a new compiled law, state, flags) against the setter it uses now (`Engine.set_gains`:
the law's values in place). Times are this thread's CPU time (`time.thread_time`), so other
processes on a shared machine inflate them less than wall time would.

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
    key = "P" if controller == "pd" else next(iter(runner.controller.gains.__struct_fields__))  # (the first gain)
    base = np.atleast_1d(np.asarray(getattr(runner.controller.gains, key), dtype=float))
    variants = [(base * 1.1).tolist(), base.tolist()]
    if base.size == 1:
        variants = [float(v[0]) for v in variants]  # type: ignore[index]
    clock = time.thread_time
    gains_s = tick_s = 0.0
    for i in range(events):
        event = GainsEvent(step=runner.ticks, data={key: variants[i % 2]})
        t0 = clock()
        runner.apply_event(event)
        t1 = clock()
        runner.advance(1)
        t2 = clock()
        gains_s += t1 - t0
        tick_s += t2 - t1
    assert runner.diverged is None, runner.diverged
    out: dict[str, float | str | int] = {"controller": controller, "gain": key, "events": events,
                                         "engine": runner.engine, "us_per_gain_event": 1e6 * gains_s / events,
                                         "us_per_tick": 1e6 * tick_s / events}
    backend, ctrl = runner.backend, runner.controller
    steps = {"us_engine_full_sync": backend.sync}
    if hasattr(backend, "set_gains"):  # (absent before issue 17)
        steps["us_engine_set_gains"] = backend.set_gains
    for name, step in steps.items():
        t0 = clock()
        for _ in range(events):
            step(ctrl)
        out[name] = 1e6 * (clock() - t0) / events
    return out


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
        engine = ", ".join(f"{k.removeprefix('us_engine_')} {v:.1f} µs" for k, v in out.items()
                           if k.startswith("us_engine_"))
        print(f"{out['controller']} ({out['engine']} engine, gain {out['gain']}): "
              f"{out['us_per_gain_event']:.1f} µs per gain event, {out['us_per_tick']:.1f} µs per tick "
              f"({out['events']} events); the engine's step alone: {engine}")


if __name__ == "__main__":
    main()
