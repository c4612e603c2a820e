"""One offline HTML page comparing recorded runs (`kuka-lab report RUN… --out cmp.html`).

The runs are read from their files (`runs.open_run`: nothing is re-simulated). The first
run is the current one, drawn solid; the others are references, drawn dashed in the same
plots, each in its own colour and named by its label in every legend. A metrics table
gives each run's errors at the goals, rms and max tracking error, settling time, effort,
largest stability margin and how it ended, with each reference's difference to the first
run (reference − current). plotly.js is embedded from the installed plotly package, as in
every report (`report.py`); traces are thinned to ≤ `report.MAX_POINTS` samples, float32.
"""

from __future__ import annotations

import html
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .metrics import SETTLE_TOL_M
from .report import (
    DESIRED,
    MAX_POINTS,
    RUN_COLORS,
    _add_marks,
    _card,
    _fig_html,
    _layout,
    _mm,
    _num,
    _page,
)
from .runs import OpenedRun
from .timeline import goal_schedules

if TYPE_CHECKING:
    import plotly.graph_objects as go

ROWS: list[tuple[str, str]] = [  # (metric key, row title); error_at_goal_m expands to one row per goal
    ("error_at_goal_m", "error at goal {k} [mm]"), ("final_error_m", "final error [mm]"),
    ("rms_error_m", "rms tracking error [mm]"), ("max_error_m", "max tracking error [mm]"),
    ("settling_time_s", "settling time [s]"), ("effort", "effort ∫‖τ‖² dt [N²·m²·s]"),
    ("max_stability_margin", "max stability margin"),
]


def unique_labels(names: Sequence[str]) -> list[str]:
    """`names` made unique for legends and table headers: a repeated name gets " (2)",
    " (3)", … after its second, third occurrence (the first keeps it)."""
    seen: dict[str, int] = {}
    taken = set(names)
    out = []
    for name in names:
        seen[name] = seen.get(name, 0) + 1
        label, k = name, seen[name]
        while k > 1 and (label := f"{name} ({k})") in taken:
            k += 1
        taken.add(label)
        out.append(label)
    return out


def run_names(runs: Sequence[OpenedRun]) -> list[str]:
    """A name per run: its folder or file name, with the controller's label when that
    says more (`pd` for out/pd, `impedance · session-1` otherwise)."""
    return [r.name if r.name == r.label else f"{r.label} · {r.name}" for r in runs]


def _metric_cells(run: OpenedRun, key: str, k: int | None) -> float | None:
    v = run.metrics.get(key)
    if k is not None:
        v = v[k] if isinstance(v, list) and k < len(v) else None
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def _fmt(key: str, v: float | None, delta: bool = False) -> str:
    if v is None:
        return "—"
    sign = "+" if delta and v > 0 else ""
    if key.endswith("_m"):
        return sign + _mm(v)
    if key.endswith("_s"):
        return sign + _num(v, ".3f")
    return sign + _num(v, ".4g")


def metrics_table(runs: Sequence[OpenedRun], labels: Sequence[str]) -> list[list[str]]:
    """The table as text cells: a header row, then one row per metric; each reference
    column holds "value (Δ vs the first run)"."""
    n_goals = max(len(r.metrics.get("error_at_goal_m") or []) for r in runs)
    header = ["", *labels]
    rows = [header, ["controller", *(r.label for r in runs)], ["robot", *(r.session.scenario.robot for r in runs)],
            ["dt [ms]", *(_num(r.dt * 1e3, "g") for r in runs)]]
    for key, title in ROWS:
        for k in range(n_goals) if key == "error_at_goal_m" else [None]:
            values = [_metric_cells(r, key, k) for r in runs]
            cells = [_fmt(key, values[0])]
            for v in values[1:]:
                d = None if v is None or values[0] is None else v - values[0]
                cells.append(_fmt(key, v) + ("" if d is None else f" ({_fmt(key, d, delta=True)})"))
            rows.append([title.format(k=(k or 0) + 1), *cells])
    rows.append(["diverged / stopped", *(_ending(r) for r in runs)])
    return rows


def _ending(run: OpenedRun) -> str:
    if not run.diverged:
        return "no"
    at = "" if run.stopped_at_s is None else f"at {run.stopped_at_s:.3f} s"
    return f"{at}: {run.stop_reason}" if run.stop_reason else (at or "yes")


