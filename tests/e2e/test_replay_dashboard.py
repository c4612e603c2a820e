"""The dashboard's Replay tab in a browser: opening recorded runs (an uploaded zip, a run
folder, a session file, older session formats), the replay driving the arm from the log,
references pinned (a ghost arm, a metrics table), Back to live, and bad input refused with
one notification while the live run goes on untouched.

The runs are recorded headlessly with `kuka-lab run --out` into a temporary folder."""

from __future__ import annotations

import io
import re
import zipfile
from pathlib import Path

import numpy as np
import pytest
from conftest import REPO, SHORT_TASK, free_port, kuka_lab, notification, open_tab, wait_until  # tests/e2e/conftest.py

from kuka_core.runs import open_run
from kuka_core.runs_report import metrics_table

SESSIONS = REPO / "tests" / "data" / "sessions"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> dict[str, Path]:
    """Two recorded runs (folders from `kuka-lab run --out`) and the dashboard's zip of one."""
    out = tmp_path_factory.mktemp("recorded")
    for name in ("pd", "impedance"):
        done = kuka_lab("run", "--controller", name, *SHORT_TASK, "--out", str(out / name), "--no-replay")
        assert done.returncode == 0, done.stderr
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:  # the dashboard export's layout: the files at the root
        for f in sorted((out / "pd").iterdir()):
            zf.write(f, f.name)
    (out / "pd.zip").write_bytes(buf.getvalue())
    return {"pd": out / "pd", "impedance": out / "impedance", "zip": out / "pd.zip"}


def upload(page, path: Path) -> None:
    """Choose `path` in the Replay tab's Open run button (viser's hidden file input)."""
    page.locator("input[type=file]").set_input_files(str(path))


def status_text(page) -> str:
    return page.get_by_test_id("kuka-status").inner_text()


def shown_q(dash) -> np.ndarray:
    return dash.scene.q


def test_an_uploaded_zip_is_replayed_from_its_log_and_back_to_live_resumes(page, dash, recorded):
    wait_until(lambda: dash.loop.snapshot() is not None, page, what="the live run's first row")
    open_tab(page, "Replay")
    upload(page, recorded["zip"])
    wait_until(lambda: dash.replay.active, page, what="the replay")
    page.get_by_test_id("kuka-status").filter(has_text="replay of pd").wait_for()
    wait_until(lambda: dash.loop.paused, page, what="the live run paused")
    run = open_run(recorded["pd"])
    q_log = run.log.column("q")
    rec = dash.replay.current
    # Scrubbing: two times, the arm at the log's rows for them (the same row and values).
    for t in (0.35, 1.2):
        dash.ui.call(dash.replay.seek, t)
        k = rec.row_at(t)
        wait_until(lambda k=k: np.array_equal(shown_q(dash), q_log[k]), page, what=f"the arm at row {k}")
        assert dash.replay.tab.time.value == pytest.approx(t)  # the slider follows
    assert not np.allclose(q_log[rec.row_at(0.35)], q_log[rec.row_at(1.2)])  # the two poses differ
    # The joint frames are the FK of that row (what the browser is sent).
    robot = dash.loop.robot()
    pose = robot.ee_position(q_log[rec.row_at(1.2)])
    np.testing.assert_allclose(pose, run.log.column("x")[rec.row_at(1.2)], atol=1e-9)
    # One frame forward from the browser: 1/30 s later in the run.
    before = dash.replay.clock.time
    page.get_by_role("button", name="forward ▶").click()
    wait_until(lambda: dash.replay.clock.time > before, page, what="a frame step")
    k = dash.replay.clock.row
    assert 0.02 < dash.replay.clock.time - before < 0.04
    wait_until(lambda: np.array_equal(shown_q(dash), q_log[k]), page, what="the arm one frame later")
    # Play runs the clock; Back to live resumes the live run where it was.
    page.get_by_role("button", name="Play").click()
    wait_until(lambda: dash.replay.clock.time > 1.4, page, what="the replay playing")
    # At the end the clock stops and the status says so, although no 10 Hz refresh comes while
    # paused (the last frame's refresh could fall inside the 0.1 s after the one before: "playing").
    wait_until(lambda: not dash.replay.clock.playing, page, what="the replay at its end")
    page.get_by_test_id("kuka-status").filter(has_text="(paused)").wait_for(timeout=5000)
    t_live = float(dash.loop.snapshot()["t"])
    page.get_by_role("button", name="Back to live").click()
    wait_until(lambda: not dash.replay.active and not dash.loop.paused, page, what="back to live")
    wait_until(lambda: float(dash.loop.snapshot()["t"]) > t_live + 0.2, page, what="the live run going on")
    page.get_by_test_id("kuka-status").filter(has_text="RTF").wait_for()
    assert "replay of" not in status_text(page)


