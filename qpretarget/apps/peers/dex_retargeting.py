"""Adapter for dex-retargeting 0.5.0 (position and vector methods) on our Shadow Hand targets.

The benchmark records once the targets our own pipeline (filter, Umeyama, per-finger
scaling) makes from the human keypoints: ``hand_points`` (N, 21, 3), in the frame of the
robot's palm body [m]. This module feeds exactly those points to dex-retargeting and
measures its output with our model and our metrics.

Decisions, each measured or read from dex-retargeting's source:

* **Frames.** dex-retargeting works in the root frame of dex-urdf's Shadow Hand URDF. Its
  ``palm`` link and the Menagerie body ``rh_palm`` are the same frame (both come from
  Shadow's sr_description): at equal joint angles the 21 keypoint points of the two models
  agree within 0.1 mm in the palm frame with the identity transform
  (:func:`frame_residual_mm`). Targets go into the URDF root frame through the URDF's own
  forward kinematics of ``palm`` at the (fixed) wrist angles.
* **Joints.** dex names are ours without the ``rh_`` prefix (``FFJ4`` is ``rh_FFJ4``),
  with the same axes and signs (the residual above is measured with no sign change). Only
  the 22 finger joints are optimised: the wrist joints (``WRJ1``, ``WRJ2``) are held at our
  initial configuration and the position config's 6-DoF dummy free joint is turned off,
  because the targets are in the palm frame and our error is measured in the palm frame,
  so a peer that moved its palm would be scored on motion the metric cannot see. Joints
  dex does not output stay at ``robot.initial_q()``.
* **Coupling.** The URDF does not couple J1 and J2 of the four fingers; Menagerie couples
  them only through fixed-tendon actuators (``rh_FFJ0`` = J1 + J2), not kinematically, so
  dex's independent J1/J2 map onto our joints one to one.
* **Scale and filter.** Our targets are already scaled to the robot, so the vector
  config's ``scaling_factor`` (1.2) is set to 1.0 (the position optimizer has none); they
  are already low-pass filtered, so dex's output filter is turned off
  (``low_pass_alpha`` 1.0, the identity). Every change is recorded in
  :attr:`PeerRun.settings`.
* **Start.** dex starts from our initial configuration (not from its joint-range
  midpoints), as our controllers do.

Example:
    >>> from qpretarget.apps.peers.dex_retargeting import DEX_RETARGETING_METHODS
    >>> "position" in DEX_RETARGETING_METHODS
    True
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ...exceptions import InvalidParameter, PeerAssetsNotFound, PeerNotInstalled
from ...keypoints import NUM_KEYPOINTS, TIP_AND_DIP_POINTS, TIP_POINTS
from ...metrics import joint_limit_violations, joint_smoothness
from ..bench import versions
from ..shared import find_shared

if TYPE_CHECKING:
    from ...models import RobotModel

#: The dex-retargeting methods this adapter runs, by the name of their ``retargeting.type``.
DEX_RETARGETING_METHODS: tuple[str, ...] = ("position", "vector")

#: The configs shipped inside the dex-retargeting wheel, per method (right Shadow Hand).
DEX_CONFIGS: dict[str, str] = {
    "position": "offline/shadow_hand_right.yml",
    "vector": "teleop/shadow_hand_right.yml",
}

#: Packages whose versions a peer run reports, beside ours.
PEER_PACKAGES = ("dex-retargeting", "torch", "pin", "nlopt")

#: The command that installs the peer (the ``peers`` extra pins the same versions).
PIP_COMMAND = "pip install dex-retargeting==0.5.0 torch==2.13.0 six"

#: Where the URDFs are, relative to the shared folder; the configs name
#: ``shadow_hand/shadow_hand_right.urdf`` relative to this.
URDF_DIR_IN_SHARED = Path("peers", "dex_urdf", "robots", "hands")
SHADOW_URDF = Path("shadow_hand", "shadow_hand_right.urdf")

#: The URDF link that is our palm body (``robot.hand_body``); identity transform, measured.
DEX_PALM_LINK = "palm"

#: Per keypoint (MediaPipe order), the dex-urdf Shadow link whose origin is that point on
#: our model (see the Menagerie keypoint map): joints' child links, and the tip frames.
DEX_KEYPOINT_LINKS: tuple[str, ...] = (
    "palm",
    "thproximal", "thmiddle", "thdistal", "thtip",
    "ffproximal", "ffmiddle", "ffdistal", "fftip",
    "mfproximal", "mfmiddle", "mfdistal", "mftip",
    "rfproximal", "rfmiddle", "rfdistal", "rftip",
    "lfproximal", "lfmiddle", "lfdistal", "lftip",
)

_TIPS = list(TIP_POINTS)
_POINTS = list(TIP_AND_DIP_POINTS)


def dex_retargeting_available() -> str | None:
    """None when dex-retargeting (and torch, six) import, else a one-line reason.

    Returns:
        None, or a reason that ends with the pip command that installs the peer.

    Example:
        >>> reason = dex_retargeting_available()
        >>> reason is None or "pip install" in reason
        True
    """
    try:
        # dex_retargeting/__init__ checks torch; its config module imports six (yourdfpy),
        # pinocchio and nlopt, so importing it proves the whole stack is there.
        import dex_retargeting.retargeting_config  # noqa: F401
        import torch  # noqa: F401
    except Exception as error:  # ImportError, or any failure inside the imports
        first_line = (str(error).strip().splitlines() or [type(error).__name__])[0]
        return f"dex-retargeting cannot be imported ({first_line}); install it: `{PIP_COMMAND}`"
    return None


def _require_dex() -> None:
    reason = dex_retargeting_available()
    if reason is not None:
        raise PeerNotInstalled("dex-retargeting", reason.split(";")[0], PIP_COMMAND)


def dex_urdf_dir(urdf_dir: str | Path | None = None) -> Path:
    """The folder the dex-retargeting configs resolve ``shadow_hand/...urdf`` against.

    Args:
        urdf_dir: A folder to use; None to look in the shared folder
            (:func:`qpretarget.apps.shared.find_shared`: ``$QPRETARGET_SHARED``, ``../shared``,
            ``shared``) under ``peers/dex_urdf/robots/hands``.

    Raises:
        PeerAssetsNotFound: No such folder holds ``shadow_hand/shadow_hand_right.urdf``.

    Example:
        >>> dex_urdf_dir().name  # doctest: +SKIP
        'hands'
    """
    candidate: Path | None
    if urdf_dir is not None:
        candidate = Path(urdf_dir)
    else:
        shared = find_shared(URDF_DIR_IN_SHARED / SHADOW_URDF)
        candidate = (shared / URDF_DIR_IN_SHARED) if shared else None
    if candidate is not None and (candidate / SHADOW_URDF).is_file():
        return candidate.resolve()
    looked = candidate or "$QPRETARGET_SHARED, ../shared, shared"
    raise PeerAssetsNotFound(
        f"The dex-urdf Shadow Hand ({SHADOW_URDF}) is not in {looked}. Set "
        "QPRETARGET_SHARED to the shared folder or pass urdf_dir=.")


def map_joint_names(dex_names: Sequence[str], our_names: Sequence[str]) -> dict[str, int]:
    """Map dex joint names to our qpos indices: equal names, or ours = ``<prefix>_<dex>``.

    Joints with no counterpart (dex's dummy free joints) are left out.

    Example:
        >>> map_joint_names(["FFJ4", "dummy_x_translation_joint"], ["rh_WRJ1", "rh_FFJ4"])
        {'FFJ4': 1}
    """
    mapping = {}
    for name in dex_names:
        matches = [i for i, ours in enumerate(our_names)
                   if ours == name or ours.endswith("_" + name)]
        if len(matches) == 1:
            mapping[name] = matches[0]
        elif len(matches) > 1:
            raise InvalidParameter(
                f"dex joint {name!r} matches several of our joints: "
                f"{[our_names[i] for i in matches]}.")
    return mapping


@dataclass
class PeerRun:
    """One peer run on a recorded target stream, measured with our model.

    Attributes:
        method: ``"dex-position"`` or ``"dex-vector"``.
        frame_time_s: (N,) wall time of each ``retarget()`` call [s]; NaN for warm-up frames.
        q: (N, nq) configurations in our model's joint order (``robot.joint_names``).
        tip_error_mm: (N,) mean over the five fingertips of |our FK of q - target| [mm].
        points_error_mm: (N,) the same over ten points: the tips and the DIPs [mm].
        violations: (frame, joint) entries of ``q`` outside our model's limits (strict).
        max_violation_rad: Largest excess over our limits [rad] (0 when none).
        urdf_violations: Entries of dex's output outside the URDF's own limits (strict).
        max_urdf_violation_rad: Largest excess over the URDF limits [rad].
        smoothness: :func:`joint_smoothness` of ``q`` over our finger joints.
        settings: Config file, the changes made to it, versions, frame residual, ...

    Example:
        >>> import numpy as np
        >>> run = PeerRun("dex-position", np.array([np.nan, 1e-3, 2e-3]), np.zeros((3, 2)),
        ...               np.ones(3), np.ones(3), 0, 0.0, 0, 0.0)
        >>> run.summary()["time_median_ms"]
        1.5
    """

    method: str
    frame_time_s: np.ndarray
    q: np.ndarray
    tip_error_mm: np.ndarray
    points_error_mm: np.ndarray
    violations: int
    max_violation_rad: float
    urdf_violations: int
    max_urdf_violation_rad: float
    smoothness: float = float("nan")
    settings: dict[str, Any] = field(default_factory=dict)

    def summary(self) -> dict[str, Any]:
        """Per-run numbers: frame-time median/p90/p99 [ms], mean errors [mm], violations.

        Example:
            >>> import numpy as np
            >>> run = PeerRun("x", np.array([1e-3]), np.zeros((1, 1)), np.ones(1),
            ...               np.ones(1), 0, 0.0, 0, 0.0)
            >>> run.summary()["tip_error_mean_mm"]
            1.0
        """
        times_ms = self.frame_time_s[np.isfinite(self.frame_time_s)] * 1e3
        median, p90, p99 = (np.percentile(times_ms, [50, 90, 99]) if times_ms.size
                            else (np.nan,) * 3)
        return {
            "method": self.method,
            "frames": int(self.q.shape[0]),
            "timed_frames": int(times_ms.size),
            "time_median_ms": float(median),
            "time_p90_ms": float(p90),
            "time_p99_ms": float(p99),
            "tip_error_mean_mm": float(np.mean(self.tip_error_mm)),
            "points_error_mean_mm": float(np.mean(self.points_error_mm)),
            "violations": self.violations,
            "max_violation_rad": self.max_violation_rad,
            "urdf_violations": self.urdf_violations,
            "max_urdf_violation_rad": self.max_urdf_violation_rad,
            "smoothness_rad": self.smoothness,
        }


class _DexHand:
    """A built dex-retargeting ``SeqRetargeting`` with the index maps to our model."""

    def __init__(self, method: str, robot: RobotModel, urdf_dir: str | Path | None,
                 overrides: Mapping[str, Any] | None):
        if method not in DEX_RETARGETING_METHODS:
            raise InvalidParameter(
                f"Unknown dex-retargeting method {method!r}; choose one of "
                f"{', '.join(DEX_RETARGETING_METHODS)}.")
        _require_dex()
        import dex_retargeting
        from dex_retargeting.retargeting_config import RetargetingConfig

        self.robot = robot
        self.config_path = Path(dex_retargeting.__file__).parent / "configs" / DEX_CONFIGS[method]
        urdf_root = dex_urdf_dir(urdf_dir)

        # Which dex joints to optimise: those that map onto our finger joints. The URDF's
        # joint names are needed before the build, so read them from a plain build first.
        finger_cols = set(robot.finger_joint_columns.tolist())
        changes: dict[str, Any] = {"add_dummy_free_joint": False, "low_pass_alpha": 1.0,
                                   "scaling_factor": 1.0}
        previous = RetargetingConfig._DEFAULT_URDF_DIR
        RetargetingConfig.set_default_urdf_dir(str(urdf_root))
        try:
            probe = RetargetingConfig.load_from_file(self.config_path, dict(changes)).build()
            dex_names = list(probe.joint_names)
            to_ours = map_joint_names(dex_names, robot.joint_names)
            changes["target_joint_names"] = [n for n in dex_names
                                             if n in to_ours and to_ours[n] in finger_cols]
            changes.update(overrides or {})
            config = RetargetingConfig.load_from_file(self.config_path, dict(changes))
            self.urdf_path = Path(config.urdf_path)
            self.retargeting = config.build()
        finally:
            # set_default_urdf_dir is global state of dex-retargeting; leave it as found.
            RetargetingConfig._DEFAULT_URDF_DIR = previous
        self.changes = changes
        optimizer = self.retargeting.optimizer
        self.pin = optimizer.robot
        self.dex_names = list(self.retargeting.joint_names)  # pinocchio dof order
        self.to_ours = map_joint_names(self.dex_names, robot.joint_names)
        self.dex_cols = np.array([i for i, n in enumerate(self.dex_names) if n in self.to_ours])
        self.our_cols = np.array([self.to_ours[self.dex_names[i]] for i in self.dex_cols])

        # The full dex qpos at our initial configuration (dummy joints at 0).
        q0 = robot.initial_q()
        self.initial_dex_q = np.zeros(self.pin.dof)
        self.initial_dex_q[self.dex_cols] = q0[self.our_cols]
        self.fixed_qpos = self.initial_dex_q[optimizer.idx_pin2fixed]
        self.retargeting.set_qpos(self.initial_dex_q.astype(np.float32))

        # Our palm frame is dex's palm link; the targets go to the URDF root through the
        # palm's pose at the fixed joints (wrist, and dummies if any), constant per run.
        self.pin.compute_forward_kinematics(self.initial_dex_q)
        palm_pose = self.pin.get_link_pose(self.pin.get_link_index(DEX_PALM_LINK))
        self.palm_rotation = palm_pose[:3, :3].copy()
        self.palm_position = palm_pose[:3, 3].copy()

        self.kind = optimizer.retargeting_type  # "POSITION" / "VECTOR"
        self.human_indices = np.asarray(optimizer.target_link_human_indices, dtype=int)

    def ref_value(self, hand_points: np.ndarray) -> np.ndarray:
        """dex's reference for one frame of (21, 3) palm-frame targets."""
        points = hand_points @ self.palm_rotation.T + self.palm_position
        if self.kind == "VECTOR":
            # Rows: origin and task human indices; vectors origin -> task (vector method).
            return points[self.human_indices[1]] - points[self.human_indices[0]]
        return points[self.human_indices]

    def to_our_q(self, dex_q: np.ndarray) -> np.ndarray:
        q = self.robot.initial_q()
        q[self.our_cols] = dex_q[self.dex_cols]
        return q


def frame_residual_mm(robot: RobotModel, samples: int = 20, seed: int = 0,
                      urdf_dir: str | Path | None = None) -> float:
    """Largest distance [mm] between our and dex-urdf's 21 keypoint points, palm frames.

    Both models are set to the same random joint angles (uniform within our limits, mapped
    by name) and each point is compared in its own palm frame with the identity transform,
    the one the adapter uses. A small value validates the frame and the joint mapping.

    Example:
        >>> frame_residual_mm(robot) < 0.15  # measured 0.100 mm  # doctest: +SKIP
        True
    """
    hand = _DexHand("position", robot, urdf_dir, None)
    pin = hand.pin
    links = [pin.get_link_index(name) for name in DEX_KEYPOINT_LINKS]
    palm = pin.get_link_index(DEX_PALM_LINK)
    rng = np.random.default_rng(seed)
    lower = np.where(np.isfinite(robot.lower), robot.lower, -np.pi)
    upper = np.where(np.isfinite(robot.upper), robot.upper, np.pi)
    worst = 0.0
    for _ in range(samples):
        q = rng.uniform(lower, upper)
        dex_q = np.zeros(pin.dof)
        dex_q[hand.dex_cols] = q[hand.our_cols]
        pin.compute_forward_kinematics(dex_q)
        palm_inv = np.linalg.inv(pin.get_link_pose(palm))
        dex_points = np.array([(palm_inv @ pin.get_link_pose(i))[:3, 3] for i in links])
        ours = robot.hand_frame_keypoints(q)
        worst = max(worst, float(np.linalg.norm(ours - dex_points, axis=1).max()))
    return worst * 1e3


def run_dex_retargeting(method: str, robot: RobotModel, hand_points: np.ndarray,
                        warmup: int = 3, *, urdf_dir: str | Path | None = None,
                        overrides: Mapping[str, Any] | None = None) -> PeerRun:
    """Retarget a recorded target stream with a dex-retargeting method and measure it.

    Args:
        method: One of :data:`DEX_RETARGETING_METHODS` (``"position"``, ``"vector"``).
        robot: Our model (the Menagerie Shadow Hand, or any with Shadow joint names).
        hand_points: (N, 21, 3) targets in the robot's palm (hand-body) frame [m], as our
            :class:`~qpretarget.preprocess.Preprocessor` produces them.
        warmup: The first ``warmup`` frames are retargeted but not timed (NaN time); their
            errors are kept.
        urdf_dir: Folder holding ``shadow_hand/shadow_hand_right.urdf``; None to find it
            under the shared folder (see :func:`dex_urdf_dir`).
        overrides: Extra config entries for dex-retargeting, applied after ours (e.g.
            ``{"low_pass_alpha": 0.2}`` to restore the vector config's own output filter).

    Returns:
        The :class:`PeerRun`, with ``q`` mapped onto our joint order.

    Raises:
        PeerNotInstalled: dex-retargeting (or torch, six) does not import.
        PeerAssetsNotFound: The URDF is not found.
        InvalidParameter: Unknown method, bad ``hand_points`` shape or non-finite targets.

    Example:
        >>> run = run_dex_retargeting("position", robot, hand_points)  # doctest: +SKIP
        >>> run.q.shape == (len(hand_points), robot.nq)  # doctest: +SKIP
        True
    """
    hand_points = np.asarray(hand_points, dtype=float)
    if hand_points.ndim != 3 or hand_points.shape[1:] != (NUM_KEYPOINTS, 3):
        raise InvalidParameter(f"hand_points must be (N, 21, 3), got {hand_points.shape}.")
    if not np.all(np.isfinite(hand_points)):
        raise InvalidParameter("hand_points holds NaN or infinity; record finite targets.")
    if warmup < 0:
        raise InvalidParameter(f"warmup must be >= 0, got {warmup}.")
    hand = _DexHand(method, robot, urdf_dir, overrides)
    retargeting = hand.retargeting
    frames = len(hand_points)
    times = np.full(frames, np.nan)
    dex_q = np.empty((frames, hand.pin.dof))
    fixed = hand.fixed_qpos
    for k in range(frames):
        ref = hand.ref_value(hand_points[k])
        start = time.perf_counter()
        dex_q[k] = retargeting.retarget(ref, fixed)
        elapsed = time.perf_counter() - start
        if k >= warmup:
            times[k] = elapsed
    q = np.array([hand.to_our_q(row) for row in dex_q])

    errors = np.linalg.norm(robot.hand_frame_keypoints(q) - hand_points, axis=-1) * 1e3
    ours = joint_limit_violations(q, robot.lower, robot.upper, tolerance=0.0)
    limits = hand.pin.joint_limits
    urdf = joint_limit_violations(dex_q, limits[:, 0], limits[:, 1], tolerance=0.0)
    finger_cols = robot.finger_joint_columns
    unmapped = [n for n in hand.dex_names if n not in hand.to_ours]
    settings = {
        "config": f"dex_retargeting/configs/{DEX_CONFIGS[method]}",
        "urdf": str(hand.urdf_path),
        "changed": {k: v for k, v in hand.changes.items() if k != "target_joint_names"},
        "optimised_joints": list(hand.retargeting.optimizer.target_joint_names),
        "fixed_joints": {n: float(v) for n, v in
                         zip(hand.retargeting.optimizer.fixed_joint_names, fixed, strict=True)},
        "dex_joints_not_in_our_model": unmapped,
        "our_joints_not_output": [robot.joint_names[i] for i in range(robot.nq)
                                  if i not in set(hand.our_cols.tolist())],
        "human_indices": hand.human_indices.tolist(),
        "ref_value": ("vectors origin->task (rows of human_indices) in the URDF root frame"
                      if hand.kind == "VECTOR" else "points in the URDF root frame"),
        "palm_in_urdf_root": {"position": hand.palm_position.tolist(),
                              "rotation": hand.palm_rotation.tolist()},
        "initial_qpos": "robot.initial_q()",
        "warmup_frames_untimed": int(min(warmup, frames)),
        "smoothness": "joint_smoothness over our finger joints [rad/frame^2]",
        "urdf_joint_limit_epsilon_rad": 1e-3,  # dex widens its bounds by this (set_joint_limit)
        "versions": versions(PEER_PACKAGES),
    }
    return PeerRun(
        method=f"dex-{method}",
        frame_time_s=times,
        q=q,
        tip_error_mm=errors[:, _TIPS].mean(axis=1),
        points_error_mm=errors[:, _POINTS].mean(axis=1),
        violations=ours.count,
        max_violation_rad=ours.max_rad,
        urdf_violations=urdf.count,
        max_urdf_violation_rad=urdf.max_rad,
        smoothness=joint_smoothness(q, finger_cols),
        settings=settings,
    )


def record_hand_points(robot: RobotModel, keypoints: np.ndarray, alpha: float = 0.2) -> np.ndarray:
    """Our pipeline's targets (filter, Umeyama, scaling) for a keypoint stream (N, 21, 3).

    Frames the pre-processing skips (non-finite readings) are dropped.

    Example:
        >>> import numpy as np
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> frames = np.stack([robot.hand_frame_keypoints()] * 2)
        >>> record_hand_points(robot, frames).shape
        (2, 21, 3)
    """
    from ...preprocess import Preprocessor

    pre = Preprocessor(robot, alpha=alpha)
    targets = [pre.process(frame) for frame in keypoints]
    points = [t.hand_points for t in targets if t is not None]
    return np.stack(points) if points else np.zeros((0, NUM_KEYPOINTS, 3))


def format_runs(runs: Sequence[PeerRun]) -> str:
    """A plain-text table of :meth:`PeerRun.summary` rows.

    Example:
        >>> import numpy as np
        >>> run = PeerRun("dex-x", np.array([1e-3]), np.zeros((1, 1)), np.ones(1),
        ...               np.ones(1), 0, 0.0, 0, 0.0)
        >>> format_runs([run]).splitlines()[0].split()[0]
        'method'
    """
    header = (f"{'method':13s} {'frames':>6s} {'med ms':>7s} {'p90 ms':>7s} {'p99 ms':>7s} "
              f"{'tip mm':>7s} {'10pt mm':>7s} {'viol':>5s} {'max rad':>8s} "
              f"{'urdf':>5s} {'max rad':>8s} {'smooth':>8s}")
    lines = [header]
    for run in runs:
        s = run.summary()
        lines.append(
            f"{s['method']:13s} {s['frames']:6d} {s['time_median_ms']:7.2f} "
            f"{s['time_p90_ms']:7.2f} {s['time_p99_ms']:7.2f} {s['tip_error_mean_mm']:7.2f} "
            f"{s['points_error_mean_mm']:7.2f} {s['violations']:5d} "
            f"{s['max_violation_rad']:8.1e} {s['urdf_violations']:5d} "
            f"{s['max_urdf_violation_rad']:8.1e} {s['smoothness_rad']:8.1e}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Run dex-retargeting on real landmarks with our targets and print a table.

    ``python -m qpretarget.apps.peers.dex_retargeting <menagerie right_hand.xml> <landmarks.npz>``

    Example:
        >>> main(["right_hand.xml", "landmarks.npz", "--frames", "50"])  # doctest: +SKIP
        0
    """
    from ...io import read_keypoints
    from ...models import load_model

    parser = argparse.ArgumentParser(prog="python -m qpretarget.apps.peers.dex_retargeting",
                                     description=main.__doc__.splitlines()[0]
                                     if main.__doc__ else None)
    parser.add_argument("model", help="MJCF of the robot (the Menagerie Shadow Hand)")
    parser.add_argument("landmarks", help="keypoint file (e.g. the real landmarks .npz)")
    parser.add_argument("--alpha", type=float, default=0.2, help="our pre-filter (default 0.2)")
    parser.add_argument("--frames", type=int, default=None, help="use only the first N frames")
    parser.add_argument("--warmup", type=int, default=3, help="untimed first frames")
    parser.add_argument("--method", action="append", choices=DEX_RETARGETING_METHODS,
                        help="method to run (repeatable; default: all)")
    args = parser.parse_args(argv)
    _require_dex()
    robot = load_model(args.model)
    hand_points = record_hand_points(robot, read_keypoints(args.landmarks).keypoints, args.alpha)
    if args.frames is not None:
        hand_points = hand_points[:args.frames]
    print(f"{len(hand_points)} target frames (alpha {args.alpha}), warm-up {args.warmup}; "
          f"model {Path(args.model).name}, hand frame {robot.hand_body!r}")
    found = versions(PEER_PACKAGES)
    print("versions: " + ", ".join(f"{k} {v}" for k, v in found.items()))
    # Frame times depend on what else runs: print the load so a slow table can be read.
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    print(f"cpus {os.cpu_count()}, load average {load} (1, 5, 15 min)")
    print(f"frame residual, our palm frame vs URDF palm link (21 points, 20 random q): "
          f"{frame_residual_mm(robot):.3f} mm")
    runs = [run_dex_retargeting(m, robot, hand_points, args.warmup)
            for m in (args.method or DEX_RETARGETING_METHODS)]
    print(format_runs(runs))
    print("times: retarget() only; errors: our FK of the mapped q vs the targets, mean over "
          "5 tips / 10 points (tips + DIPs); viol: strict, ours / URDF's; smooth: mean "
          "|second difference| of the finger joints [rad/frame^2]")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
