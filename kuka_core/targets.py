"""IK targets files: `.npy` arrays (3×N or N×3) and text files with one `x,y,z` row per target.

Text files are read strictly, because a silently skipped or misread row is a wrong result
that looks right: every row is three finite numbers in metres separated by commas,
semicolons or whitespace (what `np.savetxt` writes). Blank lines and lines starting with
`#` are skipped; one header row is accepted only if it is literally `x,y,z` (any case).
Anything else is refused with a `TargetsError` whose message is one sentence naming the
file, the line and the offending value, e.g. ``t.csv line 1: 'O.7' is not a number``.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

ROW_HINT = "each row is three numbers x,y,z in metres"
MAX_POSITION_M = 10.0
"""|coordinate| bound for a position an arm is sent to [m] (goals and IK targets alike): the
arms reach about 1.3 m, so 700 is a unit typo (millimetres for metres), not a target."""


def far_coordinate(xyz: Iterable[float]) -> float | None:
    """The first coordinate of the position `xyz` [m] that is not finite or beyond
    ±MAX_POSITION_M, else None: the one rule for `run --goal`, scenario and session goals,
    `ik X Y Z` and targets files."""
    return next((float(v) for v in xyz if not abs(v) <= MAX_POSITION_M), None)  # (NaN fails ≤ too)


def far_sentence(value: float, what: str = "positions") -> str:
    """Why `value` (from `far_coordinate`) is refused, as the end of a sentence."""
    return (f"{value:g} m is not a position to send an arm to (each of x y z must be finite, within "
            f"±{MAX_POSITION_M:g} m; {what} are in metres)")
_HEADER = ("x", "y", "z")
_SEPARATORS = re.compile(r"[,;]")


class TargetsError(ValueError):
    """A targets file that cannot be used; the message is one line naming file, line and value."""


def _show(text: str, limit: int = 40) -> str:
    """A cell for an error message: quoted, control bytes escaped, long ones shortened."""
    return repr(text[:limit] + ("…" if len(text) > limit else ""))


def _cells(line: str) -> tuple[list[str], str | None]:
    """Split a row into cells; returns (cells, separator used or None for whitespace)."""
    if _SEPARATORS.search(line):
        sep = "," if "," in line else ";"
        return [c.strip() for c in _SEPARATORS.split(line)], sep
    return line.split(), None


def parse_targets_text(text: str, name: str) -> np.ndarray:
    """Targets (N, 3) from the text of a targets file called `name` (see the module docstring)."""
    rows: list[list[float]] = []
    seen_row = False  # a header is only possible before the first data row
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        cells, sep = _cells(line)
        where = f"{name} line {lineno}"
        if not seen_row and [c.lower() for c in cells] == list(_HEADER):
            seen_row = True
            continue
        seen_row = True
        if sep is not None and cells[-1] == "" and len(cells) > 1:
            raise TargetsError(f"{where} ends with a trailing {line[-1]!r} after {_show(line[:-1].rstrip())}; {ROW_HINT}, "
                               "with no separator at the end")
        for col, cell in enumerate(cells, start=1):
            if cell == "":
                raise TargetsError(f"{where}: value {col} is empty in {_show(line)}; {ROW_HINT}")
        values = []
        for cell in cells:
            try:
                v = float(cell)
            except ValueError:
                raise TargetsError(f"{where}: {_show(cell)} is not a number ({ROW_HINT}; a header row must be "
                                   "exactly x,y,z)") from None
            if not math.isfinite(v):
                raise TargetsError(f"{where}: {_show(cell)} is not a finite number; {ROW_HINT}")
            values.append(v)
        if len(values) != 3:
            raise TargetsError(f"{where} has {len(values)} value{'s' if len(values) != 1 else ''} "
                               f"({_show(line)}), expected 3: {ROW_HINT}")
        far = far_coordinate(values)
        if far is not None:
            raise TargetsError(f"{where}: {far_sentence(far, 'targets')}")
        rows.append(values)
    if not rows:
        raise TargetsError(f"{name} has no targets ({ROW_HINT})")
    return np.array(rows, dtype=float)


def _decode(data: bytes, name: str) -> str:
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        lineno = data[:exc.start].count(b"\n") + 1
        raise TargetsError(f"{name} line {lineno} is not UTF-8 text (byte 0x{data[exc.start]:02x}); "
                           f"a targets file is .npy or text with {ROW_HINT}") from None


NPY_MAGIC = b"\x93NUMPY"  # how every file np.save writes starts (the .npy format, NEP 1)
SAVE_HINT = "save the targets with np.save(path, np.array(targets, dtype=float))"


def _npy_kind(path: Path, name: str) -> None:
    """Refuse, by its first bytes, a `.npy` file that is not a NumPy array at all: a pickle,
    text, an empty file (np.load would call them all "pickled data"). A zip is let through:
    np.load reads it as an .npz archive, refused with its own sentence."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(NPY_MAGIC))
    except OSError:
        return  # np.load's own message below says why
    if head == NPY_MAGIC or head.startswith(b"PK"):
        return
    what = ("an empty file" if not head else "a Python pickle" if head[:1] == b"\x80" else
            "text" if all(32 <= b < 127 or b in b"\t\r\n" for b in head) else "not one")
    raise TargetsError(f"{name} is not a NumPy .npy file (it is {what}: a .npy starts with the bytes \\x93NUMPY); "
                       f"{SAVE_HINT}, or name a text file of x,y,z rows .csv")


