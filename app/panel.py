"""The control panel: controller, task buttons, gain sliders, switches, push, export.

Wiring only: every callback posts a command to the sim thread's mailbox (coalesced per
widget, so slider spam collapses to its latest value) and never touches the simulation.
Gain widgets are generated from each controller's msgspec gains Struct, so a new
controller gets its sliders for free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable

import msgspec
import numpy as np
import viser

from kuka_core.controllers import CONTROLLERS, GainError, make_controller
from kuka_core.robot import Robot, available_robots

from .goals_panel import GoalsPanel
from .loop import SimLoop

# Slider ranges per gain name (min, max, step); other numeric gains get number fields.
SLIDER_RANGES: dict[str, tuple[float, float, float]] = {
    "P": (0.0, 500.0, 1.0), "D": (0.0, 20.0, 0.05),
    "K": (0.0, 5000.0, 10.0), "d": (0.0, 300.0, 0.5),
    "Kp": (0.0, 2000.0, 5.0), "Kd": (0.0, 200.0, 0.5),
    "k_null": (0.0, 50.0, 0.1), "d_null": (0.0, 20.0, 0.1),
}
RRC_RANGES = {"P": (0.0, 50.0, 0.1), "D": (0.0, 40.0, 0.1), "k_null": (0.0, 10.0, 0.1)}
IMPEDANCE_RANGES = {"D": (0.0, 5.0, 0.01)}
GAIN_LABELS = {"P": "P", "D": "D (joint damping gain)", "K": "K stiffness [N/m]", "d": "d damping [N·s/m]",
               "Kp": "Kp [1/s²]", "Kd": "Kd [1/s]", "k_null": "null-space gain", "d_null": "null-space damping",
               "nullspace": "null-space posture term", "joint_damping": "joint damping term (−Dθ̇)",
               "reg": "Λ regularisation", "damping": "DLS damping λ [m]"}
SPEEDS = {"0.1×": 0.1, "0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "as fast as possible": math.inf}
DT_CHOICES = {"auto (stable)": None, "1 ms (1 kHz)": 1e-3, "0.5 ms (2 kHz)": 5e-4, "0.25 ms (4 kHz)": 2.5e-4,
              "0.125 ms (8 kHz)": 1.25e-4}


def _range(controller: str, gain: str) -> tuple[float, float, float]:
    table = {"rrc": RRC_RANGES, "impedance": IMPEDANCE_RANGES}.get(controller, {})
    return table.get(gain) or SLIDER_RANGES.get(gain, (0.0, 100.0, 0.1))


@dataclass
class GainWidgets:
    """The widgets of one controller's gains (sliders, per-joint numbers, checkboxes)."""

    folder: Any
    widgets: dict[str, Any] = field(default_factory=dict)


