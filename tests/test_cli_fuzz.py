"""A property-based search for tracebacks and unclear failures at the CLI (issue 10, item 5).

Hypothesis mutates valid argument lists (numbers → words, NaN, ±inf, huge, negative; values
missing, extra, options inserted), targets files (rows, separators, headers, random bytes,
.npy arrays of any dtype/shape) and --gains JSON, and drives `kuka_core.cli.main(argv)` in
process. Every case must end with: no exception but SystemExit, no traceback or internal
error, exit code 0, 2 or 3; on exit 2 exactly one stderr line and no stdout; with --json and
exit 0/3 stdout that a strict parser reads; an --out folder complete after exit 0/3 and
absent after exit 2 (nothing half-written). Simulated durations are tiny and the log cap is
lowered, so ~2 000 cases take well under a minute. Outcome counts are printed at the end.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from kuka_core.cli import main
from kuka_core.cli.compare import COMPARE_RUNS
from kuka_core.export import run_files

OUTCOMES: Counter = Counter()
FUZZ = settings(database=None, deadline=None, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large])
TMP = Path(tempfile.mkdtemp(prefix="kuka-lab-fuzz-"))
_counter = iter(range(10 ** 9))

# -- the pool a mutation draws from ------------------------------------------------------------
WEIRD_NUMBERS = ["nan", "-nan", "NaN", "inf", "-inf", "Infinity", "-Infinity", "1e400", "-1e400", "1e308", "-1e308",
                 "1e200", "1e-320", "-0", "0", "-1", "1e6", "1e-9", "0x10", "1_0", "1e", ".", "", " ", "abc", "O.7",
                 "١", "½", "\x00", "--", "-", "9" * 40]
OPTIONS = ["--json", "--robot", "--dt", "--goal", "--segment-time", "--hold-time", "--duration", "--gains", "--tol",
           "--step", "--max-iters", "--posture", "--q-init", "--targets", "--substeps", "--integrator", "--engine",
           "--controller", "--max-log-gb", "--no-damping", "--joint-damping", "--no-gravity-comp", "--progress",
           "--session", "--out", "--nope"]
NAMES = ["pd", "rrc", "impedance", "computed_torque", "osc", "iiwa14", "iiwa14-course", "rk4", "python", "native",
         "warp_drive", "fk", "ik", "run"]
plain_number = st.floats(-2.5, 2.5).map(repr)
token = st.one_of(
    plain_number, plain_number, plain_number,  # often a mutation keeps the case valid: a correct result
    st.sampled_from(WEIRD_NUMBERS),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-10 ** 25, 10 ** 25).map(str),
    st.sampled_from(OPTIONS),
    st.sampled_from(NAMES),
    st.text(max_size=6),
)


@st.composite
def mutated(draw, bases: list[list[str]]) -> list[str]:
    """A valid argument list with 0–3 mutations: replace, delete, insert or duplicate a token."""
    argv = list(draw(st.sampled_from(bases)))
    for _ in range(draw(st.integers(0, 3))):
        op = draw(st.sampled_from(["replace", "replace", "delete", "insert", "duplicate"]))
        i = draw(st.integers(0, max(len(argv) - 1, 0)))
        if op == "replace" and argv:
            argv[i] = draw(token)
        elif op == "delete" and argv:
            del argv[i]
        elif op == "insert":
            argv.insert(i, draw(token))
        elif argv:
            argv.insert(i, argv[i])
    return argv


def fresh(name: str) -> Path:
    """A path that does not exist yet, in this module's temp folder."""
    return TMP / f"{next(_counter)}-{name}"


