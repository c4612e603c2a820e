"""The compiled engine against the Python one (the reference), and its own guarantees.

The two engines evaluate the same formulas in a different order of floating-point
operations, so they agree to rounding (which a closed loop keeps small), not bit for bit;
each engine on its own is deterministic, and running a native scenario in blocks
(`Runner.run`) gives the same log as ticking it one by one (the dashboard's way).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import msgspec
import numpy as np
import pinocchio as pin
import pytest

from kuka_core import Runner, Scenario, make_event, native
from kuka_core.controllers import BUILTINS, PD, make_controller
from kuka_core.metrics import compute_metrics
from kuka_core.robot import ROBOTS, available_robots, load_robot
from kuka_core.session import make_session

needs_native = pytest.mark.skipif(not native.available(), reason=f"native engine not built: {native.IMPORT_ERROR}")
FIELDS = ["t", "q", "dq", "q_des", "dq_des", "tau", "x", "x_des", "dx", "dx_des", "saturated", "at_limit"]


def _fields(log) -> list[str]:
    """The log's columns: FIELDS, and "state" when a law with state ran."""
    return FIELDS + (["state"] if log.n_state else [])


def test_native_engine_is_built():
    """CI installs with a compiler: a silently skipped build (setup.py marks the extension
    optional) must not pass unnoticed as a slow but green run."""
    if os.environ.get("KUKA_LAB_NO_NATIVE"):
        pytest.skip("KUKA_LAB_NO_NATIVE is set")
    assert native.available(), native.IMPORT_ERROR


def _max_diff(a: Runner, b: Runner) -> float:
    return max(float(np.max(np.abs(np.asarray(a.log.column(k), float) - np.asarray(b.log.column(k), float))))
               for k in _fields(a.log))


def _pair(**kw) -> tuple[Runner, Runner]:
    py, nat = Runner(Scenario(engine="python", **kw)), Runner(Scenario(engine="native", **kw))
    py.run()
    nat.run()
    return py, nat


@needs_native
@pytest.mark.parametrize("robot", available_robots())
def test_aba_and_every_controller_torque_agree_with_python(robot):
    r = load_robot(robot, with_visuals=False)
    eng = native.make_engine(r)
    rng = np.random.default_rng(3)
    goal = np.array(ROBOTS[robot].goals[:1])  # (the robot's own default task: reachable for it)
    for _ in range(10):
        q, dq, tau = rng.uniform(r.q_lower, r.q_upper), rng.normal(size=r.nq), 10 * rng.normal(size=r.nq)
        ref = pin.aba(r.model, r.data, q, dq, tau)
        assert np.max(np.abs(eng.aba(q, dq, tau) - ref)) <= 1e-12 * np.max(np.abs(ref))
    # Defaults, and every switch and per-axis gain the C++ reads.
    variants = [(name, {}) for name in native.BUILTIN_KINDS] + [
        ("rrc", {"nullspace": False, "damping": 0.05, "P": [5.0, 10.0, 20.0]}),
        ("osc", {"nullspace": False, "reg": 1e-2, "Kd": [30.0, 40.0, 50.0]}),
        ("osc", {"max_posture_error": 1.0, "k_null": 20.0, "d_null": 3.0}),
        ("impedance", {"joint_damping": False, "K": [500.0, 800.0, 1200.0], "d": 30.0}),
        ("computed_torque", {"Kp": 100.0, "Kd": 20.0})]
    for name, gains in variants:
        ctrl = make_controller(name, r, gains)
        ctrl.plan(0.0, r.home(), goal, 2.0)
        eng.set_controller(*native.controller_params(ctrl))
        for _ in range(10):
            t = rng.uniform(0, 2.5)
            q, dq = rng.uniform(r.q_lower, r.q_upper), rng.normal(size=r.nq)
            ctrl.state = rng.normal(size=ctrl.state_size())  # a law with state: torque and update read it
            eng.set_law_state(ctrl.state)
            expected = ctrl.compute(t, q, dq)
            got = eng.torque(q, dq, *ctrl.schedule.sample(t))
            assert np.max(np.abs(got - expected)) <= 1e-11 * max(1.0, np.max(np.abs(expected))), (name, gains)


