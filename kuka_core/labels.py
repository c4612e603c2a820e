"""The names runs are shown under: one label per run, unique within a view.

Every view that shows several runs side by side — `compare`'s table, JSON and folders, the
comparison report, sweeps, the dashboard — names them with `run_labels`, so a run has the
same name everywhere. A run's base label is `scenario_label`: the controller's registry
name (`pd`, `impedance_no_damping` for impedance without its joint damping term) or a user
file's label (`pd.py`, `pd.py:law`). Two user files with the same name in different folders
(`a/pd.py`, `b/pd.py`) get as many of their parent folders as it takes to tell them apart
(`a/pd.py`, `b/pd.py`; `x/a/pd.py`, `y/a/pd.py`); runs whose labels are still equal after
that (the same controller twice) are numbered in order: `pd`, `pd#2`, `pd#3`.
"""

from __future__ import annotations

import os
from collections import Counter
from collections.abc import Sequence
from pathlib import Path

from .scenario import Scenario
from .user_controller import UserCode

DUPLICATE_MARK = "#"  # `pd#2`: the second run labelled `pd` (a character no controller name or file label has)


def scenario_label(scenario: Scenario) -> str:
    """A run's base name for tables: the controller name, `impedance_no_damping` for
    impedance without its joint damping term, a user file's label (`pd.py`, `pd.py:law`)."""
    if scenario.controller == "impedance" and scenario.gains.get("joint_damping") is False:
        return "impedance_no_damping"
    return scenario.controller


def _folders(code: UserCode) -> list[str]:
    """The folders above a user file, nearest first (absolute and normalised, so `../x/pd.py`
    and `/home/u/x/pd.py` are the same file; the root itself is never part of a label)."""
    path = Path(os.path.normpath(Path(code.filename).absolute()))
    return list(reversed(path.parent.parts[1:]))


def run_labels(scenarios: Sequence[Scenario]) -> list[str]:
    """Unique labels for `scenarios`, in order (see the module docstring).

    A label is `scenario_label`, widened for a user file by its parent folders, one at a
    time, while another run in the list has the same label; what is still equal then gets
    `#2`, `#3`, … in order of appearance (the first keeps its label).
    """
    labels = [scenario_label(s) for s in scenarios]
    codes = [s.user_controller(s.controller) for s in scenarios]
    depth = [0] * len(scenarios)
    while True:
        counts = Counter(labels)
        widened = False
        for k, code in enumerate(codes):
            if code is None or counts[labels[k]] < 2:
                continue
            folders = _folders(code)
            if depth[k] < len(folders):
                depth[k] += 1
                labels[k] = "/".join([*reversed(folders[:depth[k]]), code.label])
                widened = True
        if not widened:
            break
    seen: Counter[str] = Counter()
    out = []
    for label in labels:
        seen[label] += 1
        out.append(label if seen[label] == 1 else f"{label}{DUPLICATE_MARK}{seen[label]}")
    return out


__all__ = ["DUPLICATE_MARK", "run_labels", "scenario_label"]