def check(suite: str, argv: list[str]) -> int:
    """Run the CLI in process and assert the invariants of the module docstring."""
    argv = [str(fresh("out")) if a == "<OUT>" else a for a in argv]
    out, err = io.StringIO(), io.StringIO()
    cwd = os.getcwd()
    os.chdir(TMP)  # a mutation may turn any token into a relative --out folder
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    except SystemExit as exc:  # argparse's --help/-h (our parser never exits on errors)
        OUTCOMES[(suite, "help")] += 1
        assert exc.code == 0, (argv, err.getvalue())
        return 0
    finally:
        os.chdir(cwd)
    stdout, stderr = out.getvalue(), err.getvalue()
    where = f"argv={argv!r}\nstderr={stderr!r}"
    assert "Traceback" not in stderr and "internal error" not in stderr, where
    assert code in (0, 2, 3), where
    if code == 2:
        lines = stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("kuka-lab: error: "), where
        assert stdout == "", where
    else:
        assert stdout, where
        if "--json" in argv:
            json.loads(stdout, parse_constant=lambda name: pytest.fail(f"{name} in --json output\n{where}"))
    if "--out" in argv[:-1]:
        out_dir = Path(argv[argv.index("--out") + 1])
        if out_dir.parent == TMP:  # ours (a mutation may have moved it)
            if code == 2:  # (os.path.exists: False, not an error, for a name too long to look up)
                assert not os.path.exists(out_dir) and not (TMP / "nowhere").exists(), where
            else:
                names = sorted(p.name for p in out_dir.iterdir())
                assert not any(n.startswith(".kuka-lab-export") for n in names), where
                if argv[0] == "run":  # (a mutation may have dropped --no-replay: then replay.html is there too)
                    assert names == sorted(run_files(replay="--no-replay" not in argv)), where
            shutil.rmtree(out_dir, ignore_errors=True)
    OUTCOMES[(suite, {0: "result", 2: "refused", 3: "diverged"}[code])] += 1
    return code


@pytest.fixture(scope="module", autouse=True)
def report_outcomes(request):
    yield
    shutil.rmtree(TMP, ignore_errors=True)
    capture = request.config.pluginmanager.get_plugin("capturemanager")
    total = sum(OUTCOMES.values())
    lines = [f"cli fuzz: {total} cases"] + [
        f"  {suite:8s} " + ", ".join(f"{kind} {n}" for (s, kind), n in sorted(OUTCOMES.items()) if s == suite)
        for suite in sorted({s for s, _ in OUTCOMES})]
    with capture.global_and_fixture_disabled() if capture else contextlib.nullcontext():
        print("\n" + "\n".join(lines))


# -- fk / ik -------------------------------------------------------------------------------------
Q = ["0.1", "-0.2", "0.3", "-0.4", "0.5", "-0.6", "0.7"]
FK_BASES = [["fk", *Q, "--json"], ["fk", *Q], ["fk", *Q, "--robot", "iiwa14-course", "--json"]]
IK_BASES = [["ik", "0.5", "0.1", "0.6", "--max-iters", "10", "--json"],
            ["ik", "0.5", "0.1", "0.6", "--max-iters", "10", "--posture", "1", "1", "-1", "-1", "1", "1", "1", "--json"],
            ["ik", "0.4", "-0.2", "0.8", "--max-iters", "10", "--q-init", *Q, "--tol", "1e-4", "--step", "0.5"]]


@settings(FUZZ, max_examples=660)
@given(argv=mutated(FK_BASES))
def test_fk_arguments(argv):
    check("fk", argv)


@settings(FUZZ, max_examples=450)
@given(argv=mutated(IK_BASES))
def test_ik_arguments(argv):
    check("ik", argv)


# -- targets files -------------------------------------------------------------------------------
cell = st.one_of(st.floats(-1.5, 1.5).map(repr), st.sampled_from(WEIRD_NUMBERS), st.text(max_size=4))
good_cells = st.lists(st.floats(-1.2, 1.2).map(repr), min_size=3, max_size=3)
row = st.tuples(st.one_of(good_cells, good_cells, good_cells, st.lists(cell, min_size=0, max_size=5)),
                st.sampled_from([",", ";", " ", "\t", ", "]),
                st.sampled_from([False, False, False, True]))  # a trailing separator
