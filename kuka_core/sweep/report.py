"""DIR/report.html: a sweep on one offline page (plotly.js embedded from the installed
package, as every kuka-lab report).

Over the first two numeric axes varied (gains, or dt and the like): heatmaps of the error at
the goals (the largest of them, mm) and of the settling time, and the stability map — the
largest stability margin a run met, dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)), with the predicted
boundary margin = 2 drawn as a contour, and each run's measured outcome on top (✕ diverged,
◆ margin ≥ 2 held by the torque limits, ○ stable). Other varied values (a controller, a switch) make one panel each (up to
`MAX_SLICES`). One numeric axis gives curves instead, names and switches alone (controllers,
robots, on/off) a bar per run; random samples give scatter plots.
Then the best runs (smallest error at the goals among those that did not diverge), each with
the command that re-runs it.
"""

from __future__ import annotations

import html
import itertools
import math
from typing import TYPE_CHECKING, Any

from ..plot_grid import add_trace, axis_names, subplot_grid, update_axes, update_layout
from ..report import _card, _fig_html, _layout_dict, _mm, _num, _page
from .best import ranked_rows, sampled_unstable
from .grid import Axis, shown_value
from .study import Study

if TYPE_CHECKING:
    import pyarrow as pa

MAX_SLICES = 4  # panels per map (one per combination of the other varied values)
BEST_ROWS = 10
MARGIN_BOUND = 2.0  # the sampled-control boundary: unstable at dt·λmax(...) ≥ 2 (README, stability)
_MM = 1e3


def sweep_report(table: pa.Table, study: Study) -> str:
    """The report page of a sweep's table (see the module docstring)."""
    rows = table.to_pylist()
    numeric = [a for a in study.axes if _numeric(a, rows)]
    body = [_card("Study", _study_html(study, rows))]
    if len(numeric) >= 2:
        x, y = numeric[:2]
        rest = [a for a in study.axes if a not in (x, y) and not study.drawn(a)]
        slices = _slices(rows, rest)
        drawn = [a.name for a in study.axes if a not in (x, y) and study.drawn(a)]
        also = (f" Each point is one run; {', '.join(drawn)} {'was' if len(drawn) == 1 else 'were'} drawn for "
                f"each run too, so {'it varies' if len(drawn) == 1 else 'they vary'} from point to point "
                f"(results.csv has them)." if drawn else "")
        body.append(_card(f"Error at the goals [mm] over {x.name} × {y.name}",
                          _fig_html(_maps(rows, x, y, slices, "error", study.samples is not None), "fig-error")
                          + _caption("The largest error ‖x − goal‖ at the goals' due times (log colour scale); "
                                     "blank: the run diverged or stopped before a goal was due." + also)))
        body.append(_card(f"Settling time [s] over {x.name} × {y.name}",
                          _fig_html(_maps(rows, x, y, slices, "settling", study.samples is not None), "fig-settling")
                          + _caption("Time after the last goal is due until the arm stays within 5 mm of it; "
                                     "blank: never settled (or diverged).")))
        body.append(_card(f"Stability map over {x.name} × {y.name}",
                          _fig_html(_maps(rows, x, y, slices, "margin", study.samples is not None), "fig-stability")
                          + _caption("Colour: the largest stability margin dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)) met "
                                     "during the run (log scale)"
                                     + ("" if study.samples is not None else "; red line: the predicted boundary, "
                                        "margin = 2")
                                     + ". Markers: measured — ✕ diverged (stopped by the guard or as chattering), "
                                     "◆ margin ≥ 2 but held by the torque limits (saturated, not stopped: not gains "
                                     "to pick)" + ("" if study.samples is not None else ", ○ stable") + ".")))
    elif len(numeric) == 1:
        x = numeric[0]
        slices = _slices(rows, [a for a in study.axes if a is not x and not study.drawn(a)])
        body.append(_card(f"Error, settling and stability over {x.name}", _fig_html(_curves(rows, x, slices),
                                                                                    "fig-curves")))
    elif rows and study.axes:  # (only names and switches varied: controllers, robots, rotor inertia on/off)
        body.append(_card(f"Error, settling and stability per run ({', '.join(a.name for a in study.axes)})",
                          _fig_html(_bars(rows, study.axes), "fig-bars")
                          + _caption("One bar per run, in the study's order; ✕: the run diverged (no error or "
                                     "settling bar: it stopped first), ◆: margin ≥ 2 but held by the torque "
                                     "limits.")))
    body.append(_card("Best runs", _best_html(rows, study.axes)))
    return _page("kuka-lab sweep", "sweep", study.describe_recorded(len(rows)), "".join(body), "")


