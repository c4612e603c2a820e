"""A sweep's folder in the dashboard without a browser (app/replay/sweep_view.py): recognised by
content, the heatmap's grid from the results table, snapping to the grid, the figure's cells
and marks, and which gains a cell loads (its run's session, every gain it started with)."""

from __future__ import annotations

import math
import shutil

import numpy as np
import plotly.graph_objects as go
import pytest
from kuka_lab_app.replay.sweep_view import (
    METRICS,
    OpenedSweep,
    SweepGrid,
    cell_gains,
    heatmap_figure,
    is_sweep_folder,
    open_any,
    open_sweep,
    snap,
)

import kuka_core
from kuka_core.runs import RunFileError

# Short runs of the course's task (0.5 s at 1 kHz); D = 100 N·m·s/rad diverges on the wrist
# (dt·λmax(M⁻¹D) far above 2), so the grid has diverged cells to mark.
TASK = {"robot": "iiwa14-course", "controller": "pd", "dt": 1e-3, "segment_time": 0.3, "hold_time": 0.2}
ERROR = METRICS["error at the goals [mm]"]


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "pd"
    kuka_core.sweep(out=out, workers=0, grid={"P": [100, 50], "D": [1, 2, 100]}, **TASK)
    return out


@pytest.fixture(scope="module")
def sweep(folder) -> OpenedSweep:
    return open_sweep(folder)


def test_a_sweep_folder_is_recognised_by_its_study_and_results(folder, tmp_path):
    assert is_sweep_folder(folder)
    assert isinstance(open_any(folder), OpenedSweep)
    run = tmp_path / "run"
    shutil.copytree(folder / "runs" / next(p.name for p in (folder / "runs").iterdir()), run)
    assert not is_sweep_folder(run)  # a run's folder (a session, no study)
    study_only = tmp_path / "study_only"
    study_only.mkdir()
    shutil.copy(folder / "study.json", study_only / "study.json")
    assert not is_sweep_folder(study_only)  # a study with no results is not shown


def test_a_folder_that_is_neither_a_run_nor_a_sweep_is_one_sentence(tmp_path):
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(RunFileError) as exc:
        open_any(tmp_path)
    text = str(exc.value)
    assert "neither a recorded run" in text and "sweep's results folder" in text and "\n" not in text


def test_a_sweep_killed_before_compaction_opens_from_its_journal(folder, tmp_path, sweep):
    copy = tmp_path / "killed"
    shutil.copytree(folder, copy)
    for name in ("results.parquet", "results.csv", "report.html"):
        (copy / name).unlink()
    assert is_sweep_folder(copy)
    rows = open_sweep(copy).rows
    assert [r["run_id"] for r in rows] == [r["run_id"] for r in sweep.rows]
    assert [r["max_goal_error_m"] for r in rows] == [r["max_goal_error_m"] for r in sweep.rows]


def test_the_grid_is_sorted_and_each_cell_is_the_run_with_those_values(sweep):
    grid = SweepGrid.build(sweep)
    assert (grid.x.name, grid.y.name) == ("P", "D")
    assert grid.xs == [50.0, 100.0] and grid.ys == [1.0, 2.0, 100.0]  # sorted, whatever the grid's order
    assert len(grid.cells) == 6 == len(sweep.rows)
    z = grid.z(ERROR)
    assert z.shape == (3, 2)  # plotly's z: one row per y value
    for (i, j), row in grid.cells.items():
        assert (row["P"], row["D"]) == (grid.xs[i], grid.ys[j])
        err = row["max_goal_error_m"]
        if err is None:
            assert math.isnan(z[j, i])
        else:
            assert z[j, i] == pytest.approx(err * 1e3, rel=1e-12)


def test_the_diverged_cells_are_the_runs_that_diverged_and_never_among_the_best(sweep):
    grid = SweepGrid.build(sweep)
    diverged = grid.diverged()
    assert diverged == [(0, 2), (1, 2)]  # D = 100 at both P
    assert all(grid.cells[c]["diverged"] for c in diverged)
    best = grid.best()
    assert len(best) == 4 and not set(best) & set(diverged)
    errors = [grid.cells[c]["max_goal_error_m"] for c in best]
    assert errors == sorted(errors)
    assert grid.label(best[0]).startswith(f"P = {grid.xs[best[0][0]]:g}, D = {grid.ys[best[0][1]]:g}: ")


