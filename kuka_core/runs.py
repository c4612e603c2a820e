"""Open a recorded run — whatever form it came in — from its files, never by running it.

    run = open_run("out/pd")                     # a run folder from `kuka-lab run --out`
    run = open_run("kuka-lab-session-….zip")     # the dashboard's export (or any zip of a run folder)
    run = open_run("somewhere/session.json")     # a session file with log.npz or log.csv beside it
    run.metrics["rms_error_m"], run.log.column("q"), run.session.scenario

The kind is recognised by content (a zip's magic bytes, a folder's session.json, JSON),
not by the file name. Nothing is simulated and no code runs: a session that embeds a user's
controller is read like any other (its source is never compiled), the motion comes from the
log, and the metrics are computed from the log (`metrics.log_metrics`) with the task's
goals and due times recovered from the scenario's events (`timeline`). What the log cannot
say — the stability margin, why a run stopped — comes from the export's run.json when it
has one (exports since this version), else it is unknown (None).

Every refusal is one `RunFileError` sentence naming the file and saying what to do: a zip
that is not a run, a truncated or damaged log, a log that disagrees with its session (its
rows, its robot), a zip bomb (the number of members the zip's end record declares is
checked before zipfile reads its directory, the members' declared sizes against a cap before
anything is decompressed, reads stop at the cap, and each array of log.npz must hold the
bytes its header declares before numpy allocates them), a member name pointing outside the
archive or a member that is a symbolic link, a robot this kuka-lab does not have, a file
over the size cap. Zip members are read in memory: nothing is ever extracted to disk. A log
with fewer rows than its session runs is opened (a run stopped early: diverged, its code
failed, or interrupted) with a warning that says where it stops.
"""

from __future__ import annotations

import io
import json
import math
import stat
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import IO, Any, Literal

import numpy as np

from .controllers import CONTROLLERS
from .errors import KukaLabError
from .events import ControllerEvent, DtEvent
from .export import MARGIN_COLUMN, log_columns
from .log import LOG_VECTORS, Log, margin_marks
from .metrics import log_metrics
from .robot import ROBOTS, Robot, RobotLoadError, load_robot
from .scenario import Scenario
from .session import Session, SessionError, parse_session, scenario_label
from .timeline import final_controller, goal_schedules

MAX_FILE_BYTES = 2_000_000_000  # cap on one input file, and on what a zip may unpack to [bytes]
MAX_SESSION_BYTES = 64_000_000  # a session.json (events and embedded code included) [bytes]
MAX_ZIP_MEMBERS = 64  # an export holds six files; a zip with many more is not one
FK_TOL_M = 1e-6  # the logged end-effector position is the plant's FK of the logged q [m]
LOG_FIELDS = ("t", *LOG_VECTORS, "saturated", "at_limit")
_FLAGS = ("saturated", "at_limit")
_REEXPORT = "open the files kuka-lab wrote (the dashboard's Export, or a run --out folder zipped as it is)"
_NOT_THIS = "the log is not this session's: open the session.json and the log that were exported together"

Kind = Literal["zip", "folder", "session"]


class RunFileError(KukaLabError, ValueError):
    """A run that cannot be opened from its files; the message is one sentence naming the file."""


@dataclass
class OpenedRun:
    """A recorded run read back from its files.

    `session` is the session as recorded; `scenario` its replay scenario (defaults pinned);
    `log` the per-tick log; `metrics` as a run's JSON has them (from the log; the margins
    from run.json when present, else None); `stopped_at_s` / `stop_reason` say where and
    why a run ended early (`stop_reason` None when the files do not say)."""

    source: Path
    kind: Kind
    name: str  # the folder's or file's name: what a table calls this run
    session: Session
    log: Log
    metrics: dict[str, Any]
    diverged: bool = False
    stopped_at_s: float | None = None
    stop_reason: str | None = None
    warnings: list[str] = field(default_factory=list)
    run_json: dict[str, Any] | None = None  # the export's run.json, when it has one

    @property
    def margin(self) -> np.ndarray | None:
        """The stability margin at each row (the log's `margin` column), None for a log
        written before it had one."""
        return self.log.column(MARGIN_COLUMN) if self.log.margin_marks else None

    @property
    def scenario(self) -> Scenario:
        """The scenario with the defaults this run used pinned (`Session.replay_scenario`)."""
        return self.session.replay_scenario()

    @property
    def label(self) -> str:
        """The controller's table label (`pd`, `impedance_no_damping`, `my_pd.py`)."""
        return scenario_label(self.session.scenario)

    @property
    def dt(self) -> float:
        """The control period the run started with [s]."""
        dt = self.scenario.dt
        return float(dt if dt is not None else self.session.resolved.dt)


