r"""Grasp demonstrations: a synthetic human hand reaches an object, closes on it, lifts it.

The hand is :class:`~qpretarget.synth.HumanHand` (human proportions, human joint ranges)
and the stream is :func:`~qpretarget.synth.sample_hpe` (rate, noise, dropouts), so a
demonstration is an HPE recording like any other; only the motion is new. It is built
from the object's geometry as the scene gives it (box, cylinder, sphere, capsule or
ellipsoid, at its real size):

1. *hold* at the start, the hand where the robot's palm is at its home pose;
2. *reach* to a pre-grasp pose, then *approach* the object, palm first: from above for a
   top grasp (the palm onto the object's top, fingers pointing away from the robot, the
   thumb spread), from the side for a side power grasp (palm facing the object, fingers
   horizontal, thumb up); :func:`grasp_kind` picks the one that fits;
3. *close*: each finger flexes along its path from open to closed until it meets the
   object's surface (a human finger of 9 mm radius against the object's signed distance
   field), and stops there, as a hand that touches does;
4. *lift* by :attr:`GraspPlan.lift` and *hold* it up, then *open* the hand.

The grasp pose is placed so that the *robot's* palm, as the retargeting registers it,
meets the object (at :attr:`GraspPlan.top_standoff` or :attr:`GraspPlan.standoff`): the
palm pose maps rigidly from human to robot,
while the fingers are scaled, so where the robot's fingertips land is the retargeting's
own result. Everything is deterministic for a seed.

Example:
    >>> from qpretarget.sim import Scene
    >>> from qpretarget.sim.demonstrations import grasp_demonstration
    >>> scene = Scene.load("shadow_ur10_table")
    >>> obj = scene.objects["can"]
    >>> demo = grasp_demonstration(scene.robot_model(), obj, obj.position, obj.quat)
    >>> demo.trajectory.keypoints.shape[1:], demo.phases["lift"][0] > demo.phases["close"][0]
    ((21, 3), True)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ..exceptions import InvalidParameter
from ..keypoints import FINGER_CHAINS, FINGERS, TIP_INDICES
from ..models import RobotModel
from ..preprocess import Preprocessor
from ..synth import (
    ANGLE_LOWER,
    ANGLE_UPPER,
    FINGER_ANGLE_SLICES,
    HumanHand,
    Trajectory,
    _min_jerk,
    sample_hpe,
)
from .scene import SceneObject

#: Radius of a human finger for contact [m]: about half the 16-20 mm breadth of adult
#: middle phalanges (Greiner 1991, US Army hand anthropometry, via Buchholz et al. 1992).
HUMAN_FINGER_RADIUS = 0.009

#: Open and closed angles [deg] of each chain: (thumb CMC flex, CMC abd, MCP, IP) and
#: (finger MCP flex, MCP abd, PIP, DIP). Closed is a power grasp's wrap (near the human
#: ranges' ends); the thumb closes across the palm toward the index and middle fingers.
_OPEN_DEG = {"thumb": (5.0, 20.0, 5.0, 5.0), "finger": (5.0, 0.0, 5.0, 5.0)}
_CLOSED_DEG = {"thumb": (45.0, 40.0, 45.0, 70.0), "finger": (88.0, 0.0, 98.0, 65.0)}
#: The same for a top grasp: the hand comes down open, the thumb spread wide (extended
#: in the palm's plane, near the end of its range), so that nothing touches the object before the
#: palm is over it; the thumb closes toward the fingers under the palm.
_OPEN_DEG_TOP = {"thumb": (-15.0, 10.0, 0.0, 0.0), "finger": (0.0, 0.0, 5.0, 5.0)}
_CLOSED_DEG_TOP = {"thumb": (50.0, 30.0, 45.0, 70.0), "finger": (88.0, 0.0, 98.0, 65.0)}
#: A pinch: the thumb's and the fingers' tips meet in front of the palm (at the closed
#: angles the human thumb tip and the index and middle tips are about 1 cm apart), from a
#: hand held open, the thumb out from the palm.
_OPEN_DEG_PINCH = {"thumb": (0.0, 20.0, 0.0, 0.0), "finger": (0.0, 0.0, 5.0, 5.0)}
_CLOSED_DEG_PINCH = {"thumb": (40.0, 40.0, 20.0, 20.0), "finger": (60.0, 0.0, 50.0, 30.0)}
_GRASP_ANGLES_DEG = {"side": (_OPEN_DEG, _CLOSED_DEG), "top": (_OPEN_DEG_TOP, _CLOSED_DEG_TOP),
                     "pinch": (_OPEN_DEG_PINCH, _CLOSED_DEG_PINCH)}
#: The grasps a demonstration can make (:func:`grasp_kind`).
GRASP_KINDS: tuple[str, ...] = ("top", "pinch", "side")


def signed_distance(shape: str, size: np.ndarray, position: np.ndarray, rotation: np.ndarray,
                    points: np.ndarray) -> np.ndarray:
    """Signed distance [m] from points (..., 3) to a MuJoCo primitive (negative inside).

    ``size`` is MuJoCo's (half-sizes; radius and half-length); ``rotation`` (3, 3) the
    geom's world orientation. Exact for box, cylinder, sphere and capsule; an ellipsoid
    uses the usual first-order bound.

    Example:
        >>> float(signed_distance("sphere", np.array([0.05]), np.zeros(3), np.eye(3),
        ...                       np.array([0.1, 0.0, 0.0])))
        0.05
    """
    local = (np.asarray(points, dtype=float) - position) @ rotation
    if shape == "sphere":
        return np.linalg.norm(local, axis=-1) - size[0]
    if shape == "capsule":
        axial = np.clip(local[..., 2], -size[1], size[1])
        offset = local.copy()
        offset[..., 2] -= axial
        return np.linalg.norm(offset, axis=-1) - size[0]
    if shape == "box":
        q = np.abs(local) - size[:3]
        outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
        return outside + np.minimum(np.max(q, axis=-1), 0.0)
    if shape == "cylinder":
        radial = np.linalg.norm(local[..., :2], axis=-1) - size[0]
        axial = np.abs(local[..., 2]) - size[1]
        q = np.stack([radial, axial], axis=-1)
        return (np.linalg.norm(np.maximum(q, 0.0), axis=-1)
                + np.minimum(np.max(q, axis=-1), 0.0))
    if shape == "ellipsoid":
        radii = size[:3]
        k0 = np.linalg.norm(local / radii, axis=-1)
        k1 = np.linalg.norm(local / radii**2, axis=-1)
        return np.where(k1 > 0, k0 * (k0 - 1.0) / np.maximum(k1, 1e-12), -float(radii.min()))
    raise InvalidParameter(f"Unknown object shape {shape!r}.")


def support_extent(shape: str, size: np.ndarray, rotation: np.ndarray,
                   direction: np.ndarray) -> float:
    """How far the object reaches from its centre along a world ``direction`` [m].

    Example:
        >>> support_extent("box", np.array([0.02, 0.03, 0.04]), np.eye(3),
        ...                np.array([0.0, 1.0, 0.0]))
        0.03
    """
    local = rotation.T @ (np.asarray(direction, dtype=float)
                          / np.linalg.norm(direction))
    if shape == "sphere":
        return float(size[0])
    if shape == "box":
        return float(np.abs(local) @ size[:3])
    if shape == "cylinder":
        return float(size[0] * np.linalg.norm(local[:2]) + size[1] * abs(local[2]))
    if shape == "capsule":
        return float(size[0] + size[1] * abs(local[2]))
    return float(np.linalg.norm(size[:3] * local))  # ellipsoid


def _quat_to_matrix(quat: np.ndarray) -> np.ndarray:
    matrix = np.zeros(9)
    mujoco.mju_quat2Mat(matrix, np.asarray(quat, dtype=float) / np.linalg.norm(quat))
    return matrix.reshape(3, 3)


@dataclass
class GraspPlan:
    """Settings of a grasp demonstration (times in seconds, lengths in metres).

    Attributes:
        hold: Still at the start.
        reach: From the start to the pre-grasp pose.
        approach: From the pre-grasp pose to the grasp pose.
        close: Fingers from open to their contact.
        settle: Still, closed, before the lift.
        lift_time: The lift's duration.
        hold_up: Still at the top.
        open: The fingers open again (the end).
        lift: Height of the lift.
        grasp: ``"side"`` (a side power grasp), ``"top"`` (the palm on the object's top)
            or ``"auto"`` (top when the object fits under the hand; :func:`grasp_kind`).
        standoff: Gap between the robot's palm face and the object at the grasp.
        pregrasp: Distance of the pre-grasp pose from the grasp pose, back along the palm
            normal.
        grip_depth: Where the object's centre sits along the fingers, from the palm frame's
            origin (the wrist) toward the fingertips, in a side grasp.
        grip_height: How far the palm's centre line is above the object's centre in a
            side grasp (negative: below).
        top_grip_depth: ``grip_depth`` of a top grasp.
        top_offset: In a top grasp, how far the object's centre is off the palm's centre
            line toward the thumb.
        top_standoff: ``standoff`` of a top grasp (the palm just on the object's top).
        top_max_width: The widest object [m] grasped from the top by ``"auto"`` (its
            width along the direction the grasp squeezes it).
        top_max_pitch: The most a top grasp's palm pitches down toward the fingers [deg]
            to keep the arm off the table.
        arm_clearance: The least height [m] of the arm's geoms (wrist, forearm) above the
            table in a top grasp.
        pinch_max_height: The tallest object [m] (its vertical extent) that ``"auto"``
            pinches from above instead of grasping it with the palm on its top (which
            brings the robot's fingertips and wrist down to the table).
        pinch_drop: How far below the object's centre the pinch closes, as a share of the
            object's vertical half-extent: the fingers come down at an angle and meet a
            round object above their tips, so a pinch closed at the centre presses on its
            upper half.
        thumb_lag: In a top grasp, the thumb starts closing this fraction of the close
            phase after the fingers (negative: the fingers after the thumb).
        clearance: Lowest height of the palm frame above the object's support (keeps the
            little finger off the table).
        rate: Sample rate of the dense motion [Hz].
    """

    hold: float = 0.5
    reach: float = 2.0
    approach: float = 1.0
    close: float = 1.0
    settle: float = 0.5
    lift_time: float = 1.5
    hold_up: float = 3.0
    open: float = 0.8
    lift: float = 0.12
    grasp: str = "auto"
    standoff: float = 0.006
    pregrasp: float = 0.07
    grip_depth: float = 0.075
    grip_height: float = 0.0
    top_grip_depth: float = 0.08
    top_offset: float = 0.015
    top_standoff: float = 0.0
    top_max_width: float = 0.105
    top_max_pitch: float = 45.0
    pinch_max_height: float = 0.075
    pinch_drop: float = 0.5
    arm_clearance: float = 0.02
    thumb_lag: float = 0.5
    clearance: float = 0.06
    rate: float = 100.0

    @property
    def duration(self) -> float:
        """Length of the whole demonstration [s]."""
        return (self.hold + self.reach + self.approach + self.close + self.settle
                + self.lift_time + self.hold_up + self.open)


@dataclass
class GraspDemonstration:
    """A dense grasp motion and what it was made from.

    Attributes:
        trajectory: The dense ground truth (:class:`~qpretarget.synth.Trajectory`).
        phases: Start and end time [s] of each phase (``"reach"``, ``"close"``, ...).
        contact: Per finger, the closure (0 open .. 1 closed) of each of its three joint
            stages at which it wrapped onto the surface, or NaN when it closed fully
            without touching.
        object_position: The object's centre [m] the motion was made for.
        object_quat: Its orientation (w, x, y, z).
        grasp_palm: The robot palm pose (position, rotation) at the grasp.
    """

    trajectory: Trajectory
    phases: dict[str, tuple[float, float]]
    contact: dict[str, np.ndarray]
    object_position: np.ndarray
    object_quat: np.ndarray
    grasp_palm: tuple[np.ndarray, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    def hpe(self, rate: float = 30.0, noise_std: float = 0.002, dropout: float = 0.05,
            jitter: float = 0.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """The demonstration as an HPE stream (see :func:`~qpretarget.synth.sample_hpe`)."""
        return sample_hpe(self.trajectory, rate=rate, noise_std=noise_std, dropout=dropout,
                          jitter=jitter, seed=seed)


def _chain_angles(finger: str, closure: np.ndarray | float, grasp: str = "side") -> np.ndarray:
    """The four angles [rad] of a finger's chain at closure s (0 open .. 1 closed).

    ``closure`` is one number for the whole chain, or (..., 3) per stage: the first joint
    group (finger MCP flexion and abduction; thumb CMC), the middle joint (PIP; thumb MCP)
    and the last (DIP; thumb IP).
    """
    kind = "thumb" if finger == "thumb" else "finger"
    opened, closed = _GRASP_ANGLES_DEG[grasp]
    start = np.radians(opened[kind])
    end = np.radians(closed[kind])
    s = np.asarray(closure, dtype=float)
    if s.shape[-1:] != (3,):
        s = np.repeat(s[..., None], 3, axis=-1)
    per_joint = s[..., [0, 0, 1, 2]]
    return start + per_joint * (end - start)


def _finger_segments(hand: HumanHand, finger: str, angles_20: np.ndarray,
                     wrist: tuple[np.ndarray, np.ndarray]) -> list[np.ndarray]:
    """Points along each of a finger's three segments (3 arrays (6, 3)), in the world."""
    points = hand.keypoints(angles_20, wrist_pose=wrist, check_limits=False)
    chain = FINGER_CHAINS[finger]
    samples = np.linspace(0.0, 1.0, 6)
    return [points[a] + samples[:, None] * (points[b] - points[a])
            for a, b in zip(chain[:-1], chain[1:], strict=True)]


def _contact_closure(hand: HumanHand, finger: str, base_angles: np.ndarray,
                     wrist: tuple[np.ndarray, np.ndarray], distance,
                     grasp: str = "side") -> np.ndarray:
    """Per stage (3,), the closure at which the finger wraps onto the surface (NaN: none).

    The finger closes as a whole until a segment meets the surface; the joints proximal
    to that segment stop, the others go on closing, until the distal segment touches (or
    the joints reach their closed angles): a finger wrapping around an object.
    """
    stages = np.zeros(3)

    def touching(closure: np.ndarray, first: int) -> int:
        """The first segment (from ``first`` on) within a finger radius; -1 if none."""
        angles = base_angles.copy()
        angles[FINGER_ANGLE_SLICES[finger]] = _chain_angles(finger, closure, grasp)
        segments = _finger_segments(hand, finger, angles, wrist)
        for index in range(first, 3):
            if float(np.min(distance(segments[index]))) <= HUMAN_FINGER_RADIUS:
                return index
        return -1

    if touching(stages, 0) >= 0:
        return stages  # touching when open: stays open
    moving = 0  # stages from this one on still close
    touched = False
    while moving < 3:
        low = stages[moving]
        trial = stages.copy()
        hit = -1
        for s in np.linspace(low, 1.0, 41)[1:]:
            trial[moving:] = s
            hit = touching(trial, moving)
            if hit >= 0:
                break
        if hit < 0:
            stages[moving:] = 1.0
            break
        lower, upper = low, float(trial[moving])
        for _ in range(16):
            middle = 0.5 * (lower + upper)
            trial[moving:] = middle
            if touching(trial, moving) >= 0:
                upper = middle
            else:
                lower = middle
        stages[moving:] = lower
        touched = True
        if hit == 2:
            break
        moving = hit + 1
    if not touched:
        return np.full(3, np.nan)
    return stages


def palm_registration(robot: RobotModel, hand: HumanHand) -> tuple[np.ndarray, np.ndarray]:
    """The robot palm pose the retargeting gives the human hand at the identity wrist pose.

    The registration is rigid in the palm pose, so a human wrist pose :math:`W` gives the
    palm pose :math:`W P` (this :math:`P`); a wanted palm pose :math:`D` needs
    :math:`W = D P^{-1}`.
    """
    pre = Preprocessor(robot, alpha=1.0, hpe_to_world=(np.zeros(3), np.eye(3)))
    targets = pre.process(hand.keypoints(np.zeros(20)))
    assert targets is not None and targets.palm_position is not None
    assert targets.palm_rotation is not None
    return targets.palm_position.copy(), targets.palm_rotation.copy()


def _horizontal_candidates(rotation: np.ndarray, radial: np.ndarray) -> list[np.ndarray]:
    """Horizontal directions worth squeezing an object along: along and across each of
    the object's own axes (where a box's faces, a lying cylinder's axis and an
    ellipsoid's axes are), each pointing away from the robot's base (the fingers reach
    over the far side)."""
    up = np.array([0.0, 0.0, 1.0])
    candidates = []
    for axis in range(3):
        flat = rotation[:, axis] - up * rotation[2, axis]
        if np.linalg.norm(flat) > 0.5:
            flat = flat / np.linalg.norm(flat)
            candidates += [flat, np.cross(up, flat)]
    return [c if float(c @ radial) >= 0 else -c for c in candidates]


def squeeze_direction(obj: SceneObject, rotation: np.ndarray, radial: np.ndarray,
                      tie: float = 0.003, max_width: float | None = None
                      ) -> tuple[np.ndarray, float]:
    """The horizontal direction a top grasp squeezes ``obj`` along (its fingers point
    along it, away from the robot's base ``radial``) and the object's width along it [m].

    Of :func:`_horizontal_candidates` no wider than ``max_width``, the one nearest to
    ``radial`` (the hand turned least from its reach: turned across it, the robot's wrist
    comes down over the table's side); when none is, or without ``max_width``, the
    narrowest, widths within ``tie`` of it counting as narrow and of those the one
    nearest to ``radial`` taken.

    Example:
        >>> lying = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # axis x
        >>> from qpretarget.sim.scene import SceneObject
        >>> bottle = SceneObject("b", "j", "g", "cylinder", np.array([0.03, 0.09]),
        ...                      np.zeros(3), np.array([1.0, 0, 0, 0]), 0.3)
        >>> direction, width = squeeze_direction(bottle, lying, np.array([1.0, 0.0, 0.0]))
        >>> np.round(np.abs(direction), 3).tolist(), round(width, 3)  # across its axis
        ([0.0, 1.0, 0.0], 0.06)
    """
    candidates = _horizontal_candidates(rotation, radial)
    widths = [2.0 * support_extent(obj.shape, obj.size, rotation, c) for c in candidates]
    # The reach itself, where the object is as narrow along it as along its axes (a
    # sphere, a standing cylinder: round about the vertical).
    along_reach = 2.0 * support_extent(obj.shape, obj.size, rotation, radial)
    if not candidates or along_reach <= min(widths) + tie:
        candidates, widths = [radial, *candidates], [along_reach, *widths]
    fitting = [c for c, w in zip(candidates, widths, strict=True)
               if max_width is not None and w <= max_width]
    if fitting:
        best = max(fitting, key=lambda c: float(c @ radial))
        return best, float(2.0 * support_extent(obj.shape, obj.size, rotation, best))
    narrow = min(widths)
    best = max((c for c, w in zip(candidates, widths, strict=True) if w <= narrow + tie),
               key=lambda c: float(c @ radial))
    return best, float(2.0 * support_extent(obj.shape, obj.size, rotation, best))


def grasp_kind(obj: SceneObject, plan: GraspPlan, rotation: np.ndarray | None = None,
               support_height: float | None = None) -> str:
    """The grasp a demonstration uses for ``obj``: ``plan.grasp``, or for ``"auto"`` a top
    grasp when the object is no wider than :attr:`GraspPlan.top_max_width` along the
    direction the grasp squeezes it (:func:`squeeze_direction`; standing or lying) and a
    side power grasp otherwise.

    The top grasp (palm on the object's top, the fingers curled down over its far side,
    the thumb down its near side) holds a tennis ball, a drink can and an upright block
    with the thumb and the fingers pressing from opposite sides; the side grasp is for
    what is too wide for that.

    A low object (its top at most :attr:`GraspPlan.pinch_max_height` above
    ``support_height``, the surface under the hand; default: the object's own bottom) is
    pinched from above instead (:func:`grasp_palm`): a palm on its top would bring the
    robot's fingertips and wrist down onto the table.

    Example:
        >>> from qpretarget.sim import Scene
        >>> objects = Scene.load("shadow_ur10_table").objects  # on a table at 0.25 m
        >>> [grasp_kind(objects[name], GraspPlan(), support_height=0.25)
        ...  for name in ("ball", "can", "wood_block")]
        ['top', 'top', 'top']
        >>> grasp_kind(objects["ball"], GraspPlan())  # 67 mm, seen as on the table
        'pinch'
        >>> grasp_kind(objects["can"], GraspPlan(grasp="side"))
        'side'
    """
    if plan.grasp != "auto":
        return plan.grasp
    rotation = _quat_to_matrix(obj.quat) if rotation is None else rotation
    radial = np.array([obj.position[0], obj.position[1], 0.0])
    radial = (radial / np.linalg.norm(radial) if np.linalg.norm(radial) > 1e-6
              else np.array([1.0, 0.0, 0.0]))
    _, width = squeeze_direction(obj, rotation, radial, max_width=plan.top_max_width)
    if width > plan.top_max_width:
        return "side"
    up = np.array([0.0, 0.0, 1.0])
    top = float(obj.position[2]) + support_extent(obj.shape, obj.size, rotation, up)
    bottom = (float(obj.position[2]) - support_extent(obj.shape, obj.size, rotation, up)
              if support_height is None else float(support_height))
    return "pinch" if top - bottom <= plan.pinch_max_height else "top"


def pinch_geometry(robot: RobotModel, hand: HumanHand, width: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Where a pinch of an object ``width`` across closes on it, and along what, in the
    robot's palm frame: the midpoint of the thumb tip and the index and middle tips
    where the pinch closes them ``width`` apart (plus a finger's thickness each side), and
    the unit direction from the thumb tip to those fingertips there.

    The points are the robot's fingertip targets as the retargeting makes them from the
    human hand (:class:`~qpretarget.preprocess.Preprocessor`), so the numbers are the
    retargeted hand's, for any robot with a thumb, an index and a middle finger.

    Example:
        >>> from qpretarget.sim import Scene
        >>> robot = Scene.load("shadow_ur10_table").robot_model()
        >>> point, direction = pinch_geometry(robot, HumanHand(), 0.04)
        >>> bool(point[1] < -0.05), bool(direction[2] > 0.3)  # before the palm, distal
        (True, True)
    """
    # The robot's fingertip targets, as the retargeting maps the human hand (its palm
    # rigidly, its fingers scaled to the robot's), not the human fingertips.
    pre = Preprocessor(robot, alpha=1.0, hpe_to_world=(np.zeros(3), np.eye(3)))
    closures = np.linspace(0.0, 1.0, 41)
    points = np.zeros((closures.size, 21, 3))
    for k, closure in enumerate(closures):
        angles = np.zeros(20)
        for finger in FINGERS:
            angles[FINGER_ANGLE_SLICES[finger]] = _chain_angles(finger, closure, "pinch")
        targets = pre.process(hand.keypoints(angles, check_limits=False))
        assert targets is not None
        points[k] = targets.hand_points
    thumb = points[:, TIP_INDICES["thumb"]]
    fingers = 0.5 * (points[:, TIP_INDICES["index"]] + points[:, TIP_INDICES["middle"]])
    gaps = np.linalg.norm(fingers - thumb, axis=1)
    at = int(np.argmin(np.abs(gaps - (width + 2.0 * HUMAN_FINGER_RADIUS))))
    direction = fingers[at] - thumb[at]
    return 0.5 * (thumb[at] + fingers[at]), direction / np.linalg.norm(direction)


#: How far from a signed axis of the hand frame [deg] the planner's palm axes may be to be
#: taken as that axis (a palm frame drawn square to the palm, as most models' are).
AXIS_SNAP_DEG = 20.0


def planner_frame(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """The palm frame the planner places, in the robot's hand frame: its origin (3,), the
    wrist keypoint, and its axes (3, 3, columns): x toward the thumb's side of the palm
    (the index knuckle's side of the little or last knuckle), y out of the back of the
    hand, z along the fingers (wrist to the knuckles' centre). An axis within
    :data:`AXIS_SNAP_DEG` of a hand-frame axis is taken as that axis.

    The built-in hands' palm frames are this frame (their wrist at the palm's origin, the
    fingers along z, the palm facing -y); another hand's is found from its keypoint map,
    so the same plan places any hand.

    Example:
        >>> from qpretarget.models import load_model
        >>> origin, axes = planner_frame(load_model("shadow_hand"))
        >>> origin.tolist(), axes.tolist() == np.eye(3).tolist()
        ([0.0, 0.0, 0.0], True)
    """
    points = robot.hand_frame_keypoints()
    mapped = robot.mapped
    knuckles = [k for k in (5, 9, 13, 17) if mapped[k]]
    if len(knuckles) < 2 or not mapped[0]:
        raise InvalidParameter(
            f"{robot.name}'s map needs the wrist and two finger knuckles (MCPs) for the "
            "grasp planner to place its palm; add them to its keypoint map.")
    fingers = points[knuckles].mean(axis=0) - points[0]
    fingers = fingers / np.linalg.norm(fingers)
    thumb_side = points[knuckles[0]] - points[knuckles[-1]]
    thumb_side = thumb_side - fingers * float(thumb_side @ fingers)
    thumb_side = thumb_side / np.linalg.norm(thumb_side)
    if robot.side == "left":
        # A mirrored hand: the frame stays right-handed with y out of the back, so its x
        # points away from the thumb.
        thumb_side = -thumb_side
    axes = np.column_stack([thumb_side, np.cross(fingers, thumb_side), fingers])
    snapped = np.zeros((3, 3))
    for column in range(3):
        axis = int(np.argmax(np.abs(axes[:, column])))
        snapped[axis, column] = np.sign(axes[axis, column])
    turn = np.degrees(np.arccos(np.clip((np.trace(snapped.T @ axes) - 1.0) / 2.0, -1, 1)))
    if abs(np.linalg.det(snapped) - 1.0) < 1e-9 and turn <= AXIS_SNAP_DEG:
        axes = snapped
    return points[0].copy(), axes


def _to_robot(frame: tuple[np.ndarray, np.ndarray],
              pose: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """The robot's palm pose whose planner frame (``frame``, :func:`planner_frame`) is at
    ``pose`` (position, rotation)."""
    origin, axes = frame
    rotation = pose[1] @ axes.T
    if not origin.any():
        return pose[0], rotation
    return pose[0] - rotation @ origin, rotation


def _palm_face(robot: RobotModel) -> float:
    """How far the hand body's collision geoms reach along the palm normal (-y of the
    planner's frame, :func:`planner_frame`) from the planner frame's origin [m]."""
    data = mujoco.MjData(robot.model)
    robot.forward(data, robot.initial_q())
    origin, axes = robot.hand_pose(data)
    frame_origin, frame_axes = planner_frame(robot)
    normal = frame_axes @ np.array([0.0, -1.0, 0.0])
    face = 0.0
    for geom in range(robot.model.ngeom):
        if (robot.model.geom_bodyid[geom] == robot.hand_body_id
                and robot.model.geom_contype[geom]):
            local = axes.T @ (data.geom_xpos[geom] - origin) - frame_origin
            extent = support_extent(_shape_name(robot.model.geom_type[geom]),
                                    robot.model.geom_size[geom],
                                    axes.T @ data.geom_xmat[geom].reshape(3, 3), normal)
            face = max(face, extent + float(local @ normal))
    return face


@dataclass(frozen=True)
class _ArmGeom:
    """A collision geom of the robot outside its hand, as it sits in the palm frame at the
    robot's initial configuration (the wrist and forearm follow the palm rigidly enough
    near the grasp to keep them off the table)."""

    shape: str
    size: np.ndarray
    position: np.ndarray  # in the palm frame
    rotation: np.ndarray  # in the palm frame


def _arm_geoms(robot: RobotModel, reach: float = 0.45,
               palm: tuple[np.ndarray, np.ndarray] | None = None) -> list[_ArmGeom]:
    """The robot's moving collision geoms outside the hand's fingers within ``reach`` of
    the palm frame's origin (its wrist, forearm; and the palm itself), in the palm frame:
    what must stay above the table when the palm comes down onto an object.

    They are taken where the arm puts them with its palm at ``palm`` (its joints between
    the world and the palm solved for that pose from the initial configuration by damped
    least squares), or at the initial configuration (None): a wrist reaching low and to
    the side stands differently from the home pose.
    """
    model = robot.model
    data = mujoco.MjData(model)
    q = robot.initial_q()
    robot.forward(data, q)
    if palm is not None and robot.arm_dofs.size:
        q = _arm_inverse_kinematics(robot, data, q, palm)
    robot.forward(data, q)
    origin, axes = robot.hand_pose(data)
    in_hand = np.zeros(model.nbody, dtype=bool)
    for body in range(model.nbody):
        walk = body
        while walk > 0 and walk != robot.hand_body_id:
            walk = int(model.body_parentid[walk])
        in_hand[body] = walk == robot.hand_body_id and body != robot.hand_body_id
    geoms = []
    for geom in range(model.ngeom):
        body = int(model.geom_bodyid[geom])
        if (in_hand[body] or not model.geom_contype[geom] or model.body_weldid[body] == 0
                or np.linalg.norm(data.geom_xpos[geom] - origin) > reach):
            continue
        geoms.append(_ArmGeom(_shape_name(model.geom_type[geom]), model.geom_size[geom].copy(),
                              axes.T @ (data.geom_xpos[geom] - origin),
                              axes.T @ data.geom_xmat[geom].reshape(3, 3)))
    return geoms


def _arm_inverse_kinematics(robot: RobotModel, data: mujoco.MjData, q: np.ndarray,
                            palm: tuple[np.ndarray, np.ndarray], iterations: int = 60,
                            damping: float = 0.05) -> np.ndarray:
    """The configuration whose palm is at ``palm`` (position, rotation), moving only the
    joints between the world and the palm, from ``q``, within the joints' ranges."""
    model = robot.model
    dofs = np.asarray(robot.arm_dofs, dtype=int)
    qpos = np.asarray(robot.arm_qpos, dtype=int)
    low, high = model.jnt_range[model.dof_jntid[dofs]].T
    limited = model.jnt_limited[model.dof_jntid[dofs]].astype(bool)
    jacobian = np.zeros((6, model.nv))
    target_quat = np.zeros(4)
    mujoco.mju_mat2Quat(target_quat, np.ascontiguousarray(palm[1]).reshape(9))
    q = q.copy()
    for _ in range(iterations):
        robot.forward(data, q)
        position, rotation = robot.hand_pose(data)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rotation.reshape(9))
        turn = np.zeros(3)
        mujoco.mju_subQuat(turn, target_quat, quat)  # in the palm's frame
        error = np.concatenate([palm[0] - position, rotation @ turn])
        if np.linalg.norm(error) < 1e-4:
            break
        mujoco.mj_jacBody(model, data, jacobian[:3], jacobian[3:], robot.hand_body_id)
        rows = jacobian[:, dofs]
        step = rows.T @ np.linalg.solve(rows @ rows.T + damping**2 * np.eye(6), error)
        q[qpos] += step
        q[qpos] = np.where(limited, np.clip(q[qpos], low, high), q[qpos])
    return q


def _arm_clearance(arm: list[_ArmGeom], palm: tuple[np.ndarray, np.ndarray],
                   surface: Any) -> float:
    """The least height [m] of the arm's geoms above the surface under each of them, with
    the palm at ``palm``; ``surface(x, y)`` gives the surface's height (None: nothing)."""
    up = np.array([0.0, 0.0, 1.0])
    least = np.inf
    for geom in arm:
        centre = palm[0] + palm[1] @ geom.position
        rotation = palm[1] @ geom.rotation
        # The surface under the geom's centre and under its edges (over a table's edge,
        # the centre can be off the table while the geom's side is above it).
        heights = []
        for direction in np.eye(3)[:2]:
            extent = support_extent(geom.shape, geom.size, rotation, direction)
            for sign in (-1.0, 0.0, 1.0):
                under = centre + sign * extent * direction
                height = surface(float(under[0]), float(under[1]))
                if height is not None:
                    heights.append(height)
        if not heights:
            continue
        low = centre[2] - support_extent(geom.shape, geom.size, rotation, up)
        least = min(least, float(low - max(heights)))
    return least


def _flat_surface(obj: SceneObject, position: np.ndarray, rotation: np.ndarray,
                  support_height: float | None) -> Any:
    """``surface(x, y)`` of a flat support everywhere: at ``support_height``, or under the
    object's bottom."""
    bottom = (position[2] - support_extent(obj.shape, obj.size, rotation,
                                           np.array([0.0, 0.0, 1.0]))
              if support_height is None else float(support_height))

    def surface(x: float, y: float) -> float | None:
        return float(bottom)

    return surface


def _least_turned_clear(robot: RobotModel, poses: list[tuple[np.ndarray, np.ndarray]],
                        plan: GraspPlan, surface: Any) -> tuple[np.ndarray, np.ndarray]:
    """The first of ``poses`` (palm poses, least turned first) that keeps the arm at least
    ``plan.arm_clearance`` above the surface; else the one that keeps it highest."""
    clearances = []
    for palm in poses:
        clearances.append(_arm_clearance(_arm_geoms(robot, palm=palm), palm, surface))
        if clearances[-1] >= plan.arm_clearance:
            return palm
    return poses[int(np.argmax(clearances))]


def _box_face_normal(rotation: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Of an upright box's four side faces, the horizontal direction into the face nearest
    to being square to ``normal`` (so the palm lies flat on a turned box)."""
    candidates = [sign * rotation[:, axis] for axis in (0, 1) for sign in (1.0, -1.0)]
    candidates = [np.array([c[0], c[1], 0.0]) for c in candidates]
    candidates = [c / np.linalg.norm(c) for c in candidates if np.linalg.norm(c) > 0.5]
    if not candidates or abs(rotation[2, 2]) < 0.9:
        return normal
    return max(candidates, key=lambda c: float(c @ normal))


def grasp_palm(robot: RobotModel, obj: SceneObject, position: np.ndarray,
               rotation: np.ndarray, plan: GraspPlan,
               support_height: float | None = None,
               surface: Any = None,
               hand: HumanHand | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The robot palm pose (position, rotation) of the grasp of ``obj``
    (:func:`grasp_kind`).

    Side power grasp: the fingers horizontal, pointing away from the robot's base (its
    world origin), the thumb up, the palm facing the object across ``plan.standoff`` (on
    a box, flat on the side face nearest to that); the object's centre sits
    ``plan.grip_depth`` along the fingers from the palm frame's origin, the palm's centre
    line ``plan.grip_height`` above the object's centre, and no lower than
    ``plan.clearance`` above ``support_height``, the surface under the hand (default: the
    object's own bottom).

    Top grasp: the palm facing down onto the object's top across ``plan.top_standoff``, the
    fingers along the object's narrowest horizontal width (:func:`squeeze_direction`),
    pointing away from the base, the object's centre ``plan.top_grip_depth`` along them,
    so that the fingers curl down over its far side and the thumb over its near side.
    Where the robot's wrist and forearm would then come down onto the table (a low
    object: the robot's geoms behind the palm, as they sit at its initial configuration,
    less than ``plan.arm_clearance`` above ``surface(x, y)``, default the height
    ``support_height`` everywhere), the palm pitches down toward the fingers in 5 degree
    steps, up to ``plan.top_max_pitch``, the object keeping its place in the palm frame.
    """
    up = np.array([0.0, 0.0, 1.0])
    radial = np.array([position[0], position[1], 0.0])
    if np.linalg.norm(radial) < 1e-6:
        radial = np.array([1.0, 0.0, 0.0])
    radial = radial / np.linalg.norm(radial)
    face = _palm_face(robot)
    frame = planner_frame(robot)
    kind = grasp_kind(obj, plan, rotation, support_height)
    if kind == "pinch":
        # The thumb-to-fingers direction along the object's narrowest horizontal width
        # (the thumb on the near side), the palm facing down as far as that allows, the
        # pinch's closing point at the object's centre.
        squeeze, width = squeeze_direction(obj, rotation, radial,
                                           max_width=plan.top_max_width)
        point, direction = pinch_geometry(robot, hand or HumanHand(), width)
        # in the planner's frame
        point, direction = frame[1].T @ (point - frame[0]), frame[1].T @ direction
        closing = position - up * (plan.pinch_drop * support_extent(obj.shape, obj.size,
                                                                     rotation, up))
        facing = np.array([0.0, -1.0, 0.0])
        facing = facing - direction * float(facing @ direction)
        facing /= np.linalg.norm(facing)
        local = np.column_stack([direction, facing, np.cross(direction, facing)])
        world = np.column_stack([squeeze, -up, np.cross(squeeze, -up)])
        palm_rotation = world @ local.T
        # Turned about the squeeze direction (the pinch's contacts stay where they are)
        # as little as keeps the wrist and forearm off the table, raising them.
        poses = []
        for angle in np.radians(np.arange(0.0, plan.top_max_pitch + 1e-9, 5.0)):
            for sign in (1.0, -1.0):
                turn = Rotation.from_rotvec(sign * angle * squeeze).as_matrix() @ palm_rotation
                poses.append(_to_robot(frame, (closing - turn @ point, turn)))
        return _least_turned_clear(robot, poses, plan, surface or _flat_surface(
            obj, position, rotation, support_height))
    if kind == "top":
        # The fingers point along the object's narrowest horizontal width (on a box,
        # square across its top), the one nearest to pointing away from the base.
        fingers, _ = squeeze_direction(obj, rotation, radial, max_width=plan.top_max_width)
        across = np.cross(up, fingers)
        # Palm flat on the object's top, or pitched down toward the fingers (the wrist and
        # forearm raised behind it) as little as keeps the arm off the table.
        poses = []
        for pitch in np.radians(np.arange(0.0, plan.top_max_pitch + 1e-9, 5.0)):
            pointing = fingers * np.cos(pitch) - up * np.sin(pitch)
            normal_up = up * np.cos(pitch) + fingers * np.sin(pitch)
            # Palm frame: y away from the palm (the palm, -y, faces the object), z along
            # the fingers.
            palm_rotation = np.column_stack([across, normal_up, pointing])
            reach = support_extent(obj.shape, obj.size, rotation, normal_up)
            poses.append(_to_robot(frame, (
                position + normal_up * (reach + face + plan.top_standoff)
                - pointing * plan.top_grip_depth - across * plan.top_offset, palm_rotation)))
        return _least_turned_clear(robot, poses, plan, surface or _flat_surface(
            obj, position, rotation, support_height))
    normal = np.cross(up, radial)  # the palm's normal, toward the object
    if obj.shape == "box":
        normal = _box_face_normal(rotation, normal)
    fingers = np.cross(normal, up)
    # Palm frame: x toward the thumb (up), z along the fingers, the palm faces -y.
    palm_rotation = np.column_stack([up, np.cross(fingers, up), fingers])
    reach = support_extent(obj.shape, obj.size, rotation, normal)
    support = (position[2] - support_extent(obj.shape, obj.size, rotation, up)
               if support_height is None else float(support_height))
    height = max(position[2] + plan.grip_height, support + plan.clearance)
    palm_position = (position - normal * (reach + face + plan.standoff)
                     - fingers * plan.grip_depth)
    palm_position[2] = height
    return _to_robot(frame, (palm_position, palm_rotation))


def side_grasp_palm(robot: RobotModel, obj: SceneObject, position: np.ndarray,
                    rotation: np.ndarray, plan: GraspPlan,
                    support_height: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The palm pose of a side power grasp (:func:`grasp_palm` with ``grasp="side"``)."""
    side = GraspPlan(**{**plan.__dict__, "grasp": "side"})
    return grasp_palm(robot, obj, position, rotation, side, support_height)


def _shape_name(geom_type: int) -> str:
    names = {int(mujoco.mjtGeom.mjGEOM_BOX): "box", int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
             int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
             int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
             int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid"}
    return names.get(int(geom_type), "sphere")


def grasp_demonstration(robot: RobotModel, obj: SceneObject, position: np.ndarray,
                        quat: np.ndarray, plan: GraspPlan | None = None,
                        hand: HumanHand | None = None, seed: int = 0,
                        support_height: float | None = None,
                        surface: Any = None) -> GraspDemonstration:
    """A human reach, grasp and lift of ``obj`` resting at ``position``, ``quat``.

    Args:
        robot: The robot that will follow it (its home palm pose is the start, and its
            palm registration places the grasp).
        obj: The object (shape and size; :class:`~qpretarget.sim.scene.SceneObject`).
        position: The object's centre [m] at rest.
        quat: Its orientation (w, x, y, z).
        plan: Timing and geometry (default :class:`GraspPlan`).
        hand: The human hand (default: :class:`~qpretarget.synth.HumanHand`, 0.19 m).
        seed: Seed of the small random differences between demonstrations (finger
            closure timing).
        support_height: Height [m] of the surface under the hand (a table), which the
            palm keeps ``plan.clearance`` above (default: the object's bottom).
        surface: ``surface(x, y)``, the height [m] of the static surface at (x, y) (None
            where there is none), which the arm keeps clear of in a top grasp (default:
            ``support_height`` everywhere).
    """
    plan = plan or GraspPlan()
    hand = hand or HumanHand()
    rng = np.random.default_rng(seed)
    position = np.asarray(position, dtype=float)
    rotation = _quat_to_matrix(quat)
    registration = palm_registration(robot, hand)
    reg_inverse = (-registration[1].T @ registration[0], registration[1].T)

    def wrist_for(palm: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        return palm[0] + palm[1] @ reg_inverse[0], palm[1] @ reg_inverse[1]

    home = robot.home_hand_pose()
    kind = grasp_kind(obj, plan, rotation, support_height)
    grasp = grasp_palm(robot, obj, position, rotation, plan, support_height, surface, hand)
    normal = grasp[1] @ planner_frame(robot)[1] @ np.array([0.0, -1.0, 0.0])
    pregrasp = (grasp[0] - normal * plan.pregrasp, grasp[1])
    start_wrist, pre_wrist, grasp_wrist = wrist_for(home), wrist_for(pregrasp), wrist_for(grasp)

    def distance(points: np.ndarray) -> np.ndarray:
        # A finger stops at the object or at the surface it stands on, whichever it meets
        # first (around a flat object the fingertips meet the table).
        to_object = signed_distance(obj.shape, obj.size, position, rotation, points)
        if support_height is None:
            return to_object
        return np.minimum(to_object, np.asarray(points)[..., 2] - float(support_height))

    base_angles = np.zeros(20)
    for finger in FINGERS:
        base_angles[FINGER_ANGLE_SLICES[finger]] = _chain_angles(finger, np.zeros(3), kind)
    contact = {finger: _contact_closure(hand, finger, base_angles, grasp_wrist, distance, kind)
               for finger in FINGERS}

    names = ("hold", "reach", "approach", "close", "settle", "lift", "hold_up", "open")
    lengths = (plan.hold, plan.reach, plan.approach, plan.close, plan.settle,
               plan.lift_time, plan.hold_up, plan.open)
    edges = np.concatenate([[0.0], np.cumsum(lengths)])
    phases = {name: (float(edges[i]), float(edges[i + 1])) for i, name in enumerate(names)}
    t = np.arange(int(round(plan.duration * plan.rate)) + 1) / plan.rate

    def blend(phase: str) -> np.ndarray:
        begin, end = phases[phase]
        return _min_jerk((t - begin) / max(end - begin, 1e-9))

    # Wrist path: hold, reach (position and rotation), approach, then lift.
    key_times = [phases["reach"][0], phases["reach"][1], phases["approach"][1]]
    rotations = Rotation.from_matrix(np.stack([start_wrist[1], pre_wrist[1], grasp_wrist[1]]))
    slerp = Slerp(key_times, rotations)
    reach_s, approach_s, lift_s = blend("reach"), blend("approach"), blend("lift")
    wrist_position = (start_wrist[0] + reach_s[:, None] * (pre_wrist[0] - start_wrist[0])
                      + approach_s[:, None] * (grasp_wrist[0] - pre_wrist[0]))
    wrist_position[:, 2] += lift_s * plan.lift
    # The rotation follows the same blends as the position.
    phase_time = np.where(t < key_times[1], key_times[0] + reach_s * (key_times[1] - key_times[0]),
                          key_times[1] + approach_s * (key_times[2] - key_times[1]))
    wrist_rotation = slerp(np.clip(phase_time, key_times[0], key_times[2])).as_matrix()

    # Fingers: open until the close phase; each closes to its contact (or fully), with a
    # small random lag between fingers, as people close unevenly; then opens at the end.
    # In a top grasp the thumb follows the fingers (plan.thumb_lag): it pushes the object
    # toward fingers already around it, not off its support.
    angles = np.tile(base_angles, (t.size, 1))
    begin, end = phases["close"]
    for finger in FINGERS:
        lag = float(rng.uniform(0.0, 0.15)) * (end - begin)
        if kind == "top" and (finger == "thumb") == (plan.thumb_lag > 0):
            lag += abs(plan.thumb_lag) * (end - begin)
        s_close = _min_jerk((t - begin - lag) / max(end - begin - lag, 1e-9))
        s_open = _min_jerk((t - phases["open"][0]) / max(plan.open, 1e-9))
        target = contact[finger] if np.all(np.isfinite(contact[finger])) else np.ones(3)
        closure = target[None, :] * (s_close * (1.0 - s_open))[:, None]
        angles[:, FINGER_ANGLE_SLICES[finger]] = _chain_angles(finger, closure, kind)
    angles = np.clip(angles, ANGLE_LOWER, ANGLE_UPPER)
    keypoints = hand.keypoints(angles, wrist_pose=(wrist_position, wrist_rotation))
    trajectory = Trajectory(t, keypoints, "grasp", angles, wrist_position, wrist_rotation,
                            meta={"hand_length": hand.hand_length, "object": obj.name,
                                  "shape": obj.shape, "phases": phases,
                                  "contact": contact, "seed": seed})
    return GraspDemonstration(trajectory, phases, contact, position.copy(),
                              np.asarray(quat, dtype=float).copy(), grasp,
                              meta={"plan": plan.__dict__.copy()})
