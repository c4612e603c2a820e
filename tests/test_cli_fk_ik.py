"""`kuka-lab fk` and `kuka-lab ik`: the JSON contract and one-line errors (exit code 2)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kuka_core.cli import main

REPO = Path(__file__).resolve().parents[1]
HOME = ["0"] * 7
IK_KEYS = {"target", "q", "success", "error", "iterations", "closest", "time_ms"}
REACHABLE = [[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]]
UNREACHABLE = [2.0, 0.0, 0.0]
# File order, unreachable second; four rows so a 3×N file cannot be mistaken for N×3.
TARGETS = [REACHABLE[0], UNREACHABLE, REACHABLE[1], [0.5, -0.3, 0.4]]


def run_subprocess(*args: str) -> tuple[int, str, str]:
    proc = subprocess.run([sys.executable, "-m", "kuka_core.cli", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=120, check=False)
    return proc.returncode, proc.stdout, proc.stderr


@pytest.fixture(params=["subprocess", "in-process"])
def cli(request, capsys):
    """Run the CLI either way; returns (exit code, stdout, stderr)."""
    if request.param == "subprocess":
        return run_subprocess

    def run_main(*args: str) -> tuple[int, str, str]:
        code = main(list(args))
        out, err = capsys.readouterr()
        return code, out, err

    return run_main


def test_fk_home_json_is_straight_up(cli):
    code, out, err = cli("fk", *HOME, "--json")
    assert code == 0, err
    result = json.loads(out)
    assert set(result) == {"position", "rotation"}
    np.testing.assert_allclose(result["position"], [0.0, 0.0, 1.301], atol=1e-9)
    rot = np.array(result["rotation"])
    assert rot.shape == (3, 3)
    np.testing.assert_allclose(rot, np.eye(3), atol=1e-9)


def test_fk_accepts_negative_angles_as_values(cli):
    # q2 = −π/2 tips the arm horizontally toward −x (mirror of the +π/2 case).
    code, out, err = cli("fk", "0", f"{-np.pi / 2!r}", "0", "0", "0", "0", "0", "--json")
    assert code == 0, err
    np.testing.assert_allclose(json.loads(out)["position"], [-0.941, 0.0, 0.36], atol=1e-9)


def test_fk_accepts_negative_values_in_exponent_notation(cli):
    # JSON and repr print tiny angles as e.g. -2.6e-17; argparse must not take them for options.
    code, out, err = cli("fk", "0", "-1.5707963267948966e0", "0", "0", "0", "0", "-2.6e-17", "--json")
    assert code == 0, err
    np.testing.assert_allclose(json.loads(out)["position"], [-0.941, 0.0, 0.36], atol=1e-9)


def test_fk_plain_text_names_the_position(cli):
    code, out, _ = cli("fk", *HOME)
    assert code == 0
    assert "1.301000" in out.splitlines()[0]


def test_ik_single_target_json_has_contract_keys(cli):
    code, out, err = cli("ik", "0.7", "0.2", "0.7", "--json")
    assert code == 0, err
    result = json.loads(out)
    assert isinstance(result, dict)
    assert set(result) == IK_KEYS
    assert result["success"] is True
    assert result["target"] == [0.7, 0.2, 0.7]
    assert len(result["q"]) == 7 and len(result["closest"]) == 3
    assert result["error"] < 1e-3
    assert np.linalg.norm(np.array(result["closest"]) - [0.7, 0.2, 0.7]) == pytest.approx(result["error"], abs=1e-12)
    assert result["iterations"] >= 1 and result["time_ms"] > 0


def test_ik_q_from_cli_reaches_target_under_fk(cli):
    code, out, _ = cli("ik", "0.3", "0.5", "0.9", "--tol", "1e-4", "--json")
    assert code == 0
    q = json.loads(out)["q"]
    code, out, _ = cli("fk", *[repr(v) for v in q], "--json")
    assert code == 0
    assert np.linalg.norm(np.array(json.loads(out)["position"]) - [0.3, 0.5, 0.9]) < 1e-4


def test_ik_posture_option_is_used(cli):
    posture = ["1", "1", "-1", "-1", "1", "1", "1"]
    code, out, _ = cli("ik", "0.7", "0.2", "0.7", "--json")
    plain = np.array(json.loads(out)["q"])
    code, out, _ = cli("ik", "0.7", "0.2", "0.7", "--posture", *posture, "--json")
    assert code == 0
    nullspace = np.array(json.loads(out)["q"])
    target_posture = np.array(posture, dtype=float)
    assert np.linalg.norm(nullspace - target_posture) < np.linalg.norm(plain - target_posture)


def check_batch(results: list[dict]) -> None:
    assert isinstance(results, list) and len(results) == len(TARGETS)
    for r, target in zip(results, TARGETS, strict=True):
        assert set(r) == IK_KEYS
        np.testing.assert_allclose(r["target"], target, atol=1e-15)
    assert [r["success"] for r in results] == [True, False, True, True]
    assert results[1]["error"] > 1.0  # [2, 0, 0] is ~1.09 m outside the reach sphere


@pytest.mark.parametrize("layout", ["N×3", "3×N"])
def test_ik_targets_npy_both_layouts_in_file_order(cli, tmp_path, layout):
    arr = np.array(TARGETS)
    path = tmp_path / "targets.npy"
    np.save(path, arr if layout == "N×3" else arr.T)
    code, out, err = cli("ik", "--targets", str(path), "--json")
    assert code == 0, err
    check_batch(json.loads(out))


def test_ik_targets_npy_3x3_is_read_by_rows_and_says_so(cli, tmp_path):
    rows = np.array([[0.5, 0.1, 0.6], [0.4, 0.2, 0.7], [0.3, 0.3, 0.8]])
    path = tmp_path / "square.npy"
    np.save(path, rows)
    code, out, err = cli("ik", "--targets", str(path), "--json")
    assert code == 0, err
    assert [r["target"] for r in json.loads(out)] == rows.tolist()
    assert "3×3" in err and "one per row" in err


def test_ik_targets_csv_with_header_row(cli, tmp_path):
    path = tmp_path / "targets.csv"
    path.write_text("x,y,z\n" + "\n".join(",".join(str(v) for v in t) for t in TARGETS) + "\n")
    code, out, err = cli("ik", "--targets", str(path), "--json")
    assert code == 0, err
    check_batch(json.loads(out))


def test_ik_targets_csv_header_after_comment_line(cli, tmp_path):
    path = tmp_path / "commented.csv"
    path.write_text("# goals of the course\n\nx, y, z\n0.7, 0.2, 0.7\n0.3; 0.5; 0.9\n")
    code, out, err = cli("ik", "--targets", str(path), "--json")
    assert code == 0, err
    assert [r["target"] for r in json.loads(out)] == REACHABLE


def test_ik_single_target_in_targets_file_is_still_a_list(cli, tmp_path):
    path = tmp_path / "one.csv"
    path.write_text("0.7,0.2,0.7\n")
    code, out, _ = cli("ik", "--targets", str(path), "--json")
    assert code == 0
    assert isinstance(json.loads(out), list) and len(json.loads(out)) == 1


def write(tmp_path: Path, name: str, text: str) -> str:
    path = tmp_path / name
    path.write_text(text)
    return str(path)


BAD_INPUTS = {
    "fk-nan": lambda tmp: ["fk", "0", "0", "nan", "0", "0", "0", "0", "--json"],
    "fk-word": lambda tmp: ["fk", "0", "0", "zero", "0", "0", "0", "0"],
    "fk-six-values": lambda tmp: ["fk", "0", "0", "0", "0", "0", "0", "--json"],
    "fk-unknown-robot": lambda tmp: ["fk", *HOME, "--robot", "iiwa15"],
    "ik-nan": lambda tmp: ["ik", "nan", "0.2", "0.7", "--json"],
    "ik-two-values": lambda tmp: ["ik", "0.7", "0.2", "--json"],
    "ik-no-target": lambda tmp: ["ik", "--json"],
    "ik-xyz-and-file": lambda tmp: ["ik", "0.7", "0.2", "0.7", "--targets", write(tmp, "t.csv", "1,2,3\n")],
    "ik-missing-file": lambda tmp: ["ik", "--targets", str(tmp / "does-not-exist.npy"), "--json"],
    "ik-malformed-csv": lambda tmp: ["ik", "--targets", write(tmp, "bad.csv", "x,y,z\n0.7,0.2,0.7\n0.3,oops,0.9\n")],
    "ik-csv-two-columns": lambda tmp: ["ik", "--targets", write(tmp, "two.csv", "0.7,0.2\n0.3,0.5\n0.9,0.4\n")],
    "ik-csv-four-columns": lambda tmp: ["ik", "--targets", write(tmp, "four.csv", "0.7,0.2,0.7,1\n")],
    "ik-csv-nan": lambda tmp: ["ik", "--targets", write(tmp, "nan.csv", "0.7,nan,0.7\n")],
    "ik-empty-csv": lambda tmp: ["ik", "--targets", write(tmp, "empty.csv", "x,y,z\n")],
    "ik-garbage-npy": lambda tmp: ["ik", "--targets", write(tmp, "garbage.npy", "not numpy")],
    "ik-negative-tol": lambda tmp: ["ik", "0.7", "0.2", "0.7", "--tol", "-1e-3"],
    "ik-negative-step": lambda tmp: ["ik", "0.7", "0.2", "0.7", "--step", "-1"],
    "ik-zero-iters": lambda tmp: ["ik", "0.7", "0.2", "0.7", "--max-iters", "0"],
    "ik-short-posture": lambda tmp: ["ik", "0.7", "0.2", "0.7", "--posture", "1", "1"],
    "ik-unknown-robot": lambda tmp: ["ik", "0.7", "0.2", "0.7", "--robot", "nope"],
    "no-command": lambda tmp: [],
}


@pytest.mark.parametrize("case", list(BAD_INPUTS))
def test_bad_input_exits_2_with_one_line_on_stderr(cli, tmp_path, case):
    code, out, err = cli(*BAD_INPUTS[case](tmp_path))
    assert code == 2
    assert "Traceback" not in err
    lines = err.strip("\n").splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("kuka-lab: error:")
    assert out == ""


def test_npy_with_wrong_shape_is_a_usage_error(tmp_path):
    path = tmp_path / "flat.npy"
    np.save(path, np.zeros((4, 4)))
    code, _, err = run_subprocess("ik", "--targets", str(path))
    assert code == 2 and "3×N or N×3" in err
