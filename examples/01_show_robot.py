"""Show the arm in the browser with the two course goals, sweeping joint 2.

    python examples/01_show_robot.py [PORT] [--robot panda] [--seconds S]

Then open http://127.0.0.1:PORT (default 8081). Drag a goal: its new position is printed.
Runs until Ctrl-C, or S seconds (wall time), then prints what it showed and exits 0.
"""

from __future__ import annotations

import argparse
import contextlib
import time

import numpy as np
import viser
from kuka_lab_app.scene import RobotScene
from kuka_lab_app.theme import GOAL_COLORS, apply_theme
from kuka_lab_app.world import set_initial_camera

from kuka_core.robot import load_robot


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("port", nargs="?", type=int, default=8081)
    parser.add_argument("--robot", default="iiwa14")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--seconds", type=float, default=float("inf"), help="stop after this many seconds")
    args = parser.parse_args()
    if not args.seconds > 0:
        parser.error(f"--seconds must be a positive number of seconds, got {args.seconds}")

    robot = load_robot(args.robot)
    server = viser.ViserServer(host=args.host, port=args.port, verbose=False)
    apply_theme(server)
    set_initial_camera(server, position=(1.8, 1.4, 1.2), look_at=(0.2, 0.1, 0.6))
    view = RobotScene(server, robot)

    for name, position, color in (("goal 1", (0.7, 0.2, 0.7), GOAL_COLORS[0]),
                                  ("goal 2", (0.3, 0.5, 0.9), GOAL_COLORS[1])):
        goal = view.add_goal(name, position, color)
        goal.on_move(lambda p, name=name: print(f"{name} → {np.round(p, 3).tolist()}"), final_only=True)

    print(f"{robot.name} at http://{args.host}:{args.port}  (Ctrl-C to stop)", flush=True)
    q = robot.home()
    t0 = time.perf_counter()
    with contextlib.suppress(KeyboardInterrupt):
        while (t := time.perf_counter() - t0) < args.seconds:
            q[1] = 0.6 * np.sin(0.5 * t)  # joint 2 (the shoulder), slow ±0.6 rad sweep
            view.set_q(q)
            view.trail.append(robot.ee_position(q))
            time.sleep(1 / 30)
    x = view.trail.points[:, 0]
    print(f"showed {robot.name} with {', '.join(view.goals)}; trail {len(x)} points, ee x {x.min():.3f} … {x.max():.3f} m")
    server.stop()


if __name__ == "__main__":
    main()
