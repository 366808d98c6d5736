"""Synthetic human hands, finger trajectories like the paper's, and HPE streams sampled from them.

The paper's two trajectories (Sec. IV, Fig. 6 and 7) were recorded with a camera and are not
available; :func:`slow_trajectory` and :func:`fast_trajectory` reproduce their described shape
with a kinematic human hand, :func:`step_trajectory` adds a single known step for measuring
lag, and :func:`sample_hpe` turns a dense trajectory into an HPE stream at 5 or 2.5 Hz with
noise, dropouts and timing jitter. Everything is deterministic for a given seed.

Example:
    >>> traj = make_trajectory("slow", duration=4.0, rate=50.0)
    >>> traj.keypoints.shape
    (201, 21, 3)
    >>> hpe_t, frames = sample_hpe(traj, rate=5.0)
    >>> hpe_t[:3]
    array([0. , 0.2, 0.4])
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from .exceptions import InvalidParameter, UnknownTrajectory
from .keypoints import FINGER_CHAINS, FINGERS, NUM_KEYPOINTS

__all__ = [
    "ANGLE_INDEX",
    "ANGLE_LOWER",
    "ANGLE_NAMES",
    "ANGLE_UPPER",
    "BUCHHOLZ_1992",
    "DROPOUT_MODES",
    "DropoutMode",
    "FINGER_ANGLE_SLICES",
    "HumanHand",
    "NUM_ANGLES",
    "TRAJECTORIES",
    "Trajectory",
    "WristPose",
    "angles_in_range",
    "apply_pose",
    "clip_angles",
    "couple_dip",
    "fast_trajectory",
    "fist",
    "make_trajectory",
    "neutral",
    "open_hand",
    "sample_hpe",
    "slow_trajectory",
    "step_trajectory",
]

# --------------------------------------------------------------------------------------
# Joint-angle layout
# --------------------------------------------------------------------------------------

#: Names of the 20 joint angles, in the order of the flat angle arrays used here. Thumb first
#: (as in MediaPipe's keypoint order), then index, middle, ring, little; radians.
ANGLE_NAMES: tuple[str, ...] = (
    "thumb_cmc_flex", "thumb_cmc_abd", "thumb_mcp", "thumb_ip",
    "index_mcp_flex", "index_mcp_abd", "index_pip", "index_dip",
    "middle_mcp_flex", "middle_mcp_abd", "middle_pip", "middle_dip",
    "ring_mcp_flex", "ring_mcp_abd", "ring_pip", "ring_dip",
    "little_mcp_flex", "little_mcp_abd", "little_pip", "little_dip",
)  # fmt: skip

NUM_ANGLES = len(ANGLE_NAMES)

#: Index of each angle name in the flat layout.
ANGLE_INDEX: dict[str, int] = {name: i for i, name in enumerate(ANGLE_NAMES)}

#: Per finger, the four angle slots in the flat layout (thumb: CMC flex, CMC abd, MCP, IP;
#: fingers: MCP flex, MCP abd, PIP, DIP).
FINGER_ANGLE_SLICES: dict[str, slice] = {f: slice(4 * i, 4 * i + 4) for i, f in enumerate(FINGERS)}

_DEG = np.pi / 180.0

# Active ranges of motion [deg], rounded inward from the normal ranges of the AAOS (American
# Academy of Orthopaedic Surgeons, "Joint Motion: Method of Measuring and Recording", 1965):
# finger MCP 0-90 flexion, PIP 0-100, DIP 0-90, thumb MCP 0-50, IP 0-80. Hyperextension is
# kept small, because HPE on a relaxed hand rarely reports more. Thumb CMC ranges are given
# about this model's own rest orientation of the thumb metacarpal (see HumanHand).
_FINGER_RANGE_DEG = ((-15.0, 90.0), (-20.0, 20.0), (0.0, 100.0), (0.0, 80.0))
_THUMB_RANGE_DEG = ((-15.0, 50.0), (-20.0, 45.0), (-10.0, 50.0), (-15.0, 80.0))

#: Lower limit of every angle [rad], in the flat layout.
ANGLE_LOWER: np.ndarray = (
    np.array([lo for lo, _ in _THUMB_RANGE_DEG] + [lo for lo, _ in _FINGER_RANGE_DEG] * 4) * _DEG
)
#: Upper limit of every angle [rad], in the flat layout.
ANGLE_UPPER: np.ndarray = (
    np.array([hi for _, hi in _THUMB_RANGE_DEG] + [hi for _, hi in _FINGER_RANGE_DEG] * 4) * _DEG
)
ANGLE_LOWER.setflags(write=False)
ANGLE_UPPER.setflags(write=False)


def _from_degrees(thumb: tuple[float, ...], fingers: tuple[float, ...]) -> np.ndarray:
    return np.array(list(thumb) + list(fingers) * 4, dtype=float) * _DEG


def open_hand() -> np.ndarray:
    """Return the angles of a flat, open hand: fingers straight, thumb at its rest [rad].

    This is the "fully straightened out hand" the paper's trajectories start from.

    Example:
        >>> open_hand().shape
        (20,)
        >>> float(open_hand().max())
        0.0
    """
    return np.zeros(NUM_ANGLES)


def neutral() -> np.ndarray:
    """Return the angles of a relaxed hand: every joint slightly flexed [rad].

    Example:
        >>> angles = neutral()
        >>> round(float(np.degrees(angles[ANGLE_INDEX["index_pip"]])))
        30
    """
    return _from_degrees((10.0, 15.0, 10.0, 10.0), (20.0, 0.0, 30.0, 20.0))


def fist() -> np.ndarray:
    """Return the angles of a closed fist, inside the human ranges [rad].

    Example:
        >>> bool(np.all(fist() <= ANGLE_UPPER))
        True
    """
    return _from_degrees((30.0, 10.0, 35.0, 45.0), (85.0, 0.0, 95.0, 63.0))


def clip_angles(angles: np.ndarray) -> np.ndarray:
    """Clip angles of shape (..., 20) to the human ranges :data:`ANGLE_LOWER` .. UPPER [rad].

    Example:
        >>> clipped = clip_angles(np.full(20, 10.0))
        >>> bool(clipped[ANGLE_INDEX["index_pip"]] == ANGLE_UPPER[ANGLE_INDEX["index_pip"]])
        True
    """
    return np.clip(np.asarray(angles, dtype=float), ANGLE_LOWER, ANGLE_UPPER)


def angles_in_range(angles: np.ndarray, tol: float = 1e-9) -> bool:
    """Return True when every angle of shape (..., 20) lies in the human ranges (± tol rad).

    Example:
        >>> angles_in_range(fist()), angles_in_range(np.full(20, 3.0))
        (True, False)
    """
    angles = np.asarray(angles, dtype=float)
    return bool(np.all(angles >= ANGLE_LOWER - tol) and np.all(angles <= ANGLE_UPPER + tol))


def couple_dip(angles: np.ndarray, ratio: float = 2.0 / 3.0) -> np.ndarray:
    """Return a copy of angles (..., 20) with each finger's DIP set to ``ratio`` times its PIP.

    Healthy fingers flex the DIP about two thirds as much as the PIP when they move freely
    (the coupling the Shadow Hand builds in with its J1/J2 tendon); the thumb is unchanged.

    Example:
        >>> a = couple_dip(fist())
        >>> round(float(a[ANGLE_INDEX["ring_dip"]] / a[ANGLE_INDEX["ring_pip"]]), 3)
        0.667
    """
    out = np.array(angles, dtype=float, copy=True)
    for finger in FINGERS[1:]:
        s = FINGER_ANGLE_SLICES[finger]
        out[..., s.start + 3] = ratio * out[..., s.start + 2]
    return out


# --------------------------------------------------------------------------------------
# The kinematic hand
# --------------------------------------------------------------------------------------

# Buchholz, Armstrong & Goldstein (1992), "Anthropometric data for describing the kinematics
# of the human hand", Ergonomics 35(3):261-273, Table of segment lengths between joint
# centres as fractions of hand length (distal wrist crease to the tip of the middle finger).
# Per finger: wrist -> MCP (thumb: wrist -> CMC), then the three segments of the chain
# (thumb: metacarpal, proximal, distal phalanx). The middle finger sums to 0.990.
BUCHHOLZ_1992: dict[str, tuple[float, float, float, float]] = {
    "thumb": (0.118, 0.251, 0.196, 0.158),
    "index": (0.463, 0.245, 0.143, 0.097),
    "middle": (0.446, 0.266, 0.170, 0.108),
    "ring": (0.421, 0.244, 0.165, 0.107),
    "little": (0.414, 0.204, 0.117, 0.093),
}

# Radio-ulnar offsets of the chain bases from the axis wrist -> middle MCP, as fractions of
# hand length (+ toward the thumb). Derived, not measured: knuckle spacing of about 19 mm on
# a 0.19 m hand (MCP heads across a metacarpal breadth of about 0.45 hand length), and the
# thumb CMC about 55 deg radial of the hand axis. Only the distances from the wrist above
# come from Buchholz et al.; these offsets only place the points on that distance.
_BASE_LATERAL = {"thumb": 0.097, "index": 0.105, "middle": 0.0, "ring": -0.095, "little": -0.185}
# Palmar offsets (+z) giving the transverse metacarpal arch: the middle MCP is the dorsal apex
# and the little finger's MCP sits lowest; the trapezium lies palmar of the finger CMCs.
_BASE_PALMAR = {"thumb": 0.02, "index": 0.01, "middle": 0.0, "ring": 0.01, "little": 0.025}
# Direction of each straight finger at zero abduction, radial positive [deg]: a slight fan.
_REST_SPLAY_DEG = {"index": 5.0, "middle": 0.0, "ring": -5.0, "little": -10.0}
# Thumb metacarpal at rest [deg]: this far radial of the hand axis, tilted this far out of
# the palm plane toward the palm, and rolled (pronated) so that its flexion curls the thumb
# across the palm rather than straight down into it.
_THUMB_SPLAY_DEG = 50.0
_THUMB_PALMAR_DEG = 10.0
_THUMB_ROLL_DEG = 60.0


def _rot_x(angle: np.ndarray) -> np.ndarray:
    """Rotations about x, shape (..., 3, 3); positive angles turn +y toward +z."""
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack(
        [
            np.stack([one, zero, zero], -1),
            np.stack([zero, c, -s], -1),
            np.stack([zero, s, c], -1),
        ],
        -2,
    )


def _rot_y(angle: np.ndarray) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack(
        [
            np.stack([c, zero, s], -1),
            np.stack([zero, one, zero], -1),
            np.stack([-s, zero, c], -1),
        ],
        -2,
    )


def _rot_z(angle: np.ndarray) -> np.ndarray:
    """Rotations about z, shape (..., 3, 3); positive angles turn +y toward -x."""
    c, s = np.cos(angle), np.sin(angle)
    one, zero = np.ones_like(c), np.zeros_like(c)
    return np.stack(
        [
            np.stack([c, -s, zero], -1),
            np.stack([s, c, zero], -1),
            np.stack([zero, zero, one], -1),
        ],
        -2,
    )


#: A rigid pose (position (3,) [m], rotation (3, 3)) or batches of them ((T, 3), (T, 3, 3)).
WristPose = tuple[np.ndarray, np.ndarray]


@dataclass(frozen=True)
class HumanHand:
    """A kinematic right human hand of adult proportions that outputs MediaPipe keypoints.

    Hand frame: origin at the wrist (keypoint 0), +y from the wrist toward the middle
    finger's MCP, +x toward the thumb (radial), +z out of the palm (palmar), so that
    flexion moves the fingers toward +z. The frame is right-handed.

    Segment lengths are Buchholz, Armstrong & Goldstein (1992), "Anthropometric data for
    describing the kinematics of the human hand", Ergonomics 35(3):261-273: joint-centre
    distances as fractions of hand length (:data:`BUCHHOLZ_1992`), scaled by
    ``hand_length`` (0.19 m, an adult male hand). For the default hand [mm]:

    ======  ============  ================  ===============  ==============
    finger  wrist-base    proximal          middle           distal
    ======  ============  ================  ===============  ==============
    thumb   22.4 (CMC)    47.7 (metacarp.)  37.2 (proximal)  30.0 (distal)
    index   88.0          46.6              27.2             18.4
    middle  84.7          50.5              32.3             20.5
    ring    80.0          46.4              31.4             20.3
    little  78.7          38.8              22.2             17.7
    ======  ============  ================  ===============  ==============

    These differ from the Shadow Hand's (proximal 45, middle 25, distal 26 mm; thumb 38,
    32, 27.5 mm) as real hands do: the human distal phalanges are 5-8 mm shorter, the
    middle and ring middle phalanges 6-7 mm longer, the little finger's proximal phalanx
    6 mm shorter and the thumb metacarpal 10 mm longer; the index and ring proximal
    phalanges happen to be within 2 mm of the robot's. The distances from the wrist are
    Buchholz's too; the radio-ulnar and palmar placement of the bases on those distances is
    derived (about 19 mm knuckle spacing, a slight transverse arch), not measured.

    Joints: each finger has MCP flexion and abduction (abduction first, about the palm
    normal, positive toward the thumb; then flexion about the finger's lateral axis), then
    PIP and DIP flexion about the same lateral axis. The thumb has CMC flexion and
    abduction (about the metacarpal's own rest axes, positive abduction away from the
    index), MCP and IP flexion. The angle layout is :data:`ANGLE_NAMES`.

    Attributes:
        hand_length: Distal wrist crease to middle fingertip [m].

    Example:
        >>> hand = HumanHand()
        >>> points = hand.keypoints(open_hand())
        >>> points.shape
        (21, 3)
        >>> round(float(np.linalg.norm(points[12] - points[0])), 3)  # open hand ~ length
        0.188
    """

    hand_length: float = 0.19

    def __post_init__(self) -> None:
        if not 0.1 <= self.hand_length <= 0.3:
            raise InvalidParameter(
                f"hand_length must be an adult hand's length in metres (0.1-0.3 m), got "
                f"{self.hand_length!r}; an adult male hand is about 0.19 m."
            )

    # ---- geometry --------------------------------------------------------------------
    def segment_lengths(self) -> dict[str, np.ndarray]:
        """Return per finger the three lengths along its keypoint chain [m].

        The chain is :data:`qpretarget.keypoints.FINGER_CHAINS`: thumb CMC-MCP, MCP-IP,
        IP-tip; fingers MCP-PIP, PIP-DIP, DIP-tip.

        Example:
            >>> np.round(HumanHand().segment_lengths()["index"] * 1000, 1)
            array([46.6, 27.2, 18.4])
        """
        return {f: self.hand_length * np.array(c[1:]) for f, c in BUCHHOLZ_1992.items()}

    def base_positions(self) -> dict[str, np.ndarray]:
        """Return per finger the first point of its chain (thumb CMC, finger MCP) [m].

        Each lies at Buchholz's distance from the wrist, at the derived radio-ulnar and
        palmar offsets.

        Example:
            >>> base = HumanHand().base_positions()
            >>> round(float(np.linalg.norm(base["middle"])), 4)
            0.0847
        """
        out = {}
        for finger, coeffs in BUCHHOLZ_1992.items():
            distance = coeffs[0] * self.hand_length
            x = _BASE_LATERAL[finger] * self.hand_length
            z = _BASE_PALMAR[finger] * self.hand_length
            out[finger] = np.array([x, np.sqrt(distance**2 - x**2 - z**2), z])
        return out

    def _base_rotations(self) -> dict[str, np.ndarray]:
        out = {f: _rot_z(np.array(-_REST_SPLAY_DEG[f] * _DEG)) for f in FINGERS[1:]}
        # Thumb: splay radially in the palm plane, tilt toward the palm, then roll about the
        # metacarpal so that its flexion (local +z) points across the palm.
        out["thumb"] = (
            _rot_z(np.array(-_THUMB_SPLAY_DEG * _DEG))
            @ _rot_x(np.array(_THUMB_PALMAR_DEG * _DEG))
            @ _rot_y(np.array(-_THUMB_ROLL_DEG * _DEG))
        )
        return out

    # ---- forward kinematics ------------------------------------------------------------
    def keypoints(
        self,
        angles: np.ndarray,
        wrist_pose: WristPose | None = None,
        check_limits: bool = True,
    ) -> np.ndarray:
        """Return the 21 MediaPipe keypoints for joint angles, in metres.

        Args:
            angles: Joint angles [rad], shape (20,) or (T, 20), layout :data:`ANGLE_NAMES`.
            wrist_pose: Optional (position [m], rotation matrix) of the hand frame in the
                world: ``world = R @ p_hand + position``. Shapes (3,), (3, 3) or batched
                (T, 3), (T, 3, 3). None keeps the hand frame.
            check_limits: Raise when an angle leaves the human ranges
                (:data:`ANGLE_LOWER`, :data:`ANGLE_UPPER`).

        Returns:
            Keypoints of shape (21, 3) or (T, 21, 3) [m], MediaPipe order.

        Raises:
            InvalidParameter: Wrong shapes, or angles out of range with check_limits.

        Example:
            >>> hand = HumanHand()
            >>> pose = (np.array([0.5, 0.0, 0.3]), np.eye(3))
            >>> hand.keypoints(neutral(), pose)[0]
            array([0.5, 0. , 0.3])
        """
        angles = np.asarray(angles, dtype=float)
        if angles.shape[-1:] != (NUM_ANGLES,) or angles.ndim > 2:
            raise InvalidParameter(
                f"angles must have shape (20,) or (T, 20) in the ANGLE_NAMES layout, got "
                f"{angles.shape}."
            )
        if check_limits and not angles_in_range(angles):
            bad = np.nonzero(
                np.any(
                    (angles < ANGLE_LOWER) | (angles > ANGLE_UPPER),
                    axis=tuple(range(angles.ndim - 1)),
                )
            )[0]
            names = ", ".join(ANGLE_NAMES[i] for i in bad)
            raise InvalidParameter(
                f"Joint angles outside the human ranges: {names}. Use clip_angles(), or pass "
                "check_limits=False to pose the hand anyway."
            )
        lead = angles.shape[:-1]
        points = np.zeros(lead + (NUM_KEYPOINTS, 3))
        bases = self.base_positions()
        rotations = self._base_rotations()
        lengths = self.segment_lengths()
        for finger in FINGERS:
            a = angles[..., FINGER_ANGLE_SLICES[finger]]
            chain = FINGER_CHAINS[finger]
            # Abduction about the local palm normal (positive toward the thumb for the
            # fingers, away from the index for the thumb), then flexion about local x.
            rot = rotations[finger] @ _rot_z(-a[..., 1]) @ _rot_x(a[..., 0])
            point = np.broadcast_to(bases[finger], lead + (3,))
            points[..., chain[0], :] = point
            for k in range(3):
                if k > 0:
                    rot = rot @ _rot_x(a[..., k + 1])
                point = point + rot[..., :, 1] * lengths[finger][k]
                points[..., chain[k + 1], :] = point
        if wrist_pose is not None:
            points = apply_pose(points, wrist_pose)
        return points


def apply_pose(points: np.ndarray, pose: WristPose) -> np.ndarray:
    """Map points (..., N, 3) from the hand frame to the world: ``R @ p + position``.

    Args:
        points: Points in the hand frame [m], shape (N, 3) or (T, N, 3).
        pose: (position [m], rotation matrix), shapes (3,), (3, 3) or (T, 3), (T, 3, 3).

    Example:
        >>> apply_pose(np.zeros((1, 3)), (np.ones(3), np.eye(3)))
        array([[1., 1., 1.]])
    """
    position = np.asarray(pose[0], dtype=float)
    rotation = np.asarray(pose[1], dtype=float)
    if position.shape[-1:] != (3,) or rotation.shape[-2:] != (3, 3):
        raise InvalidParameter(
            f"A pose is (position (3,), rotation (3, 3)), optionally batched; got shapes "
            f"{position.shape} and {rotation.shape}."
        )
    return np.einsum("...ij,...nj->...ni", rotation, points) + position[..., None, :]


# --------------------------------------------------------------------------------------
# Trajectories
# --------------------------------------------------------------------------------------


@dataclass
class Trajectory:
    """A dense ground-truth hand trajectory.

    Attributes:
        t: Sample times [s], shape (T,), strictly increasing, from 0.
        keypoints: Keypoints [m], shape (T, 21, 3), MediaPipe order, world frame.
        name: Which generator made it ("slow", "fast", "step", ...).
        angles: Joint angles [rad], shape (T, 20), layout :data:`ANGLE_NAMES`.
        wrist_position: Hand-frame origin in the world [m], shape (T, 3).
        wrist_rotation: Hand-frame orientation in the world, shape (T, 3, 3).
        meta: Generator settings and event times [s] (e.g. ``step_time``).

    Example:
        >>> traj = step_trajectory(duration=2.0, rate=10.0, step_time=1.0)
        >>> traj.t.shape, traj.keypoints.shape, traj.meta["step_time"]
        ((21,), (21, 21, 3), 1.0)
    """

    t: np.ndarray
    keypoints: np.ndarray
    name: str
    angles: np.ndarray | None = None
    wrist_position: np.ndarray | None = None
    wrist_rotation: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def rate(self) -> float:
        """Sample rate [Hz] (the median of 1/dt).

        Example:
            >>> step_trajectory(duration=1.0, rate=100.0, step_time=0.5).rate
            100.0
        """
        return float(np.round(1.0 / np.median(np.diff(self.t)), 9))

    @property
    def duration(self) -> float:
        """Time from the first to the last sample [s].

        Example:
            >>> step_trajectory(duration=3.0, rate=10.0).duration
            3.0
        """
        return float(self.t[-1] - self.t[0])


def _check_timing(duration: float, rate: float) -> np.ndarray:
    if not np.isfinite(duration) or duration <= 0:
        raise InvalidParameter(f"duration must be a positive number of seconds, got {duration!r}.")
    if not np.isfinite(rate) or rate <= 0:
        raise InvalidParameter(f"rate must be a positive number of Hz, got {rate!r}.")
    n = int(round(duration * rate))
    if n < 1:
        raise InvalidParameter(
            f"duration * rate gives no samples ({duration} s at {rate} Hz); raise either."
        )
    return np.arange(n + 1) / rate


def _min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 0 -> 1 over s in [0, 1] (zero velocity and acceleration at ends)."""
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s**2)


