"""Plotly figures as plain dicts on a grid of subplots: the layout `plotly.subplots.make_subplots`
gives (start cell top-left, no spans), built without plotly's graph objects.

Why: a figure of graph objects validates every property as it is set. For the sweep's report,
that was ~20 ms per `make_subplots` call and ~35 ms more per figure for its traces and layout
updates, ~100 ms a report. The sweep's own process pays it at the end of every sweep, which is
a cost the workers cannot share. A dict is what plotly.js reads. `plotly.io.to_html(…, validate=False)`
renders it, and the tests check every figure against plotly's own validation
(`plotly.graph_objects.Figure(fig)`) and this grid against `make_subplots`.

Grid arithmetic (plotly's): with `rows × cols` cells, spacings h and v (fractions of the plot
area), each cell is w = (1 − h·(cols − 1)) / cols wide and t = (1 − v·(rows − 1)) / rows tall;
cell (r, c), counted from the top left, spans x ∈ [c·(w + h), c·(w + h) + w] and
y ∈ [(rows − 1 − r)·(t + v), … + t]. Its axes are x{k}/y{k} with k = (r − 1)·cols + c (1-based,
"x" for k = 1), each anchored to the other; a title sits centred above the cell.
"""

from __future__ import annotations

from typing import Any

TITLE_FONT_SIZE = 16  # make_subplots' subplot-title font size [px]


def axis_names(cols: int, row: int, col: int) -> tuple[str, str]:
    """The trace references ("x3", "y3") of cell (row, col), 1-based, in a grid `cols` wide."""
    k = (row - 1) * cols + col
    return ("x", "y") if k == 1 else (f"x{k}", f"y{k}")


def layout_key(ref: str) -> str:
    """The layout key of an axis reference: "x" → "xaxis", "y3" → "yaxis3"."""
    return f"{ref[0]}axis{ref[1:]}"


def subplot_grid(rows: int, cols: int, titles: list[str] | None = None, horizontal_spacing: float | None = None,
                 vertical_spacing: float | None = None, shared_xaxes: bool = False) -> dict[str, Any]:
    """A figure dict {"data": [], "layout": …} with the axes of a rows × cols grid and the cells'
    titles (row by row, as many as given), laid out as make_subplots does (its default
    spacings 0.2/cols and 0.3/rows). shared_xaxes: every x axis of a column matches the
    bottom one's, and only the bottom one shows tick labels."""
    h = 0.2 / cols if horizontal_spacing is None else horizontal_spacing
    v = 0.3 / rows if vertical_spacing is None else vertical_spacing
    width = (1.0 - h * (cols - 1)) / cols
    height = (1.0 - v * (rows - 1)) / rows
    layout: dict[str, Any] = {}
    tops: list[tuple[float, float]] = []  # each cell's (x centre, y top), for its title
    for r in range(rows):
        for c in range(cols):
            xref, yref = axis_names(cols, r + 1, c + 1)
            x0 = c * width + c * h
            y0 = (rows - 1 - r) * height + (rows - 1 - r) * v
            xaxis: dict[str, Any] = {"anchor": yref, "domain": [x0, x0 + width]}
            if shared_xaxes and r < rows - 1:
                xaxis.update(matches=axis_names(cols, rows, c + 1)[0], showticklabels=False)
            layout[layout_key(xref)] = xaxis
            layout[layout_key(yref)] = {"anchor": xref, "domain": [max(y0, 0.0), min(y0 + height, 1.0)]}
            tops.append((x0 + width / 2.0, min(y0 + height, 1.0)))
    layout["annotations"] = [{"font": {"size": TITLE_FONT_SIZE}, "showarrow": False, "text": text, "x": x,
                              "xanchor": "center", "xref": "paper", "y": y, "yanchor": "bottom", "yref": "paper"}
                             for text, (x, y) in zip(titles or [], tops, strict=False)]
    return {"data": [], "layout": layout}


def add_trace(fig: dict[str, Any], trace: dict[str, Any], row: int, col: int, cols: int) -> None:
    """Append `trace` (a plotly trace dict with its "type") to cell (row, col)."""
    xref, yref = axis_names(cols, row, col)
    fig["data"].append({**trace, "xaxis": xref, "yaxis": yref})


def update_axes(fig: dict[str, Any], row: int, col: int, cols: int, x: dict[str, Any] | None = None,
                y: dict[str, Any] | None = None) -> None:
    """Merge `x` and `y` into the axes of cell (row, col) (one level deep: a key replaces)."""
    for ref, props in zip(axis_names(cols, row, col), (x, y), strict=True):
        if props:
            fig["layout"][layout_key(ref)].update(props)


def style_axes(fig: dict[str, Any], props: dict[str, Any]) -> None:
    """Set `props` on every axis of the figure (what `update_xaxes(**props)` and
    `update_yaxes(**props)` do)."""
    for key, axis in fig["layout"].items():
        if key.startswith(("xaxis", "yaxis")):
            axis.update(props)


def update_layout(fig: dict[str, Any], **props: Any) -> None:
    """Merge `props` into the layout as `Figure.update_layout` does for one level of nesting
    (a dict value updates the dict there, e.g. margin={"b": 110} keeps the other margins)."""
    layout = fig["layout"]
    for name, value in props.items():
        if isinstance(value, dict) and isinstance(layout.get(name), dict):
            layout[name] = {**layout[name], **value}
        else:
            layout[name] = value


__all__ = ["add_trace", "axis_names", "layout_key", "style_axes", "subplot_grid", "update_axes", "update_layout"]
