"""The charts in replay and compare: a recorded run whole, a cursor at the replay time, and
the references' traces dashed beside the current run's.

The charts are the dashboard's own (`app.plots.LivePlots`, specs `CHARTS`); only their data
and series change. The current run's series are built as live (`ChartSpec.build`), each
reference's from its samples at the same times (`compare.sample_at`) with the joint
colours, dashed and thinner, without its desired traces. The cursor is one more series,
NaN (a gap: uPlot draws nothing) except at two points inserted at the replay time τ that span
the chart's values: a vertical line. Series configurations are sent only when they change
(a new reference, replay on/off): uPlot rebuilds a chart on a new configuration.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from viser import uplot

from ..plots import CHARTS, ERROR_FLOOR_MM, LineStyle, LivePlots, Series
from .compare import sample_at
from .moment import Recording

MAX_POINTS = 400  # rows of a whole recorded run in a chart (about one per pixel)
REF_DASH = (2.0, 3.0)  # [px]
CURSOR_STYLE: LineStyle = {"stroke": "#222", "width": 1.5}
CURSOR_SCALE = "cursor"  # the cursor's own y scale, fixed [0, 1]


def thin_rows(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    """Every k-th row of n and the last, ≤ max_points + 1 rows."""
    if n == 0:
        return np.zeros(0, dtype=int)
    step = max(1, int(np.ceil(n / max_points)))
    return np.unique(np.r_[np.arange(0, n, step), n - 1])


def recording_window(rec: Recording, max_points: int = MAX_POINTS) -> dict[str, np.ndarray]:
    """A recording's whole log, thinned to ≤ max_points rows, as a plots window."""
    idx = thin_rows(len(rec.t), max_points)
    log = rec.run.log
    out = {k: np.asarray(log.column(k)[idx], dtype=float) for k in ("q", "q_des", "dq", "dq_des", "tau", "x", "x_des")}
    out["t"] = rec.t[idx]
    return out


def _reference_series(series: Series, label: str) -> Series:
    """A reference's series: the actual traces only (no desired, no limits), dashed."""
    out: Series = []
    for name, y, style in series:
        if name.endswith(" des") or name in ("+limit", "−limit"):
            continue
        out.append((f"{name} · {label}", y, {"stroke": style.get("stroke", "#888"), "width": 1.0, "dash": REF_DASH}))
    return out


def with_cursor(t: np.ndarray, ys: list[np.ndarray], tau: float) -> tuple[np.ndarray, list[np.ndarray]]:
    """`t` and `ys` with three points inserted at time `tau` (each series holding its
    previous sample there), plus the cursor series on its own [0, 1] scale: 0 everywhere
    (the plot's bottom edge) but 1 at the middle inserted point, so it draws a vertical line
    at `tau` from the bottom to the top of the chart."""
    i = int(np.searchsorted(t, tau))
    t2 = np.insert(t, i, [tau, tau, tau])
    prev = max(i - 1, 0)
    out = [np.insert(y, i, [y[prev]] * 3) for y in ys]
    cursor = np.zeros(len(t2))
    cursor[i + 1] = 1.0
    return t2, [*out, cursor]


def _rounded(y: np.ndarray, decimals: int = 7) -> np.ndarray:
    """Rounded as the live charts are, non-finite values as 0 (see the module docstring)."""
    y = np.asarray(y, dtype=float)
    return np.round(np.where(np.isfinite(y), y, 0.0), decimals)


class ComparePlots:
    """Draws windows with references and a cursor into a `LivePlots`' charts."""

    def __init__(self, plots: LivePlots) -> None:
        self.plots = plots
        self._live_series: dict[str, tuple[Any, ...]] = {k: tuple(h.series) for k, h in plots.handles.items()}
        self._sent: dict[str, tuple[str, ...]] = {}

    def draw(self, window: dict[str, np.ndarray], refs: Sequence[tuple[str, Recording]],
             cursor: float | None) -> int:
        """The visible charts from `window` (the current run), `refs` ((label, recording)
        pairs) sampled at the window's times, and a cursor at `cursor` [s] (None: none).
        Returns how many charts were drawn."""
        if not window or window["t"].size < 2:
            return 0
        t = np.asarray(window["t"], dtype=float)
        samples = [(label, sample_at(rec, t)) for label, rec in refs]
        drawn = 0
        with self.plots.server.atomic():  # a chart's new series and data arrive together
            drawn = self._draw(t, window, samples, cursor)
        return drawn

    def _draw(self, t: np.ndarray, window: dict[str, np.ndarray], samples: list[tuple[str, dict[str, np.ndarray]]],
              cursor: float | None) -> int:
        drawn = 0
        for spec in CHARTS:
            handle = self.plots.handles[spec.key]
            if not handle.visible:
                continue
            series = spec.build(window, self.plots.arm)
            for label, w in samples:
                series += _reference_series(spec.build(w, self.plots.arm), label)
            ys = [np.asarray(y, dtype=float) for _, y, _ in series]
            if spec.key == "error":
                ys = [np.maximum(y, ERROR_FLOOR_MM) for y in ys]
            tt = t
            labels = [lab for lab, _, _ in series]
            styles: list[LineStyle] = [st for _, _, st in series]
            if cursor is not None:
                tt, ys = with_cursor(t, ys, cursor)
            key = tuple(labels) + (("replay time",) if cursor is not None else ())
            if self._sent.get(spec.key) != key:
                scales = dict(handle.scales or {})
                if CURSOR_SCALE not in scales:
                    handle.scales = {**scales, CURSOR_SCALE: uplot.Scale(auto=False, range=(0.0, 1.0))}
                cursor_series = ((uplot.Series(label="replay time", scale=CURSOR_SCALE, **CURSOR_STYLE),)
                                 if cursor is not None else ())
                handle.series = (uplot.Series(label="t [s]"),
                                 *[uplot.Series(label=lab, **st) for lab, st in zip(labels, styles, strict=True)],
                                 *cursor_series)
                self._sent[spec.key] = key
            handle.data = (_rounded(tt), *[_rounded(y) for y in ys])
            drawn += 1
        return drawn

    def restore_live(self) -> None:
        """The live charts' own series back (replay over, no reference left)."""
        with self.plots.server.atomic():
            for key, handle in self.plots.handles.items():
                if key in self._sent:
                    handle.series = self._live_series[key]
                    # data of the live series' count until the next live update (a chart
                    # whose data and series disagree fails in the browser)
                    handle.data = tuple(np.zeros(2) for _ in self._live_series[key])
        self._sent.clear()

    @property
    def active(self) -> bool:
        """Whether a chart shows replay or compare series now (the live update must not draw)."""
        return bool(self._sent)


__all__ = ["MAX_POINTS", "ComparePlots", "recording_window", "thin_rows", "with_cursor"]