# -- reading bytes, with caps --------------------------------------------------------------
Reader = Callable[[str, int], "bytes | None"]  # (member name, cap) -> its bytes, None if absent


def _mb(n: float) -> str:
    return f"{n / 1e6:.1f} MB" if n < 1e9 else f"{n / 1e9:.2f} GB"


def _read_file(path: Path, cap: int, what: str) -> bytes:
    try:
        size = path.stat().st_size
        if size > cap:
            raise RunFileError(f"{what} {path} is {_mb(size)}, over the {_mb(cap)} cap for a run's file")
        with open(path, "rb") as f:
            data = f.read(cap + 1)
    except OSError as exc:
        raise RunFileError(f"cannot read {what} {path}: {exc.strerror or exc}") from None
    if len(data) > cap:  # it grew while being read
        raise RunFileError(f"{what} {path} is over the {_mb(cap)} cap for a run's file")
    return data


def _folder_reader(folder: Path, cap: int) -> Reader:
    def read(name: str, limit: int) -> bytes | None:
        p = folder / name
        return _read_file(p, min(cap, limit), name) if p.is_file() else None
    return read


def _too_many(n: int, where: str) -> RunFileError:
    return RunFileError(f"{where} has {n} members, more than the {MAX_ZIP_MEMBERS} a run's export can have, so it "
                        f"is not a kuka-lab run: {_REEXPORT}")


def _zip_file(f: str | Path | IO[bytes], where: str) -> zipfile.ZipFile:
    """`zipfile.ZipFile(f)` after checking the member count its end record declares:
    zipfile reads its whole central directory at once (≈ 600 B of memory and ~6 µs per member:
    a 200 MB upload of empty members would take ~1.5 GB and seconds of the GIL), so a zip
    with far more members than an export is refused before that."""
    try:
        if isinstance(f, (str, Path)):
            with open(f, "rb") as fp:
                end = zipfile._EndRecData(fp)  # type: ignore[attr-defined]  # (private, in every CPython 3)
        else:
            end = zipfile._EndRecData(f)  # type: ignore[attr-defined]
            f.seek(0)
        declared = None if end is None else int(end[zipfile._ECD_ENTRIES_TOTAL])  # type: ignore[attr-defined]
    except (AttributeError, IndexError, TypeError, ValueError):
        declared = None  # (another zipfile: its own parse below, then the count check after it)
    except OSError as exc:
        raise RunFileError(f"cannot read {where}: {exc.strerror or exc}") from None
    if declared is not None and declared > MAX_ZIP_MEMBERS:
        raise _too_many(declared, where)
    return zipfile.ZipFile(f)


