"""The comparison table with the live run shown: the references alone while the live task
runs, then the live run's own column once its task has finished (its session re-run
headlessly, as Pin does), with the references' differences to it."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

from conftest import open_tab, wait_until  # tests/e2e/conftest.py

REPO = Path(__file__).resolve().parents[2]


def test_the_table_gets_the_live_runs_column_when_its_task_has_finished(page, dash, tmp_path):
    out = tmp_path / "impedance"
    done = subprocess.run([sys.executable, "-m", "kuka_core.cli", "run", "--controller", "impedance", "--robot",
                           "iiwa14", "--segment-time", "0.6", "--hold-time", "0.4", "--out", str(out), "--no-replay"],
                          cwd=REPO, capture_output=True, text=True, timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    open_tab(page, "Replay")
    dash.replay.open_path(out)
    wait_until(lambda: dash.replay.active, page, what="the replay of impedance")
    page.get_by_role("button", name="Pin as reference").click()
    wait_until(lambda: len(dash.replay.refs) == 1, page, what="the reference pinned")
    page.get_by_role("button", name="Back to live").click()
    wait_until(lambda: not dash.replay.active, page, what="back to live")
    table = page.get_by_test_id("kuka-compare")
    # No live task yet: the reference alone (the replayed run's column goes with the table
    # Back to live rewrites, which reaches the browser a moment after the replay ends).
    wait_until(lambda: "ref 1" in table.inner_text() and "current:" not in table.inner_text(), page,
               what="the table without the replayed run's column")
    dash.loop.post("settings", {"segment_time": 0.5})
    dash.loop.post("speed", {"speed": 2.0})  # (faster still, the live session to re-run grows long)
    dash.loop.post("run_task")
    # Task end 1.0 s (two goals of 0.5 s), finished 2 s later; the column follows within a second.
    table.filter(has_text=re.compile(r"current: .*live")).wait_for(timeout=90_000)
    rows = [r.split("\t") for r in table.inner_text().splitlines()]
    controller = next(r for r in rows if r[0].strip() == "controller")
    assert [c.strip() for c in controller[1:]] == ["pd", "impedance"]
    live = dash.replay._live_run()
    assert live is not None and live.label == "pd" and not live.diverged
    assert live.log.column("t")[-1] >= 3.0  # the re-run reaches the finished task's time
    rms = next(r for r in rows if r[0].strip().startswith("rms"))
    assert "(" in rms[2]  # the reference's cell holds its difference to the live run
