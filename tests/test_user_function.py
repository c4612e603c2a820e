"""Functions passed from Python as controllers: `run_scenario(scenario, controller=fn)` runs the
live function (the file path's checks, one call per tick, no probes unless asked) and records
its source; the session re-runs bit for bit from `kuka-lab run --session … --allow-code`, as
does `kuka_lab.course.export`; a global that cannot be recorded is named."""

from __future__ import annotations

import math
import socket
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from kuka_core import Runner, Scenario, native, run_scenario
from kuka_core.cli import main
from kuka_core.scenario import ScenarioError
from kuka_core.session import save_session
from kuka_core.user_function import FunctionSpec, function_source, global_names

ENGINES = ["python", "native"] if native.available() else ["python"]
COURSE = {"robot": "iiwa14-course", "dt": 1e-3, "hold_time": 0.5}

P_GAIN = 100.0
TICKS: list[float] = []


def law(t, q, dq, ref, gains):
    return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)


def course_style(t, joint_positions, joint_velocities):
    TICKS.append(t)
    return P_GAIN * (np.zeros((7, 1)) - joint_positions) - 2.0 * joint_velocities


@pytest.mark.parametrize("engine", ENGINES)
def test_a_function_reproduces_the_built_in_pd_and_records_its_source(engine):
    mine = run_scenario(Scenario(engine=engine, **COURSE), controller=law, gains={"P": 100.0, "D": 2.0})
    ref = run_scenario(Scenario(controller="pd", gains={"P": 100.0, "D": 2.0}, engine=engine, **COURSE))
    assert mine.runner.engine == engine and not mine.diverged
    for k in ("q", "dq", "tau"):
        np.testing.assert_allclose(mine.log.column(k), ref.log.column(k), rtol=0, atol=1e-9, err_msg=k)
    (code,) = mine.scenario.user_code
    assert mine.scenario.controller == code.label == "law.py:law"
    assert "def law(t, q, dq, ref, gains):" in code.source and "GAINS = {'P': 100.0, 'D': 2.0}" in code.source


def test_the_function_is_called_once_per_tick_and_not_probed():
    TICKS.clear()
    result = run_scenario(Scenario(duration=0.5, **COURSE), controller=course_style)
    assert len(TICKS) == len(result.log) == 500
    assert math.isnan(result.runner.margin)  # not computed: it would call the function 15 more times
    TICKS.clear()
    probed = run_scenario(Scenario(duration=0.5, **COURSE), controller=FunctionSpec(course_style, probe=True))
    assert len(TICKS) == 500 and 0 < probed.runner.margin < 2  # the probe ran on a copy of TICKS


def test_bad_functions_get_one_sentence():
    with pytest.raises(ScenarioError, match="controller= must be a function"):
        run_scenario(Scenario(**COURSE), controller=3)  # type: ignore[arg-type]
    with pytest.raises(ScenarioError, match="needs dt="):
        run_scenario(Scenario(robot="iiwa14-course"), controller=law)

    def four(t, q, dq, ref):
        return q

    with pytest.raises(ValueError, match="four takes 4 arguments; expected"):
        run_scenario(Scenario(**COURSE), controller=four)


def test_global_names_and_the_recorded_module():
    assert global_names(course_style) == ["TICKS", "P_GAIN", "np"]
    src = function_source(course_style)
    assert src.unrecordable == []
    namespace: dict[str, object] = {}
    exec(compile(src.source, "rec.py", "exec"), namespace)  # noqa: S102 — our own generated source
    assert namespace["P_GAIN"] == 100.0 and namespace["TICKS"] == TICKS and namespace["np"] is np


def rerun(tmp_path: Path, runner: Runner, name: str) -> dict[str, np.ndarray]:
    session = save_session(tmp_path / f"{name}.session.json", runner)
    out = tmp_path / name
    assert main(["run", "--session", str(session), "--allow-code", "--out", str(out)]) == 0
    return dict(np.load(out / "log.npz"))


def test_a_function_s_session_re_runs_bit_for_bit_from_the_cli(tmp_path):
    TICKS.clear()
    result = run_scenario(Scenario(duration=0.3, **COURSE), controller=course_style)
    log = rerun(tmp_path, result.runner, "fn")
    for k in ("q", "dq", "tau"):
        np.testing.assert_array_equal(log[k], result.log.column(k), err_msg=k)


# -- kuka_lab.course.export ------------------------------------------------------------------

course = pytest.importorskip("kuka_lab.course")

N = 2001
save_q = np.zeros((7, N))
save_t = np.zeros(N)
ind = 0
GAINS_P = np.array([100.0] * 7)
TARGET = np.array([[0.5], [0.7], [-0.4], [-1.2], [0.3], [0.6], [0.2]])


def helper(q):
    return TARGET - q


def notebook_pd(t, joint_positions, joint_velocities):
    global ind
    save_q[:, ind] = joint_positions[:, 0]
    save_t[ind] = t
    ind += 1
    return np.diag(GAINS_P) @ helper(joint_positions) - 2.0 * joint_velocities + 0.01 * math.sin(t)


@pytest.fixture
def fast(monkeypatch):
    monkeypatch.setenv("KUKA_LAB_SPEED", "0")
    yield
    course.stop()


