"""Browser tests: one headless Debian Chromium for the whole session, and a fresh dashboard
(in this process, so tests read the server side) and a fresh tab for every test.

Fresh per test because the suite runs in random order (pytest-randomly): a test must not
depend on what another left behind (a switched controller, a moved goal, a saved file, a
notification still on screen). Opening the tab costs a few seconds with software WebGL;
that is the price of tests that pass in any order and under any load.

Chromium renders WebGL in software here (SwiftShader), a few frames per second, so
Playwright actions and screenshots take seconds; the timeouts are generous on purpose.
"""

from __future__ import annotations

import contextlib
import os
import re
import socket
import time
from pathlib import Path

import pytest

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
                  "--disable-sync", "--no-first-run", "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]
VIEWPORT = {"width": 1600, "height": 950}
TIMEOUT_MS = 90_000


def pytest_collection_modifyitems(config, items):
    here = Path(__file__).parent
    skip = pytest.mark.skip(reason=f"{CHROMIUM} is missing: install Debian's chromium package "
                                   "(scripts/test.sh does it as root) to run the browser tests")
    for item in items:
        if here in Path(item.fspath).parents:
            item.add_marker(pytest.mark.e2e)
            if not CHROMIUM.exists() and "browser" in getattr(item, "fixturenames", ()):
                item.add_marker(skip)


REPO = Path(__file__).resolve().parents[2]
# A short task for recorded runs the replay tests open (`run --out`): 2 × 0.6 s segments and a 0.4 s hold.
SHORT_TASK = ["--robot", "iiwa14", "--segment-time", "0.6", "--hold-time", "0.4"]


def kuka_lab(*args: str, timeout: float = 120.0):
    """`kuka-lab ARGS…` in a subprocess (this interpreter, the checkout's code), output captured."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "kuka_core.cli", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, check=False)


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.fixture
def dash():
    from kuka_lab_app.server import Dashboard

    dashboard = Dashboard(host="127.0.0.1", port=free_port())
    dashboard.start()
    yield dashboard
    dashboard.stop()


@pytest.fixture(scope="session")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_FLAGS)
        yield chromium
        chromium.close()


class PageErrors(list):
    """Uncaught exceptions in the page (`pageerror`), in arrival order."""


@pytest.fixture
def open_page(browser, dash):
    """Open the dashboard in a new tab and wait until the panel is there; returns (page, errors)."""
    opened = []

    def open_() :
        page = browser.new_page(viewport=VIEWPORT)
        page.set_default_timeout(TIMEOUT_MS)
        errors = PageErrors()
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(dash.url)
        page.get_by_role("button", name="Run task").wait_for()
        opened.append(page)
        return page, errors

    yield open_
    for page in opened:
        if not page.is_closed():
            page.close()


@pytest.fixture
def session_page(open_page):
    """The test's first tab on its dashboard."""
    return open_page()


@pytest.fixture
def page(session_page, dash):
    """The test's tab; after the test: no new page errors, no server-side UI/loop errors."""
    pg, errors = session_page
    n_errors = len(errors)
    yield pg
    pg.wait_for_timeout(50)  # deliver queued page events
    assert errors[n_errors:] == [], f"page errors: {errors[n_errors:]}"
    assert dash.stats.errors == [], "UI thread errors:\n" + "\n".join(dash.stats.errors)
    assert list(dash.loop.errors) == [], "sim thread errors:\n" + "\n".join(dash.loop.errors)
    assert dash.loop.alive


@pytest.fixture(scope="session")
def screenshot_path(tmp_path_factory) -> Path:
    """Where the run-task test saves its full-page picture: $KUKA_LAB_SCREENSHOT if set
    (`KUKA_LAB_SCREENSHOT=docs/screenshot.png ./scripts/test.sh tests/e2e` refreshes the
    README's picture), else a temporary file, so a test run leaves the checkout clean."""
    target = os.environ.get("KUKA_LAB_SCREENSHOT")
    if target:
        path = Path(target).resolve()
        path.parent.mkdir(parents=True, exist_ok=True)
        return path
    return tmp_path_factory.mktemp("screenshot") / "dashboard.png"


def pytest_report_header(config):
    return f"e2e: chromium {'found' if CHROMIUM.exists() else 'MISSING'} at {CHROMIUM}; cpus {os.cpu_count()}"


# -- page helpers the test files share ---------------------------------------------------------

def wait_until(predicate, page=None, timeout: float = 60.0, what: str = "condition") -> float:
    """Poll server-side state until `predicate()` (letting Playwright deliver page events
    meanwhile when a `page` is given); returns the wall seconds it took."""
    start = time.perf_counter()
    while not predicate():
        if time.perf_counter() - start > timeout:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        if page is not None:
            page.wait_for_timeout(50)
        else:
            time.sleep(0.02)
    return time.perf_counter() - start


def open_tab(page, name: str) -> None:
    """Select the panel's tab `name` and wait until it is the selected one.

    The tabs are viser's dock tabs, which switch on pointer/mouse down. Playwright's
    `click()` on them waits for the renderer to acknowledge the input, which under load (a
    software-WebGL frame can take seconds) timed out on a fresh page; the same events are
    dispatched on the element instead, and the test waits on the result, not on the click."""
    tab = page.get_by_role("tab", name=name)
    for event in ("pointerdown", "mousedown", "pointerup", "mouseup", "click"):
        tab.dispatch_event(event)
    page.wait_for_function(
        "(n) => [...document.querySelectorAll('[role=tab]')]"
        ".some(e => (e.title === n || e.textContent.trim() === n) && e.getAttribute('aria-selected') === 'true')",
        arg=name)


def choose(page, label: str, option: str) -> None:
    """Pick `option` in a viser dropdown (a Mantine Select: an input with role combobox,
    labelled by the row's <label for=…>, and a listbox of role option)."""
    page.get_by_role("combobox", name=label).click()
    page.get_by_role("option", name=option, exact=True).click()


def text_field(scope, label: str):
    """The text input in the row labelled `label` (viser's text inputs carry no id for the
    label's `for`, so the row is found from its <label>)."""
    row = scope.locator("label").filter(has_text=re.compile(rf"^{re.escape(label)}$")).locator("visible=true").first
    return row.locator("xpath=ancestor::div[contains(@class,'mantine-Flex-root')][1]").locator("input")


def scale_thumb(page, group: str):
    """The thumb of the visible "<group> × default" slider (scales the default vector)."""
    label = page.locator("label").filter(has_text=re.compile(rf"^{re.escape(group)} × default")).locator("visible=true").first
    return page.locator(f'[id="{label.get_attribute("for")}"]').get_by_role("slider")


def form_field(page, form_label: str, field_label: str):
    """The text input `field_label` inside the visible form headed `form_label`."""
    form = page.locator("form").filter(has_text=form_label).locator("visible=true").first
    return text_field(form, field_label)


def gains_of(dash, key: str):
    """The running controller's gain `key`, one value per joint (a scalar gain broadcast)."""
    import numpy as np

    r = dash.loop.runner
    return np.broadcast_to(np.asarray(getattr(r.controller.gains, key), dtype=float), (r.robot.nq,))


def notification(page, pattern: str):
    return page.locator(".mantine-Notification-root").filter(has_text=re.compile(pattern)).first


def close_notifications(page) -> None:
    buttons = page.locator(".mantine-Notification-closeButton")
    for _ in range(buttons.count()):
        with contextlib.suppress(Exception):  # it closed itself meanwhile
            buttons.first.click(timeout=5_000)