text_file = st.tuples(
    st.sampled_from(["", "x,y,z\n", "X; Y; Z\n", "# targets\n", "\n", "a,b,c\n"]),
    st.lists(st.one_of(row, st.sampled_from(["", "# c", "   "])), max_size=6),
).map(lambda t: t[0] + "\n".join(
    r if isinstance(r, str) else r[1].join(r[0]) + (r[1] if r[2] else "") for r in t[1]))
good_npy = st.integers(1, 4).flatmap(lambda n: hnp.arrays(np.float64, st.sampled_from([(n, 3), (3, n)]),
                                                              elements=st.floats(-1.2, 1.2)))
any_npy: st.SearchStrategy[np.ndarray] = hnp.arrays(
                     dtype=st.sampled_from([np.dtype(t) for t in (np.float64, np.float32, np.int64, np.bool_, np.complex128, "U3")]),
                     shape=hnp.array_shapes(min_dims=0, max_dims=3, min_side=0, max_side=5))
npy_array = st.one_of(good_npy, any_npy)


@settings(FUZZ, max_examples=450)
@given(kind=st.sampled_from(["text", "text", "text", "bytes", "npy", "npy", "pickle-npy", "object-npy", "text-npy",
                             "bytes-npy"]),
       text=text_file, data=st.binary(max_size=120),
       array=npy_array, extra=st.lists(st.sampled_from(["--json", "--progress", "--tol", "1e-2", "0.5"]), max_size=2))
def test_targets_files(kind, text, data, array, extra):
    """Also (issue 16, item 6) .npy files that are no numeric NumPy array: a pickle, an object
    array, text or bytes named .npy are refused with a sentence that says what they are."""
    import pickle

    path = fresh("targets.npy" if kind.endswith("npy") else "targets.csv")
    if kind == "npy":
        np.save(path, array)
    elif kind == "pickle-npy":
        path.write_bytes(pickle.dumps(array.tolist()))
    elif kind == "object-npy":
        np.save(path, np.array([array, None], dtype=object), allow_pickle=True)
    else:
        path.write_bytes(text.encode("utf-8", "surrogatepass") if kind.startswith("text") else data)
    code = check("targets", ["ik", "--targets", str(path), "--max-iters", "10", *extra, "--json"])
    if kind in ("pickle-npy", "object-npy"):
        assert code == 2
    path.unlink()


# -- --gains JSON --------------------------------------------------------------------------------
number = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 20, 10 ** 20),
                   st.floats(0, 500))
json_value = st.recursive(st.none() | st.booleans() | number | st.text(max_size=4),
                          lambda inner: st.lists(inner, max_size=8) | st.dictionaries(st.text(max_size=3), inner,
                                                                                        max_size=3),
                          max_leaves=8)
gain_value = st.one_of(st.floats(0, 300), st.lists(st.floats(0, 300), min_size=0, max_size=8), json_value)
gains = st.dictionaries(st.sampled_from(["P", "D", "K", "d", "Kp", "Kd", "k", "joint_damping", "damping"])
                        | st.text(max_size=4), gain_value, max_size=3)


@st.composite
def gains_text(draw) -> str:
    text = json.dumps(draw(gains))  # may hold NaN / Infinity tokens, which JSON does not allow
    if draw(st.integers(0, 4)) == 0 and text:  # corrupt it: cut or insert a character
        i = draw(st.integers(0, len(text) - 1))
        text = text[:i] + draw(st.sampled_from(["", "{", "]", ",", "x", "\\"])) + text[i + 1:]
    return text


@settings(FUZZ, max_examples=250)
@given(controller=st.sampled_from(["pd", "rrc", "impedance", "computed_torque", "osc"]), text=gains_text(),
       engine=st.sampled_from(["auto", "python"]))
