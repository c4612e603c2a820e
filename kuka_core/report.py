"""Offline HTML reports: one self-contained file per run (`run_report`) or per comparison
(`compare_report`).

plotly.js comes from the installed plotly package and is embedded once per page; no http(s)
script source, so a report opens without a network. Long logs are thinned to at most
`MAX_POINTS` samples per trace (every k-th tick plus the last; fine for the smooth motions
here, though a fast chatter shows aliased) and sent as float32, so a 12 s run is ~5 MB, most
of it plotly.js. plotly is imported only when a report is built (kuka_core imports no plotly
at import time).
"""

from __future__ import annotations

import copy
import html
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from .labels import run_labels
from .metrics import SETTLE_TOL_M
from .robot import ROBOTS
from .run_json import run_object
from .runner import RunResult
from .session import package_versions
from .strict_json import REASON_SUFFIX

if TYPE_CHECKING:  # plotly is imported where a figure is drawn (a report is optional)
    import plotly.graph_objects as go

MAX_POINTS = 5000
BRAND = "rgb(255,108,10)"  # KUKA orange
INK = "#2b2d31"
DESIRED = "#50535a"
ERROR = "rgb(220,40,40)"
XYZ_COLORS = ("rgb(214,39,40)", "rgb(44,160,44)", "rgb(31,119,180)")
RUN_COLORS = ("rgb(255,108,10)", "rgb(31,119,180)", "rgb(44,160,44)", "rgb(148,103,189)", "rgb(214,39,40)",
              "rgb(140,86,75)", "rgb(227,119,194)", "rgb(23,190,207)", "rgb(188,189,34)", "rgb(127,127,127)")

CSS = """
:root { --brand: rgb(255,108,10); --ink: #2b2d31; --muted: #6b6f76; --border: #dcdde0; --alt: #f4f4f2;
        --error: rgb(220,40,40); --warn: rgb(230,160,0); --ok: rgb(46,160,67); }
* { box-sizing: border-box; }
body { margin: 0; background: var(--alt); color: var(--ink);
       font: 14px/1.45 "Inter", "Helvetica Neue", Arial, sans-serif; }
header { background: #fff; border-bottom: 4px solid var(--brand); padding: 14px 28px; display: flex;
         align-items: baseline; gap: 18px; flex-wrap: wrap; }
header .mark { font-weight: 800; font-size: 20px; letter-spacing: .02em; }
header .mark span { color: var(--brand); }
header h1 { font-size: 18px; margin: 0; font-weight: 600; }
header .sub { color: var(--muted); }
main { max-width: 1280px; margin: 0 auto; padding: 18px 28px 40px; }
.banner { border-radius: 6px; padding: 10px 14px; margin: 0 0 16px; font-weight: 600; color: #fff; }
.banner.error { background: var(--error); }
.banner.ok { background: var(--ok); }
.grid { display: grid; grid-template-columns: repeat(auto-fit, minmax(380px, 1fr)); gap: 16px; }
.card { background: #fff; border: 1px solid var(--border); border-radius: 6px; padding: 12px 16px; margin-bottom: 16px; }
.card h2 { font-size: 15px; margin: 0 0 8px; padding-left: 8px; border-left: 4px solid var(--brand); }
.card p.caption { color: var(--muted); margin: 4px 0 0; font-size: 13px; }
table { border-collapse: collapse; width: 100%; }
th, td { text-align: left; padding: 4px 8px; border-bottom: 1px solid var(--border); vertical-align: top; }
th { font-weight: 600; color: var(--muted); white-space: nowrap; }
td.num, th.num { text-align: right; font-family: "JetBrains Mono", "DejaVu Sans Mono", monospace;
                 font-variant-numeric: tabular-nums; white-space: nowrap; }
td.val { text-align: right; font-family: "JetBrains Mono", "DejaVu Sans Mono", monospace; font-size: 12.5px;
         overflow-wrap: anywhere; }
.grid > .card { min-width: 0; }
.scroll { overflow-x: auto; }
table.wide th { background: var(--alt); }
tr.bad td { color: var(--error); }
code, .mono { font-family: "JetBrains Mono", "DejaVu Sans Mono", monospace; font-size: 12.5px; }
ul.warnings { margin: 0; padding-left: 20px; }
ul.warnings li { margin: 2px 0; }
ul.warnings li::marker { color: var(--warn); }
p.replay { margin: 0 0 16px; font-weight: 600; }
p.replay a { color: var(--brand); }
p.replay .sub { color: var(--muted); font-weight: 400; }
footer { color: var(--muted); font-size: 12px; text-align: center; padding: 0 0 24px; }
"""


