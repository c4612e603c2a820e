"""The control panel: controller, task buttons, gains, switches, push, export.

Wiring only: every callback posts a command to the sim thread's mailbox (coalesced per
widget, so slider spam collapses to its latest value) and never touches the simulation.
Gain widgets come from the metadata declared with each controller's gains
(`kuka_core.controllers.gain_meta`), so a new controller gets its widgets for free:

* every value as it is, one text field per joint / task axis, applied on Enter or blur
  (a viser form; `static/panel-hooks.js` adds the blur and keeps typing from applying);
* one slider per scalable group that scales the *default* vector ×0.1 … ×10 (log steps),
  keeping the per-joint ratios (on iiwa14 they follow the joints' inertia);
* checkboxes for on/off terms; *Restore defaults*.
"""

from __future__ import annotations

import contextlib
import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Final, Literal

import msgspec
import numpy as np
import viser

from kuka_core.controllers import CONTROLLERS, Controller, GainError
from kuka_core.controllers.gain_meta import SCALE_RANGE, GainSpec, check_value, gain_specs
from kuka_core.robot import ROBOTS, Robot, available_robots
from kuka_core.user_controller import UserController

from .client_hooks import install_client_hooks
from .commands import AnyCommand
from .goals_panel import GoalsPanel
from .loop import SimLoop, Status
from .shared_session import describe
from .user_code import make_any_controller, source_markdown, user_gain_specs