def test_gains_json(controller, text, engine):
    check("gains", ["run", "--controller", controller, "--gains", text, "--engine", engine, "--segment-time", "0.05",
                    "--hold-time", "0.02", "--dt", "0.001", "--max-log-gb", "0.05", "--json"])


# -- run / compare -------------------------------------------------------------------------------
TASK = ["--segment-time", "0.05", "--hold-time", "0.02", "--dt", "0.001", "--max-log-gb", "0.05"]
RUN_BASES = [["run", "--controller", "pd", *TASK, "--json"],
             ["run", "--controller", "impedance", "--no-damping", *TASK, "--goal", "0.5", "0.2", "0.6", "--json"],
             ["run", "--controller", "rrc", "--gains", '{"P": 20, "D": 20}', *TASK, "--engine", "python"],
             ["run", "--controller", "computed_torque", "--integrator", "rk4", "--substeps", "2", *TASK, "--json"],
             ["run", "--controller", "osc", "--duration", "0.05", "--dt", "0.001", "--max-log-gb", "0.05", "--json"],
             ["run", "--controller", "pd", *TASK, "--out", "<OUT>", "--no-replay", "--json"]]
COMPARE_BASES = [["compare", "--goal", "0.5", "0.2", "0.6", *TASK, "--json"], ["compare", *TASK, "--out", "<OUT>", "--no-replay"]]


@settings(FUZZ, max_examples=250)
@given(argv=mutated(RUN_BASES))
def test_run_arguments(argv):
    check("run", argv)


@settings(FUZZ, max_examples=6)
@given(argv=mutated(COMPARE_BASES))
def test_compare_arguments(argv):
    check("compare", argv)


# -- session files ---------------------------------------------------------------------------------
def _base_session() -> dict:
    """A valid, tiny session (0.05 s on iiwa14-course) as decoded JSON, with events of every kind."""
    from kuka_core import Runner, Scenario, make_event
    from kuka_core.session import session_bytes

    scenario = Scenario(robot="iiwa14-course", controller="pd", dt=1e-3, duration=0.05, events=[
        make_event(5, "gains", {"P": 120.0}), make_event(10, "switches", {"joint_damping": True}),
        make_event(15, "force", {"force": [1.0, 0.0, 0.0]}), make_event(20, "dt", {"dt": 5e-4}),
        make_event(25, "goals", {"goals": [[0.5, 0.3, 0.8]], "segment_time": 1.0}),
        make_event(30, "controller", {"name": "computed_torque", "gains": {}})])
    return json.loads(session_bytes(Runner(scenario)))


BASE_SESSION = _base_session()
SESSION_VALUES = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10 ** 20, 10 ** 20),
                           st.booleans(), st.none(), st.text(max_size=8), st.just([]), st.just({}),
                           st.lists(st.floats(-5, 5), max_size=8), st.just([[0.7, 0.2]]), st.just("rrc"))


def _paths(value, prefix=()):
    """Every (path) into a JSON value: dict keys and list indices."""
    yield prefix
    if isinstance(value, dict):
        for k, v in value.items():
            yield from _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            yield from _paths(v, (*prefix, i))


SESSION_PATHS = [p for p in _paths(BASE_SESSION) if p]


@settings(FUZZ, max_examples=300)
@given(edits=st.lists(st.tuples(st.sampled_from(SESSION_PATHS), st.sampled_from(["set", "delete"]), SESSION_VALUES),
                      min_size=1, max_size=3))
def test_session_files(edits):
    """A valid session with 1–3 fields replaced by any JSON value or deleted: a correct re-run
    or one line, never a traceback (exit 0, 2 or 3)."""
    import copy

    raw = copy.deepcopy(BASE_SESSION)
    for path, op, value in edits:
        node = raw
        try:
            for key in path[:-1]:
                node = node[key]
            if op == "delete" and isinstance(node, dict):
                node.pop(path[-1], None)
            elif op == "delete" and isinstance(node, list) and path[-1] < len(node):
                del node[path[-1]]
            else:
                node[path[-1]] = value
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit removed the path
    session = fresh("session.json")
    session.write_text(json.dumps(raw))
    check("session", ["run", "--session", str(session), "--json", "--max-log-gb", "0.01"])


