"""The dashboard's user controllers without a browser: hot reload as a recorded event, the
pause on a user-code failure and the resume by a fixed file, the 1 s watchdog, the files
named on the command line. The sim loop is driven by hand (its commands applied in order,
ticks stepped explicitly), so every number here is deterministic."""

from __future__ import annotations

import textwrap
import threading
from pathlib import Path

import msgspec
import numpy as np
import pytest
from kuka_lab_app.commands import decode_command
from kuka_lab_app.loop import Settings, SimLoop
from kuka_lab_app.user_code import CallTimeout, UserFiles, Watchdog

from kuka_core import Runner, Scenario, make_event, native
from kuka_core.cli import main
from kuka_core.session import session_bytes
from kuka_core.user_controller import UserCode, UserCodeError, set_call_guard

ENGINES = ["python", "native"] if native.available() else ["python"]
PD_V1 = """\
GAINS = {"P": 100.0, "D": 2.0}

def controller(t, q, dq, ref, gains):
    return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)
"""
# A different law (P halved, in the code): the reload must show in the torques.
PD_V2 = PD_V1.replace('gains["P"] *', '0.5 * gains["P"] *')
FAILS_AT_0_1 = """\
GAINS = {"P": 100.0, "D": 2.0}

def controller(t, q, dq, ref, gains):
    if t >= 0.1:
        raise RuntimeError("oops")
    return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)
"""
LOOPS_AT_0_01 = """\
GAINS = {"P": 100.0, "D": 2.0}

def controller(t, q, dq, ref, gains):
    while t >= 0.01:
        pass
    return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)
"""


def write(path: Path, source: str) -> Path:
    path.write_text(textwrap.dedent(source))
    return path


class HandLoop:
    """A SimLoop whose thread is never started: commands are applied and ticks advanced by
    the test, in the order it gives (what the sim thread does, without wall-clock pacing)."""

    def __init__(self, files: UserFiles) -> None:
        self.events: list[tuple[str, str]] = []
        settings = Settings(robot="iiwa14-course", controller=next(iter(files.files)), user_code=files.codes, dt=1e-3)
        self.loop = SimLoop(settings, on_event=lambda level, message: self.events.append((level, message)))
        self.files = files
        files.on_reload.append(lambda code, names: self.apply("user_code", {"code": code, "gain_names": names}))
        files.on_error.append(lambda label, message: self.events.append(("error", message)))

    def apply(self, kind: str, data: dict | None = None) -> None:
        self.loop._apply(decode_command(kind, data))

    def ticks(self, n: int) -> bool:
        return self.loop._advance(n)

    @property
    def runner(self) -> Runner:
        return self.loop.runner

    def live_log(self) -> dict[str, np.ndarray]:
        return self.runner.log.as_dict()


def replay(loop: SimLoop) -> Runner:
    """A headless re-run of the live session (what Export falls back to without an on-disk log,
    app/export_job.py; the streamed log it copies otherwise must equal it)."""
    result = Runner(loop.session_scenario()).run()
    return result.runner


def assert_same_log(live: dict[str, np.ndarray], runner: Runner) -> None:
    again = runner.log.as_dict()
    assert len(again["t"]) == len(live["t"])
    for k in ("t", "q", "dq", "tau", "q_des"):
        np.testing.assert_array_equal(again[k], live[k], err_msg=k)


@pytest.fixture
def pd_file(tmp_path) -> Path:
    return write(tmp_path / "my_pd.py", PD_V1)


# -- hot reload ----------------------------------------------------------------------------------

