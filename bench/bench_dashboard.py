"""Benchmark the live dashboard with a real headless Chromium attached.

The dashboard runs in a child process (this script with `--serve-child`), so psutil
measures the server process alone; this process drives Chromium through Playwright, counts
what arrives over the websocket, and reads the child's loop statistics from its stdout.
"Run task" (pd, the course's task) is pressed through the page, and again each time the
task is over (sim t ≥ 11 s), so the arm keeps moving and the plots keep changing; once a
second the pd P slider is nudged through the page (keyboard on the slider, 100 ↔ 101), so
command latency is measured on the real path browser → viser → mailbox → sim thread.

    python bench/bench_dashboard.py [--seconds 60] [--long] [--json]

Measured over the window (after a short warm-up):
* real-time factor: sim time advance / wall time, summed over the 0.5 s reports within one
  run (a re-run restarts sim time; issue target 1.00 ± 0.02 over 60 s), with the worst
  0.5 s dips and the sim thread's longest stall (gap between its ~5 ms clock samples);
* server CPU: psutil cpu_percent of the server process, in cores (target ≤ 1);
* plot and scene refresh: frames the server's UI thread sent (`Dashboard.stats`) and what
  the browser received (decoded websocket messages: uPlot data updates of one chart; pose
  updates of the busiest robot link, median over the seconds in which the arm moved)
  (targets ≥ 10 Hz and ≥ 30 Hz);
* command latency of the slider's gain commands: post → the sim thread starts applying
  it (`SimLoop.latencies`), against the control period dt (target: within one tick);
* memory: server RSS at the start and the end of the window; with `--long` (10 min) RSS
  after 1 min vs after 10 min (target within 10 %).
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from itertools import pairwise
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
REPO = Path(__file__).resolve().parents[1]
REPORT_EVERY_S = 0.5
RERUN_AT_S = 11.0  # the task ends at 10 s: press Run task again so the arm keeps moving


# -- the server process ------------------------------------------------------------------------
def serve_child(port: int) -> None:
    """Run the dashboard and print a JSON stats line every REPORT_EVERY_S; stop on stdin EOF/'quit'."""
    import psutil

    sys.path.insert(0, str(REPO))
    from kuka_lab_app.server import Dashboard

    dash = Dashboard(host="127.0.0.1", port=port)
    # Instrumentation: the kind of each applied command next to SimLoop's own latency
    # record (posted → the sim thread starts applying it).
    kinds: list[tuple[str, float]] = []
    apply = dash.loop._apply

    def apply_and_record(cmd) -> None:
        apply(cmd)
        kinds.append((cmd.kind, dash.loop.latencies[-1][0]))

    dash.loop._apply = apply_and_record
    dash.start()
    me = psutil.Process()
    stop = threading.Event()

    last_wall = [time.perf_counter()]

    def longest_stall() -> float:
        """The longest gap [s] between the sim thread's ~5 ms clock samples since the last
        report (SimLoop's private RTF samples): how long the thread was not running."""
        s = [w for w, _ in list(dash.loop._rtf_samples) if w >= last_wall[0] - 0.05]
        last_wall[0] = time.perf_counter()
        return max((b - a for a, b in pairwise(s)), default=0.0)

    def line(kind: str, **extra) -> None:
        stall = longest_stall()
        st = dash.loop.status()
        rec = {"kind": kind, "wall": time.perf_counter(), "t": st.t, "ticks": st.ticks, "dt": st.dt,
               "task": st.task_running, "paused": st.paused, "diverged": st.diverged,
               "controller": st.controller, "scene_frames": dash.stats.scene_frames,
               "plot_frames": dash.stats.plot_frames, "rss": me.memory_info().rss, "alive": dash.loop.alive,
               "ui_errors": len(dash.stats.errors), "loop_errors": len(dash.loop.errors),
               "n_latencies": len(kinds), "generation": st.generation, "stall": stall,
               **extra}
        sys.stdout.write(json.dumps(rec) + "\n")
        sys.stdout.flush()

    def reporter() -> None:
        while not stop.wait(REPORT_EVERY_S):
            line("stats")

    line("ready", url=dash.url)
    threading.Thread(target=reporter, daemon=True).start()
    for cmd in sys.stdin:
        if cmd.strip() == "quit":
            break
    stop.set()
    line("bye", latencies=kinds)
    dash.stop()


class Child:
    """The server subprocess and its stats lines (read on a thread)."""

    def __init__(self, port: int) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__, "--serve-child", str(port)], cwd=REPO,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL,
                                     text=True)
        self.lines: list[dict] = []
        self._cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for raw in self.proc.stdout:
            try:
                rec = json.loads(raw)
            except json.JSONDecodeError:
                continue
            with self._cond:
                self.lines.append(rec)
                self._cond.notify_all()

    def wait_for(self, predicate, timeout: float) -> dict:
        end = time.monotonic() + timeout
        with self._cond:
            while True:
                for rec in reversed(self.lines):
                    if predicate(rec):
                        return rec
                left = end - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise RuntimeError("the dashboard process did not report in time"
                                       f" (exit code {self.proc.poll()})")
                self._cond.wait(left)

    def latest(self) -> dict:
        with self._cond:
            return self.lines[-1]

    def quit(self) -> dict:
        self.proc.stdin.write("quit\n")
        self.proc.stdin.flush()
        bye = self.wait_for(lambda r: r["kind"] == "bye", 20.0)
        self.proc.wait(10)
        return bye


