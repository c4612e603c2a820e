"""A run's log written to disk as it goes, so that exporting it is a copy, not a re-run.

The dashboard keeps only a ring buffer in memory (the plots' window, `Log(ring=True)`); every
row it logs is also handed to a `LogStream`, whose writer thread appends it to a folder:

    FOLDER/t.npy, q.npy, dq.npy, …, saturated.npy, at_limit.npy, [state.npy], margin.npy
        one append-only .npy per log field (raw rows; the header's row count is rewritten
        at each cut), memory-mapped when read back (`StreamCut.log`)
    FOLDER/log.csv.deflate
        log.csv itself (`export.csv_rows`: the same text as `export.log_csv`, byte for byte),
        formatted a block at a time and compressed as it goes into one raw deflate stream,
        with its CRC-32 and length kept, so an export puts it into the zip as it is

`cut()` marks a point in the stream (the rows handed over so far): the writer finishes
what came before it, then makes a finished copy of the deflate stream's state there
(`zlib`'s `Compress.copy()`, so the live stream goes on) and reports the row count. An
export reads the cut's rows while the run goes on appending.

Memory: the writer's queue holds at most `MAX_QUEUED_ROWS` rows (`put` blocks past that:
at "as fast as possible" the simulation then runs at the writer's pace), about
50 000 × 400 B = 20 MB for the iiwa14; nothing else grows with the run. Disk: about
(1 + 5n + 14 + n_state) · 8 B per row in the .npy files (≈ 400 B for the iiwa14: 1.4 GB
for an hour at 1 kHz) plus the compressed CSV (≈ 950 B of text per row, deflated ≈ 2.2×).
CPU (the writer thread, measured on the iiwa14): formatting a row of log.csv ≈ 36 µs, deflating
it ≈ 11 µs, so ≈ 5 % of a core at 1 kHz (40 % at dt = 0.125 ms, the shortest period the
dashboard's ring is sized for).
"""

from __future__ import annotations

import queue
import shutil
import struct
import threading
import zlib
from concurrent.futures import Future
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from .errors import KukaLabError
from .export import csv_rows, log_columns
from .log import LOG_VECTORS, Log, margin_marks

MAX_QUEUED_ROWS = 50_000  # rows waiting for the writer before `put` blocks [rows]
CSV_BLOCK_ROWS = 500  # rows formatted per piece of CSV text (the writer yields the GIL between rows)
CSV_LEVEL = 1  # zlib level of log.csv.deflate: 11 µs a row, 2.16× smaller (level 6: 70 µs, 2.36×)
CSV_NAME = "log.csv.deflate"
_MAGIC = b"\x93NUMPY\x01\x00"  # .npy format version 1.0


class LogStreamError(KukaLabError):
    """The on-disk log cannot be written or read (the message says why)."""


def stream_fields(n: int, n_state: int) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    """The fields of the on-disk log: name → (dtype, shape of one row), `Log.as_dict`'s order."""
    fields: dict[str, tuple[np.dtype, tuple[int, ...]]] = {"t": (np.dtype("<f8"), ())}
    for k, d in LOG_VECTORS.items():
        fields[k] = (np.dtype("<f8"), (n if isinstance(d, str) else d,))
    if n_state:
        fields["state"] = (np.dtype("<f8"), (n_state,))
    fields["saturated"] = (np.dtype("?"), ())
    fields["at_limit"] = (np.dtype("?"), ())
    fields["margin"] = (np.dtype("<f8"), ())
    return fields


