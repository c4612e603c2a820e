"""The dashboard's scene objects on a real viser server (no browser): what each one shows,
hides, clamps and keeps. The browser side is in tests/e2e."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pytest
import viser
from kuka_lab_app.goal_handle import GoalHandle
from kuka_lab_app.markers import ForceArrow, PointMarker, Trail, dash_segments
from kuka_lab_app.push_handle import push_offset
from kuka_lab_app.sanitize import finite_point, node_name
from kuka_lab_app.scene import RobotScene
from kuka_lab_app.world import clamp_to_box, set_initial_camera, workspace_box

from kuka_core.robot import Robot, load_robot


@pytest.fixture(scope="module")
def server() -> Iterator[viser.ViserServer]:
    srv = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    yield srv
    srv.stop()


@pytest.fixture(scope="module")
def iiwa() -> Robot:
    return load_robot("iiwa14")


def test_finite_point_drops_missing_wrong_size_and_non_finite_points() -> None:
    assert finite_point(None) is None
    assert finite_point((1.0, 2.0)) is None
    assert finite_point((1.0, np.nan, 0.0)) is None
    assert finite_point((1.0, np.inf, 0.0)) is None
    np.testing.assert_array_equal(finite_point([[1, 2, 3]]), [1.0, 2.0, 3.0])


def test_node_name_keeps_a_link_one_node_of_the_scene_tree() -> None:
    assert node_name("iiwa_link_1") == "iiwa_link_1"
    assert node_name("a/b c") == "a_b_c"
    assert node_name("") == "unnamed"


def test_workspace_box_is_the_iiwa_reach_from_the_shoulder_plus_the_margin(iiwa: Robot) -> None:
    # Shoulder (joint 2) at z = 0.1575 + 0.2025; reach = the joint-to-joint lengths from there to the ee.
    reach = 0.2045 + 0.2155 + 0.1845 + 0.2155 + 0.081 + 0.04
    (x_lo, x_hi), (y_lo, y_hi), (z_lo, z_hi) = workspace_box(iiwa, margin=0.2)
    assert (x_lo, x_hi) == pytest.approx((-reach - 0.2, reach + 0.2), abs=1e-9)
    assert (y_lo, y_hi) == pytest.approx((-reach - 0.2, reach + 0.2), abs=1e-9)
    assert (z_lo, z_hi) == pytest.approx((0.0, 0.36 + reach + 0.2), abs=1e-9)


def test_clamp_to_box_moves_a_point_onto_the_nearest_face_and_leaves_inside_points() -> None:
    box = ((-1.0, 1.0), (-1.0, 1.0), (0.0, 2.0))
    np.testing.assert_array_equal(clamp_to_box((3.0, 0.5, -1.0), box), [1.0, 0.5, 0.0])
    np.testing.assert_array_equal(clamp_to_box((0.1, 0.2, 0.3), box), [0.1, 0.2, 0.3])


def test_initial_camera_takes_the_given_pose_and_field_of_view(server: viser.ViserServer) -> None:
    set_initial_camera(server, position=np.array([2.0, 1.0, 1.5]), look_at=(0.0, 0.0, 0.5), fov_deg=60.0)
    assert tuple(server.initial_camera.position) == (2.0, 1.0, 1.5)
    assert tuple(server.initial_camera.look_at) == (0.0, 0.0, 0.5)
    assert server.initial_camera.fov == pytest.approx(np.pi / 3)


def test_push_offset_goes_up_unless_a_goal_is_there_then_the_first_clear_side() -> None:
    ee = np.array([0.5, 0.0, 0.8])
    np.testing.assert_allclose(push_offset(ee, []), [0.0, 0.0, 0.2])
    np.testing.assert_allclose(push_offset(ee, [ee + (0.0, 0.0, 0.2)]), [0.0, 0.2, 0.0])


def test_push_offset_with_no_clear_side_picks_the_one_farthest_from_the_nearest_goal() -> None:
    ee = np.zeros(3)
    goals = [ee + 0.2 * np.array(d) for d in ((0, 0, 1), (0, 1, 0), (0, -1, 0), (1, 0, 0), (-1, 0, 0))]
    goals.append(np.array([0.0, 0.1, -0.2]))  # near "down" too, but 0.1 m off it: down is the farthest
    np.testing.assert_allclose(push_offset(ee, goals), [0.0, 0.0, -0.2])


def test_dashes_are_one_per_2_cm_each_a_fill_of_its_period_and_capped_in_number() -> None:
    segs = dash_segments(np.zeros(3), np.array([0.1, 0.0, 0.0]), fill=0.5, max_dashes=40)
    assert segs.shape == (5, 2, 3) and segs.dtype == np.float32
    np.testing.assert_allclose(segs[:, :, 0], [[0.0, 0.01], [0.02, 0.03], [0.04, 0.05], [0.06, 0.07], [0.08, 0.09]],
                               atol=1e-7)
    assert len(dash_segments(np.zeros(3), np.array([0.0, 0.0, 5.0]), fill=0.5, max_dashes=40)) == 40
    assert len(dash_segments(np.zeros(3), np.zeros(3), fill=0.5, max_dashes=40)) == 1


def test_trail_skips_close_and_non_finite_points_and_keeps_the_newest(server: viser.ViserServer) -> None:
    trail = Trail(server.scene, "/test/trail", max_points=3, min_spacing=0.01)
    trail.append((0.0, 0.0, 0.0))
    trail.append((0.005, 0.0, 0.0))  # closer than min_spacing
    trail.append((np.nan, 0.0, 0.0))
    assert len(trail.points) == 1
    for x in (0.1, 0.2, 0.3):
        trail.append((x, 0.0, 0.0))
    np.testing.assert_allclose(trail.points[:, 0], [0.1, 0.2, 0.3])
    trail.clear()
    assert len(trail.points) == 0
    trail.remove()


def test_trail_needs_two_points_to_draw_a_segment(server: viser.ViserServer) -> None:
    with pytest.raises(ValueError, match="max_points >= 2"):
        Trail(server.scene, "/test/trail1", max_points=1)


def test_force_arrow_length_is_proportional_then_capped_and_a_tiny_force_hides_it(server: viser.ViserServer) -> None:
    arrow = ForceArrow(server.scene, "/test/force", metres_per_newton=0.01, max_length=0.5)
    arrow.set((0.0, 0.0, 1.0), (20.0, 0.0, 0.0))
    np.testing.assert_allclose(arrow._handle.points[0], [[0.0, 0.0, 1.0], [0.2, 0.0, 1.0]], atol=1e-6)
    arrow.set((0.0, 0.0, 1.0), (0.0, -100.0, 0.0))
    np.testing.assert_allclose(arrow._handle.points[0][1], [0.0, -0.5, 1.0], atol=1e-6)
    assert arrow._handle.visible
    arrow.set((0.0, 0.0, 1.0), (0.05, 0.0, 0.0))  # 0.5 mm long
    assert not arrow._handle.visible
    arrow.set((0.0, 0.0, 1.0), (np.nan, 0.0, 0.0))
    assert not arrow._handle.visible
    arrow.remove()


def test_point_marker_hides_for_a_non_finite_point(server: viser.ViserServer) -> None:
    marker = PointMarker(server.scene, "/test/marker")
    marker.set((0.1, 0.2, 0.3))
    assert marker._handle.visible
    np.testing.assert_allclose(marker._handle.position, [0.1, 0.2, 0.3])
    marker.set((0.1, np.nan, 0.3))
    assert not marker._handle.visible
    marker.remove()


def test_goal_says_unreachable_by_shape_and_label_and_recovers(server: viser.ViserServer) -> None:
    goal = GoalHandle(server.scene, "goal 1", (0.8, 0.0, 0.5), (255, 92, 170))
    goal.set_reachable(False, (0.6, 0.0, 0.5))
    assert (goal.reachable, goal.marker_shape) == (False, "diamond")
    assert goal.label_text == "goal 1 · unreachable (200 mm out)"
    goal.set_reachable(False)  # no closest point known
    assert goal.label_text == "goal 1 · unreachable"
    goal.set_reachable(True)
    assert (goal.reachable, goal.marker_shape, goal.label_text) == (True, "sphere", "goal 1")
    goal.remove()


def test_goal_positions_from_python_are_clamped_to_its_box_and_nan_is_ignored(server: viser.ViserServer) -> None:
    box = ((-1.0, 1.0), (-1.0, 1.0), (0.0, 1.5))
    goal = GoalHandle(server.scene, "g", (5.0, 0.0, 0.5), (255, 200, 30), limits=box)
    np.testing.assert_allclose(goal.position, [1.0, 0.0, 0.5])
    goal.position = (0.2, 0.3, -2.0)
    np.testing.assert_allclose(goal.position, [0.2, 0.3, 0.0])
    goal.position = (np.nan, 0.0, 0.0)
    np.testing.assert_allclose(goal.position, [0.2, 0.3, 0.0])
    goal.remove()
    with pytest.raises(ValueError, match="finite 3D position"):
        GoalHandle(server.scene, "bad", (np.nan, 0.0, 0.0), (0, 0, 0))


def test_robot_scene_refuses_a_wrong_size_or_non_finite_q_and_keeps_the_last_pose(
        server: viser.ViserServer, iiwa: Robot) -> None:
    scene = RobotScene(server, iiwa, root="/test_robot", environment=False)
    q = np.linspace(-0.5, 0.5, 7)
    assert scene.set_q(q)
    assert not scene.set_q(np.zeros(6))
    assert not scene.set_q(np.full(7, np.nan))
    np.testing.assert_array_equal(scene.q, q)
    scene.remove()


def test_robot_switch_keeps_the_goals_and_moves_them_into_the_new_arms_box(
        server: viser.ViserServer, iiwa: Robot) -> None:
    scene = RobotScene(server, load_robot("panda"), root="/test_switch", environment=False)
    goal = scene.add_goal("far", (1.25, 0.0, 0.5))  # inside the panda's box (±1.29 m), outside the iiwa's (±1.141)
    np.testing.assert_allclose(goal.position, [1.25, 0.0, 0.5])
    scene.set_robot(iiwa)
    assert scene.robot.name == iiwa.name and list(scene.goals) == ["far"]
    assert goal.limits == scene.workspace == workspace_box(iiwa)
    np.testing.assert_allclose(goal.position, [0.941 + 0.2, 0.0, 0.5], atol=1e-9)
    scene.remove()
