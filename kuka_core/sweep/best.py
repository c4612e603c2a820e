"""The best runs of a sweep, in the one order the CLI's summary, report.html and the
dashboard's *Best runs* list share.

A run is a candidate when it reached its goals: it did not diverge, had no error, and has
an error at the goals. Candidates that stayed sampled-control stable (largest margin
dt·λmax(M⁻¹(D_eff + dt/2·K_eff)) < 2, or unknown: a user's law that was not probed) come
first, by the largest error at the goals, then the rms tracking error; the ones whose margin
reached 2 come after them in the same order. Such a run can still end near its goals — its
torques chatter between the limits, saturated most of the run — but it is not a gain to pick.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from typing import Any, TypeVar

from ..stability import MARGIN_UNSTABLE

T = TypeVar("T")
Row = Mapping[str, Any]


def reached_goals(row: Row) -> bool:
    """Did not diverge, no error, and an error at the goals to rank by."""
    return not row.get("diverged") and not row.get("error") and row.get("max_goal_error_m") is not None


def sampled_unstable(row: Row) -> bool:
    """Its largest stability margin reached 2 (None, a margin not computed: not known unstable)."""
    margin = row.get("max_stability_margin")
    return margin is not None and float(margin) >= MARGIN_UNSTABLE


def ranked(items: Iterable[T], row: Callable[[T], Row]) -> list[T]:
    """The items whose `row(item)` reached its goals, best first (the module's order)."""
    ok = [it for it in items if reached_goals(row(it))]
    ok.sort(key=lambda it: (sampled_unstable(row(it)), float(row(it)["max_goal_error_m"]),
                            float(row(it).get("rms_error_m") or 0.0)))
    return ok


def ranked_rows(rows: Iterable[Row]) -> list[Row]:
    """`ranked` on result rows themselves."""
    return ranked(rows, lambda r: r)


def verdict(row: Row) -> str:
    """A ranked run in a few words: "stable" or "unstable: margin 2.48 ≥ 2", with the time
    its torques were saturated when there was any."""
    margin = row.get("max_stability_margin")
    words = ("margin not computed" if margin is None
             else f"unstable: margin {float(margin):.3g} ≥ 2" if sampled_unstable(row) else "stable")
    saturated = float(row.get("saturation_time_s") or 0.0)
    return words + (f", saturated {saturated:.2f} s" if saturated > 0 else "")


__all__ = ["ranked", "ranked_rows", "reached_goals", "sampled_unstable", "verdict"]
