"""replay.html in a real headless Chromium, opened from disk with every request outside
file:// blocked: it loads without a page error and without asking the network for
anything, draws the arm, and the picture changes as it is scrubbed and as it plays."""

from __future__ import annotations

import io

import numpy as np
import pytest
from conftest import TIMEOUT_MS
from PIL import Image  # Pillow comes with viser (through imageio)

from kuka_core import Scenario, run_scenario
from kuka_core.replay_html import replay_html


@pytest.fixture(scope="module")
def replay_file(tmp_path_factory):
    # The course's task, shortened: home → goal 1 at 2 s → goal 2 at 4 s, hold 1 s.
    result = run_scenario(Scenario(controller="pd", robot="iiwa14", segment_time=2.0, hold_time=1.0))
    path = tmp_path_factory.mktemp("replay") / "replay.html"
    path.write_text(replay_html(result.scenario, result.log, title="kuka-lab replay — pd"), encoding="utf-8")
    return path


@pytest.fixture
def offline_page(browser, replay_file):
    """The replay in a fresh tab; every non-file request is aborted and recorded."""
    context = browser.new_context(viewport={"width": 900, "height": 640})
    page = context.new_page()
    page.set_default_timeout(TIMEOUT_MS)
    blocked: list[str] = []
    errors: list[str] = []
    sockets: list[str] = []

    def route(r):
        if r.request.url.startswith("file://"):
            r.continue_()
        else:
            blocked.append(r.request.url)
            r.abort()

    page.route("**/*", route)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("websocket", lambda ws: sockets.append(ws.url))
    page.goto(replay_file.as_uri())
    yield page, blocked, errors, sockets
    context.close()


def canvas_image(page) -> np.ndarray:
    png = page.locator("canvas").first.screenshot(timeout=120_000)
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)


def seek(page, seconds: float) -> None:
    """Type a time into the playback bar's time field (viser pauses there)."""
    field = page.locator("input.mantine-NumberInput-input")
    field.fill(f"{seconds:g}")
    field.press("Enter")
    page.wait_for_timeout(1500)  # a few software-rendered frames


def orange_pixels(img: np.ndarray) -> int:
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    return int(((r > 190) & (g > 80) & (g < 190) & (b < 90) & (r - g > 60)).sum())


def test_replay_html_plays_offline_draws_the_arm_and_moves(offline_page):
    page, blocked, errors, sockets = offline_page
    field = page.locator("input.mantine-NumberInput-input")
    field.wait_for()  # the recording is decoded: viser shows its playback bar
    close = page.locator(".mantine-Notification-closeButton")
    if close.count():  # the "software WebGL" notice sits on the canvas
        close.first.click()

    seek(page, 0.1)
    home = canvas_image(page)
    assert len(np.unique(home.reshape(-1, 3) // 8, axis=0)) > 100, "a blank or flat canvas"
    assert orange_pixels(home) > 300, "the arm's orange joint covers are not drawn"

    seek(page, 3.0)  # between goal 1 and goal 2
    moved = canvas_image(page)
    changed = np.abs(moved - home).sum(axis=2) > 60
    assert changed.sum() > 2000, f"only {changed.sum()} pixels changed between t = 0.1 s and t = 3 s"

    page.locator(".mantine-ActionIcon-root:not([aria-label])").last.click()  # play
    page.wait_for_timeout(2500)
    playing = canvas_image(page)
    t_shown = float(field.input_value())
    assert t_shown != pytest.approx(3.0, abs=0.05), "the time did not advance after pressing play"
    assert (np.abs(playing - moved).sum(axis=2) > 60).sum() > 500, "the picture did not change while playing"

    assert errors == [], f"page errors: {errors}"
    assert blocked == [], f"network requests: {blocked}"
    assert sockets == [], f"websockets opened: {sockets}"