def _check_members(zf: zipfile.ZipFile, where: str, cap: int) -> list[zipfile.ZipInfo]:
    """The zip's members after the checks that need no decompression: their number, their
    names (none may point outside the archive), their kind (no symbolic link), their
    declared total size (a zip bomb)."""
    infos = zf.infolist()
    if len(infos) > MAX_ZIP_MEMBERS:
        raise _too_many(len(infos), where)
    for info in infos:
        name = info.filename
        parts = PurePosixPath(name.replace("\\", "/")).parts
        if name.startswith(("/", "\\")) or ".." in parts or (parts and ":" in parts[0]):
            raise RunFileError(f"{where} has a member named {name!r}, which points outside the archive: refusing "
                               f"it; {_REEXPORT}")
        if stat.S_ISLNK(info.external_attr >> 16):  # (unzip would make it a link; an export never has one)
            raise RunFileError(f"{where} has a member {name!r} that is a symbolic link, which a run's export never "
                               f"has: refusing it; {_REEXPORT}")
    total = sum(i.file_size for i in infos)
    if total > cap:
        raise RunFileError(f"{where} would unpack to {_mb(total)}, over the {_mb(cap)} cap (a zip bomb?): refusing "
                           f"it; {_REEXPORT}, or a large run's folder with kuka-lab serve --open DIR")
    return infos


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, limit: int, where: str) -> bytes:
    if info.file_size > limit:
        raise RunFileError(f"{info.filename} in {where} is {_mb(info.file_size)}, over the {_mb(limit)} cap")
    try:
        with zf.open(info) as f:
            data = f.read(limit + 1)  # zipfile stops at the declared size; this bounds it anyway
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError, RuntimeError) as exc:
        raise RunFileError(f"{info.filename} in {where} is damaged or truncated ({exc})") from None
    if len(data) > limit:
        raise RunFileError(f"{info.filename} in {where} unpacks to more than the {_mb(limit)} cap (a zip bomb?)")
    return data


def _zip_reader(zf: zipfile.ZipFile, infos: list[zipfile.ZipInfo], prefix: str, where: str) -> Reader:
    by_name = {i.filename: i for i in infos}

    def read(name: str, limit: int) -> bytes | None:
        info = by_name.get(prefix + name)
        return None if info is None else _read_member(zf, info, limit, where)
    return read


# -- opening -------------------------------------------------------------------------------
def open_run(path: str | Path, max_bytes: int = MAX_FILE_BYTES) -> OpenedRun:
    """Open a run from a zip, a run folder, or a session file with its log beside it
    (see the module docstring); RunFileError with one sentence on any problem.

    `max_bytes` caps every file read and the total a zip may unpack to [bytes]."""
    p = Path(path)
    if p.is_dir():
        return _open_folder(p, max_bytes)
    if not p.exists():
        raise RunFileError(f"no such file or folder: {p}")
    try:
        size = p.stat().st_size
        with open(p, "rb") as f:
            head = f.read(4)
    except OSError as exc:
        raise RunFileError(f"cannot read {p}: {exc.strerror or exc}") from None
    if size > max_bytes:
        raise RunFileError(f"{p} is {_mb(size)}, over the {_mb(max_bytes)} cap for a run's file")
    if head.startswith(b"PK"):  # a zip's local-header (or empty-archive) magic
        return _open_zip(p, max_bytes)
    return _open_session_file(p, max_bytes)


def _open_folder(folder: Path, cap: int) -> OpenedRun:
    if not (folder / "session.json").is_file():
        runs = sorted(d.name for d in folder.iterdir() if (d / "session.json").is_file())
        if runs:
            raise RunFileError(f"{folder} holds {len(runs)} runs ({', '.join(runs[:6])}"
                               f"{', …' if len(runs) > 6 else ''}); open one of them, e.g. {folder / runs[0]}")
        raise RunFileError(f"{folder} has no session.json: not a kuka-lab run folder")
    return _open(folder, "folder", folder.name or str(folder), _folder_reader(folder, cap), str(folder), cap)


def _open_session_file(path: Path, cap: int) -> OpenedRun:
    name = path.parent.name if path.name == "session.json" and path.parent.name else path.stem
    folder = path.parent
    read_beside = _folder_reader(folder, cap)

    def read(member: str, limit: int) -> bytes | None:
        return _read_file(path, min(cap, limit), "session file") if member == "session.json" else read_beside(member, limit)
    return _open(path, "session", name, read, str(path), cap, log_where=str(folder))


