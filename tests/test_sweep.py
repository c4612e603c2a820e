"""Sweeps from Python: axes, a study's runs and ids, the results table and folder, resuming,
re-running a row bit for bit, and the refusals (one sentence each, nothing written)."""

from __future__ import annotations

import json
import math

import msgspec
import numpy as np
import pyarrow.parquet as pq
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import kuka_core
from kuka_core import Scenario, load_session, run_scenario
from kuka_core.export import log_csv
from kuka_core.sweep import SweepError, make_axis
from kuka_core.sweep.folder import JOURNAL, ResultsFolder, read_journal
from kuka_core.sweep.grid import parse_axis
from kuka_core.sweep.ids import run_id
from kuka_core.sweep.spec import make_study, study_from_mapping
from kuka_core.sweep.study import check_study, jobs

# Short runs of the course's task (0.8 s simulated at 1 kHz): the sweep machinery, not the physics.
TASK = {"robot": "iiwa14-course", "controller": "pd", "dt": 1e-3, "segment_time": 0.3, "hold_time": 0.2}


def test_a_range_axis_has_n_values_from_a_to_b_with_both_ends():
    axis = parse_axis("D=0.5:8:9")
    assert axis.name == "D" and axis.is_gain and axis.joint is None
    assert axis.values == pytest.approx(np.linspace(0.5, 8, 9).tolist(), abs=0)
    assert axis.values[0] == 0.5 and axis.values[-1] == 8.0 and axis.values[1] == 0.5 + 7.5 / 8


def test_a_log_grid_is_geometric_and_a_list_keeps_its_order():
    axis = parse_axis("P=10:1000:3", log=True)
    assert axis.values == pytest.approx([10.0, 100.0, 1000.0], rel=1e-12) and axis.log
    assert parse_axis("P=200,50,100").values == [200.0, 50.0, 100.0]
    assert parse_axis("P=1,0").values == [1.0, 0.0]  # numbers, not the switch words


def test_a_per_joint_axis_names_its_joint_and_a_field_axis_its_kind():
    assert parse_axis("D[6]=1,2").joint == 6 and parse_axis("D[6]=1,2").gain == "D"
    assert parse_axis("rotor_inertia=on,off").values == [True, False]
    assert parse_axis("dt=0.001,0.002").kind == "float" and not parse_axis("dt=0.001").is_gain
    assert parse_axis("gains.joint_damping=true,false").is_gain  # impedance's gain, not the field


@pytest.mark.parametrize(("text", "words"), [
    ("P=", "the grid is empty"), ("P=1:10:0", "is empty (n = 0)"), ("P", "needs NAME=VALUES"),
    ("P=1:x:3", "'x' is not a number"), ("P=1:10:2.5", "must be a whole number"),
    ("dt[2]=1,2", "only a gain can be varied per joint"), ("rotor_inertia=maybe", "expected on/off"),
    ("P=1,,2", "has an empty value"), ("P=50,100,", "has an empty value")])
def test_a_bad_axis_is_one_sentence(text, words):
    with pytest.raises(SweepError, match=None) as exc:
        parse_axis(text)
    assert words in str(exc.value) and "\n" not in str(exc.value)


def test_a_grid_is_the_product_and_each_run_a_scenario_with_those_gains():
    study = make_study(TASK, [make_axis("P", [50, 100]), make_axis("D", "1:3:3")])
    assert study.count() == 6
    runs = list(jobs(study))
    assert [j.index for j in runs] == list(range(6))
    assert [(j.scenario.gains["P"], j.scenario.gains["D"]) for j in runs] == [
        (50.0, 1.0), (50.0, 2.0), (50.0, 3.0), (100.0, 1.0), (100.0, 2.0), (100.0, 3.0)]
    assert runs[0].varied == {"P": 50.0, "D": 1.0}
    assert all(j.scenario.robot == "iiwa14-course" and j.scenario.dt == 1e-3 for j in runs)
    assert len({j.run_id for j in runs}) == 6


def test_run_ids_are_the_scenario_s_content():
    a = Scenario(robot="iiwa14-course", gains={"P": 100.0, "D": 2.0})
    b = Scenario(robot="iiwa14-course", gains={"D": 2.0, "P": 100.0})  # same gains, other order
    c = Scenario(robot="iiwa14-course", gains={"P": 100.0, "D": 2.5})
    assert run_id(a) == run_id(b) != run_id(c)
    assert len(run_id(a)) == 16 and int(run_id(a), 16) >= 0


