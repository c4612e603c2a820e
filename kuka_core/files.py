"""Files on disk, written atomically: a set of files lands whole or not at all.

The bottom layer of kuka-lab's I/O (files → session → report → bundle): `write_files`
never leaves a half-written file and changes nothing when it fails (a staging folder, then
renames, rolled back on error); `check_out_dir` says before a run whether the files could be
written; `zip_bundle` packs files reproducibly.
"""

from __future__ import annotations

import io
import os
import shutil
import tempfile
import zipfile
from collections.abc import Iterable, Mapping
from pathlib import Path

from .errors import KukaLabError


class ExportError(KukaLabError, OSError):
    """The output folder cannot be created or written; nothing was changed."""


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


def check_out_dir(out_dir: str | Path, names: Iterable[str] = ()) -> None:
    """Raise ExportError now if `out_dir`, or the files `names` in it, clearly cannot be
    written — before a long run, so that nothing computed is lost to a foreseeable failure.

    Checks: `out_dir` is (or can be made as) a folder we may write in; no `name` is taken by
    a folder, and no folder a name needs is taken by a file. What cannot be foreseen (a full
    disk, a change while the run goes on) is still caught, and rolled back, by `write_files`.
    """
    out = Path(out_dir)
    _check_links_and_lengths(out, names)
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


def _check_links_and_lengths(out: Path, names: Iterable[str]) -> None:
    """ExportError for what only fails when the files are written: a dangling symbolic link on
    the way to `out` (mkdir there fails), a name longer than the file system allows (NAME_MAX
    bytes per name, PATH_MAX per path: 255 and 4096 on Linux)."""
    p = Path(os.path.abspath(out))
    ancestor = p  # the nearest folder that exists (os.path.lexists never raises for a long name)
    while not os.path.lexists(ancestor) and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    try:
        name_max, path_max = os.pathconf(ancestor, "PC_NAME_MAX"), os.pathconf(ancestor, "PC_PATH_MAX")
    except (OSError, ValueError, AttributeError):  # (no pathconf: Windows) the usual limits
        name_max, path_max = 255, 4096
    for rel in ["", *names]:
        path = p / rel if rel else p
        for part in path.parts:
            if len(os.fsencode(part)) > name_max:
                raise ExportError(f"cannot write to {_short(out)}: the name {part[:24]!r}… is "
                                  f"{len(os.fsencode(part))} bytes long, more than the {name_max} this file system "
                                  "allows")
        if len(os.fsencode(str(path))) >= path_max:
            raise ExportError(f"cannot write to {_short(out)}: the path of {rel or 'the folder'} is "
                              f"{len(os.fsencode(str(path)))} bytes long, more than the {path_max} this system "
                              "allows")
    for link in [p, *p.parents]:
        if link.is_symlink() and not link.exists():
            raise ExportError(f"cannot write to {out}: {link} is a symbolic link to {os.readlink(link)}, which "
                              "does not exist")


def _short(path: Path, limit: int = 60) -> str:
    """A path for a message, its middle elided when it is long."""
    text = str(path)
    return text if len(text) <= limit else f"{text[:limit // 2]}…{text[-limit // 2:]}"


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
        for rel, data in zip(names, files.values(), strict=True):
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



__all__ = ["ExportError", "check_out_dir", "write_files", "zip_bundle"]
