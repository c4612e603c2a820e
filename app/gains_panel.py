"""The Gains tab: every controller's gain widgets, built from the metadata declared with its
gains (`kuka_core.controllers.gain_meta`), so a new controller gets its widgets for free:

* every value as it is, one text field per joint / task axis, applied on Enter or blur
  (a viser form; `static/panel-hooks.js` adds the blur and keeps typing from applying);
* one slider per scalable group that scales the *default* vector ×0.1 … ×10 (log steps),
  keeping the per-joint ratios (on iiwa14 they follow the joints' inertia), with a factor
  field beside it that shows and takes the same factor (viser's own number box beside a
  slider shows the slider's log10 value, so the panel's hooks hide it);
* checkboxes for on/off terms; *Restore defaults*.

Wiring only: a change is posted to the sim thread (`gains` for the running controller,
`remember_gains` for a hidden one); nothing here writes the loop's state.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final

import msgspec
import numpy as np
import viser

from kuka_core.controllers import CONTROLLERS, Controller, GainError
from kuka_core.controllers.gain_meta import SCALE_RANGE, GainSpec, check_value, gain_specs
from kuka_core.robot import Robot
from kuka_core.user_controller import UserCode, UserController

from .loop import SimLoop
from .numbers import NUMBER_EXAMPLES, format_number, parse_in_range, parse_number
from .ui_calls import on_event_loop, viewer_id
from .user_code import make_any_controller, user_gain_specs

SCALE_STEP = 0.05  # log10 step of a scale slider: ×1.12 per step, 40 steps from ×0.1 to ×10
SECONDARY: Final = "gray"
Tell = Callable[[viser.ClientHandle | None, str, str], None]


@dataclass
class GainWidgets:
    """The widgets of one controller's gains on one robot."""

    folder: Any
    specs: dict[str, GainSpec]
    defaults: dict[str, Any]  # the robot's default gains for this controller
    fields: dict[str, list[Any]] = field(default_factory=dict)  # text inputs per gain
    scales: dict[str, Any] = field(default_factory=dict)  # scale slider per group
    factors: dict[str, Any] = field(default_factory=dict)  # the factor's text field per group
    switches: dict[str, Any] = field(default_factory=dict)  # checkboxes
    forms: list[Any] = field(default_factory=list)
    restore: Any = None


