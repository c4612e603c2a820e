"""The panel's tabs fit on one row at a 1280 px wide window (seven tabs with icons wrapped onto
two), and what the merged Export tab held is reachable in Replay."""

from __future__ import annotations

import pytest
from conftest import CHROMIUM, TIMEOUT_MS, open_tab  # tests/e2e/conftest.py

TABS = ["Run", "Gains", "Switches", "Push", "Replay", "Code"]


@pytest.fixture
def narrow_page(browser, dash):
    """The dashboard in a 1280 × 800 tab (a laptop's window), not the suite's 1600 px."""
    assert CHROMIUM.exists()
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(TIMEOUT_MS)
    page.goto(dash.url)
    page.get_by_role("button", name="Run task").wait_for()
    yield page
    page.close()


def test_the_panel_tabs_fit_on_one_row_at_1280_px_and_export_is_in_replay(narrow_page):
    page = narrow_page
    boxes = page.evaluate("""() => [...document.querySelectorAll('[role=tab]')]
        .filter(t => t.textContent.trim() !== 'Live plots')
        .map(t => { const r = t.getBoundingClientRect(), list = t.parentElement.getBoundingClientRect();
                    return [t.textContent.trim(), r.top, r.right, list.right]; })""")
    assert len({round(b[1]) for b in boxes}) == 1, f"the tabs wrap: {boxes}"
    assert [b[0] for b in boxes] == TABS
    assert boxes[-1][2] <= boxes[-1][3] + 0.5  # the last tab inside the panel, not clipped
    open_tab(page, "Replay")
    export = page.get_by_role("button", name="Export session")
    export.wait_for()
    assert export.is_visible() and page.get_by_role("button", name="Open run").is_visible()
