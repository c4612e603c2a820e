"""The on-disk log (kuka_core.log_stream) and the export built from it (kuka_core.stream_export):
the same log.csv bytes and log.npz arrays as the in-memory export, from a ring that wraps;
cuts that stay fixed while the run goes on; the margin column; the dashboard loop's export
of a live run, which `kuka-lab run --session` reproduces bit for bit; the folder removed
when the run is over and no export holds it."""

from __future__ import annotations

import copy
import io
import json
import time
import zipfile

import msgspec
import numpy as np
import pytest
from kuka_lab_app.loop import SimLoop

from kuka_core import Scenario, make_event
from kuka_core.export import export_bundle, log_csv
from kuka_core.log import Log, margin_marks
from kuka_core.log_stream import LogStream, LogStreamError, block_of
from kuka_core.runner import Runner, RunResult
from kuka_core.runs import open_run
from kuka_core.session import parse_session
from kuka_core.stream_export import replay_fps_for, zip_streamed_run

PID = Scenario(robot="iiwa14-course", controller="pid", dt=1e-3, segment_time=0.4, hold_time=0.3,
               events=[make_event(250, "gains", {"P": 300.0}), make_event(420, "force", {"force": [0.0, 15.0, 0.0]})])


def msgspec_replace(scenario: Scenario, **changes) -> Scenario:
    return msgspec.structs.replace(scenario, **changes)


def streamed(scenario: Scenario, folder, capacity: int, block: int = 37) -> tuple[Runner, LogStream]:
    """A run on a ring of `capacity` rows, each block of ticks handed to a LogStream (as the
    dashboard's loop does), and the same run headless for reference."""
    runner = Runner(scenario, log_capacity=capacity, ring=True)
    stream = LogStream(folder, runner.log.n, runner.log.n_state)
    done = 0
    while not runner.done:
        runner.advance(block)
        stream.put(block_of(runner.log, done, runner.log.count))
        done = runner.log.count
    return runner, stream


def test_the_streamed_zip_holds_the_in_memory_exports_csv_and_npz_bit_for_bit(tmp_path):
    headless = Runner(PID).run()
    runner, stream = streamed(PID, tmp_path / "run", capacity=300)  # the ring wraps 4 times
    cut = stream.cut().result(30)
    assert cut.rows == len(headless.log) == 1100
    shadow = copy.copy(runner)
    shadow.log = cut.log()
    zip_streamed_run(RunResult(shadow, 1.0), cut, tmp_path / "x.zip", replay=False)
    with zipfile.ZipFile(tmp_path / "x.zip") as zf:
        assert zf.testzip() is None  # every member's CRC-32 checks, log.csv's precompressed one included
        csv = zf.read("log.csv")
        npz = np.load(io.BytesIO(zf.read("log.npz")))
        names = zf.namelist()
    assert names == ["session.json", "log.csv", "log.npz", "run.json", "report.html"]
    assert csv == log_csv(headless.log)
    header = csv.split(b"\n", 1)[0].decode().split(",")
    assert header[-8:] == [*(f"state{i}" for i in range(7)), "margin"]
    ref = headless.log.as_dict()
    assert sorted(npz.files) == sorted(ref)
    for k, v in ref.items():
        np.testing.assert_array_equal(npz[k], v, err_msg=k)
    stream.remove()


def test_a_cut_keeps_its_rows_while_the_run_goes_on(tmp_path):
    log = Log(7, 50, ring=True)
    stream = LogStream(tmp_path / "run", 7)
    for k in range(120):
        if k % 40 == 0:
            log.mark_margin(0.5 + k)
        log.append(k * 1e-3, *([np.full(7, float(k))] * 5), *([np.full(3, -float(k))] * 4), k % 3 == 0, False)
        stream.put(block_of(log, k, k + 1))
        if k == 59:
            first = stream.cut()
    last = stream.cut().result(10)
    early = first.result(10)
    assert (early.rows, last.rows) == (60, 120)
    a = early.log()
    assert len(a) == 60 and a.column("q")[-1, 0] == 59.0 and a.column("x")[59, 2] == -59.0
    np.testing.assert_array_equal(a.column("margin"), np.r_[np.full(40, 0.5), np.full(20, 40.5)])
    assert a.margin_marks == [(0, 0.5), (40, 40.5)]
    np.testing.assert_array_equal(last.log().column("saturated"), np.arange(120) % 3 == 0)
    # each cut's log.csv is a finished deflate stream of exactly its rows
    for cut in (early, last):
        buf = io.BytesIO()
        cut.copy_csv(buf)
        text = __import__("zlib").decompress(buf.getvalue(), -15).decode().splitlines()
        assert len(text) == 1 + cut.rows and text[-1].endswith(f",{0.5 + 40 * ((cut.rows - 1) // 40)!r}")
    stream.remove()


