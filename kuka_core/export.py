"""A run's files — session.json, log.csv, log.npz, run.json, report.html, replay.html — in
memory or on disk.

`export_bundle(result)` builds them as bytes (the dashboard offers them as a download, see
`zip_bundle`); `write_run(result, out_dir)` writes them with `write_files`, which never
leaves a half-written file and changes nothing when it fails.

log.csv: a header row `t,q0,…,q{n-1},dq0,…,q_des0,…,dq_des0,…,tau0,…,x,y,z,x_des,y_des,z_des,
dx,dy,dz,dx_des,dy_des,dz_des,saturated,at_limit` (n joints of the robot; the documented header
then extra columns: state0… for a law with state, then `margin`, the stability margin
dt·λmax(M⁻¹(D_eff + (dt/2)·K_eff)) in force at that tick, `nan` where it is not computed),
one row per control tick: the state at t and the torque held over
[t, t + dt). Floats are written as Python's repr (the shortest text that reads back to the
same double), flags as 0/1, so the same run gives the same bytes.

run.json: the run's JSON object (`run_object`: metrics, how it ended, warnings), so an
opened run (`runs.open_run`) knows what its log cannot say (the stability margin, why it
stopped). replay.html: the motion in 3D, offline (`replay_html`); `replay=False` skips it
(it is the slow file: a few seconds for the 12 s course task).
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from .files import ExportError, check_out_dir, write_files, zip_bundle
from .log import LOG_VECTORS, Log
from .report import run_report
from .run_json import json_safe, run_object
from .runner import RunResult
from .session import session_bytes

RUN_FILES = ("session.json", "log.csv", "log.npz", "run.json", "report.html", "replay.html")
REPLAY_FILE = "replay.html"
_XYZ = ("x", "y", "z")
MARGIN_COLUMN = "margin"  # the stability margin at each tick (Log.mark_margin), the last column


def log_columns(n: int, n_state: int = 0, margin: bool = True) -> list[str]:
    """The CSV header for an arm with n joints: the fixed columns, then the extra ones — a
    law's state (state0…, after the flags) and the stability margin (`margin`, last; a log
    written before it existed has none: `margin=False`)."""
    cols = ["t"]
    for name in ("q", "dq", "q_des", "dq_des", "tau"):
        cols += [f"{name}{i}" for i in range(n)]
    cols += [*_XYZ, *(f"{a}_des" for a in _XYZ), *(f"d{a}" for a in _XYZ), *(f"d{a}_des" for a in _XYZ)]
    return cols + ["saturated", "at_limit"] + [f"state{i}" for i in range(n_state)] + ([MARGIN_COLUMN] if margin else [])


CSV_CHUNK_ROWS = 10_000  # rows formatted at a time (bounds the Python floats alive at once)
_FLAG_TEXT = ("0,0", "0,1", "1,0", "1,1")  # (saturated, at_limit) as 2·saturated + at_limit


def csv_rows(cols: dict[str, np.ndarray], n_state: int) -> str:
    """Rows of log.csv (no header) from a log's fields in time order (`Log.as_dict`, or a
    block of rows of the same fields: `log_stream` writes the file a block at a time).

    Each float is Python's repr (the shortest text that reads back to the same double), by
    `repr` of a list of rows, which formats every float in C (≈ 2.6× faster than a repr call
    per value, the same text), in chunks of `CSV_CHUNK_ROWS` rows."""
    n = len(cols["t"])
    pieces = []
    for start in range(0, n, CSV_CHUNK_ROWS):
        part = slice(start, min(n, start + CSV_CHUNK_ROWS))
        floats = np.column_stack([cols["t"][part], *(cols[k][part] for k in LOG_VECTORS)])
        extra = np.column_stack([*([cols["state"][part]] if n_state else []), cols["margin"][part]])
        a = repr(floats.tolist())[2:-2].replace(", ", ",").split("],[")  # "[[r0], [r1]]" → "r0", "r1"
        b = repr(extra.tolist())[2:-2].replace(", ", ",").split("],[")
        flags = (2 * np.asarray(cols["saturated"][part], dtype=np.int8)
                 + np.asarray(cols["at_limit"][part], dtype=np.int8)).tolist()
        pieces.append("".join(f"{x},{_FLAG_TEXT[f]},{y}\n" for x, f, y in zip(a, flags, b, strict=True)))
    return "".join(pieces)


def log_csv(log: Log) -> bytes:
    """The log as CSV text (see the module docstring)."""
    header = ",".join(log_columns(log.n, log.n_state)) + "\n"
    return (header + csv_rows(log.as_dict(), log.n_state)).encode()


def log_npz(log: Log) -> bytes:
    """The log as a compressed .npz: one array per field (t (N,), q (N, n), …, x (N, 3), flags)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **log.as_dict())  # type: ignore[arg-type]  # (numpy's stub types **kwds as bool)
    return buf.getvalue()


def export_bundle(result: RunResult, replay: bool = True) -> dict[str, bytes]:
    """The files of a run, by name, as bytes (`RUN_FILES`; without replay.html if not `replay`)."""
    files = {"session.json": session_bytes(result.runner), "log.csv": log_csv(result.log),
             "log.npz": log_npz(result.log),
             "run.json": json.dumps(run_object(result), indent=2, allow_nan=False).encode() + b"\n",
             "report.html": run_report(result, replay_link=REPLAY_FILE if replay else None).encode()}
    if replay:
        from .replay_html import replay_html

        files[REPLAY_FILE] = replay_html(result.scenario, result.log, title=_title(result)).encode()
    return files


def run_files(replay: bool = True) -> tuple[str, ...]:
    """The names `export_bundle` writes."""
    return RUN_FILES if replay else tuple(n for n in RUN_FILES if n != REPLAY_FILE)


def _title(result: RunResult) -> str:
    return f"kuka-lab replay — {run_object(result)['label']} on {result.scenario.robot}"


def write_run(result: RunResult, out_dir: str | Path, replay: bool = True) -> list[Path]:
    """Write the run's files (`export_bundle`) into `out_dir` (made if missing)."""
    check_out_dir(out_dir)
    return write_files(export_bundle(result, replay), out_dir)


__all__ = [
    "MARGIN_COLUMN",
    "REPLAY_FILE",
    "RUN_FILES",
    "ExportError",
    "check_out_dir",
    "csv_rows",
    "export_bundle",
    "json_safe",
    "log_columns",
    "log_csv",
    "log_npz",
    "run_files",
    "run_object",
    "write_files",
    "write_run",
    "zip_bundle",
]
