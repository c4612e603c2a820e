"""How the sim thread applies each dashboard command: one method per command kind
(`CommandHandlers.APPLY`), the only code that changes the loop's settings and run.

Layers of a gain change, each with its own name: the panel *posts* a gains command
(`ControlPanel` → `SimLoop.post`), `apply_gains_command` here turns it into a recorded
`GainsEvent`, the `Runner` *applies the event* (`Runner._apply_gains_event`), and the law
*sets its gains* (`Controller.set_gains`); the compiled engine then takes the new values as
data (`Engine.set_gains`).
"""

from __future__ import annotations

from collections.abc import Callable
from itertools import accumulate
from typing import Any, ClassVar

import msgspec

from kuka_core.events import (
    ControllerData,
    ControllerEvent,
    DtData,
    DtEvent,
    ForceEvent,
    GainsEvent,
    GoalsData,
    GoalsEvent,
    SwitchesData,
    SwitchesEvent,
)
from kuka_core.runner import Runner
from kuka_core.scenario import Scenario
from kuka_core.stability import MARGIN_UNSTABLE
from kuka_core.user_controller import UserCode

from .auto_period import AutoPeriod
from .commands import (
    Command,
    ContinueCommand,
    ControllerCommand,
    DefaultsCommand,
    ForceCommand,
    GainsCommand,
    GoalsCommand,
    PauseCommand,
    RememberGainsCommand,
    ResetCommand,
    ResumeCommand,
    RobotCommand,
    RunTaskCommand,
    SettingsCommand,
    SpeedCommand,
    StepCommand,
    SwitchesCommand,
    TogglePauseCommand,
    UserCodeCommand,
)
from .loop_host import LoopHost
from .status import ResetReport


class CommandRefused(ValueError):
    """A command that cannot take effect now (one sentence; nothing changed)."""


