"""Strict JSON for every `--json`: no NaN/Infinity (which `json.loads` elsewhere rejects).

A non-finite number becomes `null`, and the object holding it gets a sibling field
`"<key>_reason"` saying what it was, e.g. ``{"error": null, "error_reason": "was inf: not
finite, JSON has no infinity"}``; for a number inside a list the reason names its index.
numpy scalars and arrays become plain numbers and lists.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

REASON_SUFFIX = "_reason"


def _describe(x: float) -> str:
    return "NaN" if math.isnan(x) else ("inf" if x > 0 else "-inf")


def _clean(value: Any, path: str, bad: list[str]) -> Any:
    """`value` with non-finite floats replaced by None; appends "path = what" to `bad`."""
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float):
        if math.isfinite(value):
            return value
        bad.append(f"{path} was {_describe(value)}" if path else f"was {_describe(value)}")
        return None
    if isinstance(value, dict):
        return strict(value)
    if isinstance(value, (list, tuple)):
        return [_clean(v, f"{path}[{i}]", bad) for i, v in enumerate(value)]
    return value


def strict(value: Any) -> Any:
    """A JSON-ready copy of `value` (see the module docstring)."""
    if not isinstance(value, dict):
        return _clean(value, "", [])
    out: dict[str, Any] = {}
    reasons: dict[str, str] = {}
    for key, v in value.items():
        bad: list[str] = []
        out[key] = _clean(v, "", bad)
        if bad:
            more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
            what = bad[0] if bad[0].startswith("was") else f"element {bad[0]}"
            reasons[f"{key}{REASON_SUFFIX}"] = f"{what}{more}: not finite, and JSON has no NaN or infinity"
    for key, reason in reasons.items():
        if key not in out:
            out[key] = reason
    return out


def dumps(value: Any) -> str:
    """`json.dumps` of `strict(value)`; never writes NaN or Infinity."""
    return json.dumps(strict(value), allow_nan=False)


__all__ = ["REASON_SUFFIX", "dumps", "strict"]