def test_snapping_picks_the_nearest_grid_value_and_a_log_axis_by_ratio():
    assert snap([50.0, 100.0], 74.0) == 0 and snap([50.0, 100.0], 76.0) == 1
    assert snap([50.0, 100.0], -1e9) == 0 and snap([50.0, 100.0], 1e9) == 1
    assert snap([10.0, 100.0, 1000.0], 40.0) == 0  # linear: 40 is nearer 10 than 100
    assert snap([10.0, 100.0, 1000.0], 40.0, log=True) == 1  # geometric: 40/10 = 4 > 100/40 = 2.5


def test_a_cell_loads_every_gain_its_run_started_with(sweep):
    grid = SweepGrid.build(sweep)
    for (i, j), row in grid.cells.items():
        target = cell_gains(sweep, row)
        assert (target.controller, target.robot, target.dt) == ("pd", "iiwa14-course", 1e-3)
        assert target.run_id == row["run_id"]
        assert np.all(np.asarray(target.gains["P"], dtype=float) == grid.xs[i])
        assert np.all(np.asarray(target.gains["D"], dtype=float) == grid.ys[j])
        assert set(target.gains) == {"P", "D"}


def test_a_per_joint_axis_loads_the_whole_vector_with_that_joint_changed(tmp_path):
    out = tmp_path / "wrist"
    kuka_core.sweep(out=out, workers=0, grid={"P": [50, 100], "D[6]": [0.5, 1.5]}, gains={"D": 2.0}, **TASK)
    sweep = open_sweep(out)
    grid = SweepGrid.build(sweep)
    assert grid.y.name == "D[6]" and grid.ys == [0.5, 1.5]
    d = np.asarray(cell_gains(sweep, grid.cells[(1, 0)]).gains["D"], dtype=float)
    assert d.tolist() == [2.0] * 6 + [0.5]


def test_a_missing_session_is_one_sentence(folder, tmp_path):
    copy = tmp_path / "lost"
    shutil.copytree(folder, copy)
    sweep = open_sweep(copy)
    row = sweep.rows[0]
    (copy / "runs" / row["run_id"] / "session.json").unlink()
    with pytest.raises(RunFileError) as exc:
        cell_gains(sweep, row)
    assert "session" in str(exc.value) and "\n" not in str(exc.value)


def test_the_figure_marks_the_diverged_cells_and_outlines_the_chosen_one(sweep):
    grid = SweepGrid.build(sweep)
    fig = heatmap_figure(grid, ERROR, (1, 0))
    heat = next(t for t in fig.data if isinstance(t, go.Heatmap))
    z = np.array([[math.nan if v is None else v for v in row] for row in heat.z], dtype=float)
    expect = np.log10(grid.z(ERROR))
    assert np.array_equal(np.isnan(z), np.isnan(expect))
    assert np.allclose(z[np.isfinite(z)], expect[np.isfinite(expect)], rtol=0, atol=1e-12)
    marks = next(t for t in fig.data if isinstance(t, go.Scatter))
    assert list(marks.x) == ["50", "100"] and list(marks.y) == ["100", "100"]
    (rect,) = fig.layout.shapes
    assert (rect.x0, rect.x1, rect.y0, rect.y1) == (0.5, 1.5, -0.5, 0.5)
    settling = heatmap_figure(grid, METRICS["settling time [s]"], None)
    assert not settling.layout.shapes
    heat = next(t for t in settling.data if isinstance(t, go.Heatmap))
    z = np.array([[math.nan if v is None else v for v in row] for row in heat.z], dtype=float)
    expect = grid.z(METRICS["settling time [s]"])
    assert np.array_equal(np.isnan(z), np.isnan(expect)) and np.allclose(z[np.isfinite(z)], expect[np.isfinite(expect)])


def test_a_sweep_with_one_numeric_axis_is_refused_with_one_sentence(tmp_path):
    out = tmp_path / "one"
    kuka_core.sweep(out=out, workers=0, grid={"P": [50, 100]}, **TASK)
    with pytest.raises(RunFileError) as exc:
        SweepGrid.build(open_sweep(out))
    assert "a heatmap needs two" in str(exc.value) and "\n" not in str(exc.value)


