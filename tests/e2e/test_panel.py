"""The control panel as a student uses it (issue 12 items 2, 3, 4, 9, 10), in real Chromium.

Pinned to `iiwa14-course` (the course's gains: pd P = 100, D = 2 on every joint) so that the
iiwa14 model's changing defaults do not change what these tests reproduce. Each test gets a
fresh dashboard and tab (conftest.py says why).
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from conftest import (  # tests/e2e/conftest.py (rootdir-relative import)
    choose,
    close_notifications,
    form_field,
    free_port,
    gains_of,
    notification,
    open_tab,
    scale_thumb,
    text_field,
    wait_until,
)


def is_orange(css_rgb: str) -> bool:
    """A filled button in KUKA/brand orange (viser's shades of it included)."""
    r, g, b = (int(v) for v in re.findall(r"\d+", css_rgb)[:3])
    return r > 200 and 80 < g < 170 and b < 100


@pytest.fixture
def dash():
    """The test's dashboard (conftest's `page` opens it): on iiwa14-course."""
    from kuka_lab_app.server import Dashboard

    dashboard = Dashboard(host="127.0.0.1", port=free_port(), robot="iiwa14-course")
    dashboard.start()
    yield dashboard
    dashboard.stop()


@pytest.fixture
def course_dash(dash):
    return dash


@pytest.fixture
def pg(page):
    """conftest's checked tab (no page errors, no server-side errors after the test)."""
    return page


def restore_pd_defaults(page, dash) -> None:
    open_tab(page, "Gains")
    page.get_by_role("button", name="Restore defaults").locator("visible=true").first.click()
    wait_until(lambda: np.allclose(gains_of(dash, "P"), 100.0) and np.allclose(gains_of(dash, "D"), 2.0), page,
               what="pd's default gains")


# -- item 2: gains shown per joint; a slider scales the defaults; Restore defaults; Reset ------

def test_gains_are_shown_per_joint_and_the_slider_scales_the_default_vector(pg, course_dash):
    assert course_dash.loop.status().controller == "pd"
    open_tab(pg, "Gains")
    for j in range(1, 8):
        assert form_field(pg, "D (joint velocity gain)", f"joint {j}").input_value() == "2"
    # One joint typed in, then the D slider one step up: D = 2·10^0.05 on every joint, the
    # slider scales the default vector (it does not write one value over a per-joint vector).
    field = form_field(pg, "D (joint velocity gain)", "joint 7")
    field.fill("1")
    field.press("Enter")
    wait_until(lambda: math.isclose(gains_of(course_dash, "D")[6], 1.0), pg, what="D of joint 7 = 1")
    assert np.allclose(gains_of(course_dash, "D")[:6], 2.0)
    slider = scale_thumb(pg, "D")
    slider.focus()
    pg.keyboard.press("ArrowRight")
    wait_until(lambda: np.allclose(gains_of(course_dash, "D"), 2.0 * 10 ** 0.05), pg, what="D scaled ×1.12")
    # The field's new text reaches the page on its own message, after the gains changed.
    wait_until(lambda: form_field(pg, "D (joint velocity gain)", "joint 7").input_value() == f"{2.0 * 10 ** 0.05:.6g}",
               pg, timeout=10.0, what="joint 7's field showing the scaled value")
    assert pg.locator("label", has_text="D × default: ×1.12").count() == 1

    pg.get_by_role("button", name="Restore defaults").locator("visible=true").first.click()
    wait_until(lambda: np.allclose(gains_of(course_dash, "D"), 2.0), pg, what="D back to its default")
    wait_until(lambda: form_field(pg, "D (joint velocity gain)", "joint 7").input_value() == "2", pg, timeout=10.0,
               what="joint 7's field back at 2")


def test_reset_says_the_kept_gains_are_unstable_and_restores_the_defaults_in_one_click(pg, course_dash):
    open_tab(pg, "Run")
    choose(pg, "Control period", "1 ms (1 kHz)")
    open_tab(pg, "Gains")
    field = form_field(pg, "D (joint velocity gain)", "joint 7")
    field.fill("500")  # dt·D7/M77 far beyond 2 at 1 ms: the guard stops the run
    field.press("Enter")
    wait_until(lambda: course_dash.loop.status().diverged is not None, pg, what="the guard")
    close_notifications(pg)
    open_tab(pg, "Run")
    pg.get_by_role("button", name="Reset (home, hold)").click()
    notification(pg, r"unstable at dt = 1 ms: stability margin \d+\.\d\d ≥ 2").wait_for()
    restore = pg.get_by_role("button", name="Restore default gains and reset")
    restore.wait_for()
    restore.click()
    wait_until(lambda: np.allclose(gains_of(course_dash, "D"), 2.0) and course_dash.loop.status().diverged is None
               and course_dash.loop.status().margin < 2.0, pg, what="defaults and a stable reset")
    notification(pg, r"stable at dt = 1 ms \(stability margin 0\.\d\d < 2\)").wait_for()
    assert not restore.is_visible()
    choose(pg, "Control period", "auto (stable)")
    close_notifications(pg)


# -- item 3: typed numbers apply on Enter/blur, parsed as typed, errors in words --------------

def test_typed_numbers_apply_on_enter_or_blur_only_and_errors_are_in_words(pg, course_dash):
    open_tab(pg, "Gains")
    field = form_field(pg, "P (joint stiffness)", "joint 1")
    field.fill("")
    field.press_sequentially("1e3", delay=120)  # partial values "1", "1e" must not apply
    pg.wait_for_timeout(600)
    assert np.allclose(gains_of(course_dash, "P"), 100.0), "a keystroke applied a gain"
    field.press("Enter")
    wait_until(lambda: math.isclose(gains_of(course_dash, "P")[0], 1000.0), pg, what="P of joint 1 = 1e3")
    wait_until(lambda: field.input_value() == "1000", pg, what="the field rewritten as 1000")

    other = form_field(pg, "P (joint stiffness)", "joint 2")
    other.fill("-0.5")
    other.press("Enter")
    notification(pg, r"^Error.*P of joint 2 must be ≥ 0, got -0\.5").wait_for()
    assert pg.get_by_text(re.compile(r"Expected `float`|invalid PDGains")).count() == 0
    assert math.isclose(gains_of(course_dash, "P")[1], 100.0)
    assert other.input_value() == "-0.5"  # the typed text stays to be corrected

    other.fill("nonsense")
    other.press("Enter")
    notification(pg, r"P of joint 2: 'nonsense' is not a number").wait_for()

    other.fill("250")
    other.press("Tab")  # blur applies too
    wait_until(lambda: math.isclose(gains_of(course_dash, "P")[1], 250.0), pg, what="P of joint 2 on blur")

    open_tab(pg, "Run")
    seg = text_field(pg, "Segment time [s]")
    seg.fill("")
    seg.press_sequentially("0.5", delay=120)  # "0." on the way to 0.5: no error, nothing applied
    pg.wait_for_timeout(500)
    assert course_dash.loop.settings.segment_time == 5.0
    assert notification(pg, "segment time").count() == 0
    seg.press("Enter")
    wait_until(lambda: course_dash.loop.settings.segment_time == 0.5, pg, what="segment time 0.5 s")
    seg.fill("0.05")
    seg.press("Enter")
    notification(pg, r"segment time must be between 0\.2 and 60 s, got 0\.05").wait_for()
    assert course_dash.loop.settings.segment_time == 0.5
    seg.fill("5")
    seg.press("Enter")
    wait_until(lambda: course_dash.loop.settings.segment_time == 5.0, pg, what="segment time back to 5 s")
    close_notifications(pg)
    restore_pd_defaults(pg, course_dash)


# -- item 4: keys on a focused panel control never move the camera ----------------------------

def camera_position(dash) -> np.ndarray:
    (client,) = [c for c in dash.server.get_clients().values()][:1]
    return np.array(client.camera.position, dtype=float)


def test_arrow_keys_on_a_focused_panel_control_leave_the_camera_alone(pg, course_dash):
    assert len(course_dash.server.get_clients()) == 1
    open_tab(pg, "Run")
    before = camera_position(course_dash)
    button = pg.get_by_role("button", name="Step 10 ticks")
    tabs = pg.get_by_role("tab", name="Run")
    for target in (button, tabs):
        target.focus()
        for key in ("ArrowLeft", "ArrowUp", "KeyW"):
            pg.keyboard.down(key)
            pg.wait_for_timeout(700)
            pg.keyboard.up(key)
    open_tab(pg, "Gains")
    slider = scale_thumb(pg, "P")
    slider.focus()
    pg.keyboard.down("ArrowLeft")
    pg.wait_for_timeout(700)
    pg.keyboard.up("ArrowLeft")
    pg.wait_for_timeout(500)
    assert np.allclose(camera_position(course_dash), before, atol=1e-6), "a panel key moved the camera"
    restore_pd_defaults(pg, course_dash)
    # The same key with the 3D view focused still turns the camera (the test can see motion).
    pg.locator("canvas[data-engine^='three.js']").click(position={"x": 200, "y": 700})
    pg.keyboard.down("ArrowLeft")
    pg.wait_for_timeout(700)
    pg.keyboard.up("ArrowLeft")
    wait_until(lambda: np.linalg.norm(camera_position(course_dash) - before) > 1e-3, pg, what="the camera to turn")


# -- item 9: layout -----------------------------------------------------------------------------

def test_status_keeps_its_height_one_primary_button_distinct_damping_names_and_readable_labels(pg, course_dash):
    open_tab(pg, "Run")
    tab_y = pg.get_by_role("tab", name="Run").bounding_box()["y"]
    pg.get_by_role("button", name="Run task").click()
    wait_until(lambda: course_dash.loop.task_running and 0.5 < course_dash.loop.status().t < 9.0, pg,
               what="the task to run")
    pg.wait_for_timeout(1000)  # a few status refreshes with the long "running task …" state
    assert "running task" in pg.locator("[data-testid=kuka-status]").inner_text()
    assert pg.get_by_role("tab", name="Run").bounding_box()["y"] == pytest.approx(tab_y, abs=0.5)

    colours = pg.evaluate("""() => Array.from(document.querySelectorAll('button.mantine-Button-root'))
        .filter(b => b.offsetParent !== null).map(b => [b.innerText.trim(), getComputedStyle(b).backgroundColor])""")
    primary = [label for label, bg in colours if is_orange(bg)]
    assert primary == ["Run task (home → goal 1 → goal 2)"], colours

    # Label text contrast on white ≥ 4.5:1 (WCAG AA).
    rgb = pg.evaluate("() => getComputedStyle(document.querySelector(\"label[for]\")).color")
    r, g, b = (int(v) / 255 for v in re.findall(r"\d+", rgb)[:3])
    lum = sum(w * (c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4) for w, c in
              zip((0.2126, 0.7152, 0.0722), (r, g, b), strict=True))
    assert (1.05) / (lum + 0.05) >= 4.5, f"label colour {rgb}"

    open_tab(pg, "Switches")
    assert pg.get_by_text("Joint friction (model's viscous damping, 0.5 N·m·s/rad)").is_visible()
    gravity = pg.get_by_role("checkbox", name="Simulator gravity compensation")
    assert gravity.is_checked()
    open_tab(pg, "Run")
    choose(pg, "Controller", "impedance")
    notification(pg, r"gravity compensation is now off for impedance").wait_for()
    open_tab(pg, "Gains")
    assert pg.get_by_text("Controller joint damping −Dθ̇ [N·m·s/rad]").is_visible()
    open_tab(pg, "Switches")
    assert not gravity.is_checked()
    assert pg.get_by_text(re.compile(r"Set off for impedance, the course's setting")).is_visible()
    open_tab(pg, "Run")
    choose(pg, "Controller", "pd")
    wait_until(lambda: course_dash.loop.status().controller == "pd", pg, what="pd again")
    open_tab(pg, "Switches")
    assert gravity.is_checked()
    close_notifications(pg)


# -- item 10: a shared session is announced -----------------------------------------------------

def test_another_viewers_change_is_named_and_the_viewers_are_counted(pg, open_page, course_dash):
    other, errors = open_page()
    try:
        status = pg.locator("[data-testid=kuka-status]")
        wait_until(lambda: "viewers 2" in status.inner_text(), pg, what="two viewers in the status line")
        choose(other, "Controller", "rrc")
        notification(pg, r"Another viewer switched the controller to rrc").wait_for()
        assert notification(other, r"Another viewer").count() == 0  # the actor is not told about itself
        choose(other, "Controller", "pd")
        notification(pg, r"Another viewer switched the controller to pd").wait_for()
        assert errors == []
    finally:
        other.close()
    wait_until(lambda: "viewers 1" in status.inner_text(), pg, what="one viewer again")
    close_notifications(pg)