def _wrist_motion(
    t: np.ndarray,
    rng: np.random.Generator,
    enabled: bool,
    translation: float = 0.03,
    rotation_deg: float = 20.0,
) -> tuple[np.ndarray, np.ndarray]:
    """A slow wrist path: each axis a sinusoid of 0.05-0.15 Hz, |rotation| <= rotation_deg."""
    from scipy.spatial.transform import Rotation

    if not enabled:
        return np.zeros((t.size, 3)), np.broadcast_to(np.eye(3), (t.size, 3, 3)).copy()
    freq = rng.uniform(0.05, 0.15, size=(2, 3))
    phase = rng.uniform(0.0, 2.0 * np.pi, size=(2, 3))
    # sin(wt + phase) - sin(phase) starts every path at the identity pose, like the fingers.
    wave = np.sin(2 * np.pi * freq[:, None, :] * t[None, :, None] + phase[:, None, :])
    wave = wave - np.sin(phase)[:, None, :]
    # Each axis moves at most 2x its amplitude; divide so the norm stays within the budget.
    position = wave[0] * translation / (2.0 * np.sqrt(3.0))
    rotvec = wave[1] * (rotation_deg * _DEG) / (2.0 * np.sqrt(3.0))
    return position, Rotation.from_rotvec(rotvec).as_matrix()


