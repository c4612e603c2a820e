"""A run as the CLI's JSON object (DESIGN's run object), always valid strict JSON."""

from __future__ import annotations

import math
from typing import Any

from .labels import scenario_label
from .runner import RunResult


def run_object(result: RunResult, label: str | None = None) -> dict[str, Any]:
    """The CLI's run object: `RunResult.to_json()` plus a "label" (`label`, as
    `labels.run_labels` gives it among other runs, or the run's own `scenario_label`), with
    non-finite numbers as null so it is always valid JSON."""
    obj = {"label": scenario_label(result.scenario) if label is None else label, **result.to_json()}
    return json_safe(obj)


def json_safe(value: Any) -> Any:
    """Replace NaN/±inf floats (anywhere in dicts/lists) by None."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


__all__ = ["json_safe", "run_object"]
