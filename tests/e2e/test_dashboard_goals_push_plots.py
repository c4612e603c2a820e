"""Issue 12, items 1, 5, 6, 7 and 8: goals, Follow, the push handle and the charts, driven
through a real headless Chromium and checked on the server side.

Pinned to iiwa14-course (the course's gains and inertias), so the model issue's new iiwa14
defaults do not change what these reproduce. A fresh dashboard and tab for every test (conftest.py says why).
A gizmo drag in software-rendered WebGL is too slow and fragile to script with the mouse,
so drags call what viser calls when a drag ends (as in test_dashboard.py); every other
action goes through the page.
"""

from __future__ import annotations

import io
import re
import time
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import (  # tests/e2e/conftest.py (rootdir-relative import)
    close_notifications,
    free_port,
    open_tab,
    wait_until,
)
from PIL import Image

ROBOT = "iiwa14-course"
GOALS = [[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]]
VIEWPORT = {"width": 1600, "height": 950}  # as conftest.py
TIMEOUT_MS = 90_000


def drag(goal, position) -> None:
    """What viser does when the user drags `goal`'s gizmo to `position` and lets go."""
    goal._controls.position = np.asarray(position, dtype=float)
    goal._on_gizmo(SimpleNamespace(phase="update"))
    goal._on_gizmo(SimpleNamespace(phase="end"))


def ee_at(dash, t: float) -> np.ndarray:
    """The logged end-effector position at sim time `t` (within one tick)."""
    w = dash.loop.window(seconds=60.0, max_points=10**7)
    k = int(np.argmin(np.abs(w["t"] - t)))
    assert abs(w["t"][k] - t) <= dash.loop.status().dt + 1e-12
    return w["x"][k]


def status_text(page) -> str:
    return page.locator("[data-testid=kuka-status]").inner_text()


@pytest.fixture
def cdash():
    from kuka_lab_app.server import Dashboard

    dashboard = Dashboard(host="127.0.0.1", port=free_port(), robot=ROBOT)
    dashboard.start()
    yield dashboard
    dashboard.stop()


@pytest.fixture
def cpage_shared(browser, cdash):
    page = browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(cdash.url)
    page.get_by_role("button", name="Run task").wait_for()
    yield page, errors
    page.close()


@pytest.fixture
def cpage(cpage_shared, cdash):
    """The test's tab on its fresh dashboard, holding at home at real-time speed."""
    page, errors = cpage_shared
    n = len(errors)
    wait_until(lambda: cdash.loop.snapshot() is not None and not cdash.loop.task_running, what="a first row")
    yield page
    page.wait_for_timeout(50)
    assert errors[n:] == [], f"page errors: {errors[n:]}"
    assert cdash.stats.errors == [], "UI thread errors:\n" + "\n".join(cdash.stats.errors)
    assert list(cdash.loop.errors) == [], "sim thread errors:\n" + "\n".join(cdash.loop.errors)
    assert cdash.loop.alive


# -- item 1: Follow dragged goal must not break the task -------------------------------------------

def test_after_follow_and_untick_run_task_runs_every_goal_from_where_the_goals_are(cpage, cdash):
    page = cpage
    open_tab(page, "Run")
    follow = page.get_by_role("checkbox", name="Follow dragged goal")
    follow.check()
    wait_until(lambda: cdash.panel.follow.value, what="Follow on", page=page)
    moved = np.array([0.6, 0.0, 0.8])
    drag(cdash.goals[0], moved)
    wait_until(lambda: np.allclose(cdash.loop.settings.goals[0], moved), what="the follow command", page=page)
    follow.uncheck()
    wait_until(lambda: not cdash.panel.follow.value, what="Follow off", page=page)

    page.get_by_role("button", name="Run task").click()
    wait_until(lambda: cdash.loop.task_running and 0 < cdash.loop.status().t < 5.0, what="the task", page=page)
    assert "goal 1 → goal 2" in page.get_by_role("button", name="Run task").inner_text()
    wait_until(lambda: "last goal due at 10 s" in status_text(page), timeout=10, what="the status", page=page)
    assert len(cdash.loop.settings.goals) == 2

    wait_until(lambda: cdash.loop.status().t > 10.2, what="sim t > 10.2 s", page=page)
    assert cdash.loop.status().diverged is None
    err1 = np.linalg.norm(ee_at(cdash, 5.0) - moved)
    err2 = np.linalg.norm(ee_at(cdash, 10.0) - np.array(GOALS[1]))
    assert err1 < 0.02, f"{1e3 * err1:.1f} mm from the moved goal 1 at its due time 5 s"
    assert err2 < 0.02, f"{1e3 * err2:.1f} mm from goal 2 at its due time 10 s"