def _open_zip(path: Path, cap: int) -> OpenedRun:
    where = str(path)
    try:
        zf = _zip_file(path, where)
    except RunFileError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        raise RunFileError(f"{where} is not a readable zip file ({exc})") from None
    with zf:
        infos = _check_members(zf, where, cap)
        sessions = [i.filename for i in infos if PurePosixPath(i.filename).name == "session.json"]
        if not sessions:
            if any(i.filename.endswith(".npy") for i in infos):
                raise RunFileError(f"{where} is a NumPy .npz log, not a run: open the session.json beside it")
            raise RunFileError(f"{where} holds no session.json: not a kuka-lab run export")
        if len(sessions) > 1:
            folders = ", ".join(str(PurePosixPath(s).parent) for s in sessions[:6])
            raise RunFileError(f"{where} holds {len(sessions)} runs ({folders}); zip or open one run at a time")
        prefix = sessions[0][: -len("session.json")]
        return _open(path, "zip", path.stem, _zip_reader(zf, infos, prefix, where), where, cap)


def _open(source: Path, kind: Kind, name: str, read: Reader, where: str, cap: int,
          log_where: str | None = None) -> OpenedRun:
    raw_session = read("session.json", MAX_SESSION_BYTES)
    if raw_session is None:
        raise RunFileError(f"{where} has no session.json: not a kuka-lab run")
    session = _parse_session(raw_session, where)
    log_where = log_where or where
    npz = read("log.npz", cap)
    if npz is not None:
        arrays = _npz_arrays(npz, f"log.npz in {log_where}", cap)
    else:
        csv = read("log.csv", cap)
        if csv is None:
            raise RunFileError(f"{where} has a session but no log.npz or log.csv beside it: nothing to open "
                               f"(re-run it with kuka-lab run --session … --out DIR to make one)")
        arrays = _csv_arrays(csv, f"log.csv in {log_where}")
    run_json = _run_json(read("run.json", MAX_SESSION_BYTES))
    log = _check_log(arrays, session, f"the log in {log_where}")
    return _opened(source, kind, name, session, log, run_json)


def _parse_session(data: bytes, where: str) -> Session:
    try:
        raw = json.loads(data)
    except (ValueError, RecursionError) as exc:
        detail = "nested too deeply" if isinstance(exc, RecursionError) else str(exc)
        raise RunFileError(f"session.json in {where} is not valid JSON ({detail})") from None
    if isinstance(raw, dict) and raw.get("format") == "kuka-lab-session":
        robot = (raw.get("scenario") or {}).get("robot", "iiwa14") if isinstance(raw.get("scenario"), dict) else None
        if isinstance(robot, str) and robot not in ROBOTS:
            raise RunFileError(f"{where} is a run of the robot {robot!r}, which this kuka-lab does not have "
                               f"(it has: {', '.join(ROBOTS)}): open it with the kuka-lab that recorded it")
    try:
        return parse_session(raw, f"session.json in {where}")
    except SessionError as exc:
        raise RunFileError(str(exc)) from None


def _run_json(data: bytes | None) -> dict[str, Any] | None:
    """The export's run.json (the run's JSON object), if present and readable; else None
    (an unreadable one only loses what the log cannot say: it is not a reason to refuse)."""
    if data is None:
        return None
    try:
        obj = json.loads(data)
    except (ValueError, RecursionError):
        return None
    return obj if isinstance(obj, dict) and isinstance(obj.get("metrics"), dict) else None


# -- the log -------------------------------------------------------------------------------
def _npz_arrays(data: bytes, where: str, cap: int) -> dict[str, np.ndarray]:
    buf = io.BytesIO(data)
    try:
        with _zip_file(buf, where) as zf:  # a .npz is a zip: the same bomb checks first
            for info in _check_members(zf, where, cap):
                _check_npy_header(zf, info, where)
        buf.seek(0)
        with np.load(buf, allow_pickle=False) as npz:
            missing = [k for k in LOG_FIELDS if k not in npz.files]
            if missing:
                raise RunFileError(f"{where} is not a kuka-lab log: it has no {', '.join(missing)}")
            return {k: np.asarray(npz[k]) for k in (*LOG_FIELDS, "state", MARGIN_COLUMN) if k in npz.files}
    except RunFileError:
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError) as exc:
        raise RunFileError(f"{where} is truncated or damaged ({exc})") from None


