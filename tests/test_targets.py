"""Targets files are read strictly: every refusal names the file, the line and the value."""

from __future__ import annotations

import numpy as np
import pytest

from kuka_core.targets import TargetsError, parse_targets_text, read_targets


@pytest.mark.parametrize("text, expected", [
    ("0.7,0.2,0.7\n0.3,0.5,0.9\n", [[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]]),
    ("x,y,z\n0.7,0.2,0.7\n", [[0.7, 0.2, 0.7]]),
    ("X ; Y ; Z\r\n0.7;0.2;0.7\r\n", [[0.7, 0.2, 0.7]]),
    ("# course goals\n\n  x, y, z\n\n0.7, 0.2, 0.7\n", [[0.7, 0.2, 0.7]]),
    ("7.0e-01 2.0e-01 7.0e-01\n-1 0 1e-3\n", [[0.7, 0.2, 0.7], [-1.0, 0.0, 1e-3]]),  # np.savetxt's layout
    ("-10,0,10\n", [[-10.0, 0.0, 10.0]]),  # out of reach, but a position (the 10 m rule is inclusive)
])
def test_accepted_layouts(text, expected):
    np.testing.assert_array_equal(parse_targets_text(text, "t.csv"), expected)


@pytest.mark.parametrize("text, message", [
    ("0.7,0.2,O.7\n0.3,0.5,0.9\n", "t.csv line 1: 'O.7' is not a number"),
    ("a,b,c\n0.7,0.2,0.7\n", "t.csv line 1: 'a' is not a number"),
    ("x,y\n0.7,0.2,0.7\n", "t.csv line 1: 'x' is not a number"),
    ("0.7,0.2,0.7\nx,y,z\n", "t.csv line 2: 'x' is not a number"),  # a header only as the first row
    ("0.7,0.2,0.7,\n", "t.csv line 1 ends with a trailing ','"),
    ("0.7;0.2;0.7;\n", "t.csv line 1 ends with a trailing ';'"),
    ("0.7,,0.7\n", "t.csv line 1: value 2 is empty"),
    ("\n\n0.7,0.2\n", "t.csv line 3 has 2 values ('0.7,0.2'), expected 3"),
    ("0.7,0.2,0.7,1\n", "t.csv line 1 has 4 values"),
    ("0.7,0.2,0.7\n0.7,inf,0.7\n", "t.csv line 2: 'inf' is not a finite number"),
    ("0.7,0.2,NaN\n", "t.csv line 1: 'NaN' is not a finite number"),
    ("0.7,0.2,1e400\n", "t.csv line 1: '1e400' is not a finite number"),
    ("x,y,z\n", "t.csv has no targets"),
    ("\n   \n# nothing\n", "t.csv has no targets"),
    ("0.7,0.2,\x00\n", "t.csv line 1: '\\x00' is not a number"),
    ("0.7,0.2,0.7\n1e200,0,0\n", "t.csv line 2: 1e+200 m is not a position to send an arm to"),  # run --goal's rule
    ("700,200,700\n", "t.csv line 1: 700 m is not a position"),  # millimetres for metres
])
def test_refusals_name_line_and_value(text, message):
    with pytest.raises(TargetsError) as info:
        parse_targets_text(text, "t.csv")
    assert str(info.value).startswith(message), str(info.value)
    assert "\n" not in str(info.value)


def test_long_cells_are_shortened_in_the_message():
    with pytest.raises(TargetsError) as info:
        parse_targets_text("0,0," + "9" * 300 + "z\n", "t.csv")
    assert len(str(info.value)) < 200


def test_bytes_that_are_not_utf8_name_their_line(tmp_path):
    path = tmp_path / "t.csv"
    path.write_bytes(b"0.7,0.2,0.7\n0.3,\xff,0.9\n")
    with pytest.raises(TargetsError, match=r"t.csv line 2 is not UTF-8 text \(byte 0xff\)"):
        read_targets(path)


def test_utf8_byte_order_mark_is_accepted(tmp_path):
    path = tmp_path / "t.csv"
    path.write_bytes(b"\xef\xbb\xbfx,y,z\n0.7,0.2,0.7\n")
    arr, _ = read_targets(path)
    assert arr.tolist() == [[0.7, 0.2, 0.7]]


@pytest.mark.parametrize("array, message", [
    (np.array(["a", "b", "c"]), "holds <U1 values"),
    (np.zeros((0, 3)), "has no targets"),
    (np.zeros((4, 4)), "3×N or N×3"),
    (np.array([[0.5, np.nan, 0.5]]), "target 1 is not finite"),
    (np.array([1 + 2j, 0, 0]), "holds complex128 values"),
])
def test_npy_refusals(tmp_path, array, message):
    path = tmp_path / "t.npy"
    np.save(path, array)
    with pytest.raises(TargetsError, match=message):
        read_targets(path)


def test_npy_single_target_vector_is_one_target(tmp_path):
    path = tmp_path / "t.npy"
    np.save(path, np.array([0.7, 0.2, 0.7]))
    assert read_targets(path)[0].tolist() == [[0.7, 0.2, 0.7]]


def test_npz_archive_is_refused_with_a_sentence(tmp_path):
    path = tmp_path / "t.npy"
    with open(path, "wb") as f:
        np.savez(f, a=np.zeros((2, 3)))
    with pytest.raises(TargetsError, match="npz archive"):
        read_targets(path)


def test_a_folder_is_not_a_targets_file(tmp_path):
    with pytest.raises(TargetsError, match="not a regular file"):
        read_targets(tmp_path)