# -- what the browser receives -------------------------------------------------------------------
class WsCounter:
    """Decodes viser's websocket frames (zstd msgpack, see viser.infra) and counts messages."""

    def __init__(self) -> None:
        import msgspec
        import zstandard

        self._decode = msgspec.msgpack.decode
        self._zstd = zstandard.ZstdDecompressor()
        self.frames = 0
        self.bytes = 0
        self.plot_updates: Counter[str] = Counter()  # uPlot handle uuid → data updates
        self.pose_updates: Counter[str] = Counter()  # scene node → orientation updates
        self.pose_times: dict[str, list[float]] = {}  # scene node → arrival times (perf_counter)
        self.errors = 0

    def attach(self, page) -> None:
        page.on("websocket", lambda ws: ws.on("framereceived", self._on_frame))

    def _on_frame(self, payload) -> None:
        if isinstance(payload, str):
            return
        self.frames += 1
        self.bytes += len(payload)
        try:
            n_inner = int.from_bytes(payload[0:8], "little")
            n_zip = int.from_bytes(payload[8:16], "little")
            window = self._decode(self._zstd.decompress(payload[16:16 + n_zip], max_output_size=n_inner))
        except Exception:  # noqa: BLE001 — any undecodable frame is counted, not fatal to the benchmark
            self.errors += 1
            return
        for msg in window.get("messages", ()):
            kind = msg.get("type")
            if kind == "GuiUpdateMessage" and "data" in msg.get("updates", {}):
                self.plot_updates[msg["uuid"]] += 1
            elif kind == "SetOrientationMessage" and str(msg.get("name", "")).startswith("/robot/"):
                self.pose_updates[msg["name"]] += 1
                self.pose_times.setdefault(msg["name"], []).append(time.perf_counter())

    def snapshot(self) -> dict:
        return {"frames": self.frames, "bytes": self.bytes, "plots": dict(self.plot_updates),
                "poses": dict(self.pose_updates)}


def _rate_per_key(before: dict, after: dict, seconds: float) -> float:
    """Updates per second of the busiest key (one chart, one link)."""
    diffs = [after.get(k, 0) - before.get(k, 0) for k in after]
    return max(diffs, default=0) / seconds


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def percentile(values: list[float], p: float) -> float:
    if not values:
        return float("nan")
    v = sorted(values)
    return v[min(len(v) - 1, int(round(p / 100 * (len(v) - 1))))]