def test_a_per_joint_axis_changes_that_joint_of_the_default_gains_only():
    study = make_study(TASK, [make_axis("D[6]", [0.5, 4.0])])
    runs = list(jobs(study))
    # iiwa14-course keeps the course's D = 2 on every joint: D[6] replaces the wrist's only.
    assert runs[0].scenario.gains["D"] == [2.0] * 6 + [0.5]
    assert runs[1].scenario.gains["D"] == [2.0] * 6 + [4.0]


def test_a_gain_axis_varies_only_the_controllers_that_have_it():
    study = make_study({**TASK, "controller": "pd"}, [make_axis("controller", ["pd", "computed_torque"]),
                                                      make_axis("P", [50, 100, 200])])
    study = msgspec.structs.replace(study, fixed={k: v for k, v in study.fixed.items() if k != "controller"})
    runs = list(jobs(study))
    assert study.count() == len(runs) == 3 + 1  # computed_torque has Kp/Kd, not P: one run
    assert [j.scenario.controller for j in runs] == ["pd", "pd", "pd", "computed_torque"]
    assert "P" not in runs[-1].scenario.gains and "P" not in runs[-1].varied
    # (the product 2 × 3 is not the count: the message says so, with the count per controller)
    assert study.describe_count() == ("2 controller × 3 P → 4 runs (pd 3, computed_torque 1: a gain is varied "
                                      "only for the controllers that have it)")
    assert study.describe_recorded(4) == study.describe_count()
    assert study.describe_recorded(1).startswith("1 recorded of 2 controller × 3 P → 4 runs")


def test_samples_are_seeded_and_drawn_inside_the_ranges():
    axes = [make_axis("P", "10:1000", log=True), make_axis("D", "0.5:8"), make_axis("rotor_inertia", [True, False])]
    a = list(jobs(make_study(TASK, axes, samples=20, seed=3)))
    b = list(jobs(make_study(TASK, axes, samples=20, seed=3)))
    c = list(jobs(make_study(TASK, axes, samples=20, seed=4)))
    assert [j.run_id for j in a] == [j.run_id for j in b] != [j.run_id for j in c]
    assert len(a) == 20
    assert all(10 <= j.varied["P"] <= 1000 and 0.5 <= j.varied["D"] <= 8 for j in a)
    assert {j.varied["rotor_inertia"] for j in a} == {True, False}
    # log-uniform: about half of the draws below the geometric middle, 100
    assert 4 <= sum(j.varied["P"] < 100 for j in a) <= 16


def test_a_study_file_gives_the_same_study_as_the_keys(tmp_path):
    path = tmp_path / "study.toml"
    path.write_text('robot = "iiwa14-course"\ncontroller = "pd"\ndt = 0.001\nsegment_time = 0.3\nhold_time = 0.2\n'
                    '[grid]\nP = [50, 100]\nD = "1:3:3"\n[switches]\nrotor_inertia = [true, false]\n')
    from kuka_core.sweep.spec import read_study_file

    from_file = study_from_mapping(read_study_file(path))
    from_keys = study_from_mapping({**TASK, "grid": {"P": "50,100", "D": [1, 2, 3]},
                                    "switches": {"rotor_inertia": [True, False]}})
    assert from_file.study_id() == from_keys.study_id()
    assert from_file.count() == 12


@pytest.mark.parametrize(("spec", "words"), [
    ({"grid": {"Q": [1, 2]}}, "unknown gain 'Q' (pd has P, D)"),
    ({"grid": {"D[7]": [1, 2]}}, "D[7]: iiwa14-course has 7 joints, so a joint index is 0 … 6"),
    ({"grid": {"P": [-1, 2]}}, "P=-1.0: pd gains:"),
    ({"grid": {"P": "10:20"}}, "without a count"),
    ({"grid": {"robot": ["iiwa14", "nope"]}}, "unknown robot 'nope'"),
    ({"grid": {"dt": [0.001, -1.0]}}, "dt=-1.0:"),
    ({"colour": "red"}, "colour: unknown key"),
])
def test_a_study_that_cannot_run_is_refused_before_any_run(spec, words):
    base = {k: v for k, v in TASK.items() if k not in spec.get("grid", {})}
    with pytest.raises(SweepError) as exc:
        check_study(study_from_mapping({**base, **spec}))
    assert words in str(exc.value), str(exc.value)
    assert "\n" not in str(exc.value)