def _check_npy_header(zf: zipfile.ZipFile, info: zipfile.ZipInfo, where: str) -> None:
    """An array of the .npz holds the bytes its header declares, and numbers: numpy
    allocates shape × itemsize from the header before it reads (a 100-byte member can ask
    for 80 GB), and a text or structured array is no log's."""
    from numpy.lib import format as npy

    if not info.filename.endswith(".npy"):
        return
    key = info.filename[:-4]
    try:
        with zf.open(info) as f:
            version = npy.read_magic(f)
            read_header = {(1, 0): npy.read_array_header_1_0, (2, 0): npy.read_array_header_2_0}.get(version)
            if read_header is None:
                raise ValueError(f"npy format version {version}")
            shape, _, dtype = read_header(f)
            header = f.tell()
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, SyntaxError) as exc:
        raise RunFileError(f"{where} is truncated or damaged ({key}: {exc})") from None
    if dtype.kind not in "biuf" or dtype.fields is not None or dtype.subdtype is not None:
        raise RunFileError(f"{where} is not a kuka-lab log: its {key} holds {dtype} values, not numbers; {_REEXPORT}")
    declared = math.prod(shape) * dtype.itemsize
    if declared > info.file_size - header:
        raise RunFileError(f"{where} is truncated or damaged: its {key} declares {_mb(declared)} of data "
                           f"({'×'.join(map(str, shape))} {dtype}) but holds {_mb(max(info.file_size - header, 0))}; "
                           f"{_REEXPORT}")


def _csv_arrays(data: bytes, where: str) -> dict[str, np.ndarray]:
    text = data.decode("utf-8", errors="replace")
    header, _, body = text.partition("\n")
    cols = header.strip().split(",")
    n = sum(1 for c in cols if c.startswith("q") and c[1:].isdigit())
    fixed = log_columns(n, margin=False)
    extra = cols[len(fixed):]  # a law's state0…, then the margin (each absent from older logs)
    has_margin = bool(extra) and extra[-1] == MARGIN_COLUMN
    n_state = len(extra) - has_margin
    if n == 0 or cols != log_columns(n, n_state, has_margin):
        raise RunFileError(f"{where} does not have a kuka-lab log's header (t, q0…, dq0…, …, saturated, at_limit)")
    lines = body.splitlines()
    width = len(cols)
    for k, line in enumerate(lines):
        if line.count(",") != width - 1:
            raise RunFileError(f"{where} is truncated or damaged: row {k + 1} has {line.count(',') + 1 if line else 0} "
                               f"of {width} columns")
    try:
        table = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2) if lines else np.zeros((0, width))
    except ValueError as exc:
        raise RunFileError(f"{where} has a value that is not a number ({exc})") from None
    out: dict[str, np.ndarray] = {"t": table[:, 0]}
    i = 1
    for key, d in LOG_VECTORS.items():
        w = n if isinstance(d, str) else d
        out[key] = table[:, i:i + w]
        i += w
    out["saturated"], out["at_limit"] = table[:, i] != 0, table[:, i + 1] != 0
    if n_state:
        out["state"] = table[:, i + 2:i + 2 + n_state]
    if has_margin:
        out[MARGIN_COLUMN] = table[:, -1]
    return out


