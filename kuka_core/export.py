"""A run's files — session.json, log.csv, log.npz, report.html — in memory or on disk.

`export_bundle(result)` builds them as bytes (the dashboard offers them as a download, see
`zip_bundle`); `write_run(result, out_dir)` writes them with `write_files`, which never
leaves a half-written file and changes nothing when it fails.

log.csv: a header row `t,q0,…,q{n-1},dq0,…,q_des0,…,dq_des0,…,tau0,…,x,y,z,x_des,y_des,z_des,
dx,dy,dz,dx_des,dy_des,dz_des,saturated,at_limit` (n joints of the robot; DESIGN.md's header
then extra columns), one row per control tick: the state at t and the torque held over
[t, t + dt). Floats are written as Python's repr (the shortest text that reads back to the
same double), flags as 0/1, so the same run gives the same bytes.
"""

from __future__ import annotations

import io
import math
import os
import shutil
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from .log import LOG_VECTORS, Log
from .runner import RunResult
from .session import scenario_label, session_bytes

RUN_FILES = ("session.json", "log.csv", "log.npz", "report.html")
_XYZ = ("x", "y", "z")


class ExportError(OSError):
    """The output folder cannot be created or written; nothing was changed."""


def log_columns(n: int) -> list[str]:
    """The CSV header for an arm with n joints."""
    cols = ["t"]
    for name in ("q", "dq", "q_des", "dq_des", "tau"):
        cols += [f"{name}{i}" for i in range(n)]
    cols += [*_XYZ, *(f"{a}_des" for a in _XYZ), *(f"d{a}" for a in _XYZ), *(f"d{a}_des" for a in _XYZ)]
    return cols + ["saturated", "at_limit"]


def log_csv(log: Log) -> bytes:
    """The log as CSV text (see the module docstring)."""
    cols = log.as_dict()
    floats = np.column_stack([cols["t"], *(cols[k] for k in LOG_VECTORS)])
    flags = np.column_stack([cols["saturated"], cols["at_limit"]]).astype(np.int8)
    out = io.StringIO()
    out.write(",".join(log_columns(log.n)) + "\n")
    for row, (sat, lim) in zip(floats.tolist(), flags.tolist()):
        out.write(",".join(map(repr, row)))
        out.write(f",{sat},{lim}\n")
    return out.getvalue().encode()


def log_npz(log: Log) -> bytes:
    """The log as a compressed .npz: one array per field (t (N,), q (N, n), …, x (N, 3), flags)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **log.as_dict())
    return buf.getvalue()


def run_object(result: RunResult) -> dict[str, Any]:
    """The CLI's run object: `RunResult.to_json()` plus a "label" (see `scenario_label`),
    with non-finite numbers as null so it is always valid JSON."""
    obj = {"label": scenario_label(result.scenario), **result.to_json()}
    return json_safe(obj)


def json_safe(value: Any) -> Any:
    """Replace NaN/±inf floats (anywhere in dicts/lists) by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def export_bundle(result: RunResult) -> dict[str, bytes]:
    """The four files of a run, by name, as bytes."""
    from .report import run_report

    return {"session.json": session_bytes(result.runner), "log.csv": log_csv(result.log),
            "log.npz": log_npz(result.log), "report.html": run_report(result).encode()}