def test_a_huge_study_says_how_many_runs_and_asks_for_yes(tmp_path):
    out = tmp_path / "big"
    with pytest.raises(SweepError) as exc:
        kuka_core.sweep(**TASK, grid={"P": "1:100:1000", "D": "1:10:10000"}, out=out)
    assert "10,000,000 runs" in str(exc.value) and "--yes" in str(exc.value)
    assert not out.exists()  # nothing written


@pytest.fixture(scope="module")
def swept(tmp_path_factory):
    """A 2 × 3 grid of P and D run in this process (workers=0), into a folder."""
    out = tmp_path_factory.mktemp("sweep") / "pd"
    table = kuka_core.sweep(**TASK, grid={"P": [50, 200], "D": "0.5:4:3"}, out=out, workers=0)
    return out, table


def test_the_python_api_returns_one_row_per_run_with_the_varied_columns(swept):
    _out, table = swept
    assert table.num_rows == 6
    cols = table.column_names
    assert cols[:4] == ["index", "run_id", "P", "D"]
    for name in ("rms_error_m", "error_at_goal_1_m", "error_at_goal_2_m", "max_goal_error_m", "settling_time_s",
                 "max_stability_margin", "diverged", "diverged_at_s", "diverged_reason", "wall_s", "sim_wall_s"):
        assert name in cols, name
    rows = table.to_pylist()
    assert [(r["P"], r["D"]) for r in rows] == [(50.0, 0.5), (50.0, 2.25), (50.0, 4.0), (200.0, 0.5),
                                                (200.0, 2.25), (200.0, 4.0)]
    assert all(r["diverged"] is False and r["error"] is None for r in rows)
    assert all(r["max_goal_error_m"] == max(r["error_at_goal_1_m"], r["error_at_goal_2_m"]) for r in rows)
    # the margin grows with D (dt·D/M dominates it here), at each P
    for p in (0, 3):
        assert rows[p]["max_stability_margin"] < rows[p + 1]["max_stability_margin"] < rows[p + 2]["max_stability_margin"]


def test_a_row_holds_the_metrics_of_the_same_scenario_run_alone(swept):
    _out, table = swept
    row = table.to_pylist()[4]
    alone = run_scenario(Scenario(**TASK, gains={"P": 200.0, "D": 2.25})).to_json()
    assert row["rms_error_m"] == alone["metrics"]["rms_error_m"]  # bit for bit
    assert row["max_stability_margin"] == alone["metrics"]["max_stability_margin"]
    assert [row["error_at_goal_1_m"], row["error_at_goal_2_m"]] == alone["metrics"]["error_at_goal_m"]


