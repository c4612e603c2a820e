"""One tab's Export: a snapshot of the task run, a zip of its on-disk log, the download.

Each press of Export (in any tab) is its own job on its own thread, with its own snapshot
(`SimLoop.export_snapshot`, taken when the button is pressed) and its own progress
notification in the tab that asked; jobs build one at a time (`BUILD_SLOTS`: the machine's
cores are the simulation's first), so a second tab's job waits for the first and then
gets its own file. No job is refused.

The zip is built from the run's on-disk log (`kuka_core.stream_export`): log.csv is copied,
log.npz compressed from the memory-mapped rows, the report and replay made from them;
nothing is re-simulated. Only when there is no such log (nothing run since the dashboard
started or since Reset, or a controller switch to a law whose state the log has no columns
for) is the session re-run headlessly, as before.

Memory: the zip is written to a temporary file; viser's download takes the file's bytes
(`ClientHandle.send_file_download(content: bytes)`) and cuts them into 1 MB parts, a second
copy, so the download holds 2 × the zip's size. Building it adds ≈ 110 B per logged row
(the metrics' temporaries) and 130–260 MB for replay.html (`stream_export`); the log is read
from the memory-mapped files, never held. All of it is released when the job ends; the
loop's own buffers are bounded (`app/loop.py`). `bench/bench_export.py` measures it.
"""

from __future__ import annotations

import functools
import io
import shutil
import tempfile
import threading
import time
import traceback
import zipfile
from pathlib import Path
from typing import Any, Protocol

import viser

from .loop import SimLoop
from .ui_calls import UiCalls


class Dashboard(Protocol):
    """What an export job uses of the dashboard (`server.Dashboard`)."""

    loop: SimLoop
    ui: UiCalls
    panel: Any  # panel.ControlPanel: export_status, notify, notices
    server: viser.ViserServer
    stats: Any  # server.UiStats: errors

BUILD_SLOTS = threading.Semaphore(1)  # exports building at once (per process)
CUT_TIMEOUT_S = 120.0  # the writer catching up with the rows before the cut [s]


class ExportProgress:
    """A notification in one tab that says how far its export is (all writes via UiCalls)."""

    def __init__(self, dash: Dashboard, client: viser.ClientHandle | None) -> None:
        self.dash, self.client = dash, client
        self.handle: Any = None
        if client is not None:
            dash.ui.call(self._open)

    def _open(self) -> None:
        assert self.client is not None
        self.handle = self.client.add_notification("Exporting the session", "taking a snapshot…", loading=True,
                                                   with_close_button=False)

    def say(self, text: str) -> None:
        """The notification's body and the Export tab's line."""
        self.dash.ui.call(self._set, text)
        self.dash.ui.call(setattr, self.dash.panel.export_status, "content", text)

    def _set(self, text: str) -> None:
        if self.handle is not None:
            self.handle.body = text

    def finish(self, title: str, text: str, ok: bool) -> None:
        self.dash.ui.call(self._finish, title, text, ok)
        self.dash.ui.call(setattr, self.dash.panel.export_status, "content", text)

    def _finish(self, title: str, text: str, ok: bool) -> None:
        if self.handle is None:
            return
        h = self.handle
        h.title, h.body, h.loading, h.with_close_button = title, text, False, True
        h.color = None if ok else "red"
        h.auto_close_seconds = 8.0 if ok else None


_EXPORTING: set[int] = set()  # the tabs (viser client ids) whose export is being built
_EXPORTING_LOCK = threading.Lock()


