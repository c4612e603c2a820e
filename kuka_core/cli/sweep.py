"""`kuka-lab sweep --grid P=… --grid D=… --out DIR | --spec study.toml`: many runs, one table."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from .. import progress
from ..controllers import CONTROLLERS
from ..sweep.backends import cpu_count
from ..sweep.best import ranked_rows, verdict
from ..sweep.driver import SweepInterrupted, SweepResult, run_sweep
from ..sweep.errors import SweepError
from ..sweep.grid import Axis, parse_axis, shown_value
from ..sweep.spec import controller_files, make_study, read_study_file, study_parts
from ..sweep.study import CONFIRM_ABOVE, Study
from ._common import EXIT_FAILED, EXIT_OK, Interrupted, UsageError, emit, emit_json
from ._task import _add_plant_args, _add_task_args, _max_log_bytes, _parse_gains, _plant_changes, _task_changes

BEST_SHOWN = 5

SWEEP_EPILOG = f"""Grids: NAME=a,b,c (a list) or NAME=a:b:n (n values from a to b, ends included);
--log-grid NAME=a:b:n spaces them geometrically. NAME is a gain of the controller(s) (P, D,
K, …; D[6] is joint 6 alone, 0-based as the log's columns, the others keeping their value),
or a scenario field: controller, robot, dt, segment_time, hold_time, duration, substeps,
integrator, gravity_comp, joint_damping, saturate, rotor_inertia (on,off), joint_limits,
controller_model, engine. A gain varies the controllers that have it. Every other flag
fixes its field for all runs. --samples N draws N runs at random instead (seeded by
--seed): a:b[:n] uniformly in [a, b] (log-uniformly with --log-grid), a list by choice.
--spec study.toml holds the same (README: "Sweeps"); flags given with it override it.

DIR gets results.parquet and results.csv (one row per run: run id, each varied value,
the metrics of run --json, diverged, max stability margin, wall time), report.html
(heatmaps, the stability map, the best runs) and runs/<id>/session.json, which
`kuka-lab run --session` re-runs bit for bit. Runs are recorded as they end (journal.jsonl):
the same command again skips the runs already done, after Ctrl-C or a kill. A study of
more than {CONFIRM_ABOVE:,} runs needs --yes.

exit codes:
  0  every run done (diverged runs are results: see the diverged column)
  1  not everything could be delivered: a worker died, the Runner refused a run (its
     row has "error"), or the results could not be written; what finished is recorded
  2  refused before running: bad input, one line on stderr; nothing is written
  130  interrupted (Ctrl-C); the finished runs are kept, the same command goes on"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `sweep` to the kuka-lab parser."""
    p = sub.add_parser("sweep", help="run a grid (or random samples) of gains, controllers, robots and switches",
                       description="Run every combination of the varied values (each a scenario, as `run`)\n"
                                   "on every core or a Ray cluster, and tabulate them.",
                       epilog=SWEEP_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--spec", metavar="STUDY.toml", help="a study file (TOML): fixed fields, [grid], [sample], …")
    p.add_argument("--controller", metavar="NAME|FILE.py[:fn]", action="append", default=[],
                   help=f"one of: {', '.join(CONTROLLERS)}, or your own file; repeat to vary it (default pd)")
    p.add_argument("--grid", metavar="NAME=VALUES", action=_AxisFlag, default=[],
                   help="vary NAME over a,b,c or a:b:n (repeatable: the runs are the product)")
    p.add_argument("--log-grid", metavar="NAME=VALUES", action=_AxisFlag, default=[],
                   help="vary NAME over a:b:n in geometric progression")
    p.add_argument("--samples", type=int, metavar="N", help="N random runs from the axes instead of the grid")
    p.add_argument("--seed", type=int, metavar="S", help="seed of --samples (default 0)")
    p.add_argument("--gains", metavar="JSON", help='fixed gains for every run, e.g. \'{"P": 100}\'')
    _add_plant_args(p)
    p.add_argument("--workers", type=int, metavar="N", help="processes (default: every core; 0: in this process)")
    p.add_argument("--backend", choices=["local", "ray"], default="local",
                   help="local process pool (default) or Ray (pip install 'kuka-lab[cluster]')")
    p.add_argument("--address", metavar="ADDR", help="--backend ray: the cluster's address (HOST:PORT, ray://HOST:PORT "
                   "or auto); default: start a local Ray")
    p.add_argument("--yes", action="store_true", help=f"run a study of more than {CONFIRM_ABOVE:,} runs")
    _add_task_args(p, "the results folder (required): results.parquet/.csv, report.html, runs/<id>/session.json")
    for action in p._actions:  # the shared task flags' help, as these mean it for a sweep
        if action.dest == "json":
            action.help = "print a JSON summary: counts, files, runs/s and the best runs"
        elif action.dest == "max_log_gb":
            action.help = "cap on the memory of each run's log [GB = 1e9 bytes] (default 2)"
    p.set_defaults(func=cmd_sweep)


def study_from_args(args: argparse.Namespace) -> Study:
    """The study of the flags, over the study file's when --spec is given."""
    try:
        fixed, axes, samples, seed = (study_parts(read_study_file(args.spec), args.spec) if args.spec
                                      else ({}, [], None, 0))
        # (the study file's controller paths are read from its folder; the flags' from here)
        folders = {name: Path(args.spec).parent for name in controller_files(fixed, axes)} if args.spec else {}
        # (in the order given: the first two numeric axes are the maps' x and y)
        flag_axes = [parse_axis(t, log=True, flag="--log-grid") if flag == "--log-grid" else parse_axis(t)
                     for flag, t in getattr(args, "axis_flags", [])]
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    changes = _task_changes(args)
    changes.update(_plant_changes(args))
    for name in args.controller:
        folders.pop(name, None)
    if len(args.controller) == 1:
        changes["controller"] = args.controller[0]
    elif args.controller:
        try:
            flag_axes.append(_controller_axis(args.controller))
        except SweepError as exc:
            raise UsageError(str(exc)) from None
    if args.gains is not None:
        fixed["gains"] = {**fixed.get("gains", {}), **_parse_gains(args.gains)}
    fixed.update(changes)
    given = {a.name for a in flag_axes} | set(changes)  # a flag wins over the study file's axis of that name
    axes = [a for a in axes if a.name not in given] + flag_axes
    if args.samples is not None:
        samples = args.samples
    if args.seed is not None:
        seed = args.seed
    try:
        return make_study(fixed, axes, samples, seed, folders)
    except SweepError as exc:
        raise UsageError(str(exc)) from None


def _controller_axis(names: list[str]) -> Axis:
    from ..sweep.grid import make_axis

    return make_axis("controller", names, False, "--controller")


def cmd_sweep(args: argparse.Namespace) -> int:
    if not args.out:
        raise UsageError("sweep needs --out DIR: the folder for results.parquet, results.csv, report.html and the "
                         "runs' sessions")
    study = study_from_args(args)
    bar: Any = None

    def on_start(total: int, done: int) -> None:
        nonlocal bar
        bar = progress.bar(total, "sweep", "run", forced=args.progress, initial=done)

    def on_run(_row: dict[str, Any]) -> None:
        bar.update(1)

    try:
        result = run_sweep(study, args.out, backend=args.backend, workers=args.workers, address=args.address,
                           yes=args.yes, max_log_bytes=_max_log_bytes(args), on_start=on_start, on_run=on_run)
    except SweepError as exc:
        raise UsageError(str(exc)) from None
    except SweepInterrupted as stop:
        raise Interrupted(_interrupted(stop.result, args.out)) from None
    finally:
        if bar is not None:
            bar.close()
    obj = summary(result, study, args)
    if args.json:
        emit_json(obj)
    else:
        _print(obj, result, study)
    if result.lost:
        print(f"kuka-lab: error: {result.lost}", file=sys.stderr)
    if result.export_error:
        print(f"kuka-lab: error: {result.export_error}", file=sys.stderr)
    if result.failed:
        first = next(e for e in result.table.column("error").to_pylist() if e)
        print(f"kuka-lab: error: {result.failed} {'run was' if result.failed == 1 else 'runs were'} refused by the Runner (their rows have \"error\"); the "
              f"first: {first}", file=sys.stderr)
    return EXIT_FAILED if (result.lost or result.failed or result.export_error) else EXIT_OK


def _interrupted(result: SweepResult, out: str) -> str:
    done = result.table.num_rows
    return (f"stopped after {result.ran} runs of this call ({done} of {result.total} recorded in {out}, with "
            f"results.parquet, results.csv and report.html of them); the same command goes on from there")


def summary(result: SweepResult, study: Study, args: argparse.Namespace) -> dict[str, Any]:
    """sweep --json: counts, files, throughput and the best runs (the rows are in results.*)."""
    rows = result.table.to_pylist()
    best = ranked_rows(rows)
    described = study.describe_count()
    if study.samples is not None and result.total < study.samples:  # (draws that repeated one: the same run)
        described += f" ({result.total} distinct run{'' if result.total == 1 else 's'}; the others repeated a draw)"
    return {"out": args.out, "study": described, "runs": result.total, "recorded": len(rows),
            "ran": result.ran, "skipped": result.skipped, "diverged": result.diverged, "failed": result.failed,
            "lost": result.lost, "export_error": result.export_error, "backend": args.backend,
            "workers": (cpu_count() if args.workers is None else args.workers) if args.backend == "local" else args.workers,
            "wall_s": result.wall_s,
            "runs_per_s": result.ran / result.wall_s if result.wall_s > 0 else None, "files": result.files,
            "best": best[:BEST_SHOWN]}


class _AxisFlag(argparse.Action):
    """--grid / --log-grid: appended to its own list and, with the flag, to `axis_flags`, which
    keeps the order of both as given (the report's maps take the first two numeric axes)."""

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        # (new lists, as argparse's own "append" makes: the default [] is shared between parses)
        setattr(namespace, self.dest, [*(getattr(namespace, self.dest, None) or []), values])
        namespace.axis_flags = [*(getattr(namespace, "axis_flags", None) or []), (option_string, values)]


def _where(backend: str, workers: int | None) -> str:
    """Where the runs ran, for the summary line: "local, 2 workers", "in this process", "ray"."""
    if backend != "local":
        return backend if workers is None else f"{backend}, {workers} CPUs"
    return "in this process" if workers == 0 else f"local, {workers} worker{'' if workers == 1 else 's'}"


def _print(obj: dict[str, Any], result: SweepResult, study: Study) -> None:
    rate = f", {obj['runs_per_s']:.1f} runs/s" if obj["runs_per_s"] else ""
    emit(f"sweep: {obj['study']} · ran {obj['ran']}, {obj['skipped']} already done · {obj['diverged']} diverged · "
         f"{obj['wall_s']:.1f} s{rate} ({_where(obj['backend'], obj['workers'])})")
    names = [a.name for a in study.axes]
    for k, r in enumerate(obj["best"], start=1):
        values = " ".join(f"{n}={shown_value(r.get(n))}" for n in names)  # (— : a gain this run's law does not have)
        emit(f"  best {k}: {values}  goal error {r['max_goal_error_m'] * 1e3:.3f} mm · rms "
             f"{r['rms_error_m'] * 1e3:.3f} mm · {verdict(r)} · run {r['run_id']}")
    if obj["files"]:
        # (the runs' sessions are written as each run ends: this call wrote those of the runs it ran)
        sessions = (f" and {obj['ran']} session{'' if obj['ran'] == 1 else 's'} in {obj['out']}/runs/" if obj["ran"]
                    else f" ({obj['recorded']} sessions were already in {obj['out']}/runs/)")
        emit("wrote " + ", ".join(obj["files"]) + sessions)

