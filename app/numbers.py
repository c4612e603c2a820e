"""The one rule for numbers typed into the dashboard's fields (gains, scale factors, the
push spring, the segment time, goal coordinates).

A comma is a decimal comma when the text has exactly one comma and no point ("0,5" = 0.5,
"1,5e3" = 1500, "1,000" = 1.0 as in German); anything else with a comma ("1,000.5", "1,2,3")
is not a number, rather than a guess. (Browsers' number inputs read "1,5" as 15 — viser's box
beside a slider did — which is why the panel's number fields are all text fields read here.) `_` between digits, exponents and a leading sign are Python's float syntax;
"−" (the typographic minus) is a minus.
"""

from __future__ import annotations

import math

NUMBER_EXAMPLES = "e.g. 2, 0.5, 0,5, -1.5 or 1e3"


def parse_number(text: str) -> float | None:
    """A number as a person types it: "1e9", "-0.5", " 0.5 ", "1_000", "0,5" (decimal
    comma); None when it is not a number. NaN and ±inf parse (the caller says they are not
    allowed)."""
    s = str(text).strip().replace("−", "-")
    if "," in s:
        if "." in s or s.count(",") != 1:
            return None
        s = s.replace(",", ".")
    try:
        return float(s)
    except ValueError:
        return None


def parse_in_range(text: str, what: str, lo: float, hi: float, unit: str = "") -> float:
    """The number in `text`, lo ≤ v ≤ hi, or ValueError with one sentence naming `what`, what
    was typed and what is allowed."""
    v = parse_number(text)
    u = f" {unit}" if unit else ""
    if v is None:
        raise ValueError(f"{what}: {str(text).strip()!r} is not a number ({NUMBER_EXAMPLES})")
    if not (math.isfinite(v) and lo <= v <= hi):
        raise ValueError(f"{what} must be between {lo:g} and {hi:g}{u}, got {v:g}")
    return v


def format_number(v: float) -> str:
    """A value as a field shows it: six significant digits ("2800", "0.125", "1e-05")."""
    return f"{float(v):.6g}"


__all__ = ["NUMBER_EXAMPLES", "format_number", "parse_in_range", "parse_number"]
