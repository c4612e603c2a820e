"""The dashboard's typed commands: decoded at post time, one sentence for a bad one, one apply
method per kind, and the id of the viewer that sent each one carried to `on_applied`."""

from __future__ import annotations

import math
import typing

import msgspec
import pytest
from kuka_lab_app import commands
from kuka_lab_app.commands import COMMAND_TYPES, AnyCommand, CommandError, ControllerCommand, decode_command
from kuka_lab_app.loop import SimLoop, task_due_times
from kuka_lab_app.loop_commands import CommandHandlers
from kuka_lab_app.panel import CONTROLLER_MODELS, DT_CHOICES, SPEEDS
from test_loop import assert_running, start_task, wait_until

from kuka_core import Scenario
from kuka_core.events import GoalsEvent

# (kind, data, what the one sentence must name: the field and the value)
BAD_COMMANDS = [
    ("stepp", {"n": 1}, ["unknown command 'stepp'", "step"]),
    ("step", {"n": 0}, ["n must be", "1 to 10000", "got 0"]),
    ("step", {"n": "ten"}, ["n:", "whole number", "'ten'"]),
    ("speed", {"speed": 3.0}, ["speed must be one of", "got 3"]),
    ("speed", {}, ["missing field 'speed'"]),
    ("pause", {"now": True}, ["unknown field 'now'", "takes no data"]),
    ("settings", {"dt": -1e-3}, ["dt must be a positive number", "-0.001"]),
    ("settings", {"segment_time": float("nan")}, ["segment time", "nan"]),
    ("settings", {"controller_model": "ideal"}, ["controller_model must be one of", "'ideal'"]),
    ("settings", {"goals": []}, ["unknown field 'goals'", "a settings command takes controller, dt"]),
    ("goals", {"goals": [[0.5, float("nan"), 0.8]], "mode": "follow"}, ["goal 1", "finite", "nan"]),
    ("goals", {"goals": [[0.5, 0.1, 0.8]], "mode": "fly"}, ["mode must be one of", "'fly'"]),
    ("goals", {"goals": [[0.5, 0.1, 0.8]], "mode": "follow", "target": 2}, ["target", "0 to 0", "got 2"]),
    ("goals", {"goals": [[5000.0, 0.1, 0.8]]}, ["goal 1", "metres"]),
    ("goals", {"goals": []}, ["goals"]),
    ("force", {"force": [1.0, 2.0]}, ["force:", "length 3"]),
    ("force", {"force": [1.0, 2.0, math.inf]}, ["force must be three finite numbers", "inf"]),
    ("switches", {"gravity": True}, ["unknown field 'gravity'", "gravity_comp, joint_damping"]),
    ("switches", {"saturate": 1}, ["saturate:", "true or false", "1"]),
    ("robot", {"name": " "}, ["name must name a robot"]),
    ("controller", {}, ["missing field 'name'"]),
]


def state(loop: SimLoop) -> tuple:
    """What a command could change: the status line without what moves tick by tick, the
    settings, the recorded events, the speed."""
    moving = {"t", "ticks", "rtf", "margin", "saturated", "at_limit"}
    status = {k: v for k, v in msgspec.structs.asdict(loop.status()).items() if k not in moving}
    return status, repr(loop.settings), len(loop.recorded), loop.speed


@pytest.mark.parametrize(("kind", "data", "names"), BAD_COMMANDS, ids=[f"{k}-{i}" for i, (k, _, _) in
                                                                       enumerate(BAD_COMMANDS)])
def test_a_bad_command_is_refused_at_post_with_one_sentence_and_changes_nothing(loop, events, kind, data, names):
    start_task(loop)
    before = state(loop)
    loop.post(kind, data, key="k", viewer=3)
    # Refused in this thread: the notification is there before post returns, nothing queued.
    assert len(events) == 1 and len(loop.mailbox) == 0
    level, message = events[0]
    assert level == "error"
    assert "\n" not in message and "Traceback" not in message
    assert message.startswith((f"{kind} command: ", "unknown command"))
    for fragment in names:
        assert fragment in message, f"{fragment!r} not in {message!r}"
    after = state(loop)
    assert after == before
    assert_running(loop)
    assert events == [(level, message)]  # and nothing more from the sim thread


def test_what_only_the_sim_thread_can_check_is_one_notification_and_the_thread_goes_on(loop, events):
    """A controller or robot name is known to be bad only when applied (user files, URDFs)."""
    start_task(loop)
    loop.post("controller", {"name": "no_such_controller"}, viewer=1)
    loop.post("robot", {"name": "no_such_robot"}, viewer=1)
    wait_until(lambda: len(events) == 2, what="two notifications")
    assert [level for level, _ in events] == ["error", "error"]
    assert "no_such_controller" in events[0][1] and "no_such_robot" in events[1][1]
    assert loop.status().controller == "pd" and loop.settings.robot == "iiwa14" and loop.task_running
    assert_running(loop)


def test_every_command_kind_is_decodable_and_applied_by_exactly_one_method():
    union = set(typing.get_args(AnyCommand))
    assert union == set(COMMAND_TYPES.values()) == set(CommandHandlers.APPLY)
    assert all(cls.kind == kind for kind, cls in COMMAND_TYPES.items())
    methods = [f.__name__ for f in CommandHandlers.APPLY.values()]
    # (the loop applies commands, the Runner applies events, a law sets gains: one name each)
    assert sorted(methods) == sorted(f"apply_{kind}_command" for kind in COMMAND_TYPES)