class CommandHandlers:
    """The sim thread's command methods for the loop `host`, and its automatic period."""

    def __init__(self, host: LoopHost) -> None:
        self.host = host
        self.auto_period = AutoPeriod(host)

    def apply(self, cmd: Command) -> None:
        """Apply one command (raises what the running controller or robot refuses)."""
        self.APPLY[type(cmd)](self, cmd)

    # -- playback ------------------------------------------------------------------------
    def apply_pause_command(self, cmd: PauseCommand) -> None:
        self.host.paused = True

    def apply_resume_command(self, cmd: ResumeCommand) -> None:
        if self.host.runner.diverged is None:  # a run the guard stopped stays stopped until Reset
            self.host.paused = False

    def apply_toggle_pause_command(self, cmd: TogglePauseCommand) -> None:
        self.host.paused = not self.host.paused if self.host.runner.diverged is None else True

    def apply_step_command(self, cmd: StepCommand) -> None:
        if self.host.runner.diverged is None:
            self.host.paused = True
            self.host._advance(cmd.data.n)

    def apply_speed_command(self, cmd: SpeedCommand) -> None:
        self.host.pacer.speed = cmd.data.speed
        self.host.reanchor()  # the new speed counts from now

    def apply_run_task_command(self, cmd: RunTaskCommand) -> None:
        self.host.paused = False
        self.host.replace_runner(task=True)

    def apply_continue_command(self, cmd: ContinueCommand) -> None:
        """A recorded task run of the given scenario (a replay continued from one of its ticks:
        its q0, q̇0, law state and settings). The Runner checks it before anything changes; then
        the settings take its controller, gains, switches, controller model and period, so a
        later Reset keeps them (and the panel, redrawn from them, shows them)."""
        h, s = self.host, cmd.data
        if s.robot != h.settings.robot:
            raise CommandRefused(f"the run was recorded on {s.robot} and the live arm is {h.settings.robot}: "
                                 f"choose {s.robot} in the panel first")
        if s.embedded_code():  # (the Replay tab refuses first; a command from elsewhere too)
            raise CommandRefused("this run embeds a user's controller code, which the dashboard does not run")
        h.replace_runner(task=True, scenario=s)
        h.paused = False
        h.settings.controller = s.controller
        h.settings.gains[s.controller] = dict(s.gains)
        for key in ("gravity_comp", "joint_damping", "saturate", "rotor_inertia", "controller_model", "dt"):
            setattr(h.settings, key, getattr(s, key))  # (dt: the recording's period, fixed; None stays auto)

    def apply_reset_command(self, cmd: ResetCommand) -> None:
        h = self.host
        if h.runner.diverged is not None:  # paused by the guard, not by the user: Reset resumes
            h.paused = False
        h.replace_runner(task=False)
        h.reset_report = self._reset_report(h.runner)

    def _reset_report(self, r: Runner) -> ResetReport:
        """What the Reset just did: the gains it runs with, compared with the defaults."""
        defaults = msgspec.structs.asdict(self.host.make_controller(r.controller.name, {}).gains)
        now = msgspec.structs.asdict(r.controller.gains)
        changed = tuple(k for k, v in now.items() if msgspec.to_builtins(v) != msgspec.to_builtins(defaults.get(k)))
        return ResetReport(generation=self.host.generation, controller=r.controller.name, robot=r.robot.name,
                           defaults=not changed, changed=changed, dt=float(r.dt),
                           dt_auto=self.host.settings.dt is None, margin=float(r.margin))

    # -- what the next run is made of ----------------------------------------------------------
    def apply_robot_command(self, cmd: RobotCommand) -> None:
        """Another arm: a new idle run with that arm's defaults for every gain (the user's
        gains were set for the old arm's joints and inertias: never mixed with the new one's)."""
        h, name = self.host, cmd.data.name
        h.robots.get(name)  # raises RobotLoadError before anything changes
        old = h.settings.robot
        had_gains = sorted(c for c, g in h.settings.gains.items() if g)
        h.settings.robot = name
        h.settings.rotor_inertia = None  # the new arm's default (others have no rotor data)
        h.settings.gains.clear()
        if h.settings.controller_model == "course" and not name.startswith("iiwa14"):
            h.settings.controller_model = "plant"
        h.replace_runner(task=False)
        if had_gains and name != old:
            h.notify("info", f"Loaded {name}'s default gains for every controller (the gains set for "
                             f"{', '.join(had_gains)} were {old}'s).")

    def apply_settings_command(self, cmd: SettingsCommand) -> None:
        """Changes for the next Run/Reset (dt mode, segment time, …); a fixed dt also at once
        (a recorded event), dt auto re-checks the stable period; the controller's model at
        once on an idle run (a new hold), refused while a task runs (it is part of the task's
        scenario, which the session replays)."""
        h = self.host
        changes = cmd.data.changes()
        model = changes.get("controller_model")
        if model is not None and model != h.runner.scenario.controller_model and h.task_running:
            raise CommandRefused("the controller's model is part of the running task: press Reset, then change it")
        for key, value in changes.items():
            setattr(h.settings, key, value)
        if model is not None and model != h.runner.scenario.controller_model:
            h.replace_runner(task=False)
            h.notify("info", f"controller model: {model.replace('_', ' ')} (a new run, holding home)")
        if "dt" in changes and changes["dt"] is not None:
            h.record(DtEvent(step=h.runner.ticks, data=DtData(dt=changes["dt"])))
        elif "dt" in changes:
            self.auto_period.check(h.runner.controller.name)

    def apply_controller_command(self, cmd: ControllerCommand) -> None:
        h = self.host
        r, name = h.runner, cmd.data.name
        gains = dict(h.settings.gains.get(name, {}))
        h.make_controller(name, gains)  # validate before recording
        if h.settings.dt is None:  # new period first: the margin is never shown over 2 by mistake
            self.auto_period.check(name)
        h.settings.controller = name
        code = h.settings.user_code.get(name)
        new_code = code if code is not None and r.user_code.get(name) != code else None  # a version not seen yet
        h.record(ControllerEvent(step=r.ticks, data=ControllerData(name=name, gains=gains, code=new_code)))

    def apply_user_code_command(self, cmd: UserCodeCommand) -> None:
        self._user_code_reloaded(cmd.data.code, cmd.data.gain_names)

    # -- gains -----------------------------------------------------------------------------------
    def apply_gains_command(self, cmd: GainsCommand) -> None:
        """The running controller's gains: a recorded event, then the user's settings (what a
        Reset keeps), then (period on auto) the stable period for them."""
        h = self.host
        r = h.runner
        name = r.controller.name
        merged = {**h.settings.gains.get(name, {}), **cmd.data}
        h.record(GainsEvent(step=r.ticks, data=dict(cmd.data)))  # GainError: nothing changes
        h.settings.gains[name] = merged
        if h.settings.dt is None:
            self.auto_period.gains_changed(name, merged)

    def apply_remember_gains_command(self, cmd: RememberGainsCommand) -> None:
        """Gains for a controller that is not running (its widgets were edited while hidden):
        remembered; checked when it is selected."""
        d = cmd.data
        settings = self.host.settings
        settings.gains[d.controller] = {**settings.gains.get(d.controller, {}), **d.gains}

    def apply_defaults_command(self, cmd: DefaultsCommand) -> None:
        """"Restore defaults": the defaults for the plant as it is now."""
        h = self.host
        r = h.runner
        gains = h.make_controller(r.controller.name, {}).gains
        h.record(GainsEvent(step=r.ticks, data=msgspec.to_builtins(gains)))
        h.settings.gains[r.controller.name] = {}
        if h.settings.dt is None:
            self.auto_period.check(r.controller.name)

    # -- the run as it goes ------------------------------------------------------------------------
    def apply_switches_command(self, cmd: SwitchesCommand) -> None:
        h = self.host
        r = h.runner
        changes = cmd.data.changes()
        h.record(SwitchesEvent(step=r.ticks, data=cmd.data))  # RotorInertiaError: nothing changes
        for key, on in changes.items():
            setattr(h.settings, key, on)
        if "rotor_inertia" in changes:
            self._rotor_switched(r)

    def apply_goals_command(self, cmd: GoalsCommand) -> None:
        """`goals` is always every goal shown (the next Run task runs them all); what else
        happens is the request's `mode` (commands.GoalsRequest)."""
        h = self.host
        r, d = h.runner, cmd.data
        goals = [list(g) for g in d.goals]
        h.settings.goals = goals
        task = h.task_scenario
        if d.mode in ("task", "restore") and h.task_running and task is not None \
                and (d.mode == "restore" or not r.holding):
            h.record(GoalsEvent(step=r.ticks, data=GoalsData(goals=d.goals, due=task_due_times(task, len(goals)))))
        elif d.mode == "follow":
            h.record(GoalsEvent(step=r.ticks, data=GoalsData(goals=[d.goals[d.follow_target()]],
                                                             segment_time=d.segment_time)))

    def apply_force_command(self, cmd: ForceCommand) -> None:
        self.host.record(ForceEvent(step=self.host.runner.ticks, data=cmd.data))

    APPLY: ClassVar[dict[type[Command], Callable[[CommandHandlers, Any], None]]] = {
        PauseCommand: apply_pause_command, ResumeCommand: apply_resume_command, TogglePauseCommand: apply_toggle_pause_command,
        StepCommand: apply_step_command, SpeedCommand: apply_speed_command, RunTaskCommand: apply_run_task_command,
        ContinueCommand: apply_continue_command,
        ResetCommand: apply_reset_command, RobotCommand: apply_robot_command, SettingsCommand: apply_settings_command,
        ControllerCommand: apply_controller_command, UserCodeCommand: apply_user_code_command, GainsCommand: apply_gains_command,
        RememberGainsCommand: apply_remember_gains_command, SwitchesCommand: apply_switches_command, GoalsCommand: apply_goals_command,
        ForceCommand: apply_force_command, DefaultsCommand: apply_defaults_command}

    # -- helpers -----------------------------------------------------------------------------------
    def _rotor_switched(self, r: Runner) -> None:
        """Say at once what a rotor-inertia switch does to stability (the margin was just
        re-evaluated by the event): gains tuned for the motor-loaded arm are unstable links
        only (dt·D/M in the hundreds on the 0.001 kg·m² wrist)."""
        h = self.host
        if h.settings.dt is None:
            self.auto_period.check(r.controller.name)
        state = "on" if r.rotor_inertia else "off (links only)"
        if r.margin >= MARGIN_UNSTABLE:
            h.notify("warning", f"Motor rotor inertia {state}: with the current gains the stability margin is "
                                f"{r.margin:.3g} ≥ 2, so this run is unstable. Press 'Restore defaults' (Gains) "
                                f"for gains tuned for this arm.")
        else:
            h.notify("info", f"Motor rotor inertia {state}; stability margin {r.margin:.3g}.")

    def _user_code_reloaded(self, code: UserCode, gain_names: list[str]) -> None:
        """A controller file changed and its new version loaded (app/user_code.py): it takes
        over at this tick as a recorded "controller" event with the code; a run the old
        version had stopped resumes from the tick that failed."""
        h = self.host
        s, r, label = h.settings, h.runner, code.label
        s.user_code[label] = code
        kept = {k: v for k, v in s.gains.get(label, {}).items() if k in gain_names}  # GAINS may have changed
        s.gains[label] = kept
        if r.controller.name != label:
            h.notify("info", f"reloaded {label} (it runs when you select it)")
            return
        stopped = r.diverged is not None and r.stopped_by == "user_code"
        if r.diverged is not None and not stopped:
            h.notify("info", f"reloaded {label}; the run had stopped: press Reset to run it")
            return
        old_gravity, held_gravity = r.controller.sim_gravity_comp, r.sim.options.gravity_comp
        h.record(ControllerEvent(step=r.ticks, data=ControllerData(name=label, gains=kept, code=code)))
        if r.controller.sim_gravity_comp == old_gravity and r.sim.options.gravity_comp != held_gravity:
            # GRAVITY_COMP did not change: keep the user's switch (a switch event, so it replays).
            h.record(SwitchesEvent(step=r.ticks, data=SwitchesData(gravity_comp=held_gravity)))
        if stopped and r.resume_after_user_code():
            h.paused = False
            h.notify("info", f"reloaded {label}: the run goes on from t = {r.sim.t:.3f} s with the new version")
        else:
            h.notify("info", f"reloaded {label}: the new version runs from t = {r.sim.t:.3f} s")


def task_due_times(task: Scenario, n_goals: int) -> list[float]:
    """When each of `n_goals` goals is due in the task run `task` [s]: the running sums of
    its segment times (one per goal, the last one repeated for goals the task did not have)."""
    seg = task.segment_times()
    seg = (seg + [seg[-1]] * n_goals)[:n_goals]
    return list(accumulate(seg))


__all__ = ["CommandHandlers", "CommandRefused", "task_due_times"]
