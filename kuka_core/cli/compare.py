"""`kuka-lab compare [--controller FILE.py]…`: every controller on the same task, one table."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from ..budget import available_memory_bytes
from ..controllers import BUILTINS
from ..export import (
    ExportError,
    export_bundle,
    run_files,
    run_object,
    write_files,
)
from ..interrupt import STOP, finish_writing
from ..labels import run_labels, scenario_label
from ..report import compare_report, summary_cells, summary_columns
from ..runner import Runner, RunResult
from ..scenario import Scenario
from ..user_controller import UserCode
from ._common import EXIT_CODES, EXIT_FAILED, Interrupted, UsageError, emit, emit_json
from ._task import (
    RunInterrupted,
    _add_task_args,
    _call_timeout,
    _check_budget,
    _check_out,
    _checked,
    _max_log_bytes,
    _simulate,
    _task_changes,
    run_json,
    user_code_arg,
)

EXIT_OK = 0

# compare's rows: (controller, gains), from the registry (each built-in's `compare_rows`);
# labels come from labels.run_labels.
COMPARE_RUNS: list[tuple[str, dict[str, Any]]] = [
    (name, dict(gains)) for name, cls in BUILTINS.items() for gains in cls.compare_rows]

COMPARE_EPILOG = f"""Rows: {", ".join(scenario_label(Scenario(controller=n, gains=g)) for n, g in COMPARE_RUNS)}
(impedance_no_damping: impedance without its joint damping term), each with its default
gains on the same task and its own automatic control period unless --dt is given; then a row
per --controller file, labelled by its name (pd.py), with as many of its folders as tell two
files of the same name apart (a/pd.py, b/pd.py). --out DIR writes one folder per row, named
by its label (as run --out), and compare.html, all or nothing.

