"""What the other viewers are told when one viewer changes the shared simulation.

Every tab of a dashboard drives the same run, so a change made in one tab shows in the
others as a notification ("Another viewer switched the controller to rrc."). The message is
made from the command *after* the sim thread applied it (`SimLoop.on_applied`), so a command
that was refused never produces one, and the sender — the command's `viewer` — is skipped.
"""

from __future__ import annotations

from .commands import (
    AnyCommand,
    ContinueCommand,
    ControllerCommand,
    DefaultsCommand,
    GainsCommand,
    ResetCommand,
    RobotCommand,
    RunTaskCommand,
    SettingsCommand,
    SwitchesCommand,
    TogglePauseCommand,
)

SWITCH_NAMES = {"gravity_comp": "simulator gravity compensation", "joint_damping": "joint friction",
                "saturate": "torque saturation", "rotor_inertia": "the motor rotor inertia"}
MODEL_NAMES = {"plant": "same as the plant", "links_only": "links only (no rotor inertia)",
               "course": "course inertias (iiwa14-course)"}


def _on_off(on: bool) -> str:
    return "on" if on else "off"


def describe(cmd: AnyCommand, controller: str) -> str | None:
    """What `cmd` did, as "Another viewer <what>." completes it (None: nothing to tell).
    `controller`: the controller running after it (the one a gains command changed)."""
    if isinstance(cmd, GainsCommand):
        return f"changed {controller}'s {', '.join(cmd.data)}" if cmd.data else None
    if isinstance(cmd, DefaultsCommand):
        return f"restored {controller}'s default gains"
    if isinstance(cmd, ControllerCommand):
        return f"switched the controller to {cmd.data.name}"
    if isinstance(cmd, RunTaskCommand):
        return "started the task"
    if isinstance(cmd, ContinueCommand):
        return "started a live run continued from a replayed run"
    if isinstance(cmd, TogglePauseCommand):
        return "paused/resumed"
    if isinstance(cmd, ResetCommand):
        return "reset the run"
    if isinstance(cmd, RobotCommand):
        return f"switched the robot to {cmd.data.name}"
    if isinstance(cmd, SwitchesCommand):
        changes = cmd.data.changes()
        return "; ".join(f"turned {SWITCH_NAMES[k]} {_on_off(v)}" for k, v in changes.items()) or None
    if isinstance(cmd, SettingsCommand):
        d, said = cmd.data, []
        if isinstance(d.dt, float) or d.dt is None:
            said.append("set the control period to " + ("auto (stable)" if d.dt is None else f"{d.dt * 1e3:g} ms"))
        if isinstance(d.controller_model, str):
            said.append(f"set the controller's model to {MODEL_NAMES.get(d.controller_model, d.controller_model)}")
        return "; ".join(said) or None
    return None


__all__ = ["MODEL_NAMES", "SWITCH_NAMES", "describe"]