def test_reload_takes_over_at_the_next_tick_and_the_session_replays_it_bit_for_bit(pd_file):
    hand = HandLoop(UserFiles([str(pd_file)]))
    hand.apply("run_task")
    assert hand.ticks(200)
    write(pd_file, PD_V2)
    new = hand.files.reload("my_pd.py")
    assert new is not None and new.source == PD_V2
    # The switch is a recorded "controller" event at tick 200 that carries the new source.
    event = hand.loop.recorded[-1]
    assert (event.step, event.kind, event.data.name) == (200, "controller", "my_pd.py")
    assert event.data.code.sha256 == new.sha256
    assert hand.runner.controller.code == new
    assert hand.ticks(300)
    live = hand.live_log()

    again = replay(hand.loop)
    assert_same_log(live, again)
    # Without the event the run differs from tick 200 on (so the event is what made it).
    plain = Runner(msgspec.structs.replace(hand.loop.session_scenario(), events=[])).run().log.as_dict()
    np.testing.assert_array_equal(plain["tau"][:200], live["tau"][:200])
    assert not np.allclose(plain["tau"][200:], live["tau"][200:])


def test_reloading_a_file_with_a_syntax_error_keeps_the_old_code_running_and_says_where(pd_file):
    hand = HandLoop(UserFiles([str(pd_file)]))
    hand.apply("run_task")
    hand.ticks(50)
    old = hand.runner.controller.code
    write(pd_file, PD_V1 + "\ndef broken(:\n")
    assert hand.files.reload("my_pd.py") is None
    level, message = hand.events[-1]
    assert level == "error"
    assert message.startswith("my_pd.py:6 syntax error") and "previous version of my_pd.py keeps running" in message
    assert hand.runner.controller.code == old and hand.files.files["my_pd.py"].code == old
    assert hand.ticks(50) and hand.runner.ticks == 100  # still running the old code


def test_an_unchanged_save_records_nothing(pd_file):
    hand = HandLoop(UserFiles([str(pd_file)]))
    hand.apply("run_task")
    hand.ticks(10)
    pd_file.write_text(pd_file.read_text())  # touched, same source
    assert hand.files.reload("my_pd.py") is None
    assert hand.loop.recorded == []


def test_a_reload_with_new_gains_keeps_the_overrides_that_still_exist(pd_file):
    hand = HandLoop(UserFiles([str(pd_file)]))
    hand.apply("run_task")
    hand.apply("gains", {"P": 80.0})
    hand.apply("gains", {"D": 3.0})
    hand.ticks(10)
    write(pd_file, PD_V1.replace('"D": 2.0', '"K": 2.0').replace('gains["D"]', 'gains["K"]'))
    hand.files.reload("my_pd.py")
    assert hand.loop.settings.gains["my_pd.py"] == {"P": 80.0}
    assert msgspec.structs.asdict(hand.runner.controller.gains) == {"P": 80.0, "K": 2.0}


# -- errors pause, a fixed file resumes ---------------------------------------------------------------

def test_an_exception_pauses_the_run_at_that_tick_and_a_fixed_file_resumes_it(tmp_path):
    path = write(tmp_path / "bad.py", FAILS_AT_0_1)
    hand = HandLoop(UserFiles([str(path)]))
    hand.apply("run_task")
    assert not hand.ticks(500)
    r = hand.runner
    assert hand.loop.paused and r.stopped_by == "user_code"
    assert r.ticks == 100 and len(r.log) == 100  # every tick before t = 0.1 s kept, none after
    level, message = hand.events[-1]
    assert level == "error" and "bad.py:5 RuntimeError in controller(t = 0.1000 s): oops" in message
    assert "Save a fixed file" in message
    hand.apply("toggle_pause")  # resume is refused while the run is stopped
    assert hand.loop.paused

    write(path, FAILS_AT_0_1.replace("t >= 0.1", "t >= 100.0"))
    hand.files.reload("bad.py")
    assert not hand.loop.paused and r.diverged is None
    assert hand.ticks(50) and r.ticks == 150
    live = hand.live_log()
    # The replay applies the fixed version before tick 100, so it never calls the old code there.
    assert_same_log(live, replay(hand.loop))