# -- issue 16: labels, numpy inputs, refusals before the first tick, wrong returns -------------------
DIRS = st.lists(st.sampled_from(["a", "b", "x", "lab", "a b", "ü"]), min_size=0, max_size=3)
FILE_NAMES = st.sampled_from(["pd.py", "law.py", "pd.py:law"])


def _user_scenario(folders: list[str], name: str):
    from kuka_core import Scenario
    from kuka_core.user_controller import UserCode, sha256

    filename, _, function = name.partition(":")
    source = f"def {function or 'controller'}(t, q, dq):\n    return [0.0] * 7\n"
    code = UserCode(filename=str(Path(*folders, filename)), function=function or "controller", source=source,
                    sha256=sha256(source))
    return Scenario(controller=code.label, user_code=[code])


@settings(FUZZ, max_examples=300)
@given(rows=st.lists(st.one_of(st.sampled_from(["pd", "impedance", "impedance_no_damping"]),
                               st.tuples(DIRS, FILE_NAMES)), min_size=1, max_size=8))
def test_run_labels_are_unique_and_name_the_file(rows):
    """`labels.run_labels` (every view's names): unique; a user file's label is its own label
    widened by the folders right above it; a built-in keeps its name (numbered when repeated)."""
    import os

    from kuka_core import Scenario
    from kuka_core.labels import DUPLICATE_MARK, run_labels, scenario_label

    scenarios = [Scenario(controller="impedance", gains={"joint_damping": False}) if r == "impedance_no_damping"
                 else Scenario(controller=r) if isinstance(r, str) else _user_scenario(*r) for r in rows]
    labels = run_labels(scenarios)
    assert len(labels) == len(set(labels)) == len(scenarios)
    for s, label in zip(scenarios, labels, strict=True):
        base = label.split(DUPLICATE_MARK)[0]
        code = s.user_controller(s.controller)
        if code is None:
            assert base == scenario_label(s)
        else:
            path = os.path.normpath(Path(code.filename).absolute())
            assert base.endswith(code.label) and (path + code.label[len(Path(code.filename).name):]).endswith(base)
        if DUPLICATE_MARK in label:  # numbered only when nothing else tells the two apart
            assert sum(run_labels([x])[0] == run_labels([s])[0] for x in scenarios) > 1
    OUTCOMES[("labels", "result")] += 1


@settings(FUZZ, max_examples=3)
@given(files=st.lists(st.tuples(DIRS, st.sampled_from(["pd.py", "law.py"]), st.booleans()), min_size=1, max_size=3))
def test_compare_user_files_get_their_own_rows_and_folders(files):
    """compare --controller with same-named files in generated folders: one row and one folder
    per file, each folder the run of its own file (or one line: a file given twice)."""
    root = fresh("files")
    argv = ["compare", "--segment-time", "0.02", "--hold-time", "0.01", "--dt", "0.001", "--out", str(root / "D"),
            "--no-replay", "--json"]  # (replay.html has tests of its own: seconds per run here)
    sources = {}
    for k, (folders, name, ones) in enumerate(files):
        path = root.joinpath(*folders, name)
        path.parent.mkdir(parents=True, exist_ok=True)
        source = f"# {k}\ndef controller(t, q, dq):\n    return [{1.0 if ones else 0.0}] * 7\n"
        if path.exists():
            source = path.read_text()
        path.write_text(source)
        sources[str(path)] = source
        argv[1:1] = ["--controller", str(path)]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    if len(sources) < len(files):  # the same file twice
        assert code == 2 and "is given twice" in err.getvalue() and not (root / "D").exists()
        shutil.rmtree(root, ignore_errors=True)
        OUTCOMES[("compare-files", "refused")] += 1
        return
    assert code == 0, err.getvalue()
    rows = json.loads(out.getvalue())
    labels = [r["label"] for r in rows]
    assert len(labels) == len(set(labels)) == len(COMPARE_RUNS) + len(files)
    for label in labels[len(COMPARE_RUNS):]:
        session = json.loads((root / "D" / label / "session.json").read_text())
        embedded = session["scenario"]["user_code"][0]
        assert sources[embedded["filename"]] == embedded["source"]
        assert embedded["filename"].endswith(label)
    shutil.rmtree(root, ignore_errors=True)
    OUTCOMES[("compare-files", "result")] += 1