def test_csv_rows_are_each_values_repr_across_chunks_and_special_values():
    from kuka_core.export import CSV_CHUNK_ROWS, csv_rows

    result = Runner(msgspec_replace(PID, hold_time=CSV_CHUNK_ROWS * 1e-3)).run()  # > one chunk of rows
    cols = result.log.as_dict()
    cols["margin"][3], cols["margin"][4], cols["q"][5, 0], cols["tau"][6, 2] = np.nan, np.inf, -0.0, 1e-300
    cols["saturated"][7] = cols["at_limit"][7] = True
    lines = csv_rows(cols, 7).splitlines()
    assert len(lines) == len(cols["t"]) > CSV_CHUNK_ROWS
    for k in (0, 3, 4, 5, 6, 7, CSV_CHUNK_ROWS - 1, CSV_CHUNK_ROWS, len(lines) - 1):
        values = [cols["t"][k], *np.concatenate([cols[v][k] for v in ("q", "dq", "q_des", "dq_des", "tau", "x",
                                                                         "x_des", "dx", "dx_des")])]
        expected = [*(repr(float(v)) for v in values), str(int(cols["saturated"][k])), str(int(cols["at_limit"][k])),
                    *map(repr, cols["state"][k].tolist()), repr(float(cols["margin"][k]))]
        assert lines[k].split(",") == expected, k
    assert lines[4].endswith(",inf") and ",-0.0," in lines[5] and ",1e-300," in lines[6] and ",1,1," in lines[7]


def test_rows_that_left_the_ring_are_refused_not_written_wrong():
    log = Log(7, 10, ring=True)
    for k in range(25):
        log.append(k * 1e-3, *([np.zeros(7)] * 5), *([np.zeros(3)] * 4), False, False)
    with pytest.raises(LogStreamError, match="no longer in the log's ring"):
        block_of(log, 5, 25)
    assert block_of(log, 15, 25)["t"][0] == pytest.approx(0.015)