def _finish(
    name: str,
    t: np.ndarray,
    angles: np.ndarray,
    hand: HumanHand | None,
    wrist: tuple[np.ndarray, np.ndarray],
    meta: dict[str, Any],
) -> Trajectory:
    hand = hand or HumanHand()
    keypoints = hand.keypoints(angles, wrist_pose=wrist)
    meta = {"hand_length": hand.hand_length, **meta}
    return Trajectory(t, keypoints, name, angles, wrist[0], wrist[1], meta)


def slow_trajectory(
    duration: float = 20.0,
    rate: float = 100.0,
    wrist_motion: bool = False,
    seed: int = 0,
    hand: HumanHand | None = None,
) -> Trajectory:
    """Return a trajectory like the paper's Fig. 6: one smooth closure, one sudden change.

    Timeline (as fractions of ``duration``; for 20 s): the hand is open and still until
    0.1 (2 s); the fingers close smoothly (minimum jerk) to a half grasp until 0.35 (7 s);
    they hold; at 0.5 (10 s) they snap in one sample to a fuller grasp (fingertips jump
    4-7 cm; the middle finger flexes most, as in Fig. 6 where the robot cannot follow it);
    then hold until the end. The seed perturbs both postures by up to ±5 deg per joint and
    sets the wrist path. DIP = 2/3 PIP.

    Args:
        duration: Length [s].
        rate: Sample rate [Hz].
        wrist_motion: Add a slow wrist path (a few cm, up to 20 deg) for the arm.
        seed: Seed of the posture perturbations and the wrist path.
        hand: The human hand; default :class:`HumanHand`.

    Returns:
        The trajectory; ``meta`` holds ``closure`` (start, end) and ``step_time`` [s].

    Example:
        >>> traj = slow_trajectory(duration=2.0, rate=20.0)
        >>> traj.meta["step_time"]
        1.0
    """
    t = _check_timing(duration, rate)
    rng = np.random.default_rng(seed)
    half = _from_degrees((20.0, 20.0, 20.0, 25.0), (40.0, 0.0, 55.0, 0.0))
    full = _from_degrees((30.0, 10.0, 30.0, 40.0), (65.0, 0.0, 80.0, 0.0))
    full[ANGLE_INDEX["middle_mcp_flex"]] = 80 * _DEG
    full[ANGLE_INDEX["middle_pip"]] = 95 * _DEG
    half = couple_dip(clip_angles(half + rng.uniform(-5, 5, NUM_ANGLES) * _DEG * (half != 0)))
    full = couple_dip(clip_angles(full + rng.uniform(-5, 5, NUM_ANGLES) * _DEG * (full != 0)))
    closure = (0.1 * duration, 0.35 * duration)
    step_time = 0.5 * duration
    blend = _min_jerk((t - closure[0]) / (closure[1] - closure[0]))[:, None]
    angles = open_hand() + blend * (half - open_hand())
    angles = np.where((t >= step_time)[:, None], full, angles)
    wrist = _wrist_motion(t, rng, wrist_motion)
    meta = {"closure": closure, "step_time": step_time, "seed": seed, "wrist_motion": wrist_motion}
    return _finish("slow", t, angles, hand, wrist, meta)


