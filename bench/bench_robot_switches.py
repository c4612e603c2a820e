"""Memory of the dashboard across robot switches (issue 12, item 10).

Starts a dashboard in this process on iiwa14 (optionally with one headless Chromium tab
attached), switches robot N times through the panel's Robot dropdown value (the same
callback a browser triggers) alternating iiwa14 → panda → iiwa14 …, waits after each
switch until the scene shows the new arm and the sim has ticked, and prints this process's
RSS after each switch. Target: RSS after the last switch within 10 % of RSS after the first.

    python bench/bench_robot_switches.py [--switches 10] [--robots iiwa14 panda] [--browser] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import socket
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(predicate, timeout: float, what: str) -> None:
    end = time.perf_counter() + timeout
    while not predicate():
        if time.perf_counter() > end:
            raise RuntimeError(f"timed out waiting for {what}")
        time.sleep(0.05)


def run(switches: int, robots: list[str], browser: bool) -> dict:
    import psutil
    from kuka_lab_app.server import Dashboard

    proc = psutil.Process()
    dash = Dashboard(host="127.0.0.1", port=free_port(), robot=robots[0])
    dash.start()
    pw = page = chromium = None
    try:
        if browser:
            from playwright.sync_api import sync_playwright

            pw = sync_playwright().start()
            chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            page = chromium.new_page(viewport={"width": 1600, "height": 950})
            page.goto(dash.url)
            page.get_by_text("Run task").wait_for(timeout=60_000)
        time.sleep(1.0)
        rss = [proc.memory_info().rss]
        for k in range(1, switches + 1):
            name = robots[k % len(robots)]
            dash.panel.robot.value = name  # what the dropdown's on_update does for a browser
            wait_for(lambda name=name: dash.scene.robot.name == name and dash.loop.settings.robot == name, 60.0,
                     f"the switch to {name}")
            ticks = dash.loop.status().ticks
            wait_for(lambda ticks=ticks: dash.loop.status().ticks > ticks + 100, 30.0, "the sim on the new robot")
            if page is not None:
                page.wait_for_timeout(1500)  # the browser takes the new scene
            else:
                time.sleep(1.0)
            gc.collect()
            rss.append(proc.memory_info().rss)
            print(f"switch {k:2d} → {name:14s} RSS {rss[-1] / 1e6:7.1f} MB  cached robots {dash.loop.cached_robots}",
                  file=sys.stderr, flush=True)
    finally:
        if chromium is not None:
            chromium.close()
        if pw is not None:
            pw.stop()
        errors = list(dash.stats.errors) + list(dash.loop.errors)
        dash.stop()
    first, last = rss[1], rss[-1]
    return {"switches": switches, "robots": robots, "browser": browser,
            "rss_start_mb": rss[0] / 1e6, "rss_after_first_switch_mb": first / 1e6, "rss_after_last_switch_mb": last / 1e6,
            "rss_max_mb": max(rss) / 1e6, "growth_after_first": last / first - 1.0,
            "rss_mb": [round(r / 1e6, 1) for r in rss], "errors": len(errors),
            "cpu_count": os.cpu_count(), "load_avg_1min": os.getloadavg()[0]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--switches", type=int, default=10)
    ap.add_argument("--robots", nargs="+", default=["iiwa14", "panda"], help="cycled through, first is the start")
    ap.add_argument("--browser", action="store_true", help="attach one headless Chromium tab")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    r = run(args.switches, args.robots, args.browser)
    if args.json:
        print(json.dumps(r, indent=2))
    else:
        ok = "ok" if abs(r["growth_after_first"]) <= 0.10 else "MISS"
        print(f"robot switches: {r['switches']} over {' ↔ '.join(r['robots'])}"
              f"{' with a browser' if r['browser'] else ''}; load {r['load_avg_1min']:.1f} on {r['cpu_count']} CPUs")
        print(f"RSS start {r['rss_start_mb']:.1f} MB, after switch 1 {r['rss_after_first_switch_mb']:.1f} MB, "
              f"after switch {r['switches']} {r['rss_after_last_switch_mb']:.1f} MB "
              f"({100 * r['growth_after_first']:+.1f} %, target within 10 %: {ok}); max {r['rss_max_mb']:.1f} MB; "
              f"errors {r['errors']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