# -- tables shared with the CLI --------------------------------------------------------------
def summary_columns(n_goals: int) -> list[str]:
    """Column titles of the one-row-per-run summary (CLI table and compare report)."""
    return (["label", "dt ms"] + [f"goal {k + 1} mm" for k in range(n_goals)]
            + ["final mm", "rms mm", "max mm", "settling s", "effort", "diverged"])


def summary_cells(run: dict[str, Any], n_goals: int) -> list[str]:
    """One run object's (export.run_object) cells for `summary_columns`."""
    m = run["metrics"]
    at_goal = list(m["error_at_goal_m"]) + [None] * (n_goals - len(m["error_at_goal_m"]))
    diverged = f"at {run['diverged_at_s']:.3f} s" if run["diverged"] else "no"
    return ([run["label"], _num(run["dt"] * 1e3, "g")] + [_mm(v) for v in at_goal[:n_goals]]
            + [_mm(m["final_error_m"]), _mm(m["rms_error_m"]), _mm(m["max_error_m"]),
               _num(m["settling_time_s"], ".3f"), _num(m["effort"], ".4g"), diverged])


def _num(v: float | None, fmt: str) -> str:
    return "—" if v is None or not math.isfinite(v) else format(v, fmt)


def _mm(v: float | None) -> str:
    return _num(None if v is None else v * 1e3, ".3f")


def metric_rows(metrics: dict[str, Any]) -> list[tuple[str, str]]:
    """(name, value with unit) for every metric, lengths in mm; "—" where there is no value."""
    rows = []
    for key, value in metrics.items():
        if key.endswith(REASON_SUFFIX):  # (strict JSON's note beside a non-finite value, shown as "—")
            continue
        if key == "error_at_goal_m":
            rows += [(f"error at goal {k + 1}", _unit(_mm(v), "mm")) for k, v in enumerate(value)]
        elif key.endswith("_m"):
            rows.append((key[:-2].replace("_", " "), _unit(_mm(value), "mm")))
        elif key.endswith("_per_s"):  # a rate (the stability readout's growth rate)
            rows.append((key[:-6].replace("_", " "), _unit(_num(value, ".3g"), "1/s")))
        elif key.endswith("_s"):
            rows.append((key[:-2].replace("_", " "), _unit(_num(value, ".3f"), "s")))
        elif key.endswith("_rad"):
            rows.append((key[:-4].replace("_", " "), _unit(_num(value, ".4g"), "rad")))
        elif key == "effort":
            rows.append(("effort ∫‖τ‖² dt", _unit(_num(value, ".4g"), "N²·m²·s")))
        else:
            rows.append((key.replace("_", " "), _num(value, ".3g")))
    return rows


def _unit(text: str, unit: str) -> str:
    return text if text == "—" else f"{text} {unit}"