def test_a_run_folder_and_a_session_file_open_and_older_formats_too(page, dash, recorded):
    for path, name in [(recorded["impedance"], "impedance"), (recorded["pd"] / "session.json", "pd"),
                       (SESSIONS / "v1" / "session.json", "v1"), (SESSIONS / "v3" / "session.json", "v3")]:
        rec = dash.replay.open_path(path)
        assert rec.name == name
        wait_until(lambda rec=rec: dash.replay.current is rec, page, what=f"the replay of {name}")
        page.get_by_test_id("kuka-status").filter(has_text=f"replay of {name}").wait_for()
        np.testing.assert_array_equal(shown_q(dash), rec.q[0])  # opened at its start
    open_tab(page, "Replay")
    # Several runs opened: a dropdown chooses among them.
    assert dash.replay.tab.opened.visible and len(dash.replay.tab.opened.options) == 4


def test_pin_shows_a_ghost_arm_at_the_same_time_and_the_metrics_table(page, dash, recorded):
    open_tab(page, "Replay")
    dash.replay.open_path(recorded["pd"])
    wait_until(lambda: dash.replay.active, page, what="the replay of pd")
    page.get_by_role("button", name="Pin as reference").click()
    wait_until(lambda: len(dash.replay.ghosts) == 1, page, what="the ghost arm")
    dash.replay.open_path(recorded["impedance"])
    wait_until(lambda: dash.replay.current is not None and dash.replay.current.name == "impedance", page,
               what="the replay of impedance")
    dash.ui.call(dash.replay.seek, 0.5)
    pd, imp = open_run(recorded["pd"]), open_run(recorded["impedance"])
    k_pd = int(np.searchsorted(pd.log.column("t"), 0.5 + 1e-12, side="right")) - 1
    wait_until(lambda: np.array_equal(dash.replay.ghosts[0].q, pd.log.column("q")[k_pd]), page,
               what="the ghost at the reference's row for t = 0.5 s")
    assert not np.allclose(dash.replay.ghosts[0].q, shown_q(dash))  # two different arms on screen
    # The table in the browser: both runs' metrics and their difference, as kuka-lab report has them.
    table = page.get_by_test_id("kuka-compare")
    table.filter(has_text="ref 1: pd").wait_for()
    expected = metrics_table([imp, pd], ["current: impedance", "ref 1: pd"])
    rms = next(r for r in expected if r[0] == "rms tracking error [mm]")
    row = table.locator("tr").filter(has_text="rms tracking error")
    cells = [c.strip() for c in row.locator("td").all_inner_texts()]
    assert cells == rms
    d = 1e3 * (pd.metrics["rms_error_m"] - imp.metrics["rms_error_m"])
    assert cells[2].endswith(f"({d:+.3f})") and abs(d) > 0.001
    # Clearing it removes the ghost and the column.
    page.get_by_role("button", name="Clear ref 1: pd").click()
    wait_until(lambda: not dash.replay.ghosts, page, what="the ghost removed")
    table.filter(has_text="No reference pinned").or_(page.get_by_test_id("kuka-compare")).first.wait_for()
    assert "ref 1" not in dash.replay.tab.table.content


