"""The rotor-inertia switch in a real Chromium (the model issue): on iiwa14 the motors' rotor
inertia is on by default; switching it off mid-run with the motor-loaded gains is unstable,
the dashboard says so at once, and *Restore defaults* loads the links-only gains in one click.

Pinned to `iiwa14` on purpose: the switch is what these tests are about.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import (  # tests/e2e/conftest.py (rootdir-relative import)
    TIMEOUT_MS,
    VIEWPORT,
    free_port,
    open_tab,
    wait_until,
)

from kuka_core.controllers.defaults import IIWA14_ROTOR_GAINS, ROBOT_DEFAULT_GAINS

ROTOR_LABEL = "Motor rotor inertia (reflected, Drake's estimate)"


@pytest.fixture
def iiwa_dash():
    from kuka_lab_app.server import Dashboard

    dashboard = Dashboard(host="127.0.0.1", port=free_port(), robot="iiwa14")
    dashboard.start()
    yield dashboard
    dashboard.stop()


@pytest.fixture
def pg(browser, iiwa_dash):
    page = browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(iiwa_dash.url)
    page.get_by_role("button", name="Run task").wait_for()
    yield page
    assert errors == []
    assert iiwa_dash.loop.alive and list(iiwa_dash.loop.errors) == []
    page.close()


def test_rotor_inertia_is_on_and_shown_in_the_status_line(pg, iiwa_dash):
    open_tab(pg, "Switches")
    box = pg.get_by_label(ROTOR_LABEL)
    assert box.is_checked()
    assert iiwa_dash.loop.status().rotor_inertia
    pg.get_by_text("rotor inertia on").first.wait_for()
    np.testing.assert_array_equal(iiwa_dash.loop.runner.controller.P, IIWA14_ROTOR_GAINS["pd"]["P"])


def test_switching_it_off_mid_run_warns_at_once_and_restore_defaults_fixes_it(pg, iiwa_dash):
    iiwa_dash.loop.post("settings", {"dt": 1e-3})  # fixed period: "auto" would shorten it instead
    open_tab(pg, "Run")
    pg.get_by_role("button", name="Run task").click()
    wait_until(lambda: iiwa_dash.loop.task_running, pg, what="the task")
    open_tab(pg, "Switches")
    pg.get_by_label(ROTOR_LABEL).uncheck()
    wait_until(lambda: not iiwa_dash.loop.status().rotor_inertia, pg, what="the switch")
    pg.get_by_text("Motor rotor inertia off (links only)").first.wait_for()  # the notification, at once
    pg.get_by_text("rotor inertia off").first.wait_for()  # the status line
    assert ("switches", False) in [(e.kind, getattr(e.data, "rotor_inertia", None)) for e in iiwa_dash.loop.recorded]
    open_tab(pg, "Gains")
    pg.get_by_role("button", name="Restore defaults", exact=True).click()
    wait_until(lambda: np.array_equal(iiwa_dash.loop.runner.controller.P, ROBOT_DEFAULT_GAINS["iiwa14"]["pd"]["P"]),
               pg, what="the links-only defaults")
    pg.get_by_text("Loaded pd's default gains for iiwa14, rotor inertia off (links only).").first.wait_for()
