"""Your own controller in the dashboard, as a student uses it: a file named on the command
line in the controller dropdown, saved again (hot reload), broken (a notification with the
file:line, the run paused, the loop alive), fixed (the run goes on), and its source in the
*Code* view. A fresh dashboard (iiwa14-course) with its own controller file for every test."""

from __future__ import annotations

import re
import textwrap

import pytest
from conftest import (  # tests/e2e/conftest.py (rootdir-relative import)
    TIMEOUT_MS,
    VIEWPORT,
    free_port,
    notification,
    open_tab,
    wait_until,
)

PD = textwrap.dedent("""\
    GAINS = {"P": 100.0, "D": 2.0}

    def controller(t, q, dq, ref, gains):
        return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)
    """)
PD_HALF = PD.replace('gains["P"] *', '0.5 * gains["P"] *')
RAISES = PD.replace("    return", "    raise ZeroDivisionError('student bug')\n    return")


@pytest.fixture
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("controllers")
    path = folder / "student_pd.py"
    path.write_text(PD)
    return path


@pytest.fixture
def user_dash(files):
    from kuka_lab_app.server import Dashboard

    dashboard = Dashboard(host="127.0.0.1", port=free_port(), robot="iiwa14-course", controller_files=[str(files)])
    dashboard.start()
    yield dashboard
    dashboard.stop()


@pytest.fixture
def tab(browser, user_dash):
    page = browser.new_page(viewport=VIEWPORT)
    page.set_default_timeout(TIMEOUT_MS)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(user_dash.url)
    page.get_by_role("button", name="Run task").wait_for()
    yield page, errors
    page.close()


@pytest.fixture
def pg(tab, user_dash):
    page, errors = tab
    n = len(errors)
    yield page
    assert errors[n:] == []
    assert user_dash.stats.errors == [] and list(user_dash.loop.errors) == []
    assert user_dash.loop.alive


def save(path, source: str) -> None:
    """Save as an editor does: a new file renamed over the old one."""
    tmp = path.with_suffix(".py.tmp")
    tmp.write_text(source)
    tmp.replace(path)


def test_the_file_is_in_the_controller_dropdown_and_runs(pg, user_dash):
    combo = pg.get_by_role("combobox", name="Controller")
    assert combo.input_value() == "student_pd.py"  # the first file is the initial choice
    combo.click()
    options = [o.inner_text() for o in pg.get_by_role("option").all()]
    assert options[-1] == "student_pd.py" and "pd" in options
    pg.keyboard.press("Escape")
    open_tab(pg, "Gains")
    form = pg.locator("form").filter(has_text="P").locator("visible=true").first
    form.wait_for()
    open_tab(pg, "Run")
    pg.get_by_role("button", name="Run task").click()
    wait_until(lambda: user_dash.loop.task_running and user_dash.loop.status().t > 0.3, pg, what="the task to run")
    assert user_dash.loop.runner.controller.name == "student_pd.py"


def test_saving_the_file_switches_the_running_controller_and_records_the_new_source(pg, user_dash, files):
    # (How soon is a figure for bench/, not an assertion: under load the watcher's wake-up
    # alone has taken seconds.)
    loop = user_dash.loop
    loop.post("run_task")  # a reload is recorded in the session of a task run (a hold records nothing)
    wait_until(lambda: loop.task_running, pg, what="the task run")
    save(files, PD_HALF)
    wait_until(lambda: loop.runner.controller.code.source == PD_HALF, pg, what="the reload")
    notification(pg, r"reloaded student_pd\.py").wait_for()
    event = loop.recorded[-1]
    assert event.kind == "controller" and event.data.code is not None and event.data.code.source == PD_HALF


def test_the_code_view_shows_the_running_source(pg, user_dash, files):
    save(files, PD_HALF)
    wait_until(lambda: user_dash.loop.runner.controller.code.source == PD_HALF, pg, what="the reload")
    open_tab(pg, "Code")
    view = pg.locator("pre").filter(has_text="def controller").locator("visible=true").first
    view.wait_for()
    assert "0.5 * gains[\"P\"]" in view.inner_text()
    assert pg.get_by_text(re.compile(r"student_pd\.py · .*sha256")).first.is_visible()


def test_an_error_shows_file_and_line_pauses_and_a_fixed_file_resumes(pg, user_dash, files):
    loop = user_dash.loop
    save(files, RAISES)
    notification(pg, r"student_pd\.py:4 ZeroDivisionError in controller\(t = \d+\.\d{4} s\): student bug").wait_for()
    wait_until(lambda: loop.paused and loop.runner.stopped_by == "user_code", pg, what="the pause")
    stopped_at = loop.runner.ticks
    pg.wait_for_timeout(500)
    assert loop.alive and loop.runner.ticks == stopped_at  # paused at that tick, the thread alive

    save(files, PD)
    wait_until(lambda: not loop.paused and loop.runner.ticks > stopped_at + 100, pg, what="the run to go on")
    assert loop.runner.diverged is None


def test_a_syntax_error_on_save_keeps_the_old_code_running_and_says_so(pg, user_dash, files):
    loop = user_dash.loop
    running = loop.runner.controller.code
    save(files, PD + "\nif True\n")
    notification(pg, r"student_pd\.py:6 syntax error: .*previous version of student_pd\.py keeps running").wait_for()
    ticks = loop.runner.ticks
    wait_until(lambda: loop.runner.ticks > ticks + 100, pg, what="the old code to keep running")
    assert loop.runner.controller.code == running
    save(files, PD)


def test_an_endless_loop_is_interrupted_and_the_dashboard_stays_responsive(pg, user_dash, files):
    loop = user_dash.loop
    save(files, PD.replace("    return", "    while True:\n        pass\n    return"))
    notification(pg, r"student_pd\.py:[45] CallTimeout in controller.*did not return within 1 s").wait_for()
    assert loop.paused and loop.alive
    # Responsive: a click is applied (the speed dropdown's command reaches the sim thread).
    open_tab(pg, "Run")
    pg.get_by_role("combobox", name="Speed").click()
    pg.get_by_role("option", name="2×", exact=True).click()
    wait_until(lambda: loop.speed == 2.0, pg, what="the speed change")
    save(files, PD)
    wait_until(lambda: not loop.paused, pg, what="the fixed file to resume the run")