def _live_is_untouched(dash, page, t0: float) -> None:
    assert not dash.replay.active and not dash.loop.paused
    wait_until(lambda: float(dash.loop.snapshot()["t"]) > t0 + 0.2, page, what="the live run going on")


@pytest.mark.parametrize("bad", ["not_a_run", "truncated_log", "oversize"])
def test_bad_input_gets_one_notification_and_the_live_run_goes_on(page, dash, recorded, tmp_path, bad):
    wait_until(lambda: dash.loop.snapshot() is not None, page, what="the live run's first row")
    open_tab(page, "Replay")
    if bad == "not_a_run":
        path = tmp_path / "photos.zip"
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("holiday.txt", "not a run")
        pattern = "holds no session.json: not a kuka-lab run export"
    elif bad == "truncated_log":
        path = tmp_path / "cut.zip"
        npz = (recorded["pd"] / "log.npz").read_bytes()
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("session.json", (recorded["pd"] / "session.json").read_bytes())
            zf.writestr("log.npz", npz[: len(npz) // 2])
        pattern = "log.npz in .* is truncated or damaged"
    else:
        path = recorded["zip"]
        dash.replay.cap = 10_000  # this upload is ~1 MB: refused as its transfer starts
        pattern = r"pd.zip is \d+\.\d MB, over the 0 MB cap for an uploaded run"
    t0 = float(dash.loop.snapshot()["t"])
    upload(page, path)
    notification(page, pattern).wait_for()
    assert page.locator(".mantine-Notification-root").filter(has_text=re.compile("Cannot open|cap")).count() == 1
    if bad == "oversize":  # refused when the transfer started, not after the whole file arrived
        assert "Cannot open" not in notification(page, pattern).inner_text()
        assert dash.server.gui._current_file_upload_states == {}
    _live_is_untouched(dash, page, t0)
    assert dash.replay.runs == []


def test_serve_open_replays_at_start_and_a_bad_path_exits_2_with_a_sentence(recorded, tmp_path):
    done = kuka_lab("serve", "--port", str(free_port()), "--open", str(recorded["pd"]), "--open",
                    str(recorded["zip"]), "--run-seconds", "1.5")
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("opened pd (pd on iiwa14") == 2
    (tmp_path / "notes.txt").write_text("hello")
    done = kuka_lab("serve", "--port", str(free_port()), "--open", str(tmp_path / "notes.txt"), "--run-seconds", "1")
    assert done.returncode == 2
    assert "notes.txt is not valid JSON" in done.stderr and "Traceback" not in done.stderr


def test_an_upload_refused_for_its_size_leaves_the_button_usable_and_one_notification(page, dash, recorded):
    from kuka_lab_app.replay.upload import UPLOAD_CAP_BYTES

    open_tab(page, "Replay")
    dash.replay.cap = 10_000  # the zip is ~1 MB: refused as its transfer starts
    upload(page, recorded["zip"])
    notification(page, r"pd.zip is \d+\.\d MB, over the 0 MB cap").wait_for()
    button = page.get_by_role("button", name="Open run")
    # viser's client keeps the button disabled while a transfer is unacknowledged: usable again
    page.wait_for_function("() => { const b = [...document.querySelectorAll('button')]"
                           ".find(b => b.textContent.trim() === 'Open run'); return b && !b.disabled; }")
    page.wait_for_timeout(1500)  # (the parts the tab still sends after the refusal are ignored)
    assert button.is_enabled()
    shown = page.locator(".mantine-Notification-root").filter(has_text=re.compile("pd.zip|Uploading"))
    assert shown.count() == 1 and "over the 0 MB cap" in shown.first.inner_text()  # the refusal, no spinner left
    # The same button, clicked as a user would, opens the file once it is within the cap.
    dash.replay.cap = UPLOAD_CAP_BYTES
    with page.expect_file_chooser() as chooser:
        button.click()
    chooser.value.set_files(str(recorded["zip"]))
    wait_until(lambda: dash.replay.active and dash.replay.current.name == "pd", page, what="the replay of pd")