@needs_native
def test_every_builtin_is_compiled_and_every_compiled_law_is_a_builtin():
    """The parity tests here are generated from the compiled registry (controllers/registry.hpp):
    a built-in without a compiled law, or a compiled law without its Python twin, would
    escape them, so the two lists must be the same, with the same plan space."""
    assert set(native.BUILTIN_KINDS) == set(BUILTINS)
    assert {name: law["kind"] for name, law in native.LAWS.items()} == native._engine.KINDS
    assert sorted(native._engine.KINDS.values()) == list(range(len(BUILTINS)))
    robot = load_robot("iiwa14", with_visuals=False)
    for name, law in native.LAWS.items():
        assert law["space"] == BUILTINS[name].space, name
        assert law["stateful"] == (make_controller(name, robot).state_size() > 0), name
        assert set(native.controller_params(make_controller(name, load_robot("iiwa14", with_visuals=False)))[1]) \
            == set(law["params"]), name


@needs_native
def test_a_bad_compiled_law_parameter_is_one_sentence_and_keeps_the_law():
    r = load_robot("iiwa14", with_visuals=False)
    eng = native.make_engine(r)
    ctrl = make_controller("pd", r)
    ctrl.plan(0.0, r.home(), np.array([[0.5, 0.2, 0.6]]), 2.0)
    kind, params = native.controller_params(ctrl)
    eng.set_controller(kind=kind, params=params)
    q, dq, ref = r.home() + 0.1, np.full(7, 0.2), ctrl.schedule.sample(0.5)
    before = eng.torque(q, dq, *ref)
    with pytest.raises(ValueError, match=r"^controller pd parameter P has 3 values, expected 7$"):
        eng.set_controller(kind=kind, params={**params, "P": np.ones(3)})
    with pytest.raises(ValueError, match=r"^controller pd needs the parameter D$"):
        eng.set_controller(kind=kind, params={"P": params["P"]})
    with pytest.raises(ValueError, match=r"^controller rrc parameter nullspace must be true or false$"):
        eng.set_controller(kind=native.LAWS["rrc"]["kind"], params={**native.controller_params(
            make_controller("rrc", r))[1], "nullspace": "yes"})
    with pytest.raises(ValueError, match=rf"^unknown controller kind 99; the compiled kinds are 0 to {len(BUILTINS) - 1}"):
        eng.set_controller(kind=99, params=params)
    assert np.array_equal(eng.torque(q, dq, *ref), before)  # the PD set first is still the law
    with pytest.raises(ValueError, match=r"needs 7 values each \(joint space\), got 3, 7, 7"):
        eng.torque(q, dq, np.zeros(3), ref[1], ref[2])


@needs_native
def test_every_binding_has_named_arguments_and_a_docstring():
    """help(native._engine.Engine) is the compiled engine's reference: no arg0, no empty doc."""
    eng_type = native._engine.Engine
    public = [name for name in dir(eng_type) if not name.startswith("_")] + ["__init__"]
    assert len(public) > 20
    for name in public:
        doc = getattr(eng_type, name).__doc__ or ""
        # pybind11 starts a method's doc with its signature line, then a blank line and the text.
        body = doc.partition("\n\n")[2] if doc.startswith(f"{name}(") else doc
        assert body.strip(), f"Engine.{name} has no docstring"
        assert "arg0" not in doc, f"Engine.{name} has unnamed arguments: {doc.splitlines()[0]}"
    assert native._engine.RunResult._fields == ("status", "ticks", "rows", "t_stop", "guard", "guard_joint",
                                                "guard_value", "margins")


@needs_native
@pytest.mark.parametrize("controller", native.BUILTIN_KINDS)
def test_whole_run_matches_the_python_engine(controller):
    py, nat = _pair(controller=controller)
    assert len(py.log) == len(nat.log) == py.n_steps
    assert _max_diff(py, nat) < 1e-9
    # Every flag row identical, and the metrics the same to rounding.
    assert np.array_equal(py.log.column("saturated"), nat.log.column("saturated"))
    mp, mn = compute_metrics(py), compute_metrics(nat)
    assert mp["error_at_goal_m"] == pytest.approx(mn["error_at_goal_m"], rel=1e-6, abs=1e-12)
    assert mp["effort"] == pytest.approx(mn["effort"], rel=1e-9)
    assert mp["max_stability_margin"] == pytest.approx(mn["max_stability_margin"], rel=1e-6)
    np.testing.assert_allclose(py.controller.state, nat.controller.state, rtol=1e-6, atol=1e-12)