def test_the_folder_has_parquet_csv_report_and_a_session_per_run(swept):
    out, table = swept
    assert pq.read_table(out / "results.parquet").equals(table)
    csv_lines = (out / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 7 and csv_lines[0].startswith('"index","run_id","P","D"')
    page = (out / "report.html").read_text()
    assert "Stability map over P × D" in page and "Best runs" in page and '<script src="http' not in page
    assert '"type":"heatmap"' in page and '"type":"contour"' in page  # the maps and the margin = 2 line
    for rid in table.column("run_id").to_pylist():
        assert (out / "runs" / rid / "session.json").is_file()
    assert len(read_journal(out / JOURNAL)) == 6



def test_a_sampled_study_maps_every_run_in_one_panel_and_a_gridded_one_slices_by_the_other_axis():
    """With --samples every run draws its own values, so the axes beyond the map's two are no
    panels (one run each, as it was); a grid's third axis still makes one panel per value."""
    from kuka_core.sweep.driver import run_sweep
    from kuka_core.sweep.report import sweep_report

    sampled = study_from_mapping({**TASK, "grid": {"P": "50:300", "D": "1:6", "D[6]": "0.5:2"}, "samples": 6,
                                  "seed": 3})
    page = sweep_report(run_sweep(sampled, None, workers=0).table, sampled)
    assert "all runs" in page and "D[6] = " not in page
    assert "D[6] was drawn for each run too" in page
    grid = study_from_mapping({**TASK, "grid": {"P": [50, 100], "D": [1, 2], "D[6]": [0.5, 1.25]}})
    page = sweep_report(run_sweep(grid, None, workers=0).table, grid)
    assert "D[6] = 0.5" in page and "D[6] = 1.25" in page and "all runs" not in page

def test_a_row_s_session_re_runs_its_log_bit_for_bit(swept):
    out, table = swept
    row = table.to_pylist()[2]
    replay = run_scenario(load_session(out / "runs" / row["run_id"] / "session.json"))
    direct = run_scenario(Scenario(**TASK, gains={"P": 50.0, "D": 4.0}))
    assert log_csv(replay.log) == log_csv(direct.log)
    assert replay.to_json()["metrics"]["rms_error_m"] == row["rms_error_m"]


def test_the_same_sweep_again_runs_nothing_and_gives_the_same_table(swept):
    out, table = swept
    from kuka_core.sweep.driver import run_sweep

    study = study_from_mapping({**TASK, "grid": {"P": [50, 200], "D": "0.5:4:3"}})
    again = run_sweep(study, out, workers=0)
    assert again.ran == 0 and again.skipped == 6
    assert again.table.equals(table)


def test_a_bigger_grid_in_the_same_folder_is_another_study_and_refused(swept):
    out, _table = swept
    before = (out / JOURNAL).read_bytes()
    with pytest.raises(SweepError) as exc:
        kuka_core.sweep(**TASK, grid={"P": [50, 200, 400], "D": "0.5:4:3"}, out=out, workers=0)
    assert "holds the results of another study" in str(exc.value)
    assert "its P has 2 values, this one 3" in str(exc.value)  # (and says how it differs)
    assert (out / JOURNAL).read_bytes() == before


@pytest.mark.parametrize(("change", "words"), [
    ({"grid": {"P": [50, 300], "D": "0.5:4:3"}}, "the values of P differ"),
    ({"grid": {"P": [50, 200]}}, "it varies P, D, this one P"),
    ({"grid": {"P": [50, 200], "D": "0.5:4:3"}, "dt": 2e-3}, "fixed dt: 0.001 there, 0.002 here"),
    ({"grid": {"P": [50, 200], "D": "0.5:4:3"}, "hold_time": None}, "fixed hold_time: 0.2 there, not set here"),
])
def test_a_refused_folder_says_how_its_study_differs(swept, change, words):
    from kuka_core.sweep.folder import what_differs
    from kuka_core.sweep.study import Study

    out, _table = swept
    recorded = json.loads((out / "study.json").read_text())["study"]
    args = {**TASK, **change}
    args = {k: v for k, v in args.items() if v is not None}
    study = study_from_mapping(args)
    assert isinstance(study, Study) and words in what_differs(recorded, study)


def test_a_changed_controller_file_is_named_as_what_differs(tmp_path):
    from kuka_core.sweep.folder import what_differs

    law = tmp_path / "my_pd.py"
    law.write_text("import numpy as np\ndef controller(state, gains):\n    return gains['P'] * (state.q_des - state.q)\n")
    first = study_from_mapping({**TASK, "controller": str(law), "grid": {"P": [50, 100]}})
    law.write_text(law.read_text() + "# tuned\n")
    second = study_from_mapping({**TASK, "controller": str(law), "grid": {"P": [50, 100]}})
    assert first.study_id() != second.study_id()
    assert "the code of" in what_differs(msgspec.to_builtins(first), second)


def test_a_killed_write_s_half_line_is_dropped_and_the_run_done_again(tmp_path):
    out = tmp_path / "half"
    spec = {**TASK, "grid": {"P": [50, 100, 200]}}
    kuka_core.sweep(**spec, out=out, workers=0)
    lines = (out / JOURNAL).read_bytes().splitlines(keepends=True)
    (out / JOURNAL).write_bytes(lines[0] + lines[1] + lines[2][:40])  # the third line cut by a kill
    from kuka_core.sweep.driver import run_sweep

    result = run_sweep(study_from_mapping(spec), out, workers=0)
    assert result.ran == 1 and result.skipped == 2 and result.table.num_rows == 3
    assert all(json.loads(line) for line in (out / JOURNAL).read_text().splitlines())


def test_a_diverging_run_is_a_row_with_its_time_and_reason(tmp_path):
    # D far past the wrist's bound on the light course arm: dt·D/M ≈ 0.001·40/0.0018 ≫ 2
    table = kuka_core.sweep(**TASK, grid={"D": [2.0, 40.0]}, workers=0)
    stable, unstable = table.to_pylist()
    assert stable["diverged"] is False and stable["max_stability_margin"] < 2
    assert unstable["diverged"] is True and unstable["max_stability_margin"] >= 2
    assert 0 < unstable["diverged_at_s"] < 0.8 and unstable["diverged_reason"]
    assert unstable["max_goal_error_m"] is None or math.isfinite(unstable["max_goal_error_m"])


def test_an_unwritable_folder_is_refused_with_nothing_run(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(SweepError) as exc:
        kuka_core.sweep(**TASK, grid={"P": [50, 100]}, out=blocker / "sub", workers=0)
    assert "is a file, not a directory" in str(exc.value)


def test_results_that_cannot_be_written_are_said_and_written_by_the_next_call(tmp_path, monkeypatch):
    from kuka_core.sweep import driver

    spec = {**TASK, "grid": {"P": [50, 100]}}
    out = tmp_path / "full"

    def full_disk(*_args, **_kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(driver, "write_results", full_disk)
    first = driver.run_sweep(study_from_mapping(spec), out, workers=0)
    assert first.ran == 2 and "No space left on device" in first.export_error and not first.files
    assert not (out / "results.parquet").exists() and len(read_journal(out / JOURNAL)) == 2
    monkeypatch.undo()
    again = driver.run_sweep(study_from_mapping(spec), out, workers=0)
    assert again.ran == 0 and again.export_error is None and pq.read_table(out / "results.parquet").num_rows == 2


@settings(max_examples=300, deadline=None)
@given(text=st.text(alphabet="PD[]6=,:.-+e0123456789 naif_x", max_size=24), log=st.booleans())
def test_any_axis_text_is_an_axis_or_one_sentence(text, log):
    """Whatever is typed after --grid: an Axis with finite values, or a SweepError of one line."""
    try:
        axis = parse_axis(text, log=log)
    except SweepError as exc:
        assert str(exc) and "\n" not in str(exc)
        return
    assert axis.values or axis.low is not None
    for v in axis.values:
        assert isinstance(v, (bool, float, str)) and (not isinstance(v, float) or math.isfinite(v))


def test_one_axis_of_more_than_a_million_values_is_refused_before_it_is_made():
    with pytest.raises(SweepError) as exc:
        parse_axis("P=1:2:1000001")
    assert "1,000,001 values on one axis" in str(exc.value) and "n ≤ 1,000,000" in str(exc.value)


def _listener(reply: bytes):
    """A TCP server on a free loopback port that answers every connection with `reply`."""
    import socket
    import threading

    srv = socket.create_server(("127.0.0.1", 0))

    def serve() -> None:
        while True:
            try:
                conn, _ = srv.accept()
            except OSError:
                return
            with conn:
                conn.recv(64)
                conn.sendall(reply)

    threading.Thread(target=serve, daemon=True).start()
    return srv


def test_a_ray_address_where_something_else_listens_is_refused_at_once():
    """ray.init waits forever on a port where a web server listens (a dashboard's, say): the
    address must be a gRPC server, which answers HTTP/2's preface with a SETTINGS frame."""
    from kuka_core.sweep.backends import check_ray_address
    from kuka_core.sweep.errors import SweepError

    web = _listener(b"HTTP/1.1 400 Bad Request\r\nContent-Length: 0\r\n\r\n")
    grpc_like = _listener(bytes([0, 0, 0, 4, 0, 0, 0, 0, 0]))  # an empty SETTINGS frame, as a gRPC server sends
    try:
        with pytest.raises(SweepError, match="not a Ray cluster"):
            check_ray_address(f"127.0.0.1:{web.getsockname()[1]}")
        check_ray_address(f"127.0.0.1:{grpc_like.getsockname()[1]}")  # (no error: ray.init may try it)
    finally:
        web.close()
        grpc_like.close()


def test_a_second_sweep_into_a_folder_in_use_is_refused_and_changes_nothing(tmp_path):
    """Two sweeps on one folder at once ran the same runs twice (409 journal lines for 400
    runs): the first holds a lock on the journal while it runs, the second is one sentence."""
    study = make_study(TASK, [make_axis("P", [50, 100])])
    out = tmp_path / "d"
    first = ResultsFolder(out, study, study.count())
    first.open()
    try:
        before = (out / JOURNAL).read_bytes()
        with pytest.raises(SweepError, match="another sweep is writing to .* now"):
            kuka_core.sweep(out=out, workers=0, grid={"P": [50, 100]}, **TASK)
        assert (out / JOURNAL).read_bytes() == before and not (out / "results.parquet").exists()
    finally:
        first.close()
    table = kuka_core.sweep(out=out, workers=0, grid={"P": [50, 100]}, **TASK)  # (released: it runs)
    assert table.num_rows == 2


def test_the_report_s_panels_share_one_colour_scale():
    """Each panel of a map used to scale its colours to its own values while only the first
    showed a colour bar: the same colour meant other values in other panels."""
    from kuka_core.sweep.driver import run_sweep
    from kuka_core.sweep.report import _maps, _slices

    study = study_from_mapping({**TASK, "grid": {"P": [50, 100], "D": [1, 2], "D[6]": [0.5, 1.25]}})
    rows = run_sweep(study, None, workers=0).table.to_pylist()
    x, y, d6 = study.axes
    fig = _maps(rows, x, y, _slices(rows, [d6]), "error", False)
    heat = [t for t in fig["data"] if t["type"] == "heatmap"]
    logs = [math.log10(r["max_goal_error_m"] * 1e3) for r in rows]
    assert len(heat) == 2 and max(logs) - min(logs) > 0.01
    for t in heat:  # (both: the range over all eight runs, not over their own four)
        assert (t["zmin"], t["zmax"]) == pytest.approx((min(logs), max(logs)))


def test_the_stability_map_tells_runs_held_by_the_torque_limits_from_stable_ones():
    """A run whose margin reached 2 but which saturation kept bounded (not stopped) was drawn
    '○ stable (measured)' while the best-runs table called it unstable: it is its own marker."""
    from kuka_core.sweep.grid import Axis
    from kuka_core.sweep.report import _maps

    x, y = Axis(name="P", values=[50.0, 100.0]), Axis(name="D", values=[1.0, 4.0])
    rows = [{"P": p, "D": d, "diverged": d > 3 and p > 60, "max_stability_margin": 0.4 * d * (1 + p / 100),
             "max_goal_error_m": 1e-3, "error": None} for p in (50.0, 100.0) for d in (1.0, 4.0)]
    fig = _maps(rows, x, y, [("all runs", rows)], "margin", False)
    marks = {t["name"]: list(zip(t["x"], t["y"], strict=True)) for t in fig["data"] if t["type"] == "scatter"}
    assert marks["diverged (measured)"] == [(100.0, 4.0)]
    assert marks["margin ≥ 2, held by the torque limits"] == [(50.0, 4.0)]  # margin 2.4, not diverged
    assert sorted(marks["stable (measured)"]) == [(50.0, 1.0), (100.0, 1.0)]


def test_the_journal_is_fsynced_once_per_interval_and_at_the_end_not_per_run(tmp_path, monkeypatch):
    """An fsync per run cost the sweep's process ~1 ms of CPU per run (taken from the workers):
    the journal is synced when the last sync is `SYNC_EVERY_S` old, and when the folder closes."""
    from kuka_core.sweep import folder as folder_module

    synced: list[int] = []
    real_fsync = folder_module.os.fsync
    monkeypatch.setattr(folder_module.os, "fsync", lambda fd: (synced.append(fd), real_fsync(fd))[1])
    clock = [1000.0]
    monkeypatch.setattr(folder_module.time, "monotonic", lambda: clock[0])
    study = make_study(TASK, [make_axis("P", [50, 100])])
    f = ResultsFolder(tmp_path / "d", study, 2)
    f.open()
    for k in range(50):  # 50 runs within one interval: the first line is synced, the rest wait
        f.record({"index": k, "run_id": f"r{k}"}, b"{}")
        clock[0] += folder_module.SYNC_EVERY_S / 100
    assert len(synced) == 1
    clock[0] += folder_module.SYNC_EVERY_S
    f.record({"index": 50, "run_id": "r50"}, None)  # the interval passed: this line syncs
    assert len(synced) == 2
    f.close()
    assert len(synced) == 3  # (and the end)
    assert [r["index"] for r in read_journal(tmp_path / "d" / JOURNAL)] == list(range(51))
    assert (tmp_path / "d" / "runs" / "r49" / "session.json").read_bytes() == b"{}"


@pytest.mark.parametrize(("run_s", "left", "workers", "expected"), [
    (None, 1000, 2, 1),      # no run has ended yet: one run per task
    (0.015, 1000, 2, 3),     # 15 ms runs: three fill the 50 ms a task aims at
    (0.001, 10_000, 2, 16),  # very short runs: at most MAX_TASK_RUNS
    (5.0, 1000, 2, 1),       # long runs: one each
    (0.015, 11, 2, 1),       # the last runs: one per task, so that the workers end together
    (0.015, 12, 2, 2),
    (0.015, None, 2, 3),     # the count not known
])
def test_a_pool_task_holds_as_many_runs_as_fill_its_time_and_single_runs_at_the_end(run_s, left, workers, expected):
    from kuka_core.sweep.backends import task_runs

    assert task_runs(run_s, left, workers) == expected


def test_a_pool_of_tasks_of_several_runs_gives_every_run_once_with_the_rows_of_one_process(tmp_path):
    """Short runs go several to a task: the tasks really hold several runs (the last ones one
    each), every run comes back once, and the rows equal those made in this process."""
    from kuka_core.sweep.backends import LocalPool
    from kuka_core.sweep.driver import _payloads

    short = {**TASK, "segment_time": 0.05, "hold_time": 0.02}  # ~2 ms runs
    study = make_study(short, [make_axis("P", [40.0 + 2 * k for k in range(40)])])
    pool = LocalPool(2, study.robots())
    sizes: list[int] = []
    submit = pool.executor.submit
    pool.executor.submit = lambda fn, chunk, *a: (sizes.append(len(chunk)), submit(fn, chunk, *a))[1]  # type: ignore[method-assign]
    try:
        pooled = [r["row"] for r in pool.results(_payloads(study, set()), 40)]
    finally:
        pool.close()
    assert sum(sizes) == 40 and max(sizes) > 1 and sizes[-1] == 1, sizes
    assert sorted(r["index"] for r in pooled) == list(range(40))
    inline = kuka_core.sweep(out=tmp_path / "inline", workers=0, grid={"P": [40.0 + 2 * k for k in range(40)]},
                             **short).to_pylist()
    timing = {"wall_s", "setup_s", "sim_wall_s", "worker_pid"}
    by_index = {r["index"]: {k: v for k, v in r.items() if k not in timing} for r in pooled}
    assert [by_index[r["index"]] == {k: v for k, v in r.items() if k not in timing} for r in inline] == [True] * 40


def _report_rows(diverging_d: float = 3.0):
    """A P × D table as the journal holds it: a run diverges at D > `diverging_d` with P > 60."""
    return [{"P": p, "D": d, "diverged": d > diverging_d and p > 60, "max_stability_margin": 0.4 * d * (1 + p / 100),
             "max_goal_error_m": None if d > diverging_d and p > 60 else 1e-3 * p / 50, "settling_time_s": None,
             "error": None, "saturation_time_s": 0.1} for p in (50.0, 100.0) for d in (0.5, 1.0, 4.0)]


def test_a_blank_heatmap_cell_hovers_as_none_not_as_zero_and_an_empty_panel_keeps_the_study_s_range():
    """A diverged cell's hover printed "mm 0.000"; a panel with no value drew plotly's default
    axes (−1…6) and one message between the panels."""
    from kuka_core.sweep.grid import Axis
    from kuka_core.sweep.report import _maps

    x, y = Axis(name="P", values=[50.0, 100.0]), Axis(name="D", values=[0.5, 1.0, 4.0], log=True)
    rows = _report_rows()
    error = _maps(rows, x, y, [("all runs", rows)], "error", False)
    heat = next(t for t in error["data"] if t["type"] == "heatmap")
    assert heat["y"] == [0.5, 1.0, 4.0] and heat["text"][2][1] == "none (diverged or stopped first)"
    assert heat["z"][2][1] is None and heat["text"][0][0] == f"{50.0 / 50:.4g}"
    assert "%{text}" in heat["hovertemplate"] and "customdata" not in heat
    settling = _maps(rows, x, y, [("all runs", rows)], "settling", False)
    corners = [t for t in settling["data"] if t["type"] == "scatter" and t["marker"].get("opacity") == 0]
    assert [(c["x"], c["y"]) for c in corners] == [([50.0, 100.0], [0.5, 4.0])]
    assert "no run here settled" in settling["layout"]["annotations"][0]["text"]  # (under the panel's title)
    # a log axis's ticks are the grid's values, printed in full (plotly's own print 0.5 and 5 both as "5")
    assert settling["layout"]["yaxis"]["tickvals"] == [0.5, 1.0, 4.0]
    assert settling["layout"]["yaxis"]["ticktext"] == ["0.5", "1", "4"]


def test_no_boundary_is_drawn_or_listed_where_the_margin_never_crosses_2():
    from kuka_core.sweep.grid import Axis
    from kuka_core.sweep.report import _maps

    x, y = Axis(name="P", values=[50.0, 100.0]), Axis(name="D", values=[0.5, 1.0, 4.0])
    rows = _report_rows()
    crossing = _maps(rows, x, y, [("all runs", rows)], "margin", False)
    assert [t["name"] for t in crossing["data"] if t["type"] == "contour"] == ["margin = 2 (predicted)"]
    above = [{**r, "max_stability_margin": 2.5 + r["D"]} for r in rows]
    none = _maps(above, x, y, [("all runs", above)], "margin", False)
    assert not [t for t in none["data"] if t["type"] == "contour"]


def test_the_curves_of_a_log_axis_share_it_and_mark_runs_held_by_the_torque_limits():
    """A one-axis --log-grid drew the top two panels on a linear axis (plotly.js ignored their
    `matches`: the types differed), and runs held by the torque limits were not marked."""
    from kuka_core.sweep.grid import Axis
    from kuka_core.sweep.report import HELD, _curves

    x = Axis(name="P", values=[20.0, 200.0, 2000.0], log=True)
    rows = [{"P": p, "diverged": False, "max_stability_margin": p / 500, "max_goal_error_m": 1e-3,
             "settling_time_s": None, "error": None} for p in x.values]
    fig = _curves(rows, x, [("all runs", rows)])
    assert [fig["layout"][k]["type"] for k in ("xaxis", "xaxis2", "xaxis3")] == ["log"] * 3
    held = next(t for t in fig["data"] if t.get("name") == HELD)
    assert held["x"] == [2000.0] and held["marker"]["symbol"] == "diamond"
    assert any("no run settled" in a["text"] for a in fig["layout"]["annotations"])


def test_the_best_runs_mark_a_run_held_by_the_torque_limits_as_the_map_does():
    from kuka_core.sweep.report import _best_html

    study = make_study(TASK, [make_axis("P", [50, 100])])
    rows = [{"P": 50.0, "run_id": "a", "diverged": False, "max_stability_margin": 2.4, "max_goal_error_m": 1e-3,
             "rms_error_m": 1e-3, "settling_time_s": 0.1, "saturation_time_s": 0.5, "error": None}]
    page = _best_html(rows, study.axes)
    assert "2.4 ◆ ≥ 2" in page and "✕" not in page


def test_a_study_of_names_only_draws_a_bar_per_run_with_the_diverged_ones_marked():
    """Varying only the controller (or robot, or a switch) drew no figure at all: the diverged
    run showed only in the count."""
    from kuka_core.sweep.grid import Axis
    from kuka_core.sweep.report import _bars

    axes = [Axis(name="controller", values=["pd", "rrc"]), Axis(name="rotor_inertia", values=[True, False])]
    rows = [{"controller": c, "rotor_inertia": ri, "diverged": c == "rrc" and not ri,
             "max_stability_margin": 2.5 if c == "rrc" and not ri else 0.5, "settling_time_s": 0.2,
             "max_goal_error_m": None if c == "rrc" and not ri else 2e-3, "error": None}
            for c in ("pd", "rrc") for ri in (True, False)]
    fig = _bars(rows, axes)
    bars = [t for t in fig["data"] if t["type"] == "bar"]
    assert len(bars) == 3 and bars[0]["x"] == ["pd · on", "pd · off", "rrc · on", "rrc · off"]
    assert bars[0]["y"] == [2.0, 2.0, 2.0, None]  # (error in mm; the diverged run has none)
    diverged = next(t for t in fig["data"] if t.get("name") == "diverged (measured)")
    assert diverged["x"] == ["rrc · off"] and diverged["xaxis"] == "x3"
    import plotly.graph_objects as go

    go.Figure(fig)  # (plotly's validation)