# -- pages -----------------------------------------------------------------------------------
def run_report(result: RunResult, created: str = "", replay_link: str | None = None) -> str:
    """The HTML report of one run (see the module docstring); `replay_link`: the relative
    address of the run's 3D replay (replay.html beside it), linked at the top."""
    run = run_object(result)
    runner, sc = result.runner, result.scenario
    data = _plot_data(result)
    title = f"{run['label']} on {sc.robot}"
    body = [_banner(run)]
    if replay_link:
        body.append(f'<p class="replay"><a href="{html.escape(replay_link)}">▶ 3D replay of the motion</a> '
                    f'<span class="sub">({html.escape(replay_link)} beside this report: plays offline, '
                    f'with a scrub bar)</span></p>')
    body.append('<div class="grid">'
                + _card("Metrics", _kv_table(metric_rows(run["metrics"])))
                + _card("Scenario", _kv_table(_scenario_rows(result))) + "</div>")
    if run["warnings"]:
        body.append(_card("Warnings", '<ul class="warnings">'
                          + "".join(f"<li>{html.escape(w)}</li>" for w in run["warnings"]) + "</ul>"))
    marks = _time_marks(data, runner.goal_times, run)
    n = runner.robot.nq
    joint_space = runner.initial_space == "joint"
    q_caption = ("Desired: min-jerk in joint space between the IK solutions of the goals." if joint_space else
                 "Task-space controller: there is no joint position reference, so only the actual angles are shown.")
    figures = [
        ("Joint positions [rad]", q_caption, _grid_figure(
            data, [(f"q{i}", data["q"][:, i], data["q_des"][:, i] if joint_space else None) for i in range(n)], marks)),
        ("Joint velocities [rad/s]", ("Desired: the reference joint velocity (task-space controllers: J⁺ẋ_des or "
          "their commanded θ̇d)."), _grid_figure(
            data, [(f"dq{i}", data["dq"][:, i], data["dq_des"][:, i]) for i in range(n)], marks)),
        ("End-effector position [m]", ("World frame; desired is the min-jerk reference (FK of q_des for "
          "joint-space controllers)."), _grid_figure(
            data, [(a, data["x"][:, k], data["x_des"][:, k]) for k, a in enumerate("xyz")], marks, cols=3)),
        ("End-effector velocity [m/s]", "", _grid_figure(
            data, [(f"d{a}", data["dx"][:, k], data["dx_des"][:, k]) for k, a in enumerate("xyz")], marks, cols=3)),
        ("End-effector error [mm]", (f"Tracking error ‖x_des − x‖ and distance to the goal being approached "
          f"‖goal − x‖; dashed lines mark the goal due times, the band the {SETTLE_TOL_M * 1e3:g} mm settling "
          f"tolerance."), _error_figure([(run["label"], data, BRAND)], marks)),
        ("Joint torques [N·m]", ("Motor torque held over each tick (after saturation); red dashed lines are the "
          "model's effort limits ±τ_max."), _grid_figure(
            data, [(f"tau{i}", data["tau"][:, i], None) for i in range(n)], marks,
            limits=runner.robot.tau_max.tolist())),
    ]
    for k, (name, caption, fig) in enumerate(figures):
        body.append(_card(name, _fig_html(fig, f"fig-{k}")
                          + (f'<p class="caption">{html.escape(caption)}</p>' if caption else "")))
    return _page(f"kuka-lab run — {title}", title, f"{len(result.log)} ticks · dt {runner.dt * 1e3:g} ms",
                 "".join(body), created)


def compare_report(results: Sequence[RunResult], created: str = "") -> str:
    """One page for several runs of the same task: a metrics row per run and overlaid errors."""
    labels = run_labels([r.scenario for r in results])
    runs = [run_object(r, label) for r, label in zip(results, labels, strict=True)]
    n_goals = max(len(r["metrics"]["error_at_goal_m"]) for r in runs)
    cols = summary_columns(n_goals)
    head = "".join(f'<th class="{"" if c == "label" else "num"}">{html.escape(c)}</th>' for c in cols)
    rows = []
    for run in runs:
        cells = summary_cells(run, n_goals)
        tds = "".join(f'<td class="{"" if i == 0 else "num"}">{html.escape(c)}</td>' for i, c in enumerate(cells))
        rows.append(f'<tr class="{"bad" if run["diverged"] else ""}">{tds}</tr>')
    table = f'<div class="scroll"><table class="wide"><tr>{head}</tr>{"".join(rows)}</table></div>'
    warnings = [f"{run['label']}: {w}" for run in runs for w in run["warnings"]]
    first = results[0]
    curves = [(run["label"], _plot_data(r), RUN_COLORS[k % len(RUN_COLORS)]) for k, (run, r) in enumerate(zip(runs, results, strict=True))]
    marks = _time_marks(curves[0][1], first.runner.goal_times, None)
    body = [_card("Runs", table + '<p class="caption">Errors in mm at each goal\'s due time; rms and max of the '
                  'tracking error ‖x_des − x‖; settling: time after the last goal is due until the arm stays within '
                  f'{SETTLE_TOL_M * 1e3:g} mm; effort ∫‖τ‖² dt [N²·m²·s].</p>')]
    if warnings:
        body.append(_card("Warnings", '<ul class="warnings">'
                          + "".join(f"<li>{html.escape(w)}</li>" for w in warnings) + "</ul>"))
    body.append(_card("Distance to the goal being approached ‖goal − x‖ [mm]",
                      _fig_html(_error_figure(curves, marks, kinds=("goal",)), "fig-0")
                      + '<p class="caption">Dashed lines: goal due times; the band is the settling tolerance.</p>'))
    body.append(_card("Tracking error ‖x_des − x‖ [mm]",
                      _fig_html(_error_figure(curves, marks, kinds=("track",)), "fig-1")))
    sc = first.scenario
    subtitle = (f"{sc.robot} · goals {', '.join(str(g) for g in sc.goals)} · segment time {sc.segment_time} s")
    return _page(f"kuka-lab compare — {sc.robot}", f"controller comparison on {sc.robot}", subtitle,
                 "".join(body), created)