@needs_native
@pytest.mark.parametrize("controller", native.BUILTIN_KINDS)
@pytest.mark.parametrize("robot", [r for r in available_robots() if not r.startswith("iiwa14")])
def test_every_law_on_every_other_robot_matches_the_python_engine(robot, controller):
    """Each built-in on each arm's own default task (1.5 s: both engines, rounding only)."""
    py, nat = _pair(controller=controller, robot=robot, duration=1.5)
    assert len(py.log) == len(nat.log)
    assert _max_diff(py, nat) < 1e-8


@needs_native
def test_events_rk4_substeps_damping_and_push_match_python():
    """Every event kind, RK4 with two sub-steps, model damping and a push, on both engines."""
    events = [make_event(300, "gains", {"P": 150.0}),
              make_event(500, "force", {"force": [0.0, 30.0, -10.0]}),
              make_event(900, "force", {"force": [0.0, 0.0, 0.0]}),
              make_event(1200, "switches", {"joint_damping": False}),
              make_event(1500, "goals", {"goals": [[0.5, -0.3, 0.8]], "segment_time": 1.0}),
              make_event(2100, "dt", {"dt": 5e-4}),
              make_event(2600, "controller", {"name": "osc", "gains": {}}),
              make_event(3300, "controller", {"name": "impedance", "gains": {"K": 800.0}})]
    kw = {"controller": "pd", "goals": [[0.6, 0.2, 0.7]], "segment_time": 1.0, "duration": 3.0, "integrator": "rk4",
          "substeps": 2, "joint_damping": True, "events": events}
    py, nat = _pair(**kw)
    assert py.diverged is None and nat.diverged is None
    assert len(py.log) == len(nat.log) > 3300
    assert _max_diff(py, nat) < 1e-8
    assert nat.controller.name == "impedance" and nat.dt == 5e-4


@needs_native
def test_blocks_equal_ticks_bit_for_bit():
    """Runner.run's blocks (between events and margin updates) = tick() one by one."""
    events = [make_event(250, "gains", {"D": 15.0}), make_event(777, "force", {"force": [10, 0, 0]})]
    scenario = Scenario(controller="rrc", goals=[[0.6, 0.2, 0.7]], segment_time=0.8, duration=1.5, events=events)
    blocks = Runner(scenario)
    blocks.run()
    ticks = Runner(scenario)
    while not ticks.done:
        ticks.tick()
    for k in _fields(blocks.log):
        assert np.array_equal(blocks.log.column(k), ticks.log.column(k)), k
    assert blocks.margin == ticks.margin


@needs_native
@pytest.mark.parametrize(("controller", "gains"), [("pd", {"D": 9.0}), ("computed_torque", {"Kd": 30.0}),
                                                  ("pid", {"P": 150.0})])
def test_the_shared_table_of_desired_ee_points_logs_the_bits_the_tick_computes(controller, gains, monkeypatch):
    """A joint-space law's x_des, ẋ_des come from one table per motion (desired_ee, shared by
    the runs of a sweep): the same bits as computed tick by tick, made once for two runs
    with other gains, and not used for a task-space law."""
    from kuka_core import engines, trajectory

    scenario = Scenario(controller=controller, robot="iiwa14-course", dt=1e-3, segment_time=[0.4, 0.3],
                        goals=[[0.5, 0.2, 0.6], [0.4, -0.2, 0.7]], hold_time=0.2,
                        events=[make_event(300, "gains", gains)])
    trajectory._DERIVED.clear()
    table = Runner(scenario)
    table.run()
    assert len(trajectory._DERIVED) == 1
    again = Runner(msgspec.structs.replace(scenario, events=[]))
    again.run()
    assert not np.array_equal(again.log.column("q"), table.log.column("q"))
    assert len(trajectory._DERIVED) == 1  # (the same motion: its table again, not a new one)
    with monkeypatch.context() as m:
        m.setattr(engines.NativeEngine, "_desired_ee_rows", lambda self, controller, n: None)
        per_tick = Runner(scenario)
        per_tick.run()
    assert table.ticks == per_tick.ticks == 900
    for k in _fields(table.log):
        assert np.array_equal(table.log.column(k), per_tick.log.column(k)), k
    moving = np.abs(table.log.column("dx_des")).max()
    assert moving > 0.05  # (the table's rows are not a hold's: the motion reaches 5 cm/s)
    task = Runner(Scenario(controller="rrc", robot="iiwa14-course", dt=1e-3, duration=0.2))
    assert task.backend._desired_ee_rows(task.controller, 10) is None  # type: ignore[attr-defined]


