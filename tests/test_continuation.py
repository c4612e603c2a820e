"""A run continued from row k of a recorded run (Scenario.q0/dq0/state0, continuation.continue_from)
reproduces the recorded run's later rows."""

from __future__ import annotations

from typing import Literal

import numpy as np
import pytest

from kuka_core import native
from kuka_core.continuation import continue_from
from kuka_core.events import ForceEvent
from kuka_core.runner import Runner
from kuka_core.scenario import Scenario, ScenarioError, make_event

GOALS = [[0.55, 0.2, 0.7], [0.4, -0.3, 0.8]]
ENGINES = ["python"] + (["native"] if native.available() else [])


def _recorded(controller: str, engine: Literal["native", "python"], k: int, dt: float = 2e-3) -> tuple[Scenario, Runner]:
    """A run whose settings change at step k only by a re-plan from the state there (a goals
    event with the same goals and due times), so a continuation from row k plans the same."""
    s = Scenario(controller=controller, goals=GOALS, segment_time=[1.0, 1.0], hold_time=0.5, dt=dt, engine=engine,
                 events=[make_event(k // 2, "gains", {"P": 150.0} if controller == "pd" else {}),
                         make_event(k // 2 + 3, "force", {"force": [0.0, 0.0, -5.0]}),
                         make_event(k, "goals", {"goals": GOALS, "due": [1.0, 2.0]})])
    r = Runner(s)
    r.run()
    return s, r


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("controller", ["pd", "pid"])
def test_continued_run_reproduces_the_recorded_rows(controller: str, engine: Literal["native", "python"]) -> None:
    k = 400  # t = 0.8 s: mid first segment, the arm moving (q̇ ≠ 0), pid's integral ≠ 0
    scenario, rec = _recorded(controller, engine, k)
    cont = continue_from(scenario, rec.log, k)
    c = cont.scenario
    assert cont.t == pytest.approx(0.8)
    assert c.dq0 is not None and np.abs(c.dq0).max() > 0.05  # (a starting velocity that matters)
    # The goals still ahead, due when the recording re-planned them at k (the first segment at least 0.5 s).
    assert c.segment_time == pytest.approx([0.5, 1.0])
    if controller == "pid":
        assert c.state0 is not None and np.abs(c.state0).max() > 1e-6
    assert [e.kind for e in c.events] == ["force"]  # the push in force, from the continued run's first tick
    assert c.gains.get("P") == (150.0 if controller == "pd" else None)
    run = Runner(c)
    run.run()
    assert run.engine == engine
    new, old = run.log, rec.log
    n = len(new)
    assert n == len(old) - k
    # Not bit for bit: the continued clock is j·dt where the recording's was (k + j)·dt, so the
    # min-jerk phase (t − t_k)/T differs by an ulp of t (measured: 4.4e-16 rad in q, 3.7e-15 rad/s
    # in q̇, 3e-12 N·m in τ of up to ~100 N·m, on both engines).
    for name, tol in (("q", 1e-12), ("dq", 1e-11), ("tau", 1e-9)):
        diff = np.abs(new.column(name) - old.column(name)[k:k + n]).max()
        assert diff < tol, (name, diff)
    assert np.array_equal(new.column("q")[0], old.column("q")[k])  # the first row is the recorded one exactly
    assert np.array_equal(new.column("dq")[0], old.column("dq")[k])


def test_dq0_and_state0_are_checked() -> None:
    with pytest.raises(ValueError, match="dq0 must have 7 values"):
        Runner(Scenario(dq0=[0.0, 1.0], duration=0.01))
    with pytest.raises(ScenarioError, match="dq0 must be finite"):
        Scenario(dq0=[float("nan")] * 7, duration=0.01).validate()
    with pytest.raises(ScenarioError, match="state0 has 3 values; controller 'pid' has a state of 7"):
        Runner(Scenario(controller="pid", state0=[0.0, 1.0, 2.0], duration=0.01))
    with pytest.raises(ScenarioError, match="dq0: expected"):
        Scenario(dq0="fast", duration=0.01).validate()  # type: ignore[arg-type]


def test_row_outside_the_log_is_refused() -> None:
    scenario, rec = _recorded("pd", "python", 40, dt=5e-3)
    with pytest.raises(ValueError, match="outside the log"):
        continue_from(scenario, rec.log, len(rec.log))


def test_a_continued_run_saved_as_a_session_re_runs_bit_for_bit(tmp_path) -> None:
    """q0, dq0 and state0 travel in the session (format 4, optional fields): its re-run is the run."""
    from kuka_core.session import load_session, save_session

    scenario, rec = _recorded("pid", "python", 100, dt=5e-3)
    run = Runner(continue_from(scenario, rec.log, 100).scenario)
    run.run()
    path = save_session(tmp_path / "session.json", run)
    again = Runner(load_session(path))
    again.run()
    assert again.scenario.dq0 == run.scenario.dq0 and again.scenario.state0 == run.scenario.state0
    for name in ("q", "dq", "tau"):
        assert np.array_equal(again.log.column(name), run.log.column(name)), name


def test_the_settings_in_force_at_the_row_are_the_continued_runs() -> None:
    """Events of step ≤ k are in force at row k, later ones are not."""
    s = Scenario(controller="pd", goals=GOALS, segment_time=[1.0, 1.0], hold_time=0.2, dt=2e-3, engine="python",
                 events=[make_event(50, "controller", {"name": "impedance", "gains": {}}),
                         make_event(60, "switches", {"joint_damping": True, "saturate": False}),
                         make_event(70, "dt", {"dt": 1e-3}), make_event(80, "force", {"force": [1.0, 0.0, 0.0]}),
                         make_event(90, "force", {"force": [0.0, 0.0, 0.0]}),
                         make_event(100, "gains", {"K": 300.0}), make_event(101, "switches", {"saturate": True})])
    rec = Runner(s)
    rec.run()
    c = continue_from(s, rec.log, 100).scenario
    assert (c.controller, c.gains, c.dt) == ("impedance", {"K": 300.0}, 1e-3)
    assert c.joint_damping is True and c.saturate is False  # (step 101's switch comes after row 100)
    assert c.gravity_comp is None  # the switched-to law's own default, as Runner.switch_controller sets it
    assert c.events == []  # the push ended at step 90: none in force
    push = continue_from(s, rec.log, 85).scenario.events[0]
    assert isinstance(push, ForceEvent) and push.data.force == (1.0, 0.0, 0.0)
    # Past every goal: the last goal in 1 s (as the Runner re-plans a finished task).
    late = continue_from(s, rec.log, len(rec.log) - 1).scenario
    assert late.goals == [GOALS[-1]] and late.segment_time == [1.0]
