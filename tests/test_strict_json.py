"""Strict JSON: non-finite numbers become null with a reason beside them; the text always parses
under a strict parser."""

from __future__ import annotations

import json

import numpy as np

from kuka_core.strict_json import dumps, strict


def strict_loads(text: str):
    def refuse(name: str):
        raise ValueError(f"non-standard JSON constant {name}")

    return json.loads(text, parse_constant=refuse)


def test_non_finite_value_is_null_with_a_reason():
    out = strict({"error": float("inf"), "ok": 1.5})
    assert out["error"] is None and out["ok"] == 1.5
    assert out["error_reason"].startswith("was inf")


def test_non_finite_in_a_list_names_the_index_and_counts_the_rest():
    out = strict({"position": [1.0, float("nan"), float("-inf")]})
    assert out["position"] == [1.0, None, None]
    assert out["position_reason"].startswith("element [1] was NaN (and 1 more)")


def test_nested_objects_and_numpy_values_are_cleaned():
    out = strict([{"m": {"x": np.float64("nan"), "v": np.array([1.0, np.inf])}}, np.int64(3)])
    assert out == [{"m": {"x": None, "x_reason": out[0]["m"]["x_reason"], "v": [1.0, None],
                          "v_reason": out[0]["m"]["v_reason"]}}, 3]
    assert isinstance(out[1], int)


def test_dumps_parses_strictly_and_keeps_finite_numbers_exact():
    value = {"a": 0.1 + 0.2, "b": [float("nan")], "c": -2.6e-17}
    back = strict_loads(dumps(value))
    assert back["a"] == 0.1 + 0.2 and back["c"] == -2.6e-17 and back["b"] == [None]


def test_an_existing_reason_field_is_not_overwritten():
    assert strict({"x": float("nan"), "x_reason": "mine"})["x_reason"] == "mine"