def factor_of(current: Any, default: Any) -> float:
    """The factor current = factor·default (median over joints), clamped to the scale range."""
    c, d = np.atleast_1d(np.asarray(current, dtype=float)), np.atleast_1d(np.asarray(default, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        ratios = np.broadcast_to(c, np.broadcast_shapes(c.shape, d.shape)) / d
    ratios = ratios[np.isfinite(ratios) & (ratios > 0)]
    f = float(np.median(ratios)) if ratios.size else 1.0
    return min(max(f, SCALE_RANGE[0]), SCALE_RANGE[1])


def scale_label(group: str, factor: float) -> str:
    return f"{group} × default: ×{factor:.3g}"


def expand(value: Any, spec: GainSpec, n: int) -> np.ndarray:
    """A gain's values, one per field (a scalar repeated for a per-joint spec)."""
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    return np.full(spec.size(n), float(arr[0])) if arr.size == 1 else arr


class GainsPanel:
    """The gain widgets of every controller in the Gains tab (`tab`), for the loop `loop`.

    `shown()`: the controller the panel's dropdown shows; `codes`: the user's files by label
    (the UI's copy); `tell(client, level, message)`: a notification in one tab; `on_restore`:
    what a *Restore defaults* button does (default: `restore_defaults`). Every callback runs
    on viser's event loop (`ui_calls.on_event_loop`)."""

    def __init__(self, gui: viser.GuiApi, tab: Any, loop: SimLoop, shown: Callable[[], str],
                 codes: dict[str, UserCode], tell: Tell,
                 on_restore: Callable[[str, viser.ClientHandle | None], None] | None = None) -> None:
        self.gui, self.tab, self.loop = gui, tab, loop
        self._shown, self.codes, self._tell = shown, codes, tell
        self._restore_clicked = on_restore or self.restore_defaults  # (the panel says what was loaded)
        with tab:
            self.note = gui.add_markdown("")
        self.widgets: dict[str, GainWidgets] = {}
        self.robot: Robot = loop.robot()

    def names(self) -> tuple[str, ...]:
        """The controllers: the built-ins, then the user's files (serve --controller-file)."""
        return (*CONTROLLERS, *self.codes)

    def make(self, name: str, robot: Robot | None = None, gains: dict[str, Any] | None = None) -> Controller:
        """A spare controller by name (built-in or user file) for defaults and metadata."""
        return make_any_controller(name, robot or self.robot, gains, self.codes)

    # -- building ------------------------------------------------------------------------
    def rebuild(self, robot: Robot) -> None:
        """(Re)build every controller's gain widgets from its defaults on `robot` and the
        user's overrides the loop keeps (none right after a robot switch: `apply_robot`)."""
        self.robot = robot
        for gw in self.widgets.values():
            gw.folder.remove()
        self.widgets = {}
        self.note.content = (f"<small>Gains on **{robot.name}**, per joint (or per x y z axis). Type a number, "
                             "then Enter or leave the field to apply. A *× default* slider (or the factor field "
                             "under it) scales the defaults ×0.1 … ×10 and keeps their ratios.</small>")
        with self.tab:
            for name in self.names():
                self.widgets[name] = self._build(name, robot)
        self.show(self._shown())

    def rebuild_one(self, label: str) -> None:
        """A user file was reloaded: rebuild its widgets (its GAINS may have changed)."""
        old = self.widgets.pop(label, None)
        if old is not None:
            old.folder.remove()
        with self.tab:
            self.widgets[label] = self._build(label, self.robot)
        self.show(self._shown())

    def show(self, name: str) -> None:
        for n, gw in self.widgets.items():
            gw.folder.visible = n == name

    def _current(self, name: str, robot: Robot) -> dict[str, Any]:
        try:
            gains = self.make(name, robot, dict(self.loop.settings.gains.get(name, {}))).gains
        except (GainError, ValueError):  # overrides that do not fit (e.g. 7 values on a 6-DOF arm)
            gains = self.make(name, robot).gains
        return msgspec.structs.asdict(gains)

    def _build(self, name: str, robot: Robot) -> GainWidgets:
        gui = self.gui
        spare = self.make(name, robot)
        user = isinstance(spare, UserController)  # a file given to serve --controller-file
        # (isinstance again, not `user`: mypy narrows `spare` only on the call itself)
        spec_list = user_gain_specs(spare) if isinstance(spare, UserController) else gain_specs(CONTROLLERS[name].gains_type)
        specs = {s.name: s for s in spec_list}
        defaults = msgspec.structs.asdict(spare.gains)
        current = self._current(name, robot)
        gw = GainWidgets(gui.add_folder(f"{name} gains", visible=False), specs, defaults)
        with gw.folder:
            for key, spec in specs.items():
                if spec.kind == "switch":
                    gw.switches[key] = gui.add_checkbox(spec.label, bool(current[key]), hint=spec.help or None)
                    continue
                if spec.scalable and spec.group not in gw.scales:
                    self._add_scale(gw, spec.group, factor_of(current[key], defaults[key]))
                unit = f" [{spec.unit}]" if spec.unit else ""
                with gui.add_form(f"{spec.label}{unit}", expand_by_default=spec.kind == "vector" or user) as form:
                    values = expand(current[key], spec, robot.nq)
                    lo, hi = spec.range
                    hint = (spec.help + "; " if spec.help else "") + f"usual range {lo:g} … {hi:g}"
                    size = spec.size(robot.nq)
                    gw.fields[key] = [gui.add_text(spec.component_name(i) if size > 1 else "value",
                                                   format_number(values[i]), hint=hint) for i in range(size)]
                gw.forms.append(form)
                form.on_submit(on_event_loop(functools.partial(self._submit, name=name, gw=gw, key=key)))
            if not specs:
                gui.add_markdown(f"<small>{name} declares no GAINS.</small>")
            gw.restore = gui.add_button("Restore defaults", color=SECONDARY, icon=viser.Icon.ARROW_BACK_UP,
                                        hint=f"{name}'s default gains on {robot.name}")
        for key, box in gw.switches.items():
            box.on_update(on_event_loop(functools.partial(self._switch, name=name, key=key)))
        for group, slider in gw.scales.items():
            slider.on_update(on_event_loop(functools.partial(self._scale_moved, name=name, gw=gw, group=group)))
        def restore_clicked(e: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            self._restore_clicked(name, e.client)
        gw.restore.on_click(on_event_loop(restore_clicked))
        return gw

    def _add_scale(self, gw: GainWidgets, group: str, factor: float) -> None:
        """The group's slider (log10 of the factor) and its factor field (the factor itself)."""
        gui = self.gui
        lo, hi = SCALE_RANGE
        gw.scales[group] = gui.add_slider(
            scale_label(group, factor), math.log10(lo), math.log10(hi), SCALE_STEP,
            round(math.log10(factor) / SCALE_STEP) * SCALE_STEP,
            marks=((-1.0, "×0.1"), (-0.5, "×0.3"), (0.0, "×1"), (0.5, "×3"), (1.0, "×10")),
            hint=f"{group} = factor × its default per joint (log scale; the ratios are kept)")
        with gui.add_form(None) as form:
            gw.factors[group] = gui.add_text(f"{group} factor (×{lo:g} … ×{hi:g})", format_number(factor),
                                             hint=f"the factor the slider above shows: {lo:g} … {hi:g}; Enter applies")
        form.on_submit(on_event_loop(functools.partial(self._factor_typed, gw=gw, group=group)))

    # -- what a user does --------------------------------------------------------------------
    def _switch(self, e: viser.GuiEvent[viser.GuiCheckboxHandle], *, name: str, key: str) -> None:
        """A gain's checkbox was ticked or unticked by a user (not from Python)."""
        if e.client is not None:
            self.post(name, {key: bool(e.target.value)}, e.client)

    def _scale_moved(self, e: viser.GuiEvent[viser.GuiSliderHandle[float]], *, name: str, gw: GainWidgets,
                     group: str) -> None:
        if e.client is None:  # set from Python (build, restore), not by a user
            return
        exponent = float(gw.scales[group].value)
        lo, hi = (math.log10(x) for x in SCALE_RANGE)
        if not lo - 1e-9 <= exponent <= hi + 1e-9:  # (a client that still shows viser's own box)
            self._tell(e.client, "error", f"{group} × default takes ×{SCALE_RANGE[0]:g} … ×{SCALE_RANGE[1]:g}, "
                                          f"got ×{10.0 ** exponent:.3g}; nothing changed")
            self._set_factor(gw, group, self._current_group_values(gw, group))
            return
        self._scale(name, gw, group, 10.0 ** exponent, e.client, move_slider=False)

    def _factor_typed(self, e: viser.GuiEvent[Any], *, gw: GainWidgets, group: str) -> None:
        lo, hi = SCALE_RANGE
        name = next(n for n, w in self.widgets.items() if w is gw)
        try:
            factor = parse_in_range(gw.factors[group].value, f"{group} factor", lo, hi)
        except ValueError as exc:
            self._tell(e.client, "error", f"{exc} (the factor multiplies {group}'s defaults)")
            return
        self._scale(name, gw, group, factor, e.client, move_slider=True)

    def _scale(self, name: str, gw: GainWidgets, group: str, factor: float, client: viser.ClientHandle | None,
               move_slider: bool) -> None:
        """Every gain of `group` = factor × its default vector; the widgets show it."""
        self._set_factor(gw, group, factor, move_slider)
        changes = {}
        for key, spec in gw.specs.items():
            if spec.scalable and spec.group == group:
                values = expand(gw.defaults[key], spec, self.robot.nq) * factor
                changes[key] = values.tolist()
                for box, v in zip(gw.fields[key], values, strict=False):
                    box.value = format_number(v)
        self.post(name, changes, client)

    def _current_group_values(self, gw: GainWidgets, group: str) -> float:
        """The factor the group's gains have now (from the first field's value over its default)."""
        key = next(k for k, s in gw.specs.items() if s.scalable and s.group == group)
        values = [parse_number(b.value) for b in gw.fields[key]]
        now = np.array([v if v is not None else math.nan for v in values])
        return factor_of(now, expand(gw.defaults[key], gw.specs[key], self.robot.nq))

    @staticmethod
    def _set_factor(gw: GainWidgets, group: str, factor: float, move_slider: bool = True) -> None:
        slider = gw.scales[group]
        slider.label = scale_label(group, factor)
        if move_slider:
            slider.value = round(math.log10(factor) / SCALE_STEP) * SCALE_STEP
        gw.factors[group].value = format_number(round(factor, 3))

    def _submit(self, e: viser.GuiEvent[Any], *, name: str, gw: GainWidgets, key: str) -> None:
        """A form was submitted (Enter/blur): parse its fields, say what is wrong in words,
        and change nothing unless every value is acceptable."""
        spec = gw.specs[key]
        values = []
        for i, box in enumerate(gw.fields[key]):
            v = parse_number(box.value)
            where = f"{key} of {spec.component_name(i)}" if len(gw.fields[key]) > 1 else key
            if v is None:
                self._tell(e.client, "error", f"{where}: {str(box.value).strip()!r} is not a number ({NUMBER_EXAMPLES})")
                return
            problem = check_value(spec, v, i)
            if problem is not None:
                self._tell(e.client, "error", problem)
                return
            values.append(v)
        for box, v in zip(gw.fields[key], values, strict=False):
            # Only a field whose text changes ("1e3" → "1000") is written back: a write to an
            # unchanged neighbour would reach the browser later and overwrite what the user
            # has started typing there since.
            if box.value != format_number(v):
                box.value = format_number(v)
        if spec.scalable:  # the label says what the group is now (×1 when typed back to the defaults)
            self._set_factor(gw, spec.group, factor_of(values, expand(gw.defaults[key], spec, self.robot.nq)))
        self.post(name, {key: values[0] if spec.kind == "scalar" else values}, e.client)

    def restore_defaults(self, name: str, client: viser.ClientHandle | None = None) -> None:
        """Put `name`'s gains back to the robot's defaults (fields, sliders, simulation)."""
        self.set_values(name, dict(self.widgets[name].defaults), None)

    def set_values(self, name: str, gains: dict[str, Any], client: viser.ClientHandle | None) -> None:
        """Give `name` these gains (a sweep's cell, the defaults): the fields and switches show
        them, each slider the factor gains/defaults (median over joints), and they are posted."""
        gw = self.widgets[name]
        for key, spec in gw.specs.items():
            if key not in gains:
                continue
            if spec.kind == "switch":
                gw.switches[key].value = bool(gains[key])
            else:
                for box, v in zip(gw.fields[key], expand(gains[key], spec, self.robot.nq), strict=False):
                    box.value = format_number(v)
        for group in gw.scales:
            key = next(k for k, s in gw.specs.items() if s.scalable and s.group == group)
            self._set_factor(gw, group, factor_of(gains.get(key, gw.defaults[key]), gw.defaults[key]))
        self.post(name, {k: v for k, v in gains.items() if k in gw.specs}, client)

    def post(self, controller: str, changes: dict[str, Any], client: viser.ClientHandle | None) -> None:
        """Send gain changes to the sim thread: the running controller's as gains commands (one
        per gain, coalesced per gain), a hidden one's to be remembered until it is selected."""
        if controller != self._shown():
            self.loop.post("remember_gains", {"controller": controller, "gains": changes}, viewer=viewer_id(client))
            return
        for key, value in changes.items():
            self.loop.post("gains", {key: value}, key=f"gains:{controller}:{key}", viewer=viewer_id(client))


__all__ = ["SCALE_STEP", "GainWidgets", "GainsPanel", "expand", "factor_of", "scale_label"]
