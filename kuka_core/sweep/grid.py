"""One axis of a study: a name (a gain, one joint of a gain, or a scenario field) and its values.

    P=50,100,200        a list
    D=0.5:8:9           9 values from 0.5 to 8, evenly spaced (numpy.linspace, ends included)
    --log-grid P=10:1000:5   5 values in geometric progression (numpy.geomspace): 10, 31.6, 100, …
    D[6]=0.1:2:5        joint 6 of the gain D (0-based, as the log's columns q0 … q6)
    dt=0.001,0.002      a scenario field; rotor_inertia=on,off; controller=pd,rrc

With random sampling (`Study.samples`) a range `a:b[:n]` is the interval [a, b], drawn
uniformly (log-uniformly for a log axis), and a list is drawn from by equal chance.
"""

from __future__ import annotations

import math
import re
from typing import Any

import msgspec
import numpy as np

from .errors import SweepError

# The scenario fields a study may vary, by the kind of value each takes. Everything else in a
# Scenario (events, user code, q0, armature) is fixed for the whole study.
FIELD_KINDS: dict[str, str] = {
    "robot": "str", "controller": "str", "dt": "float", "segment_time": "float", "hold_time": "float",
    "duration": "float", "substeps": "int", "integrator": "str", "gravity_comp": "bool", "joint_damping": "bool",
    "saturate": "bool", "joint_limits": "str", "rotor_inertia": "bool", "controller_model": "str", "engine": "str",
    "goals": "goals",
}
MAX_AXIS = 1_000_000  # values on one axis (a finer grid than this is a job for --samples)
GAIN_PREFIX = "gains."  # `gains.joint_damping`: impedance's gain, not the scenario field of that name
_TRUE, _FALSE = {"true", "on", "yes", "1"}, {"false", "off", "no", "0"}
_WORDS = (_TRUE | _FALSE) - {"1", "0"}
_NAME = re.compile(r"(?P<base>[A-Za-z_][A-Za-z0-9_.]*)(\[(?P<joint>\d+)\])?")


