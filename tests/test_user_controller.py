"""Your own controller: a Python file with the course's signature, on both engines, with
one sentence (file:line) for every way it can fail, and sessions that embed its source."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import msgspec
import numpy as np
import pytest

from kuka_core import Runner, Scenario, native
from kuka_core.cli import main
from kuka_core.controllers import CONTROLLERS, register_controller
from kuka_core.controllers.pd import PD
from kuka_core.session import session_bytes
from kuka_core.user_controller import UserCode, UserCodeError

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "controllers"
ENGINES = ["python", "native"] if native.available() else ["python"]
COURSE = {"robot": "iiwa14-course", "hold_time": 1.0}


def user_scenario(path: Path | str, **kw) -> Scenario:
    code = UserCode.from_file(str(path))
    return Scenario(controller=code.label, user_code=[code], **kw)


def write(tmp_path: Path, name: str, body: str) -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


# -- the examples reproduce the built-ins -----------------------------------------------------

@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("example, builtin, gains, dt", [
    ("pd.py", "pd", {"P": 100.0, "D": 2.0}, 1e-3),
    ("rrc.py", "rrc", {"P": 10.0, "D": 4.0, "k_null": 1.0}, 5e-4),
    ("impedance.py", "impedance", {"K": 1000.0, "d": 2.0 * 1000.0 ** 0.5, "D": 0.1}, 1e-3),
])
def test_example_file_reproduces_the_built_in_controller(example, builtin, gains, dt, engine):
    mine = Runner(user_scenario(EXAMPLES / example, dt=dt, engine=engine, **COURSE)).run()
    ref = Runner(Scenario(controller=builtin, gains=gains, dt=dt, engine=engine, **COURSE)).run()
    assert mine.runner.engine == engine
    assert not mine.diverged and not ref.diverged
    for k in ("q", "dq", "tau"):
        np.testing.assert_allclose(mine.log.column(k), ref.log.column(k), rtol=0, atol=1e-9, err_msg=k)


def test_cli_run_of_the_pd_file_gives_the_built_in_pd_log(tmp_path, capsys):
    common = ["--robot", "iiwa14-course", "--dt", "0.001", "--gains", '{"P": 100, "D": 2}', "--hold-time", "0.5"]
    assert main(["run", "--controller", str(EXAMPLES / "pd.py"), *common, "--out", str(tmp_path / "mine")]) == 0
    assert main(["run", "--controller", "pd", *common, "--out", str(tmp_path / "ref")]) == 0
    mine = np.load(tmp_path / "mine" / "log.npz")
    ref = np.load(tmp_path / "ref" / "log.npz")
    for k in ("q", "dq", "tau"):
        np.testing.assert_allclose(mine[k], ref[k], rtol=0, atol=1e-9, err_msg=k)


@pytest.mark.parametrize("engine", ENGINES)
def test_course_notebook_code_is_called_exactly_once_per_tick(engine):
    code = UserCode.from_file(f"{EXAMPLES / 'course_notebook.py'}:robot_controller")
    runner = Runner(Scenario(controller=code.label, user_code=[code], robot="iiwa14-course", dt=1e-3,
                             duration=10.0, engine=engine))
    result = runner.run()
    module = runner.controller.file.real
    assert not result.diverged
    assert len(result.log) == 10_000
    assert module["ind"] == 10_000  # not one probe call counted, not one tick missed
    np.testing.assert_array_equal(module["save_t"], result.log.column("t"))
    np.testing.assert_array_equal(module["save_joint_positions"].T, result.log.column("q"))


def test_margin_of_a_user_pd_is_the_built_in_pd_margin():
    mine = Runner(user_scenario(EXAMPLES / "pd.py", dt=1e-3, duration=0.5, probe_margin=True,
                                **COURSE | {"hold_time": 0}))
    ref = Runner(Scenario(controller="pd", gains={"P": 100.0, "D": 2.0}, dt=1e-3, duration=0.5, robot="iiwa14-course"))
    assert mine.margin == pytest.approx(ref.margin, rel=1e-6)


@pytest.mark.parametrize("engine", ENGINES)
def test_ref_gives_both_plans_the_model_and_dt_and_cannot_be_written(tmp_path, engine):
    """A joint-space file reads the task plan, the model and dt from `ref` (what a student's
    resolved-rate or impedance law needs); each tick's values are recorded by the file."""
    path = write(tmp_path, "probe.py", """
        import numpy as np
        SPACE = "joint"
        GAINS = {"P": 100.0, "D": 2.0}
        seen = []
        def controller(t, q, dq, ref, gains):
            try:
                ref.x = None
                wrote = True
            except AttributeError:
                wrote = False
            seen.append((t, ref.t, ref.dt, ref.q.copy(), ref.x.copy(), ref.dx.copy(), ref.model.fk(q), wrote,
                         ref.x.flags.writeable))
            return gains["P"] * (ref.q - q) + gains["D"] * (ref.dq - dq)
    """)
    runner = Runner(user_scenario(path, robot="iiwa14-course", dt=1e-3, duration=0.3, engine=engine))
    runner.run()
    seen = runner.controller.file.real["seen"]
    assert len(seen) == 300
    task, joint, robot = runner.controller.task_schedule, runner.controller.joint_schedule, runner.robot
    for t, ref_t, dt, q_ref, x_ref, dx_ref, fk, wrote, writeable in seen[::37]:
        assert ref_t == t and dt == 1e-3 and not wrote and not writeable
        np.testing.assert_allclose(q_ref, joint.sample(t)[0], atol=1e-12)
        x, dx, _ = task.sample(t)
        np.testing.assert_allclose(x_ref, x, atol=1e-12)
        np.testing.assert_allclose(dx_ref, dx, atol=1e-12)
        assert fk.shape == (3,)
    # mid-motion the two plans differ (why a file says which one it tracks)
    assert np.linalg.norm(seen[-1][4] - robot.ee_position(seen[-1][3])) > 1e-4


