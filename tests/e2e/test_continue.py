"""The Replay tab's *Continue from here* in a browser: a live run from the replayed tick starts
from that row's q and q̇ (and the settings in force), the panel's widgets then show those
settings, and a run that embeds a user's code is refused with one sentence (serve never runs
embedded code).

The runs are recorded headlessly with `kuka-lab run --out` into a temporary folder."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from conftest import (  # tests/e2e/conftest.py
    REPO,
    SHORT_TASK,
    form_field,
    gains_of,
    kuka_lab,
    notification,
    open_tab,
    wait_until,
)

from kuka_core.runs import open_run


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> dict[str, Path]:
    """A pid run (a law with state), a run of a user's file, and an impedance run whose
    settings all differ from the live panel's (pd, gravity compensation on, no joint friction,
    saturation on, rotor inertia on, period auto), as `run --out` folders."""
    out = tmp_path_factory.mktemp("recorded")
    runs = {"pid": ["--controller", "pid"],
            "user": ["--controller", str(REPO / "examples" / "controllers" / "pd.py")],
            "impedance": ["--controller", "impedance", "--gains", '{"K": 1500, "joint_damping": false}',
                          "--joint-damping", "--no-saturate", "--no-rotor-inertia", "--dt", "0.0005"]}
    for name, args in runs.items():
        done = kuka_lab("run", *args, *SHORT_TASK, "--out", str(out / name), "--no-replay")
        assert done.returncode == 0, done.stderr
    return {name: out / name for name in runs}


def replay_of(page, dash, path: Path):
    """Open the recorded run at `path` in the Replay tab (the live run going) and wait until it is shown."""
    wait_until(lambda: dash.loop.snapshot() is not None, page, what="the live run's first row")
    open_tab(page, "Replay")
    rec = dash.replay.open_path(path)
    wait_until(lambda: dash.replay.current is rec, page, what=f"the replay of {path.name}")
    return rec


def continue_at(page, dash, rec, t: float) -> int:
    """Seek the replay of `rec` to `t` [s], press *Continue from here*, wait for the continued
    run; returns the replayed row."""
    generation = dash.loop.generation
    dash.ui.call(dash.replay.seek, t)
    k = rec.row_at(t)
    wait_until(lambda: dash.replay.clock is not None and dash.replay.clock.row == k, page, what=f"the replay at row {k}")
    page.get_by_role("button", name="Continue from here").click()
    wait_until(lambda: dash.loop.generation > generation and dash.loop.task_running, page, what="the continued run")
    return k


def first_live_row(dash) -> tuple[float, np.ndarray, np.ndarray]:
    """(t, q, q̇) of the live run's first logged row (its ring holds the run's start: < 10 s in)."""
    log = dash.loop.runner.log
    return float(log.column("t")[0]), log.column("q")[0].copy(), log.column("dq")[0].copy()


def test_continue_from_here_starts_the_live_run_at_the_replayed_row(page, dash, recorded):
    rec = replay_of(page, dash, recorded["pid"])
    k = continue_at(page, dash, rec, 0.45)  # mid first segment: the arm moving, the integral not zero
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
    replay_of(page, dash, recorded["user"])
    generation = dash.loop.generation
    page.get_by_role("button", name="Continue from here").click()
    notification(page, "never runs: it can be replayed, not continued").wait_for()
    assert dash.replay.active and dash.loop.generation == generation  # still replaying, no new run


def test_after_continue_the_panel_shows_the_settings_the_continued_run_runs_with(page, dash, recorded):
    rec = replay_of(page, dash, recorded["impedance"])
    panel = dash.panel
    assert (panel.controller.value, panel.dt.value) == ("pd", "auto (stable)")  # the live panel's, all different
    assert panel.switches.gravity_comp.value and panel.switches.saturate.value and panel.rotor_inertia.value
    assert not panel.switches.joint_damping.value
    continue_at(page, dash, rec, 0.45)
    r = dash.loop.runner
    assert (r.controller.name, r.dt, r.rotor_inertia) == ("impedance", 0.0005, False)  # what the live run runs with
    assert (r.sim.options.gravity_comp, r.sim.options.joint_damping, r.sim.options.saturate) == (False, True, False)
    # The widgets, read back in the browser.
    open_tab(page, "Run")
    wait_until(lambda: page.get_by_role("combobox", name="Controller", exact=True).input_value() == "impedance",
               page, what="the controller dropdown showing impedance")
    assert page.get_by_role("combobox", name="Control period").input_value() == "0.5 ms (2 kHz)"
    assert page.get_by_role("combobox", name="Robot").input_value() == "iiwa14"
    open_tab(page, "Switches")
    switches = {label: page.get_by_role("checkbox", name=label).is_checked() for label in (
        "Simulator gravity compensation", "Joint friction", "Torque saturation at effort limits", "Motor rotor inertia")}
    assert switches == {"Simulator gravity compensation": False, "Joint friction": True,
                        "Torque saturation at effort limits": False, "Motor rotor inertia": False}
    open_tab(page, "Gains")
    assert not page.get_by_role("checkbox", name="Controller joint damping term −Dθ̇ on").is_checked()
    for key, label in (("K", "K (task stiffness)"), ("d", "d (task damping)")):
        shown = [float(form_field(page, label, f"axis {a}").input_value()) for a in "xyz"]
        np.testing.assert_allclose(shown, gains_of(dash, key)[:3], rtol=1e-5)  # (six digits shown)
    assert gains_of(dash, "K")[0] == 1500.0
    # The redraw posted nothing: no controller, switch or gain event in the continued run.
    page.wait_for_timeout(1000)
    assert dash.loop.recorded == [] and dash.loop.runner is r
