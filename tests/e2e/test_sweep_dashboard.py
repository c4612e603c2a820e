"""A sweep's results folder in the dashboard (`serve --open DIR`): the heatmap is shown in the
Replay tab, a cell is chosen with its two values, and *Load these gains* switches the live
arm to the sweep's robot and sets the live controller's gains to that run's.

The sweep (2 × 2 short runs) is made with `kuka-lab sweep --out` into a temporary folder.
`KUKA_LAB_SWEEP_SCREENSHOT=docs/img/sweep-dashboard.png` saves the picture docs/replay.md shows."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import gains_of, open_tab, wait_until  # tests/e2e/conftest.py
from kuka_lab_app.replay.sweep_view import SweepView, open_sweep, snap

from kuka_core.session import load_session

REPO = Path(__file__).resolve().parents[2]


SHOT = os.environ.get("KUKA_LAB_SWEEP_SCREENSHOT")
# 2 × 2 short runs; for the docs' picture the course's whole task over a 5 × 8 log grid (40
# runs of 12 s; the largest D diverge).
GRID = (["--log-grid", "P=25:400:5", "--log-grid", "D=0.5:64:8"] if SHOT else
        ["--grid", "P=50,100", "--grid", "D=1,2", "--segment-time", "0.3", "--hold-time", "0.2"])


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("sweep") / "pd"
    done = subprocess.run([sys.executable, "-m", "kuka_core.cli", "sweep", *GRID, "--robot", "iiwa14-course",
                           "--dt", "0.001", "--workers", "1", "--out", str(out)], cwd=REPO, capture_output=True,
                          text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    return out


def pick(page, label: str, option: str) -> None:
    """Choose `option` in the visible dropdown labelled exactly `label` (a Mantine Select)."""
    page.get_by_role("combobox", name=label, exact=True).click()
    page.get_by_role("option", name=option, exact=True).click()


def test_the_heatmap_is_shown_and_a_cell_loads_its_gains_into_the_live_controller(page, dash, sweep_dir, tmp_path):
    assert dash.loop.settings.robot == "iiwa14"  # the live arm is another: loading switches it
    view = SweepView(dash, open_sweep(sweep_dir))
    dash.sweeps.append(view)
    open_tab(page, "Replay")
    page.locator(".js-plotly-plot").first.wait_for(state="visible")
    page.locator(".js-plotly-plot").filter(has_text="error at the goals").first.wait_for()
    assert len(page.locator(".js-plotly-plot .hm, .js-plotly-plot image").all()) >= 1  # the heatmap's layer
    # Choose P = 50, D = 1 in the browser: the cell follows, then load it.
    pick(page, "P", "50")
    pick(page, "D", "1")
    cell = (snap(view.grid.xs, 50.0), snap(view.grid.ys, 1.0))
    wait_until(lambda: view.cell == cell, page, what="the chosen cell")
    row = view.grid.cells[cell]
    assert (row["P"], row["D"]) == pytest.approx((50.0, 1.0), rel=1e-12)
    p, d = row["P"], row["D"]
    wait_until(lambda: view.info.content.startswith(f"<small>run `{row['run_id']}`"), page,
               what="the cell's run written under the figure")
    page.get_by_role("button", name="Load these gains").click()
    wait_until(lambda: view.loaded is not None, page, timeout=90, what="the gains loaded")
    wait_until(lambda: dash.loop.runner.robot.name == "iiwa14-course" and dash.loop.runner.controller.name == "pd"
               and np.all(gains_of(dash, "P") == p) and np.all(gains_of(dash, "D") == d), page,
               timeout=60, what="the live controller running that run's gains")
    # Exactly the run's gains, as its session re-runs them.
    session = load_session(sweep_dir / "runs" / row["run_id"] / "session.json")
    for key, value in session.gains.items():
        assert np.array_equal(gains_of(dash, key), np.broadcast_to(np.asarray(value, dtype=float), (7,)))
    # The Gains tab shows them (the panel's one gain path set its fields).
    fields = dash.panel.gains.widgets["pd"].fields
    assert [float(b.value) for b in fields["P"]] == pytest.approx([p] * 7, rel=1e-9)
    assert [float(b.value) for b in fields["D"]] == pytest.approx([d] * 7, rel=1e-9)
    # The metric dropdown redraws the figure with the settling time.
    pick(page, "Show", "settling time [s]")
    page.locator(".js-plotly-plot").filter(has_text="settling time").first.wait_for()
    pick(page, "Show", "error at the goals [mm]")
    page.locator(".js-plotly-plot").filter(has_text="error at the goals").first.wait_for()
    page.wait_for_timeout(1500)  # the plot drawn before the picture
    shot = Path(SHOT).resolve() if SHOT else tmp_path / "sweep.png"
    page.screenshot(path=str(shot), timeout=120_000)
    assert shot.stat().st_size > 10_000


def test_loading_on_the_same_arm_switches_only_the_controller_and_snaps_to_the_grid(sweep_dir):
    from conftest import free_port
    from kuka_lab_app.server import Dashboard

    dash = Dashboard(host="127.0.0.1", port=free_port(), robot="iiwa14-course")
    dash.start()
    try:
        dash.ui.call(setattr, dash.panel.controller, "value", "pid")  # the live controller is another law
        wait_until(lambda: dash.loop.runner.controller.name == "pid", what="pid running")
        generation = dash.loop.generation
        view = SweepView(dash, open_sweep(sweep_dir))
        cell = view.select(97.0, 1.9)  # snapped to the nearest grid point
        row = view.grid.cells[cell]
        assert row["P"] == pytest.approx(100.0) and row["D"] == pytest.approx(2.0)
        view.load_cell(None)
        wait_until(lambda: view.loaded is not None and dash.loop.runner.controller.name == "pd"
                   and np.all(gains_of(dash, "P") == row["P"]) and np.all(gains_of(dash, "D") == row["D"]),
                   what="pd running that run's gains")
        assert dash.loop.runner.robot.name == "iiwa14-course"
        assert dash.loop.generation == generation  # no new run: the arm was not switched
        assert dash.stats.errors == [] and list(dash.loop.errors) == []
    finally:
        dash.stop()