numbers = st.one_of(st.floats(-3, 3), st.floats(allow_nan=True, allow_infinity=True), st.integers(-5, 5),
                    st.sampled_from([700.0, 1e308, -0.0]))
nested = st.one_of(st.lists(numbers, min_size=0, max_size=8),
                   st.lists(st.lists(numbers, min_size=3, max_size=3), min_size=0, max_size=3),
                   st.lists(st.lists(numbers, min_size=0, max_size=4), min_size=1, max_size=3))


def _verdict(make):
    from kuka_core.session import check_scenario

    try:
        check_scenario(make())
    except ValueError as exc:  # ScenarioError, GainError
        return f"refused: {exc}"
    return "accepted"


@settings(FUZZ, max_examples=300)
@given(field=st.sampled_from(["q0", "goals", "segment_time", "armature", "gains", "event_step", "event_goals"]),
       value=nested, step=st.integers(-3, 10 ** 6), dtype=st.sampled_from([np.float64, np.float32, np.int64]))
def test_numpy_inputs_get_the_verdict_of_the_lists_they_hold(field, value, step, dtype):
    """Issue 16, item 5: a numpy array or number where a list or number goes is accepted or
    refused exactly as the list or number it holds (the same sentence)."""
    from kuka_core import Scenario, make_event

    ragged = isinstance(value, list) and value and isinstance(value[0], list) and len({len(v) for v in value}) > 1
    if ragged:
        value = value[:1]  # (numpy has no ragged arrays)
    with np.errstate(all="ignore"):
        as_array = np.array(value, dtype=dtype) if dtype is not np.int64 else np.nan_to_num(
            np.clip(np.array(value, dtype=np.float64), -100, 100)).astype(np.int64)
    as_list = as_array.tolist()

    def make(v):
        if field == "gains":
            return lambda: Scenario(controller="pd", gains={"P": v})
        if field == "event_step":
            return lambda: Scenario(controller="pd", events=[make_event(np.int64(step) if v is as_array else step,
                                                                        "gains", {"P": 1.0})])
        if field == "event_goals":
            return lambda: Scenario(controller="pd", events=[make_event(3, "goals", {"goals": v})])
        return lambda: Scenario(controller="pd", **{field: v})

    def verdict(v):
        try:
            return _verdict(make(v))
        except ValueError as exc:  # make_event refuses at once
            return f"refused: {exc}"

    got, expected = verdict(as_array), verdict(as_list)
    assert got == expected, (field, as_list)
    OUTCOMES[("numpy", "result" if expected == "accepted" else "refused")] += 1


@settings(FUZZ, max_examples=200)
@given(duration=st.sampled_from(["0.01", "0.02", "1e3", "1e6", "1e12", "1e300", "1e308"]),
       dt=st.sampled_from(["1e-3", "5e-4", "1e-9", "1e-300", "1e-320", "5e-324"]),
       cap=st.sampled_from([None, "1e-6", "0.05", "100", "1e308"]),
       memory=st.sampled_from([10 ** 6, 10 ** 8]),
       out=st.sampled_from([None, "<OUT>", "", "<DANGLING>", "<LONG>", "<DEEP>"]),
       engine=st.sampled_from(["auto", "python"]))
