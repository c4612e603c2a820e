"""References pinned beside a run: at most three, their metrics table, their traces on a
shared time axis (no viser).

A reference is a `moment.Recording`. Its traces are sampled at the current run's plot times
by the last row recorded at or before each time (no interpolation: the plots show what was
logged; after its end it holds its last row). The
table is `kuka_core.runs_report.metrics_table` (the same as `kuka-lab report`): each
reference's value with its difference to the current run (reference − current).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from kuka_core.runs import OpenedRun
from kuka_core.runs_report import metrics_table, run_names, unique_labels

from .moment import Recording

MAX_REFERENCES = 3
WINDOW_KEYS = ("q", "q_des", "dq", "dq_des", "tau", "x", "x_des")


class References:
    """The pinned references, oldest first (≤ MAX_REFERENCES)."""

    def __init__(self) -> None:
        self.items: list[Recording] = []

    def __len__(self) -> int:
        return len(self.items)

    def add(self, rec: Recording) -> int:
        """Pin `rec`; returns its index. ValueError with a sentence when three are pinned."""
        if len(self.items) >= MAX_REFERENCES:
            raise ValueError(f"{MAX_REFERENCES} references are pinned already: clear one first")
        self.items.append(rec)
        return len(self.items) - 1

    def remove(self, index: int) -> Recording | None:
        """Unpin reference `index` (None if there is none)."""
        return self.items.pop(index) if 0 <= index < len(self.items) else None

    def labels(self) -> list[str]:
        """"ref 1: <name>" … for legends, buttons and the table's header."""
        names = unique_labels(run_names([r.run for r in self.items])) if self.items else []
        return [f"ref {k + 1}: {n}" for k, n in enumerate(names)]


def sample_at(rec: Recording, times: np.ndarray) -> dict[str, np.ndarray]:
    """`rec`'s log fields (WINDOW_KEYS) at `times` [s]: the last row at or before each time
    (its first row before its start, its last row after its end: a reference that stopped
    earlier stays where it stopped — the table's "diverged / stopped" row says when)."""
    times = np.asarray(times, dtype=float)
    rows = np.clip(np.searchsorted(rec.t, times + 1e-12, side="right") - 1, 0, len(rec.t) - 1)
    log = rec.run.log
    out: dict[str, np.ndarray] = {"t": times}
    for key in WINDOW_KEYS:
        out[key] = np.asarray(log.column(key)[rows], dtype=float)
    return out


def comparison_rows(current: OpenedRun | None, refs: References) -> list[list[str]]:
    """The metrics table as text cells (a header row, then one row per metric): the current
    run first when there is one (its differences are then reference − current), else the
    references alone."""
    runs = ([current] if current is not None else []) + [r.run for r in refs.items]
    if not runs:
        return []
    labels = ([f"current: {run_names([current])[0]}"] if current is not None else []) + refs.labels()
    return metrics_table(runs, labels)


def table_html(rows: Sequence[Sequence[str]]) -> str:
    """The table as compact HTML (`data-testid='kuka-compare'`), the header row bold."""
    import html

    if not rows:
        return "<small>No reference pinned.</small>"
    head = "".join(f"<th style='text-align:left;padding:1px 4px'>{html.escape(c)}</th>" for c in rows[0])
    body = "".join("<tr>" + "".join(f"<td style='padding:1px 4px'>{html.escape(c)}</td>" for c in r) + "</tr>"
                   for r in rows[1:])
    return ("<div data-testid='kuka-compare' style='overflow-x:auto;font-size:11px'>"
            f"<table style='border-collapse:collapse'><tr>{head}</tr>{body}</table></div>")


__all__ = ["MAX_REFERENCES", "References", "comparison_rows", "sample_at", "table_html"]
