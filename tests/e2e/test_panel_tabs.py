"""The panel's tabs fit on one row at a 1280 px wide window (seven tabs with icons wrapped onto
two), also in a tab that connects to a dashboard already replaying a run (viser docked the
panel at 320 px there instead of its 384), and what the merged Export tab held is reachable in
Replay."""

from __future__ import annotations

import pytest
from conftest import CHROMIUM, REPO, TIMEOUT_MS, open_tab, wait_until  # tests/e2e/conftest.py

TABS = ["Run", "Gains", "Switches", "Push", "Replay", "Code"]


@pytest.fixture
def narrow_page(browser, dash):
    """Opens the dashboard in a 1280 × 800 tab (a laptop's window, not the suite's 1600 px)."""
    assert CHROMIUM.exists()
    pages = []

    def open_():
        page = browser.new_page(viewport={"width": 1280, "height": 800})
        page.set_default_timeout(TIMEOUT_MS)
        page.goto(dash.url)
        page.get_by_role("button", name="Run task").wait_for()
        pages.append(page)
        return page

    yield open_
    for page in pages:
        if not page.is_closed():
            page.close()


def tab_boxes(page) -> list[list]:
    """[label, top, right, the tab list's right] of each of the panel's tabs [px]."""
    return page.evaluate("""() => [...document.querySelectorAll('[role=tab]')]
        .filter(t => t.textContent.trim() !== 'Live plots')
        .map(t => { const r = t.getBoundingClientRect(), list = t.parentElement.getBoundingClientRect();
                    return [t.textContent.trim(), r.top, r.right, list.right]; })""")


def test_the_panel_tabs_fit_on_one_row_at_1280_px_and_export_is_in_replay(narrow_page, dash):
    # Several tabs, one after another, on a dashboard replaying a run (as `serve --open RUN`
    # starts): viser docked the panel at 320 or 384 px by a race (seen outside this test: 3 of
    # 6 tabs at 320 px; here it did not show), now fixed at 384 (`theme.CONTROL_WIDTH_PX`).
    rec = dash.replay.open_path(REPO / "tests" / "data" / "sessions" / "v3" / "session.json")
    wait_until(lambda: dash.replay.current is rec, what="the replay")
    page = None
    for k in range(3):
        if page is not None:
            page.close()  # (one software-WebGL tab at a time)
        page = narrow_page()
        page.wait_for_timeout(1000)  # (the layout settles)
        boxes = tab_boxes(page)
        assert len({round(b[1]) for b in boxes}) == 1, f"the tabs wrap in tab {k + 1}: {boxes}"
        assert [b[0] for b in boxes] == TABS
        assert boxes[-1][2] <= boxes[-1][3] + 0.5  # the last tab inside the panel, not clipped
    open_tab(page, "Replay")
    export = page.get_by_role("button", name="Export session")
    export.wait_for()
    assert export.is_visible() and page.get_by_role("button", name="Open run").is_visible()