# Range each flexion follows in the fast trajectory [deg] (inside the human ranges, short of
# the extremes where real fingers slow down).
_FAST_FINGER_FLEX_DEG = ((5.0, 75.0), (5.0, 90.0))  # MCP, PIP
_FAST_THUMB_DEG = ((0.0, 30.0), (5.0, 35.0), (0.0, 35.0), (0.0, 45.0))  # CMC f, CMC a, MCP, IP


def fast_trajectory(
    duration: float = 20.0,
    rate: float = 100.0,
    wrist_motion: bool = False,
    seed: int = 0,
    hand: HumanHand | None = None,
    frequency_range: tuple[float, float] = (0.3, 1.0),
) -> Trajectory:
    """Return a trajectory like the paper's Fig. 7: every finger in constant motion.

    Each finger follows its own sum of two sinusoids (frequencies drawn in
    ``frequency_range`` Hz, random phases, weights 0.6 and 0.4) mapped onto a flexion range
    (MCP 5-75 deg, PIP 5-90 deg, DIP = 2/3 PIP; thumb CMC 0-30, MCP 0-35, IP 0-45 deg), the
    PIP lagging the MCP by 0.4 rad of phase as in a natural curl; abduction sways by
    ±8 deg at 0.2-0.4 Hz (thumb CMC abduction 5-35 deg). Over the first second the motion
    fades in from the open hand, which is where the paper's trajectories start.

    Args:
        duration: Length [s].
        rate: Sample rate [Hz].
        wrist_motion: Add a slow wrist path (a few cm, up to 20 deg) for the arm.
        seed: Seed of the frequencies, phases and the wrist path.
        hand: The human hand; default :class:`HumanHand`.
        frequency_range: Band of the finger sinusoids [Hz].

    Returns:
        The trajectory; ``meta`` holds the drawn ``frequencies`` [Hz], per finger.

    Example:
        >>> traj = fast_trajectory(duration=2.0, rate=20.0)
        >>> bool(angles_in_range(traj.angles))
        True
    """
    t = _check_timing(duration, rate)
    lo_f, hi_f = frequency_range
    if not 0 < lo_f <= hi_f:
        raise InvalidParameter(
            f"frequency_range must be 0 < low <= high Hz, got {frequency_range}."
        )
    rng = np.random.default_rng(seed)
    freqs = rng.uniform(lo_f, hi_f, size=(len(FINGERS), 2))
    phases = rng.uniform(0.0, 2.0 * np.pi, size=(len(FINGERS), 2))
    sway_freq = rng.uniform(0.2, 0.4, size=len(FINGERS))
    sway_phase = rng.uniform(0.0, 2.0 * np.pi, size=len(FINGERS))

    def signal(i: int, lag: float = 0.0) -> np.ndarray:
        """Finger i's curl signal in [-1, 1], delayed by ``lag`` rad of phase."""
        w = 2.0 * np.pi * freqs[i]
        return 0.6 * np.sin(w[0] * t + phases[i, 0] - lag) + 0.4 * np.sin(
            w[1] * t + phases[i, 1] - lag
        )

    def to_range(s: np.ndarray, bounds_deg: tuple[float, float]) -> np.ndarray:
        lo, hi = bounds_deg
        return (lo + (hi - lo) * 0.5 * (s + 1.0)) * _DEG

    angles = np.zeros((t.size, NUM_ANGLES))
    sway = [np.sin(2 * np.pi * sway_freq[i] * t + sway_phase[i]) for i in range(len(FINGERS))]
    angles[:, 0] = to_range(signal(0), _FAST_THUMB_DEG[0])
    angles[:, 1] = to_range(sway[0], _FAST_THUMB_DEG[1])
    angles[:, 2] = to_range(signal(0, 0.4), _FAST_THUMB_DEG[2])
    angles[:, 3] = to_range(signal(0, 0.8), _FAST_THUMB_DEG[3])
    for i, finger in enumerate(FINGERS[1:], start=1):
        k = FINGER_ANGLE_SLICES[finger].start
        angles[:, k] = to_range(signal(i), _FAST_FINGER_FLEX_DEG[0])
        angles[:, k + 1] = 8.0 * _DEG * sway[i]
        angles[:, k + 2] = to_range(signal(i, 0.4), _FAST_FINGER_FLEX_DEG[1])
    angles = couple_dip(angles)
    fade = _min_jerk(t / min(1.0, 0.5 * t[-1]))[:, None]
    angles = open_hand() + fade * (angles - open_hand())
    wrist = _wrist_motion(t, rng, wrist_motion)
    meta = {
        "frequencies": {f: tuple(map(float, freqs[i])) for i, f in enumerate(FINGERS)},
        "seed": seed,
        "wrist_motion": wrist_motion,
    }
    return _finish("fast", t, angles, hand, wrist, meta)


