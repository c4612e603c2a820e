"""Benchmark the dashboard's replay (issue 18): opening a 60 s run (60 000 rows) to its first
frame, and the scrub redraw rate with a browser attached.

    python bench/bench_open.py [--seconds 60] [--scrub-s 5] [--live-s 10] [--no-browser] [--no-pin] [--json]

The run (pd, the course's goals, `--seconds` of simulated time at 1 kHz) is simulated once
and written as `run --out` does (not timed). Then, on a dashboard in this process:

- open: wall time from `Replay.open_path(folder)` (open_run: the files read and checked,
  metrics from the log; the Recording; the events) until the first replayed frame has been
  drawn on viser's event loop (`Replay.frames_shown` ≥ 1). Target ≤ 1 s.
- scrub: a thread seeks the replay to a new time every 1/60 s (faster than a dragged slider
  sends) for `--scrub-s` seconds while headless Chromium shows the dashboard; the rate is the
  frames the dashboard actually drew (arm, goals, trail, ghost) per wall second. Target ≥ 20 Hz.
- live with a reference: the opened run pinned, back to live, a task run; over `--live-s`
  seconds the real-time factor (min…max of 0.5 s samples, `SimLoop.real_time_factor`, ~2 s
  window) and the plots' refresh rate (`UiStats.plot_frames`). Targets RTF 1.00 ± 0.02, ≥ 10 Hz.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "e2e"))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--scrub-s", type=float, default=5.0)
    ap.add_argument("--live-s", type=float, default=10.0)
    ap.add_argument("--no-browser", action="store_true")
    ap.add_argument("--no-pin", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()

    from conftest import CHROMIUM, CHROMIUM_FLAGS, VIEWPORT, free_port
    from kuka_lab_app.server import Dashboard

    from kuka_core import Scenario, run_scenario
    from kuka_core.export import write_run

    out: dict[str, float | int | str] = {}
    with tempfile.TemporaryDirectory(prefix="bench-open-") as tmp:
        result = run_scenario(Scenario(controller="pd", duration=args.seconds, dt=1e-3))
        folder = Path(tmp) / "long"
        write_run(result, folder, replay=False)
        out["rows"] = len(result.log)
        dash = Dashboard(port=free_port())
        dash.start()
        try:
            time.sleep(1.0)  # the live loop settled
            t0 = time.perf_counter()
            dash.replay.open_path(folder)
            while dash.replay.frames_shown < 1:
                time.sleep(0.001)
            out["open_to_first_frame_s"] = time.perf_counter() - t0

            browser_ctx = None
            if not args.no_browser:
                from playwright.sync_api import sync_playwright

                browser_ctx = sync_playwright().start()
                browser = browser_ctx.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS)
                page = browser.new_page(viewport=VIEWPORT)
                page.set_default_timeout(90_000)
                page.goto(dash.url)
                page.get_by_role("button", name="Run task").wait_for()
                page.wait_for_timeout(2000)
            stop = threading.Event()

            def scrub() -> None:
                k = 0
                while not stop.is_set():
                    k += 1
                    dash.ui.call(dash.replay.seek, (k * 0.037) % args.seconds)
                    time.sleep(1 / 60)
            n0, w0 = dash.replay.frames_shown, time.perf_counter()
            th = threading.Thread(target=scrub)
            th.start()
            time.sleep(args.scrub_s)
            stop.set()
            th.join()
            out["scrub_redraw_hz"] = (dash.replay.frames_shown - n0) / (time.perf_counter() - w0)
            out["browser"] = "none" if args.no_browser else "headless chromium (software WebGL)"

            # A live run with the opened run pinned: its real-time factor and the plots' rate.
            if not args.no_pin:  # (--no-pin: the same live run without a reference, the baseline)
                dash.ui.call(dash.replay.pin)
            dash.ui.call(dash.replay.back_to_live)
            dash.loop.post("run_task")
            time.sleep(2.0)
            assert len(dash.replay.refs) == (0 if args.no_pin else 1) and not dash.replay.active
            p0, w0 = dash.stats.plot_frames, time.perf_counter()
            rtf = []
            while time.perf_counter() - w0 < args.live_s:
                time.sleep(0.5)
                rtf.append(dash.loop.real_time_factor())
            out["live_pinned_plot_hz"] = (dash.stats.plot_frames - p0) / (time.perf_counter() - w0)
            out["live_pinned_rtf_min"], out["live_pinned_rtf_max"] = min(rtf), max(rtf)
            out["live_pinned_rtf_median"] = sorted(rtf)[len(rtf) // 2]
            if browser_ctx is not None:
                browser.close()
                browser_ctx.stop()
        finally:
            dash.stop()
    if args.json:
        print(json.dumps(out))
    else:
        print(f"60 s run: {out['rows']} rows")
        print(f"open → first frame: {out['open_to_first_frame_s']:.3f} s (target ≤ 1 s)")
        print(f"scrub redraw: {out['scrub_redraw_hz']:.1f} Hz with {out['browser']} (target ≥ 20 Hz)")
        print(f"live run with a pinned reference: RTF {out['live_pinned_rtf_min']:.3f}…{out['live_pinned_rtf_max']:.3f} "
              f"median {out['live_pinned_rtf_median']:.3f} (target 1.00 ± 0.02), plots {out['live_pinned_plot_hz']:.1f} Hz (target ≥ 10 Hz)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
