"""Opening recorded runs from their files (kuka_core.runs): every kind of input, every
earlier session format, and one clear sentence for each kind of bad input."""

from __future__ import annotations

import io
import json
import math
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from kuka_core import Scenario, make_event, run_scenario
from kuka_core.export import export_bundle, log_npz, write_files, zip_bundle
from kuka_core.runs import RunFileError, open_run
from kuka_core.user_controller import UserCode

DATA = Path(__file__).parent / "data" / "sessions"
SHORT = {"segment_time": 0.3, "hold_time": 0.1, "dt": 1e-3, "rotor_inertia": False}
SAME = ("error_at_goal_m", "final_error_m", "rms_error_m", "max_error_m", "effort", "settling_time_s",
        "overshoot_m", "saturation_time_s", "joint_limit_time_s", "stability_margin", "max_stability_margin")


@pytest.fixture(scope="module")
def result():
    return run_scenario(Scenario(controller="pd", robot="iiwa14-course", **SHORT))


@pytest.fixture(scope="module")
def files(result) -> dict[str, bytes]:
    return export_bundle(result, replay=False)


@pytest.fixture
def folder(tmp_path, files) -> Path:
    write_files(files, tmp_path / "pd_run")
    return tmp_path / "pd_run"


def assert_same_metrics(opened, result, keys=SAME):
    for key in keys:
        want = result.metrics[key]
        if isinstance(want, float) and math.isnan(want):  # (a user law's unprobed margin: null in run.json)
            want = None
        assert opened.metrics[key] == (want if want is None else pytest.approx(want, rel=1e-12, abs=1e-15)), key


# -- every kind of input -------------------------------------------------------------------
def test_a_run_folder_opens_with_the_log_and_the_runs_own_metrics(folder, result):
    run = open_run(folder)
    assert run.kind == "folder" and run.name == "pd_run" and run.label == "pd"
    assert np.array_equal(run.log.column("q"), result.log.column("q"))
    assert len(run.log) == len(result.log) == 700
    assert_same_metrics(run, result)
    assert run.metrics["joint_rms_error_rad"] == pytest.approx(result.metrics["joint_rms_error_rad"], rel=1e-12)
    assert not run.diverged and run.stop_reason is None


@pytest.mark.parametrize("folder_in_zip", ["", "kuka-lab-session-1"])
def test_a_zip_opens_flat_as_the_dashboard_writes_it_or_with_one_folder(tmp_path, files, result, folder_in_zip):
    path = tmp_path / "export.zip"
    path.write_bytes(zip_bundle(files, folder_in_zip))
    run = open_run(path)
    assert run.kind == "zip" and run.name == "export"
    assert np.array_equal(run.log.column("x"), result.log.column("x"))
    assert_same_metrics(run, result)


def test_a_session_file_reads_the_log_beside_it_npz_or_csv(folder, result):
    session = folder / "session.json"
    from_npz = open_run(session)
    assert from_npz.kind == "session" and from_npz.name == "pd_run"
    (folder / "log.npz").unlink()
    from_csv = open_run(session)  # log.csv: the same numbers (repr round-trips every double)
    for key in ("t", "q", "dq", "tau", "x", "x_des", "saturated"):
        assert np.array_equal(from_csv.log.column(key), from_npz.log.column(key)), key
    assert_same_metrics(from_csv, result)


def test_a_renamed_session_file_is_recognised_by_content(folder, result):
    renamed = folder / "my experiment.txt"
    (folder / "session.json").rename(renamed)
    run = open_run(renamed)
    assert run.kind == "session" and run.name == "my experiment"
    assert len(run.log) == len(result.log)


def test_goal_moves_and_a_controller_switch_give_the_same_metrics_as_the_run(tmp_path):
    """The task's goals and due times are recovered from the events, as the Runner planned them."""
    events = [make_event(150, "goals", {"goals": [[0.5, 0.2, 0.6], [0.45, -0.1, 0.7]], "due": [0.3, 0.6]}),
              make_event(400, "controller", {"name": "impedance"}),
              make_event(500, "goals", {"goals": [[0.5, 0.0, 0.65]], "segment_time": 0.2})]
    res = run_scenario(Scenario(controller="pd", robot="iiwa14-course", events=events, **SHORT))
    write_files(export_bundle(res, replay=False), tmp_path / "r")
    (tmp_path / "r" / "run.json").unlink()  # from the log alone
    run = open_run(tmp_path / "r")
    assert_same_metrics(run, res, [k for k in SAME if "margin" not in k])
    assert run.metrics["max_stability_margin"] is None  # not in the log, and no run.json
    assert "joint_rms_error_rad" not in run.metrics  # impedance (task space) ended the run, as in res