# -- pieces ----------------------------------------------------------------------------------
def _page(title: str, heading: str, subtitle: str, body: str, created: str) -> str:
    from plotly.offline import get_plotlyjs

    versions = " · ".join(f"{k} {v}" for k, v in package_versions().items())
    footer = f"{html.escape(versions)}" + (f" · created {html.escape(created)}" if created else "")
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{html.escape(title)}</title><style>{CSS}</style>"
            f'<script type="text/javascript">{get_plotlyjs()}</script></head><body>'
            f'<header><div class="mark">kuka<span>-lab</span></div><h1>{html.escape(heading)}</h1>'
            f'<div class="sub">{html.escape(subtitle)}</div></header>'
            f"<main>{body}</main><footer>{footer}</footer></body></html>\n")


def _card(title: str, inner: str) -> str:
    return f'<section class="card"><h2>{html.escape(title)}</h2>{inner}</section>'


def _kv_table(rows: list[tuple[str, str]]) -> str:
    return "<table>" + "".join(f'<tr><th>{html.escape(k)}</th><td class="val">{html.escape(v)}</td></tr>'
                               for k, v in rows) + "</table>"


def _banner(run: dict[str, Any]) -> str:
    if run["diverged"]:
        at = _num(run["diverged_at_s"], ".4f")
        return (f'<div class="banner error">Diverged at t = {at} s: {html.escape(str(run["diverged_reason"]))}. '
                f"The log and plots stop at the last finite state.</div>")
    return ""


def _scenario_rows(result: RunResult) -> list[tuple[str, str]]:
    sc, runner = result.scenario, result.runner
    gains = msgspec.to_builtins(runner.initial_gains)
    goal_times = [0.0, *np.cumsum(sc.segment_times()).tolist()]
    rows = [("robot", f"{sc.robot} ({ROBOTS[sc.robot].description})" if sc.robot in ROBOTS else sc.robot),
            ("controller", f"{sc.controller}: {runner.controller_description}"),
            ("gains", ", ".join(f"{k} = {_short(v)}" for k, v in gains.items())),
            ("control period dt", f"{runner.dt * 1e3:g} ms" + (" (chosen automatically)" if sc.dt is None else "")),
            ("integrator", f"{sc.integrator}, {sc.substeps} substep{'s' if sc.substeps != 1 else ''} per tick"),
            ("gravity comp. by simulator", _on(runner.initial_gravity_comp)),
            ("model joint damping", _on(sc.joint_damping)),
            ("torque saturation", _on(sc.saturate)),
            ("joint limits", sc.joint_limits),
            ("engine", f"{runner.engine}" + (" (compiled tick)" if runner.engine == "native" else " (reference Python tick)")),
            ("motor rotor inertia", ("on: armature " + _short(runner.robot.armature.tolist()) + " kg·m² (Drake's estimate)")
             if runner.initial_rotor_inertia else "off (links only)"),
            ("controller's model", sc.controller_model.replace("_", " "))]
    rows += [(f"goal {k + 1}", f"{_short(g)} m, due at {goal_times[k + 1]:g} s") for k, g in enumerate(sc.goals)]
    rows += [("hold after last goal", f"{sc.hold_time:g} s"),
             ("start q0", "home (zeros)" if sc.q0 is None else _short(sc.q0))]
    if sc.events:
        kinds = ", ".join(f"{e.kind}@{e.step * runner.dt:g}s" for e in sc.events[:8])
        rows.append(("events", f"{len(sc.events)}: {kinds}" + (" …" if len(sc.events) > 8 else "")))
    sim_s = len(result.log) * runner.dt
    rows.append(("wall time", f"{result.wall_s:.2f} s for {sim_s:g} s simulated"
                 + (f" ({sim_s / result.wall_s:.0f}× real time)" if result.wall_s > 0 else "")))
    return rows