class _AppendNpy:
    """One .npy file that grows by rows: its header has a fixed length (padded for any row
    count, as `partial_log.PartialLog`'s) and is rewritten with the count at `sync`."""

    def __init__(self, path: Path, dtype: np.dtype, row_shape: tuple[int, ...]) -> None:
        self.path, self.dtype, self.row_shape = path, dtype, row_shape
        self.header_len = -(-(len(_MAGIC) + 2 + len(self._text(10 ** 15)) + 1) // 64) * 64
        self.rows = 0
        self._file: BinaryIO = open(path, "wb")  # noqa: SIM115 — open for the whole run
        self._write_header()

    def _text(self, rows: int) -> str:
        descr = np.lib.format.dtype_to_descr(self.dtype)
        return repr({"descr": descr, "fortran_order": False, "shape": (rows, *self.row_shape)})

    def _write_header(self) -> None:
        pad = self.header_len - len(_MAGIC) - 2
        text = self._text(self.rows).ljust(pad - 1) + "\n"
        self._file.seek(0)
        self._file.write(_MAGIC + struct.pack("<H", pad) + text.encode("latin1"))
        self._file.seek(0, 2)

    def append(self, rows: np.ndarray) -> None:
        self._file.write(np.ascontiguousarray(rows, dtype=self.dtype).tobytes())
        self.rows += len(rows)

    def sync(self) -> None:
        """The header's row count up to date and everything handed to the OS."""
        self._write_header()
        self._file.flush()

    def close(self) -> None:
        self._file.close()

    def read(self, rows: int) -> np.ndarray:
        """The first `rows` rows, memory-mapped read-only (a zero-row array for none)."""
        if rows == 0:
            return np.zeros((0, *self.row_shape), dtype=self.dtype)
        return np.memmap(self.path, dtype=self.dtype, mode="r", offset=self.header_len, shape=(rows, *self.row_shape))


@dataclass(frozen=True)
class StreamCut:
    """The stream at a cut: its first `rows` rows, and log.csv up to them as a finished raw
    deflate stream (`csv_deflated` bytes of the file, then `csv_tail`; CRC-32 `csv_crc` and
    `csv_size` bytes of text, for the zip's header)."""

    folder: Path
    n: int
    n_state: int
    rows: int
    csv_deflated: int
    csv_tail: bytes
    csv_crc: int
    csv_size: int

    def arrays(self) -> dict[str, np.ndarray]:
        """The cut's fields, memory-mapped (`Log.as_dict`'s names and order)."""
        out = {}
        for name, (dtype, shape) in stream_fields(self.n, self.n_state).items():
            f = _AppendNpy.__new__(_AppendNpy)  # (a reader: only the layout, no file opened for writing)
            f.path, f.dtype, f.row_shape = self.folder / f"{name}.npy", dtype, shape
            f.header_len = -(-(len(_MAGIC) + 2 + len(f._text(10 ** 15)) + 1) // 64) * 64
            out[name] = f.read(self.rows)
        return out

    def log(self) -> Log:
        """The cut as a `Log` over the memory-mapped files (nothing is copied into memory;
        the margin column becomes its marks again)."""
        a = self.arrays()
        vectors = {k: a[k] for k in (*LOG_VECTORS, *(["state"] if self.n_state else []))}
        return Log.over(self.n, a["t"], vectors, a["saturated"], a["at_limit"], margin_marks(a["margin"]))

    def copy_csv(self, out: BinaryIO, size: int = 1 << 20) -> None:
        """Write the finished deflate stream of log.csv (the file's bytes up to the cut, then
        the tail) into `out`, `size` bytes at a time."""
        left = self.csv_deflated
        with open(self.folder / CSV_NAME, "rb") as f:
            while left > 0:
                chunk = f.read(min(size, left))
                if not chunk:
                    raise LogStreamError(f"{self.folder / CSV_NAME} is shorter than its cut ({left} bytes missing)")
                out.write(chunk)
                left -= len(chunk)
        out.write(self.csv_tail)


_CUT = object()  # (a cut request in the queue, with its Future)


class LogStream:
    """Appends a run's rows to `folder` on a writer thread (see the module docstring).

    `put(block)` from the thread that logs (a dict of one block of rows: `Log.as_dict`'s
    fields for those rows); `cut()` → a Future of the `StreamCut` at that point; `close()`
    stops the writer; `remove()` deletes the folder too. A write error (a full disk) is kept
    in `error` and stops the stream; later cuts fail with it."""

    def __init__(self, folder: str | Path, n: int, n_state: int = 0) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.n, self.n_state = int(n), int(n_state)
        self.fields = stream_fields(self.n, self.n_state)
        self._files = {k: _AppendNpy(self.folder / f"{k}.npy", d, s) for k, (d, s) in self.fields.items()}
        self._csv: BinaryIO = open(self.folder / CSV_NAME, "wb")  # noqa: SIM115 — open for the whole run
        self._deflate = zlib.compressobj(CSV_LEVEL, zlib.DEFLATED, -15)  # raw deflate: what a zip member holds
        self.csv_crc, self.csv_size, self.csv_deflated = 0, 0, 0
        self._csv_text(",".join(log_columns(self.n, self.n_state)) + "\n")
        self.rows = 0  # rows written
        self.queued_rows = 0  # rows handed over (written or waiting)
        self._consumed = 0  # rows the writer is done with (written, or dropped after an error)
        self._holders, self._retired, self._removed = 0, False, False  # exports reading the files; run over; deleted
        self.error: str | None = None
        self._queue: queue.Queue[tuple[object, object]] = queue.Queue()
        self._room = threading.Condition()
        self._closed = False
        self._thread = threading.Thread(target=self._write_loop, name="kuka-lab-log-stream", daemon=True)
        self._thread.start()

    # -- the logging thread -----------------------------------------------------------------
    def put(self, block: dict[str, np.ndarray]) -> None:
        """Hand over a block of rows (arrays the stream may keep: copies); blocks past
        `MAX_QUEUED_ROWS` waiting rows wait for room."""
        rows = len(block["t"])
        if rows == 0 or self._closed:
            return
        with self._room:
            while (self.queued_rows - self._consumed + rows > MAX_QUEUED_ROWS and rows < MAX_QUEUED_ROWS
                   and self._thread.is_alive()):
                self._room.wait(0.1)
            self.queued_rows += rows
        self._queue.put((block, None))

    def cut(self) -> Future[StreamCut]:
        """The stream at this point (every row handed over before the call), once written."""
        done: Future[StreamCut] = Future()
        if self.error is not None or self._closed:
            done.set_exception(LogStreamError(self.error or "the run's on-disk log is closed"))
        else:
            self._queue.put((_CUT, done))
        return done

    def close(self, timeout: float = 30.0) -> None:
        """Write what is queued, then stop the writer and close the files."""
        if self._closed:
            return
        self._closed = True
        self._queue.put((None, None))
        self._thread.join(timeout)

    def hold(self) -> None:
        """An export reads this stream's files: `retire` leaves them until `release`."""
        with self._room:
            self._holders += 1

    def release(self) -> None:
        """The export is done with the files (see `hold`)."""
        with self._room:
            self._holders -= 1
        self._remove_if_unused()

    def retire(self) -> None:
        """The run is over (replaced, or the dashboard stops): the writer finishes what is
        queued and stops (this call does not wait for it), and the folder is deleted once
        the writer has stopped and no export holds it."""
        with self._room:
            self._retired = True
        self.close(timeout=0.0)
        self._remove_if_unused()

    def _remove_if_unused(self) -> None:
        with self._room:
            gone = self._retired and self._holders == 0 and not self._thread.is_alive() and not self._removed
            self._removed = self._removed or gone
        if gone:
            shutil.rmtree(self.folder, ignore_errors=True)

    def remove(self) -> None:
        """Close (waiting for the writer), then delete the folder now."""
        self.close()
        with self._room:
            self._removed = True
        shutil.rmtree(self.folder, ignore_errors=True)

    # -- the writer thread ------------------------------------------------------------------
    def _write_loop(self) -> None:
        while True:
            item, arg = self._queue.get()
            if item is None:
                break
            try:
                if item is _CUT:
                    assert isinstance(arg, Future)
                    self._cut(arg)
                elif self.error is None:
                    assert isinstance(item, dict)
                    self._write(item)
            except Exception as exc:  # noqa: BLE001 — a full disk (OSError) or a bug: the next cut says it, no hang
                self.error = f"the run's on-disk log in {self.folder} failed: {exc}"
                if isinstance(arg, Future) and not arg.done():
                    arg.set_exception(LogStreamError(self.error))
            finally:
                if isinstance(item, dict):  # (written or dropped: its room is free again)
                    with self._room:
                        self._consumed += len(item["t"])
                        self._room.notify_all()
        for f in self._files.values():
            f.sync()
            f.close()
        self._csv.close()
        threading.Thread(target=self._after_writer, daemon=True).start()

    def _after_writer(self) -> None:
        self._thread.join()  # (the writer is ending: is_alive must be False before the check)
        self._remove_if_unused()

    def _write(self, block: dict[str, np.ndarray]) -> None:
        for name, f in self._files.items():
            f.append(block[name])
        k = len(block["t"])
        for start in range(0, k, CSV_BLOCK_ROWS):
            piece = {name: a[start:start + CSV_BLOCK_ROWS] for name, a in block.items()}
            self._csv_text(csv_rows(piece, self.n_state))
        self.rows += k

    def _csv_text(self, text: str) -> None:
        data = text.encode()
        self.csv_crc = zlib.crc32(data, self.csv_crc)
        self.csv_size += len(data)
        out = self._deflate.compress(data)
        self._csv.write(out)
        self.csv_deflated += len(out)

    def _cut(self, done: Future[StreamCut]) -> None:
        if self.error is not None:
            done.set_exception(LogStreamError(self.error))
            return
        for f in self._files.values():
            f.sync()
        self._csv.flush()
        tail = self._deflate.copy().flush(zlib.Z_FINISH)  # a finished stream here; the live one goes on
        done.set_result(StreamCut(self.folder, self.n, self.n_state, self.rows, self.csv_deflated, tail,
                                  self.csv_crc, self.csv_size))


def block_of(log: Log, start: int, stop: int) -> dict[str, np.ndarray]:
    """Rows start … stop − 1 (absolute tick counts) of a log — a ring's too, while they are
    still in it — as copies, in `LogStream.put`'s form."""
    if stop - start > log.capacity or start < log.count - len(log):
        raise LogStreamError(f"rows {start}…{stop - 1} are no longer in the log's ring (it holds the last "
                             f"{log.capacity}); the on-disk log fell behind")
    idx = np.arange(start, stop) % log.capacity if log.ring else np.arange(start, stop)
    out = {"t": log.t[idx]}
    out.update({k: a[idx] for k, a in log.arrays.items()})
    out["saturated"], out["at_limit"] = log.saturated[idx], log.at_limit[idx]
    out["margin"] = log.margin_rows(start, stop)
    return out


__all__ = ["CSV_NAME", "MAX_QUEUED_ROWS", "LogStream", "LogStreamError", "StreamCut", "block_of", "stream_fields"]
