"""Running a study: check it, open its folder, hand the runs not yet done to a backend, record
each as it ends, and compact the journal into the results and the report.

Everything that can be refused is refused before the first run (`study.check_study`, the
size, the folder); from then on nothing finished is lost: Ctrl-C (`SweepInterrupted`) and a
dead worker (`backends.WorkerLost`) both stop the sweep with the finished runs recorded and
compacted, and the same call again does only the runs still missing.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec

from .backends import WorkerLost, make_backend
from .errors import SweepError
from .folder import ResultsFolder
from .ids import canonical_json
from .study import CONFIRM_ABOVE, Study, check_study, jobs
from .table import to_table, write_results
from .worker import Payload

if TYPE_CHECKING:
    import pyarrow as pa


@dataclass
class SweepResult:
    """What a sweep did: every recorded row of the study (`table`), how many runs it ran now,
    how many were already in the folder, and how it ended."""

    table: pa.Table
    total: int  # runs in the study (distinct runs: with --samples, a repeated draw is one run)
    ran: int = 0  # finished in this call
    skipped: int = 0  # already recorded in the folder
    wall_s: float = 0.0  # this call's running time (after the checks) [s]
    files: list[str] = field(default_factory=list)
    lost: str | None = None  # a worker died: the sentence
    export_error: str | None = None  # results.parquet/.csv or report.html could not be written: the sentence
    interrupted: bool = False

    @property
    def failed(self) -> int:
        """Rows the Runner refused (their "error" column)."""
        return sum(1 for e in self.table.column("error").to_pylist() if e) if self.table.num_rows else 0

    @property
    def diverged(self) -> int:
        if not self.table.num_rows or "diverged" not in self.table.column_names:
            return 0
        return sum(1 for d in self.table.column("diverged").to_pylist() if d)


class SweepInterrupted(Exception):
    """Ctrl-C during a sweep: the finished runs are recorded; carries the result so far."""

    def __init__(self, result: SweepResult) -> None:
        super().__init__("interrupted")
        self.result = result


def run_sweep(study: Study, out: str | Path | None = None, backend: str = "local", workers: int | None = None,
              address: str | None = None, yes: bool = False, max_log_bytes: int | None = None,
              on_start: Callable[[int, int], None] | None = None,
              on_run: Callable[[dict[str, Any]], None] | None = None) -> SweepResult:
    """Run every run of `study` not already recorded in `out` (None: keep nothing on disk).

    `on_start(total, already_done)` is called once the checks passed, `on_run(row)` after each
    run is recorded (a progress bar). SweepError before anything ran for bad input;
    SweepInterrupted on Ctrl-C; the result's `lost` says when a worker died.
    """
    check_study(study)
    total = study.count()
    if total == 0:
        raise SweepError("the study has no runs (an axis without values)")
    if total > CONFIRM_ABOVE and not yes:
        raise SweepError(f"this study has {study.describe_count()}, more than {CONFIRM_ABOVE:,}; pass --yes "
                         f"(Python: yes=True) to run them all, or use --samples N")
    if study.samples is not None:  # a repeated draw is the same run, made once: count the distinct runs
        total = sum(1 for _ in jobs(study))
    folder = ResultsFolder(out, study, total) if out is not None else None
    done = folder.done() if folder is not None else set()
    robots = study.robots()
    runner = make_backend(backend, workers, robots, address, max_log_bytes)
    result = SweepResult(table=to_table([], study.axes), total=total, skipped=len(done))
    rows: list[dict[str, Any]] = []  # (the rows themselves when there is no folder to journal them)
    t0 = time.perf_counter()
    try:
        if folder is not None:
            folder.open()
        if on_start is not None:
            on_start(total, len(done))
        for res in runner.results(_payloads(study, done), total - len(done)):
            if folder is not None:
                folder.record(res["row"], res["session"])
            else:
                rows.append(res["row"])
            result.ran += 1
            if on_run is not None:
                on_run(res["row"])
    except WorkerLost as exc:
        result.lost = str(exc)
    except KeyboardInterrupt:
        result.interrupted = True
        runner.close()
        _finish(result, study, folder, rows, t0)
        raise SweepInterrupted(result) from None
    finally:
        if not result.interrupted:
            runner.close()
        if folder is not None:
            folder.close()
    _finish(result, study, folder, rows, t0)
    return result


def _payloads(study: Study, done: set[str]) -> Iterator[Payload]:
    """The runs still to do, as what a worker receives."""
    for job in jobs(study):
        if job.run_id not in done:
            yield (job.index, job.run_id, canonical_json(job.scenario), msgspec.json.encode(job.varied))


def _finish(result: SweepResult, study: Study, folder: ResultsFolder | None, rows: list[dict[str, Any]],
            t0: float) -> None:
    """Compact the journal (or the rows kept in memory) into the table and the files."""
    result.wall_s = time.perf_counter() - t0
    all_rows = folder.rows() if folder is not None else sorted(rows, key=lambda r: int(r["index"]))
    result.table = to_table(all_rows, study.axes)
    if folder is not None and all_rows:
        from .folder import write_atomic
        from .report import sweep_report

        try:
            written = write_results(result.table, folder.path)
            write_atomic(folder.path / "report.html", sweep_report(result.table, study).encode())
        except OSError as exc:  # a full disk: the journal has every run; the same command compacts again
            result.export_error = (f"cannot write the results to {folder.path}: {exc.strerror or exc} (every run is "
                                   f"in its journal.jsonl; the same command writes them once it can)")
            return
        result.files = [str(p) for p in [*written, folder.path / "report.html"]]


__all__ = ["SweepInterrupted", "SweepResult", "run_sweep"]
