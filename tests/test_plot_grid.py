"""The report's figure dicts (`kuka_core.plot_grid`): the grid is make_subplots' layout, and
every figure the sweep report draws is one plotly itself accepts (its validation, which the
report skips for speed, is run here)."""

from __future__ import annotations

import json

import plotly.graph_objects as go
import pytest
from plotly.subplots import make_subplots

from kuka_core.plot_grid import add_trace, subplot_grid, update_axes


@pytest.mark.parametrize(("rows", "cols", "titles", "h", "v", "shared"), [
    (1, 1, ["all runs"], 0.12, 0.15, False),
    (1, 2, ["a", "b"], 0.12, 0.15, False),
    (2, 2, ["a", "b", "c"], 0.12, 0.15, False),  # three panels on a 2 × 2 grid: the fourth cell has axes, no title
    (3, 1, ["e", "s", "m"], None, 0.06, True),
    (2, 3, [], None, None, False),
])
def test_the_grid_is_the_layout_make_subplots_gives(rows, cols, titles, h, v, shared):
    ours = subplot_grid(rows, cols, titles, horizontal_spacing=h, vertical_spacing=v, shared_xaxes=shared)["layout"]
    theirs = make_subplots(rows=rows, cols=cols, subplot_titles=titles or None, horizontal_spacing=h,
                           vertical_spacing=v, shared_xaxes=shared).to_plotly_json()["layout"]
    theirs.pop("template")
    axes = sorted(k for k in theirs if k != "annotations")
    assert sorted(k for k in ours if k != "annotations") == axes and len(axes) == 2 * rows * cols
    for key, axis in theirs.items():
        if key.startswith(("xaxis", "yaxis")):
            assert {k: v for k, v in ours[key].items() if k != "domain"} == {k: v for k, v in axis.items() if k != "domain"}
            assert ours[key]["domain"] == pytest.approx(axis["domain"], abs=1e-12)
    for mine, plotly_s in zip(ours["annotations"], theirs.get("annotations", []), strict=True):
        assert {k: v for k, v in mine.items() if k not in "xy"} == {k: v for k, v in plotly_s.items() if k not in "xy"}
        assert (mine["x"], mine["y"]) == pytest.approx((plotly_s["x"], plotly_s["y"]), abs=1e-12)


def test_a_trace_goes_to_its_cell_s_axes_and_axis_updates_to_that_cell_only():
    fig = subplot_grid(2, 2, ["a", "b", "c", "d"])
    add_trace(fig, {"type": "scatter", "x": [1], "y": [2]}, 2, 1, 2)
    update_axes(fig, 2, 1, 2, x={"type": "log"})
    assert (fig["data"][0]["xaxis"], fig["data"][0]["yaxis"]) == ("x3", "y3")
    assert fig["layout"]["xaxis3"]["type"] == "log" and "type" not in fig["layout"]["xaxis"]
    go.Figure(fig)  # (plotly accepts it)


def _report_figures():
    """The sweep report's figures over the sweep's own rows: a grid with the stability map,
    random samples with a run without a value, and one axis (curves)."""
    from kuka_core.sweep.grid import Axis
    from kuka_core.sweep.report import _curves, _maps

    x, y = Axis(name="P", values=[50.0, 100.0, 200.0]), Axis(name="D", values=[1.0, 4.0], log=True)
    rows = [{"P": p, "D": d, "diverged": d > 3 and p > 60, "max_stability_margin": 0.4 * d * (1 + p / 100),
             "max_goal_error_m": None if d > 3 and p > 60 else 1e-3 * p / 50, "settling_time_s": 0.1 * d,
             "error": None} for p in (50.0, 100.0, 200.0) for d in (1.0, 4.0)]
    slices = [("D[6] = 1", rows), ("D[6] = 2", rows[:4]), ("D[6] = 3", rows[2:])]
    for what in ("error", "settling", "margin"):
        yield f"grid-{what}", _maps(rows, x, y, slices, what, False)
        yield f"sampled-{what}", _maps(rows, x, y, slices[:1], what, True)
    yield "curves", _curves(rows, x, slices[:2])


@pytest.mark.parametrize(("name", "fig"), list(_report_figures()), ids=lambda v: v if isinstance(v, str) else "")
def test_every_report_figure_passes_plotly_s_validation_and_serialises(name, fig):
    validated = go.Figure(fig)  # (raises on a property plotly does not know or a wrong value)
    assert len(validated.data) == len(fig["data"]) > 0
    json.loads(json.dumps(fig, allow_nan=False))  # (strict JSON: a blank cell is null, never NaN)
