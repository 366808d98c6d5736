"""The reference for the QP controllers' accuracy: a plain mink pipeline on the real landmarks.

The real landmarks go through qpretarget's pre-processing (filter, Umeyama, scaling); from
there on it is mink as a mink user writes it: world-frame position tasks on the five
fingertips (cost 1) and DIPs (cost 0.1), each placed at the palm's home pose, a posture task
(cost 1e-3), ``mink.ConfigurationLimit``, and ``mink.solve_ik`` with mink's default damping,
a few iterations per frame. The wrist is free, so it helps the fingertips. It prints the
mean fingertip and DIP errors after each frame, the measure of ``qpretarget bench``.

Usage (from a checkout with ../shared beside it):
    python examples/plain_mink_pipeline.py [--iterations 5] [--frames N] [--solver daqp]
"""

from __future__ import annotations

import argparse
import sys

import mink
import numpy as np

from qpretarget.apps.bench_stream import record_stream
from qpretarget.apps.shared import LANDMARKS, MENAGERIE_HAND, find_shared
from qpretarget.keypoints import DIP_POINTS, FINGERS, TIP_POINTS
from qpretarget.tasks import DipTask, FingertipTask


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=5, help="solve_ik calls per frame")
    parser.add_argument("--frames", type=int, default=None, help="only the first N frames")
    parser.add_argument("--solver", default="daqp")
    parser.add_argument("--headless", action="store_true", help="accepted for symmetry")
    args = parser.parse_args()

    shared = find_shared(holding=MENAGERIE_HAND)
    if shared is None or not (shared / LANDMARKS).is_file():
        print("needs ../shared (the real landmarks and the Menagerie Shadow Hand); "
              "set QPRETARGET_SHARED to its path")
        return 0
    stream = record_stream(str(shared / MENAGERIE_HAND), frames=args.frames, shared=shared)
    robot = stream.robot
    configuration = mink.Configuration(robot.model, robot.initial_q())
    home_position, home_rotation = robot.home_hand_pose()
    tips = [FingertipTask(robot, finger, cost=1.0, frame="world") for finger in FINGERS]
    dips = [DipTask(robot, finger, cost=0.1, frame="world") for finger in FINGERS]
    posture = mink.PostureTask(robot.model, cost=1e-3)
    posture.set_target(robot.initial_q())
    limits = [mink.ConfigurationLimit(robot.model)]
    dt = 1.0 / (stream.rate * args.iterations)
    q = robot.initial_q()
    reached = []
    for targets in stream.targets:
        world = home_position + targets.hand_points @ home_rotation.T
        for task in tips + dips:
            task.set_target(world[task.keypoint])
        for _ in range(args.iterations):
            configuration.update(q)
            velocity = mink.solve_ik(configuration, tips + dips + [posture], dt, args.solver,
                                     limits=limits)
            q = configuration.integrate(velocity, dt)
        reached.append(q)
    points = robot.home_frame_keypoints(np.array(reached))
    errors = np.linalg.norm(points - stream.hand_points, axis=-1) * 1e3
    print(f"plain mink.solve_ik ({args.solver}, {args.iterations} per frame, wrist free) on "
          f"{len(stream)} frames: fingertips {errors[:, list(TIP_POINTS)].mean():.3f} mm, "
          f"DIPs {errors[:, list(DIP_POINTS)].mean():.3f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