def start_export(dash: Dashboard, client: viser.ClientHandle | None) -> threading.Thread | None:
    """Start one tab's export (see the module docstring); returns its thread. A tab that
    presses Export again while its own export is being built is told so, and gets one file
    (returns None)."""
    tab = -1 if client is None else client.client_id
    with _EXPORTING_LOCK:
        again = tab in _EXPORTING
        _EXPORTING.add(tab)
    if again:
        dash.panel.notices.tell(client, "info", "this tab's export is still being built: its file comes when it is ready")
        return None
    try:
        snapshot = dash.loop.export_snapshot()  # (now: what the tab sees when it presses the button)
        progress = ExportProgress(dash, client)
        thread = threading.Thread(target=_job, args=(dash, client, snapshot, progress, tab), name="kuka-lab-export",
                                  daemon=True)
        thread.start()
    except BaseException:
        with _EXPORTING_LOCK:
            _EXPORTING.discard(tab)
        raise
    return thread


def _job(dash: Dashboard, client: viser.ClientHandle | None, snapshot: Any, progress: ExportProgress,
         tab: int) -> None:
    try:
        _build_and_send(dash, client, snapshot, progress)
    finally:
        with _EXPORTING_LOCK:
            _EXPORTING.discard(tab)


def _build_and_send(dash: Dashboard, client: viser.ClientHandle | None, snapshot: Any,
                    progress: ExportProgress) -> None:
    folder = Path(tempfile.mkdtemp(prefix="kuka-lab-export-"))
    t0 = time.perf_counter()
    try:
        if not BUILD_SLOTS.acquire(blocking=False):
            progress.say("waiting for another tab's export to finish…")
            BUILD_SLOTS.acquire()
        try:
            path = folder / "export.zip"
            if snapshot is not None:
                rows, names = _from_stream(snapshot, path, progress)
            else:
                rows, names = _rerun(dash, path, progress)
        finally:
            BUILD_SLOTS.release()
        target = client if client is not None and client.client_id in dash.server.get_clients() else None
        if target is None:
            progress.finish("Export", "the browser that asked left before the export was ready", ok=False)
            return
        payload = path.read_bytes()
        stamp = time.strftime("%Y%m%d-%H%M%S")
        # save_immediately by keyword: the third positional parameter is chunk_size (True = 1-byte parts)
        dash.ui.call(functools.partial(target.send_file_download, f"kuka-lab-session-{stamp}.zip", payload,
                                       save_immediately=True))
        progress.finish("Exported", f"exported {len(payload) / 1e6:.1f} MB ({rows} rows, {', '.join(names)}) "
                                    f"in {time.perf_counter() - t0:.1f} s", ok=True)
    except Exception as exc:  # the tab says what happened; the server stays up
        dash.stats.errors.append(traceback.format_exc(limit=4))
        progress.finish("Export failed", f"export failed: {exc}", ok=False)
        dash.panel.notify("error", f"export failed: {exc}")
    finally:
        if snapshot is not None:
            snapshot.release()
        shutil.rmtree(folder, ignore_errors=True)


def _from_stream(snapshot: Any, path: Path, progress: ExportProgress) -> tuple[int, list[str]]:
    """The zip from the run's on-disk log at the snapshot (no re-run)."""
    from kuka_core.runner import RunResult
    from kuka_core.stream_export import zip_streamed_run

    progress.say("writing the last rows to disk…")
    cut = snapshot.cut.result(CUT_TIMEOUT_S)
    runner = snapshot.runner
    runner.log = cut.log()
    result = RunResult(runner, snapshot.wall_s)
    names = zip_streamed_run(result, cut, path, progress=lambda text: progress.say(f"writing {text}…"))
    return cut.rows, names


def _rerun(dash: Dashboard, path: Path, progress: ExportProgress) -> tuple[int, list[str]]:
    """The zip of a headless re-run of the session (no on-disk log to copy)."""
    from kuka_core.export import export_bundle
    from kuka_core.runner import Runner

    progress.say("re-running the session headlessly…")
    result = Runner(dash.loop.session_scenario()).run()
    files = export_bundle(result)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, data in files.items():
            zf.writestr(name, data)
    path.write_bytes(buf.getvalue())
    return len(result.log), list(files)


__all__ = ["BUILD_SLOTS", "ExportProgress", "start_export"]
