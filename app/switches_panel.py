"""The Switches tab: the simulator's switches (gravity compensation, joint friction, torque
saturation, the motors' rotor inertia) and the controller's model, each posting a command.

The controller's model is part of a task run's scenario (the session replays it), so while a
task runs the dropdown is disabled and says why; on an idle run a change takes effect at
once (the sim thread starts a new hold with it: `CommandHandlers.apply_settings`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import viser

from kuka_core.controllers import CONTROLLERS
from kuka_core.robot import ROBOTS, Robot

from .loop import SimLoop
from .shown_values import show_value
from .status import Status
from .ui_calls import UiCalls, viewer_id

CONTROLLER_MODELS = {"same as the plant": "plant", "links only (no rotor inertia)": "links_only",
                     "course inertias (iiwa14-course)": "course"}
MODEL_HINT = "What computed torque, osc and impedance compute M and g with (applies at once on an idle run)"
MODEL_LOCKED = ("<small>The controller's model is part of the running task (its session replays it): "
                "press *Reset*, then change it.</small>")


def model_label(kind: str) -> str:
    return next(label for label, k in CONTROLLER_MODELS.items() if k == kind)


def rotor_available(robot_name: str) -> bool:
    spec = ROBOTS.get(robot_name)
    return spec is not None and spec.armature is not None


class SwitchesPanel:
    """The Switches tab's widgets in the current GUI container. `gravity_for(name)`: the
    course's gravity-compensation setting for a controller (a file's GRAVITY_COMP);
    `rotor_changed(on)`: called after the rotor switch (the gain defaults shown change)."""

    def __init__(self, gui: viser.GuiApi, loop: SimLoop, ui: UiCalls, controller: str,
                 gravity_for: Callable[[str], bool], rotor_changed: Callable[[bool], None]) -> None:
        self.loop, self._gravity_for, self._rotor_changed = loop, gravity_for, rotor_changed
        s = loop.settings
        self.gravity_comp = gui.add_checkbox("Simulator gravity compensation", gravity_for(controller),
                                             hint="Adds g(q) to the command (course: on for pd/rrc, off for the "
                                                  "laws that contain g themselves)")
        self.gravity_note = gui.add_markdown(self.gravity_note_text(controller, changed=False))
        self.joint_damping = gui.add_checkbox("Joint friction (model's viscous damping, 0.5 N·m·s/rad)",
                                              s.joint_damping, hint="Friction in the simulated arm, not a controller term")
        self.saturate = gui.add_checkbox("Torque saturation at effort limits", s.saturate)
        self.rotor_inertia = gui.add_checkbox(
            "Motor rotor inertia (reflected, Drake's estimate)", self.rotor_default(s.robot),
            disabled=not rotor_available(s.robot),
            hint="Each motor's rotor, through its gear of ratio N, adds I_rotor·N² to M's diagonal "
                 "(3.4 kg·m² on joints 1–4). Off: the links-only arm. Recorded, replays bit for bit.")
        self.controller_model = gui.add_dropdown("Controller's model", tuple(CONTROLLER_MODELS),
                                                 initial_value=model_label(s.controller_model), hint=MODEL_HINT)
        self.model_note = gui.add_markdown("")
        gui.add_markdown("<small>Controller terms (null-space posture, the impedance law's −Dθ̇) are in "
                         "*Gains*.</small>")
        self._locked = False
        self._wire(ui)

    def _wire(self, ui: UiCalls) -> None:
        loop = self.loop

        @self.rotor_inertia.on_update
        @ui.callback
        def _(e: viser.GuiEvent[Any]) -> None:
            on = bool(self.rotor_inertia.value)
            loop.post("switches", {"rotor_inertia": on}, key="switch:rotor_inertia", viewer=viewer_id(e.client))
            self._rotor_changed(on)  # the defaults shown (and "Restore defaults") are the plant's as it is now

        @self.controller_model.on_update
        @ui.callback
        def _(e: viser.GuiEvent[Any]) -> None:
            if e.client is not None:
                loop.post("settings", {"controller_model": CONTROLLER_MODELS[self.controller_model.value]},
                          viewer=viewer_id(e.client))

        for box, key in ((self.gravity_comp, "gravity_comp"), (self.joint_damping, "joint_damping"),
                         (self.saturate, "saturate")):
            def on_switch(e: viser.GuiEvent[viser.GuiCheckboxHandle], box: viser.GuiCheckboxHandle = box,
                          key: str = key) -> None:
                loop.post("switches", {key: bool(box.value)}, key=f"switch:{key}", viewer=viewer_id(e.client))
            box.on_update(ui.callback(on_switch))

    # -- state shown ----------------------------------------------------------------------------
    def rotor_default(self, robot_name: str) -> bool:
        chosen = self.loop.settings.rotor_inertia
        spec = ROBOTS.get(robot_name)
        return bool(spec.rotor_inertia if chosen is None and spec is not None else chosen) and \
            rotor_available(robot_name)

    def plant_robot(self, rotor: bool | None = None) -> Robot:
        """The cached robot with the rotor inertia as the switch says (a clone: the cache is
        never changed)."""
        robot = self.loop.robot()
        on = bool(self.rotor_inertia.value) if rotor is None else rotor
        return robot.with_rotor_inertia(on) if rotor_available(robot.name) else robot

    def sync_robot(self, robot_name: str) -> None:
        """After a robot change: the rotor switch shows that arm's default (or the user's
        choice) and is disabled where there is no rotor data; the model as the loop has it."""
        self.rotor_inertia.disabled = not rotor_available(robot_name)
        self.rotor_inertia.value = self.rotor_default(robot_name)  # type: ignore[misc]
        self.controller_model.value = model_label(self.loop.settings.controller_model)  # type: ignore[misc]

    def controller_chosen(self, name: str) -> bool:
        """The controller changed: gravity compensation follows the course's setting for it;
        True if that changed the switch."""
        course = self._gravity_for(name)
        changed = bool(self.gravity_comp.value) != course
        self.gravity_comp.value = course  # type: ignore[misc]
        self.gravity_note.content = self.gravity_note_text(name, changed)
        return changed

    def show(self, controller: str, *, gravity_comp: bool, joint_damping: bool, saturate: bool,
             rotor_inertia: bool) -> None:
        """Show these switches (the live run's, for `controller`) without posting them."""
        for box, on in ((self.gravity_comp, gravity_comp), (self.joint_damping, joint_damping),
                        (self.saturate, saturate), (self.rotor_inertia, rotor_inertia)):
            show_value(box, on)
        self.gravity_note.content = self.gravity_note_text(controller, changed=False)

    def gravity_note_text(self, name: str, changed: bool) -> str:
        on = self._gravity_for(name)
        why = "the law contains no g(q)" if on else "its law contains g(q) itself"
        if name not in CONTROLLERS:
            why = f"GRAVITY_COMP = {on} in the file"
        verb = "Set" if changed else "Is"
        return (f"<small>{verb} **{'on' if on else 'off'}** for **{name}**, the course's setting ({why}). "
                "Changing the controller sets it again; tick or untick to override.</small>")

    def update(self, st: Status) -> None:
        """At the status rate: the model dropdown is locked while a task runs, and says why."""
        locked = st.task_running
        if locked != self._locked:
            self._locked = locked
            self.controller_model.disabled = locked
            self.model_note.content = MODEL_LOCKED if locked else ""
        if not locked and self.controller_model.value != model_label(st.controller_model):
            self.controller_model.value = model_label(st.controller_model)  # type: ignore[misc]


__all__ = ["CONTROLLER_MODELS", "SwitchesPanel", "model_label", "rotor_available"]
