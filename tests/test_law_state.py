"""Laws with state (`Controller.state`, `next_state`): zero at the start, kept across gain
events, advanced once per accepted tick, logged (columns state0…), replayed bit for bit.
A small Python law with an integral is enough here (the Python engine); the compiled path
is checked on a built-in with state (pid) in tests/test_pid.py."""

from __future__ import annotations

import numpy as np
import pytest

from kuka_core import Runner, Scenario, make_event, native
from kuka_core.controllers import CONTROLLERS, PD
from kuka_core.export import log_columns, log_csv

DT = 1e-3


class IntegralPD(PD):
    """PD plus a state s = ∫(θd − θ)dt [rad·s] and τ += 5·s (a test law, not a built-in)."""

    name = "integral_pd_test"

    def state_size(self) -> int:
        return self.n

    def compute(self, t, q, dq):  # type: ignore[no-untyped-def]
        return super().compute(t, q, dq) + 5.0 * self.state

    def next_state(self, t, q, dq, dt):  # type: ignore[no-untyped-def]
        assert self.schedule is not None
        return self.state + dt * (self.schedule.sample(t)[0] - q)


@pytest.fixture
def registered(monkeypatch):
    monkeypatch.setitem(CONTROLLERS, IntegralPD.name, IntegralPD)
    return IntegralPD.name


def _scenario(name: str, **kw) -> Scenario:
    return Scenario(controller=name, robot="iiwa14-course", dt=DT, segment_time=0.6, hold_time=0.2, **kw)


def test_the_state_is_the_integral_of_the_logged_error_and_is_logged_before_each_update(registered):
    runner = Runner(_scenario(registered))
    assert runner.engine == "python"  # (a registered class with a state: the callback keeps none)
    if native.available():
        assert "has a state" in (native.unsupported_reason(runner.robot, runner.controller) or "")
    runner.run()
    log = runner.log
    assert log.n_state == 7
    e = log.column("q_des") - log.column("q")
    # Row k holds the state at the start of tick k: the sum of dt·e over the rows before it.
    expected = np.vstack([np.zeros(7), np.cumsum(DT * e, axis=0)[:-1]])
    np.testing.assert_allclose(log.column("state"), expected, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(runner.controller.state, np.sum(DT * e, axis=0), rtol=1e-12, atol=1e-15)
    assert np.abs(runner.controller.state).max() > 1e-6  # it really integrated something


def test_a_gain_event_keeps_the_state_and_a_new_run_starts_at_zero(registered):
    step = 500
    with_event = Runner(_scenario(registered, events=[make_event(step, "gains", {"P": 150.0})]))
    with_event.run()
    state = with_event.log.column("state")
    # Continuous across the event: the jump at the event row is one tick's dt·e, no reset.
    e = with_event.log.column("q_des")[step - 1] - with_event.log.column("q")[step - 1]
    np.testing.assert_allclose(state[step] - state[step - 1], DT * e, rtol=1e-12, atol=1e-15)
    assert np.abs(state[step]).max() > 1e-6
    again = Runner(_scenario(registered))  # a Reset builds a new controller: zero
    np.testing.assert_array_equal(again.controller.state, np.zeros(7))


def test_the_same_scenario_with_state_gives_the_same_log_bit_for_bit_and_csv_columns(registered):
    scenario = _scenario(registered, events=[make_event(300, "force", {"force": [0.0, 20.0, 0.0]})])
    a, b = Runner(scenario), Runner(scenario)
    a.run()
    b.run()
    assert log_csv(a.log) == log_csv(b.log)
    header = log_csv(a.log).split(b"\n", 1)[0].decode().split(",")
    assert header == log_columns(7, 7) and header[-8:] == [*(f"state{i}" for i in range(7)), "margin"]


def test_a_pure_law_logs_no_state_columns():
    runner = Runner(Scenario(controller="pd", robot="iiwa14-course", dt=DT, segment_time=0.3, hold_time=0.1))
    runner.run()
    assert runner.log.n_state == 0 and "state" not in runner.log.arrays
    assert log_csv(runner.log).split(b"\n", 1)[0].decode().split(",")[-2:] == ["at_limit", "margin"]
