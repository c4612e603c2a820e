"""`kuka-lab report RUN… --out cmp.html`: recorded runs side by side, in one offline page."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..export import ExportError, check_out_dir, write_files
from ..run_json import json_safe
from ..runs import OpenedRun, RunFileError, open_run
from ..runs_report import metrics_table, run_names, runs_report, unique_labels
from ._common import EXIT_CODES, EXIT_FAILED, UsageError, emit, emit_json

EXIT_OK = 0

REPORT_EPILOG = f"""Each RUN is a run folder (kuka-lab run --out DIR), an exported zip (the dashboard's
Export), or a session file with its log.npz or log.csv beside it; they are read, never
re-run (a session with embedded code is shown from its log, its code is not executed).
The first RUN is the current one (solid lines); the others are drawn dashed, and the table
gives each one's difference to the first. Labels are the folder or file names, made unique.

{EXIT_CODES}"""


def register(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add `report` to the kuka-lab parser."""
    rp = sub.add_parser("report", help="compare recorded runs (folders, zips, session files) in one offline page",
                        description="Read recorded runs and write one offline HTML page with their traces "
                                    "overlaid and their metrics side by side.",
                        epilog=REPORT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    rp.add_argument("runs", nargs="+", metavar="RUN", help="a run folder, an exported .zip or a session.json")
    rp.add_argument("--out", metavar="FILE.html", required=True, help="the page to write (its folder is made if missing)")
    rp.add_argument("--json", action="store_true", help="print the runs' metrics as JSON (a list)")
    rp.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    out = Path(args.out)
    if out.suffix.lower() not in (".html", ".htm"):
        raise UsageError(f"--out must name an .html file, got {args.out!r}")
    try:
        check_out_dir(out.parent, [out.name])
    except ExportError as exc:
        raise UsageError(str(exc)) from None
    runs: list[OpenedRun] = []
    for path in args.runs:
        try:
            runs.append(open_run(path))
        except RunFileError as exc:
            raise UsageError(str(exc)) from None
    labels = unique_labels(run_names(runs))
    page = runs_report(runs, labels, out_dir=out.parent.resolve())
    try:
        write_files({out.name: page.encode()}, out.parent)
    except ExportError as exc:
        _print_runs(args, runs, labels)
        print(f"kuka-lab: error: {exc} (the results above were printed)", file=sys.stderr)
        return EXIT_FAILED
    _print_runs(args, runs, labels)
    if not args.json:
        emit(f"wrote {out}")
    return EXIT_OK


def _print_runs(args: argparse.Namespace, runs: list[OpenedRun], labels: list[str]) -> None:
    """The runs' metrics on stdout: JSON objects, or the report's table as aligned text."""
    if args.json:
        emit_json([json_safe({"label": label, "source": str(r.source), "kind": r.kind, "controller": r.label,
                              "robot": r.session.scenario.robot, "dt": r.dt, "metrics": r.metrics,
                              "diverged": r.diverged, "stopped_at_s": r.stopped_at_s, "stop_reason": r.stop_reason,
                              "warnings": r.warnings}) for label, r in zip(labels, runs, strict=True)])
        return
    rows = metrics_table(runs, labels)
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for k, row in enumerate(rows):
        emit("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(row, widths, strict=True))))
        if k == 0:
            emit("  ".join("-" * w for w in widths))


__all__ = ["cmd_report", "register"]
