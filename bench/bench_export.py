"""Benchmark the dashboard's Export of long sessions: the time from the press to the zip, and
the process's memory while the session runs and while it exports.

    python bench/bench_export.py [--minutes 1 10] [--robot iiwa14] [--no-replay] [--old] [--json]

For each length, a dashboard loop (`SimLoop`, no browser) runs the task "as fast as
possible" until that much simulated time is logged (its rows stream to disk as in the
dashboard: `kuka_core.log_stream`), pauses, and is exported the way the Export button does
(`SimLoop.export_snapshot` → the cut → `stream_export.zip_streamed_run`, replay.html
included unless --no-replay). `--old` also times the previous export, a headless re-run of
the session + `export.export_bundle` (minutes for a 10-minute session).

Memory is the resident set (RssAnon of /proc/self/status: the process's own memory) sampled
every 10 ms: at the first simulated minute and at the end of the run (the loop's memory must
not grow with the run), and the peak during the export above the level before it (also as
VmRSS, which counts the page cache of the memory-mapped log too).

Targets (issue 18 item 5): a 10-minute session exports in ≤ 15 s; memory bounded.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import threading
import time
from itertools import pairwise
from pathlib import Path
from typing import Self


def rss_mb(field: str = "RssAnon") -> float:
    """A resident-set figure of /proc/self/status [MB] (Linux): RssAnon, the process's own
    memory (VmRSS also counts the page cache of the memory-mapped log, which the kernel
    reclaims at will)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return math.nan


class PeakRss:
    """The highest RSS [MB] seen by a 10 ms sampler while in the `with` block."""

    by_label: dict[str, float]

    def __enter__(self) -> Self:
        self.peak, self.peak_vm = rss_mb(), rss_mb("VmRSS")
        self.label, self.by_label = "snapshot", {}  # (the step being run: its own peak)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()
        return self

    def _sample(self) -> None:
        while not self._stop.wait(0.01):
            now = rss_mb()
            self.peak, self.peak_vm = max(self.peak, now), max(self.peak_vm, rss_mb("VmRSS"))
            self.by_label[self.label] = max(self.by_label.get(self.label, 0.0), now)

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()


def one(minutes: float, robot: str, replay: bool, old: bool) -> dict[str, object]:
    from kuka_lab_app.loop import Settings, SimLoop

    from kuka_core.runner import RunResult
    from kuka_core.stream_export import zip_streamed_run

    loop = SimLoop(Settings(robot=robot))
    loop.pacer.speed = math.inf
    loop.start()
    seconds = 60.0 * minutes
    rss_at_1min = math.nan
    t_run = time.perf_counter()
    try:
        loop.post("run_task")
        while not (loop.task_running and loop.status().t >= seconds):
            if math.isnan(rss_at_1min) and loop.task_running and loop.status().t >= 60.0:
                rss_at_1min = rss_mb()
            time.sleep(0.05)
        loop.post("pause")
        while not loop.status().paused:
            time.sleep(0.01)
        run_wall = time.perf_counter() - t_run
        rss_end, vm_end = rss_mb(), rss_mb("VmRSS")
        # A session run at 1× leaves the writer up to date; one simulated "as fast as possible"
        # leaves it behind (CSV formatting ≈ 40 µs a row): wait for it, timed apart.
        t_catch = time.perf_counter()
        stream = loop.stream
        assert stream is not None
        while stream.rows < stream.queued_rows:
            time.sleep(0.01)
        catch_up = time.perf_counter() - t_catch
        with tempfile.TemporaryDirectory() as tmp, PeakRss() as peak:
            t0 = time.perf_counter()
            snap = loop.export_snapshot()
            assert snap is not None, "no on-disk log"
            cut = snap.cut.result(600)
            t_cut = time.perf_counter() - t0
            snap.runner.log = cut.log()
            steps: list[tuple[str, float]] = []
            steps.append(("metrics", time.perf_counter()))
            peak.label = "metrics"
            result = RunResult(snap.runner, snap.wall_s)

            def step(text: str) -> None:
                steps.append((text.split()[0], time.perf_counter()))
                peak.label = text.split()[0]

            zip_streamed_run(result, cut, Path(tmp) / "x.zip", replay=replay, progress=step)
            export_s = time.perf_counter() - t0
            steps.append(("end", time.perf_counter()))
            per_file = {a[0]: round(b[1] - a[1], 2) for a, b in pairwise(steps)}
            size = (Path(tmp) / "x.zip").stat().st_size
            payload = (Path(tmp) / "x.zip").read_bytes()  # (what the download holds in memory)
            del payload
            snap.release()
        out: dict[str, object] = {
            "session_min": minutes, "rows": cut.rows, "run_wall_s": round(run_wall, 1),
            "writer_catch_up_s": round(catch_up, 1),
            "export_s": round(export_s, 2), "cut_wait_s": round(t_cut, 2), "zip_mb": round(size / 1e6, 1),
            "rss_at_1min_mb": round(rss_at_1min, 0), "rss_at_end_mb": round(rss_end, 0),
            "export_peak_anon_above_mb": round(peak.peak - rss_end, 0),
            "export_peak_vmrss_above_mb": round(peak.peak_vm - vm_end, 0), "seconds_per_step": per_file,
            "anon_peak_above_mb_per_step": {k: round(v - rss_end) for k, v in peak.by_label.items()}}
        if old:
            from kuka_core.export import export_bundle
            from kuka_core.runner import Runner

            t0 = time.perf_counter()
            export_bundle(Runner(loop.session_scenario()).run(), replay=replay)
            out["old_export_s"] = round(time.perf_counter() - t0, 1)
        return out
    finally:
        loop.stop()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[1.0, 10.0])
    ap.add_argument("--robot", default="iiwa14")
    ap.add_argument("--no-replay", action="store_true")
    ap.add_argument("--old", action="store_true", help="also time the previous export (a headless re-run)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    rows = [one(m, args.robot, not args.no_replay, args.old) for m in args.minutes]
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        for r in rows:
            print("  ".join(f"{k}={v}" for k, v in r.items()))
    slow = [r for r in rows if float(r["session_min"]) >= 10 and float(r["export_s"]) > 15]  # type: ignore[arg-type]
    if slow:
        print(f"over the 15 s target: {slow}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
