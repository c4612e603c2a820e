"""A sweep's results folder in the dashboard (`serve --open DIR`, DIR from `kuka-lab sweep --out`):
a heatmap of one metric over the first two varied numeric axes, diverged cells marked, and
the gains of one cell loaded into the live controller.

viser's plotly widget reports no clicks, so a cell is chosen with two dropdowns holding the
grid's own values (one per axis; exact values, so a log grid such as 10, 31.6, 100 reads as
it is, and no value between grid points can be picked) or from a dropdown of the best runs;
the chosen cell is outlined in the figure and *Load these gains* sends that run's gains.
Values given from Python (`SweepView.select`) snap to the nearest grid point (`snap`).

Loading goes through the dashboard's one gain path: the sweep's robot and controller are
selected first with the Run tab's own dropdowns (their callbacks post the `robot` and
`controller` commands), and once the sim thread has applied them the gains go through
`GainsPanel.set_values` (the widgets show them, `gains` commands carry them). The gains a cell
loads are every gain its run started with, as its session.json resolved them (`cell_gains`).

The first half of the module reads the folder and builds the grid (no viser; tested in
tests/test_sweep_view.py), the second half is the panel.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np
import viser

from kuka_core.runs import OpenedRun, RunFileError, open_run
from kuka_core.sweep.best import ranked, sampled_unstable, verdict
from kuka_core.sweep.folder import FORMAT, JOURNAL, RUNS, STUDY, StudyFile, read_journal
from kuka_core.sweep.grid import Axis, shown_value
from kuka_core.sweep.study import Study

if TYPE_CHECKING:
    import plotly.graph_objects as go

RESULTS = "results.parquet"
BEST_ROWS = 10
NOT_BEST = "— (the cell chosen is not among them)"
LOAD_WAIT_S = 30.0  # how long a load waits for the sim thread to switch the robot / controller
_MM = 1e3


# -- the folder ------------------------------------------------------------------------------
@dataclass(frozen=True)
class Metric:
    """A heatmap's quantity: the results column, its factor to the unit shown, log colours."""

    label: str
    column: str
    scale: float
    unit: str
    log: bool


METRICS: dict[str, Metric] = {m.label: m for m in (
    Metric("error at the goals [mm]", "max_goal_error_m", _MM, "mm", True),
    Metric("settling time [s]", "settling_time_s", 1.0, "s", False),
    Metric("largest stability margin", "max_stability_margin", 1.0, "", True),
)}


@dataclass
class OpenedSweep:
    """A sweep's results folder as read: its study and one row per finished run."""

    path: Path
    study: Study
    rows: list[dict[str, Any]]

    @property
    def name(self) -> str:
        return self.path.name


def is_sweep_folder(path: str | Path) -> bool:
    """Whether `path` is a sweep's results folder, by content: a study.json of format
    "kuka-lab-sweep" and its results (results.parquet, or the journal of a sweep still running
    or stopped)."""
    p = Path(path)
    if not (p.is_dir() and (p / STUDY).is_file() and ((p / RESULTS).is_file() or (p / JOURNAL).is_file())):
        return False
    try:
        head = msgspec.json.decode((p / STUDY).read_bytes())
    except (OSError, msgspec.DecodeError):
        return False
    return isinstance(head, dict) and head.get("format") == FORMAT