{EXIT_CODES}"""



def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `compare` to the kuka-lab parser."""
    cmp = sub.add_parser("compare", help="run every controller on the same task and tabulate the metrics",
                         description="Run every controller on the same task and print one row per run.",
                         epilog=COMPARE_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    cmp.add_argument("--controller", metavar="FILE.py[:fn]", action="append", default=[],
                     help="add your own controller file as a row (repeatable)")
    _add_task_args(cmp, "write a folder per run and compare.html there")
    cmp.set_defaults(func=cmd_compare)




def compare_scenarios(changes: dict[str, Any], user_code: list[UserCode] | None = None) -> list[Scenario]:
    """One scenario per compare row, all with the same task `changes` (then one per user file)."""
    rows = [_checked(Scenario(controller=name, gains=dict(gains), **changes)) for name, gains in COMPARE_RUNS]
    return rows + [_checked(Scenario(controller=c.label, user_code=[c], **changes)) for c in user_code or []]


def compare_files(labels: list[str], replay: bool = True) -> list[str]:
    """The files compare --out writes: <label>/<each run file> (one folder per row, named by
    its label from `labels.run_labels`) and compare.html."""
    return [f"{label}/{name}" for label in labels for name in run_files(replay)] + ["compare.html"]


def _check_user_files(codes: list[UserCode]) -> None:
    """Refuse a file given twice (the same file and function: two identical rows)."""
    seen: dict[tuple[str, str], str] = {}
    for code in codes:
        key = (os.path.normpath(Path(code.filename).absolute()), code.function)
        if key in seen:
            raise UsageError(f"compare --controller {code.filename}{'' if code.function == 'controller' else ':' + code.function} "
                             f"is given twice (also as {seen[key]}); each file is one row")
        seen[key] = code.filename


def cmd_compare(args: argparse.Namespace) -> int:
    codes = [user_code_arg(v) for v in args.controller]
    bad = [v for v, c in zip(args.controller, codes, strict=True) if c is None]
    if bad:
        raise UsageError(f"compare --controller takes a controller file (FILE.py or FILE.py:fn), got {bad[0]!r}; "
                         f"the built-in controllers are always in the table")
    user_code = [c for c in codes if c is not None]
    _check_user_files(user_code)
    scenarios = compare_scenarios(_task_changes(args), user_code)
    labels = run_labels(scenarios)  # the rows' names in the table, the JSON, the folders and compare.html
    # compare holds every run's log until the table and files are made: they share the cap.
    cap = _max_log_bytes(args, share=len(scenarios))
    cap_name = f"--max-log-gb, shared by compare's {len(scenarios)} runs"
    _check_out(args.out, compare_files(labels, not args.no_replay))
    # (and the memory: every run's log, and files with --out, are held at once)
    free = available_memory_bytes()
    for s in scenarios:
        _check_budget(s, cap, cap_name, with_files=args.out is not None,
                      available=None if free is None else free // len(scenarios))
    timeout = _call_timeout(args)
    results: list[RunResult] = []
    stopped = None  # what a Ctrl-C during run k stopped: the finished runs 1…k-1 are kept
    n = len(scenarios)
    for k, (s, label) in enumerate(zip(scenarios, labels, strict=True), start=1):
        kept = (f"runs 1–{k - 1} of {n} are kept" if k > 2 else "run 1 is kept" if k == 2 else "no run had finished")
        where = f" and written to {args.out}" if args.out and k > 1 else ""
        try:
            results.append(_simulate(s, cap, args.progress, f"{label} {k}/{n}", cap_name, timeout,
                                     keeping=_keeping(f"({kept}{where})")))
        except RunInterrupted:
            stopped = f"stopped during run {k} of {n} ({label}); {kept}{where}"
            if not results:
                raise Interrupted(f"{stopped}; nothing was written") from None
            break
    labels = labels[:len(results)]
    objs = [run_json(r, label) for r, label in zip(results, labels, strict=True)]
    export_error, written = None, []
    interrupted = stopped
    if args.out:
        files: dict[str, bytes] = {}
        for label, result in zip(labels, results, strict=True):
            files.update({f"{label}/{name}": data for name, data in export_bundle(result, replay=not args.no_replay).items()})
        files["compare.html"] = compare_report(results).encode()
        try:
            with finish_writing(f"{len(results)} run folders and compare.html to {args.out}"):
                written = write_files(files, args.out)
        except ExportError as exc:
            export_error = str(exc)
        except KeyboardInterrupt:
            export_error = f"interrupted while writing {args.out}: nothing was written there"
            interrupted = f"{stopped or 'after every run had finished'}, then while writing {args.out}: nothing " \
                          f"was written there; the table was printed"
        else:
            if STOP.presses and not stopped:
                interrupted = f"during the export to {args.out}, which was finished all the same; the table was printed"
    if args.json:
        if export_error:
            for obj in objs:
                obj["export_error"] = export_error
        emit_json(objs)
    else:
        text_objs = [run_object(r, label) for r, label in zip(results, labels, strict=True)]
        emit(format_table(text_objs))
        for obj in text_objs:
            for w in obj["warnings"]:
                emit(f"warning: {obj['label']}: {w}")
        if written:
            emit(f"wrote {len(written)} files to {args.out} (compare.html, one folder per run)")
    if interrupted:
        if stopped and export_error and interrupted == stopped:
            interrupted = f"{stopped.split(' and written to ')[0]}, but not written: {export_error}"
        raise Interrupted(interrupted)
    if export_error:
        print(f"kuka-lab: error: {export_error} (the results above were printed)", file=sys.stderr)
        return EXIT_FAILED
    return EXIT_OK


def _keeping(text: str) -> Callable[[Runner], str]:
    """What a Ctrl-C during one of compare's runs keeps, for the message at the press."""
    return lambda _runner: text


def format_table(objs: list[dict[str, Any]]) -> str:
    """The compare table as aligned text (label left, numbers right)."""
    n_goals = max(len(o["metrics"]["error_at_goal_m"]) for o in objs)
    rows = [summary_columns(n_goals)] + [summary_cells(o, n_goals) for o in objs]
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)