class ControlPanel:
    """Builds the right-hand panel on `server.gui` and posts commands to `loop`."""

    def __init__(self, server: viser.ViserServer, loop: SimLoop, on_export: Callable[[viser.ClientHandle | None], None],
                 on_robot_change: Callable[[str], None]) -> None:
        self.server, self.loop = server, loop
        self._on_export = on_export
        self._on_robot_change = on_robot_change
        gui = server.gui
        s = loop.settings
        self.status = gui.add_html(self._status_html(None))
        tabs = gui.add_tab_group()
        with tabs.add_tab("Run", viser.Icon.PLAYER_PLAY):
            self.controller = gui.add_dropdown("Controller", tuple(CONTROLLERS), initial_value=s.controller)
            self.controller_help = gui.add_markdown(self._controller_help(s.controller))
            self.run_button = gui.add_button("Run task (home → goal 1 → goal 2)", color="orange", icon=viser.Icon.PLAYER_PLAY)
            with gui.add_folder("Playback"):
                self.pause_button = gui.add_button("Pause / resume", icon=viser.Icon.PLAYER_PAUSE)
                self.step_button = gui.add_button("Step 10 ticks", icon=viser.Icon.PLAYER_TRACK_NEXT)
                self.reset_button = gui.add_button("Reset (home, hold)", icon=viser.Icon.REFRESH)
                self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1×")
            with gui.add_folder("Task"):
                self.follow = gui.add_checkbox("Follow dragged goal", False,
                                               hint="The arm tracks a goal gizmo continuously (min-jerk from where it is)")
                self.goals_panel = GoalsPanel(gui, s.goals, self.notify)
                self.segment_time = gui.add_number("Segment time [s]", s.segment_time, min=0.2, max=60.0, step=0.1)
                self.dt = gui.add_dropdown("Control period", tuple(DT_CHOICES), initial_value="auto (stable)")
                self.robot = gui.add_dropdown("Robot", tuple(available_robots()), initial_value=s.robot)
        with tabs.add_tab("Gains", viser.Icon.ADJUSTMENTS) as self.gains_tab:
            self.gain_note = gui.add_markdown("")
        self.gain_widgets: dict[str, GainWidgets] = {}
        self.rebuild_gains(loop.robot())
        with tabs.add_tab("Switches", viser.Icon.TOGGLE_LEFT):
            self.gravity_comp = gui.add_checkbox("Simulator gravity compensation", True,
                                                 hint="Adds g(q) to the command (course: on for pd/rrc, off for impedance)")
            self.joint_damping = gui.add_checkbox("Model joint damping (0.5 N·m·s/rad)", s.joint_damping)
            self.saturate = gui.add_checkbox("Torque saturation at effort limits", s.saturate)
            gui.add_markdown("Controller switches (null-space term, impedance damping term) are in *Gains*.")
        with tabs.add_tab("Push", viser.Icon.HAND_FINGER):
            gui.add_markdown("Enable, then drag the blue cube that appears next to the end effector: a spring "
                             "pulls the end effector along with it (f = k·Δ, Δ = how far you moved the cube; "
                             "applied through Jᵀ). *Release* removes the spring.")
            self.push_enable = gui.add_checkbox("Push the arm", False)
            self.push_stiffness = gui.add_slider("Spring k [N/m]", 0.0, 2000.0, 10.0, 300.0)
            self.push_release = gui.add_button("Release")
        with tabs.add_tab("Export", viser.Icon.DOWNLOAD):
            gui.add_markdown("Downloads `session.json`, `log.csv`, `log.npz` and `report.html` of the current run "
                             "(including gain changes, recorded as timed events) as one zip.")
            self.export_button = gui.add_button("Export session", icon=viser.Icon.DOWNLOAD)
            self.export_status = gui.add_markdown("")
        self._wire()

    # -- gains ---------------------------------------------------------------------------
    def rebuild_gains(self, robot: Robot) -> None:
        """(Re)build every controller's gain widgets from its defaults on `robot` (the
        robot's own per-joint defaults included) and the user's overrides so far."""
        for gw in self.gain_widgets.values():
            gw.folder.remove()
        self.gain_widgets = {}
        self.gain_note.content = (f"Sliders act at once. On **{robot.name}** some defaults are per joint "
                                  "(shown under *expert*); a slider sets every joint to one value.")
        with self.gains_tab:
            for name in CONTROLLERS:
                self.gain_widgets[name] = self._build_gains(name, robot)
        self._show_gains(self.controller.value)

    def _build_gains(self, name: str, robot: Robot) -> GainWidgets:
        gui = self.server.gui
        try:
            gains = make_controller(name, robot, self.loop.settings.gains.get(name, {})).gains
        except (GainError, ValueError):  # overrides for another arm (e.g. 7 values on a 6-DOF arm)
            gains = make_controller(name, robot).gains
        defaults = msgspec.structs.asdict(gains)
        folder = gui.add_folder(f"{name} gains", visible=False)
        gw = GainWidgets(folder)
        with folder:
            expert: dict[str, Any] = {}
            for key, value in defaults.items():
                label = GAIN_LABELS.get(key, key)
                if isinstance(value, bool):
                    gw.widgets[key] = gui.add_checkbox(label, value)
                elif key in SLIDER_RANGES and isinstance(value, (int, float, list)):
                    lo, hi, step = _range(name, key)
                    one = float(np.median(value)) if isinstance(value, list) else float(value)
                    gw.widgets[key] = gui.add_slider(label, lo, hi, step, min(max(one, lo), hi))
                elif isinstance(value, (int, float)) or isinstance(value, list):
                    expert[key] = value
            with gui.add_folder("expert", expand_by_default=False):
                n = robot.nq
                for key, value in defaults.items():
                    if key in gw.widgets and not isinstance(value, bool) and key in SLIDER_RANGES:
                        size = 3 if self._task_gain(name, key) else n
                        values = np.broadcast_to(np.asarray(value, dtype=float), (size,)) \
                            if np.size(value) in (1, size) else np.full(size, float(np.median(value)))
                        gw.widgets[f"{key}[]"] = [gui.add_number(f"{key} joint/axis {i + 1}", float(values[i]),
                                                                 min=0.0, step=0.01)
                                                  for i in range(size)]
                for key, value in expert.items():
                    if isinstance(value, list):
                        gw.widgets[key] = [gui.add_number(f"{key} {i + 1}", float(v), step=0.01) for i, v in enumerate(value)]
                    else:
                        gw.widgets[key] = gui.add_number(GAIN_LABELS.get(key, key), float(value), min=0.0, step=1e-3)
        self._wire_gains(name, gw)
        return gw

    @staticmethod
    def _task_gain(controller: str, key: str) -> bool:
        """Gains that act on the 3 task axes rather than on joints."""
        return (controller in ("rrc",) and key == "P") or (controller == "impedance" and key in ("K", "d")) or \
            (controller == "osc" and key in ("Kp", "Kd"))

    def _post_gain(self, controller: str, key: str, value: Any) -> None:
        if controller != self.controller.value:
            # Remember for when this controller is selected; validated then.
            self.loop.settings.gains.setdefault(controller, {})[key] = value
            return
        self.loop.post("gains", {key: value}, key=f"gains:{controller}:{key}")

    def _wire_gains(self, name: str, gw: GainWidgets) -> None:
        for key, w in gw.widgets.items():
            if isinstance(w, list):
                base = key[:-2] if key.endswith("[]") else key

                def on_vec(e, base=base, ws=w) -> None:
                    if e.client is None:  # set from Python (the slider below), not by a user
                        return
                    values = [float(x.value) for x in ws]
                    if not all(math.isfinite(v) for v in values):
                        self.notify("error", f"{base}: every value must be a finite number")
                        return
                    self._post_gain(name, base, values)
                for x in w:
                    x.on_update(on_vec)
            else:
                def on_scalar(e, key=key, w=w) -> None:
                    if e.client is None:
                        return
                    value = w.value
                    if isinstance(value, float) and not math.isfinite(value):
                        self.notify("error", f"{key}: must be a finite number")
                        return
                    self._post_gain(name, key, value)
                    # Keep the per-joint view in step with the one-value slider.
                    vec = gw.widgets.get(f"{key}[]")
                    if vec is not None and not isinstance(value, bool):
                        for x in vec:
                            x.value = float(value)
                w.on_update(on_scalar)

    def _show_gains(self, name: str) -> None:
        for n, gw in self.gain_widgets.items():
            gw.folder.visible = n == name

    # -- wiring --------------------------------------------------------------------------
    def _wire(self) -> None:
        loop = self.loop

        @self.controller.on_update
        def _(_e) -> None:
            name = self.controller.value
            self._show_gains(name)
            self.controller_help.content = self._controller_help(name)
            loop.post("controller", {"name": name}, key="controller")
            self.gravity_comp.value = CONTROLLERS[name].sim_gravity_comp

        self.run_button.on_click(lambda _e: self._run_task())
        self.pause_button.on_click(lambda _e: loop.post("toggle_pause"))
        self.step_button.on_click(lambda _e: loop.post("step", {"n": 10}))
        self.reset_button.on_click(lambda _e: loop.post("reset"))
        self.speed.on_update(lambda _e: loop.post("speed", {"speed": SPEEDS[self.speed.value]}, key="speed"))
        self.dt.on_update(lambda _e: loop.post("settings", {"dt": DT_CHOICES[self.dt.value]}, key="dt"))

        @self.segment_time.on_update
        def _(_e) -> None:
            v = float(self.segment_time.value)
            if not (math.isfinite(v) and 0.2 <= v <= 60.0):
                self.notify("error", f"segment time must be between 0.2 and 60 s, got {v}")
                return
            loop.post("settings", {"segment_time": v}, key="segment_time")

        self.robot.on_update(lambda _e: self._on_robot_change(self.robot.value))
        for box, key in ((self.gravity_comp, "gravity_comp"), (self.joint_damping, "joint_damping"), (self.saturate, "saturate")):
            box.on_update(lambda _e, box=box, key=key: loop.post("switches", {key: bool(box.value)}, key=f"switch:{key}"))
        self.export_button.on_click(lambda e: self._on_export(e.client))

    def _run_task(self) -> None:
        # The task runs with exactly what the panel shows.
        self.loop.post("settings", {"controller": self.controller.value,
                                    "gravity_comp": bool(self.gravity_comp.value)})
        self.loop.post("run_task")

    # -- status ----------------------------------------------------------------------------
    def notify(self, level: str, message: str) -> None:
        color = {"error": "red", "warning": "yellow", "info": "blue"}.get(level, "gray")
        title = {"error": "Error", "warning": "Warning", "info": "Note"}.get(level, level)
        for client in self.server.get_clients().values():
            try:
                client.add_notification(title, message, auto_close_seconds=8.0 if level != "error" else 15.0,
                                        color=color)
            except Exception:
                pass  # a client that just left

    @staticmethod
    def _controller_help(name: str) -> str:
        c = CONTROLLERS[name]
        return f"<small>{c.description}</small>"

    @staticmethod
    def _status_html(st) -> str:
        if st is None:
            return "<div style='font-family:monospace'>starting…</div>"
        m = st.margin
        color = "#1a7f37" if m < 1.0 else ("#d4a000" if m < 1.6 else "#d00000")
        if st.diverged:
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
            flags.append("<span style='color:#d00000'>torque saturated</span>")
        if st.at_limit:
            flags.append("<span style='color:#d00000'>joint limit</span>")
        rows = [
            f"<b>t</b> {st.t:7.3f} s &nbsp; <b>RTF</b> {st.rtf:4.2f} ({speed}) &nbsp; <b>{state}</b>",
            f"<b>{st.controller}</b> @ {1.0 / st.dt:,.0f} Hz (dt {st.dt * 1e3:g} ms) on {st.robot}"
            f" <small>· {st.engine} engine</small>",
            f"<b>stability margin</b> dt·λmax(M⁻¹D) = <span style='color:{color};font-weight:bold'>{m:.2f}</span>"
            f" <small>(unstable ≥ 2)</small>",
        ]
        if flags:
            rows.append(" · ".join(flags))
        if st.diverged:
            rows.append(f"<span style='color:#d00000'>Stopped at t = {st.diverged_at:.3f} s: {st.diverged}. Reset to start again.</span>")
        return ("<div data-testid='kuka-status' style='font-family:ui-monospace,monospace;font-size:12px;"
                "line-height:1.5;padding:4px 2px'>" + "<br>".join(rows) + "</div>")

    def update_status(self, st) -> None:
        html = self._status_html(st)
        if html != self.status.content:
            self.status.content = html
