"""replay.html: a recorded run's motion in 3D, one self-contained file that plays in any
browser offline (no network request, no Python), with viser's own play/pause, speed and
scrub bar.

It is not a hand-written viewer: the scene is built with the dashboard's own code (the
arm's meshes from `kuka_lab_app.scene.RobotScene`, the world, the trail) on a private viser
server bound to 127.0.0.1 on a free port, recorded with viser's scene serializer
(`ViserServer.get_scene_serializer()`, one `insert_sleep` per frame), and written out by
`StateSerializer.as_html()`, which embeds viser's client and the recording (zstd,
base64). No browser is involved and no client ever connects.

The log (1 kHz) is decimated to `FPS` frames per second of simulated time — what a
display shows — each frame moving the joint frames, the desired point, the growing
end-effector trail, and (when the run had them) the goals moving and the push arrow.
The 12 s course task is ~360 frames; the file is ~2 MB, most of it viser's client and
the arm's meshes (`bench/bench_replay.py` measures size and build time).

viser and the dashboard package are imported inside `replay_html` only: `kuka_core`
imports no viser at import time.
"""

from __future__ import annotations

import contextlib
import html
from collections.abc import Iterator
from typing import Any

import numpy as np

from .log import Log
from .robot import load_robot
from .scenario import Scenario
from .timeline import forces, goal_positions

FPS = 30.0  # frames per second of simulated time [Hz]
GOAL_RADIUS_M = 0.03


def replay_frames(t: np.ndarray, fps: float = FPS) -> np.ndarray:
    """Indices of the log rows shown: the first row at or after each k/fps [s] of
    simulated time, plus the last row (so the replay ends where the run ended)."""
    t = np.asarray(t, dtype=float)
    if len(t) == 0:
        return np.zeros(0, dtype=int)
    wanted = np.arange(0.0, float(t[-1]), 1.0 / fps)
    idx = np.minimum(np.searchsorted(t, wanted - 1e-9), len(t) - 1)
    return np.unique(np.r_[idx, len(t) - 1])


@contextlib.contextmanager
def _quiet_viser() -> Iterator[None]:
    """Silence viser's banner and "Server stopped" line (printed with rich's global
    console, to stdout, where `kuka-lab run --json` writes its JSON)."""
    import rich

    console = rich.get_console()
    was = console.quiet
    console.quiet = True
    try:
        yield
    finally:
        console.quiet = was


def replay_html(scenario: Scenario, log: Log, title: str = "", fps: float = FPS) -> str:
    """The replay page of a run: `scenario` (its robot, goals and events) and its `log`.

    Frames: the log rows of `replay_frames(t, fps)`, spaced by their simulated time, so
    1× plays in real time and the scrub bar reads simulated seconds.
    """
    import viser
    from kuka_lab_app import theme
    from kuka_lab_app.markers import ForceArrow, PointMarker, Trail
    from kuka_lab_app.scene import RobotScene
    from kuka_lab_app.world import set_initial_camera

    robot = load_robot(scenario.robot, with_visuals=True, rotor_inertia=False)
    t, q, x, x_des = (log.column(k) for k in ("t", "q", "x", "x_des"))
    frames = replay_frames(t, fps)
    goal_moves = goal_positions(scenario, t)
    pushes = forces(scenario, t)
    with _quiet_viser():
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        theme.apply_theme(server)
        set_initial_camera(server)
        view = RobotScene(server, robot)
        scene = server.scene
        # The whole run's path stays drawn (the dashboard's trail keeps the last 300 points).
        view.trail.remove()
        view.trail = Trail(scene, "/trail", max_points=max(len(frames), 2), min_spacing=0.0)
        goals = _GoalMarkers(scene, PointMarker, theme.GOAL_COLORS)
        goals.set(goal_moves[0][1])
        force = ForceArrow(scene, "/force")
        if len(frames):
            view.set_q(q[frames[0]])
        serializer = server.get_scene_serializer()
        next_goal, next_push, push = 1, 0, np.zeros(3)
        for i, k in enumerate(frames):
            tk = float(t[k])
            while next_goal < len(goal_moves) and goal_moves[next_goal][0] <= tk + 1e-12:
                goals.set(goal_moves[next_goal][1])
                next_goal += 1
            while next_push < len(pushes) and pushes[next_push][0] <= tk + 1e-12:
                push = pushes[next_push][1]
                next_push += 1
            with server.atomic():
                view.set_q(q[k])
                view.trail.append(x[k])
                view.set_desired(x_des[k])
                force.set(x[k], push if np.any(push != 0) else None)
            if i + 1 < len(frames):
                serializer.insert_sleep(float(t[frames[i + 1]] - tk))
        page = serializer.as_html()
    finally:
        with _quiet_viser():
            server.stop()
    if title:  # the browser tab says which run this is
        page = page.replace("<title>Viser</title>", f"<title>{html.escape(title)}</title>", 1)
    return page


class _GoalMarkers:
    """The goals as coloured spheres with their number beside them (no gizmos: nothing to drag)."""

    def __init__(self, scene: Any, marker_type: Any, colors: tuple[tuple[int, int, int], ...]) -> None:
        self._scene, self._marker_type, self._colors = scene, marker_type, colors
        self._markers: list[Any] = []
        self._labels: list[Any] = []

    def set(self, goals: np.ndarray) -> None:
        """Show `goals` (K, 3) [m]: move the markers, add or hide the ones that changed count."""
        for k, g in enumerate(np.asarray(goals, dtype=float)):
            if k == len(self._markers):
                color = self._colors[k % len(self._colors)]
                self._markers.append(self._marker_type(self._scene, f"/goals/goal_{k + 1}", radius=GOAL_RADIUS_M,
                                                       color=color, opacity=0.85))
                self._labels.append(self._scene.add_label(f"/goals/goal_{k + 1}_label", text=f"goal {k + 1}",
                                                          position=(0.0, 0.0, 0.0)))
            self._markers[k].set(g)
            self._labels[k].position = g + np.array([0.0, 0.0, 2.0 * GOAL_RADIUS_M])
            self._labels[k].visible = True
        for k in range(len(goals), len(self._markers)):
            self._markers[k].set(None)
            self._labels[k].visible = False


__all__ = ["FPS", "replay_frames", "replay_html"]