def step_trajectory(
    duration: float = 5.0,
    rate: float = 100.0,
    step_time: float | None = None,
    step_size: float = 0.6,
    wrist_motion: bool = False,
    seed: int = 0,
    hand: HumanHand | None = None,
) -> Trajectory:
    """Return an open hand whose four fingers flex in one step at a known time.

    Before ``step_time`` every angle is that of :func:`open_hand`; from the first sample at
    or after it, the MCP and PIP flexion of the index, middle, ring and little fingers are
    ``step_size`` rad and their DIP 2/3 of that; the thumb does not move. Useful to measure
    the lag of a filter or controller (time to reach 63 % or 90 % of the step).

    Args:
        duration: Length [s].
        rate: Sample rate [Hz].
        step_time: Time of the step [s]; default ``duration / 5`` (1 s for 5 s).
        step_size: Flexion step of MCP and PIP [rad] (0.6 rad = 34 deg by default), in
            (0, 1.5].
        wrist_motion: Add a slow wrist path (a few cm, up to 20 deg).
        seed: Seed of the wrist path (the step itself is deterministic).
        hand: The human hand; default :class:`HumanHand`.

    Returns:
        The trajectory; ``meta`` holds ``step_time`` [s] and ``step_size`` [rad].

    Example:
        >>> traj = step_trajectory(duration=2.0, rate=10.0, step_time=0.5)
        >>> int(np.argmax(np.diff(traj.angles[:, ANGLE_INDEX["index_pip"]]))) + 1
        5
    """
    t = _check_timing(duration, rate)
    step_time = duration / 5.0 if step_time is None else float(step_time)
    if not 0 < step_time < t[-1]:
        raise InvalidParameter(
            f"step_time must lie inside the trajectory (0, {t[-1]}) s, got {step_time}."
        )
    if not 0 < step_size <= 1.5:
        raise InvalidParameter(
            f"step_size must be in (0, 1.5] rad to stay inside the human ranges, got {step_size}."
        )
    after = open_hand()
    for finger in FINGERS[1:]:
        k = FINGER_ANGLE_SLICES[finger].start
        after[k] = after[k + 2] = step_size
    after = couple_dip(after)
    angles = np.where((t >= step_time)[:, None], after, open_hand())
    wrist = _wrist_motion(t, np.random.default_rng(seed), wrist_motion)
    meta = {
        "step_time": step_time,
        "step_size": step_size,
        "seed": seed,
        "wrist_motion": wrist_motion,
    }
    return _finish("step", t, angles, hand, wrist, meta)