def test_leaving_follow_during_a_task_puts_the_task_back_on_its_schedule(cpage, cdash):
    page = cpage
    open_tab(page, "Run")
    # A quarter of real time until the task is paused below: the task must still have goal 1
    # ahead when Follow ends.
    cdash.loop.post("speed", {"speed": 0.25}, key="speed")
    follow = page.get_by_role("checkbox", name="Follow dragged goal")
    follow.check()
    wait_until(lambda: cdash.panel.follow.value, what="Follow on", page=page)
    page.get_by_role("button", name="Run task").click()
    wait_until(lambda: cdash.loop.task_running and 0.5 < cdash.loop.status().t < 5.0, what="the task", page=page)
    # Paused while the page is clicked through, so how slow the clicks are (seconds each under
    # load) cannot eat the first segment: commands still apply while paused.
    cdash.loop.post("pause")
    wait_until(lambda: cdash.loop.status().paused, what="paused", page=page)
    moved = np.array([0.5, -0.2, 0.8])
    drag(cdash.goals[0], moved)
    wait_until(lambda: np.allclose(cdash.loop.settings.goals[0], moved), what="the follow command", page=page)
    # A click event on the box itself: while a task runs the status line reflows the panel
    # (issue 12 item 9), and Playwright's click waits for the layout to be still.
    follow.dispatch_event("click")
    wait_until(lambda: not cdash.panel.follow.value, what="Follow off", page=page)
    assert cdash.loop.status().t < 3.0, "too slow to leave the task time to be restored"
    cdash.loop.post("speed", {"speed": 1.0}, key="speed")
    cdash.loop.post("resume")
    wait_until(lambda: "last goal due at 10 s" in status_text(page), timeout=10, what="the restored status",
               page=page)
    wait_until(lambda: cdash.loop.status().t > 10.2, what="sim t > 10.2 s", page=page)
    err1 = np.linalg.norm(ee_at(cdash, 5.0) - moved)
    err2 = np.linalg.norm(ee_at(cdash, 10.0) - np.array(GOALS[1]))
    # Re-planned from a moving arm with a first segment as short as the clicks left it, the
    # course's lightly damped PD lags by up to ~0.1 m (measured 26–133 mm under load): at 5 s
    # it must be on its way through goal 1, not elsewhere; goal 2 at 10 s is the real check.
    assert err1 < 0.15, f"{1e3 * err1:.1f} mm from goal 1 at 5 s"
    assert err2 < 0.02, f"{1e3 * err2:.1f} mm from goal 2 at 10 s (the task was not restored)"


# -- items 5 and 6: the push handle ----------------------------------------------------------------

def _push_on(page, cdash) -> None:
    open_tab(page, "Push")
    page.get_by_role("checkbox", name="Push the arm").check()
    wait_until(lambda: cdash.panel.push_enable.value and cdash.push_handle.visible, what="the push handle",
               page=page)


def _handle_drag(cdash, delta) -> None:
    """Grab the push handle and move it by `delta` [m] (what viser reports for a drag)."""
    cdash._push_phase(SimpleNamespace(phase="start"))
    cdash.push_handle.position = tuple(np.array(cdash.push_handle.position) + np.asarray(delta, dtype=float))
    cdash._push_phase(SimpleNamespace(phase="update"))
    cdash._push_phase(SimpleNamespace(phase="end"))


def test_release_removes_the_spring_and_puts_the_handle_back_next_to_the_ee(cpage, cdash):
    page = cpage
    _push_on(page, cdash)
    time.sleep(0.3)  # the handle parks next to the end effector
    x0 = cdash.loop.snapshot()["x"].copy()
    _handle_drag(cdash, (0.05, 0.0, 0.0))  # along x: the one direction the arm can move at home
    wait_until(lambda: np.linalg.norm(cdash.loop.snapshot()["x"] - x0) > 0.01, what="the arm pushed", page=page)
    assert np.linalg.norm(cdash.loop.runner.force) > 1.0

    page.get_by_role("button", name="Release").click()
    wait_until(lambda: not np.any(cdash.loop.runner.force), timeout=10, what="zero force", page=page)
    # The arm springs back to its hold pose; the force must stay zero all the way.
    forces = []
    for _ in range(20):
        page.wait_for_timeout(100)
        forces.append(float(np.linalg.norm(cdash.loop.runner.force)))
    assert max(forces) == 0.0, f"the spring came back after Release: |f| up to {max(forces):.1f} N"
    # (The course's PD, ζ ≈ 0.05 about the shoulder, swings back for seconds: where the arm
    # is now says nothing; that the handle rides along with it, at no force, does.) The
    # handle follows the arm at the UI's refresh rate, so a swinging arm is ahead of it by
    # however late the UI thread runs under load: pause, and the handle must come to rest
    # exactly at its parking offset from the still end effector.
    cdash.loop.post("pause")
    wait_until(lambda: cdash.loop.status().paused, what="paused", page=page)
    x = cdash.loop.snapshot()["x"].copy()
    wait_until(lambda: np.linalg.norm(np.array(cdash.push_handle.position) - x - cdash.push.offset) < 2e-3,
               timeout=20, what="the handle parked next to the still end effector", page=page)
    offset = np.array(cdash.push_handle.position) - x
    assert 0.15 <= np.linalg.norm(offset) <= 0.25, f"handle {offset} from the ee, not parked next to it"
    assert float(np.linalg.norm(cdash.loop.runner.force)) == 0.0


