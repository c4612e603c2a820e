"""The dashboard's gain bugs of issue 17 (item 5), each as a student met it, in real Chromium.

A fresh dashboard on iiwa14 and a fresh tab for each test (conftest.py says why).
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
    gains_of,
    notification,
    open_tab,
    text_field,
    wait_until,
)

from kuka_core.controllers import make_controller
from kuka_core.robot import load_robot


@pytest.fixture
def gdash(dash):
    """conftest's fresh dashboard, on iiwa14 (the default arm)."""
    assert dash.loop.runner.robot.name == "iiwa14"
    return dash


@pytest.fixture
def pg(page):
    """conftest's checked tab (no page errors, no server-side errors after the test)."""
    return page


def defaults(robot: str, key: str, rotor_inertia: bool = True) -> np.ndarray:
    arm = load_robot(robot, with_visuals=False, rotor_inertia=rotor_inertia)
    return np.asarray(getattr(make_controller("pd", arm, {}).gains, key), dtype=float)




def restore(page, dash) -> None:
    open_tab(page, "Gains")
    page.get_by_role("button", name="Restore defaults").locator("visible=true").first.click()
    wait_until(lambda: np.allclose(gains_of(dash, "P"), defaults(dash.loop.settings.robot, "P")), page,
               what="pd's default gains")
    close_notifications(page)


def test_the_factor_box_beside_p_x_default_shows_and_takes_the_factor_bounded_like_the_slider(pg, gdash):
    open_tab(pg, "Gains")
    P0, D0 = defaults("iiwa14", "P"), defaults("iiwa14", "D")
    p_factor = text_field(pg, "P factor (×0.1 … ×10)")
    assert p_factor.input_value() == "1"
    # viser's own box beside the slider showed the slider's log10 value (typing 3 meant ×1000): hidden.
    slider_box = pg.locator(".mantine-Slider-root + .mantine-NumberInput-root").locator("visible=true")
    assert slider_box.count() == 0
    p_factor.fill("3")
    p_factor.press("Enter")
    wait_until(lambda: np.allclose(gains_of(gdash, "P"), 3.0 * P0), pg, what="P = 3 × its defaults (not ×1e3)")
    wait_until(lambda: pg.locator("label", has_text="P × default: ×3").count() == 1, pg, timeout=10.0,
               what="the slider's label at ×3")
    wait_until(lambda: form_field(pg, "P (joint stiffness)", "joint 1").input_value() == f"{3 * P0[0]:.6g}", pg,
               timeout=10.0, what="joint 1's field showing 3 × its default")
    d_factor = text_field(pg, "D factor (×0.1 … ×10)")
    d_factor.fill("0,5")  # a decimal comma: 0.5, not 5 (and not ×1e5)
    d_factor.press("Enter")
    wait_until(lambda: np.allclose(gains_of(gdash, "D"), 0.5 * D0), pg, what="D = 0.5 × its defaults")
    # (the server's rewrite of the D factor box, "0,5" → "0.5", has reached the page: nothing is
    # still on its way to overwrite what is typed next)
    wait_until(lambda: d_factor.input_value() == "0.5", pg, timeout=10.0, what="the D factor box showing 0.5")
    p_factor.fill("30")
    wait_until(lambda: p_factor.input_value() == "30", pg, timeout=10.0, what="30 typed in the P factor box")
    p_factor.press("Enter")
    notification(pg, r"P factor must be between 0\.1 and 10, got 30").wait_for()
    pg.wait_for_timeout(300)
    assert np.allclose(gains_of(gdash, "P"), 3.0 * P0) and gdash.loop.status().diverged is None
    restore(pg, gdash)
    assert text_field(pg, "P factor (×0.1 … ×10)").input_value() == "1"


def test_a_robot_switch_loads_that_arms_defaults_for_every_gain_and_says_so(pg, gdash):
    open_tab(pg, "Gains")
    field = form_field(pg, "P (joint stiffness)", "joint 7")
    field.fill("400")
    field.press("Enter")
    wait_until(lambda: math.isclose(gains_of(gdash, "P")[6], 400.0), pg, what="P of joint 7 = 400")
    open_tab(pg, "Run")
    choose(pg, "Robot", "panda")
    wait_until(lambda: gdash.loop.runner.robot.name == "panda" and gdash.scene.robot.name == "panda", pg,
               what="the panda")
    np.testing.assert_allclose(gains_of(gdash, "P"), defaults("panda", "P", rotor_inertia=False))
    np.testing.assert_allclose(gains_of(gdash, "D"), defaults("panda", "D", rotor_inertia=False))
    assert gdash.loop.settings.gains.get("pd", {}) == {}
    notification(pg, r"Loaded panda's default gains for every controller \(the gains set for pd were iiwa14's\)").wait_for()
    open_tab(pg, "Gains")
    wait_until(lambda: pg.locator("label", has_text="P × default: ×1").locator("visible=true").count() == 1, pg,
               timeout=20.0, what="the P label at ×1")
    wait_until(lambda: form_field(pg, "P (joint stiffness)", "joint 7").input_value()
               == f"{defaults('panda', 'P', rotor_inertia=False)[6]:.6g}", pg, timeout=20.0,
               what="joint 7's field showing the panda's default")
    open_tab(pg, "Run")
    choose(pg, "Robot", "iiwa14")
    wait_until(lambda: gdash.loop.runner.robot.name == "iiwa14" and gdash.scene.robot.name == "iiwa14", pg,
               what="back on iiwa14")
    close_notifications(pg)