def test_course_export_re_runs_bit_for_bit(tmp_path, fast):
    global ind
    ind = 0
    result = course.simulate_robot(notebook_pd, T=2.0)
    assert ind == N and save_t[-1] > 1.99  # the run filled the globals …
    path = course.export(tmp_path / "course.session.json")
    code = result.scenario.user_code[0]
    # … and the session holds them as they were before it (zeros, ind = 0), with the helper
    assert "ind = 0" in code.source and "def helper(q):" in code.source and "_course_t" in code.source
    out = tmp_path / "rerun"
    assert main(["run", "--session", str(path), "--allow-code", "--out", str(out)]) == 0
    log = np.load(out / "log.npz")
    for k in ("q", "dq", "tau"):
        np.testing.assert_array_equal(log[k], result.log.column(k), err_msg=k)


def spins_the_wrist(t, joint_positions, joint_velocities):
    tau = 100.0 * (0.0 - joint_positions) - 5.0 * joint_velocities  # the arm held …
    tau[6, 0] = 0.05 * (200.0 - joint_velocities[6, 0])  # … the last link spun up to 200 rad/s
    return tau


def test_a_course_run_past_the_default_guard_re_runs_from_its_session_without_stopping(tmp_path, fast):
    result = course.simulate_robot(spins_the_wrist, T=0.5)
    dq = result.log.column("dq")
    assert not result.diverged and np.abs(dq[:, 6]).max() > 100.0  # past kuka-lab's default 100 rad/s guard
    assert result.scenario.max_velocity == course.RUNAWAY_VELOCITY  # the course's runaway-only guard, recorded
    path = course.export(tmp_path / "spin.session.json")
    out = tmp_path / "rerun"
    assert main(["run", "--session", str(path), "--allow-code", "--no-replay", "--out", str(out)]) == 0
    log = np.load(out / "log.npz")
    np.testing.assert_array_equal(log["dq"], dq)  # every tick, none stopped by a narrower guard


MODEL = pin.buildModelFromUrdf(str(Path(course.__file__).resolve().parents[1] / "kuka_core" / "models"
                                     / "course-iiwa.urdf"))


def reads_a_model(t, q, dq):
    return -2.0 * dq * MODEL.nq / 7


def test_an_unrecordable_global_is_named_and_the_session_is_replay_only(tmp_path, fast, capsys):
    course.simulate_robot(reads_a_model, T=0.05)
    path = course.export(tmp_path / "model.session.json")
    err = capsys.readouterr().err
    assert "reads_a_model reads 'MODEL', which cannot be written into a session" in err
    assert main(["run", "--session", str(path), "--allow-code", "--out", str(tmp_path / "x")]) != 0
    assert "cannot be written into a session" in capsys.readouterr().err


def test_export_before_any_run_says_so(fast, monkeypatch):
    monkeypatch.setattr(course, "_last", None)
    with pytest.raises(course.CourseError, match="nothing to export yet"):
        course.export("x.json")


# -- the dashboard from Python ------------------------------------------------------------------

def wait_until(predicate, timeout=30.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.05)
    return False


CALLS_A: list[float] = []
CALLS_B: list[float] = []


def lab_pd(t, q, dq, ref, gains):
    CALLS_A.append(t)
    return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)


def test_lab_adds_a_function_to_the_dashboard_and_hot_swaps_it():
    from kuka_lab.lab import Lab

    global lab_pd
    lab = Lab(robot="iiwa14-course")
    try:
        lab.start()
        label = lab.add_controller(lab_pd, gains={"P": 100.0, "D": 2.0})
        assert label == "lab_pd.py:lab_pd" and label in lab.dashboard.panel.controller.options
        lab.set_controller(lab_pd)
        loop = lab.dashboard.loop
        assert wait_until(lambda: loop.runner.controller.name == label and len(CALLS_A) > 50)

        def lab_pd(t, q, dq, ref, gains):  # the cell re-run: a new version, the same name
            CALLS_B.append(t)
            return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)

        lab.set_controller(lab_pd)
        assert wait_until(lambda: len(CALLS_B) > 50)
        n_a = len(CALLS_A)
        time.sleep(0.3)
        assert len(CALLS_A) == n_a  # the old version is no longer called
        assert CALLS_B[0] >= CALLS_A[-1]  # it took over at a later tick
        assert loop.runner.controller.gains.P == 100.0  # the gains declared with add_controller kept
    finally:
        port = lab.dashboard.port
        lab.stop()
    with socket.socket() as s:
        s.bind(("127.0.0.1", port))


def strided_column(t, joint_positions, joint_velocities):
    out = np.zeros((7, 3))  # the torque in column 1 of a (7, 3) array: a (7, 1) view with a row stride of 24 B
    out[:, 1:2] = P_GAIN * (np.zeros((7, 1)) - joint_positions) - 2.0 * joint_velocities
    return out[:, 1:2]


@pytest.mark.parametrize("engine", ENGINES)
def test_a_column_result_of_any_layout_is_read_as_it_is(engine):
    """A course function's (7, 1) result goes to the compiled loop as it is (no reshape): a
    column view into a wider array must be read with its own strides."""
    TICKS.clear()
    mine = run_scenario(Scenario(duration=0.3, engine=engine, **COURSE), controller=strided_column)
    ref = run_scenario(Scenario(duration=0.3, engine=engine, **COURSE), controller=course_style)
    assert len(mine.log) == len(ref.log) == 300 and not mine.diverged
    assert np.array_equal(mine.log.column("tau"), ref.log.column("tau"))