# -- failures: one sentence with file:line, the log kept up to the failing tick ---------------

@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("body, message, t_fail", [
    ("def controller(t, q, dq):\n    return np.zeros(3)\n", "bad.py:3 controller returned shape (3,), expected 7 torques", 0.0),
    ("def controller(t, q, dq):\n    if t > 0.1:\n        raise RuntimeError('boom')\n    return [0.0] * 7\n",
     "bad.py:4 RuntimeError in controller(t = 0.1010 s): boom", 0.101),
    ("def controller(t, q, dq):\n    return np.full(7, np.nan)\n", "bad.py:3 controller returned a non-finite torque", 0.0),
    ("def controller(t, q, dq):\n    q[0] = 1.0\n    return np.zeros(7)\n", "bad.py:3 ValueError in controller", 0.0),
    ("def controller(t, q, dq):\n    return 'torques'\n", "bad.py:3 controller returned a str ('torques'); return 7 torques", 0.0),
    # several returns: the line of the def (which return gave it is not known after the call)
    ("def controller(t, q, dq):\n    if t > 1.0:\n        return np.zeros(7)\n    return np.zeros(3)\n",
     "bad.py:2 controller returned shape (3,), expected 7 torques", 0.0),
    ("GAINS = {'D': 2.0}\ndef controller(t, q, dq, ref, gains):\n    return gains['P'] * (ref.q - q)\n",
     ("bad.py:4 KeyError in controller(t = 0.0000 s): 'P' (the file's GAINS has only D; declare it, "
     "e.g. GAINS = {'P': 1.0})"), 0.0),
])
def test_a_failing_controller_stops_the_run_with_file_and_line(tmp_path, engine, body, message, t_fail):
    path = write(tmp_path, "bad.py", "import numpy as np\n" + body)
    result = Runner(user_scenario(path, robot="iiwa14-course", dt=1e-3, duration=0.5, engine=engine)).run()
    obj = result.to_json()
    assert obj["stopped"] and obj["stopped_by"] == "user_code"
    assert obj["diverged_reason"].startswith(message), obj
    assert obj["diverged_at_s"] == pytest.approx(t_fail, abs=1e-9)
    assert len(result.log) == round(t_fail / 1e-3)  # every tick before the failing one is kept