def test_a_diverged_run_says_where_and_why_from_run_json_or_where_from_the_log(tmp_path):
    res = run_scenario(Scenario(controller="pd", gains={"D": 50.0}, robot="iiwa14-course", **SHORT))
    assert res.diverged
    write_files(export_bundle(res, replay=False), tmp_path / "d")
    run = open_run(tmp_path / "d")
    assert run.diverged and run.stopped_at_s == pytest.approx(res.runner.diverged.t)
    assert run.stop_reason == res.runner.diverged.reason
    assert run.metrics["settling_time_s"] is None
    (tmp_path / "d" / "run.json").unlink()
    run = open_run(tmp_path / "d")
    assert run.diverged and run.stop_reason is None
    assert run.stopped_at_s == pytest.approx(float(res.log.column("t")[-1]))
    assert any("the run was stopped" in w for w in run.warnings)


def test_a_session_with_embedded_code_opens_without_running_it(tmp_path):
    marker = tmp_path / "ran.txt"
    source = (f"from pathlib import Path\nPath({str(marker)!r}).write_text('ran')\nSPACE = 'task'\n"
              "def controller(t, q, dq, ref, gains):\n    return 0.0 * q\n")
    user = tmp_path / "mine.py"
    user.write_text(source)
    code = UserCode.from_file(str(user))
    res = run_scenario(Scenario(controller=code.label, user_code=[code], **SHORT))
    write_files(export_bundle(res, replay=False), tmp_path / "u")
    marker.unlink()
    user.unlink()
    run = open_run(tmp_path / "u")
    assert not marker.exists()  # the embedded source was never executed
    assert run.label == "mine.py" and len(run.log) == len(res.log)
    assert "joint_rms_error_rad" not in run.metrics  # SPACE = 'task', read from the source's syntax tree
    assert_same_metrics(run, res)


@pytest.mark.parametrize("version", [1, 2, 3])
def test_sessions_of_every_earlier_format_open(version):
    """Files written by kuka-lab when the session format was at that version (tests/data/sessions)."""
    run = open_run(DATA / f"v{version}")
    raw = json.loads((DATA / f"v{version}" / "session.json").read_text())
    assert raw["version"] == version and run.session.version == version
    assert len(run.log) > 100 and run.metrics["rms_error_m"] > 0
    assert run.metrics["error_at_goal_m"][0] is not None


# -- bad input: one sentence each ----------------------------------------------------------
def one_sentence(exc: pytest.ExceptionInfo[RunFileError]) -> str:
    text = str(exc.value)
    assert "\n" not in text and len(text) < 400
    return text


def test_a_zip_that_is_not_a_session(tmp_path):
    path = tmp_path / "photos.zip"
    path.write_bytes(zip_bundle({"readme.txt": b"hello", "a.png": b"\x89PNG"}))
    with pytest.raises(RunFileError) as exc:
        open_run(path)
    assert "holds no session.json: not a kuka-lab run export" in one_sentence(exc)