def test_pushing_along_a_direction_the_arm_cannot_move_in_says_so(cpage, cdash):
    page = cpage
    _push_on(page, cdash)
    time.sleep(0.3)
    _handle_drag(cdash, (0.0, 0.0, 0.1))  # straight up at the stretched home pose: J has rank 1
    page.get_by_text(re.compile("cannot move its end effector along this push")).first.wait_for(timeout=20_000)
    page.get_by_role("button", name="Release").click()
    wait_until(lambda: not np.any(cdash.loop.runner.force), timeout=10, what="zero force", page=page)


def test_push_handle_never_sits_on_a_goal_and_is_shaped_unlike_one(cpage, cdash):
    page = cpage
    ee = cdash.loop.snapshot()["x"].copy()
    drag(cdash.goals[1], ee)  # a goal exactly on the end effector, as after a task
    wait_until(lambda: np.allclose(cdash.loop.settings.goals[1], ee), what="goal 2 on the ee", page=page)
    _push_on(page, cdash)
    wait_until(lambda: np.linalg.norm(np.array(cdash.push_handle.position) - ee) > 0.1, timeout=10,
               what="the handle parked", page=page)
    handle = np.array(cdash.push_handle.position)
    gaps = [np.linalg.norm(handle - g.position) for g in cdash.goals]
    assert min(gaps) >= 0.15, f"the push handle is {1e3 * min(gaps):.0f} mm from a goal"
    marker = cdash.push._marker
    assert type(marker).__name__ == "BoxHandle"  # goals are spheres
    assert tuple(marker.color) not in {tuple(g.color) for g in cdash.goals}
    assert cdash.push_handle.scale < cdash.goals[0]._controls.scale


# -- item 7: the charts ----------------------------------------------------------------------------

def _chart(page, title: str):
    return page.locator(".uplot").filter(has=page.locator(".u-title", has_text=title))


def test_joint_charts_have_a_legend_with_the_joint_names(cpage, cdash):
    page = cpage
    legend = _chart(page, "Joint positions vs desired").locator(".u-legend")
    legend.wait_for()
    labels = [t.strip() for t in legend.locator(".u-label").all_inner_texts()]
    for name in cdash.loop.robot().joint_names:
        assert name in labels, f"{name} missing from the legend {labels}"
    torque = [t.strip() for t in _chart(page, "Torques").locator(".u-legend .u-label").all_inner_texts()]
    assert "joint_7" in torque


def test_error_chart_shows_computed_torque_errors_of_micrometres_off_the_zero_line(cpage, cdash):
    page = cpage
    open_tab(page, "Run")
    page.get_by_role("combobox", name="Controller").click()
    page.get_by_role("option", name="computed_torque", exact=True).click()
    wait_until(lambda: cdash.loop.status().controller == "computed_torque", what="computed_torque", page=page)
    page.get_by_role("button", name="Run task").click()
    wait_until(lambda: cdash.loop.task_running and cdash.loop.status().t > 3.0, what="3 s of the task", page=page)
    w = cdash.loop.window(seconds=1.0)
    err_mm = 1e3 * np.linalg.norm(w["x_des"] - w["x"], axis=1)
    assert err_mm.max() < 0.1, f"computed torque error {err_mm.max():.3f} mm: not the case this test is about"
    chart = _chart(page, "End-effector error")
    # The charts redraw at ~10 Hz when the machine is idle and much less often under load,
    # and the first redraws after the switch still hold the previous law's larger errors in
    # their window: poll the picture (wait on what is drawn, not on time) until it shows the
    # newest 2 s off the zero line, or fail with the last height seen.
    heights: list[float] = []

    def drawn_off_the_zero_line() -> bool:
        over = chart.locator(".u-over").bounding_box()  # the plotting area
        shot = np.asarray(Image.open(io.BytesIO(page.screenshot(clip=over))).convert("RGB")).astype(int)
        h, w_px, _ = shot.shape
        r, g, b = shot[..., 0], shot[..., 1], shot[..., 2]
        line = (r > 220) & (g > 80) & (g < 150) & (b < 70)  # the series stroke, #ff6c0a
        rows = np.nonzero(line[:, int(0.8 * w_px):])[0]  # the newest 2 s of the window
        if rows.size <= 10:  # no error line drawn (yet)
            heights.append(float("nan"))
            return False
        heights.append(1.0 - float(np.median(rows)) / h)
        return heights[-1] > 0.2

    try:
        wait_until(drawn_off_the_zero_line, timeout=60, what="the error line off the zero line", page=page)
    except AssertionError:
        raise AssertionError(f"errors of {err_mm.mean():.4f} mm drawn at {heights[-5:]} of the height "
                             f"above the bottom (last 5 looks): flat on the zero line") from None
    choose_pd = page.get_by_role("combobox", name="Controller")
    choose_pd.click()
    page.get_by_role("option", name="pd", exact=True).click()
    wait_until(lambda: cdash.loop.status().controller == "pd", what="pd again", page=page)


