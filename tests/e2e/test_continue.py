"""The Replay tab's *Continue from here* in a browser: a live run from the replayed tick starts
from that row's q and q̇ (and the settings in force), and a run that embeds a user's code is
refused with one sentence (serve never runs embedded code).

The runs are recorded headlessly with `kuka-lab run --out` into a temporary folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, SHORT_TASK, kuka_lab, notification, open_tab, wait_until  # tests/e2e/conftest.py

from kuka_core.runs import open_run


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> dict[str, Path]:
    """A pid run (a law with state) and a run of a user's file, as `run --out` folders."""
    out = tmp_path_factory.mktemp("recorded")
    done = kuka_lab("run", "--controller", "pid", *SHORT_TASK, "--out", str(out / "pid"), "--no-replay")
    assert done.returncode == 0, done.stderr
    user = kuka_lab("run", "--controller", str(REPO / "examples" / "controllers" / "pd.py"), *SHORT_TASK,
                    "--out", str(out / "user"), "--no-replay")
    assert user.returncode == 0, user.stderr
    return {"pid": out / "pid", "user": out / "user"}


def first_live_row(dash) -> tuple[float, np.ndarray, np.ndarray]:
    """(t, q, q̇) of the live run's first logged row (its ring holds the run's start: < 10 s in)."""
    log = dash.loop.runner.log
    return float(log.column("t")[0]), log.column("q")[0].copy(), log.column("dq")[0].copy()


def test_continue_from_here_starts_the_live_run_at_the_replayed_row(page, dash, recorded):
    wait_until(lambda: dash.loop.snapshot() is not None, page, what="the live run's first row")
    open_tab(page, "Replay")
    rec = dash.replay.open_path(recorded["pid"])
    wait_until(lambda: dash.replay.current is rec, page, what="the replay of pid")
    generation = dash.loop.generation
    t = 0.45  # mid first segment: the arm moving, the integral not zero
    dash.ui.call(dash.replay.seek, t)
    k = rec.row_at(t)
    wait_until(lambda: dash.replay.clock is not None and dash.replay.clock.row == k, page, what=f"the replay at row {k}")
    page.get_by_role("button", name="Continue from here").click()
    wait_until(lambda: dash.loop.generation > generation and dash.loop.task_running, page, what="the continued run")
    notification(page, "Continuing pid live from").wait_for()
    assert not dash.replay.active and not dash.loop.paused
    run = open_run(recorded["pid"])
    q_log, dq_log, state_log = run.log.column("q"), run.log.column("dq"), run.log.column("state")
    t0, q0, dq0 = first_live_row(dash)
    assert t0 == 0.0
    np.testing.assert_array_equal(q0, q_log[k])  # the live arm's first row is the replayed row
    np.testing.assert_array_equal(dq0, dq_log[k])
    assert np.abs(dq_log[k]).max() > 0.05  # (a starting velocity that a restart at rest would lose)
    task = dash.loop.task_scenario
    assert task is not None and task.controller == "pid"
    np.testing.assert_array_equal(task.state0, state_log[k])  # the law's state, recorded in the live session
    assert np.abs(state_log[k]).max() > 0
    wait_until(lambda: float(dash.loop.snapshot()["t"]) > 0.2, page, what="the continued run going on")


def test_a_run_with_embedded_code_is_refused_with_one_sentence(page, dash, recorded):
    wait_until(lambda: dash.loop.snapshot() is not None, page, what="the live run's first row")
    open_tab(page, "Replay")
    rec = dash.replay.open_path(recorded["user"])
    wait_until(lambda: dash.replay.current is rec, page, what="the replay of the user's run")
    generation = dash.loop.generation
    page.get_by_role("button", name="Continue from here").click()
    notification(page, "never runs: it can be replayed, not continued").wait_for()
    assert dash.replay.active and dash.loop.generation == generation  # still replaying, no new run