def _check_log(arrays: dict[str, np.ndarray], session: Session, where: str) -> Log:
    """The arrays as a Log, after checking they are one run's log and that run is this session's."""
    scenario = session.replay_scenario()
    t = arrays["t"]
    rows = len(t) if t.ndim == 1 else -1
    if rows < 0:
        raise RunFileError(f"{where} is not a kuka-lab log: t has shape {t.shape}, expected one column")
    try:
        robot = load_robot(scenario.robot, with_visuals=False, rotor_inertia=False)
    except RobotLoadError as exc:
        raise RunFileError(f"{where}: {exc}") from None
    n = robot.nq
    for key in LOG_FIELDS[1:]:
        a = arrays[key]
        d = LOG_VECTORS.get(key)
        width = None if d is None else (n if isinstance(d, str) else d)
        expected = (rows,) if width is None else (rows, width)
        if a.shape != expected:
            if key == "q" and a.ndim == 2 and a.shape[0] == rows:
                raise RunFileError(f"{where} has {a.shape[1]} joints, but its session's robot {scenario.robot} has "
                                   f"{n}: {_NOT_THIS}")
            raise RunFileError(f"{where} is inconsistent: {key} has shape {a.shape}, expected {expected}")
        if key not in _FLAGS and not np.all(np.isfinite(a)):
            bad = int(np.flatnonzero(~np.all(np.isfinite(a.reshape(rows, -1)), axis=1))[0])
            raise RunFileError(f"{where} has a non-finite {key} at row {bad + 1} (t = {t[bad]:g} s)")
    if not np.all(np.isfinite(t)):
        raise RunFileError(f"{where} has a non-finite time")
    if rows:
        _check_session_match(arrays, robot, session, where)
    state = arrays.get("state")  # a law's state (state0… columns): what a replay continues from
    if state is not None and (state.ndim != 2 or state.shape[0] != rows):
        raise RunFileError(f"{where} is inconsistent: state has shape {state.shape}, expected ({rows}, k)")
    log = Log(n, max(rows, 1), n_state=0 if state is None else state.shape[1])
    if state is not None and state.shape[1]:
        log.arrays["state"][:rows] = state
    log.t[:rows] = t
    for key in LOG_VECTORS:
        log.arrays[key][:rows] = arrays[key]
    log.saturated[:rows] = arrays["saturated"].astype(bool)
    log.at_limit[:rows] = arrays["at_limit"].astype(bool)
    log.count = rows
    margin = arrays.get(MARGIN_COLUMN)
    if margin is not None:  # (older logs have none: OpenedRun.margin is None)
        if margin.shape != (rows,):
            raise RunFileError(f"{where} is inconsistent: margin has shape {margin.shape}, expected {(rows,)}")
        log.margin_marks = margin_marks(margin)
    return log


def _expected_rows(session: Session) -> int:
    """Ticks a complete run of this session logs (the Runner's n_steps; ±1 with dt events)."""
    sc = session.replay_scenario()
    dt = float(sc.dt if sc.dt is not None else session.resolved.dt)
    return int(round(sc.total_time() / dt))


