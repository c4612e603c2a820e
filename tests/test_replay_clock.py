"""The dashboard's replay logic without a browser (app/replay): the clock (time ↔ row, speed,
frame steps), what a recorded run shows at a moment, its events as a list, the references
and their table. Runs are recorded headlessly and opened from their files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from kuka_lab_app.replay.clock import ReplayClock
from kuka_lab_app.replay.compare import MAX_REFERENCES, References, comparison_rows, sample_at
from kuka_lab_app.replay.event_list import event_rows
from kuka_lab_app.replay.moment import Recording
from kuka_lab_app.replay.plots import thin_rows, with_cursor

from kuka_core import Scenario, make_event, run_scenario
from kuka_core.export import write_run
from kuka_core.runs import open_run
from kuka_core.runs_report import metrics_table

SHORT = {"segment_time": 0.3, "hold_time": 0.1, "dt": 1e-3, "rotor_inertia": False}
GOALS = [[0.5, 0.2, 0.5], [0.4, -0.2, 0.6]]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two recorded runs opened from their folders: pd with a gain change, a goal move and a
    push (events at steps 200, 300, 400), and impedance without events."""
    out = tmp_path_factory.mktemp("runs")
    events = [make_event(200, "gains", {"P": 150.0}), make_event(300, "goals", {"goals": GOALS, "segment_time": 0.2}),
              make_event(400, "force", {"force": [0.0, 0.0, -5.0]}), make_event(500, "force", {"force": [0, 0, 0]})]
    pd = run_scenario(Scenario(controller="pd", robot="iiwa14-course", events=events, **SHORT))
    imp = run_scenario(Scenario(controller="impedance", robot="iiwa14-course", **SHORT))
    write_run(pd, out / "pd", replay=False)
    write_run(imp, out / "imp", replay=False)
    return open_run(out / "pd"), open_run(out / "imp")


# -- the clock --------------------------------------------------------------------------------
def test_row_is_the_last_row_at_or_before_the_time():
    clock = ReplayClock(np.arange(10) * 1e-3)
    assert [clock.row_at(x) for x in (-1.0, 0.0, 0.0004, 0.001, 0.0035, 0.009, 5.0)] == [0, 0, 0, 1, 3, 9, 9]
    assert clock.seek(0.0035) == 0.0035 and clock.row == 3
    assert clock.seek(7.0) == pytest.approx(0.009) and clock.row == 9  # clamped to the log's end
    assert clock.seek(-2.0) == 0.0


def test_playing_advances_by_speed_times_wall_time_and_pauses_at_the_end():
    clock = ReplayClock(np.arange(2001) * 1e-3)  # 2 s
    clock.advance(0.5)
    assert clock.time == 0.0  # paused: nothing moves
    clock.set_speed(4.0)
    clock.play()
    assert clock.advance(0.25) == pytest.approx(1.0)
    clock.set_speed(0.1)
    assert clock.advance(1.0) == pytest.approx(1.1)
    clock.set_speed(2.0)
    assert clock.advance(10.0) == pytest.approx(2.0)
    assert not clock.playing  # stopped at the end
    clock.play()  # from the start again
    assert clock.time == 0.0 and clock.playing


@pytest.mark.parametrize("speed", [0.05, 4.5, math.inf, math.nan])
def test_a_speed_outside_0_1_to_4_is_refused_with_a_sentence(speed):
    clock = ReplayClock(np.arange(10) * 1e-3)
    with pytest.raises(ValueError, match="between 0.1× and 4×"):
        clock.set_speed(speed)
    assert clock.speed == 1.0


def test_a_frame_step_is_one_thirtieth_of_a_second_of_the_run():
    clock = ReplayClock(np.arange(1001) * 1e-3)  # 1 s at 1 kHz: frames every 34 rows (⌈1000/30⌉)
    assert clock.step(1) == pytest.approx(0.034)
    assert clock.step(1) == pytest.approx(0.067)
    assert clock.step(-1) == pytest.approx(0.034)
    assert clock.step(-5) == 0.0  # clamped at the first frame
    clock.seek(0.5)
    clock.play()
    assert clock.step(1) == pytest.approx(0.534) and not clock.playing  # a step pauses
    assert clock.step(1000) == pytest.approx(1.0)  # the last row is the last frame


def test_an_empty_log_cannot_be_replayed():
    with pytest.raises(ValueError, match="at least one row"):
        ReplayClock(np.zeros(0))