#: Registered trajectory generators by name (see :func:`make_trajectory`).
TRAJECTORIES: dict[str, Callable[..., Trajectory]] = {
    "slow": slow_trajectory,
    "fast": fast_trajectory,
    "step": step_trajectory,
}


def make_trajectory(name: str, **kwargs: Any) -> Trajectory:
    """Build a registered trajectory by name, passing keyword arguments to its generator.

    Raises:
        UnknownTrajectory: ``name`` is not in :data:`TRAJECTORIES` (the message lists them).

    Example:
        >>> make_trajectory("fast", duration=1.0, rate=10.0).name
        'fast'
    """
    try:
        generator = TRAJECTORIES[name]
    except KeyError:
        raise UnknownTrajectory(name, TRAJECTORIES) from None
    return generator(**kwargs)


# --------------------------------------------------------------------------------------
# HPE sampling
# --------------------------------------------------------------------------------------

#: What :func:`sample_hpe` does with a lost frame: a NaN frame, or no frame.
DropoutMode = Literal["nan", "drop"]
DROPOUT_MODES: tuple[DropoutMode, ...] = ("nan", "drop")


def sample_hpe(
    trajectory: Trajectory,
    rate: float,
    noise_std: float = 0.0,
    dropout: float = 0.0,
    jitter: float = 0.0,
    seed: int = 0,
    dropout_mode: DropoutMode = "nan",
) -> tuple[np.ndarray, np.ndarray]:
    """Sample an HPE stream from a dense trajectory.

    Nominal times are ``t0 + k / rate`` up to the trajectory's end. Keypoints are linearly
    interpolated from the dense samples, then corrupted:

    - ``jitter``: each time moves by a Gaussian offset of this std [s], clipped to
      ±0.45/rate so that times stay strictly increasing, and to the trajectory's span;
    - ``noise_std``: i.i.d. Gaussian noise on every coordinate [m];
    - ``dropout``: exactly ``round(dropout * N)`` frames, chosen at random, are lost:
      replaced by NaN frames with ``dropout_mode="nan"`` (so downstream can count the
      skips) or removed with ``dropout_mode="drop"``.

    Jitter, noise and dropouts draw from independent streams of ``seed``, so the same
    frames drop whatever the noise level.

    Args:
        trajectory: The dense ground truth.
        rate: HPE rate [Hz] (the paper uses 5 and 2.5 Hz; a webcam gives 30 Hz).
        noise_std: Std of the coordinate noise [m].
        dropout: Fraction of frames lost, in [0, 1).
        jitter: Std of the timing jitter [s].
        seed: Seed of every random draw.
        dropout_mode: "nan" or "drop".

    Returns:
        ``(hpe_t, keypoints)``: times [s], shape (N,), and keypoints [m], (N, 21, 3).

    Raises:
        InvalidParameter: A parameter is out of its range.

    Example:
        >>> traj = step_trajectory(duration=2.0, rate=100.0)
        >>> hpe_t, frames = sample_hpe(traj, rate=2.5, dropout=0.2)
        >>> hpe_t.shape, int(np.isnan(frames[:, 0, 0]).sum())
        ((6,), 1)
    """
    if not np.isfinite(rate) or rate <= 0:
        raise InvalidParameter(f"HPE rate must be a positive number of Hz, got {rate!r}.")
    if not noise_std >= 0:
        raise InvalidParameter(f"noise_std must be >= 0 m, got {noise_std!r}.")
    if not 0 <= dropout < 1:
        raise InvalidParameter(f"dropout must be a fraction in [0, 1), got {dropout!r}.")
    if not jitter >= 0:
        raise InvalidParameter(f"jitter must be >= 0 s, got {jitter!r}.")
    if dropout_mode not in DROPOUT_MODES:
        raise InvalidParameter(
            f"dropout_mode must be one of {DROPOUT_MODES}, got {dropout_mode!r}."
        )
    t_dense = np.asarray(trajectory.t, dtype=float)
    dense = np.asarray(trajectory.keypoints, dtype=float)
    rng_jitter, rng_noise, rng_drop = (
        np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)
    )
    t0, t1 = float(t_dense[0]), float(t_dense[-1])
    # A small tolerance keeps the last nominal sample when duration * rate is an integer.
    count = int(np.floor((t1 - t0) * rate + 1e-9)) + 1
    hpe_t = t0 + np.arange(count) / rate
    if jitter > 0:
        offset = np.clip(rng_jitter.normal(0.0, jitter, count), -0.45 / rate, 0.45 / rate)
        hpe_t = np.clip(hpe_t + offset, t0, t1)
    frames = _interpolate(t_dense, dense, hpe_t)
    if noise_std > 0:
        frames = frames + rng_noise.normal(0.0, noise_std, frames.shape)
    lost = np.zeros(count, dtype=bool)
    n_lost = int(round(dropout * count))
    if n_lost:
        lost[rng_drop.choice(count, size=n_lost, replace=False)] = True
    if dropout_mode == "nan":
        frames[lost] = np.nan
        return hpe_t, frames
    return hpe_t[~lost], frames[~lost]


def _interpolate(t: np.ndarray, values: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Linear interpolation of values (T, ...) at query times, clamped to the ends."""
    if t.size < 2:
        return np.repeat(values[:1], query.size, axis=0)
    i = np.clip(np.searchsorted(t, query, side="right") - 1, 0, t.size - 2)
    w = np.clip((query - t[i]) / (t[i + 1] - t[i]), 0.0, 1.0)
    w = w.reshape((-1,) + (1,) * (values.ndim - 1))
    return (1.0 - w) * values[i] + w * values[i + 1]