def test_reset_after_a_user_code_error_starts_a_new_run_that_is_not_paused(tmp_path):
    path = write(tmp_path / "bad.py", FAILS_AT_0_1)
    hand = HandLoop(UserFiles([str(path)]))
    hand.apply("run_task")
    hand.ticks(200)
    assert hand.loop.paused
    hand.apply("reset")
    assert not hand.loop.paused and hand.runner.diverged is None and hand.runner.ticks == 0


@pytest.mark.parametrize("source, expected", [
    ("def controller(t, q, dq):\n    return [0.0, 1.0, 2.0]\n", "shape (3,), expected 7 torques"),
    ("def controller(t, q, dq):\n    return q[:, 0] * float('nan')\n", "non-finite torque"),
])
def test_a_wrong_shape_or_a_nan_pauses_with_the_file_and_line(tmp_path, source, expected):
    path = write(tmp_path / "odd.py", source)
    hand = HandLoop(UserFiles([str(path)]))
    hand.apply("run_task")
    assert not hand.ticks(10)
    assert hand.loop.paused and hand.runner.stopped_by == "user_code"
    level, message = hand.events[-1]
    assert level == "error" and "odd.py:2 " in message and expected in message  # the return's line


# -- the watchdog ---------------------------------------------------------------------------------------

def test_the_watchdog_interrupts_an_endless_loop_and_leaves_nothing_pending():
    dog = Watchdog(limit_s=0.2)

    def spin() -> None:
        while True:
            pass

    with pytest.raises(CallTimeout, match="did not return within"):
        dog.guard(spin)()
    # Fast calls afterwards: no late CallTimeout surfaces in the caller's own code.
    fast = dog.guard(lambda x: x + 1)
    assert sum(fast(i) for i in range(20000)) == sum(range(1, 20001))


def test_the_watchdog_raises_again_when_user_code_swallows_the_timeout():
    dog = Watchdog(limit_s=0.2)

    def swallows_once() -> None:
        try:
            while True:
                pass
        except CallTimeout:
            pass  # a user's "except Exception" around the loop
        while True:
            pass

    with pytest.raises(CallTimeout):
        dog.guard(swallows_once)()
    assert dog.fired >= 2


def test_an_endless_loop_in_the_dashboard_controller_is_interrupted_reported_with_its_line_and_pauses(tmp_path):
    path = write(tmp_path / "spin.py", LOOPS_AT_0_01)
    set_call_guard(Watchdog(limit_s=0.3).guard)
    try:
        hand = HandLoop(UserFiles([str(path)]))
        hand.apply("run_task")
        assert not hand.ticks(100)
    finally:
        set_call_guard(None)
    assert hand.runner.ticks == 10 and hand.loop.paused
    level, message = hand.events[-1]
    assert level == "error" and "spin.py:4 CallTimeout in controller(t = 0.0100 s): did not return within" in message


@pytest.mark.parametrize("engine", ENGINES)
def test_an_endless_loop_is_interrupted_on_both_engines(tmp_path, engine):
    code = UserCode.from_file(str(write(tmp_path / "spin.py", LOOPS_AT_0_01)))
    set_call_guard(Watchdog(limit_s=0.3).guard)
    try:
        result = Runner(Scenario(robot="iiwa14-course", controller=code.label, user_code=[code], dt=1e-3,
                                 duration=0.1, engine=engine)).run()
    finally:
        set_call_guard(None)
    assert result.runner.engine == engine and result.runner.stopped_by == "user_code"
    assert len(result.log) == 10
    assert result.runner.diverged.reason.startswith("spin.py:4 CallTimeout in controller(t = 0.0100 s)")


# -- the files on the command line ------------------------------------------------------------------------

