"""A sweep's results folder: the study it belongs to, the journal, one session per run.

    DIR/study.json          the study (format "kuka-lab-sweep"), written before the first run
    DIR/journal.jsonl       one JSON row per finished run, appended as each run ends
    DIR/runs/<id>/session.json   each run's session: `kuka-lab run --session` re-runs it bit for bit
    DIR/results.parquet, DIR/results.csv, DIR/report.html   compacted from the journal (`table.py`)

The journal is what makes a sweep lossless and resumable: a run is recorded only once it has
ended (its session.json is in place first), so a sweep killed at any instant has lost at most
the runs in flight, and a half-written last line (the kill fell inside a write) is dropped
when the folder is opened again. The same command run again skips every run id in the journal.
A killed sweep loses no line it wrote (the OS holds it); the journal is also fsync'd at most
`SYNC_EVERY_S` after a line (and when the sweep ends), so a power cut or an OS crash loses at
most the runs of that last interval. (An fsync per run cost the sweep's process ~1 ms of CPU
per run, mostly the file system's journal commit, taken from the workers on a machine with as
many workers as cores.)
One sweep writes to a folder at a time: it holds an exclusive lock on the journal (flock)
while it runs, and a second one is refused in one sentence.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import time

try:
    import fcntl
except ImportError:  # (Windows: no lock, one sweep per folder is then the user's to keep)
    fcntl = None  # type: ignore[assignment]
from pathlib import Path
from typing import Any

import msgspec

from ..files import ExportError, check_out_dir
from .errors import SweepError
from .study import Study

FORMAT = "kuka-lab-sweep"
VERSION = 1
STUDY, JOURNAL, RUNS = "study.json", "journal.jsonl", "runs"
RESULT_FILES = ("results.parquet", "results.csv", "report.html")
SYNC_EVERY_S = 0.5  # the journal's fsync interval [s]: what a power cut may lose at most


class StudyFile(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """DIR/study.json: which study the folder holds (its id) and the study itself."""

    format: str = FORMAT
    version: int = VERSION
    study_id: str
    runs: int
    study: Study


class ResultsFolder:
    """An open results folder for one study (made if missing); refuses a folder that holds
    another study's results, or one it cannot write, with one sentence and nothing changed."""

    def __init__(self, path: str | Path, study: Study, runs: int) -> None:
        self.path = Path(path)
        self.study_id = study.study_id()
        try:
            check_out_dir(self.path, [STUDY, JOURNAL, *RESULT_FILES, f"{RUNS}/x/session.json"])
        except ExportError as exc:
            raise SweepError(str(exc)) from None
        self._study = StudyFile(study_id=self.study_id, runs=runs, study=study)
        self._check_owner()
        self._fd: int | None = None
        self._synced = 0.0  # time.monotonic() of the journal's last fsync

    def _check_owner(self) -> None:
        study_file = self.path / STUDY
        if study_file.exists():
            try:
                other = msgspec.json.decode(study_file.read_bytes())
            except (OSError, msgspec.DecodeError) as exc:
                raise SweepError(f"{study_file} is not a sweep's study file ({exc}); give another --out") from None
            if not isinstance(other, dict) or other.get("format") != FORMAT:
                raise SweepError(f"{study_file} is not a kuka-lab sweep's study file; give another --out")
            if other.get("study_id") != self.study_id:
                differs = what_differs(other.get("study"), self._study.study)
                raise SweepError(f"{self.path} holds the results of another study (id {other.get('study_id')}, "
                                 f"{other.get('runs')} runs{': ' + differs if differs else ''}); give another "
                                 f"--out, or delete that folder to start over")
            return
        found = [n for n in (JOURNAL, *RESULT_FILES) if (self.path / n).exists()]
        if found:
            raise SweepError(f"{self.path / found[0]} is there without {STUDY}: results of another study or "
                             f"an older kuka-lab; give another --out")

    # -- writing -------------------------------------------------------------------------
    def open(self) -> None:
        """Make the folder, write study.json (first time), and open the journal for appending,
        dropping a half-written last line left by a killed sweep."""
        try:
            self.path.mkdir(parents=True, exist_ok=True)
            (self.path / RUNS).mkdir(exist_ok=True)
            if not (self.path / STUDY).exists():
                write_atomic(self.path / STUDY, msgspec.json.format(msgspec.json.encode(self._study), indent=2) + b"\n")
            journal = self.path / JOURNAL
            self._fd = os.open(journal, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            # One sweep at a time per folder: a second one would run the same runs again and
            # could cut a line the first is writing. The lock goes with the descriptor (and
            # with the process, if it is killed).
            if fcntl is not None:
                try:
                    fcntl.flock(self._fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    os.close(self._fd)
                    self._fd = None
                    raise SweepError(f"another sweep is writing to {self.path} now; let it end (or stop it) "
                                     f"and run this again: it goes on from the runs recorded") from None
            data = journal.read_bytes()
            keep = data.rfind(b"\n") + 1
            if keep < len(data):
                os.truncate(journal, keep)
        except OSError as exc:
            raise SweepError(f"cannot write to {self.path}: {exc.strerror or exc}") from None

    def record(self, row: dict[str, Any], session: bytes | None) -> None:
        """One finished run: its session.json first, then its journal line (a run is in the
        journal only once both are written); fsync'd when the last fsync is `SYNC_EVERY_S` old."""
        assert self._fd is not None, "open() first"
        if session is not None:
            # os calls, not pathlib's (this runs once per run in the sweep's own process, whose
            # CPU the workers share), and written in place rather than through a rename: the
            # journal line written after it is what records the run, and a run that is not in
            # the journal (a kill fell in between) is run and its file written again.
            folder = os.path.join(self.path, RUNS, str(row["run_id"]))
            with contextlib.suppress(FileExistsError):  # (a killed sweep's run, not in the journal)
                os.mkdir(folder)
            with open(os.path.join(folder, "session.json"), "wb") as f:
                f.write(session)
        line = msgspec.json.encode(row) + b"\n"
        os.write(self._fd, line)
        now = time.monotonic()
        if now - self._synced >= SYNC_EVERY_S:
            self.sync()
            self._synced = now

    def sync(self) -> None:
        """The journal's lines on the disk now (fsync: the session files of those runs go in
        the same file-system commit on ext4 and most others)."""
        if self._fd is not None:
            os.fsync(self._fd)

    def close(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):  # (a full disk: the lines written are in the OS's hands)
                os.fsync(self._fd)
            os.close(self._fd)
            self._fd = None

    # -- reading -------------------------------------------------------------------------
    def rows(self) -> list[dict[str, Any]]:
        """The journal's rows, one per run id (the last recorded wins), in the study's order."""
        return read_journal(self.path / JOURNAL)

    def done(self) -> set[str]:
        """The run ids already recorded."""
        return {str(r["run_id"]) for r in self.rows()}


def what_differs(theirs: Any, ours: Study, most: int = 3) -> str:
    """How the study recorded in a folder (study.json's "study", as JSON) differs from `ours`,
    in a few words each ("its P has 3 values, this one 5"; "fixed dt: 0.002 there, 0.001
    here"; "the code of my_pd.py changed"), at most `most` of them; "" if it cannot tell."""
    if not isinstance(theirs, dict):
        return ""
    mine = msgspec.to_builtins(ours)
    out: list[str] = []
    their_axes = {a.get("name"): a for a in theirs.get("axes", []) if isinstance(a, dict)}
    my_axes = {a["name"]: a for a in mine.get("axes", [])}
    if list(their_axes) != list(my_axes):
        out.append(f"it varies {', '.join(map(str, their_axes)) or 'nothing'}, this one "
                   f"{', '.join(my_axes) or 'nothing'}")
    else:
        for name, a in my_axes.items():
            b = their_axes[name]
            if len(b.get("values", [])) != len(a["values"]):
                out.append(f"its {name} has {len(b.get('values', []))} values, this one {len(a['values'])}")
            elif b.get("values") != a["values"] or b.get("log", False) != a.get("log", False):
                out.append(f"the values of {name} differ")
            elif theirs.get("samples") is not None and (b.get("low"), b.get("high")) != (a.get("low"), a.get("high")):
                out.append(f"the range of {name} differs")
    their_fixed, my_fixed = theirs.get("fixed", {}) or {}, mine.get("fixed", {})
    for key in sorted(set(their_fixed) | set(my_fixed)):
        if their_fixed.get(key) != my_fixed.get(key):
            there = "not set" if key not in their_fixed else _short(their_fixed[key])
            here = "not set" if key not in my_fixed else _short(my_fixed[key])
            out.append(f"fixed {key}: {there} there, {here} here")
    for key, word in (("samples", "samples"), ("seed", "seed")):
        if theirs.get(key) != mine.get(key):
            out.append(f"{word} {theirs.get(key)} there, {mine.get(key)} here")
    their_files = theirs.get("files", {}) or {}
    for name, code in mine.get("files", {}).items():
        other = their_files.get(name)
        if isinstance(other, dict) and other.get("sha256") != code.get("sha256"):
            out.append(f"the code of {code.get('filename', name)} changed since that sweep")
    return "; ".join(out[:most]) + (f"; and {len(out) - most} more" if len(out) > most else "")


def _short(value: Any) -> str:
    text = msgspec.json.encode(value).decode()
    return text if len(text) <= 40 else text[:37] + "…"


def read_journal(path: Path) -> list[dict[str, Any]]:
    """Rows of a journal file, skipping a half-written last line; one per run id, by index."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    by_id: dict[str, dict[str, Any]] = {}
    for line in data.split(b"\n"):
        if not line.strip():
            continue
        try:
            row = msgspec.json.decode(line)
        except msgspec.DecodeError:
            continue  # (only a killed write's tail can be malformed; `open` truncates it)
        if isinstance(row, dict) and "run_id" in row:
            by_id[str(row["run_id"])] = row
    return sorted(by_id.values(), key=lambda r: int(r.get("index", 0)))


def write_atomic(path: Path, data: bytes) -> None:
    """Write `data` to `path` through a temporary file and a rename: a reader (or a sweep
    killed meanwhile) sees the old file or the new one, never half of one."""
    # (open(…, "xb") rather than mkstemp: the file gets the user's umask, as every kuka-lab file)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "xb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


__all__ = ["FORMAT", "JOURNAL", "RESULT_FILES", "RUNS", "STUDY", "VERSION", "ResultsFolder", "StudyFile",
           "read_journal", "what_differs", "write_atomic"]