def test_serve_refuses_a_folder_that_is_neither_before_the_server_starts(tmp_path, folder):
    from kuka_lab_app.server import serve

    with pytest.raises(RunFileError, match="neither a recorded run"):
        serve(port=0, open_paths=[str(folder), str(tmp_path)], run_seconds=0.0)


def test_another_varied_value_makes_one_grid_per_slice(tmp_path):
    out = tmp_path / "rotor"
    kuka_core.sweep(out=out, workers=0, grid={"P": [50, 100], "D": [1, 2], "rotor_inertia": ["on", "off"]}, **TASK)
    sweep = open_sweep(out)
    first = SweepGrid.build(sweep)
    assert first.slices == ["rotor_inertia = on", "rotor_inertia = off"] and first.slice == "rotor_inertia = on"
    off = SweepGrid.build(sweep, "rotor_inertia = off")
    assert off.slice == "rotor_inertia = off" and len(off.cells) == 4 == len(first.cells)
    assert all(r["rotor_inertia"] is False for r in off.cells.values())
    assert all(r["rotor_inertia"] is True for r in first.cells.values())
    # The same gains, another plant: the error at the goals differs cell by cell.
    assert not np.array_equal(off.z(ERROR), first.z(ERROR))


def test_a_sampled_study_s_grid_holds_every_run_whatever_else_it_drew(tmp_path):
    """--samples over three ranges: the third is drawn per run, so it makes no slices (each
    would hold one run): the grid has every run, one cell each."""
    out = tmp_path / "sampled"
    kuka_core.sweep(out=out, workers=0, grid={"P": "50:300", "D": "1:6", "D[6]": "0.5:2"}, samples=5, seed=2, **TASK)
    grid = SweepGrid.build(open_sweep(out))
    assert grid.slices == ["all runs"] and len(grid.cells) == 5


def test_a_sampled_study_is_a_scatter_of_its_runs_and_a_dropdown_always_reaches_a_run(tmp_path):
    """Random samples on a category grid were 30 × 30 cells, 870 of them empty: the figure is a
    scatter on numeric axes instead, and choosing one value selects the run that has it."""
    out = tmp_path / "sampled"
    kuka_core.sweep(out=out, workers=0, grid={"P": "50:300", "D": "1:6"}, samples=6, seed=4, **TASK)
    grid = SweepGrid.build(open_sweep(out))
    assert grid.sampled and len(grid.cells) == 6
    fig = heatmap_figure(grid, ERROR, next(iter(grid.cells)))
    runs = fig.data[0]
    assert runs.type == "scatter" and len(runs.x) == 6 and not any(t.type == "heatmap" for t in fig.data)
    assert fig.layout.xaxis.type == "linear"
    start = next(iter(grid.cells))
    other = next(c for c in grid.cells if c[0] != start[0])
    assert grid.choose(other[0], start[1], start) == other  # a new P: the run with that P, its own D
    assert grid.choose(start[0], other[1], start) == other  # a new D: the run with that D


def test_a_sampled_study_with_diverged_runs_draws_them_without_a_colour(tmp_path):
    """Runs that diverged before their goals were due have no error: a scatter of the others
    coloured by their error, hollow rings at the valueless ones and ✕ on the diverged (a None
    colour made plotly refuse the whole figure, and the dashboard would not open)."""
    out = tmp_path / "sampled"
    kuka_core.sweep(out=out, workers=0, grid={"P": "50:300", "D": "1:40"}, samples=8, seed=3, **TASK)
    grid = SweepGrid.build(open_sweep(out))
    div = grid.diverged()
    assert div and len(div) < len(grid.cells)  # (D up to 40 N·m·s/rad: 6 of these 8 diverge)
    fig = heatmap_figure(grid, ERROR, None)
    runs, rings = fig.data[0], next(t for t in fig.data if t.name.startswith("no value"))
    z = grid.z(ERROR)
    valued = [c for c in grid.cells if math.isfinite(z[c[1], c[0]])]
    assert len(runs.x) == len(valued) and len(rings.x) == len(grid.cells) - len(valued) >= 1
    assert np.all(np.isfinite(np.asarray(runs.marker.color, dtype=float)))
    assert next(t for t in fig.data if t.name == "diverged").x is not None