def test_budget_and_out_refusals_come_before_the_first_tick(duration, dt, cap, memory, out, engine):
    """Issue 16, item 4: huge tick counts, caps past any float, runs that do not fit in memory,
    --out names no file system takes: exit 2 with one line before the first tick (never an
    internal error); what passes is a tiny run and writes its folder."""
    from unittest import mock

    from kuka_core.runner import Runner

    argv = ["run", "--controller", "pd", "--duration", duration, "--dt", dt, "--engine", engine, "--json"]
    if cap is not None:
        argv += ["--max-log-gb", cap]
    if out is not None:
        dangling = fresh("dangling")
        if out == "<DANGLING>":
            dangling.symlink_to(TMP / "nowhere")
        argv += ["--out", {"<DANGLING>": str(dangling), "<LONG>": str(TMP / ("x" * 300)),
                           "<DEEP>": str(TMP / "/".join(["y" * 200] * 25))}.get(out, out),
                 "--no-replay"]  # (replay.html is tested on its own: seconds per accepted run here)
    ticks = {"n": 0}
    real = Runner.advance

    def advance(self, n):
        ticks["n"] += 1
        return real(self, n)

    with mock.patch("kuka_core.budget.available_memory_bytes", lambda: memory), \
            mock.patch.object(Runner, "advance", advance):
        code = check("budget", argv)
    if code == 2:
        assert ticks["n"] == 0, argv
    else:
        assert float(duration) <= 0.02 and out not in ("", "<DANGLING>", "<LONG>", "<DEEP>"), argv


RETURNS = ["None", "'abc'", "b'x'", "{}", "{'tau': 0}", "set()", "[0.0] * 7", "[0.0] * 6", "[0.0] * 8", "[]",
           "np.zeros((7, 1))", "np.zeros((1, 7))", "np.zeros((7, 7))", "np.zeros(7, dtype=bool)", "[[0.0] * 7]",
           "7", "0.0", "np.full(7, 1e6)", "[float('nan')] * 7", "(0.0,) * 7", "range(7)", "np.zeros(7).tolist()",
           "np.zeros(7, dtype=np.float32)", "np.arange(7)", "[1] * 7", "['0'] * 7", "[None] * 7", "-q", "dq * 0"]


@settings(FUZZ, max_examples=60)
@given(value=st.sampled_from(RETURNS), at_tick=st.integers(0, 4), engine=st.sampled_from(["python", "auto"]))
def test_a_controller_returning_anything_runs_or_stops_with_file_line_and_what_to_return(value, at_tick, engine):
    """Issue 16, item 6: whatever a user's controller returns (at tick k), the run either goes
    on or stops at that tick with file:line and a sentence that asks for 7 torques; the run's
    JSON is strict."""
    from kuka_core import Runner, Scenario
    from kuka_core.user_controller import UserCode

    path = fresh("law.py")
    path.write_text("import numpy as np\n\n\ndef controller(t, q, dq):\n"
                    f"    if t >= {at_tick} * 0.001 - 1e-12:\n        return {value}\n    return [0.0] * 7\n")
    code = UserCode.from_file(str(path))
    result = Runner(Scenario(controller=code.label, user_code=[code], dt=1e-3, duration=0.006, engine=engine)).run()
    obj = result.to_json()
    json.dumps(obj, allow_nan=False)
    if obj["stopped"]:
        assert obj["stopped_by"] == "user_code" and obj["diverged_reason"].startswith(f"{path.name}:"), obj
        assert "torque" in obj["diverged_reason"], obj["diverged_reason"]
        assert obj["diverged_at_s"] == pytest.approx(at_tick * 1e-3)
    OUTCOMES[("returns", "diverged" if obj["stopped"] else "result")] += 1
    path.unlink()
