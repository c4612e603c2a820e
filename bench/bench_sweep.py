"""Benchmark `kuka-lab sweep`: throughput on 1 and 2 workers, per-run overhead, Ray vs local.

The runs are the course's 12 s task (two 5 s segments + 2 s hold) of pd at 1 kHz on
iiwa14-course, each with its own P (P = 90 … 110, so every run id differs), into a results
folder (journal, sessions, Parquet, CSV and report included).

(a) Throughput: the same study of N runs on 1 worker and on 2, interleaved (which goes first
    alternates), `--repeats` times; runs/s = N / wall time of the whole `run_sweep` call (the
    pool's start and the report included, the forkserver's once-per-process start not: a
    warm-up sweep runs first) and, in brackets, between the first and the last result
    (steady state), with how many runs were in progress on average. After each pair, what the
    machine itself gives two processes (the task's runs in two processes at once against one
    alone, as in (d)): the 2-worker ratio cannot exceed it, and the share of it the sweep keeps
    is what the sweep's own machinery costs. Issue targets: ≥ 30 runs/s on 2 workers;
    2 workers ≥ 1.8× one.
(b) Per-run overhead beyond the ticks, in this process, in CPU time (time.process_time: what
    the process itself spent, so the other load on a shared machine counts less than in wall
    time): the whole run as a worker does it
    (`worker.run_payload`: decode, Runner, run, metrics, session.json, row) against the ticks
    alone (`Engine.run` of the same run done again at once with the margin updates off: one
    block per run), medians over the runs;
    the rest split into setup (Runner construction: models, plan, IK), the margin updates
    (the compiled engine takes them inside its blocks), and the rest (the block loop,
    metrics, session, row). Issue target: ≤ 5 ms.
(c) Ray vs local for 200 runs on 2 CPUs, when ray is installed: a local Ray is started first
    (its start is not counted), then the same study on each backend. Issue target: Ray
    within 1.3× of local.
(d) Whether two processes slow each other's runs (the cores, shared caches): µs per tick of
    the task's runs back to back in one process alone, in two at once, and alone again.

The machine may be shared: the load average is printed with every section.

    python bench/bench_sweep.py [--runs 120] [--repeats 3] [--sections throughput,overhead,ray,pair] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import msgspec

from kuka_core.sweep.driver import run_sweep
from kuka_core.sweep.grid import make_axis
from kuka_core.sweep.spec import make_study
from kuka_core.sweep.study import Study

TASK = {"robot": "iiwa14-course", "controller": "pd", "dt": 1e-3}  # the default task: 5 + 5 + 2 s


def load() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def study(n: int, low: float = 90.0, high: float = 110.0) -> Study:
    return make_study(TASK, [make_axis("P", f"{low}:{high}:{n}")])


def timed_sweep(s: Study, workers: int, backend: str = "local") -> dict[str, float]:
    """One sweep into a fresh folder: whole wall time and first-to-last-result time [s]."""
    stamps: list[float] = []
    run_walls: list[float] = []

    def on_run(row: dict[str, Any]) -> None:
        stamps.append(time.perf_counter())
        run_walls.append(float(row["wall_s"]))

    with tempfile.TemporaryDirectory(prefix="bench-sweep-") as tmp:
        t0 = time.perf_counter()
        result = run_sweep(s, Path(tmp) / "out", backend=backend, workers=workers, on_run=on_run)
        wall = time.perf_counter() - t0
    assert result.ran == s.count() and not result.lost, "the sweep did not finish"
    steady = stamps[-1] - stamps[0] if len(stamps) > 1 else wall
    # concurrency: the runs' own wall times over the sweep's, i.e. how many ran at once on average
    # (2 with 2 busy workers even where the CPU share they get is that of one: a loaded machine)
    return {"wall_s": wall, "runs_per_s": result.ran / wall, "steady_runs_per_s": (len(stamps) - 1) / steady,
            "concurrency": sum(run_walls) / wall, "first_result_s": stamps[0] - t0 if stamps else wall}


def throughput(n: int, repeats: int, machine_s: float = 1.5) -> dict[str, Any]:
    """(a) Each repeat: the same study on 1 worker and on 2 (which goes first alternates, so a
    drift of the host's speed does not favour one side), then what this machine itself gives
    two processes: the task's runs back to back in one process alone, in two at once, and alone
    again (`machine_s` each; see `pair`). Per repeat: the sweep's ratio wall(1) / wall(2), the
    machine's (two processes' runs per second over one alone's), and their quotient (what the
    sweep keeps of what the cores give). Medians over the repeats."""
    import multiprocessing

    out: dict[str, list[dict[str, float]]] = {"1": [], "2": []}
    ratios: list[float] = []
    machine: list[float] = []
    # The forkserver (which imports kuka-lab once, seconds on a loaded machine) starts with the
    # process's first pool: here, so that neither side pays it.
    timed_sweep(study(2, 70.0, 71.0), 2)
    with multiprocessing.get_context("spawn").Pool(2) as pool:
        pool.starmap(_pair_child, [(0.1,), (0.1,)])  # (the children import kuka-lab and load the arm)
        for k in range(repeats):
            s = study(n, 90.0 + k * 1e-6, 110.0)  # a new study each repeat: nothing to resume
            for w in (("1", "2") if k % 2 == 0 else ("2", "1")):
                out[w].append(timed_sweep(s, int(w)))
                r = out[w][-1]
                print(f"  repeat {k + 1}, {w} worker(s): {r['runs_per_s']:.1f} runs/s (steady {r['steady_runs_per_s']:.1f}, "
                      f"{r['concurrency']:.2f} runs at once, first result after {r['first_result_s']:.2f} s), "
                      f"load {load()}", flush=True)
            ratios.append(out["1"][-1]["wall_s"] / out["2"][-1]["wall_s"])
            m = _machine(pool, machine_s)
            machine.append(m["ratio"])
            print(f"  repeat {k + 1}: sweep 2 / 1 workers {ratios[-1]:.2f}×; the machine: two processes "
                  f"{m['ratio']:.2f}× one ({m['alone_us']:.2f} µs/tick alone, {m['together_us'][0]:.2f} and "
                  f"{m['together_us'][1]:.2f} two at once) → the sweep keeps {ratios[-1] / m['ratio']:.0%}", flush=True)
    med = {w: statistics.median(r["runs_per_s"] for r in rs) for w, rs in out.items()}
    steady = {w: statistics.median(r["steady_runs_per_s"] for r in rs) for w, rs in out.items()}
    return {"runs": n, "repeats": repeats, "runs_per_s": med, "steady_runs_per_s": steady,
            "speedup_2_over_1": statistics.median(ratios), "speedups": ratios,
            "steady_speedup_2_over_1": steady["2"] / steady["1"],
            "machine_2_over_1": statistics.median(machine), "machine": machine,
            "kept": statistics.median(r / m for r, m in zip(ratios, machine, strict=True)),
            "all": out, "load": load()}


def _machine(pool: Any, seconds: float) -> dict[str, Any]:
    """Two processes' throughput over one alone's, for the task's runs back to back: alone,
    both at once, alone again (the mean of the two alone figures, so a drift cancels)."""
    a = pool.apply(_pair_child, (seconds,))
    both = pool.starmap(_pair_child, [(seconds,), (seconds,)])
    b = pool.apply(_pair_child, (seconds,))
    alone = (a + b) / 2
    return {"ratio": (1 / both[0] + 1 / both[1]) * alone, "alone_us": alone, "together_us": both}


def overhead(n: int) -> dict[str, Any]:
    """Per-run CPU time of `worker.run_payload` beyond the ticks themselves. Each run is done
    twice, back to back: (A) as a sweep runs it, timing the engine's blocks (the ticks and the
    stability margins the compiled engine takes inside them) and Runner construction; (B) with
    every margin update switched off, timing the engine's block: the ticks alone. Medians over
    the runs (the machine may be shared: a difference of two 40 ms figures is sensitive to
    what else runs). Overhead = whole(A) − ticks(B); the margins = engine(A) − ticks(B) plus
    the margin updates made in Python in (A)."""
    from kuka_core import engines, runner
    from kuka_core.sweep.ids import canonical_json
    from kuka_core.sweep.study import jobs
    from kuka_core.sweep.worker import run_payload, tune_allocator

    tune_allocator()  # (what every sweep worker does first)
    spent = {"engine": 0.0, "py_margin": 0.0, "setup": 0.0}

    def wrap(cls: Any, name: str, key: str) -> Any:
        original = getattr(cls, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t = time.process_time()
            try:
                return original(*args, **kwargs)
            finally:
                spent[key] += time.process_time() - t

        setattr(cls, name, timed)
        return original

    def timed_run(p: Any) -> dict[str, float]:
        spent.update(engine=0.0, py_margin=0.0, setup=0.0)
        t0 = time.process_time()
        row = run_payload(p)["row"]
        assert row["error"] is None and not row["diverged"]
        return {"whole": time.process_time() - t0, **spent}

    patched = [(engines.NativeEngine, "run", wrap(engines.NativeEngine, "run", "engine")),
               (engines.PythonEngine, "run", wrap(engines.PythonEngine, "run", "engine")),
               (runner.Runner, "_update_margin", wrap(runner.Runner, "_update_margin", "py_margin")),
               (runner.Runner, "__init__", wrap(runner.Runner, "__init__", "setup"))]
    every, with_margins = runner.MARGIN_EVERY_S, runner.Runner._update_margin
    a_runs: list[dict[str, float]] = []
    b_runs: list[dict[str, float]] = []
    try:
        payloads = [(j.index, j.run_id, canonical_json(j.scenario), msgspec.json.encode(j.varied))
                    for j in jobs(study(n + 1))]
        run_payload(payloads[0])  # warm: robot loaded, modules imported (a worker's state after its first run)
        for p in payloads[1:]:
            a_runs.append(timed_run(p))
            # (B): no margin anywhere: one update per 1e9 s (none after t = 0, which is a
            # no-op), so the run is one engine block of ticks only
            runner.MARGIN_EVERY_S = 1e9
            runner.Runner._update_margin = lambda self: None  # type: ignore[method-assign]
            try:
                b_runs.append(timed_run(p))
            finally:
                runner.MARGIN_EVERY_S = every
                runner.Runner._update_margin = with_margins  # type: ignore[method-assign]
    finally:
        for cls, name, original in patched:
            setattr(cls, name, original)

    def med(runs: list[dict[str, float]], key: str) -> float:
        return statistics.median(r[key] for r in runs) * 1e3

    whole, ticks, setup = med(a_runs, "whole"), med(b_runs, "engine"), med(a_runs, "setup")
    margins = statistics.median(a["engine"] - b["engine"] + a["py_margin"] for a, b in zip(a_runs, b_runs, strict=True)) * 1e3
    return {"runs": n, "whole_ms": whole, "ticks_ms": ticks, "overhead_beyond_ticks_ms": whole - ticks,
            "setup_ms": setup, "margin_updates_ms": margins, "after_run_ms": whole - ticks - setup - margins,
            "load": load()}


def ray_vs_local(n: int) -> dict[str, Any]:
    try:
        import ray
    except ImportError:
        return {"skipped": "ray is not installed (pip install 'kuka-lab[cluster]')"}
    t = time.perf_counter()
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    start = time.perf_counter() - t
    try:
        s = study(n, 90.0, 111.0)
        timed_sweep(study(4, 80.0, 81.0), 2, "ray")  # the Ray workers start (and import kuka-lab) here
        on_ray = timed_sweep(s, 2, "ray")
    finally:
        ray.shutdown()
    local = timed_sweep(study(n, 90.0, 111.0 + 1e-6), 2, "local")
    return {"runs": n, "ray_start_s": start, "ray_wall_s": on_ray["wall_s"], "local_wall_s": local["wall_s"],
            "ray_over_local": on_ray["wall_s"] / local["wall_s"], "load": load()}


def _pair_child(seconds: float) -> float:
    """µs per tick of the task's runs done back to back for `seconds` in this process (a first
    run untimed: the tables, the imports)."""
    from kuka_core import Runner, Scenario
    from kuka_core.sweep.worker import tune_allocator

    tune_allocator()
    scenario = Scenario(**TASK)
    Runner(scenario).run()
    t0, ticks = time.perf_counter(), 0
    while time.perf_counter() - t0 < seconds:
        runner = Runner(scenario)
        runner.run()
        ticks += runner.ticks
    return (time.perf_counter() - t0) / ticks * 1e6


def pair(seconds: float = 4.0) -> dict[str, Any]:
    """(d) Whether two processes slow each other's runs: µs per tick (setup and metrics
    included) of the task's runs back to back in one process alone, then in two at once, then
    one alone again. Equal figures: the cores do not contend, and what keeps 2 workers under
    2× lies in the sweep itself (its own process, what does not divide)."""
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    with ctx.Pool(2) as pool:
        alone = pool.apply(_pair_child, (seconds,))
        both = pool.starmap(_pair_child, [(seconds,), (seconds,)])
        again = pool.apply(_pair_child, (seconds,))
    return {"alone_us": [alone, again], "together_us": both, "load": load()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=120, help="runs per throughput sweep (default 120)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sections", default="throughput,overhead,ray,pair")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    sections = args.sections.split(",")
    report: dict[str, Any] = {"cpu_count": os.cpu_count(), "load_before": load()}
    print(f"load average {load()} on {os.cpu_count()} cores", flush=True)
    if "overhead" in sections:
        report["overhead"] = r = overhead(40)
        print(f"(b) per run: whole {r['whole_ms']:.2f} ms, ticks {r['ticks_ms']:.2f} ms → overhead beyond the ticks "
              f"{r['overhead_beyond_ticks_ms']:.2f} ms (setup {r['setup_ms']:.2f}, margin updates "
              f"{r['margin_updates_ms']:.2f}, the rest {r['after_run_ms']:.2f}); load {r['load']}", flush=True)
    if "throughput" in sections:
        report["throughput"] = r = throughput(args.runs, args.repeats)
        print(f"(a) {args.runs} runs: 1 worker {r['runs_per_s']['1']:.1f} runs/s, 2 workers "
              f"{r['runs_per_s']['2']:.1f} runs/s → {r['speedup_2_over_1']:.2f}× (median of "
              f"{', '.join(f'{x:.2f}' for x in r['speedups'])}; steady {r['steady_runs_per_s']['1']:.1f} / "
              f"{r['steady_runs_per_s']['2']:.1f}, {r['steady_speedup_2_over_1']:.2f}×); the machine gives two "
              f"processes {r['machine_2_over_1']:.2f}× one (of {', '.join(f'{x:.2f}' for x in r['machine'])}), "
              f"the sweep keeps {r['kept']:.0%} of it; load {r['load']}", flush=True)
    if "ray" in sections:
        report["ray"] = r = ray_vs_local(200)
        if "skipped" in r:
            print(f"(c) skipped: {r['skipped']}")
        else:
            print(f"(c) 200 runs on 2 CPUs: Ray {r['ray_wall_s']:.2f} s, local {r['local_wall_s']:.2f} s → "
                  f"{r['ray_over_local']:.2f}× (Ray's start {r['ray_start_s']:.1f} s, not counted); load {r['load']}")
    if "pair" in sections:
        report["pair"] = r = pair()
        print(f"(d) the task's runs back to back: one process alone {r['alone_us'][0]:.2f} µs/tick, two at once "
              f"{r['together_us'][0]:.2f} and {r['together_us'][1]:.2f}, alone again {r['alone_us'][1]:.2f}; "
              f"load {r['load']}", flush=True)
    if args.json:
        print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