def _from_npy(path: Path, name: str) -> np.ndarray:
    _npy_kind(path, name)
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as exc:  # noqa: BLE001 — numpy raises ValueError, OSError, EOFError… for a bad file
        if "allow_pickle" in str(exc):  # (a .npy header of dtype object: its data is pickled Python objects)
            raise TargetsError(f"{name} holds Python objects (an object array, stored pickled), not numbers; "
                               f"{SAVE_HINT}") from None
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise TargetsError(f"{name} is not a readable .npy array ({first})") from None
    if not isinstance(arr, np.ndarray):  # an .npz archive loads as a mapping
        raise TargetsError(f"{name} is an .npz archive, not a single .npy array of targets")
    if arr.dtype.kind not in "fiu":
        raise TargetsError(f"{name} holds {arr.dtype} values; targets must be real numbers (float or int)")
    arr = np.asarray(arr, dtype=float)
    if arr.shape == (3,):  # one target
        arr = arr[None, :]
    if arr.ndim != 2 or 3 not in arr.shape:
        raise TargetsError(f"{name}: targets must be 3×N or N×3, got shape {arr.shape}")
    if arr.shape[1] != 3:
        arr = arr.T
    if arr.shape[0] == 0:
        raise TargetsError(f"{name} has no targets (shape {arr.shape})")
    bad = np.where(~np.all(np.isfinite(arr), axis=1))[0]
    if bad.size:
        raise TargetsError(f"{name} target {int(bad[0]) + 1} is not finite: {arr[bad[0]].tolist()}")
    for k, target in enumerate(arr.tolist(), start=1):
        far = far_coordinate(target)
        if far is not None:
            raise TargetsError(f"{name} target {k}: {far_sentence(far, 'targets')}")
    return arr


def read_targets(path: str | Path) -> tuple[np.ndarray, list[str]]:
    """Read IK targets as an (N, 3) array [m] and notes for the user (e.g. how a 3×3 .npy was read).

    Raises TargetsError (one sentence) for a missing, unreadable or malformed file.
    """
    p = Path(path)
    name = str(path)
    if not p.exists():
        raise TargetsError(f"targets file not found: {name}")
    if not p.is_file():
        raise TargetsError(f"targets file {name} is not a regular file")
    notes: list[str] = []
    if p.suffix.lower() == ".npy":
        arr = _from_npy(p, name)
        if arr.shape == (3, 3):
            # 3×N and N×3 cannot be told apart here: say which reading was taken.
            notes.append(f"{name} is 3×3; read as 3 targets, one per row (save its transpose for one target "
                         "per column)")
        return arr, notes
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise TargetsError(f"cannot read targets file {name}: {exc.strerror or exc}") from None
    return parse_targets_text(_decode(data, name), name), notes


__all__ = ["MAX_POSITION_M", "TargetsError", "far_coordinate", "far_sentence", "parse_targets_text", "read_targets"]
