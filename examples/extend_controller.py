"""Your own mink task and limit in a QP controller, and a limit added while it runs.

Three runs on the built-in hand, each stepping toward finger targets that only a turn of
the wrist reaches (the targets in the world frame, so the wrist helps the fingertips):

1. a posture task of yours on the wrist's joints (``extra_tasks``) keeps the wrist still,
   at the top level of ``qp-hierarchy`` or with its cost in ``qp-weighted``;
2. a ``mink.VelocityLimit`` of yours (``extra_limits``) holds one finger joint's speed;
3. the same limit appended to ``controller.limits`` after 100 steps holds from the next,
   when the hand is sent back to rest.

Usage: python examples/extend_controller.py [--controller qp-weighted|qp-hierarchy]
(``--headless`` is accepted, as by every example; nothing here opens a window).
"""

from __future__ import annotations

import argparse

import mink
import numpy as np

from qpretarget.control import make_controller
from qpretarget.models import load_model
from qpretarget.targets import Targets

DT = 0.01


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--controller", default="qp-hierarchy",
                        choices=["qp-weighted", "qp-hierarchy"])
    parser.add_argument("--headless", action="store_true", help="(nothing to show)")
    args = parser.parse_args()
    robot = load_model("shadow_hand")
    rest = robot.initial_q()
    bent = rest.copy()
    for dofs in robot.finger_qpos.values():
        bent[dofs] += 0.25
    # Bent fingers, 3 cm sideways: the fingers alone cannot get there.
    targets = Targets(robot.hand_frame_keypoints(np.clip(bent, robot.lower, robot.upper))
                      + [0.03, 0.0, 0.0])

    back = Targets(robot.hand_frame_keypoints(rest))

    def run(controller, steps: int, q=rest, goal=targets):
        speeds = []
        for _ in range(steps):
            q_next = controller.step(q, goal, DT)
            speeds.append(np.abs(q_next - q) / DT)
            q = q_next
        return q, np.max(speeds, axis=0)

    # 1. A posture task of yours holding the wrist.
    cost = np.zeros(robot.model.nv)
    cost[robot.arm_dofs] = 10.0
    wrist = mink.PostureTask(robot.model, cost=cost)
    wrist.set_target(rest)
    extra = [(0, wrist)] if args.controller == "qp-hierarchy" else [wrist]
    q_free, _ = run(make_controller(args.controller, robot, point_frame="world"), 60)
    q_held, _ = run(make_controller(args.controller, robot, point_frame="world",
                                    extra_tasks=extra), 60)
    moved = {name: float(np.abs(q[robot.arm_dofs] - rest[robot.arm_dofs]).max())
             for name, q in (("without", q_free), ("with", q_held))}
    print(f"{args.controller}: the wrist turns {moved['without']:.3f} rad without your "
          f"posture task, {moved['with']:.5f} rad with it")

    # 2. A velocity limit of yours on one finger joint.
    joint, bound = "FFJ3", 0.05
    dof = int(robot.model.joint(joint).dofadr[0])
    _, free_speed = run(make_controller(args.controller, robot), 30)
    limit = mink.VelocityLimit(robot.model, {joint: bound})
    _, held_speed = run(make_controller(args.controller, robot, extra_limits=[limit]), 30)
    print(f"{joint} peaks at {free_speed[dof]:.2f} rad/s without your {bound} rad/s limit, "
          f"{held_speed[dof]:.4f} rad/s with it")

    # 3. The limit appended after 100 steps, then the hand sent back to rest.
    controller = make_controller(args.controller, robot)
    q, before = run(controller, 100)
    _, unlimited = run(make_controller(args.controller, robot), 30, q, back)
    controller.limits.append(mink.VelocityLimit(robot.model, {joint: bound}))
    _, after = run(controller, 30, q, back)
    print(f"appended after 100 steps: {joint} goes back at most {after[dof]:.4f} rad/s "
          f"from the next step ({unlimited[dof]:.2f} rad/s without it)")


if __name__ == "__main__":
    main()