# -- the benchmark -------------------------------------------------------------------------------
def run(seconds: float, warmup: float, long_mode: bool, viewport: tuple[int, int], quiet: bool) -> dict:
    import psutil
    from playwright.sync_api import sync_playwright

    def say(msg: str) -> None:
        if not quiet:
            print(f"[bench] {msg}", file=sys.stderr, flush=True)

    child = Child(free_port())
    try:
        ready = child.wait_for(lambda r: r["kind"] == "ready", 60.0)
        server = psutil.Process(child.proc.pid)
        ws = WsCounter()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_FLAGS)
            page = browser.new_page(viewport={"width": viewport[0], "height": viewport[1]})
            page_errors: list[str] = []
            page.on("pageerror", lambda e: page_errors.append(str(e)))
            ws.attach(page)
            page.goto(ready["url"])
            page.get_by_text("Run task").wait_for(timeout=60_000)
            # Count the page's animation frames (what a person sees as fluidity).
            page.evaluate("() => { window.__rafCount = 0; const f = () => { window.__rafCount++; "
                          "requestAnimationFrame(f); }; requestAnimationFrame(f); }")
            say(f"page loaded from {ready['url']}; pressing Run task")

            def run_task() -> None:
                page.get_by_role("tab", name="Run").click()
                page.get_by_text("Run task").click()
                page.get_by_role("tab", name="Gains").click()
                page.get_by_role("slider").locator("visible=true").first.focus()  # pd P

            run_task()
            child.wait_for(lambda r: r["task"] and r["t"] > 0.1, 30.0)
            page.wait_for_timeout(warmup * 1000)

            server.cpu_percent()
            start, ws0 = child.latest(), ws.snapshot()
            raf0, w0 = page.evaluate("window.__rafCount"), time.perf_counter()
            rss_1min = None
            say(f"measuring for {seconds:g} s")
            k = runs = 0
            while time.perf_counter() - w0 < seconds:
                page.wait_for_timeout(1000)
                page.keyboard.press("ArrowRight" if k % 2 == 0 else "ArrowLeft")  # P 100 ↔ 101
                k += 1
                if child.latest()["t"] >= RERUN_AT_S:  # keep the arm moving: the task is over
                    page.wait_for_timeout(300)  # the nudge's commands first, not behind a runner rebuild
                    run_task()
                    runs += 1
                if long_mode and rss_1min is None and time.perf_counter() - w0 >= 60.0:
                    rss_1min = child.latest()["rss"]
                    say(f"RSS after 1 min: {rss_1min / 1e6:.1f} MB")
                if k % 60 == 0:
                    say(f"{time.perf_counter() - w0:.0f} s, sim t {child.latest()['t']:.1f} s, {runs} re-runs")
            cpu_cores = server.cpu_percent() / 100.0
            wall = time.perf_counter() - w0
            end, ws1 = child.latest(), ws.snapshot()
            raf = (page.evaluate("window.__rafCount") - raf0) / wall
            browser.close()
        bye = child.quit()
    finally:
        if child.proc.poll() is None:
            child.proc.kill()

    # RTF from consecutive stats reports of the same run (a re-run restarts sim time at 0);
    # the per-0.5 s spread shows hiccups.
    rows = [r for r in child.lines if r["kind"] == "stats" and start["wall"] <= r["wall"] <= end["wall"]]
    pairs = [(a, b) for a, b in pairwise(rows) if a["generation"] == b["generation"] and b["wall"] > a["wall"]]
    per_s = [(b["t"] - a["t"]) / (b["wall"] - a["wall"]) for a, b in pairs]
    sim_s = sum(b["t"] - a["t"] for a, b in pairs)
    paced_wall = sum(b["wall"] - a["wall"] for a, b in pairs)
    span = end["wall"] - start["wall"]
    # Browser-side scene rate: pose updates of the busiest link per second, over the
    # seconds in which the arm moved (viser sends nothing for a pose that did not change).
    times = max(ws.pose_times.values(), key=len, default=[])
    buckets = Counter(int(t - w0) for t in times if w0 <= t < w0 + wall)
    moving = sorted(n for sec, n in buckets.items() if 0 < sec < int(wall) - 1)
    window_lat = bye["latencies"][start["n_latencies"]:]
    lat_ms = [1e3 * lat for kind, lat in window_lat if kind == "gains"]  # the slider nudges
    other_ms = [1e3 * lat for kind, lat in window_lat if kind != "gains"]  # Run task: settings, run_task
    dt_ms = 1e3 * end["dt"]
    result = {
        "seconds": round(span, 2),
        "controller": end["controller"],
        "dt_ms": dt_ms,
        "real_time_factor": sim_s / paced_wall if paced_wall else float("nan"),
        "rtf_wall_covered": paced_wall / span,
        "rtf_dips_over_5pct": sum(abs(r - 1) > 0.05 for r in per_s),
        "rtf_worst_dips": sorted([round(r, 3), round(a["t"], 3), round(b["t"], 3), round(1e3 * b["stall"], 1)]
                                 for (a, b), r in zip(pairs, per_s, strict=True) if abs(r - 1) > 0.05)[:5],  # rtf, t0, t1, stall ms
        "sim_thread_longest_stall_ms": 1e3 * max((r["stall"] for r in rows), default=0.0),
        "task_runs": runs + 1,
        "rtf_min_per_0.5s": min(per_s, default=float("nan")),
        "rtf_max_per_0.5s": max(per_s, default=float("nan")),
        "server_cpu_cores": cpu_cores,
        "plot_hz_server": (end["plot_frames"] - start["plot_frames"]) / span,
        "scene_hz_server": (end["scene_frames"] - start["scene_frames"]) / span,
        "plot_hz_browser": _rate_per_key(ws0["plots"], ws1["plots"], wall),
        "scene_hz_browser": percentile(moving, 50) if moving else 0.0,
        "scene_hz_browser_min": moving[0] if moving else 0.0,
        "scene_seconds_moving": len(moving),
        "ws_frames_per_s": (ws1["frames"] - ws0["frames"]) / wall,
        "ws_kbytes_per_s": (ws1["bytes"] - ws0["bytes"]) / wall / 1e3,
        "browser_animation_fps": raf,
        "command_latency_ms_median": percentile(lat_ms, 50),
        "command_latency_ms_p99": percentile(lat_ms, 99),
        "command_latency_ms_max": max(lat_ms, default=float("nan")),
        "commands_measured": len(lat_ms),
        "other_commands_latency_ms_max": max(other_ms, default=float("nan")),
        "other_commands": len(other_ms),
        "commands_within_one_tick": sum(v <= dt_ms for v in lat_ms),
        "slider_presses": k,
        "rss_start_mb": start["rss"] / 1e6,
        "rss_end_mb": end["rss"] / 1e6,
        "rss_1min_mb": None if rss_1min is None else rss_1min / 1e6,
        "rss_growth_after_1min": None if rss_1min is None else end["rss"] / rss_1min - 1.0,
        "sim_t_end_s": end["t"],
        "diverged": end["diverged"],
        "loop_alive": end["alive"],
        "ui_errors": end["ui_errors"],
        "loop_errors": end["loop_errors"],
        "page_errors": len(page_errors),
        "ws_decode_errors": ws.errors,
        "cpu_count": os.cpu_count(),
        "load_avg_1min": os.getloadavg()[0],
    }
    return result