def test_reset_and_stop_messages_say_what_was_done_and_what_caused_the_stop(pg, gdash):
    open_tab(pg, "Gains")
    field = form_field(pg, "P (joint stiffness)", "joint 7")
    field.fill("1e12")  # far past what even the shortest automatic period holds
    field.press("Enter")
    wait_until(lambda: gdash.loop.status().diverged is not None, pg, what="the guard")
    stop = notification(pg, r"^Error.*Stopped:")
    stop.wait_for()
    text = stop.inner_text()
    assert "stiffness gains (P" in text and "on auto" in text, text
    assert "lower the damping gains" not in text and "set it to auto" not in text, text
    close_notifications(pg)
    open_tab(pg, "Run")
    pg.get_by_role("button", name="Reset (home, hold)").click()
    note = notification(pg, r"Reset runs with your pd gains \(P set by you, not the defaults\), which are unstable")
    note.wait_for()
    restore_button = pg.get_by_role("button", name="Restore default gains and reset")
    restore_button.click()
    notification(pg, r"Reset runs with pd's default gains for iiwa14: stable at dt = [\d.]+ ms").wait_for()
    assert "kept" not in pg.locator(".mantine-Notification-root").last.inner_text()
    wait_until(lambda: not restore_button.is_visible(), pg, timeout=10.0, what="the restore button hidden")
    close_notifications(pg)  # (the notification says it too; the note under Reset stays)
    wait_until(lambda: pg.get_by_text(re.compile(r"^Reset runs with pd's default gains")).locator("visible=true")
               .count() == 1, pg, timeout=10.0, what="the note under Reset")
    choose(pg, "Controller", "impedance")  # the note was about pd's run: it goes
    wait_until(lambda: pg.get_by_text(re.compile(r"^Reset runs with")).locator("visible=true").count() == 0, pg,
               timeout=10.0, what="the Reset note gone after a controller switch")
    choose(pg, "Controller", "pd")
    wait_until(lambda: gdash.loop.runner.controller.name == "pd", pg, what="pd again")
    close_notifications(pg)


def test_the_spring_k_field_reads_a_decimal_comma_as_the_gain_fields_do(pg, gdash):
    open_tab(pg, "Push")
    k = text_field(pg, "k [N/m]")
    assert k.input_value() == "300"
    k.fill("1,5")
    k.press("Enter")
    wait_until(lambda: math.isclose(float(gdash.panel.push_stiffness.value), 1.5), pg, what="k = 1.5 N/m (not 15)")
    k.fill("2500")
    k.press("Enter")
    notification(pg, r"spring k must be between 0 and 2000 N/m, got 2500").wait_for()
    assert math.isclose(float(gdash.panel.push_stiffness.value), 1.5)
    k.fill("300")
    k.press("Enter")
    wait_until(lambda: math.isclose(float(gdash.panel.push_stiffness.value), 300.0), pg, what="k back to 300")
    close_notifications(pg)


def test_the_controller_model_is_locked_while_a_task_runs_and_applies_at_once_when_idle(pg, gdash):
    open_tab(pg, "Run")
    pg.get_by_role("button", name="Run task").click()
    wait_until(lambda: gdash.loop.task_running, pg, what="the task")
    open_tab(pg, "Switches")
    model = pg.get_by_role("combobox", name="Controller's model")
    wait_until(lambda: model.is_disabled(), pg, timeout=10.0, what="the model dropdown locked during the task")
    pg.get_by_text("The controller's model is part of the running task").wait_for()
    open_tab(pg, "Run")
    pg.get_by_role("button", name="Reset (home, hold)").click()
    wait_until(lambda: not gdash.loop.task_running, pg, what="the idle run")
    open_tab(pg, "Switches")
    wait_until(lambda: not model.is_disabled(), pg, timeout=10.0, what="the model dropdown free again")
    choose(pg, "Controller's model", "links only (no rotor inertia)")
    wait_until(lambda: gdash.loop.status().controller_model == "links_only"
               and "controller model: links only" in gdash.loop.status().model, pg,
               what="the idle run on the links-only model at once")
    choose(pg, "Controller's model", "same as the plant")
    wait_until(lambda: gdash.loop.status().controller_model == "plant", pg, what="back on the plant model")
    close_notifications(pg)