# -- item 8: goals as numbers, labels, reset, unreachable, the workspace box ------------------------

def _field(page, k: int):
    """The text input in the row labelled "goal k+1 xyz [m]" (viser does not link the two)."""
    label = page.locator("label", has_text=f"goal {k + 1} xyz [m]")
    return label.locator("xpath=ancestor::*[.//input][1]").locator("input").first


def test_goal_fields_show_the_goals_and_apply_what_is_typed_on_enter_and_on_blur(cpage, cdash):
    page = cpage
    open_tab(page, "Run")
    field = _field(page, 0)
    assert field.input_value() == "0.700, 0.200, 0.700"
    assert _field(page, 1).input_value() == "0.300, 0.500, 0.900"

    field.fill("")
    field.press_sequentially("0.45, -0.1, 0.85", delay=30)
    page.wait_for_timeout(400)
    assert np.allclose(cdash.goals[0].position, GOALS[0]), "applied while typing"
    field.press("Enter")
    wait_until(lambda: np.allclose(cdash.loop.settings.goals[0], [0.45, -0.1, 0.85]), what="Enter applies",
               page=page)
    assert np.allclose(cdash.goals[0].position, [0.45, -0.1, 0.85])
    wait_until(lambda: field.input_value() == "0.450, -0.100, 0.850", what="the field tidied", page=page)

    field.fill("5e-1 0 0.8")  # scientific notation and spaces, applied on leaving the field
    field.press("Tab")
    wait_until(lambda: np.allclose(cdash.goals[0].position, [0.5, 0.0, 0.8]), what="blur applies", page=page)

    close_notifications(page)  # Mantine shows five at a time: earlier tests' notes would queue this one
    field.fill("up and left")
    field.press("Enter")
    page.get_by_text("goal 1 needs three numbers x, y, z in metres").first.wait_for()
    assert np.allclose(cdash.goals[0].position, [0.5, 0.0, 0.8])
    assert field.input_value() == "up and left", "what was typed is kept to be fixed"

    field.fill("5, 0, 0.8")
    field.press("Enter")
    page.get_by_text(re.compile(r"goal 1 x must be between -1\.14 and 1\.14 m.*got 5")).first.wait_for()
    assert np.allclose(cdash.goals[0].position, [0.5, 0.0, 0.8])


def test_goals_are_labelled_unreachable_shows_by_shape_and_text_and_reset_goals_restores(cpage, cdash):
    page = cpage
    open_tab(page, "Run")
    assert [g.label_text for g in cdash.goals] == ["goal 1", "goal 2"]
    goal = cdash.goals[0]
    drag(goal, [3.0, -2.0, 4.0])  # far outside: the gizmo stops at the workspace box
    (_x0, x1), (y0, _y1), (z0, z1) = goal.limits
    p = goal.position
    assert np.allclose(p, [x1, y0, z1]), f"dragged to {p}, box {goal.limits}"
    assert z0 == 0.0 and x1 < 1.5
    assert goal._controls.translation_limits == goal.limits  # the browser stops the drag there too
    wait_until(lambda: np.allclose(cdash.loop.settings.goals[0], p), what="the clamped goal", page=page)
    assert goal.reachable is False
    assert goal.marker_shape == "diamond"
    assert goal.label_text.startswith("goal 1 · unreachable")
    page.get_by_text(re.compile(r"goal 1: unreachable, \d+ mm out of reach")).first.wait_for()

    page.get_by_role("button", name="Reset goals").click()
    wait_until(lambda: np.allclose(cdash.loop.settings.goals, GOALS), what="goals reset", page=page)
    assert goal.reachable and goal.marker_shape == "sphere" and goal.label_text == "goal 1"
    wait_until(lambda: _field(page, 0).input_value() == "0.700, 0.200, 0.700", what="field reset", page=page)
    page.get_by_text("goal 1: reachable").first.wait_for()