def table(r: dict) -> str:
    def ok(cond: bool) -> str:
        return "ok" if cond else "MISS"

    rows = [
        ("real-time factor", f"{r['real_time_factor']:.4f}  (per 0.5 s: {r['rtf_min_per_0.5s']:.3f}–{r['rtf_max_per_0.5s']:.3f})",
         "1.00 ± 0.02", ok(abs(r["real_time_factor"] - 1) <= 0.02)),
        ("server CPU [cores]", f"{r['server_cpu_cores']:.2f}", "≤ 1", ok(r["server_cpu_cores"] <= 1.0)),
        ("plot refresh [Hz] server / browser", f"{r['plot_hz_server']:.1f} / {r['plot_hz_browser']:.1f}", "≥ 10",
         ok(min(r["plot_hz_server"], r["plot_hz_browser"]) >= 10 - 0.05)),
        ("scene refresh [Hz] server / browser", f"{r['scene_hz_server']:.1f} / {r['scene_hz_browser']:.1f}", "≥ 30",
         ok(min(r["scene_hz_server"], r["scene_hz_browser"]) >= 30)),
        ("gain command latency [ms] median / p99 / max",
         (f"{r['command_latency_ms_median']:.3f} / {r['command_latency_ms_p99']:.3f} / "
          f"{r['command_latency_ms_max']:.3f}"
          f"  ({r['commands_within_one_tick']}/{r['commands_measured']} within dt = {r['dt_ms']:g} ms)"), "≤ 1 tick",
         ok(r["commands_measured"] > 0 and r["commands_within_one_tick"] == r["commands_measured"])),
        ("RSS [MB] start → end", f"{r['rss_start_mb']:.1f} → {r['rss_end_mb']:.1f}", "bounded", ""),
    ]
    if r["rss_1min_mb"] is not None:
        rows.append(("RSS [MB] 1 min → end", (f"{r['rss_1min_mb']:.1f} → {r['rss_end_mb']:.1f} "
                      f"({100 * r['rss_growth_after_1min']:+.1f} %)"), "within 10 %",
                     ok(abs(r["rss_growth_after_1min"]) <= 0.10)))
    rows += [
        ("websocket", f"{r['ws_frames_per_s']:.1f} frames/s, {r['ws_kbytes_per_s']:.0f} kB/s", "", ""),
        ("browser animation frames [fps]", f"{r['browser_animation_fps']:.1f}", "(software WebGL)", ""),
        ("health", (f"alive={r['loop_alive']} diverged={r['diverged']} errors ui/loop/page="
                    f"{r['ui_errors']}/{r['loop_errors']}/{r['page_errors']}"), "", ""),
    ]
    w = [max(len(row[i]) for row in rows) for i in range(4)]
    head = f"dashboard benchmark: {r['seconds']:g} s, {r['controller']} task, {r['cpu_count']} CPUs, load {r['load_avg_1min']:.1f}"
    lines = [head, "-" * len(head)]
    lines += [f"{a:<{w[0]}}  {b:<{w[1]}}  {c:<{w[2]}}  {d}" for a, b, c, d in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=60.0, help="measurement window [s] (default 60)")
    ap.add_argument("--long", action="store_true", help="10-minute run: RSS after 1 min vs after 10 min")
    ap.add_argument("--warmup", type=float, default=3.0, help="seconds after Run task before measuring")
    ap.add_argument("--viewport", type=int, nargs=2, default=(1600, 950), metavar=("W", "H"))
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    ap.add_argument("--serve-child", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.serve_child is not None:
        serve_child(args.serve_child)
        return 0
    if not Path(CHROMIUM).exists():
        print(f"bench_dashboard: {CHROMIUM} is missing; install Debian's chromium package", file=sys.stderr)
        return 2
    seconds = 600.0 if args.long else args.seconds
    result = run(seconds, args.warmup, args.long, tuple(args.viewport), quiet=args.json)
    print(json.dumps(result, indent=2) if args.json else table(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