def open_sweep(path: str | Path) -> OpenedSweep:
    """Read a sweep's folder: the study, and the rows of results.parquet (the journal's when
    the sweep has not compacted them yet). RunFileError with one sentence when it cannot."""
    p = Path(path)
    try:
        study = msgspec.json.decode((p / STUDY).read_bytes(), type=StudyFile).study
    except (OSError, msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise RunFileError(f"{p / STUDY} is not a readable sweep study ({exc})") from None
    if (p / RESULTS).is_file():
        import pyarrow.parquet as pq

        try:
            rows = pq.read_table(p / RESULTS).to_pylist()
        except (OSError, ValueError) as exc:  # (pyarrow's ArrowInvalid is a ValueError)
            raise RunFileError(f"{p / RESULTS} is truncated or damaged ({exc})") from None
    else:
        rows = read_journal(p / JOURNAL)
    if not rows:
        raise RunFileError(f"{p} is a sweep's folder with no finished run yet: nothing to show")
    return OpenedSweep(p, study, rows)


def open_any(path: str | Path) -> OpenedRun | OpenedSweep:
    """What `serve --open PATH` opens: a sweep's results folder, else a recorded run (a zip, a
    run folder, a session file). A folder that is neither gets one sentence saying so."""
    p = Path(path)
    if is_sweep_folder(p):
        return open_sweep(p)
    if p.is_dir() and not (p / "session.json").exists() and not any(p.glob("*/session.json")):
        raise RunFileError(f"{p} is neither a recorded run (no session.json) nor a sweep's results folder "
                           f"(no {STUDY} with {RESULTS} or {JOURNAL}): give a folder from `kuka-lab run --out` "
                           f"or `kuka-lab sweep --out`")
    return open_run(p)


# -- the grid ---------------------------------------------------------------------------------
def numeric_axes(study: Study, rows: list[dict[str, Any]]) -> list[Axis]:
    """The varied axes with at least two numeric values among the rows (the heatmap's
    candidates, the same rule as report.html's)."""
    out = []
    for a in study.axes:
        values = {r.get(a.name) for r in rows if r.get(a.name) is not None}
        if a.kind in ("gain", "float", "int") and len(values) >= 2 and all(
                isinstance(v, (int, float)) and not isinstance(v, bool) for v in values):
            out.append(a)
    return out


def snap(values: list[float], v: float, log: bool = False) -> int:
    """The index of the grid value nearest `v` (by |log v − log value| on a log axis, where
    the grid is geometric, else by |v − value|)."""
    arr = np.asarray(values, dtype=float)
    if log and v > 0 and np.all(arr > 0):
        return int(np.argmin(np.abs(np.log(arr) - math.log(v))))
    return int(np.argmin(np.abs(arr - v)))


def _key(v: Any) -> Any:
    return "on" if v is True else "off" if v is False else v


@dataclass
class SweepGrid:
    """One slice of a sweep on the grid x × y: `cells[(i, j)]` is the run at x[i], y[j] (i over
    x, j over y); `slices` are the combinations of the other varied values (one grid each)."""

    x: Axis
    y: Axis
    xs: list[float]
    ys: list[float]
    cells: dict[tuple[int, int], dict[str, Any]]
    slices: list[str] = field(default_factory=list)
    slice: str = ""
    sampled: bool = False  # random samples: each run its own x and y, a scatter rather than a grid

    @classmethod
    def build(cls, sweep: OpenedSweep, slice_label: str | None = None) -> SweepGrid:
        """The grid over the first two numeric axes for the slice `slice_label` (default: the
        first). RunFileError when the study varies fewer than two numeric values."""
        numeric = numeric_axes(sweep.study, sweep.rows)
        if len(numeric) < 2:
            raise RunFileError(f"{sweep.path} varies {len(numeric)} numeric value{'' if len(numeric) == 1 else 's'} "
                               f"({', '.join(a.name for a in numeric) or 'none'}): a heatmap needs two "
                               f"(its report.html shows it)")
        x, y = numeric[:2]
        rest = [a for a in sweep.study.axes if a not in (x, y) and not sweep.study.drawn(a)]
        groups: dict[str, list[dict[str, Any]]] = {}
        for r in sweep.rows:
            label = ", ".join(f"{a.name} = {_key(r.get(a.name))}" for a in rest) or "all runs"
            groups.setdefault(label, []).append(r)
        chosen = slice_label if slice_label in groups else next(iter(groups))
        rows = [r for r in groups[chosen] if r.get(x.name) is not None and r.get(y.name) is not None]
        xs = sorted({float(r[x.name]) for r in rows})
        ys = sorted({float(r[y.name]) for r in rows})
        ix, iy = {v: i for i, v in enumerate(xs)}, {v: j for j, v in enumerate(ys)}
        cells = {(ix[float(r[x.name])], iy[float(r[y.name])]): r for r in rows}
        return cls(x, y, xs, ys, cells, list(groups), chosen, sweep.study.samples is not None)

    def choose(self, i: int, j: int, previous: tuple[int, int]) -> tuple[int, int]:
        """The cell that the dropdowns' (i, j) selects, coming from `previous`. On a grid, (i, j)
        itself. For random samples, where almost every (x, y) pair is empty, the run that has the
        value just chosen (x if it changed, else y), so a dropdown always leads to a run."""
        if not self.sampled or (i, j) in self.cells:
            return i, j
        if i != previous[0]:
            return next((c for c in self.cells if c[0] == i), (i, j))
        return next((c for c in self.cells if c[1] == j), (i, j))

    def z(self, metric: Metric) -> np.ndarray:
        """The metric per cell, shape (len(ys), len(xs)) as plotly's z, in the metric's unit;
        NaN where there is no run, the run was refused, or it has no value (a run that
        diverged before a goal was due has no error at the goals)."""
        out = np.full((len(self.ys), len(self.xs)), np.nan)
        for (i, j), r in self.cells.items():
            v = r.get(metric.column)
            if v is not None and not r.get("error") and math.isfinite(float(v)):
                out[j, i] = float(v) * metric.scale
        return out

    def diverged(self) -> list[tuple[int, int]]:
        """The cells (i, j) whose run diverged."""
        return sorted(k for k, r in self.cells.items() if r.get("diverged"))

    def best(self, n: int = BEST_ROWS) -> list[tuple[int, int]]:
        """Up to n cells whose run reached its goals, in report.html's order (kuka_core/sweep/best.py:
        the sampled-control stable ones first, each group by the error at the goals, then rms)."""
        return [k for k, _ in ranked(self.cells.items(), lambda kr: kr[1])[:n]]

    def label(self, cell: tuple[int, int]) -> str:
        """"P = 100, D = 2: 3.1 mm" — a cell as the best-runs dropdown lists it."""
        i, j = cell
        r = self.cells.get(cell, {})
        err = r.get("max_goal_error_m")
        tail = "diverged" if r.get("diverged") else "—" if err is None else f"{err * _MM:.3g} mm"
        if sampled_unstable(r) and not r.get("diverged"):
            tail += ", unstable (margin ≥ 2)"
        return f"{self.x.name} = {self.xs[i]:g}, {self.y.name} = {self.ys[j]:g}: {tail}"


@dataclass(frozen=True)
class CellGains:
    """What loading a cell sets: the run's controller and robot, every gain it started with,
    and its control period dt [s] (told, not set)."""

    run_id: str
    controller: str
    robot: str
    gains: dict[str, Any]
    dt: float | None


def cell_gains(sweep: OpenedSweep, row: dict[str, Any]) -> CellGains:
    """The gains of one run, from its runs/<id>/session.json (what `kuka-lab run --session`
    re-runs): the scenario's controller, robot and every gain the run started with (the
    controller's defaults on that arm, the study's fixed gains, the cell's varied values;
    a per-joint axis such as D[6] already inside its vector). RunFileError when the session
    is missing or unreadable."""
    from kuka_core.session import load_session

    path = sweep.path / RUNS / str(row["run_id"]) / "session.json"
    try:
        scenario = load_session(path)  # (the gains the run resolved, complete: `Session.replay_scenario`)
    except ValueError as exc:  # SessionError: missing, unreadable, not a session
        raise RunFileError(f"that run's session cannot be read: {exc}") from None
    return CellGains(str(row["run_id"]), scenario.controller, scenario.robot, dict(scenario.gains), scenario.dt)


# -- the figure --------------------------------------------------------------------------------
def heatmap_figure(grid: SweepGrid, metric: Metric, cell: tuple[int, int] | None) -> go.Figure:
    """The heatmap of `metric` (log₁₀ colours for a log metric; the hover shows the value),
    ✕ on the diverged cells, a white square around `cell`."""
    import plotly.graph_objects as go

    if grid.sampled:
        return _scatter_figure(grid, metric, cell)
    z = grid.z(metric)
    with np.errstate(divide="ignore", invalid="ignore"):
        colour = np.log10(np.maximum(z, 1e-9)) if metric.log else z
    # Categories, not numbers, on the axes: every grid value gets one equal cell (a log grid
    # would otherwise squeeze its small values), labelled as the dropdowns show it.
    xl, yl = [f"{v:g}" for v in grid.xs], [f"{v:g}" for v in grid.ys]
    unit = f" {metric.unit}" if metric.unit else ""
    fig = go.Figure(go.Heatmap(
        x=xl, y=yl, z=_gaps(colour), customdata=_gaps(z),
        colorscale="Viridis", hoverongaps=False,
        colorbar={"title": {"text": f"log₁₀{unit or ' value'}" if metric.log else unit.strip() or "value"},
                  "thickness": 12},
        hovertemplate=f"{grid.x.name} %{{x}}<br>{grid.y.name} %{{y}}<br>%{{customdata:.4g}}{unit}<extra></extra>"))
    div = grid.diverged()
    if div:
        fig.add_trace(go.Scatter(x=[xl[i] for i, _ in div], y=[yl[j] for _, j in div], mode="markers",
                                 marker={"symbol": "x", "size": 14, "color": "rgb(220,40,40)"},
                                 name="diverged", hoverinfo="name"))
    if cell is not None:
        i, j = cell
        fig.add_shape(type="rect", x0=i - 0.5, x1=i + 0.5, y0=j - 0.5, y1=j + 0.5, xref="x", yref="y",
                      line={"color": "white", "width": 3})
    fig.update_layout(margin={"l": 50, "r": 10, "t": 30, "b": 45}, height=330, showlegend=bool(div),
                      legend={"orientation": "h", "y": 1.08, "x": 0}, paper_bgcolor="rgba(0,0,0,0)",
                      title={"text": metric.label, "font": {"size": 12}, "x": 0.02, "y": 0.99},
                      xaxis={"title": grid.x.name, "type": "category"},
                      yaxis={"title": grid.y.name, "type": "category"})
    return fig


def _scatter_figure(grid: SweepGrid, metric: Metric, cell: tuple[int, int] | None) -> go.Figure:
    """Random samples: one marker per run at its (x, y) on numeric axes (log for a log-drawn
    axis), coloured by `metric` as the heatmap is; ✕ on the diverged runs, a ring around `cell`."""
    import plotly.graph_objects as go

    keys = sorted(grid.cells)
    xs = [grid.xs[i] for i, _ in keys]
    ys = [grid.ys[j] for _, j in keys]
    z = grid.z(metric)
    values = [float(z[j, i]) for i, j in keys]
    with np.errstate(divide="ignore", invalid="ignore"):
        colour = [math.log10(max(v, 1e-9)) if metric.log and math.isfinite(v) else v for v in values]
    unit = f" {metric.unit}" if metric.unit else ""
    # (a run without this metric, e.g. one that diverged before its goals were due, is a hollow
    # ring: a NaN colour would draw it grey, like a value at the scale's dark end)
    has = [k for k, c in enumerate(colour) if math.isfinite(c)]
    fig = go.Figure(go.Scatter(
        x=[xs[k] for k in has], y=[ys[k] for k in has], mode="markers", customdata=[values[k] for k in has],
        marker={"size": 11, "color": np.asarray([colour[k] for k in has], dtype=float), "colorscale": "Viridis",
                "showscale": bool(has), "line": {"width": 0.5, "color": "#666"},
                "colorbar": {"title": {"text": f"log₁₀{unit or ' value'}" if metric.log else unit.strip() or "value",
                                       "side": "right"}, "thickness": 12}},
        name="runs", hovertemplate=f"{grid.x.name} %{{x:.4g}}<br>{grid.y.name} %{{y:.4g}}<br>"
                                   f"%{{customdata:.4g}}{unit}<extra></extra>"))
    none = [k for k in range(len(colour)) if k not in set(has)]
    if none:
        fig.add_trace(go.Scatter(x=[xs[k] for k in none], y=[ys[k] for k in none], mode="markers",
                                 marker={"size": 9, "color": "rgba(0,0,0,0)", "line": {"width": 1.5, "color": "#888"}},
                                 name="no value (e.g. diverged first)", hoverinfo="name"))
    div = grid.diverged()
    if div:
        fig.add_trace(go.Scatter(x=[grid.xs[i] for i, _ in div], y=[grid.ys[j] for _, j in div], mode="markers",
                                 marker={"symbol": "x", "size": 14, "color": "rgb(220,40,40)"},
                                 name="diverged", hoverinfo="name"))
    if cell is not None and cell in grid.cells:
        fig.add_trace(go.Scatter(x=[grid.xs[cell[0]]], y=[grid.ys[cell[1]]], mode="markers", hoverinfo="skip",
                                 marker={"size": 20, "color": "rgba(0,0,0,0)", "line": {"width": 3, "color": "#ff6c0a"}},
                                 name="chosen", showlegend=False))
    fig.update_layout(margin={"l": 50, "r": 10, "t": 30, "b": 45}, height=330, showlegend=bool(div or none),
                      legend={"orientation": "h", "y": 1.08, "x": 0}, paper_bgcolor="rgba(0,0,0,0)",
                      title={"text": metric.label, "font": {"size": 12}, "x": 0.02, "y": 0.99},
                      xaxis={"title": grid.x.name, "type": "log" if grid.x.log else "linear"},
                      yaxis={"title": grid.y.name, "type": "log" if grid.y.log else "linear"})
    return fig


# -- the panel ---------------------------------------------------------------------------------
class SweepView:
    """The sweep's folder in the Replay tab of `dash` (`server.Dashboard`): metric and slice
    dropdowns, the heatmap, the cell's two values, the best runs, *Load these gains*."""

    def __init__(self, dash: Any, sweep: OpenedSweep) -> None:
        self.dash, self.sweep = dash, sweep
        self.grid = SweepGrid.build(sweep)
        best = self.grid.best()
        self.cell: tuple[int, int] = best[0] if best else next(iter(self.grid.cells))
        self.metric = next(iter(METRICS.values()))
        self.loaded: CellGains | None = None  # the last cell loaded (tests read it)
        self.loading = threading.Lock()
        gui = dash.server.gui
        with dash.panel.runs_tab, gui.add_folder(f"Sweep {sweep.name}") as self.folder:
            gui.add_markdown(f"<small>{sweep.study.describe_recorded(len(sweep.rows))}; ✕ diverged. "
                             f"Choose a cell with the two values (or a best run), then load its gains into "
                             f"the live controller.</small>")
            self.metric_dd = gui.add_dropdown("Show", tuple(METRICS), initial_value=self.metric.label)
            self.slice_dd = gui.add_dropdown("Slice", tuple(self.grid.slices), initial_value=self.grid.slice,
                                             visible=len(self.grid.slices) > 1)
            self.plot = gui.add_plotly(heatmap_figure(self.grid, self.metric, self.cell), aspect=1.2,
                                       config={"displayModeBar": False})  # (its bar hid the title; hover stays)
            placeholder = ("…",)  # (viser needs an option; `_fill` puts the grid's in)
            self.x_dd = gui.add_dropdown(self.grid.x.name, placeholder)
            self.y_dd = gui.add_dropdown(self.grid.y.name, placeholder)
            self.best_dd = gui.add_dropdown("Best runs", placeholder)
            self.info = gui.add_markdown("")
            self.load = gui.add_button("Load these gains", icon=viser.Icon.DOWNLOAD)
        self._fill()
        on = dash.ui.callback
        self.metric_dd.on_update(on(lambda e: self._metric_chosen()))
        self.slice_dd.on_update(on(lambda e: self._slice_chosen()))
        self.x_dd.on_update(on(lambda e: self._axis_chosen()))
        self.y_dd.on_update(on(lambda e: self._axis_chosen()))
        self.best_dd.on_update(on(lambda e: self._best_chosen()))
        self.load.on_click(on(lambda e: self.load_cell(e.client)))

    # -- choosing ------------------------------------------------------------------------------
    def _fill(self) -> None:
        """The dropdowns' options and values from the grid and the chosen cell."""
        g = self.grid
        self.x_dd.options = tuple(f"{v:g}" for v in g.xs)
        self.y_dd.options = tuple(f"{v:g}" for v in g.ys)
        best = g.best()
        self.best_dd.options = (NOT_BEST, *(g.label(c) for c in best))
        self._show()

    def _show(self) -> None:
        i, j = self.cell
        g = self.grid
        self.x_dd.value, self.y_dd.value = f"{g.xs[i]:g}", f"{g.ys[j]:g}"
        self.best_dd.value = g.label(self.cell) if self.cell in g.best() else NOT_BEST
        self.plot.figure = heatmap_figure(g, self.metric, self.cell)
        r = g.cells.get(self.cell)
        if r is None:
            self.info.content = "<small>No run at this cell.</small>"
        else:
            how = (f"diverged at {r.get('diverged_at_s') or 0:.3g} s ({r.get('diverged_reason') or '?'})"
                   if r.get("diverged") else verdict(r))
            err, st = r.get("max_goal_error_m"), r.get("settling_time_s")
            # (the run's other varied values: a sampled run drew its own of each)
            others = ", ".join(f"{a.name} = {shown_value(r.get(a.name))}" for a in self.sweep.study.axes
                               if a not in (g.x, g.y))
            self.info.content = (f"<small>run `{r['run_id']}`{f' ({others})' if others else ''}: {how}; error at the goals "
                                 f"{'—' if err is None else f'{err * _MM:.3g} mm'}, settling "
                                 f"{'—' if st is None else f'{st:.3g} s'}</small>")
        self.load.disabled = r is None

    def select(self, x: float, y: float) -> tuple[int, int]:
        """Choose the cell nearest (x, y) (snapped to the grid) and show it; returns (i, j)."""
        self.cell = (snap(self.grid.xs, x, self.grid.x.log), snap(self.grid.ys, y, self.grid.y.log))
        self.dash.ui.call(self._show)
        return self.cell

    def _axis_chosen(self) -> None:
        i = snap(self.grid.xs, float(self.x_dd.value))
        j = snap(self.grid.ys, float(self.y_dd.value))
        cell = self.grid.choose(i, j, self.cell)
        if cell != self.cell:
            self.cell = cell
            self._show()

    def _best_chosen(self) -> None:
        labels = {self.grid.label(c): c for c in self.grid.best()}
        cell = labels.get(self.best_dd.value)
        if cell is not None and cell != self.cell:
            self.cell = cell
            self._show()

    def _metric_chosen(self) -> None:
        self.metric = METRICS[self.metric_dd.value]
        self._show()

    def _slice_chosen(self) -> None:
        self.grid = SweepGrid.build(self.sweep, self.slice_dd.value)
        best = self.grid.best()
        self.cell = best[0] if best else next(iter(self.grid.cells))
        self._fill()

    # -- loading -------------------------------------------------------------------------------
    def load_cell(self, client: viser.ClientHandle | None = None) -> None:
        """Load the chosen cell's gains into the live controller (on a worker thread: the robot
        and controller switches are waited for)."""
        row = self.grid.cells.get(self.cell)
        notices = self.dash.panel.notices
        if row is None:
            notices.tell(client, "error", "No run at this cell: choose another.")
            return
        try:
            target = cell_gains(self.sweep, row)
        except RunFileError as exc:
            notices.tell(client, "error", f"Cannot load that run's gains: {exc}")
            return
        if not self.loading.acquire(blocking=False):
            notices.tell(client, "info", "Still loading the previous cell's gains.")
            return
        threading.Thread(target=self._load_steps, args=(target, client), name="kuka-lab-sweep-load",
                         daemon=True).start()

    def _load_steps(self, t: CellGains, client: viser.ClientHandle | None) -> None:
        dash, panel, loop = self.dash, self.dash.panel, self.dash.loop
        try:
            if loop.settings.robot != t.robot:
                if t.robot not in panel.robot.options:
                    panel.notices.tell(client, "error", f"This dashboard has no robot {t.robot!r}: nothing loaded.")
                    return
                dash.ui.call(setattr, panel.robot, "value", t.robot)  # its callback posts the robot command
                if not _wait(lambda: loop.settings.robot == t.robot and panel.gains.robot.name == t.robot
                             and dash.scene.robot.name == t.robot):
                    panel.notices.tell(client, "error", f"The switch to {t.robot} did not happen: nothing loaded.")
                    return
                self._settle()
            if panel.controller.value != t.controller or loop.settings.controller != t.controller:
                if t.controller not in panel.controller.options:
                    panel.notices.tell(client, "error", f"This dashboard has no controller {t.controller!r}.")
                    return
                dash.ui.call(setattr, panel.controller, "value", t.controller)  # posts the controller command
                if not _wait(lambda: loop.settings.controller == t.controller):
                    panel.notices.tell(client, "error", f"The switch to {t.controller} did not happen.")
                    return
            self._settle()
            dash.ui.call(self._post_gains, t, client)
        finally:
            self.loading.release()

    def _settle(self, rounds: int = 3) -> None:
        """Let the dashboard finish what a switch set off before the gains are set: the panel's
        rebuild for the new arm runs on viser's event loop and sets the rotor switch, whose own
        callback posts a command and rebuilds the gain widgets again; each round waits for the
        event loop's queue (a barrier) and for the sim thread's mailbox to be drained."""
        for _ in range(rounds):
            self.dash.ui.wait()
            _wait(lambda: not len(self.dash.loop.mailbox), timeout=5.0)
            time.sleep(0.05)  # (drained is not yet applied: the sim thread applies at once after)

    def _post_gains(self, t: CellGains, client: viser.ClientHandle | None) -> None:
        gains_panel = self.dash.panel.gains
        gains_panel.set_values(t.controller, t.gains, client)
        self.loaded = t
        i, j = self.cell
        dt = "" if t.dt is None else f" The sweep ran at dt = {t.dt * 1e3:g} ms (Run tab: Control period)."
        self.dash.panel.notices.tell(
            client, "info", f"Loaded run {t.run_id}'s gains ({self.grid.x.name} = {self.grid.xs[i]:g}, "
                            f"{self.grid.y.name} = {self.grid.ys[j]:g}) into {t.controller} on {t.robot}.{dt}")


def _gaps(a: np.ndarray) -> list[list[float | None]]:
    """A 2-D array as plotly's rows, NaN as None (a gap, drawn blank)."""
    return [[float(v) if math.isfinite(v) else None for v in row] for row in a]


def _wait(done: Any, timeout: float = LOAD_WAIT_S) -> bool:
    """Poll `done()` every 20 ms for up to `timeout` s (the sim thread applies commands at the
    start of a tick; the UI thread rebuilds the panel for a new arm)."""
    end = time.monotonic() + timeout
    while not done():
        if time.monotonic() > end:
            return False
        time.sleep(0.02)
    return True


__all__ = ["METRICS", "CellGains", "Metric", "OpenedSweep", "SweepGrid", "SweepView", "cell_gains", "heatmap_figure",
           "is_sweep_folder", "numeric_axes", "open_any", "open_sweep", "snap"]
