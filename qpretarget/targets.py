"""What a controller tracks at one control step: finger points in the hand frame, palm pose."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .keypoints import NUM_KEYPOINTS

__all__ = [
    "Targets",
]


@dataclass
class Targets:
    """Targets of one control step, as produced by the pre-processing of an HPE reading.

    Attributes:
        hand_points: Desired positions of the 21 keypoints in the robot's hand frame
            (the palm body frame), shape (21, 3) [m], after registration and scaling.
        palm_position: Desired world position of the hand frame origin (3,) [m], or None
            when the palm is not to be moved (a hand on a fixed base without its wrist task).
        palm_rotation: Desired world orientation of the hand frame (3, 3), or None.

    Example:
        >>> import numpy as np
        >>> targets = Targets(np.zeros((21, 3)))
        >>> targets.palm_position is None
        True
    """

    hand_points: np.ndarray
    palm_position: np.ndarray | None = None
    palm_rotation: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.hand_points = np.asarray(self.hand_points, dtype=float)
        if self.hand_points.shape != (NUM_KEYPOINTS, 3):
            raise ValueError(f"hand_points must be (21, 3), got {self.hand_points.shape}")
        if self.palm_position is not None:
            self.palm_position = np.asarray(self.palm_position, dtype=float).reshape(3)
        if self.palm_rotation is not None:
            self.palm_rotation = np.asarray(self.palm_rotation, dtype=float).reshape(3, 3)

    @property
    def has_palm_pose(self) -> bool:
        """True when both the palm position and rotation are set."""
        return self.palm_position is not None and self.palm_rotation is not None