# -- a moment of a recorded run ---------------------------------------------------------------
def test_a_moment_is_the_logged_row_and_the_events_in_force(runs):
    pd, _ = runs
    rec = Recording(pd)
    q, x = pd.log.column("q"), pd.log.column("x")
    m = rec.at(0.2505)  # row 250: after the gains event, before the goals event
    assert m.row == 250 and m.t == pytest.approx(0.25)
    np.testing.assert_array_equal(m.q, q[250])
    np.testing.assert_array_equal(m.x, x[250])
    np.testing.assert_allclose(m.goals, np.asarray(pd.scenario.goals))  # the first goals still
    assert m.force is None
    np.testing.assert_array_equal(m.trail[-1], x[250])  # the trail ends at the arm
    assert len(m.trail) == 250 // 20 + 1  # one point per 20 ms
    m = rec.at(0.45)
    np.testing.assert_allclose(m.goals, GOALS)  # moved at step 300
    np.testing.assert_allclose(m.force, [0.0, 0.0, -5.0])  # pushed from step 400
    assert rec.at(0.55).force is None  # released at step 500


def test_the_margin_at_a_moment_is_the_log_s_margin_column_at_that_row(runs):
    pd, _ = runs
    rec = Recording(pd)
    assert pd.margin is not None and pd.log.margin_marks  # a log written now has the column
    for t in (0.05, 0.5):
        m = rec.at(t)
        k = int(np.searchsorted(rec.t, t, side="right") - 1)
        assert m.margin_from_log and m.margin == pd.margin[k]
    assert np.isfinite(pd.margin).all() and 0.0 < pd.margin.max() < 2.0


def test_the_margin_is_the_run_s_largest_when_the_log_has_no_margin_column(runs):
    pd, _ = runs
    marks, pd.log.margin_marks = pd.log.margin_marks, []  # as a log from before the margin column reads
    try:
        m = Recording(pd).at(0.1)
    finally:
        pd.log.margin_marks = marks  # (the fixture is the module's)
    assert m.margin == pytest.approx(pd.metrics["max_stability_margin"]) and not m.margin_from_log


def test_the_events_are_listed_at_the_time_they_took_effect_with_their_values(runs):
    pd, imp = runs
    rows = event_rows(pd.scenario, pd.log.column("t"))
    assert [(r.t, r.kind) for r in rows] == [(pytest.approx(0.2), "gains"), (pytest.approx(0.3), "goal move"),
                                             (pytest.approx(0.4), "push"), (pytest.approx(0.5), "push")]
    assert rows[0].text == "P = 150"
    assert rows[1].text == "goal 1 (0.5, 0.2, 0.5) m; goal 2 (0.4, -0.2, 0.6) m"
    assert rows[2].text == "(0, 0, -5) N, |f| = 5 N" and rows[3].text == "released"
    assert event_rows(imp.scenario, imp.log.column("t")) == []


# -- references -------------------------------------------------------------------------------
def test_at_most_three_references_and_each_can_be_cleared(runs):
    pd, imp = runs
    refs = References()
    for _ in range(MAX_REFERENCES):
        refs.add(Recording(imp))
    with pytest.raises(ValueError, match="3 references are pinned already"):
        refs.add(Recording(pd))
    assert refs.labels() == ["ref 1: impedance · imp", "ref 2: impedance · imp (2)", "ref 3: impedance · imp (3)"]
    assert refs.remove(1) is not None and len(refs) == 2 and refs.remove(5) is None


def test_the_table_is_the_report_s_with_reference_minus_current(runs):
    pd, imp = runs
    refs = References()
    refs.add(Recording(imp))
    rows = comparison_rows(pd, refs)
    assert rows == metrics_table([pd, imp], ["current: pd", "ref 1: impedance · imp"])
    rms = next(r for r in rows if r[0] == "rms tracking error [mm]")
    d_mm = 1e3 * (imp.metrics["rms_error_m"] - pd.metrics["rms_error_m"])
    assert rms[1] == f"{1e3 * pd.metrics['rms_error_m']:.3f}"
    assert rms[2].endswith(f"({d_mm:+.3f})")
    assert comparison_rows(None, refs)[0] == ["", "ref 1: impedance · imp"]  # live: the references alone


def test_a_reference_is_sampled_at_the_current_run_s_times(runs):
    _, imp = runs
    rec = Recording(imp)
    times = np.array([0.0, 0.1234, 0.5, 99.0])
    w = sample_at(rec, times)
    q = imp.log.column("q")
    np.testing.assert_array_equal(w["q"], q[[0, 123, 500, len(q) - 1]])  # after the end: its last row


def test_the_cursor_is_a_vertical_line_at_the_replay_time():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    y = np.array([5.0, 6.0, 7.0, 8.0])
    t2, (y2, cursor) = with_cursor(t, [y], 1.5)
    np.testing.assert_array_equal(t2, [0.0, 1.0, 1.5, 1.5, 1.5, 2.0, 3.0])
    np.testing.assert_array_equal(y2, [5.0, 6.0, 6.0, 6.0, 6.0, 7.0, 8.0])
    np.testing.assert_array_equal(cursor, [0, 0, 0, 1, 0, 0, 0])
    assert list(thin_rows(10, 4)) == [0, 3, 6, 9] and list(thin_rows(11, 4)) == [0, 3, 6, 9, 10]