@needs_native
def test_course_rrc_instability_is_stopped_at_the_same_time_as_python():
    py, nat = _pair(controller="rrc", robot="iiwa14-course", dt=1e-3)
    assert py.diverged is not None and nat.diverged is not None
    # Past the instability the two drift apart (it amplifies rounding), so the stop times
    # agree to within a few ticks, not exactly.
    assert nat.diverged.t == pytest.approx(py.diverged.t, abs=0.05)
    assert "chattering" in nat.diverged.reason and nat.diverged.reason == py.diverged.reason
    assert np.all(np.isfinite(nat.log.column("q")))


@needs_native
def test_guard_trip_without_saturation_matches_python():
    py, nat = _pair(controller="rrc", robot="iiwa14-course", dt=1e-3, saturate=False)
    assert py.diverged is not None and nat.diverged is not None
    assert nat.diverged.t == pytest.approx(py.diverged.t, abs=0.05)
    assert "exceeds the guard" in nat.diverged.reason
    # An unstable loop amplifies rounding exponentially: the guard trips within the same few
    # ticks on both engines (here 1254 and 1255 rows since the fused tick), not on the same one.
    assert abs(len(nat.log) - len(py.log)) <= 50
    assert np.all(np.isfinite(nat.log.column("dq")))


@needs_native
def test_joint_limit_clamp_and_flags_match_python():
    """Impedance without any damping on the realistic arm runs into joint limits."""
    py, nat = _pair(controller="impedance", gains={"joint_damping": False}, duration=6.0)
    assert py.log.column("at_limit").any()
    assert np.array_equal(py.log.column("at_limit")[:3000], nat.log.column("at_limit")[:3000])
    q = nat.log.column("q")
    r = nat.robot
    assert np.all(q >= r.q_lower - 1e-12) and np.all(q <= r.q_upper + 1e-12)


@needs_native
def test_non_finite_torque_is_stopped_before_the_log():
    runner = Runner(Scenario(controller="pd", duration=1.0))
    for _ in range(500):
        runner.tick()
    kind, params = native.controller_params(runner.controller)
    params["P"] = np.full(7, math.nan)  # bypasses gain validation on purpose
    runner.backend._eng.set_controller(kind, params)
    result = runner.run()
    assert runner.diverged is not None and runner.diverged.reason == "the controller returned a non-finite torque"
    assert runner.diverged.t == pytest.approx(0.5)
    assert len(runner.log) == runner.ticks == 500
    assert result.metrics["final_error_m"] > 0
    assert np.all(np.isfinite(runner.log.column("tau")))


def test_engine_choice_and_its_errors():
    class MyPD(PD):
        pass

    r = Runner(Scenario(controller="pd", engine="python"))
    assert r.engine == "python" and r.backend.name == "python"
    # A subclass is never taken for the compiled law: it runs through the per-tick callback.
    assert not native.is_builtin(MyPD(r.robot, {}))
    assert native.is_builtin(r.controller)
    with pytest.raises(ValueError, match="unknown engine"):
        Runner(Scenario(controller="pd", engine="fast"))  # type: ignore[arg-type]
    if native.available():
        assert Runner(Scenario(controller="pd")).engine == "native"
    else:
        with pytest.raises(ValueError, match="engine 'native' is not possible here"):
            Runner(Scenario(controller="pd", engine="native"))


@needs_native
def test_session_records_the_engine_and_replays_on_it():
    runner = Runner(Scenario(controller="impedance", duration=0.5))
    runner.run()
    session = make_session(runner)
    assert session.resolved.engine == "native"
    again = Runner(session.replay_scenario())
    again.run()
    assert again.engine == "native"
    for k in FIELDS:
        assert np.array_equal(runner.log.column(k), again.log.column(k)), k


# -- physics of the native integrators (the same checks as test_physics, on this engine) ---