def test_cli_exit_codes_for_user_files(tmp_path, capsys):
    broken = write(tmp_path, "broken.py", "def controller(t, q, dq)\n    return 0\n")
    assert main(["run", "--controller", str(broken), "--robot", "iiwa14-course"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.py:1 syntax error" in err[0]
    two = write(tmp_path, "two.py", "def controller(t, q):\n    return [0] * 7\n")
    assert main(["run", "--controller", str(two), "--robot", "iiwa14-course"]) == 2
    assert "two.py:1 controller takes 2 arguments; expected (t, q, dq) or (t, q, dq, ref, gains)" in capsys.readouterr().err
    assert main(["run", "--controller", f"{two}:law", "--robot", "iiwa14-course"]) == 2
    assert "two.py: no function 'law' (it defines: controller" in capsys.readouterr().err
    shape = write(tmp_path, "shape.py", "def controller(t, q, dq):\n    return [0.0] * 3\n")
    assert main(["run", "--controller", str(shape), "--robot", "iiwa14-course", "--duration", "0.2", "--json"]) == 3
    obj = json.loads(capsys.readouterr().out)
    assert obj["stopped_by"] == "user_code" and "shape.py:2" in obj["diverged_reason"]


def test_gains_of_a_file_are_validated_by_name(tmp_path):
    with pytest.raises(ValueError, match="Q"):
        Runner(user_scenario(EXAMPLES / "pd.py", gains={"Q": 1.0}, robot="iiwa14-course", duration=0.1))


# -- sessions embed the source; running it needs consent ----------------------------------------

def test_session_embeds_the_source_and_refuses_to_run_it_without_allow_code(tmp_path, capsys):
    path = write(tmp_path, "mine.py", (EXAMPLES / "pd.py").read_text())
    runner = Runner(user_scenario(path, robot="iiwa14-course", dt=1e-3, duration=0.3))
    result = runner.run()
    raw = msgspec.json.decode(session_bytes(runner))
    assert raw["scenario"]["user_code"][0]["source"] == path.read_text()
    session = tmp_path / "session.json"
    session.write_bytes(session_bytes(runner))
    path.unlink()  # the re-run must not need the file

    assert main(["run", "--session", str(session)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--allow-code" in err[0] and "mine.py" in err[0]

    assert main(["run", "--session", str(session), "--allow-code", "--out", str(tmp_path / "again")]) == 0
    again = np.load(tmp_path / "again" / "log.npz")
    np.testing.assert_array_equal(again["q"], result.log.column("q"))


def test_a_hand_edited_embedded_source_is_refused(tmp_path):
    code = UserCode.from_file(str(EXAMPLES / "pd.py"))
    edited = msgspec.structs.replace(code, source=code.source + "\nimport os\n")
    with pytest.raises(UserCodeError, match="does not match its sha256"):
        Scenario(controller=code.label, user_code=[edited]).validate()


# -- the registry ------------------------------------------------------------------------------

def test_a_subclass_registered_under_a_built_in_name_runs_its_own_law():
    class SofterPD(PD):
        def compute(self, t, q, dq):
            return 0.5 * super().compute(t, q, dq)

    before = CONTROLLERS["pd"]
    try:
        register_controller(SofterPD, replace=True)
        soft = Runner(Scenario(controller="pd", robot="iiwa14-course", dt=1e-3, duration=1.0)).run()
    finally:
        CONTROLLERS["pd"] = before
    ref = Runner(Scenario(controller="pd", robot="iiwa14-course", dt=1e-3, duration=1.0)).run()
    assert soft.metrics["rms_error_m"] > 1.2 * ref.metrics["rms_error_m"]  # not the compiled built-in
    assert soft.runner.engine == ref.runner.engine  # natively through the callback when built


@pytest.mark.skipif(not native.available(), reason="needs the compiled engine")
def test_a_registered_class_that_writes_into_its_arguments_runs_natively_as_on_the_python_engine():
    """A Controller class gets writable q, q̇ on both engines (the callback copies the loop's
    read-only arrays for it), so in-place code such as np.clip(q, …, out=q) runs alike."""
    class ClippedPD(PD):
        name = "clipped_pd"

        def compute(self, t, q, dq):
            np.clip(q, -3.0, 3.0, out=q)
            return super().compute(t, q, dq)

    try:
        register_controller(ClippedPD)
        runs = {e: Runner(Scenario(controller="clipped_pd", robot="iiwa14-course", dt=1e-3, duration=0.5,
                                   engine=e)).run() for e in ("python", "native")}
    finally:
        CONTROLLERS.pop("clipped_pd", None)
    assert not runs["native"].to_json()["stopped"]
    np.testing.assert_allclose(runs["native"].log.arrays["q"], runs["python"].log.arrays["q"], atol=1e-9)


def test_class_form_runs_a_controller_subclass_named_in_the_file():
    code = UserCode.from_file(f"{EXAMPLES / 'damped_pd_class.py'}:DampedPD")
    common = {"robot": "iiwa14-course", "dt": 1e-3, "duration": 2.0}
    damped = Runner(Scenario(controller=code.label, user_code=[code], gains={"c": 0.0}, **common)).run()
    plain = Runner(Scenario(controller="pd", gains={"P": 100.0, "D": 2.0}, **common)).run()
    # c = 0 is the course's PD exactly; the class runs through the native callback when built.
    np.testing.assert_allclose(damped.log.column("tau"), plain.log.column("tau"), rtol=0, atol=1e-9)
    with pytest.raises(ValueError, match="c"):
        Runner(Scenario(controller=code.label, user_code=[code], gains={"c": -1.0}, **common))


def test_a_class_file_named_without_its_class_says_which_class_to_pick(capsys):
    code = main(["run", "--controller", str(EXAMPLES / "damped_pd_class.py"), "--duration", "0.1"])
    assert code == 2
    assert capsys.readouterr().err.strip() == ("kuka-lab: error: damped_pd_class.py: no function 'controller' "
                                               "(it defines: DampedPD; pick one with damped_pd_class.py:NAME)")
