"""The log's memory budget: the formula matches what a Runner allocates, and runs over the cap
are refused before anything is allocated (Python API and CLI)."""

from __future__ import annotations

import numpy as np
import pytest

from kuka_core import Log, Runner, Scenario, make_event, run_scenario
from kuka_core.budget import (
    DEFAULT_MAX_LOG_BYTES,
    LogBudgetError,
    bytes_per_tick,
    check_log_budget,
    format_bytes,
    log_bytes,
)

SHORT = {"segment_time": 0.2, "hold_time": 0.1, "dt": 1e-3}


def test_bytes_per_tick_is_the_log_row_plus_the_tabulated_reference():
    # Log docstring: 386 B per tick for n = 7, plus 3 × 7 float64 of reference.
    assert bytes_per_tick(7) == 386 + 168
    assert log_bytes(60_000, 7) == 60_000 * 554
    assert Log(7, 1000).nbytes == 1000 * 386


@pytest.mark.parametrize("controller", ["pd", "impedance"])
def test_formula_bounds_what_a_runner_allocates(controller):
    runner = Runner(Scenario(controller=controller, **SHORT))
    table = runner.controller.schedule._table
    allocated = runner.log.nbytes + sum(a.nbytes for a in table)
    # Joint-space plans tabulate 3×7 per tick, task-space ones 3×3: the formula is the upper one.
    assert allocated <= log_bytes(runner.n_steps + 1, 7)
    if controller == "pd":
        assert allocated >= log_bytes(runner.n_steps, 7)


def test_refusal_says_how_much_the_cap_and_how_to_shorten():
    with pytest.raises(LogBudgetError) as info:
        check_log_budget(12.0, 1e-9, 7)
    msg = str(info.value)
    assert "6.65 TB" in msg and "2 GB cap" in msg and "larger dt" in msg and "segment_time" in msg
    assert info.value.needed_bytes == 12_000_000_000 * 554 and info.value.max_bytes == DEFAULT_MAX_LOG_BYTES
    assert "\n" not in msg


def test_budget_is_exact_at_the_cap():
    ticks = 1000
    assert check_log_budget(1.0, 1e-3, 7, max_bytes=ticks * 554) == ticks * 554
    with pytest.raises(LogBudgetError):
        check_log_budget(1.0, 1e-3, 7, max_bytes=ticks * 554 - 1)


def test_infinite_tick_counts_are_refused_not_overflowed():
    with pytest.raises(LogBudgetError):
        check_log_budget(1e308, 1e-300, 7)


def test_runner_refuses_before_allocating_the_log():
    with pytest.raises(LogBudgetError, match="over the 1 MB cap"):
        Runner(Scenario(controller="pd", dt=1e-3, segment_time=5.0, hold_time=2.0), max_log_bytes=1_000_000)


def test_runner_counts_a_shorter_dt_event_in_the_budget():
    # 0.5 s (two 0.2 s goals and 0.1 s hold) at 1 ms is 277 kB; at 1 µs after an event ~277 MB.
    events = [make_event(10, "dt", {"dt": 1e-6})]
    Runner(Scenario(controller="pd", **SHORT), max_log_bytes=300_000)
    with pytest.raises(LogBudgetError, match="1e-06 s"):
        Runner(Scenario(controller="pd", events=events, **SHORT), max_log_bytes=300_000)


def test_run_scenario_passes_the_cap_through():
    with pytest.raises(LogBudgetError):
        run_scenario(Scenario(controller="pd", **SHORT), max_log_bytes=1000)
    assert len(run_scenario(Scenario(controller="pd", **SHORT), max_log_bytes=10 ** 6).log) == 500


def test_ring_logs_of_the_dashboard_are_not_limited_by_the_run_length():
    runner = Runner(Scenario(controller="pd", dt=1e-9, segment_time=1.0, hold_time=1.0), log_capacity=100, ring=True)
    assert runner.log.capacity == 100


def test_format_bytes_uses_decimal_units():
    assert [format_bytes(v) for v in (554, 23.2e6, 2e9, 6.65e12)] == ["554 B", "23.2 MB", "2 GB", "6.65 TB"]
    assert np.isclose(DEFAULT_MAX_LOG_BYTES, 2e9)