class Axis(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """A varied quantity. `values` are the grid's points; `low`/`high` the range a sample draws
    from (None for a list axis); `log`: geometric spacing and log-uniform draws."""

    name: str  # as the results' column: "P", "D[6]", "dt", "gains.joint_damping"
    values: list[Any]
    low: float | None = None
    high: float | None = None
    log: bool = False

    @property
    def is_gain(self) -> bool:
        return self.name.startswith(GAIN_PREFIX) or self.base not in FIELD_KINDS

    @property
    def base(self) -> str:
        """The gain or field name without the joint index ("D" for "D[6]")."""
        m = _NAME.fullmatch(self.name)
        return m.group("base") if m else self.name

    @property
    def gain(self) -> str:
        """The gain's name in the controller's gains (no `gains.` prefix, no joint index)."""
        return self.base.removeprefix(GAIN_PREFIX)

    @property
    def joint(self) -> int | None:
        """The 0-based joint index of a per-joint axis ("D[6]" → 6), else None."""
        m = _NAME.fullmatch(self.name)
        return int(m.group("joint")) if m and m.group("joint") is not None else None

    @property
    def kind(self) -> str:
        """"float" for gains; the field's kind otherwise (see FIELD_KINDS)."""
        return "gain" if self.is_gain else FIELD_KINDS[self.base]

    def draw(self, rng: np.random.Generator) -> Any:
        """One random value: uniform (log-uniform) in [low, high], or one of `values`."""
        if self.low is None or self.high is None:
            return self.values[int(rng.integers(len(self.values)))]
        if self.log:
            return float(math.exp(rng.uniform(math.log(self.low), math.log(self.high))))
        return float(rng.uniform(self.low, self.high))


def parse_axis(text: str, log: bool = False, flag: str = "--grid") -> Axis:
    """`NAME=VALUES` as given to --grid / --log-grid; SweepError with a sentence if it is not one."""
    name, eq, values = text.partition("=")
    if not eq:
        raise SweepError(f"{flag} {text!r} needs NAME=VALUES, e.g. {flag} P=50,100,200 or {flag} D=0.5:8:9")
    return make_axis(name.strip(), values.strip(), log, f"{flag} {name.strip()}")


def make_axis(name: str, values: Any, log: bool = False, where: str = "") -> Axis:
    """An axis from a name and its values: the text `a,b,c` or `a:b:n` (or `a:b`, a range for
    sampling only), or a list (a study file's `P = [50, 100]`)."""
    where = where or name
    m = _NAME.fullmatch(name)
    if not m:
        raise SweepError(f"{where}: {name!r} is not a gain or field name (e.g. P, D[6], dt, rotor_inertia)")
    base = m.group("base")
    is_gain = base.startswith(GAIN_PREFIX) or base not in FIELD_KINDS
    kind = "gain" if is_gain else FIELD_KINDS[base]
    if m.group("joint") is not None and not is_gain:
        raise SweepError(f"{where}: only a gain can be varied per joint ({name!r}); {base} is a scenario field")
    if isinstance(values, str):
        text = values.strip()
        if ":" in text and kind in ("gain", "float"):
            return _range_axis(name, text, log, where)
        items: list[Any] = [v.strip() for v in text.split(",")] if text else []
        if "" in items and any(items):  # (`1,,2` or `1,2,`: a value was lost in typing, not meant away)
            raise SweepError(f"{where}: {text!r} has an empty value; separate the values with single commas, "
                             f"e.g. {name}=50,100,200")
    elif isinstance(values, (list, tuple)):
        items = list(values)
    else:
        items = [values]
    items = [v for v in items if not (isinstance(v, str) and v == "")]
    if not items:
        raise SweepError(f"{where}: the grid is empty; give values such as {name}=1,2,3 or {name}=1:10:5")
    out: list[Any] = []
    for v in items:
        value = _value(kind, v, where)
        if value not in out:  # (the same value twice would be the same run: content-addressed)
            out.append(value)
    if log and not all(isinstance(v, float) and v > 0 for v in out):
        raise SweepError(f"{where}: a log grid needs values > 0, got {', '.join(map(str, out))}")
    return Axis(name=name, values=out, log=log)


def _range_axis(name: str, text: str, log: bool, where: str) -> Axis:
    """`a:b:n` (n points, ends included) or `a:b` (a range, for sampling)."""
    parts = text.split(":")
    if len(parts) not in (2, 3):
        raise SweepError(f"{where}: {text!r} is not a range; write a:b:n (n values from a to b), e.g. 0.5:8:9")
    a, b = (_number(p, where) for p in parts[:2])
    if log and not (a > 0 and b > 0):
        raise SweepError(f"{where}: a log grid needs a range of values > 0, got {text!r}")
    if len(parts) == 2:  # a range without a count: drawn from by --samples, no grid points
        return Axis(name=name, values=[], low=min(a, b), high=max(a, b), log=log)
    try:
        n = int(parts[2])
    except ValueError:
        raise SweepError(f"{where}: the count in {text!r} must be a whole number of values, got {parts[2]!r}") from None
    if n < 1:
        raise SweepError(f"{where}: the grid {text!r} is empty (n = {n}); n must be at least 1")
    if n > MAX_AXIS:  # before numpy allocates it (a study's size is judged on the product: Study.count)
        raise SweepError(f"{where}: {n:,} values on one axis is not a grid to run; give n ≤ {MAX_AXIS:,}")
    points = np.geomspace(a, b, n) if log else np.linspace(a, b, n)
    # n = 1 gives [a]; the ends are exactly a and b (numpy sets them), so 0.5:8:9 has 0.5 and 8.0.
    return Axis(name=name, values=[float(v) for v in points], low=min(a, b), high=max(a, b), log=log)


def _number(text: str, where: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise SweepError(f"{where}: {text.strip()!r} is not a number") from None
    if not math.isfinite(value):
        raise SweepError(f"{where}: {text.strip()!r} is not a finite number")
    return value


def _value(kind: str, v: Any, where: str) -> Any:
    """One grid value of `kind`, from text (the command line) or a study file's value."""
    if kind in ("gain", "float"):
        if isinstance(v, bool):
            if kind == "gain":  # (impedance's joint_damping gain is a switch)
                return v
            raise SweepError(f"{where}: expected a number, got {v!r}")
        if isinstance(v, str) and v.lower() in _WORDS and kind == "gain":  # (a number first: "1" is 1.0)
            return v.lower() in _TRUE
        if isinstance(v, (int, float)):
            v = float(v)
            if not math.isfinite(v):
                raise SweepError(f"{where}: {v} is not a finite number")
            return v
        if isinstance(v, str):
            return _number(v, where)
        raise SweepError(f"{where}: expected a number, got {v!r}")
    if kind == "int":
        if isinstance(v, str):
            try:
                return int(v)
            except ValueError:
                raise SweepError(f"{where}: {v!r} is not a whole number") from None
        if isinstance(v, int) and not isinstance(v, bool):
            return v
        raise SweepError(f"{where}: expected a whole number, got {v!r}")
    if kind == "bool":
        if isinstance(v, bool):
            return v
        if isinstance(v, str) and v.lower() in _TRUE | _FALSE:
            return v.lower() in _TRUE
        raise SweepError(f"{where}: expected on/off (true/false), got {v!r}")
    if kind == "goals":
        if not (isinstance(v, list) and v and all(isinstance(g, list) and len(g) == 3 for g in v)):
            raise SweepError(f"{where}: each value is a list of [x, y, z] goals in metres, e.g. "
                             f"[[0.7, 0.2, 0.7], [0.3, 0.5, 0.9]], got {v!r}")
        return [[float(c) for c in g] for g in v]
    if not isinstance(v, str):
        raise SweepError(f"{where}: expected a name, got {v!r}")
    return v


def shown_value(v: Any) -> str:
    """A varied value as the sweep's summary, report.html and the dashboard print it: a switch
    on/off, a float with 4 digits, — for none (a gain the run's law does not have)."""
    if isinstance(v, bool):
        return "on" if v else "off"
    if isinstance(v, float):
        return f"{v:.4g}"
    return "—" if v is None else str(v)


__all__ = ["FIELD_KINDS", "GAIN_PREFIX", "MAX_AXIS", "Axis", "make_axis", "parse_axis", "shown_value"]
