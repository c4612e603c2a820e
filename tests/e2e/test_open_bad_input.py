"""Bad input given to the dashboard's *Open run* (issue 18, item 6), in a browser: a zip bomb
(a member of 10 GB of zeros, 100 000 members, a bomb inside log.npz, an array header that
declares 80 GB), a log of text, path-traversal member names (`../../evil.txt`, an absolute path, a symbolic
link), a session of a robot the server does not have, and a log that disagrees with its
session (more rows, fewer rows, another number of joints).

For each: ONE notification, a sentence that says what is wrong and what to do; the live
run untouched (it keeps running, its controller, gains and goals unchanged); nothing written
outside the upload's temporary folder, which is gone afterwards; and the server still
responsive: a valid upload right after opens. `serve --open` with each of these files exits
2 with one sentence on stderr and no traceback (the CLI contract: errors go to stderr with a
non-zero exit and a sentence a user can act on).

The bad files are built here from a valid run (`kuka-lab run --out`, zipped as the
dashboard's export is), with zipfile and numpy: no committed blobs."""

from __future__ import annotations

import io
import json
import re
import stat
import tempfile
import zipfile
import zlib
from pathlib import Path

import numpy as np
import pytest
from conftest import (  # tests/e2e/conftest.py
    SHORT_TASK,
    close_notifications,
    free_port,
    gains_of,
    kuka_lab,
    notification,
    open_tab,
    wait_until,
)

from kuka_core.robot import ROBOTS

GB = 1 << 30
BOMB_BYTES = 10 * GB  # the zip bomb's one member: 10 GiB of zeros, deflated to ~10 MB
CHUNK = 1 << 24  # 16 MiB of zeros: deflated at level 9 to ~16 kB, the same bytes each time after a full flush


