"""The control panel: the status line, then tabs — Run (controller, task buttons, playback,
task settings, robot), Gains (`gains_panel.py`), Switches (`switches_panel.py`), Push, Replay
(Export, then what `app/replay` adds: open, timeline, compare), Code (`code_view.py`).

Wiring only: every callback posts a command to the sim thread's mailbox (coalesced per
widget, so slider spam collapses to its latest value) and never writes the simulation's
state. Every callback runs on viser's event loop and every other call into viser goes
through `ui_calls.UiCalls` (the one safe place); notifications are `notices.Notices`'.
A later dashboard piece is a module like these, built here in one line in its tab.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Final

import viser

from kuka_core.controllers import CONTROLLERS
from kuka_core.robot import Robot, available_robots
from kuka_core.stability import MARGIN_UNSTABLE

from .client_hooks import install_client_hooks
from .code_view import CodeView
from .commands import AnyCommand, ContinueCommand
from .gains_panel import GainsPanel
from .goals_panel import GoalsPanel
from .loop import SimLoop, Status
from .notices import Notices
from .numbers import format_number, parse_in_range
from .shown_values import show_value
from .status import ResetReport
from .status_view import status_html, status_rows
from .switches_panel import CONTROLLER_MODELS, SwitchesPanel
from .ui_calls import UiCalls, viewer_id

SPEEDS = {"0.1×": 0.1, "0.25×": 0.25, "0.5×": 0.5, "1×": 1.0, "2×": 2.0, "as fast as possible": math.inf}
DT_CHOICES = {"auto (stable)": None, "1 ms (1 kHz)": 1e-3, "0.5 ms (2 kHz)": 5e-4, "0.25 ms (4 kHz)": 2.5e-4,
              "0.125 ms (8 kHz)": 1.25e-4}
SEGMENT_TIME_RANGE = (0.2, 60.0)  # [s]
SPRING_RANGE = (0.0, 2000.0)  # the push spring's k [N/m]
SECONDARY: Final = "gray"  # every button but Run task: one primary action per panel
# viser 1.1 defines a GUI input's `value` setter apart from its getter, so mypy reads `value`
# as read-only; the assignments marked `# type: ignore[misc]` below are that, nothing else.


def dt_label(dt: float | None) -> str:
    """The *Control period* label for a period `dt` [s] (None: auto); a period that is not
    one of DT_CHOICES (a recording's own) gets a label of the same form."""
    for label, choice in DT_CHOICES.items():
        if choice == dt or (choice is not None and dt is not None and math.isclose(choice, dt, rel_tol=1e-9)):
            return label
    assert dt is not None  # (None is DT_CHOICES' first label)
    return f"{dt * 1e3:g} ms ({1.0 / dt:,.0f} Hz)"


def reset_text(rep: ResetReport) -> str:
    """What a Reset did, in words: whose gains it runs with and whether they are stable."""
    gains = (f"{rep.controller}'s default gains for {rep.robot}" if rep.defaults
             else f"your {rep.controller} gains ({', '.join(rep.changed)} set by you, not the defaults)")
    where = f"at dt = {rep.dt * 1e3:g} ms"
    period = " (period on auto)" if rep.dt_auto else ""
    if not math.isfinite(rep.margin) or rep.margin < 0:  # a user's file, not probed: nothing to say of its stability
        return f"Reset runs with {gains} at dt = {rep.dt * 1e3:g} ms (its stability margin is not probed){period}."
    if rep.margin < MARGIN_UNSTABLE:
        return f"Reset runs with {gains}: stable {where} (stability margin {rep.margin:.2f} < 2){period}."
    fixes = ["*Restore default gains and reset* below goes back to the defaults in one click"] if not rep.defaults else []
    if not rep.dt_auto:
        fixes.append("set the control period to auto")
    fixes.append("lower the gains" if rep.defaults else "lower the gains that are too high")
    return (f"Reset runs with {gains}, which are **unstable** {where}: stability margin {rep.margin:.2f} ≥ 2, "
            f"so the run will diverge again{period}. To fix it: {'; or '.join(fixes)}.")


class ControlPanel:
    """Builds the right-hand panel on `server.gui` and posts commands to `loop`."""

    def __init__(self, server: viser.ViserServer, loop: SimLoop, on_export: Callable[[viser.ClientHandle | None], None],
                 on_robot_change: Callable[[str, int | None], None], ui: UiCalls | None = None) -> None:
        self.server, self.loop = server, loop
        self.ui = ui or UiCalls(server)
        self._on_export, self._on_robot_change = on_export, on_robot_change
        self.notices = Notices(server, self.ui, lambda: loop.runner.controller.name)
        self.codes = dict(loop.settings.user_code)  # the UI's copy of the user's files (watcher thread updates it)
        self._reset_check: tuple[int, viser.ClientHandle | None] | None = None
        # True while a recorded run owns the status line (server.py sets it to the replay's state): a
        # live status queued just before a replay entered must not overwrite "replay of NAME".
        self.status_taken: Callable[[], bool] = lambda: False
        install_client_hooks(server)
        gui = server.gui
        s = loop.settings
        self.status = gui.add_html(status_html(None))
        # Six tabs, labels without icons: one row in the panel at a 1280 px window (seven with
        # icons took two rows). Export lives in Replay: both are runs on file (out and in).
        tabs = gui.add_tab_group()
        with tabs.add_tab("Run"):
            self._build_run_tab(gui)
        with tabs.add_tab("Gains") as gains_tab:
            pass
        self.gains = GainsPanel(gui, gains_tab, loop, lambda: self.controller.value, self.codes, self.notices.tell,
                                on_restore=self.restore_defaults)
        self.gains.rebuild(loop.robot())
        with tabs.add_tab("Switches"):
            self.switches = SwitchesPanel(gui, loop, self.ui, s.controller, self._course_gravity,
                                          lambda on: self.gains.rebuild(self.switches.plant_robot(on)))
        with tabs.add_tab("Push"):
            self._build_push_tab(gui)
        # (not "Runs": a tab found by name "Run" — a substring match — would be ambiguous); the
        # rest of the tab is filled by app/replay (server.py), under the Export folder.
        with tabs.add_tab("Replay") as self.runs_tab, gui.add_folder("Export the live run"):
            gui.add_markdown("<small>Downloads the run since the last *Run task* (its hold included) as one "
                             "zip: `session.json` (gain changes and switches as timed events), `log.csv` and "
                             "`log.npz` (one row per tick, the stability margin as the last column), "
                             "`run.json`, `report.html` and `replay.html` (the arm in 3D, offline). "
                             "*Open run* below opens it again.</small>")
            self.export_button = gui.add_button("Export session", color=SECONDARY, icon=viser.Icon.DOWNLOAD)
            self.export_status = gui.add_markdown("")
        with tabs.add_tab("Code"):
            self.probe_margin = gui.add_checkbox(
                "Probe my controller's margin", s.probe_margin, visible=bool(self.codes),
                hint="Computes your file's stability margin by extra calls of its code (15 every 0.1 s, on a copy of "
                     "its module, prints discarded); from the next Run task / Reset")
            self.code = CodeView(gui, self.codes, s.controller)
        self._wire()

    # -- building -----------------------------------------------------------------------------
    def _build_run_tab(self, gui: viser.GuiApi) -> None:
        s = self.loop.settings
        self.controller = gui.add_dropdown("Controller", (*CONTROLLERS, *self.codes), initial_value=s.controller)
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
            self.dt_choices: dict[str, float | None] = dict(DT_CHOICES)  # (+ a continued recording's period)
            self.dt = gui.add_dropdown("Control period", tuple(self.dt_choices), initial_value="auto (stable)")
            self.robot = gui.add_dropdown("Robot", tuple(available_robots()), initial_value=s.robot)

    def _build_push_tab(self, gui: viser.GuiApi) -> None:
        lo, hi = SPRING_RANGE
        gui.add_markdown("Enable, then drag the blue cube that appears next to the end effector: a spring "
                         "pulls the end effector along with it (f = k·Δ, Δ = how far you moved the cube; "
                         "applied through Jᵀ). *Release* removes the spring.")
        self.push_enable = gui.add_checkbox("Push the arm", False)
        self.push_stiffness = gui.add_slider("Spring k [N/m]", lo, hi, 10.0, 300.0)
        with gui.add_form(None) as self.spring_form:
            self.spring_field = gui.add_text("k [N/m]", format_number(300.0),
                                             hint=f"{lo:g} … {hi:g} N/m; Enter or leave the field to apply")
        self.push_release = gui.add_button("Release", color=SECONDARY)

    # -- what other parts call (any thread) ------------------------------------------------------
    @property
    def rotor_inertia(self) -> viser.GuiCheckboxHandle:
        return self.switches.rotor_inertia

    def notify(self, level: str, message: str) -> None:
        """A notification in every tab."""
        self.notices.notify(level, message)

    def on_command_applied(self, cmd: AnyCommand) -> None:
        """`SimLoop.on_applied` (sim thread): tell the other tabs what a viewer's command did;
        after a continued run started, every widget shows its settings."""
        self.notices.command_applied(cmd)
        if isinstance(cmd, ContinueCommand):
            self.ui.call(self.show_live_settings)

    def show_live_settings(self) -> None:
        """Redraw the widgets to what the live run runs with (viser's event loop), posting
        nothing: the controller, its gains (every gain widget from the loop's settings, on the
        plant as the rotor switch now says), the simulator's switches, the control period and
        the robot. (*Continue from here*: the sim thread took the recording's settings at that
        tick; writing them back as a user's changes would record events into the new run.)"""
        r, s = self.loop.runner, self.loop.settings
        name = r.controller.name
        show_value(self.controller, name)
        self.controller_help.content = self._controller_help(name)
        self._clear_reset_note()
        options = r.sim.options
        self.switches.show(name, gravity_comp=bool(options.gravity_comp), joint_damping=bool(options.joint_damping),
                           saturate=bool(options.saturate), rotor_inertia=bool(r.rotor_inertia))
        label = dt_label(s.dt)
        if label not in self.dt_choices:  # (a recording's period that is not one of the choices)
            self.dt_choices[label] = s.dt
            self.dt.options = tuple(self.dt_choices)
        show_value(self.dt, label)
        show_value(self.robot, s.robot)
        self.gains.rebuild(self.switches.plant_robot())

    def rebuild_for_robot(self, robot_name: str) -> None:
        """After a robot switch (viser's event loop): that arm's switches and gain widgets,
        and no note left over from the other arm's Reset."""
        self.switches.sync_robot(robot_name)
        self.gains.rebuild(self.switches.plant_robot())
        self._clear_reset_note()

    def user_code_changed(self, code: Any) -> None:
        """A user file was reloaded (watcher thread): its widgets and help, on viser's loop."""
        def on_loop() -> None:
            new = code.label not in self.codes
            self.codes[code.label] = code
            if new:  # a function added from Python (kuka_lab.Lab): into the dropdown
                self.controller.options = (*CONTROLLERS, *self.codes)
                self.probe_margin.visible = True
            self.gains.rebuild_one(code.label)
            if self.controller.value == code.label:
                self.controller_help.content = self._controller_help(code.label)
        self.ui.call(on_loop)

    def restore_defaults(self, name: str, client: viser.ClientHandle | None = None, say: bool = True) -> None:
        """Put `name`'s gains back to the robot's defaults; `say`: tell `client` what was
        loaded (not when a Reset follows at once: its note says it)."""
        self.gains.restore_defaults(name, client)
        self.notices.tell_others(client, f"restored {name}'s default gains")
        st = self.loop.status()  # after a rotor-inertia switch the defaults are another arm's: say which
        arm = f"{st.robot}, rotor inertia {'on' if st.rotor_inertia else 'off (links only)'}"
        then = (" The run was stopped: press Reset to run with them." if st.diverged is not None
                else " The stability margin in the status line updates within 0.1 s of sim time.")
        if say:
            self.notices.tell(client, "info", f"Loaded {name}'s default gains for {arm}.{then}")

    # -- wiring --------------------------------------------------------------------------------
    def _wire(self) -> None:
        loop, on = self.loop, self.ui.callback

        @self.probe_margin.on_update
        @on
        def _(e: viser.GuiEvent[Any]) -> None:
            loop.post("settings", {"probe_margin": bool(self.probe_margin.value)}, viewer=viewer_id(e.client))

        @self.controller.on_update
        @on
        def _(e: viser.GuiEvent[Any]) -> None:
            name = self.controller.value
            self.gains.show(name)
            self.controller_help.content = self._controller_help(name)
            self._clear_reset_note()
            loop.post("controller", {"name": name}, key="controller", viewer=viewer_id(e.client))
            if self.switches.controller_chosen(name) and e.client is not None:
                course = self._course_gravity(name)
                self.notices.tell(e.client, "info", f"Simulator gravity compensation is now "
                                                    f"{'on' if course else 'off'} for {name} (the course's setting; "
                                                    "see Switches).")

        def restore_and_reset(e: viser.GuiEvent[viser.GuiButtonHandle]) -> None:
            self.restore_defaults(self.controller.value, e.client, say=False)
            self._reset(e.client)

        self.run_button.on_click(on(lambda e: self._run_task(e.client)))
        self.pause_button.on_click(on(lambda e: loop.post("toggle_pause", viewer=viewer_id(e.client))))
        self.step_button.on_click(on(lambda e: loop.post("step", {"n": 10}, viewer=viewer_id(e.client))))
        self.reset_button.on_click(on(lambda e: self._reset(e.client)))
        self.reset_restore.on_click(on(restore_and_reset))
        self.speed.on_update(on(lambda e: loop.post("speed", {"speed": SPEEDS[self.speed.value]}, key="speed",
                                                    viewer=viewer_id(e.client))))
        self.dt.on_update(on(lambda e: loop.post("settings", {"dt": self.dt_choices[self.dt.value]}, key="dt",
                                                 viewer=viewer_id(e.client))))
        self.segment_form.on_submit(on(self._segment_typed))
        self.robot.on_update(on(lambda e: self._on_robot_change(self.robot.value, viewer_id(e.client))))
        self.spring_form.on_submit(on(self._spring_typed))
        self.push_stiffness.on_update(on(lambda e: setattr(self.spring_field, "value",
                                                           format_number(float(self.push_stiffness.value)))))
        self.export_button.on_click(on(lambda e: self._on_export(e.client)))

    def _segment_typed(self, e: viser.GuiEvent[Any]) -> None:
        lo, hi = SEGMENT_TIME_RANGE
        try:
            v = parse_in_range(self.segment_time.value, "segment time", lo, hi, "s")
        except ValueError as exc:
            self.notices.tell(e.client, "error", str(exc))
            return
        self.segment_time.value = format_number(v)  # type: ignore[misc]
        self.loop.post("settings", {"segment_time": v}, key="segment_time", viewer=viewer_id(e.client))

    def _spring_typed(self, e: viser.GuiEvent[Any]) -> None:
        try:
            k = parse_in_range(self.spring_field.value, "spring k", *SPRING_RANGE, "N/m")
        except ValueError as exc:
            self.notices.tell(e.client, "error", str(exc))
            return
        self.spring_field.value = format_number(k)  # type: ignore[misc]
        self.push_stiffness.value = k  # type: ignore[misc]  # (server.py reads the spring from the slider)

    def _run_task(self, client: viser.ClientHandle | None = None) -> None:
        # The task runs with exactly what the panel shows.
        self.loop.post("settings", {"controller": self.controller.value,
                                    "gravity_comp": bool(self.switches.gravity_comp.value)})
        self.loop.post("run_task", viewer=viewer_id(client))

    def _reset(self, client: viser.ClientHandle | None) -> None:
        """Reset, then (once the new run exists: `update_status`) say what it did."""
        self._reset_check = (self.loop.generation, client)
        self.loop.post("reset", viewer=viewer_id(client))

    def _clear_reset_note(self) -> None:
        self._reset_check = None
        self.reset_note.content = ""
        self.reset_restore.visible = False

    def _check_reset(self) -> None:
        rep = self.loop.reset_report
        if self._reset_check is None or rep is None or rep.generation <= self._reset_check[0]:
            return
        client = self._reset_check[1]
        self._reset_check = None
        text = reset_text(rep)
        unstable = rep.margin >= MARGIN_UNSTABLE
        self.reset_note.content = (f"<span style='color:#b00000'>{text}</span>" if unstable else f"<small>{text}</small>")
        self.reset_restore.visible = unstable and not rep.defaults
        plain = text.replace("**", "").replace("*", "“", 1).replace("*", "”", 1)
        self.notices.tell(client, "warning" if unstable else "info", plain)

    # -- helpers ---------------------------------------------------------------------------------
    def _course_gravity(self, name: str) -> bool:
        if name in self.codes:  # the file's GRAVITY_COMP
            return bool(self.gains.make(name).sim_gravity_comp)
        return bool(CONTROLLERS[name].sim_gravity_comp)

    def _controller_help(self, name: str) -> str:
        code = self.codes.get(name)
        if code is not None:
            return (f"<small>your controller <code>{code.filename}</code> (function {code.function}); "
                    "saving the file reloads it; its source is in *Code*</small>")
        return f"<small>{CONTROLLERS[name].description}</small>"

    # -- status (the UI thread) ------------------------------------------------------------------
    _status_rows = staticmethod(status_rows)  # (tests read the rows through the panel)

    def update_status(self, st: Status) -> None:
        """Show the sim's status `st` and the checks that wait on it, on viser's event loop."""
        controller = self.loop.runner.controller

        def on_loop() -> None:
            html = status_html(st, len(self.server.get_clients()))
            if html != self.status.content and not self.status_taken():
                self.status.content = html
            self._check_reset()
            self.code.update(controller)
            self.switches.update(st)
        self.ui.latest("status", on_loop)

    def plant_robot(self) -> Robot:
        return self.switches.plant_robot()


__all__ = ["CONTROLLER_MODELS", "DT_CHOICES", "SPEEDS", "ControlPanel", "dt_label", "reset_text"]