def _free_native_log(robot, q0, dq0, integrator: str, seconds: float, dt: float = 1e-3, gravity_comp: bool = False):
    """The bare arm on the native engine (zero command, no damping/saturation/limit stops)."""
    import kuka_core.native._engine as compiled  # the extension itself (native re-exports none of it)

    from kuka_core.log import Log

    eng = native.make_engine(robot)
    eng.set_options(dt, 1, integrator, gravity_comp, False, False, False, 100.0, 1e6)
    n = robot.nq
    eng.set_controller(compiled.KINDS["pd"], {"P": np.zeros(n), "D": np.zeros(n)})
    eng.set_state(np.asarray(q0, float), np.asarray(dq0, float), 0.0, 0)
    ticks = int(round(seconds / dt))
    log = Log(n, ticks + 1)
    a = log.arrays
    eng.attach_log(log.t, a["q"], a["dq"], a["q_des"], a["dq_des"], a["tau"], a["x"], a["x_des"], a["dx"],
                   a["dx_des"], log.saturated, log.at_limit, np.zeros((ticks + 1, 0)), False)
    ref = np.zeros((ticks + 1, n))
    status, _done, rows, *_ = eng.run(ref, ref, ref, ticks + 1, 0, None, False, 10**9)
    assert status == 0 and rows == ticks + 1
    return log


def _energies(robot, log) -> np.ndarray:
    m, d = robot.model, robot.data
    return np.array([pin.computeKineticEnergy(m, d, q, v) + pin.computePotentialEnergy(m, d, q)
                     for q, v in zip(log.arrays["q"], log.arrays["dq"], strict=True)])


@needs_native
@pytest.mark.parametrize("robot_name", ["iiwa14", "iiwa14-course"])
def test_native_energy_error_per_integrator_is_bounded(robot_name):
    from test_physics import EULER_ENERGY_BOUND_J, Q_HANGING, RK4_ENERGY_BOUND_J

    robot = load_robot(robot_name, with_visuals=False)
    q0, dq0 = Q_HANGING, np.full(7, 0.3)
    E_euler = _energies(robot, _free_native_log(robot, q0, dq0, "semi_implicit_euler", 5.0))
    E_rk4 = _energies(robot, _free_native_log(robot, q0, dq0, "rk4", 5.0))
    err_euler, err_rk4 = np.abs(E_euler - E_euler[0]).max(), np.abs(E_rk4 - E_rk4[0]).max()
    assert 0 < err_euler < EULER_ENERGY_BOUND_J[(robot_name, "hanging")], err_euler
    assert err_rk4 < RK4_ENERGY_BOUND_J, err_rk4


@needs_native
@pytest.mark.parametrize("robot_name", ["iiwa14", "iiwa14-course"])
def test_native_gravity_compensation_holds_the_arm_still_for_10_s(robot_name):
    from kuka_core.ik import COURSE_POSTURE

    robot = load_robot(robot_name, with_visuals=False)
    log = _free_native_log(robot, COURSE_POSTURE, np.zeros(7), "semi_implicit_euler", 10.0, gravity_comp=True)
    assert np.abs(log.arrays["q"] - COURSE_POSTURE).max() < 1e-6
    assert np.abs(log.arrays["dq"]).max() < 1e-6


@needs_native
@pytest.mark.parametrize("joint_damping", [False, True])
def test_the_fused_tick_matches_pinocchio_s_separate_calls(joint_damping):
    """The common tick (semi-implicit Euler, one step, no push) runs one kinematics pass for
    g(q), the ee state and ABA (sim.hpp: begin_tick / finish_tick, world-convention ABA); a
    push takes the general step (computeGeneralizedGravity, forwardKinematics, local ABA as
    separate calls). A zero push adds exactly nothing, so both paths must log the same run
    to rounding, from the first row on."""
    from kuka_core.engines import NativeEngine

    logs = []
    for force in (None, np.zeros(3)):
        runner = Runner(Scenario(controller="pd", robot="iiwa14", goals=[[0.6, 0.2, 0.7]], segment_time=0.5,
                                 duration=0.8, engine="native", joint_damping=joint_damping))
        backend = runner.backend
        assert isinstance(backend, NativeEngine)
        result = backend.run(800, runner.controller, force, 0.0, 1 << 30)
        assert result.status == "ok" and result.rows == 800
        logs.append(runner.log)
    fused, general = logs
    for k in FIELDS:
        a, b = np.asarray(fused.column(k), float), np.asarray(general.column(k), float)
        assert np.abs(a - b).max() <= 1e-9 * max(1.0, np.abs(b).max()), k
    # The first row: the same state, so g(q) in τ, x and ẋ agree to a few ulps.
    for k in ("tau", "x", "dx"):
        np.testing.assert_allclose(fused.column(k)[:2], general.column(k)[:2], rtol=1e-13, atol=1e-13, err_msg=k)