# -- building the bad files ------------------------------------------------------------------------
def zip_of(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    return buf.getvalue()


def npz_of(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]  # (numpy's stub types allow_pickle as **kwds)
    return buf.getvalue()


def log_arrays(folder: Path) -> dict[str, np.ndarray]:
    with np.load(folder / "log.npz") as npz:
        return {k: npz[k] for k in npz.files}


class _PassThrough:
    """zipfile's compressor for a member whose bytes are deflated already (as kuka_core.stream_export)."""

    def compress(self, data: bytes) -> bytes:
        return data

    def flush(self) -> bytes:
        return b""


def zeros_member(zf: zipfile.ZipFile, name: str, size: int) -> None:
    """A member of `size` zeros (a multiple of CHUNK) with its true CRC-32 and size, written
    from one deflated chunk repeated: a 10 GiB member costs ~10 MB and a few seconds, not a
    10 GiB compression. (Deflate blocks after a full flush do not refer back, so the chunk's
    bytes are the same every time; one empty final block ends the stream.)"""
    z = zlib.compressobj(9, zlib.DEFLATED, -15)
    first = z.compress(bytes(CHUNK)) + z.flush(zlib.Z_FULL_FLUSH)
    chunk = z.compress(bytes(CHUNK)) + z.flush(zlib.Z_FULL_FLUSH)
    tail = z.flush(zlib.Z_FINISH)
    assert first == chunk and size % CHUNK == 0
    zero = bytes(CHUNK)
    crc = 0
    for _ in range(size // CHUNK):
        crc = zlib.crc32(zero, crc)
    info = zipfile.ZipInfo(name, date_time=(2026, 1, 1, 0, 0, 0))
    info.compress_type = zipfile.ZIP_DEFLATED
    with zf.open(info, "w", force_zip64=True) as w:
        w._compressor = _PassThrough()  # type: ignore[attr-defined]
        for _ in range(size // CHUNK):
            w.write(chunk)
        w.write(tail)
        w._file_size, w._crc = size, crc  # type: ignore[attr-defined]


def npy_header_bomb(arrays: dict[str, np.ndarray]) -> bytes:
    """log.npz whose t.npy declares 10¹⁰ float64 (80 GB) in its header but holds 8 bytes:
    numpy allocates what the header says before it reads."""
    buf = io.BytesIO()
    np.save(buf, np.zeros(1))
    raw = buf.getvalue()
    header = raw[10:10 + int.from_bytes(raw[8:10], "little")].decode("latin1")
    lie = header.replace("(1,)", "(10000000000,)")
    lie = lie.rstrip().ljust(len(header) - 1) + "\n"  # (the same length: the padding takes it)
    assert len(lie) == len(header)
    members = {f"{k}.npy": _npy(v) for k, v in arrays.items()}
    members["t.npy"] = raw[:10] + lie.encode("latin1") + raw[10 + len(header):]
    return zip_of(members)


def _npy(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def symlink_zip(files: dict[str, bytes], target: str) -> bytes:
    """A valid run's files and a member that is a symbolic link to `target` (as `zip -y` stores one)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in files.items():
            zf.writestr(name, data)
        info = zipfile.ZipInfo("log-link", date_time=(2026, 1, 1, 0, 0, 0))
        info.create_system = 3  # unix: the mode bits below are read
        info.external_attr = (stat.S_IFLNK | 0o777) << 16
        zf.writestr(info, target)
    return buf.getvalue()


def bad_file(case: str, valid: Path, out: Path, canary: Path) -> Path:
    """The bad upload `case`, written to `out` (named as the user would have it)."""
    files = {f.name: f.read_bytes() for f in sorted(valid.iterdir())}
    session = json.loads(files["session.json"])
    arrays = log_arrays(valid)
    path = out / f"{case}.zip"
    if case == "bomb_member":
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("session.json", files["session.json"])
            zeros_member(zf, "log.npz", BOMB_BYTES)
        data = buf.getvalue()
    elif case == "bomb_members":
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_STORED) as zf:
            zf.writestr("session.json", files["session.json"])
            for k in range(100_000):
                zf.writestr(f"{k}", b"")
        data = buf.getvalue()
    elif case == "bomb_in_npz":  # the outer zip is small and honest; log.npz inside holds 2 GiB of zeros
        inner = io.BytesIO()
        with zipfile.ZipFile(inner, "w", zipfile.ZIP_DEFLATED) as zf:
            for key, v in arrays.items():
                zf.writestr(f"{key}.npy", _npy(v))
            zeros_member(zf, "pad.npy", 2 * GB)
        data = zip_of({"session.json": files["session.json"], "log.npz": inner.getvalue()})
    elif case == "npy_header_bomb":
        data = zip_of({"session.json": files["session.json"], "log.npz": npy_header_bomb(arrays)})
    elif case == "text_log":  # the times as text: numpy reads it, no arithmetic takes it
        data = zip_of({**files, "log.npz": npz_of({**arrays, "t": arrays["t"].astype(str)})})
    elif case == "traversal":
        data = zip_of({**files, "../../evil.txt": b"owned"})
    elif case == "absolute":
        data = zip_of({**files, str(canary): b"owned"})
    elif case == "symlink":
        data = symlink_zip(files, str(canary))
    elif case == "robot":
        session["scenario"]["robot"] = "nonexistent-arm"
        data = zip_of({**files, "session.json": json.dumps(session).encode()})
    elif case == "rows_more":  # the log runs twice as long as its session says
        n = len(arrays["t"])
        dt = float(arrays["t"][1] - arrays["t"][0])
        longer = {k: np.concatenate([v, v]) for k, v in arrays.items()}
        longer["t"] = np.arange(2 * n) * dt
        data = zip_of({**files, "log.npz": npz_of(longer)})
    elif case == "rows_fewer":  # half the rows, but its run.json says the run was complete
        half = {k: v[: len(arrays["t"]) // 2] for k, v in arrays.items()}
        data = zip_of({**files, "log.npz": npz_of(half)})
    elif case == "width":  # six joints in the log of a seven-joint arm
        narrow = {k: (v[:, :6] if v.ndim == 2 and v.shape[1] == 7 else v) for k, v in arrays.items()}
        data = zip_of({**files, "log.npz": npz_of(narrow)})
    else:
        raise AssertionError(case)
    path.write_bytes(data)
    return path


# What each refusal says: what is wrong, then what to do (the sentence after "Cannot open NAME: ").
REFUSED = {
    "bomb_member": r"bomb_member.zip would unpack to 10.74 GB, over the (800.0 MB|2.00 GB) cap \(a zip bomb\?\): refusing it; "
                   r"open the files kuka-lab wrote",
    "bomb_members": r"bomb_members.zip has 100001 members, more than the 64 a run's export can have, so it is not a "
                    r"kuka-lab run: open the files kuka-lab wrote",
    "bomb_in_npz": r"log.npz in bomb_in_npz.zip would unpack to 2.15 GB, over the (800.0 MB|2.00 GB) cap \(a zip bomb\?\)",
    "npy_header_bomb": r"log.npz in npy_header_bomb.zip is truncated or damaged: its t declares 80.00 GB of data",
    "text_log": r"log.npz in text_log.zip is not a kuka-lab log: its t holds <U\d+ values, not numbers; open the files",
    "traversal": r"traversal.zip has a member named '../../evil.txt', which points outside the archive: refusing it; "
                 r"open the files kuka-lab wrote",
    "absolute": r"absolute.zip has a member named '/.*/canary.txt', which points outside the archive: refusing it",
    "symlink": r"symlink.zip has a member 'log-link' that is a symbolic link, which a run's export never has: "
               r"refusing it",
    "robot": r"robot.zip is a run of the robot 'nonexistent-arm', which this kuka-lab does not have \(it has: "
             + re.escape(", ".join(ROBOTS)) + r"\): open it with the kuka-lab that recorded it",
    "rows_more": r"the log in rows_more.zip has 3200 rows, more than the 1600 ticks its session runs \(1.6 s at dt "
                 r"1 ms\): the log is not this session's: open the session.json and the log that were exported",
    "width": r"the log in width.zip has 6 joints, but its session's robot iiwa14 has 7: the log is not this "
             r"session's: open the session.json and the log",
}


@pytest.fixture(scope="module")
def valid(tmp_path_factory) -> dict[str, Path]:
    """A recorded run (`kuka-lab run --out`) and its zip, as the dashboard's export lays it out."""
    out = tmp_path_factory.mktemp("valid")
    done = kuka_lab("run", "--controller", "pd", *SHORT_TASK, "--out", str(out / "pd"), "--no-replay")
    assert done.returncode == 0, done.stderr
    (out / "pd.zip").write_bytes(zip_of({f.name: f.read_bytes() for f in sorted((out / "pd").iterdir())}))
    return {"folder": out / "pd", "zip": out / "pd.zip"}


@pytest.fixture
def private_tmp(tmp_path, monkeypatch) -> Path:
    """The process's temporary folder moved into this test's own (the dashboard runs in this
    process): what the upload leaves there, and beside it, can be listed."""
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(tmp))
    return tmp


def upload(page, path: Path) -> None:
    page.locator("input[type=file]").set_input_files(str(path))


def cards(page):
    """The dashboard's notification cards, titled Error, Warning or Note (`app.notices`): not
    viser's own ("Uploading NAME …" for the transfer, "Software WebGL rendering detected")."""
    return page.locator(".mantine-Notification-root").filter(has_text=re.compile(r"^(Error|Warning|Note)"))


def live_state(dash) -> dict:
    return {"controller": dash.loop.settings.controller, "robot": dash.loop.settings.robot,
            "P": gains_of(dash, "P").copy(), "D": gains_of(dash, "D").copy(),
            "goals": [np.array(g.position, dtype=float) for g in dash.goals]}


def assert_live_untouched(dash, page, before: dict, t0: float) -> None:
    assert not dash.replay.active and not dash.loop.paused and dash.replay.runs == []
    wait_until(lambda: float(dash.loop.snapshot()["t"]) > t0 + 0.2, page, what="the live run going on")
    after = live_state(dash)
    assert (after["controller"], after["robot"]) == (before["controller"], before["robot"])
    np.testing.assert_array_equal(after["P"], before["P"])
    np.testing.assert_array_equal(after["D"], before["D"])
    for a, b in zip(after["goals"], before["goals"], strict=True):
        np.testing.assert_array_equal(a, b)


def assert_nothing_left(tmp: Path, root: Path, canary: Path) -> None:
    """Nothing extracted: the upload's temporary folder is gone (tmp is empty), nothing
    appeared beside it or where the members' names point."""
    assert list(tmp.iterdir()) == []
    assert not canary.exists() and not (root / "evil.txt").exists() and not (tmp / "evil.txt").exists()
    assert sorted(p.name for p in root.iterdir()) == ["bad", "tmp"]


@pytest.mark.parametrize("case", list(REFUSED))
def test_bad_upload_gets_one_sentence_and_the_live_run_and_the_server_go_on(page, dash, valid, tmp_path, private_tmp,
                                                                             case):
    bad = tmp_path / "bad"
    bad.mkdir()
    canary = tmp_path / "canary.txt"  # where the absolute member and the symbolic link point
    path = bad_file(case, valid["folder"], bad, canary)
    wait_until(lambda: dash.loop.snapshot() is not None, page, what="the live run's first row")
    open_tab(page, "Replay")
    close_notifications(page)
    before, t0 = live_state(dash), float(dash.loop.snapshot()["t"])
    upload(page, path)
    card = notification(page, "Cannot open " + re.escape(path.name) + ": " + REFUSED[case])
    card.wait_for()
    page.wait_for_timeout(500)  # (a second card for the same upload would be there by now)
    assert cards(page).count() == 1, cards(page).all_inner_texts()
    text = card.inner_text()
    assert "Traceback" not in text and "internal error" not in text and "kuka-lab-upload-" not in text
    assert_live_untouched(dash, page, before, t0)
    assert_nothing_left(private_tmp, tmp_path, canary)
    # The server is still responsive: a valid upload right after opens.
    upload(page, valid["zip"])
    wait_until(lambda: dash.replay.active, page, what="the valid run's replay")
    page.get_by_test_id("kuka-status").filter(has_text="replay of pd").wait_for()
    assert [r.name for r in dash.replay.runs] == ["pd"]
    assert list(private_tmp.iterdir()) == []


def test_a_log_shorter_than_its_session_opens_with_one_warning_saying_where_it_stops(page, dash, valid, tmp_path,
                                                                                     private_tmp):
    """Fewer rows than the session runs is a run stopped early (diverged, failed, interrupted):
    it opens, and when its run.json says it was not stopped a warning says so, once."""
    bad = tmp_path / "bad"
    bad.mkdir()
    path = bad_file("rows_fewer", valid["folder"], bad, tmp_path / "canary.txt")
    wait_until(lambda: dash.loop.snapshot() is not None, page, what="the live run's first row")
    open_tab(page, "Replay")
    close_notifications(page)
    before = live_state(dash)
    upload(page, path)
    card = notification(page, r"rows_fewer: the log has 800 of the 1600 rows its session runs \(it stops at t = "
                              r"0.799 s of 1.6 s\) though its run.json says the run was not stopped")
    card.wait_for()
    page.wait_for_timeout(500)
    assert cards(page).count() == 1, cards(page).all_inner_texts()
    assert "open the complete export" in card.inner_text()
    rec = dash.replay.current
    assert rec is not None and len(rec.t) == 800 and rec.run.stopped_at_s == pytest.approx(0.799)
    page.get_by_test_id("kuka-status").filter(has_text="recorded, stopped at 0.799 s").wait_for()
    assert list(private_tmp.iterdir()) == []
    # Back to live: the live run resumes as it was.
    t_live = float(dash.loop.snapshot()["t"])
    page.get_by_role("button", name="Back to live").click()
    wait_until(lambda: not dash.replay.active and not dash.loop.paused, page, what="back to live")
    wait_until(lambda: float(dash.loop.snapshot()["t"]) > t_live + 0.2, page, what="the live run going on")
    after = live_state(dash)
    assert after["controller"] == before["controller"]
    np.testing.assert_array_equal(after["P"], before["P"])


def test_an_upload_named_dot_dot_is_kept_inside_its_temporary_folder(page, dash, valid, tmp_path, private_tmp):
    """The browser gives the file's name; `..` must not make the copy land beside the folder."""
    wait_until(lambda: dash.loop.snapshot() is not None, page, what="the live run's first row")
    open_tab(page, "Replay")
    page.locator("input[type=file]").set_input_files(
        {"name": "..", "mimeType": "application/zip", "buffer": valid["zip"].read_bytes()})
    wait_until(lambda: dash.replay.active, page, what="the replay of the upload")
    assert [r.run.label for r in dash.replay.runs] == ["pd"]
    assert list(private_tmp.iterdir()) == [] and sorted(p.name for p in tmp_path.iterdir()) == ["tmp"]


@pytest.mark.parametrize("case", list(REFUSED))
def test_serve_open_with_bad_input_exits_2_with_one_sentence(valid, tmp_path, case):
    bad = tmp_path / "bad"
    bad.mkdir()
    canary = tmp_path / "canary.txt"
    path = bad_file(case, valid["folder"], bad, canary)
    done = kuka_lab("serve", "--port", str(free_port()), "--open", str(path), "--run-seconds", "1")
    assert done.returncode == 2, done.stdout + done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert re.search(REFUSED[case].replace(f"{case}.zip", re.escape(str(path))), lines[0]), lines[0]
    assert "kuka-lab dashboard:" not in done.stdout  # refused before the server started
    assert not canary.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad"]


def test_serve_open_with_a_short_log_opens_it_and_prints_the_warning_once(valid, tmp_path):
    path = bad_file("rows_fewer", valid["folder"], tmp_path, tmp_path / "canary.txt")
    done = kuka_lab("serve", "--port", str(free_port()), "--open", str(path), "--run-seconds", "1")
    assert done.returncode == 0, done.stderr
    assert done.stdout.count("opened rows_fewer (pd on iiwa14, 800 rows)") == 1
    warnings = [ln for ln in done.stderr.splitlines() if ln.startswith("kuka-lab: warning: rows_fewer: ")]
    assert len(warnings) == 1 and "the log has 800 of the 1600 rows its session runs" in warnings[0]
    assert "Traceback" not in done.stderr


def test_a_zip_declaring_more_members_than_an_export_is_refused_before_zipfile_reads_its_directory(
        valid, tmp_path, monkeypatch):
    """zipfile reads a zip's whole directory when it opens it (a 178 MB zip of 2 million
    empty members: +1.2 GB and 45 s, under the 200 MB upload cap); the end record's count
    is checked first, so that read never starts for such a zip, and still does for an export."""
    from kuka_core.runs import RunFileError, open_run

    path = bad_file("bomb_members", valid["folder"], tmp_path, tmp_path / "canary.txt")
    reads = []
    real = zipfile.ZipFile._RealGetContents  # type: ignore[attr-defined]
    monkeypatch.setattr(zipfile.ZipFile, "_RealGetContents", lambda self: (reads.append(self.filename), real(self)))
    with pytest.raises(RunFileError, match="has 100001 members, more than the 64"):
        open_run(path)
    assert reads == []
    assert open_run(valid["zip"]).name == "pd" and reads[0] == str(valid["zip"])  # (then log.npz's, in memory)


def test_a_live_status_queued_as_a_replay_enters_does_not_overwrite_the_replay_status(dash, valid):
    """The flake this file found under load: the UI thread queued the live status line, the
    replay entered and wrote "replay of pd", then the queued live line overwrote it (a paused
    replay does not rewrite it)."""
    dash.replay.open_path(valid["zip"])
    wait_until(lambda: dash.replay.active and "replay of pd" in dash.panel.status.content, what="the replay")
    done = []
    dash.panel.update_status(dash.loop.status())  # what the UI thread queues for the live run
    dash.ui.call(done.append, True)  # (runs after it on viser's event loop)
    wait_until(lambda: done, what="the queued writes")
    assert "replay of pd" in dash.panel.status.content and "RTF" not in dash.panel.status.content
