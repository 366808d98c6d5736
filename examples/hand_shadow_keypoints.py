"""Retarget a keypoint file (or a built-in synthetic stream) onto the Shadow hand, frame by frame.

Usage:
    python examples/hand_shadow_keypoints.py [INPUT.npz] [--controller qp-weighted] [--headless]

Without INPUT it makes a 5 s synthetic "slow" trajectory at 30 Hz. The loop is what a live
system runs: one ``update`` per HPE frame, control steps at 100 Hz in between. Without
``--headless`` it opens MuJoCo's passive viewer (needs a display).
"""

from __future__ import annotations

import argparse

import numpy as np

from qpretarget import Retargeter
from qpretarget.io import read_keypoints
from qpretarget.synth import sample_hpe, slow_trajectory


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("input", nargs="?", help="keypoint file (see qpretarget retarget)")
    parser.add_argument("--controller", default="qp-weighted",
                        help="qp-weighted (the default everywhere), or the paper's baseline "
                        "clik-prioritized, ...")
    parser.add_argument("--headless", action="store_true", help="no viewer")
    args = parser.parse_args()

    if args.input:
        sequence = read_keypoints(args.input)
        hpe_t, frames = sequence.t, sequence.keypoints
    else:
        hpe_t, frames = sample_hpe(slow_trajectory(duration=5.0), rate=30.0, noise_std=0.001)
    retargeter = Retargeter("shadow_hand", controller=args.controller, control_rate=100.0)

    viewer = data = None
    if not args.headless:
        import mujoco
        import mujoco.viewer

        data = mujoco.MjData(retargeter.robot.model)
        viewer = mujoco.viewer.launch_passive(retargeter.robot.model, data)

    steps_per_frame = max(1, round(retargeter.control_rate * float(np.median(np.diff(hpe_t)))))
    tip_errors = []
    for frame in frames:
        retargeter.update(frame)
        for _ in range(steps_per_frame):
            q = retargeter.step()
        if retargeter.targets is not None:
            robot = retargeter.robot
            reached = robot.hand_frame_keypoints(q)
            tips = [4, 8, 12, 16, 20]
            tip_errors.append(np.linalg.norm(reached[tips] - retargeter.targets.hand_points[tips],
                                              axis=1).mean())
        if viewer is not None:
            data.qpos[:] = q
            mujoco.mj_forward(retargeter.robot.model, data)
            viewer.sync()
    print(f"{len(frames)} frames, {args.controller}: mean fingertip error "
          f"{np.mean(tip_errors) * 1e3:.2f} mm at frame time")


if __name__ == "__main__":
    main()