SPEEDS = {"0.1×": 0.1, "0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "as fast as possible": math.inf}
CONTROLLER_MODELS = {"same as the plant": "plant", "links only (no rotor inertia)": "links_only",
                     "course inertias (iiwa14-course)": "course"}


def _model_label(kind: str) -> str:
    return next(label for label, k in CONTROLLER_MODELS.items() if k == kind)


DT_CHOICES = {"auto (stable)": None, "1 ms (1 kHz)": 1e-3, "0.5 ms (2 kHz)": 5e-4, "0.25 ms (4 kHz)": 2.5e-4,
              "0.125 ms (8 kHz)": 1.25e-4}
SEGMENT_TIME_RANGE = (0.2, 60.0)  # [s]
SCALE_STEP = 0.05  # log10 step of a scale slider: ×1.12 per step, 40 steps from ×0.1 to ×10
SECONDARY: Final = "gray"  # every button but Run task: one primary action per panel
MARGIN_UNSTABLE = 2.0
SHARED_NOTE_EVERY_S = 2.0  # the same "Another viewer …" message from one viewer at most this often [s]
NoticeColor = Literal["red", "yellow", "blue", "gray"]
NOTICE_COLORS: dict[str, NoticeColor] = {"error": "red", "warning": "yellow", "info": "blue"}
# viser 1.1 defines a GUI input's `value` setter apart from its getter, so mypy reads `value`
# as read-only; the assignments marked `# type: ignore[misc]` below are that, nothing else.


def parse_number(text: str) -> float | None:
    """A number as a person types it: "1e9", "-0.5", " 0.5 ", "1_000", "0,5" (decimal
    comma); None when it is not a number. NaN and ±inf parse (the caller says they are not
    allowed)."""
    s = str(text).strip()
    if "," in s and "." not in s and s.count(",") == 1:
        s = s.replace(",", ".")
    try:
        return float(s)
    except ValueError:
        return None


def format_number(v: float) -> str:
    return f"{float(v):.6g}"


@dataclass
class GainWidgets:
    """The widgets of one controller's gains on one robot."""

    folder: Any
    specs: dict[str, GainSpec]
    defaults: dict[str, Any]  # the robot's default gains for this controller
    fields: dict[str, list[Any]] = field(default_factory=dict)  # text inputs per gain
    scales: dict[str, Any] = field(default_factory=dict)  # scale slider per group
    switches: dict[str, Any] = field(default_factory=dict)  # checkboxes
    forms: list[Any] = field(default_factory=list)
    restore: Any = None


class ControlPanel:
    """Builds the right-hand panel on `server.gui` and posts commands to `loop`."""

    def __init__(self, server: viser.ViserServer, loop: SimLoop, on_export: Callable[[viser.ClientHandle | None], None],
                 on_robot_change: Callable[[str, int | None], None]) -> None:
        self.server, self.loop = server, loop
        self._on_export = on_export
        self._on_robot_change = on_robot_change
        self._robot = loop.robot()
        self._reset_check: tuple[int, viser.ClientHandle | None] | None = None
        self._code_shown: tuple[str, str] | None = None  # (controller, sha256) the Code view shows
        self._shared_notes: dict[tuple[int, str], float] = {}  # (viewer, message) → when it was last told
        install_client_hooks(server)
        gui = server.gui
        s = loop.settings
        self.status = gui.add_html(self._status_html(None))
        tabs = gui.add_tab_group()
        with tabs.add_tab("Run", viser.Icon.PLAYER_PLAY):
            self.controller = gui.add_dropdown("Controller", self._controller_names(), initial_value=s.controller)
            self.controller_help = gui.add_markdown(self._controller_help(s.controller))
            self.run_button = gui.add_button("Run task (home → goal 1 → goal 2)", icon=viser.Icon.PLAYER_PLAY)
            with gui.add_folder("Playback"):
                self.pause_button = gui.add_button("Pause / resume", color=SECONDARY, icon=viser.Icon.PLAYER_PAUSE)
                self.step_button = gui.add_button("Step 10 ticks", color=SECONDARY, icon=viser.Icon.PLAYER_TRACK_NEXT)
                self.reset_button = gui.add_button("Reset (home, hold)", color=SECONDARY, icon=viser.Icon.REFRESH)
                self.reset_note = gui.add_markdown("")
                self.reset_restore = gui.add_button("Restore default gains and reset", color=SECONDARY,
                                                    icon=viser.Icon.ARROW_BACK_UP, visible=False)
                self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1×")
            with gui.add_folder("Task"):
                self.follow = gui.add_checkbox("Follow dragged goal", False,
                                               hint="The arm tracks a goal gizmo continuously (min-jerk from where it is)")
                self.goals_panel = GoalsPanel(gui, s.goals, self.notify)
                with gui.add_form(None) as self.segment_form:
                    self.segment_time = gui.add_text("Segment time [s]", format_number(s.segment_time),
                                                     hint="0.2 … 60 s; press Enter or leave the field to apply")
                self.dt = gui.add_dropdown("Control period", tuple(DT_CHOICES), initial_value="auto (stable)")
                self.robot = gui.add_dropdown("Robot", tuple(available_robots()), initial_value=s.robot)
        with tabs.add_tab("Gains", viser.Icon.ADJUSTMENTS) as self.gains_tab:
            self.gain_note = gui.add_markdown("")
        self.gain_widgets: dict[str, GainWidgets] = {}
        self.rebuild_gains(loop.robot())
        with tabs.add_tab("Switches", viser.Icon.TOGGLE_LEFT):
            self.gravity_comp = gui.add_checkbox("Simulator gravity compensation", self._course_gravity(s.controller),
                                                 hint="Adds g(q) to the command (course: on for pd/rrc, off for the "
                                                      "laws that contain g themselves)")
            self.gravity_note = gui.add_markdown(self._gravity_note(s.controller, changed=False))
            self.joint_damping = gui.add_checkbox("Joint friction (model's viscous damping, 0.5 N·m·s/rad)",
                                                  s.joint_damping,
                                                  hint="Friction in the simulated arm, not a controller term")
            self.saturate = gui.add_checkbox("Torque saturation at effort limits", s.saturate)
            self.rotor_inertia = gui.add_checkbox(
                "Motor rotor inertia (reflected, Drake's estimate)", self._rotor_default(s.robot),
                disabled=not self._rotor_available(s.robot),
                hint="Each motor's rotor, through its gear of ratio N, adds I_rotor·N² to M's diagonal "
                     "(3.4 kg·m² on joints 1–4). Off: the links-only arm. Recorded, replays bit for bit.")
            self.controller_model = gui.add_dropdown(
                "Controller's model", tuple(CONTROLLER_MODELS), initial_value=_model_label(s.controller_model),
                hint="What computed torque, osc and impedance compute M and g with (next Run task / Reset)")
            gui.add_markdown("<small>Controller terms (null-space posture, the impedance law's −Dθ̇) are in "
                             "*Gains*.</small>")
        with tabs.add_tab("Push", viser.Icon.HAND_FINGER):
            gui.add_markdown("Enable, then drag the blue cube that appears next to the end effector: a spring "
                             "pulls the end effector along with it (f = k·Δ, Δ = how far you moved the cube; "
                             "applied through Jᵀ). *Release* removes the spring.")
            self.push_enable = gui.add_checkbox("Push the arm", False)
            self.push_stiffness = gui.add_slider("Spring k [N/m]", 0.0, 2000.0, 10.0, 300.0)
            self.push_release = gui.add_button("Release", color=SECONDARY)
        with tabs.add_tab("Export", viser.Icon.DOWNLOAD):
            gui.add_markdown("Downloads `session.json`, `log.csv`, `log.npz` and `report.html` of the current run "
                             "(including gain changes, recorded as timed events) as one zip.")
            self.export_button = gui.add_button("Export session", color=SECONDARY, icon=viser.Icon.DOWNLOAD)
            self.export_status = gui.add_markdown("")
        with tabs.add_tab("Code", viser.Icon.CODE):
            self.probe_margin = gui.add_checkbox(
                "Probe my controller's margin", s.probe_margin, visible=bool(s.user_code),
                hint="Computes your file's stability margin by extra calls of its code (15 every 0.1 s, on a copy of "
                     "its module, prints discarded); from the next Run task / Reset")
            self.code_view = gui.add_markdown(self._code_markdown(None))
        self._wire()

    # -- gains ---------------------------------------------------------------------------
    @staticmethod
    def _rotor_available(robot_name: str) -> bool:
        spec = ROBOTS.get(robot_name)
        return spec is not None and spec.armature is not None

    def _rotor_default(self, robot_name: str) -> bool:
        chosen = self.loop.settings.rotor_inertia
        spec = ROBOTS.get(robot_name)
        return bool(spec.rotor_inertia if chosen is None and spec is not None else chosen) and \
            self._rotor_available(robot_name)

    def _plant_robot(self, rotor: bool) -> Robot:
        """The cached robot with the rotor inertia as the switch says (a clone: the cache is
        never changed)."""
        robot = self.loop.robot()
        return robot.with_rotor_inertia(rotor) if self._rotor_available(robot.name) else robot

    def sync_model_switches(self, robot_name: str) -> None:
        """After a robot change: the rotor switch shows that arm's default (or the user's
        choice) and is disabled where there is no rotor data."""
        if hasattr(self, "rotor_inertia"):
            self.rotor_inertia.disabled = not self._rotor_available(robot_name)
            self.rotor_inertia.value = self._rotor_default(robot_name)  # type: ignore[misc]

    def rebuild_gains(self, robot: Robot) -> None:
        """(Re)build every controller's gain widgets from its defaults on `robot` (the
        robot's own per-joint defaults included) and the user's overrides so far."""
        self._robot = robot
        for gw in self.gain_widgets.values():
            gw.folder.remove()
        self.gain_widgets = {}
        self.gain_note.content = (f"<small>Gains on **{robot.name}**, per joint (or per x y z axis). Type a number, "
                                  "then Enter or leave the field to apply. A *× default* slider scales the "
                                  "defaults ×0.1 … ×10 and keeps their ratios.</small>")
        with self.gains_tab:
            for name in self._controller_names():
                self.gain_widgets[name] = self._build_gains(name, robot)
        self._show_gains(self.controller.value)

    def _controller_names(self) -> tuple[str, ...]:
        """The dropdown: the built-ins, then the user's files (serve --controller-file)."""
        return (*CONTROLLERS, *self.loop.settings.user_code)

    def _make(self, name: str, robot: Robot | None = None, gains: dict[str, Any] | None = None) -> Controller:
        """A spare controller by name (built-in or user file) for defaults and metadata."""
        return make_any_controller(name, robot or self._robot, gains, self.loop.settings.user_code)

    def user_code_changed(self, label: str) -> None:
        """A user file was reloaded: rebuild its gain widgets (its GAINS may have changed)."""
        old = self.gain_widgets.pop(label, None)
        if old is not None:
            old.folder.remove()
        with self.gains_tab:
            self.gain_widgets[label] = self._build_gains(label, self._robot)
        self._show_gains(self.controller.value)
        if self.controller.value == label:
            self.controller_help.content = self._controller_help(label)

    def _current_gains(self, name: str, robot: Robot) -> dict[str, Any]:
        try:
            gains = self._make(name, robot, self.loop.settings.gains.get(name, {})).gains
        except (GainError, ValueError):  # overrides for another arm (e.g. 7 values on a 6-DOF arm)
            gains = self._make(name, robot).gains
        return msgspec.structs.asdict(gains)

    def _build_gains(self, name: str, robot: Robot) -> GainWidgets:
        gui = self.server.gui
        spare = self._make(name, robot)
        user = isinstance(spare, UserController)  # a file given to serve --controller-file
        # (isinstance again, not `user`: mypy narrows `spare` only on the call itself)
        spec_list = user_gain_specs(spare) if isinstance(spare, UserController) else gain_specs(CONTROLLERS[name].gains_type)
        specs = {s.name: s for s in spec_list}
        defaults = msgspec.structs.asdict(spare.gains)
        current = self._current_gains(name, robot)
        gw = GainWidgets(gui.add_folder(f"{name} gains", visible=False), specs, defaults)
        with gw.folder:
            for key, spec in specs.items():
                if spec.kind == "switch":
                    gw.switches[key] = gui.add_checkbox(spec.label, bool(current[key]), hint=spec.help or None)
                    continue
                unit = f" [{spec.unit}]" if spec.unit else ""
                with gui.add_form(f"{spec.label}{unit}", expand_by_default=spec.kind == "vector" or user) as form:
                    if spec.scalable and spec.group not in gw.scales:
                        factor = self._factor(current[key], defaults[key])
                        gw.scales[spec.group] = gui.add_slider(
                            self._scale_label(spec.group, factor), math.log10(SCALE_RANGE[0]), math.log10(SCALE_RANGE[1]),
                            SCALE_STEP, round(math.log10(factor) / SCALE_STEP) * SCALE_STEP,
                            marks=((-1.0, "×0.1"), (-0.5, "×0.3"), (0.0, "×1"), (0.5, "×3"), (1.0, "×10")),
                            hint=f"{spec.group} = factor × its default per joint (log scale; the ratios are kept)")
                    values = self._expand(current[key], spec, robot.nq)
                    lo, hi = spec.range
                    hint = (spec.help + "; " if spec.help else "") + f"usual range {lo:g} … {hi:g}"
                    size = spec.size(robot.nq)
                    gw.fields[key] = [gui.add_text(spec.component_name(i) if size > 1 else "value",
                                                   format_number(values[i]), hint=hint) for i in range(size)]
                gw.forms.append(form)
                form.on_submit(functools.partial(self._submit_gain, name=name, gw=gw, key=key))
            if not specs:
                gui.add_markdown(f"<small>{name} declares no GAINS.</small>")
            gw.restore = gui.add_button("Restore defaults", color=SECONDARY, icon=viser.Icon.ARROW_BACK_UP,
                                        hint=f"{name}'s default gains on {robot.name}")
        for key, box in gw.switches.items():
            box.on_update(functools.partial(self._switch_gain, name=name, key=key))
        for group, slider in gw.scales.items():
            slider.on_update(functools.partial(self._scale_moved, name=name, gw=gw, group=group))
        gw.restore.on_click(lambda e: self.restore_defaults(name, e.client))
        return gw

    @staticmethod
    def _expand(value: Any, spec: GainSpec, n: int) -> np.ndarray:
        size = spec.size(n)
        arr = np.atleast_1d(np.asarray(value, dtype=float))
        return np.full(size, float(arr[0])) if arr.size == 1 else arr

    @staticmethod
    def _factor(current: Any, default: Any) -> float:
        """The factor current = factor·default (median over joints), clamped to the scale range."""
        c, d = np.atleast_1d(np.asarray(current, dtype=float)), np.atleast_1d(np.asarray(default, dtype=float))
        with np.errstate(divide="ignore", invalid="ignore"):
            ratios = np.broadcast_to(c, np.broadcast_shapes(c.shape, d.shape)) / d
        ratios = ratios[np.isfinite(ratios) & (ratios > 0)]
        f = float(np.median(ratios)) if ratios.size else 1.0
        return min(max(f, SCALE_RANGE[0]), SCALE_RANGE[1])

    @staticmethod
    def _scale_label(group: str, factor: float) -> str:
        return f"{group} × default: ×{factor:.3g}"

    def _switch_gain(self, e: viser.GuiEvent[viser.GuiCheckboxHandle], *, name: str, key: str) -> None:
        """A gain's checkbox was ticked or unticked by a user (not from Python)."""
        if e.client is not None:
            self._post_gain(name, key, bool(e.target.value), e.client)

    def _scale_moved(self, e: viser.GuiEvent[viser.GuiSliderHandle[float]], *, name: str, gw: GainWidgets,
                     group: str) -> None:
        if e.client is None:  # set from Python (build, restore), not by a user
            return
        slider = gw.scales[group]
        factor = 10.0 ** float(slider.value)
        slider.label = self._scale_label(group, factor)
        changes = {}
        for key, spec in gw.specs.items():
            if spec.scalable and spec.group == group:
                values = self._expand(gw.defaults[key], spec, self._robot.nq) * factor
                changes[key] = values.tolist()
                for box, v in zip(gw.fields[key], values, strict=False):
                    box.value = format_number(v)
        self._post_gains(name, changes, e.client)

    def _submit_gain(self, e: viser.GuiEvent[Any], *, name: str, gw: GainWidgets, key: str) -> None:
        """A form was submitted (Enter/blur): parse its fields, say what is wrong in words,
        and change nothing unless every value is acceptable."""
        spec = gw.specs[key]
        values = []
        for i, box in enumerate(gw.fields[key]):
            v = parse_number(box.value)
            where = f"{key} of {spec.component_name(i)}" if len(gw.fields[key]) > 1 else key
            if v is None:
                self._tell(e.client, "error", f"{where}: {str(box.value).strip()!r} is not a number "
                                              f"(type e.g. 2, 0.5, -1.5 or 1e3)")
                return
            problem = check_value(spec, v, i)
            if problem is not None:
                self._tell(e.client, "error", problem)
                return
            values.append(v)
        for box, v in zip(gw.fields[key], values, strict=False):
            box.value = format_number(v)
        self._post_gains(name, {key: values[0] if spec.kind == "scalar" else values}, e.client)

    def restore_defaults(self, name: str, client: viser.ClientHandle | None = None, say: bool = True) -> None:
        """Put `name`'s gains back to the robot's defaults (fields, sliders, simulation);
        `say`: tell `client` what was loaded (not when a Reset follows at once)."""
        gw = self.gain_widgets[name]
        for key, spec in gw.specs.items():
            if spec.kind == "switch":
                gw.switches[key].value = bool(gw.defaults[key])
            else:
                for box, v in zip(gw.fields[key], self._expand(gw.defaults[key], spec, self._robot.nq), strict=False):
                    box.value = format_number(v)
        for group, slider in gw.scales.items():
            slider.value = 0.0
            slider.label = self._scale_label(group, 1.0)
        self._post_gains(name, dict(gw.defaults), None)
        self._tell_others(client, f"restored {name}'s default gains")
        # Say what was loaded: after a rotor-inertia switch the defaults are another arm's.
        st = self.loop.status()
        arm = f"{st.robot}, rotor inertia {'on' if st.rotor_inertia else 'off (links only)'}"
        then = (" The run was stopped: press Reset to run with them." if st.diverged is not None
                else " The stability margin in the status line updates within 0.1 s of sim time.")
        if say:
            self._tell(client, "info", f"Loaded {name}'s default gains for {arm}.{then}")

    def _post_gains(self, controller: str, changes: dict[str, Any], client: viser.ClientHandle | None) -> None:
        if controller != self.controller.value:
            # Remember for when this controller is selected; validated then.
            self.loop.settings.gains.setdefault(controller, {}).update(changes)
            return
        for key, value in changes.items():
            self.loop.post("gains", {key: value}, key=f"gains:{controller}:{key}",
                           viewer=None if client is None else client.client_id)

    def _post_gain(self, controller: str, key: str, value: Any, client: viser.ClientHandle | None) -> None:
        self._post_gains(controller, {key: value}, client)

    def _show_gains(self, name: str) -> None:
        for n, gw in self.gain_widgets.items():
            gw.folder.visible = n == name

    # -- gravity compensation follows the controller, visibly --------------------------------
    def _course_gravity(self, name: str) -> bool:
        if name in self.loop.settings.user_code:  # the file's GRAVITY_COMP
            return bool(self._make(name).sim_gravity_comp)
        return bool(CONTROLLERS[name].sim_gravity_comp)

    def _gravity_note(self, name: str, changed: bool) -> str:
        on = self._course_gravity(name)
        why = "the law contains no g(q)" if on else "its law contains g(q) itself"
        if name in self.loop.settings.user_code:
            why = f"GRAVITY_COMP = {on} in the file"
        verb = "Set" if changed else "Is"
        return (f"<small>{verb} **{'on' if on else 'off'}** for **{name}**, the course's setting ({why}). "
                "Changing the controller sets it again; tick or untick to override.</small>")

    # -- wiring --------------------------------------------------------------------------
    def _wire(self) -> None:
        loop = self.loop

        @self.controller.on_update
        def _(e: viser.GuiEvent[Any]) -> None:
            name = self.controller.value
            self._show_gains(name)
            self.controller_help.content = self._controller_help(name)
            loop.post("controller", {"name": name}, key="controller", viewer=None if e.client is None else e.client.client_id)
            course = self._course_gravity(name)
            changed = bool(self.gravity_comp.value) != course
            self.gravity_comp.value = course  # type: ignore[misc]
            self.gravity_note.content = self._gravity_note(name, changed)
            if changed and e.client is not None:
                self._tell(e.client, "info", f"Simulator gravity compensation is now {'on' if course else 'off'} "
                                             f"for {name} (the course's setting; see Switches).")

        def run(e: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            self._run_task(e.client)

        def pause(e: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            loop.post("toggle_pause", viewer=None if e.client is None else e.client.client_id)

        def restore_and_reset(e: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            self.restore_defaults(self.controller.value, e.client, say=False)
            self._reset(e.client)

        self.run_button.on_click(run)
        self.pause_button.on_click(pause)
        self.step_button.on_click(lambda e: loop.post("step", {"n": 10}, viewer=None if e.client is None else e.client.client_id))
        self.reset_button.on_click(lambda e: self._reset(e.client))
        self.reset_restore.on_click(restore_and_reset)
        self.speed.on_update(lambda e: loop.post("speed", {"speed": SPEEDS[self.speed.value]}, key="speed",
                                                 viewer=None if e.client is None else e.client.client_id))

        @self.dt.on_update
        def _(e: viser.GuiEvent[Any]) -> None:
            loop.post("settings", {"dt": DT_CHOICES[self.dt.value]}, key="dt", viewer=None if e.client is None else e.client.client_id)

        @self.segment_form.on_submit
        def _(e: viser.GuiEvent[Any]) -> None:
            lo, hi = SEGMENT_TIME_RANGE
            v = parse_number(self.segment_time.value)
            if v is None:
                self._tell(e.client, "error", f"segment time: {str(self.segment_time.value).strip()!r} is not a number "
                                              f"(seconds, between {lo:g} and {hi:g})")
                return
            if not (math.isfinite(v) and lo <= v <= hi):
                self._tell(e.client, "error", f"segment time must be between {lo:g} and {hi:g} s, got {v:g}")
                return
            self.segment_time.value = format_number(v)  # type: ignore[misc]
            loop.post("settings", {"segment_time": v}, key="segment_time", viewer=None if e.client is None else e.client.client_id)

        @self.robot.on_update
        def _(e: viser.GuiEvent[Any]) -> None:
            self._on_robot_change(self.robot.value, None if e.client is None else e.client.client_id)

        @self.rotor_inertia.on_update
        def _(e: viser.GuiEvent[Any]) -> None:
            on = bool(self.rotor_inertia.value)
            loop.post("switches", {"rotor_inertia": on}, key="switch:rotor_inertia", viewer=None if e.client is None else e.client.client_id)
            # The defaults shown (and "Restore defaults") are those of the plant as it is now.
            self.rebuild_gains(self._plant_robot(on))

        @self.probe_margin.on_update
        def _(e: viser.GuiEvent[Any]) -> None:
            loop.post("settings", {"probe_margin": bool(self.probe_margin.value)},
                      viewer=None if e.client is None else e.client.client_id)

        @self.controller_model.on_update
        def _(e: viser.GuiEvent[Any]) -> None:
            loop.post("settings", {"controller_model": CONTROLLER_MODELS[self.controller_model.value]},
                      viewer=None if e.client is None else e.client.client_id)

        for box, key in ((self.gravity_comp, "gravity_comp"), (self.joint_damping, "joint_damping"), (self.saturate, "saturate")):
            def on_switch(e: viser.GuiEvent[viser.GuiCheckboxHandle], box: viser.GuiCheckboxHandle = box,
                          key: str = key) -> None:
                loop.post("switches", {key: bool(box.value)}, key=f"switch:{key}", viewer=None if e.client is None else e.client.client_id)
            box.on_update(on_switch)
        self.export_button.on_click(lambda e: self._on_export(e.client))

    def _run_task(self, client: viser.ClientHandle | None = None) -> None:
        # The task runs with exactly what the panel shows.
        self.loop.post("settings", {"controller": self.controller.value,
                                    "gravity_comp": bool(self.gravity_comp.value)})
        self.loop.post("run_task", viewer=None if client is None else client.client_id)

    def _reset(self, client: viser.ClientHandle | None) -> None:
        """Reset, then (once the new run exists: `update_status`) say whether the gains it
        kept are stable at the period it runs with."""
        self._reset_check = (self.loop.generation, client)
        self.loop.post("reset", viewer=None if client is None else client.client_id)

    def _check_reset(self, st: Status) -> None:
        if self._reset_check is None or st.generation <= self._reset_check[0]:
            return
        client = self._reset_check[1]
        self._reset_check = None
        where = f"at dt = {st.dt * 1e3:g} ms"
        if st.margin >= MARGIN_UNSTABLE:
            text = (f"Reset kept {st.controller}'s gains, which are **unstable** {where}: stability margin "
                    f"{st.margin:.2f} ≥ 2, so the run will diverge again. *Restore default gains and reset* "
                    "below goes back to the defaults in one click (or lower the damping gains, or set the "
                    "control period to auto).")
            self.reset_note.content = f"<span style='color:#b00000'>{text}</span>"
            self.reset_restore.visible = True
            self._tell(client, "warning", text.replace("**", "").replace("*", "“", 1).replace("*", "”", 1))
        else:
            text = (f"Reset kept {st.controller}'s gains: stable {where} (stability margin {st.margin:.2f} < 2)."
                    if st.margin >= 0 else f"Reset kept {st.controller}'s gains (its stability margin is not probed).")
            self.reset_note.content = f"<small>{text}</small>"
            self.reset_restore.visible = False
            self._tell(client, "info", text)

    # -- notices ---------------------------------------------------------------------------
    def notify(self, level: str, message: str) -> None:
        """A notification in every tab."""
        for client in self.server.get_clients().values():
            self._tell(client, level, message)

    @staticmethod
    def _tell(client: viser.ClientHandle | None, level: str, message: str) -> None:
        """A notification in one tab (nothing if the tab has gone)."""
        if client is None:
            return
        color = NOTICE_COLORS.get(level, "gray")
        title = {"error": "Error", "warning": "Warning", "info": "Note"}.get(level, level)
        with contextlib.suppress(Exception):  # a client that just left
            client.add_notification(title, message, auto_close_seconds=8.0 if level != "error" else 15.0, color=color)

    def on_command_applied(self, cmd: AnyCommand) -> None:
        """`SimLoop.on_applied` (sim thread): tell the other tabs what a viewer's command did
        (`shared_session.describe`), once per message and viewer within SHARED_NOTE_EVERY_S
        (a dragged slider applies a command per tick)."""
        if cmd.viewer is None:
            return
        what = describe(cmd, self.loop.runner.controller.name)
        if what is None:
            return
        now = time.monotonic()
        key = (cmd.viewer, what)
        if now - self._shared_notes.get(key, -math.inf) < SHARED_NOTE_EVERY_S:
            return
        self._shared_notes[key] = now
        self._tell_others(cmd.viewer, what)

    def _tell_others(self, actor: viser.ClientHandle | int | None, what: str) -> None:
        """Tell every other tab what `actor` (a tab or its client id) changed: the simulation is shared."""
        if actor is None:
            return
        actor_id = actor if isinstance(actor, int) else actor.client_id
        for client in self.server.get_clients().values():
            if client.client_id != actor_id:
                self._tell_viewer(client, f"Another viewer {what}.")

    def _tell_viewer(self, client: viser.ClientHandle, message: str) -> None:
        with contextlib.suppress(Exception):
            client.add_notification("Shared session", message, auto_close_seconds=6.0, color="grape")

    def _controller_help(self, name: str) -> str:
        code = self.loop.settings.user_code.get(name)
        if code is not None:
            return (f"<small>your controller <code>{code.filename}</code> (function {code.function}); "
                    "saving the file reloads it; its source is in *Code*</small>")
        return f"<small>{CONTROLLERS[name].description}</small>"

    # -- the Code view -----------------------------------------------------------------------
    def _code_markdown(self, controller: Any) -> str:
        """The source of the running controller if it is a user file, else which files there are."""
        code = getattr(controller, "code", None)
        if code is not None:
            return "<small>The source that is running now (read-only; edit the file, it reloads on save).</small>\n\n" \
                + source_markdown(code)
        files = ", ".join(f"`{label}`" for label in self.loop.settings.user_code)
        name = getattr(controller, "name", self.loop.settings.controller)
        return (f"**{name}** is a built-in controller (compiled). Your own controller files appear here when one "
                f"runs: start the dashboard with `kuka-lab serve --controller-file my_controller.py` "
                + (f"(loaded now: {files})." if files else "(none loaded now)."))

    def update_code_view(self) -> None:
        """Refresh the Code view when the running controller or its version changed."""
        ctrl = self.loop.runner.controller
        code = getattr(ctrl, "code", None)
        key = (ctrl.name, code.sha256 if code is not None else "")
        if key != self._code_shown:
            self._code_shown = key
            self.code_view.content = self._code_markdown(ctrl)

    # -- status ----------------------------------------------------------------------------
    STATUS_ROWS = 5  # fixed: a longer state never wraps and moves the tabs below

    @classmethod
    def _status_html(cls, st: Status | None, viewers: int = 1) -> str:
        rows = ["starting…"] if st is None else cls._status_rows(st, viewers)
        rows = rows + [""] * (cls.STATUS_ROWS - len(rows))
        cells = "".join(
            f"<div title='{_strip_tags(r)}' style='white-space:nowrap;overflow:hidden;text-overflow:ellipsis;"
            f"height:1.5em'>{r or '&nbsp;'}</div>" for r in rows[:cls.STATUS_ROWS])
        return ("<div data-testid='kuka-status' style='font-family:ui-monospace,monospace;font-size:12px;"
                f"line-height:1.5;padding:4px 2px;box-sizing:content-box;height:{1.5 * cls.STATUS_ROWS}em;"
                # (content-box: the rows' height plus the padding; viser's CSS makes boxes border-box,
                # which cut the fifth row; the margin keeps it clear of the tab bar below)
                "margin-bottom:10px;overflow:hidden;color:#2b2d31'>"
                + cells + "</div>")

    @staticmethod
    def _status_rows(st: Status, viewers: int) -> list[str]:
        m = st.margin
        color = "#1a7f37" if m < 1.0 else ("#a66f00" if m < 1.6 else "#c00000")
        user_code = st.diverged is not None and st.stopped_by == "user_code"
        if user_code:
            state = "paused: your controller failed"
        elif st.diverged:
            state = "DIVERGED"
        elif st.paused:
            state = "paused"
        elif st.task_running and st.task_end is not None and st.t < st.task_end:
            state = f"running task (last goal due at {st.task_end:g} s)"
        elif st.task_running:
            state = "task done, holding the last goal"
        else:
            state = "holding"
        speed = "max" if st.speed < 0 else f"{st.speed:g}×"
        flags = []
        if st.saturated:
            flags.append("<span style='color:#c00000'>torque saturated</span>")
        if st.at_limit:
            flags.append("<span style='color:#c00000'>joint limit</span>")
        rows = [
            f"<b>t</b> {st.t:7.3f} s &nbsp; <b>RTF</b> {st.rtf:4.2f} ({speed}) &nbsp; <b>{state}</b>",
            (f"<b>{st.controller}</b> @ {1.0 / st.dt:,.0f} Hz (dt {st.dt * 1e3:g} ms) on {st.robot}"
            f" · {st.engine} engine"),
            # The number first: the panel is narrow, and the end of a row is what gets cut.
            (f"<b>stability margin</b> <span style='color:{color};font-weight:bold'>{m:.2f}</span>"
             f" (unstable ≥ 2) = dt·λmax(M⁻¹(D+dt·K/2))" if m >= 0 else
             "<b>stability margin</b> not probed (your code is called once per tick only; tick "
             "<i>Probe my controller's margin</i> in Code, then Reset)"),
            f"<b>viewers</b> {viewers} · {st.model}" + (" · " + " · ".join(flags) if flags else ""),
        ]
        if user_code:  # nothing is lost: the failing tick did nothing
            rows.append(f"<span style='color:#c00000'>Paused at t = {st.diverged_at:.3f} s: {st.diverged}. "
                        "Save a fixed file to go on, or Reset.</span>")
        elif st.diverged:
            rows.append(f"<span style='color:#c00000'>Stopped at t = {st.diverged_at:.3f} s: {st.diverged}. "
                        "Reset to start again.</span>")
        return rows

    def update_status(self, st: Status) -> None:
        """Show the sim's status `st` (only when its text changed) and the checks that wait on it."""
        html = self._status_html(st, len(self.server.get_clients()))
        if html != self.status.content:
            self.status.content = html
        self._check_reset(st)
        self.update_code_view()


def _strip_tags(html: str) -> str:
    """The row's text for its tooltip (the full text of a row cut by the ellipsis)."""
    import re

    return re.sub(r"<[^>]+>", "", html).replace("&nbsp;", " ").replace("'", "’")