def _numeric(axis: Axis, rows: list[dict[str, Any]]) -> bool:
    values = {r.get(axis.name) for r in rows if r.get(axis.name) is not None}
    return axis.kind in ("gain", "float", "int") and len(values) >= 2 and all(
        isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _slices(rows: list[dict[str, Any]], rest: list[Axis]) -> list[tuple[str, list[dict[str, Any]]]]:
    """The rows grouped by the values of the other varied axes (the first MAX_SLICES groups)."""
    groups: dict[tuple[Any, ...], list[dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(tuple(_key(r.get(a.name)) for a in rest), []).append(r)
    out = []
    for key, group in itertools.islice(groups.items(), MAX_SLICES):
        title = ", ".join(f"{a.name} = {shown_value(v)}" for a, v in zip(rest, key, strict=True) if v is not None) or "all runs"
        out.append((title, group))
    if len(groups) > MAX_SLICES:  # (the table has them all)
        out[-1] = (f"{out[-1][0]} (panel {MAX_SLICES} of {len(groups)}; the rest are in results.parquet)",
                   out[-1][1])
    return out


def _key(v: Any) -> Any:
    return "on" if v is True else "off" if v is False else v


def _value(row: dict[str, Any], what: str) -> float | None:
    if row.get("error"):
        return None
    if what == "error":
        v = row.get("max_goal_error_m")
        return None if v is None else max(v * _MM, 1e-6)
    if what == "settling":
        return row.get("settling_time_s")
    v = row.get("max_stability_margin")
    return None if v is None or not math.isfinite(v) else max(v, 1e-6)


def _maps(rows: list[dict[str, Any]], x: Axis, y: Axis, slices: list[tuple[str, list[dict[str, Any]]]], what: str,
          sampled: bool) -> dict[str, Any]:
    """One map per slice over x × y, as a plotly figure dict (`plot_grid`): a heatmap of the
    value on a grid, or coloured points for random samples; the stability map adds the
    predicted boundary (contour at margin = 2) and the measured outcome of every run. Every
    panel spans the same x and y range, so panels compare by position."""
    cols = min(2, len(slices))
    nrows = math.ceil(len(slices) / cols)
    fig = subplot_grid(nrows, cols, [t for t, _ in slices], horizontal_spacing=0.12,
                       vertical_spacing=min(0.15, 0.4 / nrows))
    log_colour = what in ("error", "margin")
    title = {"error": "mm", "settling": "s", "margin": "margin"}[what]
    # One colour scale for every panel (each has its own bar position, only the first shows it):
    # the range of the values over all of them.
    every = [z for _t, group in slices for z in (_value(g, what) for g in group) if z is not None]
    shown = [math.log10(z) if log_colour else z for z in every]
    crange = {"zmin": min(shown), "zmax": max(shown)} if shown else {}
    x_all = sorted({float(g[x.name]) for _t, group in slices for g in group if g.get(x.name) is not None})
    y_all = sorted({float(g[y.name]) for _t, group in slices for g in group if g.get(y.name) is not None})
    legend: set[str] = set()  # (each outcome once in the legend, from whichever panel has it first)
    for k, (_title, group) in enumerate(slices):
        r, c = k // cols + 1, k % cols + 1
        xs = [float(g[x.name]) if g.get(x.name) is not None else math.nan for g in group]
        ys = [float(g[y.name]) if g.get(y.name) is not None else math.nan for g in group]
        zs = [_value(g, what) for g in group]
        colour = [math.nan if z is None else (math.log10(z) if log_colour else z) for z in zs]
        bar = {"title": {"text": f"log₁₀ {title}" if log_colour else title}, "len": 0.9 / nrows,
               "y": 1 - (r - 0.5) / nrows, "x": 1.02 if c == cols else 0.45}
        # (the value as text: a blank cell's hover says why it is blank, where a number format gave 0.000)
        hover = f"{x.name} %{{x:.4g}}<br>{y.name} %{{y:.4g}}<br>{title} %{{text}}<extra></extra>"
        if sampled:
            # (a run without the value is a hollow ring: a NaN colour draws it grey, like a good value)
            has = [i for i, z in enumerate(zs) if z is not None]
            marker = {"color": [colour[i] for i in has], "colorscale": "Viridis", "size": 9,
                      "showscale": k == 0, **({"cmin": crange["zmin"], "cmax": crange["zmax"]} if crange else {})}
            if k == 0:
                marker["colorbar"] = bar
            add_trace(fig, {"type": "scatter", "x": [xs[i] for i in has], "y": [ys[i] for i in has],
                            "mode": "markers", "text": [_shown(zs[i]) for i in has], "hovertemplate": hover,
                            "marker": marker, "showlegend": False}, r, c, cols)
            none = [i for i, z in enumerate(zs) if z is None]
            if none and what != "margin":  # (the stability map marks the diverged runs itself)
                add_trace(fig, {"type": "scatter", "x": [xs[i] for i in none], "y": [ys[i] for i in none],
                                "mode": "markers", "marker": {"size": 8, "color": "rgba(0,0,0,0)",
                                                              "line": {"width": 1.5, "color": "#888"}},
                                "name": "no value (diverged or stopped first)", "showlegend": "none" not in legend,
                                "hoverinfo": "skip"}, r, c, cols)
                legend.add("none")
        else:
            xv, yv = sorted({v for v in xs if not math.isnan(v)}), sorted({v for v in ys if not math.isnan(v)})
            col, row = {v: i for i, v in enumerate(xv)}, {v: i for i, v in enumerate(yv)}
            grid: list[list[float | None]] = [[None] * len(xv) for _ in yv]  # (None: a blank cell)
            raw: list[list[float | None]] = [[None] * len(xv) for _ in yv]
            text = [[_shown(None)] * len(xv) for _ in yv]
            for xi, yi, ci, zi in zip(xs, ys, colour, zs, strict=True):
                if not (math.isnan(ci) or math.isnan(xi) or math.isnan(yi)):
                    grid[row[yi]][col[xi]] = ci
                    raw[row[yi]][col[xi]] = zi
                    text[row[yi]][col[xi]] = _shown(zi)
            add_trace(fig, {"type": "heatmap", "x": xv, "y": yv, "z": grid, "text": text, "hovertemplate": hover,
                            "colorscale": "Viridis", "colorbar": bar, "showscale": k == 0, **crange}, r, c, cols)
            known = [v for line in raw for v in line if v is not None]
            # the predicted boundary, where the margin crosses 2 between cells (no crossing: no line,
            # and no legend entry for one)
            if what == "margin" and len(known) >= 4 and min(known) < MARGIN_BOUND < max(known):
                add_trace(fig, {"type": "contour", "x": xv, "y": yv, "z": raw,
                                "contours": {"start": MARGIN_BOUND, "end": MARGIN_BOUND, "size": 1, "coloring": "lines"},
                                "line": {"color": "rgb(220,40,40)", "width": 3}, "showscale": False,
                                # (one colour end to end: the legend draws the line red, not a ramp)
                                "colorscale": [[0.0, "rgb(220,40,40)"], [1.0, "rgb(220,40,40)"]],
                                "hoverinfo": "skip", "name": "margin = 2 (predicted)",
                                "showlegend": "contour" not in legend}, r, c, cols)
                legend.add("contour")
        if what == "margin":
            # The measured outcome, in the best-runs table's terms: diverged (stopped by the guard or
            # as chattering), held at the torque limits (margin ≥ 2 but not stopped: saturation kept
            # it bounded), or stable. A sampled map's colour is the margin itself: no discs over it.
            div = [g for g in group if g.get("diverged")]
            held = [g for g in group if g.get("diverged") is False and sampled_unstable(g)]
            ok = [] if sampled else [g for g in group if g.get("diverged") is False and not sampled_unstable(g)]
            # (a white disc with a dark rim: seen on the heatmap's dark and light cells and in the legend)
            for runs, symbol, name, color, rim in ((div, "x", "diverged (measured)", "rgb(220,40,40)", "rgb(220,40,40)"),
                                                   (held, "diamond", HELD, "rgb(255,108,10)", "#333333"),
                                                   (ok, "circle", "stable (measured)", "#ffffff", "#333333")):
                if not runs:
                    continue
                add_trace(fig, {"type": "scatter", "x": [g[x.name] for g in runs], "y": [g[y.name] for g in runs],
                                "mode": "markers", "marker": {"symbol": symbol, "size": 8, "color": color,
                                                              "line": {"width": 1.5, "color": rim}},
                                "name": name, "showlegend": name not in legend, "hoverinfo": "skip"}, r, c, cols)
                legend.add(name)
        if all(z is None for z in zs):
            # Nothing to colour here: the axes still span the study's values (an invisible point at
            # each corner; plotly's own default range is −1…6), and the panel says why it is empty.
            add_trace(fig, {"type": "scatter", "x": [x_all[0], x_all[-1]] if x_all else [],
                            "y": [y_all[0], y_all[-1]] if y_all else [], "mode": "markers",
                            "marker": {"opacity": 0}, "hoverinfo": "skip", "showlegend": False}, r, c, cols)
            _note(fig, k, EMPTY[what])
        # (the x title under the lowest panel of each column only: the room above a panel is its title's)
        update_axes(fig, r, c, cols, x={"title": {"text": x.name if k + cols >= len(slices) else ""},
                                        **_axis(x, x_all, sampled)},
                    y={"title": {"text": y.name, "standoff": 12}, **_axis(y, y_all, sampled)})
    _layout_dict(fig, height=max(420, 380 * nrows))
    # (the legend below the x axis title, not over it)
    update_layout(fig, hovermode="closest", legend={"orientation": "h", "y": -0.2, "yref": "paper", "yanchor": "top"},
                  margin={"b": 110})
    return fig


HELD = "margin ≥ 2, held by the torque limits"
EMPTY = {"error": "no run here was at its goals when they were due",
         "settling": "no run here settled within 5 mm of its last goal",
         "margin": "no margin was recorded here"}


def _shown(z: float | None) -> str:
    """A value as the hover label prints it; a blank one says why."""
    return "none (diverged or stopped first)" if z is None else f"{z:.4g}"


def _note(fig: dict[str, Any], panel: int, text: str) -> None:
    """A sentence under panel `panel`'s title (0-based, the grid's order), in smaller type: it
    says why the panel is empty without covering anything drawn in it."""
    title = fig["layout"]["annotations"][panel]
    title["text"] = f"{title['text']}<br><span style=\"font-size:12px\">{html.escape(text)}</span>"


def _empty_row(fig: dict[str, Any], row: int, text: str) -> None:
    """Row `row` of a one-column figure has nothing drawn: the sentence in its middle, and no
    ticks for values it has not (plotly's default range is −1…4)."""
    xref, yref = axis_names(1, row, 1)
    fig["layout"]["annotations"].append({"text": text, "x": 0.5, "y": 0.5, "xref": f"{xref} domain",
                                         "yref": f"{yref} domain", "showarrow": False, "font": {"size": 13}})
    update_axes(fig, row, 1, 1, y={"showticklabels": False, "range": [0, 1]})


def _axis(axis: Axis, values: list[float], sampled: bool) -> dict[str, Any]:
    """An axis's type and ticks: a grid's axis is ticked at its values (≤ 10 of them: the cells'
    centres); a log axis otherwise at 1, 2, 5 × 10ᵏ, each printed in full (plotly's own log
    ticks print 0.5, 5 and 50 all as "5"); random samples also get one range for every panel."""
    # (automargin: the title moves out of the way of long tick labels such as 13.37)
    out: dict[str, Any] = {"type": "log" if axis.log else "linear", "automargin": True}
    positive = [v for v in values if v > 0]
    if not sampled and 2 <= len(values) <= 10 and (positive == values or not axis.log):
        out.update(tickmode="array", tickvals=values, ticktext=[f"{v:.4g}" for v in values])
    elif axis.log and positive:
        lo, hi = positive[0], positive[-1]
        ticks = [m * 10.0 ** e for e in range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)
                 for m in ((1, 2, 5) if hi / lo <= 1e3 else (1,)) if lo <= m * 10.0 ** e <= hi]
        ticks = ticks if len(ticks) >= 2 else [lo, hi]
        out.update(tickmode="array", tickvals=ticks, ticktext=[f"{v:.4g}" for v in ticks])
    if sampled and values:
        lo, hi = values[0], values[-1]
        if axis.log and positive:
            a, b = math.log10(positive[0]), math.log10(positive[-1])
            pad = 0.05 * (b - a or 1.0)
            out["range"] = [a - pad, b + pad]  # (a log axis's range is in log₁₀ units)
        else:
            pad = 0.05 * (hi - lo or abs(hi) or 1.0)
            out["range"] = [lo - pad, hi + pad]
    return out


def _curves(rows: list[dict[str, Any]], x: Axis, slices: list[tuple[str, list[dict[str, Any]]]]) -> dict[str, Any]:
    """One numeric axis: error, settling and margin against it, one curve per slice (a figure
    dict, `plot_grid`), the runs' measured outcome on the margin's panel."""
    names = ["error at the goals [mm]", "settling time [s]", "largest stability margin (boundary: 2)"]
    fig = subplot_grid(3, 1, names, vertical_spacing=0.06, shared_xaxes=True)
    palette = ("rgb(255,108,10)", "rgb(31,119,180)", "rgb(44,160,44)", "rgb(148,103,189)")
    units = {"error": "mm", "settling": "s", "margin": "margin"}
    legend: set[str] = set()
    for k, (title, group) in enumerate(slices):
        group = sorted(group, key=lambda g: g.get(x.name) or 0.0)
        xs = [g.get(x.name) for g in group]
        for r, what in enumerate(("error", "settling", "margin"), start=1):
            add_trace(fig, {"type": "scatter", "x": xs, "y": [_value(g, what) for g in group], "mode": "lines+markers",
                            "name": title, "legendgroup": title, "showlegend": r == 1,
                            "hovertemplate": f"{x.name} %{{x:.4g}}<br>{units[what]} %{{y:.4g}}<extra>{html.escape(title)}</extra>",
                            "line": {"color": palette[k % len(palette)]}}, r, 1, 1)
        for runs, symbol, name, color in (([g for g in group if g.get("diverged")], "x", "diverged (measured)",
                                           "rgb(220,40,40)"),
                                          ([g for g in group if g.get("diverged") is False and sampled_unstable(g)],
                                           "diamond", HELD, "rgb(255,108,10)")):
            if runs:
                add_trace(fig, {"type": "scatter", "x": [g.get(x.name) for g in runs],
                                "y": [_value(g, "margin") for g in runs], "mode": "markers",
                                "marker": {"symbol": symbol, "size": 10, "color": color,
                                           "line": {"width": 1.5, "color": "#333333" if symbol == "diamond" else color}},
                                "name": name, "showlegend": name not in legend, "hoverinfo": "skip"}, 3, 1, 1)
                legend.add(name)
    for r, what in enumerate(("error", "settling", "margin"), start=1):
        if all(_value(g, what) is None for _t, group in slices for g in group):
            _empty_row(fig, r, EMPTY[what].replace(" here", ""))
    # the boundary across the whole bottom panel (what add_hline(row=3) draws)
    fig["layout"]["shapes"] = [{"type": "line", "x0": 0, "x1": 1, "xref": "x3 domain", "y0": MARGIN_BOUND,
                                "y1": MARGIN_BOUND, "yref": "y3", "line": {"color": "rgb(220,40,40)", "dash": "dash"}}]
    _layout_dict(fig, height=720)
    values = sorted({float(g[x.name]) for _t, group in slices for g in group if g.get(x.name) is not None})
    ticks = _axis(x, values, sampled=True)
    ticks.pop("range", None)
    for r in (1, 2, 3):  # (every panel's x axis of one type: plotly.js ignores `matches` between a log and a linear one)
        update_axes(fig, r, 1, 1, x=ticks)
    update_axes(fig, 1, 1, 1, y={"type": "log"})
    update_axes(fig, 3, 1, 1, x={"title": {"text": x.name}}, y={"type": "log"})
    return fig


def _bars(rows: list[dict[str, Any]], axes: list[Axis]) -> dict[str, Any]:
    """No numeric axis: error, settling and margin as one bar per run (labelled by its varied
    values), the measured outcome marked over the margin's bar (a figure dict, `plot_grid`)."""
    rows = rows[:MAX_BARS]
    fig = subplot_grid(3, 1, ["error at the goals [mm]", "settling time [s]", "largest stability margin (boundary: 2)"],
                       vertical_spacing=0.08, shared_xaxes=True)
    labels = [" · ".join(shown_value(r.get(a.name)) for a in axes) for r in rows]
    units = {"error": "mm", "settling": "s", "margin": "margin"}
    for r, what in enumerate(("error", "settling", "margin"), start=1):
        add_trace(fig, {"type": "bar", "x": labels, "y": [_value(g, what) for g in rows], "showlegend": False,
                        "marker": {"color": "rgb(255,108,10)"},
                        "hovertemplate": f"%{{x}}<br>{units[what]} %{{y:.4g}}<extra></extra>"}, r, 1, 1)
    for runs, symbol, name, color in (([k for k, g in enumerate(rows) if g.get("diverged")], "x", "diverged (measured)",
                                       "rgb(220,40,40)"),
                                      ([k for k, g in enumerate(rows) if g.get("diverged") is False
                                        and sampled_unstable(g)], "diamond", HELD, "rgb(255,108,10)")):
        if runs:
            add_trace(fig, {"type": "scatter", "x": [labels[k] for k in runs],
                            "y": [_value(rows[k], "margin") for k in runs], "mode": "markers", "name": name,
                            "marker": {"symbol": symbol, "size": 11, "color": color,
                                       "line": {"width": 1.5, "color": "#333333" if symbol == "diamond" else color}},
                            "hoverinfo": "skip"}, 3, 1, 1)
    fig["layout"]["shapes"] = [{"type": "line", "x0": 0, "x1": 1, "xref": "x3 domain", "y0": MARGIN_BOUND,
                                "y1": MARGIN_BOUND, "yref": "y3", "line": {"color": "rgb(220,40,40)", "dash": "dash"}}]
    _layout_dict(fig, height=720)
    for r, what in enumerate(("error", "settling", "margin"), start=1):
        # (categories: the labels as given, in the study's order; bars on a linear axis from 0)
        update_axes(fig, r, 1, 1, x={"type": "category"}, y={"rangemode": "tozero"})
        if all(_value(g, what) is None for g in rows):
            _empty_row(fig, r, EMPTY[what].replace(" here", ""))
    return fig


MAX_BARS = 60  # runs drawn as bars (the table has them all)


def _caption(text: str) -> str:
    return f'<p class="caption">{html.escape(text)}</p>'


def _study_html(study: Study, rows: list[dict[str, Any]]) -> str:
    diverged = sum(1 for r in rows if r.get("diverged"))
    failed = sum(1 for r in rows if r.get("error"))
    items = [("runs recorded", f"{len(rows)} of {study.count()}"), ("diverged", str(diverged))]
    if failed:
        items.append(("refused by the Runner", str(failed)))
    for a in study.axes:
        shown = (f"{len(a.values)} values {_short(a.values)}" if a.values else "")
        if study.samples is not None and a.low is not None:
            shown = f"drawn from [{a.low:g}, {a.high:g}]" + (" (log-uniform)" if a.log else "")
        items.append((f"varied: {a.name}", shown))
    for k, v in study.fixed.items():
        items.append((f"fixed: {k}", str(v)))
    if study.samples is not None:
        items.append(("sampling", f"{study.samples} random runs, seed {study.seed}"))
    return "<table>" + "".join(f'<tr><th>{html.escape(k)}</th><td class="val">{html.escape(v)}</td></tr>'
                               for k, v in items) + "</table>"


def _short(values: list[Any]) -> str:
    text = ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in values[:8])
    return f"[{text}{', …' if len(values) > 8 else ''}]"


def _best_html(rows: list[dict[str, Any]], axes: list[Axis]) -> str:
    ok = ranked_rows(rows)
    names = [a.name for a in axes]
    head = "".join(f'<th class="num">{html.escape(n)}</th>' for n in [*names, "goal error mm", "rms mm",
                                                                      "settling s", "max margin", "saturated s"])
    body = []
    for r in ok[:BEST_ROWS]:
        cells = [shown_value(r.get(n)) for n in names] + [_mm(r["max_goal_error_m"]), _mm(r.get("rms_error_m")),
                                                   _num(r.get("settling_time_s"), ".3f"),
                                                   _num(r.get("max_stability_margin"), ".3g")
                                                   + (" ◆ ≥ 2" if sampled_unstable(r) else ""),
                                                   _num(r.get("saturation_time_s"), ".2f")]
        cmd = f"kuka-lab run --session runs/{r['run_id']}/session.json"
        body.append("<tr>" + "".join(f'<td class="num">{html.escape(c)}</td>' for c in cells)
                    + f"<td><code>{html.escape(cmd)}</code></td></tr>")
    if not body:
        return "<p>No run reached its goals: every run diverged, was refused, or ended before a goal was due.</p>"
    return (f'<div class="scroll"><table class="wide"><tr>{head}<th>re-run</th></tr>{"".join(body)}</table></div>'
            + _caption("The runs that stayed sampled-control stable (largest margin < 2) first, then those "
                       "whose margin reached 2 (◆: held by the torque limits, which chatter: not gains to pick); each "
                       "group sorted by the largest error at the goals, then the rms tracking error. Each run's "
                       "session.json re-runs it bit for bit (paths relative to the results folder)."))


__all__ = ["MARGIN_BOUND", "sweep_report"]
