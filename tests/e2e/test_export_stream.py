"""Export from two tabs at once (issue 18 item 5): each tab that presses Export within the same
second gets its own zip, with a progress notification in that tab; each zip is built from
the run's on-disk log, not a re-run, and its log.csv is what `kuka-lab run --session`
writes for its session.json, bit for bit."""

from __future__ import annotations

import json
import zipfile

from conftest import notification, open_tab, wait_until  # tests/e2e/conftest.py (rootdir-relative import)

from kuka_core.export import log_csv
from kuka_core.runner import Runner
from kuka_core.session import parse_session


def press_export(page) -> None:
    """The click as events on the button (as `open_tab` does for tabs: under load Playwright's
    click waits for an input ack that a software-WebGL frame delays)."""
    button = page.get_by_role("button", name="Export session")
    for event in ("pointerdown", "mousedown", "pointerup", "mouseup", "click"):
        button.dispatch_event(event)


def test_two_tabs_pressing_export_together_each_get_their_own_file(open_page, dash, monkeypatch):
    import kuka_lab_app.export_job as job

    reruns = []

    def no_rerun(*args):  # (the job turns this into an error notification: the download would not come)
        reruns.append(args)
        raise AssertionError("the export re-ran the session instead of copying its on-disk log")

    monkeypatch.setattr(job, "_rerun", no_rerun)
    first, errors_a = open_page()
    second, errors_b = open_page()
    open_tab(first, "Run")
    first.get_by_role("button", name="Run task").click()
    wait_until(lambda: dash.loop.task_running and dash.loop.status().t > 1.5, what="a task run")
    for page in (first, second):
        open_tab(page, "Replay")
    with first.expect_download(timeout=120_000) as got_a, second.expect_download(timeout=120_000) as got_b:
        press_export(first)
        press_export(second)  # (well within a second of the first)
        notification(second, "Export").wait_for()  # its own progress notification, in that tab
    assert reruns == []  # both built from the on-disk log
    paths = [got_a.value.path(), got_b.value.path()]
    rows = []
    for path in paths:
        with zipfile.ZipFile(path) as zf:
            assert {"session.json", "log.csv", "log.npz", "run.json", "report.html", "replay.html"} <= set(zf.namelist())
            session = parse_session(json.loads(zf.read("session.json")), "session.json")
            csv = zf.read("log.csv")
        again = Runner(session.replay_scenario()).run()
        assert csv == log_csv(again.log)  # what `run --session` writes, bit for bit
        rows.append(len(again.log))
    assert all(r > 1000 for r in rows)
    wait_until(lambda: "exported" in dash.panel.export_status.content, what="the export status")
    assert errors_a == [] and errors_b == []
    assert dash.stats.errors == [], "\n".join(dash.stats.errors)
