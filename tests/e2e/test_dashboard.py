"""The dashboard driven through a real headless Chromium, checked on the server side.

The tests share one dashboard and one tab and run in file order, which is also the order a
person would go: look at it, run the task, export it, change controller and gains, type
nonsense, close the tab. Each test leaves the panel on `pd` with the loop healthy.

The run-task test saves a full-page screenshot; `KUKA_LAB_SCREENSHOT=docs/screenshot.png`
makes it the README's picture.
"""

from __future__ import annotations

import io
import json
import math
import re
import time
import zipfile

import numpy as np
from conftest import (  # tests/e2e/conftest.py (rootdir-relative import)
    choose,
    close_notifications,
    open_tab,
    scale_thumb,
    text_field,
    wait_until,
)
from PIL import Image  # Pillow comes with viser (through imageio)

from kuka_core import native
from kuka_core.controllers import make_controller

GOAL_1 = np.array([0.7, 0.2, 0.7])


def sim_advances(dash, seconds: float = 0.5) -> bool:
    t0 = dash.loop.status().t
    time.sleep(seconds)
    return dash.loop.status().t > t0


def gain_field(page, form_label: str, field_label: str):
    """A per-joint gain field inside the visible gain form headed `form_label`."""
    form = page.locator("form").filter(has_text=form_label).locator("visible=true").first
    return text_field(form, field_label)


def type_number(field, text: str) -> None:
    field.fill(text)
    field.press("Enter")


def gains_equal(value, expected: float) -> bool:
    return bool(np.allclose(np.asarray(value, dtype=float), expected))


# -- looking at it -----------------------------------------------------------------------------

def test_page_loads_with_the_panel_status_and_plots(page, dash):
    assert page.get_by_role("button", name="Run task").is_visible()
    status = page.locator("[data-testid=kuka-status]")
    status.wait_for()
    assert "pd" in status.inner_text() and "iiwa14" in status.inner_text()
    assert f"{'native' if native.available() else 'python'} engine" in status.inner_text()
    assert page.locator(".u-title", has_text="Joint positions vs desired").is_visible()  # a uPlot chart
    assert len(dash.server.get_clients()) >= 1


