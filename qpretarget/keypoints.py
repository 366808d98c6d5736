"""The 21-point hand layout of MediaPipe Hands, its finger chains and frame checks.

Keypoint order (MediaPipe Hands, "hand landmarks"): 0 wrist; thumb 1 CMC, 2 MCP, 3 IP,
4 tip; index 5 MCP, 6 PIP, 7 DIP, 8 tip; middle 9-12; ring 13-16; little 17-20.
All coordinates are metres.

Example:
    >>> from qpretarget.keypoints import FINGER_CHAINS, KEYPOINT_NAMES
    >>> [KEYPOINT_NAMES[i] for i in FINGER_CHAINS["index"]]
    ['index_mcp', 'index_pip', 'index_dip', 'index_tip']
"""

from __future__ import annotations

import numpy as np

from .exceptions import InvalidKeypoints

NUM_KEYPOINTS = 21

FINGERS: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")

KEYPOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "little_mcp", "little_pip", "little_dip", "little_tip",
)  # fmt: skip

KEYPOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(KEYPOINT_NAMES)}

#: Per finger, keypoint indices from the base of the finger to its tip. The first point is
#: the anchor of the paper's per-finger scaling (eq. 8-9): the MCP for the four fingers and
#: the CMC for the thumb, whose robot counterpart (THJ5/THJ4) sits on the palm.
FINGER_CHAINS: dict[str, tuple[int, ...]] = {
    "thumb": (1, 2, 3, 4),
    "index": (5, 6, 7, 8),
    "middle": (9, 10, 11, 12),
    "ring": (13, 14, 15, 16),
    "little": (17, 18, 19, 20),
}

#: The primary task point of each finger (paper-notes item 7).
TIP_INDICES: dict[str, int] = {f: chain[-1] for f, chain in FINGER_CHAINS.items()}

#: The secondary task point of each finger: the DIP joint (the IP joint for the thumb).
DIP_INDICES: dict[str, int] = {f: chain[-2] for f, chain in FINGER_CHAINS.items()}

#: Fingertips, in :data:`FINGERS` order (use ``list(...)`` to index an array with them).
TIP_POINTS: tuple[int, ...] = tuple(TIP_INDICES[f] for f in FINGERS)

#: DIP joints (thumb: IP), in finger order.
DIP_POINTS: tuple[int, ...] = tuple(DIP_INDICES[f] for f in FINGERS)

#: Fingertips then DIP joints: the ten task points.
TIP_AND_DIP_POINTS: tuple[int, ...] = TIP_POINTS + DIP_POINTS

#: Points that are rigid with the palm on both the human and the robot hand, used for the
#: Umeyama fit of the hand pose (paper Sec. III-B): the wrist and the four finger MCPs.
PALM_INDICES: tuple[int, ...] = (0, 5, 9, 13, 17)

#: Every finger point (all but the wrist): the points of the paper's "all joints" error.
FINGER_POINT_INDICES: tuple[int, ...] = tuple(range(1, NUM_KEYPOINTS))

#: A human hand spans about 0.2 m from wrist to middle tip; anything over this is not metres.
MAX_HAND_SPAN_M = 0.5


def hand_span(points: np.ndarray) -> float:
    """Return the largest distance from the wrist to any other keypoint, in the input units.

    Example:
        >>> import numpy as np
        >>> points = np.zeros((21, 3)); points[12] = [0.0, 0.19, 0.0]
        >>> round(hand_span(points), 2)
        0.19
    """
    points = np.asarray(points, dtype=float)
    return float(np.max(np.linalg.norm(points - points[0], axis=-1)))


def check_frame(points: np.ndarray) -> np.ndarray:
    """Validate one frame of 21 keypoints and return it as a float array of shape (21, 3).

    Raises :class:`InvalidKeypoints` for a wrong shape or for coordinates that look like
    millimetres. Non-finite values are *not* an error here: callers skip such frames
    and count them (see :func:`frame_is_finite`).

    Example:
        >>> import numpy as np
        >>> check_frame(np.zeros((21, 3))).shape
        (21, 3)
    """
    array = np.asarray(points, dtype=float)
    if array.shape != (NUM_KEYPOINTS, 3):
        raise InvalidKeypoints(
            f"A keypoint frame must have shape (21, 3) in MediaPipe order, got {array.shape}. "
            "Reshape your input or give a keypoint map for another layout."
        )
    if frame_is_finite(array):
        span = hand_span(array)
        if span > MAX_HAND_SPAN_M:
            raise InvalidKeypoints(
                f"The hand spans {span:.3g} units from wrist to its farthest point; a human "
                f"hand spans about 0.2 m. The input looks like millimetres: divide it by 1000 "
                "(qpretarget works in metres)."
            )
    return array


def frame_is_finite(points: np.ndarray) -> bool:
    """Return True when every coordinate of the frame is finite."""
    return bool(np.all(np.isfinite(points)))


def check_sequence(keypoints: np.ndarray) -> np.ndarray:
    """Validate a sequence of frames, shape (T, 21, 3), and return it as float.

    Example:
        >>> import numpy as np
        >>> check_sequence(np.zeros((5, 21, 3))).shape
        (5, 21, 3)
    """
    array = np.asarray(keypoints, dtype=float)
    if array.ndim != 3 or array.shape[1:] != (NUM_KEYPOINTS, 3):
        raise InvalidKeypoints(
            f"A keypoint sequence must have shape (T, 21, 3), got {array.shape}."
        )
    finite = np.all(np.isfinite(array), axis=(1, 2))
    if np.any(finite):
        spans = np.max(np.linalg.norm(array[finite] - array[finite, :1], axis=-1), axis=-1)
        worst = float(np.max(spans))
        if worst > MAX_HAND_SPAN_M:
            raise InvalidKeypoints(
                f"A frame spans {worst:.3g} units from wrist to its farthest point; a human "
                "hand spans about 0.2 m. The input looks like millimetres: divide it by 1000 "
                "(qpretarget works in metres)."
            )
    return array