def _on(flag: bool) -> str:
    return "on" if flag else "off"


def _short(v: Any) -> str:
    if isinstance(v, bool):
        return str(v).lower()
    if isinstance(v, float):
        return f"{v:.6g}"
    if isinstance(v, list):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return str(v)


def _plot_data(result: RunResult) -> dict[str, np.ndarray]:
    """The log thinned to ≤ MAX_POINTS rows, float32, plus the error curves [mm]."""
    log = result.log.as_dict()
    n = len(log["t"])
    stride = max(1, math.ceil(n / MAX_POINTS))
    idx = np.unique(np.r_[np.arange(0, n, stride), max(n - 1, 0)]) if n else np.zeros(0, dtype=int)
    out = {k: np.asarray(v[idx], dtype=np.float32) for k, v in log.items() if k not in ("saturated", "at_limit")}
    x, x_des, t = log["x"][idx], log["x_des"][idx], log["t"][idx]
    runner = result.runner
    goals = np.asarray(runner.plan.requested, dtype=float)
    active = np.minimum(np.searchsorted(np.asarray(runner.goal_times), t - 1e-12), len(goals) - 1)
    out["track_mm"] = (np.linalg.norm(x_des - x, axis=1) * 1e3).astype(np.float32)
    out["goal_mm"] = (np.linalg.norm(goals[active] - x, axis=1) * 1e3).astype(np.float32)
    return out


def _time_marks(data: dict[str, np.ndarray], goal_times: Sequence[float], run: dict[str, Any] | None) -> list[tuple[float, str, str]]:
    """Vertical lines (t, label, colour): goal due times inside the log, and the divergence."""
    t_end = float(data["t"][-1]) if len(data["t"]) else 0.0
    marks = [(float(tg), f"goal {k + 1} due", DESIRED) for k, tg in enumerate(goal_times) if tg <= t_end + 1e-9]
    if run is not None and run["diverged"] and run["diverged_at_s"] is not None:
        marks.append((float(run["diverged_at_s"]), "diverged", ERROR))
    return marks


# The look every report figure shares (graph objects through `_layout`, dict figures through
# `_layout_dict`): one place to change it.
FIGURE_LAYOUT: dict[str, Any] = {
    "margin": {"l": 60, "r": 20, "t": 64, "b": 40}, "paper_bgcolor": "#fff", "plot_bgcolor": "#fff",
    "font": {"family": "Inter, Helvetica Neue, Arial", "size": 12, "color": INK},
    "legend": {"orientation": "h", "yref": "container", "yanchor": "top", "y": 1.0, "x": 0}, "hovermode": "x"}
AXIS_STYLE: dict[str, Any] = {"showgrid": True, "gridcolor": "#eceded", "zeroline": False, "linecolor": "#c8c9cc",
                              "ticks": "outside"}


def _layout(fig: go.Figure, height: int) -> None:
    import plotly.graph_objects as go

    fig.update_layout(template=go.layout.Template(), height=height, **FIGURE_LAYOUT)
    fig.update_xaxes(**AXIS_STYLE)
    fig.update_yaxes(**AXIS_STYLE)


def _layout_dict(fig: dict[str, Any], height: int) -> None:
    """`_layout` for a figure dict (`plot_grid`): no template (plotly.js's plain defaults, as
    the empty Template gives), the shared look, every axis styled."""
    from .plot_grid import style_axes, update_layout

    update_layout(fig, template={}, height=height, **copy.deepcopy(FIGURE_LAYOUT))
    style_axes(fig, AXIS_STYLE)