def test_canvas_renders_the_arm_with_its_orange_covers(page):
    close_notifications(page)  # the "software WebGL" notice sits on the canvas
    canvas = page.locator("canvas[data-engine^='three.js']")
    png = canvas.screenshot(timeout=120_000)
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    h, w, _ = img.shape
    assert h > 300 and w > 300
    colours = np.unique(img.reshape(-1, 3) // 8, axis=0)  # 5-bit bins, ignores dithering noise
    assert len(colours) > 200, f"only {len(colours)} colours: a blank or flat canvas"
    assert img.std() > 10
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    orange = (r > 190) & (g > 80) & (g < 190) & (b < 90) & (r - g > 60)
    assert orange.sum() > 300, f"{orange.sum()} orange pixels: the KUKA joint covers are not drawn"
    white = (r > 200) & (g > 200) & (b > 200)
    assert white.mean() < 0.98


# -- the task --------------------------------------------------------------------------------

def test_run_task_reaches_goal_1_at_5_s_and_screenshot(page, dash, screenshot_path):
    assert dash.loop.status().controller == "pd"
    open_tab(page, "Run")
    page.get_by_role("button", name="Run task").click()
    wait_until(lambda: dash.loop.task_running and 0 < dash.loop.status().t < 5.0, what="the task to start")
    gen = dash.loop.generation

    # The README picture: arm between home and goal 1, the plots filling up.
    wait_until(lambda: dash.loop.status().t >= 3.0, what="sim t = 3 s")
    close_notifications(page)
    page.screenshot(path=str(screenshot_path), timeout=120_000)
    shot = np.asarray(Image.open(screenshot_path).convert("RGB"))
    assert shot.shape[:2] == (950, 1600) and len(np.unique(shot.reshape(-1, 3) // 8, axis=0)) > 200

    wait_until(lambda: dash.loop.status().t > 5.2, what="sim t > 5.2 s")
    assert dash.loop.generation == gen and dash.loop.status().diverged is None
    w = dash.loop.window(seconds=60.0, max_points=10**7)
    k = int(np.argmin(np.abs(w["t"] - 5.0)))
    assert abs(w["t"][k] - 5.0) <= dash.loop.status().dt
    error_m = float(np.linalg.norm(w["x"][k] - GOAL_1))
    assert error_m < 0.02, f"ee {error_m * 1e3:.1f} mm from goal 1 at t = 5 s"
    assert np.all(np.isfinite(w["q"])) and np.all(np.isfinite(w["tau"]))


def test_export_downloads_a_session_that_loads(page, dash):
    from kuka_core.session import parse_session

    if not dash.loop.task_running:
        open_tab(page, "Run")
        page.get_by_role("button", name="Run task").click()
        wait_until(lambda: dash.loop.task_running and dash.loop.status().t > 1.0, what="a task run")
    # A gain change during the run: the export must carry it as a timed event.
    open_tab(page, "Gains")
    thumb = scale_thumb(page, "P")
    thumb.focus()
    page.keyboard.press("ArrowRight")
    wait_until(lambda: any(e.kind == "gains" for e in dash.loop.recorded), what="the recorded gain change")
    changed = [e for e in dash.loop.recorded if e.kind == "gains"][-1]

    open_tab(page, "Replay")  # (Export is the Replay tab's first folder)
    with page.expect_download(timeout=120_000) as info:
        # The click as events on the button (as `open_tab` does for tabs): Playwright's click
        # waits for the renderer's input ack, which a software-WebGL frame under load delays.
        button = page.get_by_role("button", name="Export session")
        for event in ("pointerdown", "mousedown", "pointerup", "mouseup", "click"):
            button.dispatch_event(event)
    download = info.value
    assert download.suggested_filename.endswith(".zip")
    with zipfile.ZipFile(download.path()) as zf:
        names = set(zf.namelist())
        assert {"session.json", "log.csv", "report.html"} <= names, names
        raw = json.loads(zf.read("session.json"))
        header = zf.read("log.csv").decode().splitlines()[0]
    session = parse_session(raw, "downloaded session.json")
    assert session.scenario.controller == "pd"
    assert any(e.kind == "gains" and e.step == changed.step for e in session.scenario.events)
    assert header.replace(" ", "").startswith("t,q0,q1")
    wait_until(lambda: "exported" in dash.panel.export_status.content, what="the export status")


def test_goal_dragged_far_outside_the_workspace_turns_red_and_the_loop_carries_on(page, dash):
    from types import SimpleNamespace

    goal = dash.goals[0]
    far = np.array([3.0, -2.0, 4.0])
    # What viser calls when a gizmo drag ends (a drag in a software-rendered 3D view is
    # too slow and fragile to script with the mouse).
    goal.position = far
    goal._on_gizmo(SimpleNamespace(phase="end"))
    assert goal.reachable is False
    # Kept inside the workspace box (issue 12 item 8): the far corner, still out of reach.
    inside = np.array([b[1] if v > 0 else b[0] for v, b in zip(far, goal.limits, strict=True)])
    assert np.allclose(goal.position, inside)
    wait_until(lambda: np.allclose(dash.loop.settings.goals[0], inside), what="the goal command", page=page)
    assert dash.loop.alive and dash.loop.status().diverged is None and sim_advances(dash)
    assert np.all(np.isfinite(dash.loop.snapshot()["x_des"]))

    goal.position = GOAL_1
    goal._on_gizmo(SimpleNamespace(phase="end"))
    assert goal.reachable is True
    wait_until(lambda: np.allclose(dash.loop.settings.goals[0], GOAL_1), what="goal 1 back", page=page)


# -- changing things through the page ------------------------------------------------------------

def test_controller_dropdown_switches_the_loop_controller(page, dash):
    open_tab(page, "Run")
    choose(page, "Controller", "rrc")
    wait_until(lambda: dash.loop.status().controller == "rrc", what="the switch to rrc", page=page)
    assert dash.loop.runner.controller.name == "rrc"
    choose(page, "Controller", "pd")
    wait_until(lambda: dash.loop.status().controller == "pd", what="the switch back to pd", page=page)
    assert sim_advances(dash)


def test_gain_slider_scales_the_defaults_and_a_typed_joint_value_applies(page, dash):
    # (Changed with issue 12 item 2: the slider scales the per-joint default vector instead of
    # writing one value over every joint; values are typed per joint and applied on Enter.)
    open_tab(page, "Gains")
    default = np.asarray(make_controller("pd", dash.loop.robot()).gains.P, dtype=float)
    thumb = scale_thumb(page, "P")
    start = float(thumb.get_attribute("aria-valuenow"))  # log10 of the factor (the export test moved it)
    thumb.focus()
    page.keyboard.press("ArrowRight")  # one slider step: ×10^0.05 more, of the default vector
    wait_until(lambda: gains_equal(dash.loop.runner.controller.gains.P, default * 10 ** (start + 0.05)),
               what="P from the slider", page=page)
    # The slider's new values reach the fields on their own messages: type after they arrived
    # (a late update would otherwise overwrite what is typed).
    scaled = float(np.atleast_1d(dash.loop.runner.controller.gains.P)[0])
    wait_until(lambda: np.isclose(float(gain_field(page, "P (joint stiffness)", "joint 1").input_value()), scaled,
                                  rtol=1e-5), what="joint 1's field showing the scaled P", page=page)
    type_number(gain_field(page, "P (joint stiffness)", "joint 1"), "123")
    wait_until(lambda: np.isclose(np.atleast_1d(dash.loop.runner.controller.gains.P)[0], 123.0), what="P typed in",
               page=page)
    assert dash.loop.status().diverged is None and sim_advances(dash)


def test_out_of_range_gains_are_reported_and_the_loop_survives(page, dash):
    open_tab(page, "Gains")
    field = gain_field(page, "P (joint stiffness)", "joint 1")
    before = dash.loop.runner.controller.gains.P

    type_number(field, "-5")  # negative: refused with a sentence in words, nothing changes
    page.get_by_text("P of joint 1 must be ≥ 0, got -5").first.wait_for()
    assert before == dash.loop.runner.controller.gains.P
    assert sim_advances(dash)

    type_number(gain_field(page, "D (joint velocity gain)", "joint 7"), "1e6")  # far unstable even at 1/16 ms: the guard stops it
    wait_until(lambda: dash.loop.status().diverged is not None, what="the guard", page=page)
    page.get_by_text("Stopped:").first.wait_for()
    page.get_by_text("DIVERGED").first.wait_for()  # the status line
    assert dash.loop.alive and dash.loop.status().paused
    snap = dash.loop.snapshot()
    assert all(np.all(np.isfinite(v)) for v in snap.values())

    # A controller switch while diverged must not crash either.
    open_tab(page, "Run")
    choose(page, "Controller", "impedance")
    wait_until(lambda: dash.loop.status().controller == "impedance", what="the switch to impedance", page=page)
    choose(page, "Controller", "pd")
    wait_until(lambda: dash.loop.status().controller == "pd", what="the switch back to pd", page=page)

    open_tab(page, "Gains")
    page.get_by_role("button", name="Restore defaults").locator("visible=true").first.click()
    default = make_controller("pd", dash.loop.robot()).gains
    wait_until(lambda: gains_equal(dash.loop.settings.gains["pd"]["D"], default.D), what="pd's defaults", page=page)
    open_tab(page, "Run")
    page.get_by_role("button", name=re.compile(r"^Reset(?! goals)")).click()  # not "Reset goals"
    wait_until(lambda: dash.loop.status().diverged is None, what="reset", page=page)
    st = dash.loop.status()
    assert not st.paused and math.isfinite(st.t)
    assert sim_advances(dash)


# -- tabs come and go ------------------------------------------------------------------------------

def test_closing_and_reopening_the_tab_keeps_the_loop_running(session_page, open_page, dash):
    page, _ = session_page
    page.close()
    wait_until(lambda: len(dash.server.get_clients()) == 0, what="the client to leave")
    assert dash.loop.alive and sim_advances(dash, 1.0)

    # A tab that leaves in the middle of an export: the server says so and carries on.
    page2, errors = open_page()
    open_tab(page2, "Replay")
    page2.get_by_role("button", name="Export session").click()
    page2.close()
    # (the export job's last line: the tab left, or the file was sent before it closed)
    wait_until(lambda: any(end in dash.panel.export_status.content
                           for end in ("left before the export was ready", "exported", "export failed")),
               timeout=180.0, what="the export to finish")
    status = dash.panel.export_status.content
    assert "left before the export was ready" in status or "exported" in status, status
    assert dash.stats.errors == []

    page3, errors3 = open_page()
    assert page3.locator("[data-testid=kuka-status]").is_visible()
    t0 = dash.loop.status().t
    page3.wait_for_timeout(1000)
    assert dash.loop.status().t > t0 + 0.5
    assert dash.loop.alive and list(dash.loop.errors) == []
    assert errors == [] and errors3 == []
    page3.close()
