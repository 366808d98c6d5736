"""The paper's pre-processing of each HPE reading (Sec. III-A to III-C).

filter (eq. 2) -> Umeyama fit of the palm points onto the robot's palm (eq. 3-6) -> hand
base pose by its inverse (eq. 7), filtered the same way -> per-finger scaling (eq. 8-9)
-> :class:`~qpretarget.targets.Targets` in the hand frame, palm pose in the world.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .exceptions import InvalidParameter
from .filters import ArrayFilter, PoseLowPassFilter, filter_name, make_filter
from .keypoints import PALM_INDICES, check_frame, frame_is_finite
from .models import RobotModel
from .registration import hand_pose_from_similarity, umeyama
from .scaling import FingerScaler
from .targets import Targets


def _compose(a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]):
    """Rigid pose a ∘ b, each given as (position, rotation)."""
    return a[0] + a[1] @ b[0], a[1] @ b[1]


def _invert(pose: tuple[np.ndarray, np.ndarray]):
    return -pose[1].T @ pose[0], pose[1].T


def _build_keypoint_filter(keypoint_filter: str | ArrayFilter | None, alpha: float,
                           filter_params: dict[str, Any] | None) -> ArrayFilter:
    """The keypoint filter: eq. 2 with ``alpha`` by default, else one named or given."""
    if keypoint_filter is None:
        keypoint_filter = "lowpass"
    if not isinstance(keypoint_filter, str):
        if filter_params:
            raise InvalidParameter("filter_params apply to a filter given by name only.")
        return keypoint_filter
    params = dict(filter_params or {})
    if filter_name(keypoint_filter) == "lowpass":
        if params:
            raise InvalidParameter(f"The low-pass filter takes only alpha, not {sorted(params)}.")
        return make_filter("lowpass", alpha=alpha)
    try:
        return make_filter(keypoint_filter, **params)
    except TypeError as error:
        raise InvalidParameter(f"Bad filter_params for {keypoint_filter!r}: {error}.") from None


@dataclass
class PreprocessStats:
    """Counters of what the pre-processing skipped, with reasons."""

    readings: int = 0
    used: int = 0
    skipped_non_finite: int = 0
    reasons: list[str] = field(default_factory=list)


class Preprocessor:
    """Turn HPE readings (21 keypoints in the HPE frame) into hand-frame targets.

    The hand frame is the robot's palm body. The robot's palm points (wrist and the four
    finger MCPs) at its initial configuration are the Umeyama targets; its finger anchors
    (MCPs, thumb CMC) at the same configuration and its link lengths (distances between
    consecutive keypoint points, the same in every pose) are the scaling references.

    The HPE frame is tied to the world by ``hpe_to_world`` (position, rotation); by default
    it is calibrated on the first valid reading so that the human palm pose of that reading
    maps onto the robot's palm pose at its initial configuration. After that the palm
    follows the human's palm motion rigidly (translations are not scaled).

    Args:
        robot: The robot model.
        alpha: Low-pass factor of eq. 2 for the keypoints, in (0, 1]; 1 disables filtering.
        pose_alpha: Low-pass factor for the palm pose (default: ``alpha``, as the paper).
        hpe_to_world: A fixed (position (3,), rotation (3, 3)) of the HPE frame in the world,
            or None to calibrate on the first valid reading.
        keypoint_filter: The filter of the raw keypoints: ``None`` or ``"lowpass"`` for the
            paper's eq. 2 with ``alpha``, another name of
            :func:`~qpretarget.filters.make_filter` (``"one-euro"``) built with
            ``filter_params``, or a ready :class:`~qpretarget.filters.ArrayFilter`.
        filter_params: Constructor arguments of a filter given by name (not ``alpha``).

    Example:
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> pre = Preprocessor(robot, alpha=1.0)
        >>> targets = pre.process(robot.hand_frame_keypoints())
        >>> float(abs(targets.hand_points - robot.hand_frame_keypoints()).max()) < 1e-9
        True
    """

    def __init__(self, robot: RobotModel, alpha: float = 0.2, pose_alpha: float | None = None,
                 hpe_to_world: tuple[np.ndarray, np.ndarray] | None = None,
                 keypoint_filter: str | ArrayFilter | None = None,
                 filter_params: dict[str, Any] | None = None):
        if not 0.0 < alpha <= 1.0:
            raise InvalidParameter(f"{{option}} must be in (0, 1] (1 = no filtering), got {alpha}.",
                                   parameter="alpha")
        self.robot = robot
        self.alpha = float(alpha)
        self.pose_alpha = self.alpha if pose_alpha is None else float(pose_alpha)
        self.keypoint_filter = _build_keypoint_filter(keypoint_filter, self.alpha,
                                                      filter_params)
        self.pose_filter = PoseLowPassFilter(self.pose_alpha)
        self.reference_points = robot.hand_frame_keypoints()
        self.palm_reference = self.reference_points[list(PALM_INDICES)]
        # Anchors and palm points from the same pose: the little MCP moves with LFJ5.
        self.scaler = FingerScaler.from_robot_points(self.reference_points)
        self._fixed_hpe_to_world = hpe_to_world
        self.hpe_to_world = hpe_to_world
        self.home_palm_pose = robot.home_hand_pose()
        self.stats = PreprocessStats()
        self.last: Targets | None = None
        self.last_unfiltered: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the filter state, the calibration and the counters."""
        self.keypoint_filter.reset()
        self.pose_filter.reset()
        self.hpe_to_world = self._fixed_hpe_to_world
        self.stats = PreprocessStats()
        self.last = None
        self.last_unfiltered = None

    def _to_hand_frame(self, points: np.ndarray):
        similarity = umeyama(points[list(PALM_INDICES)], self.palm_reference)
        return similarity, self.scaler.scale(similarity.apply(points))

    def hand_points(self, keypoints: np.ndarray) -> np.ndarray:
        """The scaled hand-frame targets (21, 3) [m] of one reading, without any filter.

        The reference an evaluation measures against: what the targets would be with no
        filter lag. It touches no state.

        Example:
            >>> from qpretarget.models import load_model
            >>> robot = load_model("shadow_hand")
            >>> points = Preprocessor(robot).hand_points(robot.hand_frame_keypoints())
            >>> points.shape
            (21, 3)
        """
        return self._to_hand_frame(check_frame(keypoints))[1]

    def process(self, keypoints: np.ndarray, t: float | None = None) -> Targets | None:
        """Process one HPE reading; return the new targets, or None if the frame was skipped.

        A frame with a non-finite coordinate is skipped and counted; the previous targets
        stay in force (``self.last``).

        Args:
            keypoints: The reading (21, 3) [m] in the HPE frame.
            t: Its time [s]. The paper's low-pass filter ignores it; a filter that needs it
                (the 1-euro filter) gets the monotonic wall clock when it is None, which is
                right for a live stream and wrong for a recording: pass the recorded times.
        """
        self.stats.readings += 1
        points = check_frame(keypoints)
        if not frame_is_finite(points):
            self.stats.skipped_non_finite += 1
            return None
        filtered = self.keypoint_filter.update(points, time.monotonic() if t is None else t)
        similarity, hand_points = self._to_hand_frame(filtered)
        # The unfiltered targets are kept for lag measurements only.
        self.last_unfiltered = self._to_hand_frame(points)[1]
        hpe_palm = hand_pose_from_similarity(similarity)
        hpe_palm = self.pose_filter.update(*hpe_palm)
        if self.hpe_to_world is None:
            self.hpe_to_world = _compose(self.home_palm_pose, _invert(hpe_palm))
        palm_position, palm_rotation = _compose(self.hpe_to_world, hpe_palm)
        self.stats.used += 1
        self.last = Targets(hand_points, palm_position, palm_rotation)
        return self.last