def _add_marks(fig: go.Figure, marks: list[tuple[float, str, str]], label_row: bool = True) -> None:
    for t, _text, color in marks:
        fig.add_vline(x=t, line={"color": color, "width": 1, "dash": "dash"}, row="all", col="all")
    if label_row:
        for t, text, color in marks:  # one label per mark, at the top of the figure
            fig.add_annotation(x=t, y=1.0, xref="x", yref="paper", text=text, showarrow=False, yanchor="bottom",
                               font={"size": 10, "color": color})


def _grid_figure(data: dict[str, np.ndarray], cells: list[tuple[str, np.ndarray, np.ndarray | None]],
                 marks: list[tuple[float, str, str]], cols: int = 2, limits: list[float] | None = None) -> go.Figure:
    """Small multiples: per cell the actual signal (orange) and, if given, the desired one (dashed)."""
    import plotly.graph_objects as go
    from plotly.subplots import make_subplots

    rows = math.ceil(len(cells) / cols)
    fig = make_subplots(rows=rows, cols=cols, shared_xaxes=True, subplot_titles=[c[0] for c in cells],
                        vertical_spacing=min(0.08, 0.3 / rows), horizontal_spacing=0.07)
    t = data["t"]
    for k, (name, actual, desired) in enumerate(cells):
        r, c = k // cols + 1, k % cols + 1
        fig.add_trace(go.Scatter(x=t, y=actual, name="actual", legendgroup="actual", showlegend=k == 0,
                                 line={"color": BRAND, "width": 1.6},
                                 hovertemplate=f"{name} %{{y:.4g}}<extra></extra>"),
                      row=r, col=c)
        if desired is not None:
            fig.add_trace(go.Scatter(x=t, y=desired, name="desired", legendgroup="desired", showlegend=k == 0,
                                     line={"color": DESIRED, "width": 1.2, "dash": "dash"},
                                     hovertemplate=f"{name}_des %{{y:.4g}}<extra></extra>"), row=r, col=c)
        if limits is not None:
            for sign in (1, -1):
                fig.add_hline(y=sign * limits[k], line={"color": ERROR, "width": 1, "dash": "dot"}, row=r, col=c)
    _layout(fig, height=max(260, 190 * rows))
    _add_marks(fig, marks, label_row=False)
    fig.update_xaxes(title_text="t [s]", row=rows)
    return fig


_ERROR_TRACES: dict[str, tuple[str, str, dict[str, Any]]] = {"goal": ("‖goal − x‖", "goal_mm", {"width": 1.8}),
                 "track": ("‖x_des − x‖", "track_mm", {"width": 1.2, "dash": "dot"})}


def _error_figure(curves: list[tuple[str, dict[str, np.ndarray], str]], marks: list[tuple[float, str, str]],
                  kinds: Sequence[str] = ("goal", "track")) -> go.Figure:
    """‖goal − x‖ (solid) and/or ‖x_des − x‖ (dotted) in mm, log scale, for one or more runs."""
    import plotly.graph_objects as go

    fig = go.Figure()
    floor = np.float32(1e-4)  # mm; a log axis cannot show 0
    for label, data, color in curves:
        for kind in kinds:
            name, key, line = _ERROR_TRACES[kind]
            fig.add_trace(go.Scatter(x=data["t"], y=np.maximum(data[key], floor), line={"color": color, **line},
                                     name=f"{label} {name}" if len(kinds) > 1 else label))
    fig.add_hrect(y0=1e-4, y1=SETTLE_TOL_M * 1e3, fillcolor="rgba(46,160,67,0.08)", line_width=0)
    _layout(fig, height=460)
    fig.update_yaxes(type="log", title_text="error [mm]", exponentformat="power")
    fig.update_xaxes(title_text="t [s]")
    _add_marks(fig, marks)
    return fig


def _fig_html(fig: go.Figure | dict[str, Any], div_id: str) -> str:
    """The figure's <div> and script (plotly.js itself is in the page's head). A dict figure
    is rendered as it is (`validate=False`: the tests validate it, not every report)."""
    import plotly.io as pio

    return pio.to_html(fig, full_html=False, include_plotlyjs=False, div_id=div_id,
                       config={"displaylogo": False, "responsive": True}, validate=not isinstance(fig, dict))


__all__ = ["MAX_POINTS", "compare_report", "metric_rows", "run_report", "summary_cells", "summary_columns"]