def _thin(run: OpenedRun) -> dict[str, np.ndarray]:
    """The log thinned to ≤ MAX_POINTS rows (every k-th plus the last), float32, with the
    distance to the goal being approached [mm]."""
    log = run.log
    t = log.column("t")
    n = len(t)
    stride = max(1, math.ceil(n / MAX_POINTS))
    idx = np.unique(np.r_[np.arange(0, n, stride), max(n - 1, 0)]) if n else np.zeros(0, dtype=int)
    out = {k: np.asarray(log.column(k)[idx], dtype=np.float32) for k in ("t", "q", "tau", "x", "x_des")}
    schedule = goal_schedules(run.scenario, t)[-1][1]
    goals = schedule.requested
    ti, x, x_des = t[idx], log.column("x")[idx], log.column("x_des")[idx]
    active = np.minimum(np.searchsorted(np.asarray(schedule.due), ti - 1e-12), len(goals) - 1)
    out["goal_mm"] = (np.linalg.norm(goals[active] - x, axis=1) * 1e3).astype(np.float32)
    out["track_mm"] = (np.linalg.norm(x_des - x, axis=1) * 1e3).astype(np.float32)
    return out


def _line(k: int) -> dict[str, Any]:
    """Run k's line: the current run (k = 0) solid and wider, the references dashed."""
    return {"color": RUN_COLORS[k % len(RUN_COLORS)], "width": 2.0 if k == 0 else 1.5,
            **({} if k == 0 else {"dash": "dash"})}


def _overlay_grid(data: list[dict[str, np.ndarray]], labels: Sequence[str], key: str, names: list[str],
                  marks: list[tuple[float, str, str]], cols: int) -> go.Figure:
    """Small multiples of column `key` (one cell per component), every run overlaid."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    rows = math.ceil(len(names) / cols)
    fig = make_subplots(rows=rows, cols=cols, shared_xaxes=True, subplot_titles=names,
                        vertical_spacing=min(0.08, 0.3 / rows), horizontal_spacing=0.07)
    for k, (d, label) in enumerate(zip(data, labels, strict=True)):
        for i, name in enumerate(names):
            if i >= d[key].shape[1]:
                continue  # an arm with fewer joints
            fig.add_trace(go.Scatter(x=d["t"], y=d[key][:, i], name=label, legendgroup=label, showlegend=i == 0,
                                     line=_line(k), hovertemplate=f"{html.escape(label)} {name} %{{y:.4g}}<extra></extra>"),
                          row=i // cols + 1, col=i % cols + 1)
    _layout(fig, height=max(260, 190 * rows))
    _add_marks(fig, marks, label_row=False)
    fig.update_xaxes(title_text="t [s]", row=rows)
    return fig


def _error_overlay(data: list[dict[str, np.ndarray]], labels: Sequence[str], key: str,
                   marks: list[tuple[float, str, str]]) -> go.Figure:
    import plotly.graph_objects as go

    fig = go.Figure()
    floor = np.float32(1e-4)  # mm; a log axis cannot show 0
    for k, (d, label) in enumerate(zip(data, labels, strict=True)):
        fig.add_trace(go.Scatter(x=d["t"], y=np.maximum(d[key], floor), name=label, line=_line(k)))
    fig.add_hrect(y0=1e-4, y1=SETTLE_TOL_M * 1e3, fillcolor="rgba(46,160,67,0.08)", line_width=0)
    _layout(fig, height=420)
    fig.update_yaxes(type="log", title_text="error [mm]", exponentformat="power")
    fig.update_xaxes(title_text="t [s]")
    _add_marks(fig, marks)
    return fig


def _replay_links(runs: Sequence[OpenedRun], labels: Sequence[str], out_dir: Path | None) -> str:
    """Links to the runs' replay.html files that sit beside them (folders and session files)."""
    items = []
    for run, label in zip(runs, labels, strict=True):
        folder = run.source if run.kind == "folder" else run.source.parent if run.kind == "session" else None
        page = None if folder is None else folder / "replay.html"
        if page is not None and page.is_file():
            href = os.path.relpath(page, out_dir) if out_dir is not None else str(page)
            items.append(f'<li><a href="{html.escape(Path(href).as_posix())}">{html.escape(label)}</a></li>')
    return "" if not items else _card("3D replays", f"<ul>{''.join(items)}</ul>")