def test_the_margin_column_of_a_ring_matches_the_full_logs():
    full, ring = Log(7, 400), Log(7, 64, ring=True)
    for k in range(400):
        if k % 30 == 0 or k == 31:
            for log in (full, ring):
                log.mark_margin(float(k // 30) if k != 31 else float("nan"))
        for log in (full, ring):
            log.append(k * 1e-3, *([np.zeros(7)] * 5), *([np.zeros(3)] * 4), False, False)
    np.testing.assert_array_equal(ring.column("margin"), full.column("margin")[-64:])
    assert len(ring.margin_marks) <= 4  # (the ring keeps the marks of its window only)
    back = margin_marks(full.column("margin"))
    assert [r for r, _ in back] == [r for r, _ in full.margin_marks] == [0, 30, 31, *range(60, 400, 30)]
    np.testing.assert_array_equal([v for _, v in back], [v for _, v in full.margin_marks])  # (NaN equal to NaN)


def test_a_log_without_the_margin_column_still_opens_with_margin_none(tmp_path):
    result = Runner(Scenario(robot="iiwa14-course", controller="pd", dt=1e-3, duration=0.5)).run()
    files = export_bundle(result, replay=False)
    lines = files["log.csv"].decode().splitlines()
    old = "\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n"  # the column dropped: an older export
    for name in ("session.json", "run.json"):
        (tmp_path / name).write_bytes(files[name])
    (tmp_path / "log.csv").write_text(old)
    opened = open_run(tmp_path)
    assert opened.margin is None and len(opened.log) == 500
    (tmp_path / "log.csv").write_bytes(files["log.csv"])
    np.testing.assert_array_equal(open_run(tmp_path).margin, result.log.column("margin"))
    assert 0.5 < open_run(tmp_path).margin[0] < 2.0


def test_an_opened_run_has_the_laws_state_and_the_margin_from_npz_or_csv(tmp_path):
    result = Runner(PID).run()
    files = export_bundle(result, replay=False)
    for name in ("session.json", "run.json", "log.csv"):
        (tmp_path / name).write_bytes(files[name])
    from_csv = open_run(tmp_path)  # (no log.npz beside it: the CSV is read)
    (tmp_path / "log.npz").write_bytes(files["log.npz"])
    from_npz = open_run(tmp_path)
    for opened in (from_csv, from_npz):
        np.testing.assert_array_equal(opened.log.column("state"), result.log.column("state"))
        np.testing.assert_array_equal(opened.margin, result.log.column("margin"))
    assert np.any(result.log.column("state")[-1] != 0)  # (the integral did move)


@pytest.mark.parametrize("engine", ["python", "native"])
def test_both_engines_log_the_margin_at_the_same_rows_as_the_runner_computes_it(engine):
    from kuka_core import native

    if engine == "native" and not native.available():
        pytest.skip("the native engine is not built")
    runner = Runner(msgspec_replace(PID, engine=engine))
    runner.run()
    rows = [r for r, _ in runner.log.margin_marks]
    assert rows[:4] == [0, 100, 200, 300]  # every MARGIN_EVERY_S = 0.1 s at dt = 1 ms
    assert runner.log.column("margin")[-1] == runner.margin  # the last row holds what the status line shows
    assert 0.1 < runner.margin < 2.0


def test_a_switch_to_a_law_with_more_state_than_the_log_has_columns_for_falls_back_to_a_rerun():
    loop = SimLoop()
    loop.pacer.speed = float("inf")
    loop.start()
    try:
        loop.post("run_task")
        _wait(lambda: loop.task_running and loop.status().ticks > 200)
        snap = loop.export_snapshot()
        assert snap is not None and snap.stream.n_state == 0
        snap.release()
        loop.post("controller", {"name": "pid"}, key="controller")
        _wait(lambda: any(e.kind == "controller" for e in loop.recorded))
        assert loop.session_state_size == 7
        assert loop.export_snapshot() is None  # (the export re-runs it: the log has no state columns)
    finally:
        loop.stop()


def test_the_folder_is_deleted_only_when_the_run_is_over_and_no_export_holds_it(tmp_path):
    stream = LogStream(tmp_path / "run", 7)
    stream.hold()
    stream.retire()
    time.sleep(0.2)
    assert (tmp_path / "run" / "q.npy").exists()  # an export still reads it
    stream.release()
    deadline = time.perf_counter() + 10
    while (tmp_path / "run").exists() and time.perf_counter() < deadline:
        time.sleep(0.01)
    assert not (tmp_path / "run").exists()


def test_the_replay_frame_rate_drops_only_for_long_runs():
    assert replay_fps_for(12.0) == 30.0
    assert replay_fps_for(60.0) == 30.0 and replay_fps_for(600.0) == pytest.approx(3.0)


def test_the_loops_export_of_a_live_run_is_what_run_session_reproduces(tmp_path):
    loop = SimLoop()
    loop.pacer.speed = float("inf")
    loop.start()
    try:
        loop.post("run_task")
        _wait(lambda: loop.task_running and loop.status().ticks > 800)
        loop.post("gains", {"P": 180.0, "D": 3.0}, key="gains:pd")
        _wait(lambda: any(e.kind == "gains" for e in loop.recorded))
        _wait(lambda: loop.status().ticks > 2500)
        loop.post("pause")
        _wait(lambda: loop.status().paused)
        snap = loop.export_snapshot()
        assert snap is not None
        cut = snap.cut.result(30)
        snap.runner.log = cut.log()
        zip_streamed_run(RunResult(snap.runner, snap.wall_s), cut, tmp_path / "live.zip", replay=False)
        snap.release()
    finally:
        loop.stop()
    with zipfile.ZipFile(tmp_path / "live.zip") as zf:
        session = parse_session(json.loads(zf.read("session.json")), "session.json")
        csv = zf.read("log.csv")
        run = json.loads(zf.read("run.json"))
    again = Runner(session.replay_scenario()).run()
    assert len(again.log) == cut.rows
    assert csv == log_csv(again.log)  # `kuka-lab run --session` writes this log.csv, bit for bit
    assert run["metrics"]["rms_error_m"] == RunResult(again.runner, 0.0).metrics["rms_error_m"]
    assert any(e.kind == "gains" for e in session.scenario.events)


def _wait(predicate, timeout: float = 60.0) -> None:
    end = time.perf_counter() + timeout
    while not predicate():
        assert time.perf_counter() < end, "timed out"
        time.sleep(0.005)
