"""A run's log streamed to disk as it goes, for what nothing in the process can catch.

A user's code can end the process itself — `os._exit()`, a crash inside a C extension, the
out-of-memory killer — and then no handler runs and an in-memory log is gone. So while a run
with user code simulates with `--out DIR`, `PartialLog` appends each new block of rows to
`DIR/log.partial.npy` (every 0.5 s of simulated time, the CLI's progress step). After a
normal end (finished, stopped, diverged, Ctrl-C) the usual files are written and the
partial file is removed; after an abrupt one it stays, holding every row up to the last
block written before the exit:

    rows = np.load("DIR/log.partial.npy")        # a structured array, one record per tick
    rows["t"], rows["q"], rows["tau"], ...       # the fields of log.npz, same values

The file is a valid .npy at every moment: rows are appended first, then the header's row
count is rewritten in place (its length is fixed, padded for any count), so a stop between
the two leaves a header one block short, never one past the data.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from .log import LOG_VECTORS, Log

PARTIAL_NAME = "log.partial.npy"
_MAGIC = b"\x93NUMPY\x01\x00"  # .npy format version 1.0


def partial_dtype(log: Log) -> np.dtype:
    """One record per tick: t, q (n), dq, q_des, dq_des, tau, x (3), x_des, dx, dx_des, flags,
    the stability margin (log.npz's fields; a law's state is not kept here)."""
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = [("t", "<f8")]
    fields += [(k, "<f8", (log.n if isinstance(d, str) else d,)) for k, d in LOG_VECTORS.items()]
    return np.dtype([*fields, ("saturated", "?"), ("at_limit", "?"), ("margin", "<f8")])


class PartialLog:
    """Appends a headless `Log`'s new rows to `folder/log.partial.npy` on each `flush()`."""

    def __init__(self, log: Log, folder: str | Path) -> None:
        self.log = log
        self.dtype = partial_dtype(log)
        self.path = Path(folder) / PARTIAL_NAME
        self.path.parent.mkdir(parents=True, exist_ok=True)
        longest = self._header_text(10 ** 15)
        self._header_len = -(-(len(_MAGIC) + 2 + len(longest) + 1) // 64) * 64 - len(_MAGIC) - 2
        self._file = open(self.path, "wb")  # noqa: SIM115 — kept open for the whole run
        self.rows = 0
        self._write_header()

    def _header_text(self, rows: int) -> str:
        return repr({"descr": np.lib.format.dtype_to_descr(self.dtype), "fortran_order": False, "shape": (rows,)})

    def _write_header(self) -> None:
        text = self._header_text(self.rows).ljust(self._header_len - 1) + "\n"
        self._file.seek(0)
        self._file.write(_MAGIC + struct.pack("<H", self._header_len) + text.encode("latin1"))

    def flush(self) -> None:
        """Write the rows logged since the last flush (then the row count)."""
        log, start, end = self.log, self.rows, len(self.log)
        if end <= start:
            return
        block = np.empty(end - start, dtype=self.dtype)
        block["t"] = log.t[start:end]
        for k in LOG_VECTORS:
            block[k] = log.arrays[k][start:end]
        block["saturated"] = log.saturated[start:end]
        block["at_limit"] = log.at_limit[start:end]
        block["margin"] = log.margin_rows(start, end)
        self._file.seek(0, 2)
        self._file.write(block.tobytes())
        self._file.flush()  # into the OS: it survives the process (os._exit), not a power cut
        self.rows = end
        self._write_header()
        self._file.flush()

    def remove(self) -> None:
        """Close and delete the file (the run's own files replace it)."""
        self._file.close()
        self.path.unlink(missing_ok=True)

    def close(self) -> None:
        self._file.close()


__all__ = ["PARTIAL_NAME", "PartialLog", "partial_dtype"]