def _check_session_match(arrays: dict[str, np.ndarray], robot: Robot, session: Session, where: str) -> None:
    """The log is this session's: its robot (FK of the logged q gives the logged x), its
    start pose, its clock (t = k·dt until a dt event), its length (≤ a full run's ticks)."""
    sc = session.replay_scenario()
    t, q, x = arrays["t"], arrays["q"], arrays["x"]
    rows = len(t)
    probe = sorted({0, rows // 2, rows - 1})
    off = max(float(np.linalg.norm(robot.ee_position(q[k]) - x[k])) for k in probe)
    if off > FK_TOL_M:
        raise RunFileError(f"{where} was not recorded on its session's robot {sc.robot}: the logged end-effector "
                           f"positions are {off * 1e3:.1f} mm from {sc.robot}'s forward kinematics of the logged "
                           f"joint angles (a log of another run?)")
    q0 = robot.home() if sc.q0 is None else np.asarray(sc.q0, dtype=float)
    if q0.shape == q[0].shape and float(np.max(np.abs(q[0] - q0))) > 1e-9:
        raise RunFileError(f"{where} does not start at its session's start pose (joint angles differ by "
                           f"{float(np.max(np.abs(q[0] - q0))):.3g} rad): the log is not this session's")
    dt = float(sc.dt if sc.dt is not None else session.resolved.dt)
    first_dt_event = min((e.step for e in sc.typed().events if e.kind == "dt"), default=rows)
    k = min(rows, first_dt_event + 1)
    if k > 1 and float(np.max(np.abs(t[:k] - np.arange(k) * dt))) > 1e-9 * max(1.0, float(t[k - 1])):
        step = float(t[1] - t[0])
        raise RunFileError(f"{where} does not follow its session's clock: time step {step * 1e3:g} ms, the session's "
                           f"dt is {dt * 1e3:g} ms (a log of another run?)")
    expected = _expected_rows(session)
    if rows > expected + 1:
        raise RunFileError(f"{where} has {rows} rows, more than the {expected} ticks its session runs "
                           f"({sc.total_time():g} s at dt {dt * 1e3:g} ms): {_NOT_THIS}")


# -- metrics -------------------------------------------------------------------------------
def _user_space(session: Session, name: str) -> str:
    """A user controller's SPACE, read from its embedded source's syntax tree (never run)."""
    import ast

    code = session.scenario.user_controller(name)
    reloads = [e.data.code for e in session.scenario.typed().events
               if isinstance(e, ControllerEvent) and e.data.code is not None and e.data.code.label == name]
    code = reloads[-1] if reloads else code  # (the last version: what ended the run, as in final_controller)
    if code is None:
        return "joint"
    try:
        tree = ast.parse(code.source)
    except (SyntaxError, ValueError, RecursionError):
        return "joint"
    for node in tree.body:
        if (isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "SPACE" for t in node.targets)
                and isinstance(node.value, ast.Constant) and node.value.value in ("joint", "task")):
            return str(node.value.value)
    return "joint"


def _opened(source: Path, kind: Kind, name: str, session: Session, log: Log,
            run_json: dict[str, Any] | None) -> OpenedRun:
    sc = session.replay_scenario()
    t = log.column("t")
    schedule = goal_schedules(sc, t)[-1][1]
    controller = final_controller(sc, t)
    space = CONTROLLERS[controller].space if controller in CONTROLLERS else _user_space(session, controller)
    dt_events = [e for e in sc.typed().events if isinstance(e, DtEvent) and e.step < len(t)]
    dt = float(dt_events[-1].data.dt) if dt_events else float(sc.dt if sc.dt is not None else session.resolved.dt)
    complete = len(t) >= _expected_rows(session) - (1 if dt_events else 0)
    rj = run_json or {}
    stopped = bool(rj["diverged"]) if isinstance(rj.get("diverged"), bool) else not complete
    rj_metrics = rj.get("metrics", {})
    margin = _num(rj_metrics.get("stability_margin"))
    max_margin = _num(rj_metrics.get("max_stability_margin"))
    goals = schedule.requested
    metrics = log_metrics(log, dt, goals, schedule.due, goals[-2] if len(goals) > 1 else None, stopped,
                          math.nan, math.nan, space == "joint")
    metrics["stability_margin"] = margin
    metrics["max_stability_margin"] = max_margin
    stopped_at = (_num(rj.get("diverged_at_s")) if run_json is not None else None) if stopped else None
    if stopped and stopped_at is None and len(t):
        stopped_at = float(t[-1])
    reason = rj.get("diverged_reason") if isinstance(rj.get("diverged_reason"), str) else None
    warnings = [w for w in rj.get("warnings", []) if isinstance(w, str)]
    if stopped and reason is None:
        warnings.append(f"the log stops at t = {stopped_at or 0.0:.3f} s, before the session's end at "
                        f"{sc.total_time():g} s: the run was stopped (diverged, or its controller failed)")
    elif not stopped and not complete:  # run.json says it was not stopped, yet the log is short
        stopped_at = float(t[-1]) if len(t) else 0.0
        warnings.append(f"the log has {len(t)} of the {_expected_rows(session)} rows its session runs (it stops at "
                        f"t = {stopped_at:.3f} s of {sc.total_time():g} s) though its run.json says the run was not "
                        f"stopped: it was interrupted, or the log was cut short, and what you see ends there; open "
                        f"the complete export to see the whole run")
    return OpenedRun(source=source, kind=kind, name=name, session=session, log=log, metrics=metrics,
                     diverged=stopped, stopped_at_s=stopped_at, stop_reason=reason, warnings=warnings,
                     run_json=run_json)


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


__all__ = ["MAX_FILE_BYTES", "MAX_SESSION_BYTES", "MAX_ZIP_MEMBERS", "OpenedRun", "RunFileError", "open_run"]
