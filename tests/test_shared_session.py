"""What the other tabs are told when one viewer changes the shared run (app/shared_session.py)."""

from __future__ import annotations

import pytest
from kuka_lab_app.commands import decode_command
from kuka_lab_app.shared_session import describe


@pytest.mark.parametrize("kind, data, told", [
    ("controller", {"name": "rrc"}, "switched the controller to rrc"),
    ("gains", {"P": 120.0}, "changed pd's P"),
    ("defaults", {}, "restored pd's default gains"),
    ("run_task", {}, "started the task"),
    ("toggle_pause", {}, "paused/resumed"),
    ("reset", {}, "reset the run"),
    ("robot", {"name": "panda"}, "switched the robot to panda"),
    ("switches", {"rotor_inertia": False}, "turned the motor rotor inertia off"),
    ("switches", {"gravity_comp": True, "saturate": False},
     "turned simulator gravity compensation on; turned torque saturation off"),
    ("settings", {"dt": 5e-4}, "set the control period to 0.5 ms"),
    ("settings", {"dt": None}, "set the control period to auto (stable)"),
    ("settings", {"controller_model": "links_only"}, "set the controller's model to links only (no rotor inertia)"),
    ("settings", {"segment_time": 3.0}, None),  # the next Run's choice: nothing changed for the others yet
    ("step", {"n": 10}, None),
    ("speed", {"speed": 0.5}, None),
])
def test_each_command_is_told_to_the_other_viewers_in_words(kind, data, told):
    assert describe(decode_command(kind, data, viewer=7), controller="pd") == told