def test_every_choice_the_panel_offers_decodes():
    for speed in SPEEDS.values():
        assert decode_command("speed", {"speed": speed}).data.speed == speed
    for dt in DT_CHOICES.values():
        assert decode_command("settings", {"dt": dt}).data.changes() == {"dt": dt}
    for model in CONTROLLER_MODELS.values():
        assert decode_command("settings", {"controller_model": model}).data.controller_model == model


def test_settings_tell_an_unset_field_from_dt_auto():
    assert decode_command("settings", {"segment_time": 3.0}).data.changes() == {"segment_time": 3.0}
    assert decode_command("settings", {"dt": None}).data.changes() == {"dt": None}  # None: auto, a change


def test_the_command_types_reuse_the_event_data_types():
    from kuka_core.events import DtData, ForceData, GoalsData, SwitchesData
    hints = {kind: typing.get_type_hints(cls)["data"] for kind, cls in COMMAND_TYPES.items()}
    assert hints["switches"] is SwitchesData and hints["force"] is ForceData
    assert issubclass(hints["goals"], GoalsData)
    with pytest.raises(ValueError) as own:
        DtData(dt=0.0)
    with pytest.raises(CommandError) as refused:  # settings' dt is checked by DtData's own check
        decode_command("settings", {"dt": 0.0})
    assert str(own.value) in str(refused.value)


def test_the_viewer_id_travels_with_each_command_to_on_applied_and_a_refused_one_never_arrives():
    applied: list[AnyCommand] = []
    notes: list[tuple[str, str]] = []
    lp = SimLoop(on_event=lambda level, m: notes.append((level, m)), on_applied=applied.append)  # never started
    lp.post("controller", {"name": "rrc"}, key="controller", viewer=7)
    lp.post("controller", {"name": "nope"}, viewer=8)  # decodes; the sim thread refuses it
    lp.post("speed", {"speed": 9.0}, viewer=9)  # refused at post
    lp.post("pause")  # from code: no viewer
    lp._cycle()
    assert [(type(c), c.viewer) for c in applied] == [(ControllerCommand, 7), (commands.PauseCommand, None)]
    assert lp.runner.controller.name == "rrc"
    assert [level for level, _ in notes] == ["error", "error"]
    assert notes[0][1].startswith("speed command") and "nope" in notes[1][1]


def test_a_failing_on_applied_callback_never_stops_the_sim_thread(loop):
    def broken(cmd: AnyCommand) -> None:
        raise RuntimeError("UI bug")

    loop.on_applied = broken
    loop.post("gains", {"P": 120.0}, viewer=1)
    wait_until(lambda: loop.errors, what="the callback's error")
    loop.errors.clear()  # (the fixture asserts none are left)
    assert loop.settings.gains["pd"]["P"] == 120.0
    assert_running(loop)


def test_moved_goals_keep_the_due_times_of_per_goal_segment_times():
    """The task's `due` times are the running sums of its segment times (a per-goal list in a
    session's scenario; the last one repeated for a goal the task did not have)."""
    two = Scenario(goals=[[0.6, 0.0, 0.8], [0.3, 0.5, 0.9]], segment_time=[2.0, 3.5])
    assert task_due_times(two, 2) == [2.0, 5.5]
    assert task_due_times(two, 3) == [2.0, 5.5, 9.0]
    assert task_due_times(Scenario(segment_time=4.0), 2) == [4.0, 8.0]


def test_a_task_goal_drag_records_the_goals_at_their_due_times(loop):
    start_task(loop)
    goals = [[0.6, 0.1, 0.8], [0.3, 0.5, 0.9]]
    loop.post("goals", {"goals": goals, "mode": "task"}, key="goals", viewer=2)
    wait_until(lambda: any(isinstance(e, GoalsEvent) for e in loop.recorded), what="the goals event")
    event = next(e for e in loop.recorded if isinstance(e, GoalsEvent))
    seg = loop.settings.segment_time
    assert event.data.goals == [tuple(g) for g in goals] and event.data.due == [seg, 2 * seg]
    assert loop.settings.goals == goals


def test_continue_starts_a_task_run_of_the_given_scenario_and_refuses_another_arm(loop, events):
    """The Replay tab's "continue": a recorded task run from (q0, q̇0, law state) with its settings."""
    q0 = [0.1, 0.5, -0.2, -1.2, 0.1, 0.6, 0.0]
    dq0 = [0.0, 0.3, 0.0, -0.2, 0.0, 0.1, 0.0]
    s = Scenario(controller="pid", gains={"P": 120.0}, q0=q0, dq0=dq0, state0=[0.01] * 7, dt=1e-3,
                 goals=[[0.5, 0.2, 0.7]], segment_time=[0.8], hold_time=3600.0)
    generation = loop.generation
    loop.post("continue", msgspec.to_builtins(s), viewer=2)
    wait_until(lambda: loop.generation > generation and loop.status().ticks > 0, what="the continued run")
    assert loop.task_running and not loop.paused and loop.status().controller == "pid"
    assert loop.task_scenario is not None and loop.task_scenario.dq0 == dq0 and loop.task_scenario.state0 == [0.01] * 7
    assert loop.settings.controller == "pid" and dict(loop.settings.gains["pid"]) == {"P": 120.0}
    with loop._lock:  # (the first row of the ring: the run's start)
        assert loop.runner.log.column("q")[0].tolist() == q0 and loop.runner.log.column("dq")[0].tolist() == dq0
    generation = loop.generation
    loop.post("continue", msgspec.to_builtins(msgspec.structs.replace(s, robot="iiwa7")), viewer=2)
    wait_until(lambda: len(events) == 1, what="the refusal")
    assert events[0][0] == "error" and "recorded on iiwa7 and the live arm is iiwa14" in events[0][1]
    assert loop.generation == generation
    assert_running(loop)
