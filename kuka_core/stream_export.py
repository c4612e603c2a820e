"""The export of a run whose log was written to disk as it went (`log_stream`): a copy and
a zip, not a re-run.

`zip_streamed_run(result, cut, path)` writes the same six files as `export.export_bundle`
(session.json, log.csv, log.npz, run.json, report.html, replay.html) into one zip file:

- log.csv is the stream's compressed CSV, copied into the zip as it is (its raw deflate
  stream, CRC-32 and size were kept while it was written): the same text, byte for byte,
  as `export.log_csv` of the same rows, with no formatting at export time;
- log.npz is the `np.savez_compressed` format (at zlib level 1: `write_npz`) of the
  memory-mapped rows, written to a file beside the zip 16 MB at a time, then stored in the
  zip as it is (it is compressed already);
- run.json, report.html: from `result`, whose log is the cut's (`StreamCut.log`);
- replay.html: `replay_html.replay_html` at `replay_fps` frames per second of simulated time
  (`replay_fps_for`: 30, fewer for a run longer than `REPLAY_MAX_FRAMES` / 30 = 60 s, since
  each frame costs a few ms to record and the trail drawn so far is re-sent with it: 3 fps
  for a 10-minute run).

Memory: no file is held in memory whole. The peak is the metrics' temporaries, ≈ 110 B per
row (64 MB measured for 600 000 rows: ≈ 400 MB for an hour at 1 kHz), or replay.html's
130–260 MB (the meshes, a private viser server, ≤ `REPLAY_MAX_FRAMES` frames), whichever is
larger; the log's rows are read through memory maps (page cache, not the process's own
memory). `bench/bench_export.py` measures it.
"""

from __future__ import annotations

import json
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .export import REPLAY_FILE, run_files
from .log_stream import StreamCut
from .report import run_report
from .run_json import run_object
from .runner import RunResult
from .session import session_bytes

REPLAY_MAX_FRAMES = 1800  # frames of replay.html at most (1 min at 30 fps) [frames]
NPZ_LEVEL = 1  # zlib level of log.npz (see write_npz)
REPLAY_FPS = 30.0  # replay_html.FPS (not imported: that module imports viser's helpers lazily only)


def replay_fps_for(duration_s: float, max_frames: int = REPLAY_MAX_FRAMES) -> float:
    """Frames per second of simulated time for replay.html: 30, or max_frames / duration
    when that is fewer (a 10-minute run: 3 fps)."""
    return REPLAY_FPS if duration_s <= 0 else min(REPLAY_FPS, max_frames / duration_s)


class _Deflated:
    """Stands in for zipfile's compressor on a member whose bytes are deflated already."""

    def compress(self, data: bytes) -> bytes:
        return data

    def flush(self) -> bytes:
        return b""


def write_deflated_member(zf: zipfile.ZipFile, name: str, cut: StreamCut) -> None:
    """Add log.csv to `zf` from the cut's raw deflate stream, without recompressing it.

    zipfile has no public call for precompressed data, so the member is opened for
    writing with a pass-through compressor and given the text's CRC-32 and size before it
    closes (zipfile then writes them into the headers). Reading the member back checks
    that CRC against the decompressed text (`tests/test_log_stream.py`)."""
    info = zipfile.ZipInfo(name, date_time=time.localtime()[:6])
    info.compress_type = zipfile.ZIP_DEFLATED
    info.external_attr = 0o644 << 16
    with zf.open(info, "w", force_zip64=cut.csv_size > zipfile.ZIP64_LIMIT // 2) as w:
        w._compressor = _Deflated()  # type: ignore[attr-defined]
        cut.copy_csv(w)  # type: ignore[arg-type]
        w._file_size, w._crc = cut.csv_size, cut.csv_crc  # type: ignore[attr-defined]


def write_npz(path: Path, arrays: dict[str, np.ndarray], level: int = NPZ_LEVEL) -> None:
    """`np.savez_compressed`'s file (a zip of one .npy per array, read by `np.load`) at zlib
    `level` (numpy's call has no level: it takes 6, 3× slower on a log's doubles for ≈ 10 %
    less size); each array is written 16 MB at a time (numpy's write buffer), never whole."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=level) as zf:
        for name, a in arrays.items():
            with zf.open(f"{name}.npy", "w", force_zip64=True) as f:
                np.lib.format.write_array(f, np.asanyarray(a), allow_pickle=False)


def zip_streamed_run(result: RunResult, cut: StreamCut, path: str | Path, replay: bool = True,
                     replay_fps: float | None = None, progress: Callable[[str], None] | None = None) -> list[str]:
    """Write the run's files (see the module docstring) into the zip `path`; returns their
    names. `result.log` must be `cut.log()` (the rows the CSV holds). `progress(text)` is
    called before each file ("log.npz (2 of 6)")."""
    path = Path(path)
    names = list(run_files(replay))
    step = iter(range(1, len(names) + 1))

    def say(name: str) -> None:
        if progress is not None:
            progress(f"{name} ({next(step)} of {len(names)})")

    npz = path.with_name(path.name + ".npz.part")
    try:
        with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
            say("session.json")
            zf.writestr("session.json", session_bytes(result.runner))
            say("log.csv")
            write_deflated_member(zf, "log.csv", cut)
            say("log.npz")
            write_npz(npz, result.log.as_dict())
            zf.write(npz, "log.npz", compress_type=zipfile.ZIP_STORED)
            say("run.json")
            zf.writestr("run.json", json.dumps(run_object(result), indent=2, allow_nan=False).encode() + b"\n")
            say("report.html")
            zf.writestr("report.html", run_report(result, replay_link=REPLAY_FILE if replay else None))
            if replay:
                from .replay_html import replay_html

                say("replay.html")
                t = result.log.column("t")
                fps = replay_fps if replay_fps is not None else replay_fps_for(float(t[-1]) if len(t) else 0.0)
                title = f"kuka-lab replay — {run_object(result)['label']} on {result.scenario.robot}"
                zf.writestr(REPLAY_FILE, replay_html(result.scenario, result.log, title=title, fps=fps))
    finally:
        npz.unlink(missing_ok=True)
    return names


__all__ = ["REPLAY_MAX_FRAMES", "replay_fps_for", "write_deflated_member", "zip_streamed_run"]