def zip_bundle(files: Mapping[str, bytes], folder: str = "") -> bytes:
    """A .zip of `files` (names may contain '/'), under `folder/` if given. Entries carry a
    fixed timestamp, so the same files give the same archive."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name, data in files.items():
            info = zipfile.ZipInfo(f"{folder}/{name}" if folder else name, date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, data)
    return buf.getvalue()


def write_run(result: RunResult, out_dir: str | Path) -> list[Path]:
    """Write session.json, log.csv, log.npz and report.html into `out_dir` (made if missing)."""
    check_out_dir(out_dir)
    return write_files(export_bundle(result), out_dir)


def check_out_dir(out_dir: str | Path, names: Iterable[str] = ()) -> None:
    """Raise ExportError now if `out_dir`, or the files `names` in it, clearly cannot be
    written — before a long run, so that nothing computed is lost to a foreseeable failure.

    Checks: `out_dir` is (or can be made as) a folder we may write in; no `name` is taken by
    a folder, and no folder a name needs is taken by a file. What cannot be foreseen (a full
    disk, a change while the run goes on) is still caught, and rolled back, by `write_files`.
    """
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"cannot write to {out}: it exists and is not a directory")
    ancestor = _existing_ancestor(out)
    if not ancestor.is_dir():
        raise ExportError(f"cannot create {out}: {ancestor} is a file, not a directory")
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise ExportError(f"cannot write to {out}: no write permission in {ancestor}")
    for name in names:
        rel = Path(name)
        if rel.is_absolute() or ".." in rel.parts:
            raise ExportError(f"refusing to write {rel} outside {out}")
        target = out / rel
        if target.is_dir():
            raise ExportError(f"cannot write {target}: a directory is in the way")
        for parent in list(rel.parents)[:-1]:  # the subfolders the name needs, e.g. pd/ of pd/log.csv
            if (out / parent).exists() and not (out / parent).is_dir():
                raise ExportError(f"cannot write {target}: {out / parent} is a file, not a directory")
        existing = target if target.exists() else _existing_ancestor(target.parent)
        if target.exists() and not os.access(target.parent, os.W_OK | os.X_OK):
            raise ExportError(f"cannot replace {target}: no write permission in {target.parent}")
        if not target.exists() and existing.is_dir() and not os.access(existing, os.W_OK | os.X_OK):
            raise ExportError(f"cannot write {target}: no write permission in {existing}")


def write_files(files: Mapping[str, bytes], out_dir: str | Path) -> list[Path]:
    """Write `files` (relative names, '/' for subfolders) into `out_dir`, all or nothing.

    Everything is first written (and fsynced) into a staging folder inside `out_dir`, then
    each file is renamed over its target (an atomic rename on the same filesystem). If any
    step fails, the targets that were already replaced get their old content back, folders
    this call created are removed, and ExportError says why. Returns the written paths.
    """
    out = Path(out_dir)
    check_out_dir(out, files)
    names = [Path(n) for n in files]
    created: list[Path] = []
    stage: Path | None = None
    done: list[tuple[Path, Path | None]] = []  # (target, backup of its old content or None)
    try:
        _make_dirs(out, created)
        stage = Path(tempfile.mkdtemp(prefix=".kuka-lab-export-", dir=out))
        for rel, data in zip(names, files.values()):
            tmp = stage / "new" / rel
            tmp.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
        for rel in names:
            target = out / rel
            _make_dirs(target.parent, created)
            backup = None
            if target.exists():
                backup = stage / "old" / rel
                backup.parent.mkdir(parents=True, exist_ok=True)
                _keep_copy(target, backup)
            done.append((target, backup))
            os.replace(stage / "new" / rel, target)
    except OSError as exc:
        _roll_back(done, created)
        detail = exc.strerror or str(exc)
        # A failed rename names source and target: the target is the file the user asked for.
        failed = getattr(exc, "filename2", None) or getattr(exc, "filename", None)
        where = f" ({_target_of(failed, stage, out)})" if failed else ""
        raise ExportError(f"cannot write to {out}: {detail}{where}; nothing was changed") from None
    except BaseException:  # Ctrl-C (or another exit) half way: the same all-or-nothing
        _roll_back(done, created)
        raise
    finally:
        if stage is not None:
            shutil.rmtree(stage, ignore_errors=True)
    return [out / rel for rel in names]


def _target_of(filename: str, stage: Path | None, out: Path) -> str:
    """The file a user asked for, for an error naming a staging path (.kuka-lab-export-…/new/x → out/x)."""
    path = Path(filename)
    if stage is not None:
        for sub in ("new", "old"):
            try:
                return str(out / path.relative_to(stage / sub))
            except ValueError:
                pass
    return str(path)


def _keep_copy(src: Path, dst: Path) -> None:
    """A hard link to the old file (instant), or a copy where links are not supported."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _roll_back(done: list[tuple[Path, Path | None]], created: list[Path]) -> None:
    for target, backup in reversed(done):
        try:
            if backup is not None:
                os.replace(backup, target)
            else:
                target.unlink(missing_ok=True)
        except OSError:
            pass
    for d in reversed(created):
        shutil.rmtree(d, ignore_errors=True)


def _existing_ancestor(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _make_dirs(path: Path, created: list[Path]) -> None:
    """mkdir -p that appends each folder it creates to `created` (outermost first)."""
    missing = []
    p = path.absolute()
    while not p.exists():
        missing.append(p)
        p = p.parent
    for d in reversed(missing):
        d.mkdir()
        created.append(d)


__all__ = ["ExportError", "RUN_FILES", "check_out_dir", "export_bundle", "json_safe", "log_columns", "log_csv",
           "log_npz", "run_object", "write_files", "write_run", "zip_bundle"]