def test_a_truncated_log_npz(folder, files):
    npz = files["log.npz"]
    (folder / "log.npz").write_bytes(npz[: len(npz) // 2])
    with pytest.raises(RunFileError) as exc:
        open_run(folder)
    assert "log.npz in" in one_sentence(exc) and "truncated or damaged" in str(exc.value)


def test_a_truncated_log_csv(folder, files):
    (folder / "log.npz").unlink()
    csv = files["log.csv"]
    (folder / "log.csv").write_bytes(csv[: len(csv) // 2])
    with pytest.raises(RunFileError) as exc:
        open_run(folder)
    assert "log.csv in" in one_sentence(exc) and "is truncated or damaged: row" in str(exc.value)


def test_a_log_with_more_rows_than_its_session_runs(tmp_path, folder):
    longer = run_scenario(Scenario(controller="pd", robot="iiwa14-course", **{**SHORT, "hold_time": 0.5}))
    (folder / "log.npz").write_bytes(log_npz(longer.log))
    with pytest.raises(RunFileError) as exc:
        open_run(folder)
    assert "has 1100 rows, more than the 700 ticks its session runs" in one_sentence(exc)


def test_a_log_of_another_robot_with_as_many_joints(folder):
    raw = json.loads((folder / "session.json").read_text())
    raw["scenario"]["robot"] = "panda"  # 7 joints too: told apart by its forward kinematics
    (folder / "session.json").write_text(json.dumps(raw))
    with pytest.raises(RunFileError) as exc:
        open_run(folder)
    assert "was not recorded on its session's robot panda" in one_sentence(exc)


def test_a_log_of_an_arm_with_another_number_of_joints(folder):
    raw = json.loads((folder / "session.json").read_text())
    raw["scenario"]["robot"] = "ur5"
    raw["resolved"]["armature"] = None
    (folder / "session.json").write_text(json.dumps(raw))
    with pytest.raises(RunFileError) as exc:
        open_run(folder)
    assert "has 7 joints, but its session's robot ur5 has 6" in one_sentence(exc)


def test_a_session_of_a_robot_this_kuka_lab_does_not_have(folder):
    raw = json.loads((folder / "session.json").read_text())
    raw["scenario"]["robot"] = "kr6_r900"
    (folder / "session.json").write_text(json.dumps(raw))
    with pytest.raises(RunFileError) as exc:
        open_run(folder)
    assert "is a run of the robot 'kr6_r900', which this kuka-lab does not have" in one_sentence(exc)


def test_a_zip_bomb_is_refused_before_decompressing(tmp_path, files):
    """40 MB of zeros deflate to ~40 kB; the declared sizes are checked against the cap first."""
    path = tmp_path / "bomb.zip"
    path.write_bytes(zip_bundle({**files, "log.npz": bytes(40_000_000)}))
    with zipfile.ZipFile(path) as zf:
        assert zf.getinfo("log.npz").compress_size < 100_000
    assert path.stat().st_size < 10_000_000  # the zip itself is under the cap
    with pytest.raises(RunFileError) as exc:
        open_run(path, max_bytes=10_000_000)
    assert "would unpack to" in one_sentence(exc) and "a zip bomb?" in str(exc.value)


def test_a_zip_member_that_lies_about_its_size_is_stopped_at_the_declared_size(tmp_path, files):
    """A header that declares a small size cannot make the reader go past it (CRC check)."""
    path = tmp_path / "liar.zip"
    path.write_bytes(zip_bundle(files))
    raw = bytearray(path.read_bytes())
    with zipfile.ZipFile(io.BytesIO(bytes(raw))) as zf:
        info = zf.getinfo("log.npz")
    small = (1000).to_bytes(4, "little")
    raw[info.header_offset + 22:info.header_offset + 26] = small  # the local header's uncompressed size
    at = raw.find(b"PK\x01\x02")  # and log.npz's central directory record (its size at +24)
    while at != -1:
        n = int.from_bytes(raw[at + 28:at + 30], "little")
        if raw[at + 46:at + 46 + n] == b"log.npz":
            raw[at + 24:at + 28] = small
        at = raw.find(b"PK\x01\x02", at + 4)
    path.write_bytes(bytes(raw))
    with pytest.raises(RunFileError) as exc:
        open_run(path)
    assert "log.npz in" in one_sentence(exc) and ("damaged or truncated" in str(exc.value)
                                                   or "truncated or damaged" in str(exc.value))


def test_a_path_traversal_member_name_is_refused_and_nothing_is_extracted(tmp_path, files):
    path = tmp_path / "inside" / "evil.zip"
    path.parent.mkdir()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        for name, data in files.items():
            zf.writestr(name, data)
        zf.writestr("../escaped.txt", b"owned")
    path.write_bytes(buf.getvalue())
    with pytest.raises(RunFileError) as exc:
        open_run(path)
    assert "has a member named '../escaped.txt', which points outside the archive" in one_sentence(exc)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["evil.zip", "inside"]


def test_a_file_over_the_size_cap(folder):
    with pytest.raises(RunFileError) as exc:
        open_run(folder / "session.json", max_bytes=1000)
    assert "over the" in one_sentence(exc) and "cap" in str(exc.value)


def test_a_folder_of_several_runs_names_them(tmp_path, files):
    for name in ("pd", "rrc"):
        write_files(files, tmp_path / "cmp" / name)
    with pytest.raises(RunFileError) as exc:
        open_run(tmp_path / "cmp")
    assert "holds 2 runs (pd, rrc); open one of them" in one_sentence(exc)


@pytest.mark.parametrize("content, expected", [
    (b"not json at all", "is not valid JSON"),
    (b'{"format": "something"}', "is not a kuka-lab session file"),
])
def test_a_file_that_is_not_a_session(tmp_path, content, expected):
    path = tmp_path / "x.json"
    path.write_bytes(content)
    with pytest.raises(RunFileError) as exc:
        open_run(path)
    assert expected in one_sentence(exc)


def test_a_session_without_a_log(folder):
    (folder / "log.npz").unlink()
    (folder / "log.csv").unlink()
    with pytest.raises(RunFileError) as exc:
        open_run(folder)
    assert "no log.npz or log.csv beside it" in one_sentence(exc)


def test_missing_path(tmp_path):
    with pytest.raises(RunFileError) as exc:
        open_run(tmp_path / "nope")
    assert "no such file or folder" in one_sentence(exc)


def test_opening_copies_of_one_run_gives_identical_results(folder, tmp_path):
    shutil.copytree(folder, tmp_path / "copy")
    a, b = open_run(folder), open_run(tmp_path / "copy")
    assert a.metrics == b.metrics and np.array_equal(a.log.column("tau"), b.log.column("tau"))
