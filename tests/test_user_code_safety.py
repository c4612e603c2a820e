"""User code cannot end, hijack or corrupt a run (issue 16, item 1): one test per class of
misbehaviour, and a generated pass over a grammar of them (Hypothesis)."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from kuka_core import Runner, Scenario, native
from kuka_core.cli import main
from kuka_core.export import RUN_FILES
from kuka_core.user_controller import UserCode, UserCodeError

ENGINES = ["python", "native"] if native.available() else ["python"]
SHORT = ["--robot", "iiwa14-course", "--dt", "0.001", "--duration", "0.05"]  # 50 ticks


def write(folder: Path, name: str, body: str) -> Path:
    path = folder / name
    path.write_text(textwrap.dedent(body))
    return path


def run_cli(capfd: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capfd.readouterr()
    return code, out, err


# -- sys.exit / SystemExit / KeyboardInterrupt raised by the code ---------------------------

@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("statement", ["sys.exit()", "sys.exit(0)", "sys.exit(3)", "raise SystemExit('bye')",
                                       "raise KeyboardInterrupt"])
def test_an_exit_or_interrupt_raised_in_the_controller_is_a_user_code_failure_with_file_and_line(
        tmp_path, capfd, engine, statement):
    path = write(tmp_path, "quits.py", f"""
        import sys
        def controller(t, q, dq):
            if t >= 0.01:
                {statement}
            return [0.0] * 7
        """)
    code, out, err = run_cli(capfd, "run", "--controller", str(path), *SHORT, "--engine", engine, "--json")
    assert code == 3, err
    obj = json.loads(out)  # one JSON document: never exit 0 with an empty stdout
    assert obj["stopped_by"] == "user_code"
    assert obj["diverged_reason"].startswith("quits.py:5 ")
    assert obj["diverged_at_s"] == pytest.approx(0.01)
    assert (("SystemExit in controller(t = 0.0100 s): sys.exit(" if "xit" in statement
             else "KeyboardInterrupt in controller(t = 0.0100 s): raised by the code itself (not a Ctrl-C)")
            in obj["diverged_reason"]), obj["diverged_reason"]


@pytest.mark.parametrize("statement", ["sys.exit(3)", "raise SystemExit", "raise KeyboardInterrupt"])
def test_an_exit_at_import_refuses_the_file_with_exit_2_and_the_line(tmp_path, capfd, statement):
    path = write(tmp_path, "early.py", f"""
        import sys
        {statement}
        def controller(t, q, dq):
            return [0.0] * 7
        """)
    code, out, err = run_cli(capfd, "run", "--controller", str(path), *SHORT, "--json")
    assert code == 2 and out == ""
    assert "early.py:3 " in err and "while importing early.py" in err


# -- prints never reach --json's stdout -------------------------------------------------------

@pytest.mark.parametrize("engine", ENGINES)
def test_prints_of_user_code_go_to_stderr_and_stdout_is_only_the_json(tmp_path, capfd, engine):
    path = write(tmp_path, "chatty.py", """
        import os, sys
        print("imported")
        def controller(t, q, dq):
            print("tick", t)
            os.write(1, b"raw fd write\\n")
            sys.stdout.write("direct\\n")
            return [0.0] * 7
        """)
    code, out, err = run_cli(capfd, "run", "--controller", str(path), *SHORT, "--engine", engine, "--json")
    assert code == 0
    assert json.loads(out)["controller"] == "chatty.py"  # the whole of stdout parses
    assert err.count("tick ") == 50 and err.count("raw fd write") == 50 and err.count("direct") == 50
    assert "imported" in err


# -- called exactly once per control tick: no probes unless asked ---------------------------

COUNTING = """
    import helper_counter
    print("import")
    def controller(t, q, dq):
        helper_counter.calls += 1
        with open(LOG_PATH, "a") as f:
            f.write(f"{t}\\n")
        print("call", t)
        return -2.0 * dq.reshape(-1)
    """


def counting_file(tmp_path: Path) -> Path:
    """A controller that counts its calls three ways: a helper module beside it, a line per
    call in a file, a print per call."""
    write(tmp_path, "helper_counter.py", "calls = 0\n")
    log = tmp_path / "calls.txt"
    return write(tmp_path, "counting.py", f"LOG_PATH = {str(log)!r}\n" + textwrap.dedent(COUNTING))


@pytest.mark.parametrize("engine", ENGINES)
def test_user_code_is_called_exactly_once_per_tick_for_every_side_effect(tmp_path, capfd, engine):
    import sys

    path = counting_file(tmp_path)
    sys.modules.pop("helper_counter", None)
    code, out, err = run_cli(capfd, "run", "--controller", str(path), "--robot", "iiwa14-course",
                             "--duration", "0.3", "--engine", engine, "--json")  # no --dt: no probe for the period
    assert code == 0, err
    obj = json.loads(out)
    ticks = 300
    assert obj["dt"] == 1e-3  # the course's period, not a probed one
    assert sys.modules["helper_counter"].calls == ticks
    lines = (tmp_path / "calls.txt").read_text().splitlines()
    assert len(lines) == ticks and float(lines[0]) == 0.0
    assert err.count("call ") == ticks and err.count("import") == 1
    assert obj["margin_probed"] is False and obj["metrics"]["stability_margin"] is None
    assert any("stability margin of counting.py was not computed" in w for w in obj["warnings"])


def test_probe_margin_computes_the_margin_with_extra_calls_whose_prints_are_discarded(tmp_path, capfd):
    import sys

    path = counting_file(tmp_path)
    sys.modules.pop("helper_counter", None)
    code, out, err = run_cli(capfd, "run", "--controller", str(path), "--robot", "iiwa14-course", "--dt", "0.001",
                             "--duration", "0.3", "--probe-margin", "--json")
    assert code == 0, err
    obj = json.loads(out)
    assert obj["margin_probed"] is True
    # τ = −2 q̇: D_eff = 2·I, K_eff = −∂g/∂q of the held gravity compensation; a real margin
    assert 0 < obj["metrics"]["stability_margin"] < 2
    calls = len((tmp_path / "calls.txt").read_text().splitlines())
    # documented: 2n + 1 = 15 extra calls per margin update — when the run is built, then at ticks 0, 100, 200
    assert calls == 300 + 4 * 15
    assert err.count("call ") == 300  # the probes' prints are discarded
    assert not any("was not computed" in w for w in obj["warnings"])


def test_the_report_and_the_text_output_say_the_margin_was_not_probed(tmp_path, capfd):
    path = write(tmp_path, "quiet.py", "def controller(t, q, dq):\n    return [0.0] * 7\n")
    code, out, _ = run_cli(capfd, "run", "--controller", str(path), *SHORT, "--out", str(tmp_path / "o"))
    assert code == 0
    assert "warning: the stability margin of quiet.py was not computed" in out
    assert "stability margin of quiet.py was not computed" in (tmp_path / "o" / "report.html").read_text()


def test_a_notebook_function_file_is_not_probed_by_the_python_api(tmp_path):
    path = counting_file(tmp_path)
    code = UserCode.from_file(str(path))
    runner = Runner(Scenario(controller=code.label, user_code=[code], robot="iiwa14-course", duration=0.2))
    result = runner.run()
    assert runner.dt == 1e-3 and not runner.margin_probed
    assert len((tmp_path / "calls.txt").read_text().splitlines()) == len(result.log) == 200
    assert "_probe" not in " ".join(k for k in runner.controller.file.real)  # no second module instance made
    assert runner.controller.file._probe_ns is None


# -- the watchdog ----------------------------------------------------------------------------

@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("body", [
    ["while True:", "    pass"],
    ["import time; time.sleep(30)"],
    ["while True:", "    try:", "        sum(range(1000))", "    except Exception:", "        pass"],  # swallows it
])
def test_a_call_longer_than_the_call_timeout_stops_the_run_with_file_and_line(tmp_path, capfd, engine, body):
    path = tmp_path / "slow.py"
    path.write_text("import numpy as np\ndef controller(t, q, dq):\n    if t >= 0.02:\n"
                    + "".join(f"        {b}\n" for b in body) + "    return np.zeros(7)\n")
    code, out, err = run_cli(capfd, "run", "--controller", str(path), *SHORT, "--engine", engine, "--json",
                             "--call-timeout", "0.2")
    assert code == 3, err
    obj = json.loads(out)
    assert obj["stopped_by"] == "user_code" and obj["diverged_at_s"] == pytest.approx(0.02)
    where, _, rest = obj["diverged_reason"].partition(" ")
    assert where in {f"slow.py:{k}" for k in range(4, 4 + len(body))}, obj["diverged_reason"]  # a line of the loop
    assert rest.startswith("CallTimeout in controller(t = 0.0200 s): did not return within 0.2 s"), rest


def test_an_import_that_does_not_return_is_refused_with_exit_2(tmp_path, capfd):
    path = write(tmp_path, "hangs.py", "while True:\n    pass\ndef controller(t, q, dq):\n    return [0.0] * 7\n")
    code, out, err = run_cli(capfd, "run", "--controller", str(path), *SHORT, "--call-timeout", "0.2")
    assert code == 2 and out == ""
    assert "hangs.py:" in err and "CallTimeout while importing hangs.py" in err


@pytest.mark.parametrize("value", ["0", "-1", "nan", "inf"])
def test_a_bad_call_timeout_is_refused(tmp_path, capfd, value):
    path = write(tmp_path, "ok.py", "def controller(t, q, dq):\n    return [0.0] * 7\n")
    code, _, err = run_cli(capfd, "run", "--controller", str(path), *SHORT, "--call-timeout", value)
    assert code == 2 and "--call-timeout must be a positive number of seconds" in err


# -- a module beside the file ----------------------------------------------------------------

def test_a_controller_file_imports_a_module_beside_it(tmp_path, capfd):
    sub = tmp_path / "course"
    sub.mkdir()
    write(sub, "my_gains_helper.py", "KD = 7.0\n")
    path = write(sub, "uses_helper.py", """
        from my_gains_helper import KD
        def controller(t, q, dq):
            return -KD * dq.reshape(-1)
        """)
    code, out, err = run_cli(capfd, "run", "--controller", str(path), *SHORT, "--json")
    assert code == 0, err
    assert json.loads(out)["metrics"]["effort"] >= 0
    import sys
    assert str(sub) not in sys.path  # only while it loads


# -- torques: huge but finite are saturated; complex and object arrays refused -------------

@pytest.mark.parametrize("engine", ENGINES)
def test_huge_finite_torques_are_saturated_like_large_ones(tmp_path, engine):
    logs = {}
    for name, value in (("huge", "1e200"), ("large", "1e6")):
        path = write(tmp_path, f"{name}.py", f"def controller(t, q, dq):\n    return [{value}] * 7\n")
        code = UserCode.from_file(str(path))
        result = Runner(Scenario(controller=code.label, user_code=[code], robot="iiwa14-course", dt=1e-3,
                                 duration=0.05, engine=engine)).run()
        assert result.runner.stopped_by != "user_code"
        logs[name] = result.log.as_dict()
    assert len(logs["huge"]["t"]) == len(logs["large"]["t"]) > 0
    for k in ("q", "dq", "tau"):
        np.testing.assert_array_equal(logs["huge"][k], logs["large"][k], err_msg=k)
    assert logs["huge"]["saturated"].all()


def test_huge_finite_torques_pass_the_native_check_of_a_compiled_array(tmp_path):
    if not native.available():
        pytest.skip("the native engine is not built")
    path = write(tmp_path, "arr.py", "import numpy as np\nT = np.full(7, 1e200)\ndef controller(t, q, dq):\n"
                                     "    return T\n")
    code = UserCode.from_file(str(path))
    result = Runner(Scenario(controller=code.label, user_code=[code], robot="iiwa14-course", dt=1e-3,
                             duration=0.02, engine="native")).run()
    assert result.runner.diverged is None or "non-finite" not in result.runner.diverged.reason
    assert len(result.log) > 0 and np.all(np.abs(result.log.column("tau")) > 0)


@pytest.mark.parametrize("engine", ENGINES)
@pytest.mark.parametrize("ret, what", [
    ("np.zeros(7, dtype=complex)", "complex"),
    ("[1j] * 7", "complex"),
    ("np.array([0.0] * 7, dtype=object)", "object"),
])
def test_complex_or_object_torques_are_refused_with_file_and_line(tmp_path, engine, ret, what):
    path = write(tmp_path, "odd.py", f"import numpy as np\ndef controller(t, q, dq):\n    return {ret}\n")
    code = UserCode.from_file(str(path))
    result = Runner(Scenario(controller=code.label, user_code=[code], robot="iiwa14-course", dt=1e-3,
                             duration=0.02, engine=engine)).run()
    obj = result.to_json()
    assert obj["stopped_by"] == "user_code"
    assert obj["diverged_reason"].startswith(f"odd.py:3 controller returned {what} values")


def test_a_user_code_error_is_a_value_error_for_the_api(tmp_path):
    path = write(tmp_path, "imp.py", "import sys\nsys.exit(1)\n")
    with pytest.raises(UserCodeError, match=r"imp.py:2 SystemExit while importing imp.py: sys.exit\(1\) was called"):
        Runner(Scenario(controller="imp.py", user_code=[UserCode.from_file(str(path))]))


# -- a generated pass: files from a grammar of misbehaviours ---------------------------------

IMPORT_ACTS = {
    "none": ("", None),
    "print": ("print('hello from import')", None),
    "raise": ("raise RuntimeError('at import')", 2),
    "exit": ("sys.exit(4)", 2),
    "kbint": ("raise KeyboardInterrupt", 2),
}
TICK_ACTS = {
    "print": ("print('tick', t)", None),
    "raise": ("raise ValueError('bad tick')", 3),
    "exit": ("sys.exit(0)", 3),
    "kbint": ("raise KeyboardInterrupt", 3),
    "none_ret": ("return None", 3),
    "short": ("return [0.0] * 3", 3),
    "nan": ("return [float('nan')] * 7", 3),
    "string": ("return 'torques'", 3),
    "complex": ("return [0j] * 7", 3),
    "huge": ("return [1e200] * 7", None),
    "slow": ("time.sleep(1.0)", 3),
}


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                   HealthCheck.too_slow])
@given(at_import=st.sampled_from(sorted(IMPORT_ACTS)), at_tick=st.sampled_from(sorted(TICK_ACTS)),
       tick=st.integers(0, 40), engine=st.sampled_from(ENGINES), json_out=st.booleans())
def test_generated_misbehaving_files_end_in_a_clear_exit_code_with_the_file_and_line(
        tmp_path_factory, capfd, at_import, at_tick, tick, engine, json_out):
    folder = tmp_path_factory.mktemp("gen")
    import_stmt, import_exit = IMPORT_ACTS[at_import]
    tick_stmt, tick_exit = TICK_ACTS[at_tick]
    source = (f"import sys, time\nimport numpy as np\n{import_stmt}\n"  # import act on line 3
              f"def controller(t, q, dq):\n"
              f"    if round(t / 0.001) == {tick}:\n"
              f"        {tick_stmt}\n"  # tick act on line 6
              f"    return np.zeros(7)\n")
    path = folder / "gen.py"
    path.write_text(source)
    argv = ["run", "--controller", str(path), *SHORT, "--engine", engine, "--call-timeout", "0.15"]
    code, out, err = run_cli(capfd, *argv, *(["--json"] if json_out else []))
    expected = import_exit or tick_exit or 0
    assert code == expected, (source, err)
    if expected == 2:  # refused at load: nothing on stdout, one line naming the file's line 3
        assert out == "" and "gen.py:3 " in err, err
        return
    assert out, "never an empty stdout after a run"
    if json_out:
        obj = json.loads(out)  # stdout is exactly one JSON document, whatever the file printed
        if expected == 3:
            assert obj["stopped_by"] == "user_code" and obj["diverged_reason"].startswith("gen.py:"), obj
            assert obj["diverged_at_s"] == pytest.approx(tick * 0.001)
            # the line of the act; for a bad return the `def` line (the function has two returns)
            line = "gen.py:6" if at_tick in ("raise", "exit", "kbint", "slow") else "gen.py:4"
            assert obj["diverged_reason"].split()[0] == line, obj["diverged_reason"]
        else:
            assert obj["stopped"] is False
    assert "hello from import" not in out and "tick " not in out


# -- an exit nothing can catch: the log streamed to --out is on disk --------------------------

def test_os_exit_in_the_controller_leaves_the_log_up_to_the_last_block_on_disk(tmp_path):
    """os._exit takes the process at once (no handler runs): what was streamed is kept."""
    import subprocess
    import sys

    path = write(tmp_path, "ends.py", """
        import os
        def controller(t, q, dq, ref, gains):
            if round(t / ref.dt) == 1234:
                os._exit(7)
            return 100.0 * (ref.q - q) + 2.0 * (ref.dq - dq)
        """)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "kuka_core.cli", "run", "--controller", str(path), "--robot",
                           "iiwa14-course", "--dt", "0.001", "--duration", "3", "--out", str(out), "--json"],
                          check=False, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 7 and proc.stdout == ""  # the process is gone: no JSON, no files
    assert not (out / "log.npz").exists()
    rows = np.load(out / "log.partial.npy")
    assert len(rows) == 1000  # the blocks of 0.5 s written before tick 1234
    code = UserCode.from_file(str(path))
    full = Runner(Scenario(controller=code.label, user_code=[code], robot="iiwa14-course", dt=1e-3,
                           duration=1.0)).run().log.as_dict()
    for k, v in full.items():
        np.testing.assert_array_equal(rows[k], v, err_msg=k)  # bit for bit, as log.npz would have them


def test_a_run_that_ends_normally_replaces_the_streamed_log_by_its_files(tmp_path, capfd):
    path = write(tmp_path, "fine.py", "def controller(t, q, dq):\n    return [0.0] * 7\n")
    code, _, err = run_cli(capfd, "run", "--controller", str(path), *SHORT, "--out", str(tmp_path / "o"))
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == sorted(RUN_FILES)
