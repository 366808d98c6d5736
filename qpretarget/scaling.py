"""Per-finger scaling of human keypoints to the robot's link lengths (paper eq. 8-9).

Example:
    >>> import numpy as np
    >>> from qpretarget.keypoints import FINGER_CHAINS
    >>> from qpretarget.scaling import FingerScaler
    >>> robot = np.zeros((21, 3))
    >>> for k, chain in enumerate(FINGER_CHAINS.values()):
    ...     for j, i in enumerate(chain):
    ...         robot[i] = [0.02 * k, 0.1 + 0.03 * j, 0.0]
    >>> scaler = FingerScaler.from_robot_points(robot)
    >>> scaled = scaler.scale(0.8 * robot)  # a smaller hand of the same shape
    >>> np.allclose(scaled[1:], robot[1:])
    True
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .exceptions import InvalidKeypoints, InvalidParameter, NonFiniteInput
from .keypoints import FINGER_CHAINS, FINGERS, NUM_KEYPOINTS

__all__ = [
    "FingerScaler",
    "MIN_SEGMENT_LENGTH",
]

#: A human segment shorter than this [m] has no usable direction (coincident points).
MIN_SEGMENT_LENGTH = 1e-9


@dataclass(frozen=True)
class _ChainGroup:
    """The scaled fingers whose chains have one length, as arrays (one row a finger)."""

    fingers: tuple[str, ...]
    chains: np.ndarray      # (F, S + 1) keypoint indices
    anchors: np.ndarray     # (F, 3) [m]
    lengths: np.ndarray     # (F, S) [m]
    directions: np.ndarray  # (F, S, 3) unit vectors


def _frame(points: ArrayLike, what: str) -> np.ndarray:
    array = np.asarray(points, dtype=float)
    if array.shape != (NUM_KEYPOINTS, 3):
        raise InvalidKeypoints(
            f"The {what} must have shape (21, 3) in MediaPipe order, got {array.shape}."
        )
    if not np.all(np.isfinite(array)):
        raise NonFiniteInput(
            f"The {what} hold NaN or infinity. Skip non-finite frames before scaling "
            "(qpretarget.keypoints.frame_is_finite)."
        )
    return array


class FingerScaler:
    r"""Rebuild each human finger with the robot's link lengths, in the hand frame.

    For every finger chain of :data:`~qpretarget.keypoints.FINGER_CHAINS` (MCP to tip for
    the fingers, CMC to tip for the thumb) the first point is moved onto the robot's anchor,
    then each next point follows eq. 8,

    .. math::

        x_1 = a^{robot}, \qquad
        x_i = x_{i-1} + \frac{v_i}{\|v_i\|} d_i, \qquad v_i = h_i - h_{i-1},

    where :math:`h_i` are the *human* points (eq. 9 read as the human segment: the paper's
    :math:`v_i = x_i - x_{i-1}` would be circular), :math:`x_{i-1}` is the previously
    *scaled* point and :math:`d_i` the robot's link length. Every scaled segment thus has
    the human segment's direction and the robot's length. Points outside the configured
    chains (the wrist, and any finger not in ``link_lengths``) pass through unchanged.

    A human segment shorter than ``min_segment_length`` (coincident points, which an HPE
    produces for occluded joints) has no direction; it takes the robot's reference
    direction for that segment instead, so the output is always finite.

    A robot whose map leaves points of a chain out (three links to a finger, no DIP) gives
    the chain of its mapped points (``chains``): a segment then joins two mapped points
    across the ones left out, with the human vector between the same two keypoints.
    Chains of different lengths are scaled side by side, grouped by length.

    Args:
        anchors: Robot anchor positions in the hand frame [m]: a mapping finger ->
            (3,), or the robot's 21 keypoints (21, 3), whose chain starts are taken.
        link_lengths: Mapping finger -> robot link lengths :math:`d_i` [m], one per segment
            of the chain (3 for the 21-point layout). Its keys choose the scaled fingers
            (none: the scaler leaves every point as it is, for a robot none of whose
            fingers has a mapped base point).
        reference_directions: Mapping finger -> (n_segments, 3) directions used for
            zero-length human segments (normalised here). Default: the direction from the
            hand-frame origin to the finger's anchor, i.e. the finger held straight out.
        min_segment_length: Human segments shorter than this [m] use the reference direction.
        chains: Mapping finger -> its chain's keypoint indices, base first (default
            :data:`~qpretarget.keypoints.FINGER_CHAINS`); a chain of ``n`` points takes
            ``n - 1`` link lengths.

    Raises:
        InvalidParameter: Unknown finger names, wrong counts, non-positive lengths, or a
            default reference direction that cannot be formed (anchor at the origin).

    Example:
        >>> import numpy as np
        >>> scaler = FingerScaler({"index": [0.0, 0.1, 0.0]}, {"index": (0.05, 0.03, 0.02)})
        >>> human = np.zeros((21, 3)); human[5:9, 1] = [0.09, 0.13, 0.155, 0.175]
        >>> scaler.scale(human)[5:9, 1].round(6)
        array([0.1 , 0.15, 0.18, 0.2 ])
    """

    def __init__(self, anchors: Mapping[str, ArrayLike] | ArrayLike,
                 link_lengths: Mapping[str, Sequence[float]],
                 reference_directions: Mapping[str, ArrayLike] | None = None,
                 min_segment_length: float = MIN_SEGMENT_LENGTH,
                 chains: Mapping[str, Sequence[int]] | None = None) -> None:
        fingers = tuple(f for f in FINGERS if f in link_lengths)
        unknown = sorted(set(link_lengths) - set(FINGER_CHAINS))
        if unknown or (link_lengths and not fingers):
            raise InvalidParameter(
                f"link_lengths must name fingers among {', '.join(FINGERS)}; "
                f"got {sorted(link_lengths)}."
            )
        if not (np.isfinite(min_segment_length) and min_segment_length > 0.0):
            raise InvalidParameter(
                f"min_segment_length must be finite and > 0 [m], got {min_segment_length}."
            )
        finger_chains = {f: tuple(int(i) for i in (chains or FINGER_CHAINS)[f])
                         for f in fingers}
        for finger, chain in finger_chains.items():
            if len(chain) < 2 or any(not 0 <= i < NUM_KEYPOINTS for i in chain):
                raise InvalidParameter(
                    f"The {finger}'s chain must list at least two keypoint indices (its base "
                    f"and its tip), got {chain}.")
        if not isinstance(anchors, Mapping):
            robot = _frame(anchors, "robot anchor points")
            anchors = {f: robot[finger_chains[f][0]] for f in fingers}

        anchor_rows, length_rows, direction_rows = [], [], []
        for finger in fingers:
            segments = len(finger_chains[finger]) - 1
            if finger not in anchors:
                raise InvalidParameter(f"No robot anchor given for finger {finger!r}.")
            anchor = np.asarray(anchors[finger], dtype=float).reshape(-1)
            lengths = np.asarray(link_lengths[finger], dtype=float).reshape(-1)
            if anchor.shape != (3,) or not np.all(np.isfinite(anchor)):
                raise InvalidParameter(f"The {finger} anchor must be 3 finite numbers [m].")
            if lengths.shape != (segments,) or not np.all(np.isfinite(lengths) & (lengths > 0)):
                raise InvalidParameter(
                    f"The {finger} needs {segments} finite link lengths > 0 [m], got "
                    f"{link_lengths[finger]!r}."
                )
            if reference_directions is not None and finger in reference_directions:
                directions = np.asarray(reference_directions[finger], dtype=float)
                directions = np.broadcast_to(directions, (segments, 3)).copy()
            else:
                directions = np.tile(anchor, (segments, 1))  # straight out from the wrist
            norms = np.linalg.norm(directions, axis=-1, keepdims=True)
            if not (np.all(np.isfinite(directions)) and np.all(norms > 0.0)):
                raise InvalidParameter(
                    f"The {finger}'s reference directions are zero or not finite (the "
                    "default needs an anchor away from the hand-frame origin): pass "
                    "reference_directions=, or use FingerScaler.from_robot_points."
                )
            anchor_rows.append(anchor)
            length_rows.append(lengths)
            direction_rows.append(directions / norms)

        self.min_segment_length = float(min_segment_length)
        self._fingers = fingers
        self._chains_by_finger = finger_chains
        # Fingers grouped by chain length, so that each group is scaled in one pass: the
        # rows of each group's arrays follow `fingers`' order.
        self._groups: list[_ChainGroup] = []
        for size in sorted({len(chain) for chain in finger_chains.values()}):
            rows = [k for k, f in enumerate(fingers) if len(finger_chains[f]) == size]
            self._groups.append(_ChainGroup(
                tuple(fingers[k] for k in rows),
                np.array([finger_chains[fingers[k]] for k in rows], dtype=int),
                np.array([anchor_rows[k] for k in rows]),
                np.array([length_rows[k] for k in rows]),
                np.array([direction_rows[k] for k in rows])))

    @classmethod
    def from_robot_points(cls, robot_points: ArrayLike, fingers: Sequence[str] = FINGERS,
                          min_segment_length: float = MIN_SEGMENT_LENGTH,
                          chains: Mapping[str, Sequence[int]] | None = None) -> FingerScaler:
        """Build the scaler from the robot's 21 keypoints in the hand frame.

        The link lengths are the distances between consecutive robot points of each chain,
        and the reference directions their unit vectors, so the robot's keypoints should
        be taken at a straight reference pose (e.g.
        ``RobotModel.hand_frame_keypoints(robot.straight_q())``).

        Args:
            robot_points: Robot keypoints (21, 3) in the hand frame [m].
            fingers: The fingers to scale (default: all five).
            min_segment_length: See :class:`FingerScaler`.
            chains: Each finger's chain of (mapped) keypoints, base first (default
                :data:`~qpretarget.keypoints.FINGER_CHAINS`).

        Raises:
            InvalidParameter: Two consecutive robot points of a chain coincide.

        Example:
            >>> import numpy as np
            >>> robot = np.zeros((21, 3)); robot[1:, 0] = np.arange(1, 21) * 0.01
            >>> np.round(FingerScaler.from_robot_points(robot).link_lengths["index"], 9)
            array([0.01, 0.01, 0.01])
        """
        robot = _frame(robot_points, "robot points")
        anchors, lengths, directions = {}, {}, {}
        for finger in fingers:
            if finger not in FINGER_CHAINS:
                raise InvalidParameter(
                    f"Unknown finger {finger!r}; choose among {', '.join(FINGERS)}."
                )
            chain = robot[list((chains or FINGER_CHAINS)[finger])]
            segments = np.diff(chain, axis=0)
            norms = np.linalg.norm(segments, axis=-1)
            if np.any(norms <= min_segment_length):
                raise InvalidParameter(
                    f"Two consecutive robot keypoints of the {finger} coincide (link lengths "
                    f"{np.round(norms, 6).tolist()} m). Check the keypoint map: each point "
                    "of a chain needs its own site."
                )
            anchors[finger] = chain[0]
            lengths[finger] = tuple(float(v) for v in norms)
            directions[finger] = segments / norms[:, None]
        return cls(anchors, lengths, directions, min_segment_length, chains)

    @property
    def fingers(self) -> tuple[str, ...]:
        """The scaled fingers, in :data:`~qpretarget.keypoints.FINGERS` order."""
        return self._fingers

    @property
    def chains(self) -> dict[str, tuple[int, ...]]:
        """Each scaled finger's chain of keypoints, base first."""
        return dict(self._chains_by_finger)

    def _rows(self) -> list[tuple[str, _ChainGroup, int]]:
        rows = {f: (group, k) for group in self._groups for k, f in enumerate(group.fingers)}
        return [(f, *rows[f]) for f in self._fingers]

    @property
    def anchors(self) -> dict[str, np.ndarray]:
        """Robot anchor position of each finger in the hand frame (3,) [m] (copies)."""
        return {f: group.anchors[k].copy() for f, group, k in self._rows()}

    @property
    def link_lengths(self) -> dict[str, tuple[float, ...]]:
        """Robot link lengths :math:`d_i` of each finger [m]."""
        return {f: tuple(float(v) for v in group.lengths[k]) for f, group, k in self._rows()}

    @property
    def reference_directions(self) -> dict[str, np.ndarray]:
        """Unit directions used for zero-length human segments, (n_segments, 3) per finger."""
        return {f: group.directions[k].copy() for f, group, k in self._rows()}

    @staticmethod
    def _human_segments(human: np.ndarray, chains: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        segments = human[chains[:, 1:]] - human[chains[:, :-1]]  # (F, S, 3)
        return segments, np.linalg.norm(segments, axis=-1)

    def scale(self, human_points: ArrayLike, *, check: bool = True) -> np.ndarray:
        """Scale the fingers of one frame of human keypoints in the hand frame.

        Args:
            human_points: Human keypoints (21, 3) in the hand frame [m], i.e. after the
                registration (``sim.apply(frame)``).
            check: Check the shape and that every point is finite; False for a frame the
                caller has checked (the pipeline checks each reading once).

        Returns:
            A new (21, 3) array [m]: the scaled chains, other points unchanged.

        Raises:
            InvalidKeypoints: Wrong shape.
            NonFiniteInput: A point holds NaN or infinity.
        """
        human = (_frame(human_points, "human points") if check
                 else np.asarray(human_points, dtype=float))
        out = human.copy()
        for group in self._groups:
            segments, norms = self._human_segments(human, group.chains)
            usable = norms > self.min_segment_length
            safe_norms = np.where(usable, norms, 1.0)  # never divide by a zero length
            directions = np.where(usable[..., None], segments / safe_norms[..., None],
                                  group.directions)
            steps = directions * group.lengths[..., None]
            # Eq. 8 chains each point to the previously *scaled* one: a running sum from
            # the anchor, added segment by segment in chain order (add.accumulate).
            steps = np.concatenate([group.anchors[:, None], steps], axis=1)
            out[group.chains] = np.add.accumulate(steps, axis=1)
        return out

    def scale_factors(self, human_points: ArrayLike) -> dict[str, np.ndarray]:
        r"""Diagnostics: per finger, the ratios :math:`d_i / \|v_i\|` of robot to human lengths.

        A zero-length human segment gives ``inf``.

        Example:
            >>> import numpy as np
            >>> robot = np.zeros((21, 3)); robot[1:, 0] = np.arange(1, 21) * 0.01
            >>> FingerScaler.from_robot_points(robot).scale_factors(robot * 0.5)["thumb"]
            array([2., 2., 2.])
        """
        human = _frame(human_points, "human points")
        factors = {}
        for group in self._groups:
            _, norms = self._human_segments(human, group.chains)
            with np.errstate(divide="ignore"):
                ratios = group.lengths / norms
            factors.update({f: ratios[k] for k, f in enumerate(group.fingers)})
        return {f: factors[f] for f in self._fingers}