def runs_report(runs: Sequence[OpenedRun], labels: Sequence[str] | None = None, out_dir: Path | None = None,
                created: str = "") -> str:
    """The comparison page of `runs` (the first is the current one; see the module
    docstring). `labels`: one unique name per run (default: `unique_labels(run_names(runs))`);
    `out_dir`: where the page will be written, for relative links to the runs' replays."""
    if not runs:
        raise ValueError("a comparison needs at least one run")
    labels = list(labels) if labels is not None else unique_labels(run_names(runs))
    if len(set(labels)) != len(labels):
        raise ValueError(f"the labels must be unique, got {labels}")
    table = metrics_table(runs, labels)
    head = "".join(f'<th class="{"num" if i else ""}">{html.escape(c)}</th>' for i, c in enumerate(table[0]))
    body_rows = "".join("<tr>" + "".join(f'<td class="{"num" if i else ""}">{html.escape(c)}</td>'
                                          for i, c in enumerate(row)) + "</tr>" for row in table[1:])
    sources = "".join(f"<li><b>{html.escape(label)}</b>: <code>{html.escape(str(r.source))}</code> ({r.kind})</li>"
                      for label, r in zip(labels, runs, strict=True))
    caption = (f"The first run ({html.escape(labels[0])}) is the current one, drawn solid; each other column "
               f"gives its value and, in brackets, its difference to the first run. Errors at each goal's due "
               f"time; rms and max of ‖x_des − x‖; settling: time after the last goal is due until the arm "
               f"stays within {SETTLE_TOL_M * 1e3:g} mm; the stability margin dt·λmax(M⁻¹(D_eff + dt/2·K_eff)) "
               f"is known only for runs exported with their run.json (— otherwise).")
    body = [_card("Runs", f'<div class="scroll"><table class="wide"><tr>{head}</tr>{body_rows}</table></div>'
                  f'<p class="caption">{caption}</p><ul>{sources}</ul>')]
    warnings = [f"{label}: {w}" for label, r in zip(labels, runs, strict=True) for w in r.warnings]
    if warnings:
        body.append(_card("Warnings", '<ul class="warnings">' + "".join(f"<li>{html.escape(w)}</li>"
                                                                         for w in warnings) + "</ul>"))
    body.append(_replay_links(runs, labels, out_dir))
    data = [_thin(r) for r in runs]
    t_end = float(data[0]["t"][-1]) if len(data[0]["t"]) else 0.0
    due = goal_schedules(runs[0].scenario, runs[0].log.column("t"))[-1][1].due
    marks = [(float(tg), f"goal {k + 1} due", DESIRED) for k, tg in enumerate(due) if tg <= t_end + 1e-9]
    n = max(d["q"].shape[1] for d in data)
    figures = [
        ("Distance to the goal being approached ‖goal − x‖ [mm]", _error_overlay(data, labels, "goal_mm", marks),
         "Dashed vertical lines: the first run's goal due times; the band is the settling tolerance."),
        ("Tracking error ‖x_des − x‖ [mm]", _error_overlay(data, labels, "track_mm", marks), ""),
        ("End-effector position [m]", _overlay_grid(data, labels, "x", list("xyz"), marks, cols=3), "World frame."),
        ("Joint positions [rad]", _overlay_grid(data, labels, "q", [f"q{i}" for i in range(n)], marks, cols=2), ""),
        ("Joint torques [N·m]", _overlay_grid(data, labels, "tau", [f"tau{i}" for i in range(n)], marks, cols=2),
         "Motor torque held over each tick (after saturation)."),
    ]
    for k, (name, fig, cap) in enumerate(figures):
        body.append(_card(name, _fig_html(fig, f"fig-{k}") + (f'<p class="caption">{html.escape(cap)}</p>' if cap else "")))
    robots = sorted({r.session.scenario.robot for r in runs})
    subtitle = f"{len(runs)} runs · {', '.join(robots)} · current: {labels[0]}"
    return _page(f"kuka-lab report — {', '.join(labels)}", "run comparison", subtitle, "".join(body), created)


__all__ = ["metrics_table", "run_names", "runs_report", "unique_labels"]
