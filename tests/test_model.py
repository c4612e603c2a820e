"""The iiwa14 model: Drake's current inertias, the motors' rotor inertia (Pinocchio's
armature) as a switch, and the controller's model kept apart from the plant.

The oracle is `tests/data/drake-iiwa14.json`: M(q) with and without rotor inertia and g(q)
at 12 poses, evaluated by pydrake's MultibodyPlant from Drake's own iiwa14 file (release
1.27) — figures nobody in this project computed.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Literal

import msgspec
import numpy as np
import pytest

from kuka_core import Runner, Scenario, ScenarioError, make_event, native
from kuka_core.controllers.defaults import ROBOT_DEFAULT_GAINS
from kuka_core.robot import IIWA14_ARMATURE, MODELS_DIR, RotorInertiaError, load_robot
from kuka_core.session import VERSION, parse_session, session_bytes

DRAKE = json.loads((Path(__file__).parent / "data" / "drake-iiwa14.json").read_text())
SAMPLES = DRAKE["samples"]
COURSE_GAINS = {"pd": {"P": 100.0, "D": 2.0}}


# -- the figures ---------------------------------------------------------------------------

@pytest.mark.parametrize("rotor", [True, False], ids=["rotor-inertia", "links-only"])
def test_mass_matrix_equals_drake_at_every_reference_pose(rotor):
    robot = load_robot("iiwa14", with_visuals=False, rotor_inertia=rotor)
    key = "M_with_rotor_inertia" if rotor else "M_links_only"
    assert len(SAMPLES) == 12
    for s in SAMPLES:
        np.testing.assert_allclose(robot.mass_matrix(np.array(s["q"])), np.array(s[key]), rtol=0, atol=1e-9)


def test_gravity_torque_equals_drake_at_every_reference_pose():
    robot = load_robot("iiwa14", with_visuals=False)
    for s in SAMPLES:
        np.testing.assert_allclose(robot.gravity(np.array(s["q"])), np.array(s["g"]), rtol=0, atol=1e-9)


def test_drake_reference_itself_differs_by_the_armature_on_the_diagonal_only():
    # Guards the oracle's reading: with − without = diag(I_rotor·N²), nothing off-diagonal.
    for s in SAMPLES:
        diff = np.array(s["M_with_rotor_inertia"]) - np.array(s["M_links_only"])
        np.testing.assert_allclose(diff, np.diag(IIWA14_ARMATURE), atol=1e-9)


def test_armature_is_rotor_inertia_times_gear_ratio_squared():
    np.testing.assert_allclose(IIWA14_ARMATURE, [3.38176] * 4 + [1.321] + [1.16224] * 2, rtol=1e-12)


def test_link_2_and_link_4_carry_the_july_2023_inertia_correction():
    import xml.etree.ElementTree as ET

    root = ET.parse(MODELS_DIR / "iiwa14.urdf").getroot()
    inertia = {link.get("name"): link.find("inertial/inertia").attrib for link in root.iter("link")
               if link.find("inertial") is not None}
    assert (float(inertia["link_2"]["iyy"]), float(inertia["link_2"]["izz"])) == (0.011, 0.0304)
    assert (float(inertia["link_4"]["iyy"]), float(inertia["link_4"]["izz"])) == (0.006, 0.0164)


# -- the switch ----------------------------------------------------------------------------

def test_rotor_inertia_is_on_for_iiwa14_and_off_for_the_course_arm_by_default():
    assert load_robot("iiwa14", with_visuals=False).rotor_inertia
    assert not load_robot("iiwa14-course", with_visuals=False).rotor_inertia
    course = load_robot("iiwa14-course", with_visuals=False, rotor_inertia=True)
    np.testing.assert_array_equal(course.armature, IIWA14_ARMATURE)  # the same arm's motors


def test_rotor_inertia_on_an_arm_without_rotor_data_is_refused_with_a_sentence():
    with pytest.raises(RotorInertiaError, match="'panda' has no rotor inertia data"):
        load_robot("panda", with_visuals=False, rotor_inertia=True)


def test_a_rotor_switch_event_on_an_arm_without_rotor_data_is_refused_before_simulating():
    scenario = Scenario(robot="panda", duration=0.1,
                        events=[make_event(30, "switches", {"rotor_inertia": True})])
    with pytest.raises(ScenarioError, match=r"^event at step 30 \(switches\): robot 'panda' has no rotor inertia"):
        Runner(scenario)


def test_a_switch_on_a_clone_never_leaks_into_the_original_or_a_runner_s_caller():
    robot = load_robot("iiwa14", with_visuals=False)
    q = np.array(SAMPLES[3]["q"])
    M_before = robot.mass_matrix(q)
    clone = robot.clone()
    clone.set_rotor_inertia(False)
    assert robot.rotor_inertia and not clone.rotor_inertia
    np.testing.assert_array_equal(robot.mass_matrix(q), M_before)
    runner = Runner(Scenario(robot="iiwa14", controller="pd", dt=1e-3, rotor_inertia=False, duration=0.01), robot)
    assert not runner.robot.rotor_inertia and robot.rotor_inertia
    runner.set_rotor_inertia(True)
    runner.set_rotor_inertia(False)
    np.testing.assert_array_equal(robot.mass_matrix(q), M_before)


# Gains stable on both plants (rotor-loaded and links only), so the parity is not of a
# diverging run (which amplifies rounding): the links-only defaults, the course's impedance.
STABLE_ON_BOTH = {"pd": ROBOT_DEFAULT_GAINS["iiwa14"]["pd"], "impedance": {"K": 1000.0, "d": 63.0, "D": 0.1}}


def switch_scenario(engine: Literal["auto", "native", "python"], controller: str = "computed_torque", **kw) -> Scenario:
    # computed torque uses the controller's M: it sees the switch on both sides (plant and model).
    return Scenario(robot="iiwa14", controller=controller, dt=1e-3, duration=1.0, engine=engine,
                    gains=STABLE_ON_BOTH.get(controller, {}),
                    events=[make_event(300, "switches", {"rotor_inertia": False}),
                            make_event(700, "switches", {"rotor_inertia": True})], **kw)


def test_mid_run_switch_changes_the_plant_s_acceleration_at_that_tick():
    runner = Runner(switch_scenario("python"))
    runner.advance(300)
    assert runner.robot.rotor_inertia
    runner.tick()  # the switch is applied at the start of tick 300
    assert not runner.robot.rotor_inertia and not runner.sim.robot.rotor_inertia
    links = load_robot("iiwa14", with_visuals=False, rotor_inertia=False)
    q, dq = runner.log.column("q")[300], runner.log.column("dq")[300]
    tau = runner.log.column("tau")[300] - links.damping * 0  # joint damping is off
    import pinocchio as pin

    ddq_links = pin.aba(links.model, links.data, q, dq, tau)
    np.testing.assert_allclose(runner.sim.ddq, ddq_links, rtol=1e-12, atol=1e-12)


@pytest.mark.skipif(not native.available(), reason="native engine not built")
@pytest.mark.parametrize("controller", ["pd", "computed_torque", "osc", "impedance"])
def test_native_and_python_agree_with_the_rotor_switch_flipped_mid_run(controller):
    a = Runner(switch_scenario("python", controller)).run()
    b = Runner(switch_scenario("native", controller)).run()
    assert a.runner.engine == "python" and b.runner.engine == "native"
    for k in ("q", "dq", "tau"):
        np.testing.assert_allclose(a.log.column(k), b.log.column(k), rtol=0, atol=1e-9, err_msg=k)


def test_session_records_the_model_and_replays_the_switched_run_bit_for_bit():
    runner = Runner(switch_scenario("auto"))
    result = runner.run()
    raw = msgspec.json.decode(session_bytes(runner))
    assert raw["version"] == VERSION
    assert raw["resolved"]["rotor_inertia"] is True
    assert raw["resolved"]["armature"] == list(IIWA14_ARMATURE)
    again = Runner(parse_session(raw).replay_scenario()).run()
    np.testing.assert_array_equal(result.log.column("q"), again.log.column("q"))


def test_a_version_2_session_replays_links_only():
    runner = Runner(Scenario(robot="iiwa14", controller="pd", dt=1e-3, duration=0.05))
    raw = msgspec.json.decode(session_bytes(runner))
    raw["version"] = 2
    for key in ("rotor_inertia", "armature"):
        del raw["resolved"][key]
    for key in ("rotor_inertia", "armature", "controller_model"):
        del raw["scenario"][key]
    session = parse_session(raw)
    assert Runner(session.replay_scenario()).rotor_inertia is False
    assert any("link 2/4" in n for n in session.version_notes())


# -- the controller's model apart from the plant ------------------------------------------

def test_controller_model_links_only_keeps_the_plant_s_rotor_inertia():
    runner = Runner(Scenario(robot="iiwa14", controller="computed_torque", dt=1e-3, duration=0.01,
                             controller_model="links_only"))
    assert runner.robot.rotor_inertia and not runner.controller.robot.rotor_inertia
    runner.set_rotor_inertia(False)
    runner.set_rotor_inertia(True)
    assert not runner.controller.robot.rotor_inertia  # a fixed model does not follow the plant


def test_computed_torque_with_a_links_only_model_tracks_worse_than_with_the_true_model():
    def rms(model: Literal["plant", "links_only", "course"]) -> float:
        sc = Scenario(robot="iiwa14", controller="computed_torque", dt=1e-3, controller_model=model)
        return Runner(sc).run().metrics["rms_error_m"]

    true, links = rms("plant"), rms("links_only")
    assert true < 1e-4  # 0.006 mm with the model right
    assert links > 10 * true  # the missing 3.4 kg·m² per joint is a large model error


@pytest.mark.skipif(not native.available(), reason="native engine not built")
@pytest.mark.parametrize("model", ["links_only", "course"])
def test_native_and_python_agree_with_a_mismatched_controller_model(model):
    runs = [Runner(Scenario(robot="iiwa14", controller="osc", dt=1e-3, duration=2.0, engine=e,
                            controller_model=model)).run() for e in ("python", "native")]
    for k in ("q", "tau"):
        np.testing.assert_allclose(runs[0].log.column(k), runs[1].log.column(k), rtol=0, atol=1e-9, err_msg=k)


def test_course_controller_model_is_refused_on_another_arm():
    with pytest.raises(ValueError, match="controller_model 'course' needs an iiwa14 arm"):
        Scenario(robot="panda", controller="pd", controller_model="course").validate()


# -- defaults on the rotor-loaded arm --------------------------------------------------------

@pytest.mark.parametrize("controller", ["pd", "rrc", "impedance", "computed_torque", "osc"])
def test_every_default_controller_reaches_both_goals_within_1_mm_with_margin_below_0_7(controller):
    result = Runner(Scenario(robot="iiwa14", controller=controller, dt=1e-3)).run()
    m = result.metrics
    assert not result.diverged
    assert max(m["error_at_goal_m"]) < 1e-3, m["error_at_goal_m"]
    assert m["max_stability_margin"] <= 0.7


def test_course_gains_are_stable_with_rotor_inertia_and_diverge_links_only():
    cli = [sys.executable, "-m", "kuka_core.cli", "run", "--robot", "iiwa14", "--controller", "pd",
           "--gains", json.dumps(COURSE_GAINS["pd"]), "--dt", "0.001", "--json"]
    on = subprocess.run(cli, capture_output=True, text=True, check=False)
    off = subprocess.run(cli + ["--no-rotor-inertia"], capture_output=True, text=True, check=False)
    assert on.returncode == 0, on.stderr
    assert off.returncode == 3, off.stderr
    assert json.loads(on.stdout)["model"]["rotor_inertia"] is True
    assert json.loads(off.stdout)["diverged"] is True