@needs_native
@pytest.mark.parametrize("controller", [c for c in native.BUILTIN_KINDS if not native.LAWS[c]["stateful"]])
def test_the_compiled_margin_equals_numpy_s(controller):
    """NativeEngine.margin (M, K_eff, D_eff and the eigenvalues in one compiled call) against
    the same K_eff and D_eff through numpy's Cholesky and eigvalsh (Engine.margin)."""
    from kuka_core.engines import Engine

    runner = Runner(Scenario(controller=controller, robot="iiwa14", engine="native"))
    rng = np.random.default_rng(7)
    for _ in range(5):
        q = 0.3 * rng.standard_normal(7) + np.array([0.0, 0.5, 0.0, -1.0, 0.0, 0.5, 0.0])
        dq = 0.5 * rng.standard_normal(7)
        for dt in (1e-3, 5e-3):
            fast = runner.backend.margin(runner.controller, 0.1, q, dq, dt)
            slow = Engine.margin(runner.backend, runner.controller, 0.1, q, dq, dt)
            assert 0 < fast < math.inf
            assert fast == pytest.approx(slow, rel=1e-11)


@needs_native
@pytest.mark.parametrize("robot", available_robots())
def test_the_written_out_chain_dynamics_agree_with_pinocchio(robot):
    """The fused tick's ABA and g(q) for a chain of RX/RY/RZ joints (chain.hpp) against
    pinocchio's Python aba and computeGeneralizedGravity (the local-convention algorithms,
    another order of sums) on random states, with the arm's armature; Pinocchio's
    world-convention passes (the tick's path for other arms) too."""
    r = load_robot(robot, with_visuals=False)  # (iiwa14 with its rotor inertia as armature)
    eng = native.make_engine(r)
    assert eng.chain  # every bundled arm is such a chain
    rng = np.random.default_rng(11)
    worst = {True: 0.0, False: 0.0}
    for _ in range(50):
        q, dq, u = rng.uniform(r.q_lower, r.q_upper), 2 * rng.normal(size=r.nq), 20 * rng.normal(size=r.nq)
        ddq_ref = pin.aba(r.model, r.data, q, dq, u)
        g_ref = pin.computeGeneralizedGravity(r.model, r.data, q)
        for chain in (True, False):
            g, ddq = eng.tick_dynamics(q, dq, u, chain)
            worst[chain] = max(worst[chain], np.abs(ddq - ddq_ref).max() / np.abs(ddq_ref).max(),
                               np.abs(g - g_ref).max() / np.abs(g_ref).max())
    # (measured: 1.4e-15 on iiwa14, up to 1.6e-13 where a light wrist without armature makes
    # M badly conditioned, for either world-convention path alike)
    assert worst[True] <= 1e-12 and worst[False] <= 1e-12, worst


@needs_native
def test_an_arm_with_an_unaligned_axis_takes_pinocchio_s_passes(tmp_path):
    """A joint about a tilted axis is not an RX/RY/RZ joint: the tick then runs Pinocchio's
    world-convention passes, which still agree with pinocchio.aba; the written-out chain
    refuses the arm in one sentence."""
    from kuka_core.robot import load_urdf

    src = (Path(native.__file__).parents[1] / "models" / "iiwa14-course.urdf").read_text()
    urdf = tmp_path / "tilted.urdf"
    urdf.write_text(src.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0.6 0.8"/>', 1))
    r = load_urdf(urdf, "ee", with_visuals=False)
    assert r.model.joints[1].shortname() == "JointModelRevoluteUnaligned"
    eng = native.make_engine(r)
    assert not eng.chain
    rng = np.random.default_rng(5)
    q, dq, u = rng.uniform(r.q_lower, r.q_upper), rng.normal(size=r.nq), 10 * rng.normal(size=r.nq)
    g, ddq = eng.tick_dynamics(q, dq, u, False)
    ddq_ref = pin.aba(r.model, r.data, q, dq, u)
    assert np.abs(ddq - ddq_ref).max() <= 1e-12 * np.abs(ddq_ref).max()
    assert np.abs(g - pin.computeGeneralizedGravity(r.model, r.data, q)).max() <= 1e-12 * np.abs(g).max()
    with pytest.raises(ValueError, match="not a chain of RX/RY/RZ joints"):
        eng.tick_dynamics(q, dq, u, True)
