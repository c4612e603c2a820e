"""UI metadata declared with the gains: label, unit, range, axes, and how a gain scales.

A controller's gains Struct annotates each field with `gain(...)` (a `msgspec.Meta` whose
`extra` carries a `GainSpec`), so a dashboard, a CLI help or a user's own controller gets
its widgets from the gains themselves, not from tables keyed by controller name:

    class PDGains(msgspec.Struct):
        P: Annotated[Gain, gain("P", "N·m/rad", range=(0, 1000))] = 100.0

`gain_specs(PDGains)` then lists one `GainSpec` per field, in field order.

Kinds (`GainSpec.kind`):
    "vector"  one value per joint (axes "joint", n values) or per task axis (axes "task",
              x y z); a one-value slider may scale the whole vector by ×0.1 … ×10, keeping the
              ratios between joints (the per-joint defaults encode the arm's inertia ratios).
    "scalar"  one number (a null-space gain, a regularisation): scaling means nothing.
    "switch"  on/off.
    "posture" a joint configuration θ0 [rad] (any sign): a target, not a gain to scale.
Gains with the same `group` scale together (one slider for the group).
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass, replace
from typing import Any, Literal

import msgspec

Kind = Literal["vector", "scalar", "switch", "posture"]
Axes = Literal["joint", "task", "none"]
META_KEY = "kuka_lab_gain"
SCALE_RANGE = (0.1, 10.0)
"""The factor range of a vector gain's one-value slider (× its default)."""


@dataclass(frozen=True)
class GainSpec:
    """How to show and check one gain.

    name: field name in the gains Struct; label: words for a person; unit: SI unit of one value;
    kind / axes: see the module docstring; range: the usual range of one value (widget hints,
    and the bounds the defaults of every bundled robot lie within); minimum: the smallest
    value accepted (None: any finite number, e.g. a posture); group: gains that scale together;
    help: one sentence on what the gain does.
    """

    name: str
    label: str
    unit: str
    kind: Kind
    axes: Axes
    range: tuple[float, float]
    minimum: float | None
    group: str
    help: str = ""

    @property
    def scalable(self) -> bool:
        """Whether a one-value ×0.1 … ×10 slider makes sense (vector gains only)."""
        return self.kind == "vector"

    def size(self, n_joints: int) -> int:
        """How many values the gain has on an arm with `n_joints` joints (1 for a scalar)."""
        if self.kind in ("scalar", "switch"):
            return 1
        return 3 if self.axes == "task" else n_joints

    def component_name(self, i: int) -> str:
        """'joint 7' or 'axis z' for value i (0-based) — the words error messages use."""
        return f"axis {'xyz'[i]}" if self.axes == "task" else f"joint {i + 1}"


def gain(label: str, unit: str, *, kind: Kind = "vector", axes: Axes = "joint",
         range: tuple[float, float] = (0.0, 100.0), minimum: float | None = 0.0, group: str | None = None,
         help: str = "") -> msgspec.Meta:
    """The `msgspec.Meta` to put in a gains field's `Annotated[...]` (name and group are
    filled in by `gain_specs` from the field name when not given)."""
    spec = GainSpec(name="", label=label, unit=unit, kind=kind, axes=axes if kind in ("vector", "posture") else "none",
                    range=(float(range[0]), float(range[1])), minimum=minimum, group=group or "", help=help)
    return msgspec.Meta(extra={META_KEY: spec})


class MissingGainSpec(TypeError):
    """A gains Struct field without `gain(...)` metadata."""


def gain_specs(gains_type: type[msgspec.Struct]) -> list[GainSpec]:
    """One `GainSpec` per field of `gains_type`, in field order.

    A field without `gain(...)` metadata gets a plain spec guessed from its type (a bool is
    a switch, a number a scalar, a list a joint vector) so a user's own Struct still works;
    `strict_gain_specs` refuses that instead.
    """
    hints = typing.get_type_hints(gains_type, include_extras=True)
    specs = []
    for name in gains_type.__struct_fields__:
        spec = _declared(hints[name])
        if spec is None:
            spec = _guess(name, hints[name])
        specs.append(replace(spec, name=name, group=spec.group or name))
    return specs


def strict_gain_specs(gains_type: type[msgspec.Struct]) -> list[GainSpec]:
    """As `gain_specs`, but every field must declare its metadata (MissingGainSpec if not)."""
    hints = typing.get_type_hints(gains_type, include_extras=True)
    missing = [n for n in gains_type.__struct_fields__ if _declared(hints[n]) is None]
    if missing:
        raise MissingGainSpec(f"{gains_type.__name__}: no gain(...) metadata on {', '.join(missing)}")
    return gain_specs(gains_type)


def _declared(hint: Any) -> GainSpec | None:
    for meta in getattr(hint, "__metadata__", ()):
        extra = getattr(meta, "extra", None) or {}
        if isinstance(extra.get(META_KEY), GainSpec):
            return extra[META_KEY]
    return None


def _guess(name: str, hint: Any) -> GainSpec:
    base = typing.get_args(hint)[0] if getattr(hint, "__metadata__", None) else hint
    if base is bool:
        return GainSpec(name, name, "", "switch", "none", (0.0, 1.0), None, name)
    if typing.get_origin(base) is list:
        return GainSpec(name, name, "", "vector", "joint", (0.0, 100.0), None, name)
    return GainSpec(name, name, "", "scalar", "none", (0.0, 100.0), None, name)


def check_value(spec: GainSpec, value: float, index: int | None = None) -> str | None:
    """None if `value` is acceptable for `spec`, else one sentence in a person's words,
    e.g. "D of joint 7 must be ≥ 0, got -5"."""
    where = spec.name if index is None or spec.size(7) == 1 else f"{spec.name} of {spec.component_name(index)}"
    if not math.isfinite(value):
        return f"{where} must be a finite number, got {value}"
    if spec.minimum is not None and value < spec.minimum:
        return f"{where} must be ≥ {spec.minimum:g}, got {value:g}"
    return None