def test_a_broken_controller_file_is_refused_at_start_in_one_sentence(tmp_path, capsys):
    path = write(tmp_path / "typo.py", "def controller(t, q, dq)\n    return q\n")
    assert main(["serve", "--port", "0", "--controller-file", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["kuka-lab: error: typo.py:1 syntax error: expected ':'"]
    assert main(["serve", "--port", "0", "--controller-file", str(tmp_path / "nope.py")]) == 2
    assert "controller file not found" in capsys.readouterr().err


def test_two_files_with_the_same_label_are_refused(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    specs = [str(write(tmp_path / d / "pd.py", PD_V1)) for d in ("a", "b")]
    with pytest.raises(UserCodeError, match="both be called 'pd.py'"):
        UserFiles(specs)


def test_the_watcher_reloads_a_saved_file(pd_file):
    files = UserFiles([str(pd_file)])
    seen = threading.Event()
    files.on_reload.append(lambda code, names: seen.set())
    files.start()
    try:
        write(pd_file, PD_V2)
        assert seen.wait(10.0), "the watcher did not report the saved file"
        assert files.files["my_pd.py"].code.source == PD_V2
    finally:
        files.stop()


# -- sessions -------------------------------------------------------------------------------------------

def test_the_export_of_a_reloaded_run_replays_bit_for_bit_from_the_cli_only_with_allow_code(pd_file, tmp_path,
                                                                                              capsys):
    hand = HandLoop(UserFiles([str(pd_file)]))
    hand.apply("run_task")
    hand.ticks(150)
    write(pd_file, PD_V2)
    hand.files.reload("my_pd.py")
    hand.ticks(150)
    live = hand.live_log()
    session = tmp_path / "session.json"
    session.write_bytes(session_bytes(replay(hand.loop)))
    pd_file.unlink()  # the re-run needs no file: both versions travel in the session

    assert main(["run", "--session", str(session), "--out", str(tmp_path / "refused")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--allow-code" in err[0] and "my_pd.py" in err[0]

    assert main(["run", "--session", str(session), "--allow-code", "--out", str(tmp_path / "out")]) == 0
    again = np.load(tmp_path / "out" / "log.npz")
    for k in ("q", "dq", "tau"):
        np.testing.assert_array_equal(again[k], live[k], err_msg=k)


def test_a_session_whose_only_user_code_is_in_an_event_is_refused_without_allow_code(pd_file, tmp_path, capsys):
    code = UserCode.from_file(str(pd_file))
    scenario = Scenario(robot="iiwa14-course", dt=1e-3, duration=0.2,
                        events=[make_event(50, "controller", {"name": code.label, "code": msgspec.to_builtins(code)})])
    session = tmp_path / "s.json"
    session.write_bytes(session_bytes(Runner(scenario)))
    assert main(["run", "--session", str(session)]) == 2
    assert "embeds the source of my_pd.py" in capsys.readouterr().err
    assert main(["run", "--session", str(session), "--allow-code", "--json"]) == 0


def test_the_status_line_says_paused_not_diverged_when_a_user_file_failed():
    """A failing file pauses the run with nothing lost: the status line must not say DIVERGED
    (a guard's stop, which needs a Reset) but what the notification says: save a fixed file."""
    from kuka_lab_app.loop import Status
    from kuka_lab_app.panel import ControlPanel

    common = {"robot": "iiwa14", "controller": "live_pd.py", "t": 2.001, "dt": 5e-4, "rtf": 0.0, "speed": 1.0, "margin": 0.38,
                  "saturated": False, "at_limit": False, "paused": True, "task_running": True, "diverged_at": 2.001, "warnings": [],
                  "generation": 1, "task_end": 10.0, "ticks": 4002}
    reason = "live_pd.py:6 controller returned a non-finite torque (nan on joint 1) at t = 2.0005 s"
    user = " ".join(ControlPanel._status_rows(Status(diverged=reason, stopped_by="user_code", **common), 1))
    guard = " ".join(ControlPanel._status_rows(Status(diverged="velocity guard", stopped_by="diverged", **common), 1))
    assert "paused: your controller failed" in user and "Save a fixed file to go on" in user and "DIVERGED" not in user
    assert "DIVERGED" in guard and "Reset to start again" in guard
