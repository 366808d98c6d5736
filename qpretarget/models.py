"""Robot models: the built-in MJCF hand and hand-arm, external MJCF files, keypoint maps.

A :class:`RobotModel` is a compiled MuJoCo model plus a *keypoint map*: for each of the 21
human keypoints (MediaPipe order) the robot point that plays its part, given as a site or as
a body and an offset in that body's frame. From the map the model derives everything the
controllers need: the hand frame (the body carrying the palm), the joints of each finger
(the chain from the palm to the fingertip) and the arm joints (the chain from the world to
the palm, wrist joints included).

Example:
    >>> from qpretarget.models import load_model
    >>> robot = load_model("shadow_hand")
    >>> robot.model.nq, robot.hand_body
    (24, 'palm')
    >>> [robot.joint_names[i] for i in robot.finger_qpos["index"]]
    ['FFJ4', 'FFJ3', 'FFJ2', 'FFJ1']
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from .exceptions import (
    InvalidInputFile,
    InvalidKeypointMap,
    InvalidModelFile,
    InvalidParameter,
    ModelFileNotFound,
    ModelNotFound,
)
from .keypoints import (
    DIP_INDICES,
    FINGER_CHAINS,
    FINGERS,
    KEYPOINT_INDEX,
    KEYPOINT_NAMES,
    PALM_INDICES,
    TIP_INDICES,
)
from .settings import read_json_file

__all__ = [
    "BUILTIN_MAPS",
    "BUILTIN_MODELS",
    "INITIAL_LIMIT_MARGIN",
    "JointCoupling",
    "KeypointMap",
    "KeypointSite",
    "RobotModel",
    "assets_dir",
    "joint_equality_slope",
    "joint_equality_target",
    "load_model",
    "maps_dir",
]

#: Built-in models, authored by this project, shipped in ``assets/``.
BUILTIN_MODELS: dict[str, str] = {
    "shadow_hand": "shadow_hand.xml",
    "shadow_ur10": "shadow_ur10.xml",
}

#: Shipped keypoint maps for external models, in ``qpretarget/maps/``.
BUILTIN_MAPS: dict[str, str] = {
    "shadow_hand_menagerie": "shadow_hand_menagerie.json",
    "shadow_hand_menagerie_left": "shadow_hand_menagerie_left.json",
    "allegro_hand_menagerie": "allegro_hand_menagerie.json",
    "shadow_hand_dex_urdf": "shadow_hand_dex_urdf.json",
    "allegro_hand_dex_urdf": "allegro_hand_dex_urdf.json",
    "leap_hand_dex_urdf": "leap_hand_dex_urdf.json",
    "inspire_hand_dex_urdf": "inspire_hand_dex_urdf.json",
}

#: Joints this close to a limit (as a fraction of the range) are moved inside it for the
#: initial configuration, because the paper's joint-limit weighting is infinite at a limit.
INITIAL_LIMIT_MARGIN = 0.02


def assets_dir() -> Path:
    """Return the folder holding the built-in MJCF models (installed or in a checkout)."""
    # Installed, assets/ is the subpackage qpretarget.assets; in a checkout it sits beside
    # the package.
    for folder in (Path(__file__).resolve().parent / "assets",
                   Path(__file__).resolve().parents[1] / "assets"):
        if (folder / BUILTIN_MODELS["shadow_hand"]).is_file():
            return folder
    raise ModelNotFound("shadow_hand", BUILTIN_MODELS)


def maps_dir() -> Path:
    """Return the folder holding the shipped keypoint maps."""
    return Path(__file__).resolve().parent / "maps"


@dataclass(frozen=True)
class KeypointSite:
    """Where one human keypoint sits on the robot: a point fixed in a body.

    Attributes:
        body: Name of the body carrying the point.
        offset: Position of the point in the body frame [m].
        site: Name of the MJCF site that defined the point, if any.
    """

    body: str
    offset: np.ndarray
    site: str | None = None


@dataclass
class KeypointMap:
    """Keypoint name -> robot point, plus the name of the hand-frame body.

    The JSON form (see ``qpretarget/maps/shadow_hand_menagerie.json``) is::

        {"hand_frame": "rh_palm",
         "keypoints": {"wrist": {"body": "rh_palm", "offset": [0, 0, 0]},
                       "index_tip": {"site": "my_index_tip"}, ...}}

    Keys may be keypoint names or indices (``"8"``). A map may leave keypoints out: a robot
    with four fingers maps no little finger, one with three links per finger no DIP. A
    finger is driven when its tip is mapped; a keypoint without a robot point has no task,
    and NaN where robot keypoints are reported. The hand pose is fitted on the mapped palm
    points (the wrist and the four MCPs, :data:`~qpretarget.keypoints.PALM_INDICES`): at
    least three that are not on one line. An entry is either ``{"site": NAME}`` or
    ``{"body": NAME, "offset": [x, y, z]}``.

    Two optional keys: ``"floating_base": true`` loads the hand on a floating base (six
    scalar joints at its root, :func:`~qpretarget.urdf.add_floating_base`), as
    dex-retargeting's ``add_dummy_free_joint`` does; ``"model"`` names the robot file the
    map is for (a dex-retargeting config names its URDF), which :func:`load_model` loads
    when it is given a built-in model's name with the map. :meth:`from_dex_retargeting`
    reads dex-retargeting's own YAML configs into this form.

    Example:
        >>> kmap = KeypointMap.from_sites()
        >>> kmap.entries["index_tip"]
        {'site': 'index_tip'}
    """

    entries: dict[str, dict[str, Any]]
    hand_frame: str | None = None
    source: str = "inline"
    description: str = ""
    floating_base: bool = False
    model: str | None = None

    @classmethod
    def from_sites(cls, prefix: str = "", hand_frame: str | None = None) -> KeypointMap:
        """The map of a model whose sites are named after the keypoints (our own models)."""
        return cls({name: {"site": prefix + name} for name in KEYPOINT_NAMES}, hand_frame,
                   source="sites named after the keypoints")

    @property
    def mapped(self) -> tuple[str, ...]:
        """The keypoints the map gives a robot point, in MediaPipe order.

        Example:
            >>> KeypointMap.from_dict({"keypoints": {"wrist": {"site": "w"},
            ...                                      "8": {"site": "tip"}}}).mapped
            ('wrist', 'index_tip')
        """
        return tuple(name for name in KEYPOINT_NAMES if name in self.entries)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], source: str = "inline") -> KeypointMap:
        """Build a map from its JSON form, checking each entry and that at least one
        fingertip is mapped."""
        if not isinstance(data, Mapping) or "keypoints" not in data:
            raise InvalidKeypointMap(
                f"Keypoint map {source} has no 'keypoints' entry; see the JSON form in "
                "the KeypointMap docstring."
            )
        if not isinstance(data["keypoints"], Mapping):
            raise InvalidKeypointMap(
                f"Keypoint map {source}: 'keypoints' must be an object of keypoint names, "
                f"each with its site or body, got a {type(data['keypoints']).__name__}; see "
                "the JSON form in the KeypointMap docstring.")
        entries: dict[str, dict[str, Any]] = {}
        for key, spec in data["keypoints"].items():
            digits = str(key).isdigit() and int(key) < len(KEYPOINT_NAMES)
            name = KEYPOINT_NAMES[int(key)] if digits else str(key)
            if name not in KEYPOINT_INDEX:
                raise InvalidKeypointMap(
                    f"Keypoint map {source} names an unknown keypoint {key!r}. "
                    f"Valid keypoints: {', '.join(KEYPOINT_NAMES)}."
                )
            if not isinstance(spec, Mapping) or not ({"site"} <= spec.keys() or
                                                     {"body"} <= spec.keys()):
                raise InvalidKeypointMap(
                    f"Keypoint {name!r} in {source} must be {{'site': NAME}} or "
                    f"{{'body': NAME, 'offset': [x, y, z]}}, got {spec!r}."
                )
            _check_entry(name, spec, source)
            entries[name] = dict(spec)
        if not any(f"{finger}_tip" in entries for finger in FINGERS):
            raise InvalidKeypointMap(
                f"Keypoint map {source} maps no fingertip ({', '.join(f'{f}_tip' for f in FINGERS)}"
                "); a finger is driven through its tip, so map at least one.")
        floating = data.get("floating_base", False)
        if not isinstance(floating, bool):
            raise InvalidKeypointMap(
                f"Keypoint map {source}: floating_base must be true or false, got "
                f"{floating!r}.")
        model = data.get("model")
        if model is not None and not isinstance(model, str):
            raise InvalidKeypointMap(
                f"Keypoint map {source}: model must be a file's path, got {model!r}.")
        return cls(entries, data.get("hand_frame"), source, data.get("description", ""),
                   floating, model)

    @classmethod
    def from_dex_retargeting(cls, path: str | Path,
                             urdf_dir: str | Path | None = None) -> KeypointMap:
        """The map of one of dex-retargeting's YAML configs, as it ships: its target links
        with their human keypoints (a vector config's task and origin links), its URDF
        (:attr:`model`) and its ``add_dummy_free_joint`` (:attr:`floating_base`).

        Args:
            path: The YAML config.
            urdf_dir: The folder its ``urdf_path`` is relative to (default: the config's
                own folder).

        Raises:
            InvalidKeypointMap: A malformed config, or a URDF that cannot be found.

        Example:
            >>> import tempfile, pathlib
            >>> folder = pathlib.Path(tempfile.mkdtemp())
            >>> _ = (folder / "hand.urdf").write_text('<robot name="h"><link name="b"/></robot>')
            >>> _ = (folder / "c.yml").write_text(
            ...     "retargeting:\\n  type: position\\n  urdf_path: hand.urdf\\n"
            ...     "  target_link_names: [b]\\n  target_link_human_indices: [8]\\n"
            ...     "  add_dummy_free_joint: true\\n")
            >>> kmap = KeypointMap.from_dex_retargeting(folder / "c.yml")
            >>> kmap.mapped, kmap.floating_base, pathlib.Path(kmap.model).name
            (('index_tip',), True, 'hand.urdf')
        """
        from .dex_retargeting import keypoint_map_data, read_dex_retargeting_config

        config = read_dex_retargeting_config(path, urdf_dir)
        data = dict(keypoint_map_data(config), floating_base=config.floating_base,
                    model=str(config.urdf_path))
        return cls.from_dict(data, source=str(path))

    @classmethod
    def load(cls, spec: str | Path | Mapping[str, Any] | KeypointMap) -> KeypointMap:
        """Load a map from a shipped map's name, a JSON file path, or a dict."""
        if isinstance(spec, KeypointMap):
            return spec
        if isinstance(spec, Mapping):
            return cls.from_dict(spec)
        if str(spec) in BUILTIN_MAPS:
            path = maps_dir() / BUILTIN_MAPS[str(spec)]
        else:
            path = Path(spec)
        if not path.is_file():
            raise InvalidKeypointMap(
                f"Keypoint map {str(spec)!r} is neither a shipped map "
                f"({', '.join(BUILTIN_MAPS)}) nor an existing JSON file or "
                "dex-retargeting YAML config."
            )
        if path.suffix.lower() in (".yml", ".yaml"):
            return cls.from_dex_retargeting(path)
        try:
            data: Any = read_json_file(path, "Keypoint map")
        except InvalidInputFile as error:
            raise InvalidKeypointMap(str(error)) from None
        return cls.from_dict(data, source=str(path))


def _check_entry(name: str, spec: Mapping[str, Any], source: str) -> None:
    """Refuse a map entry whose site or body is not a name, or whose offset is not three
    finite numbers, before any of it reaches MuJoCo or numpy."""
    for kind in ("site", "body"):
        if kind in spec and not (isinstance(spec[kind], str) and spec[kind]):
            raise InvalidKeypointMap(
                f"Keypoint {name!r} in {source}: its {kind} must be a {kind}'s name (a "
                f"string), got {spec[kind]!r}.")
    offset = spec.get("offset", (0.0, 0.0, 0.0))
    if isinstance(offset, np.ndarray):
        offset = offset.tolist()
    finite = (isinstance(offset, (list, tuple)) and len(offset) == 3
              and all(isinstance(x, numbers.Real) and not isinstance(x, bool)
                      and math.isfinite(x) for x in offset))
    if not finite:
        raise InvalidKeypointMap(
            f"Keypoint {name!r} in {source} needs an offset of three finite numbers [m], "
            f"got {offset!r}.")


def _names(model: mujoco.MjModel, obj: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, obj, i) or f"<unnamed {i}>" for i in range(count)]


def _resolve_entry(model: mujoco.MjModel, name: str, spec: Mapping[str, Any],
                   source: str) -> KeypointSite:
    if "site" in spec:
        site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, spec["site"])
        if site_id < 0:
            raise InvalidKeypointMap(
                f"Keypoint {name!r} ({source}) names site {spec['site']!r}, which the model "
                "does not have.", missing=spec["site"],
                available=_names(model, mujoco.mjtObj.mjOBJ_SITE, model.nsite))
        body_id = int(model.site_bodyid[site_id])
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, body_id)
        # A site's frame may be rotated in its body; its position in the body frame is all
        # a point task needs.
        return KeypointSite(body, model.site_pos[site_id].copy(), spec["site"])
    body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, spec["body"])
    if body_id < 0:
        raise InvalidKeypointMap(
            f"Keypoint {name!r} ({source}) names body {spec['body']!r}, which the model "
            "does not have.", missing=spec["body"],
            available=_names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody))
    offset = np.asarray(spec.get("offset", (0.0, 0.0, 0.0)), dtype=float)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise InvalidKeypointMap(
            f"Keypoint {name!r} ({source}) needs an offset of three finite numbers [m], "
            f"got {spec.get('offset')!r}.")
    return KeypointSite(spec["body"], offset)


@dataclass(frozen=True)
class JointCoupling:
    r"""A coupled joint: MuJoCo's joint equality (an MJCF ``<equality><joint>``, or a URDF
    ``<mimic>`` joint), :math:`q_f = p(q_l - q_{l,0}) + q_{f,0}` with
    :math:`p(x) = c_0 + c_1 x + c_2 x^2 + c_3 x^3 + c_4 x^4` (MuJoCo's ``polycoef``;
    :math:`q_{\cdot,0}` the joints' ``qpos0``). Without a leader the follower is held at
    :math:`q_{f,0} + c_0`.

    Attributes:
        follower: The coupled joint's qpos (and dof) index.
        leader: The joint it follows, or None.
        polycoef: :math:`c_0 \dots c_4`.
        follower_zero / leader_zero: The joints' ``qpos0``.

    Example:
        >>> mimic = JointCoupling(1, 0, (0.0, 2.0, 0.0, 0.0, 0.0))
        >>> q = np.array([0.3, 0.0])
        >>> float(mimic.target(q)), float(mimic.slope(q)), float(mimic.residual(q))
        (0.6, 2.0, -0.6)
    """

    follower: int
    leader: int | None
    polycoef: tuple[float, ...]
    follower_zero: float = 0.0
    leader_zero: float = 0.0

    def target(self, q: np.ndarray) -> np.ndarray:
        """Where the follower must be at ``q`` (nq,) or (N, nq) [rad or m]."""
        if self.leader is None:
            return np.asarray(self.follower_zero + self.polycoef[0] + 0.0 * q[..., self.follower])
        return self.target_at(q[..., self.leader])

    def slope(self, q: np.ndarray) -> np.ndarray:
        """:math:`dq_f / dq_l` at ``q`` (0 without a leader)."""
        if self.leader is None:
            return np.zeros(np.shape(q)[:-1])
        return self.slope_at(q[..., self.leader])

    def target_at(self, leader_q: np.ndarray | float) -> np.ndarray:
        """Where the follower must be with the leader at ``leader_q`` [rad or m] (the law
        as a function of the leader alone)."""
        return joint_equality_target(np.asarray(leader_q, dtype=float), self.polycoef,
                                     self.leader_zero, self.follower_zero)

    def slope_at(self, leader_q: np.ndarray | float) -> np.ndarray:
        """:math:`dq_f / dq_l` with the leader at ``leader_q``."""
        return joint_equality_slope(np.asarray(leader_q, dtype=float), self.polycoef,
                                    self.leader_zero)

    def residual(self, q: np.ndarray) -> np.ndarray:
        """:math:`q_f - \text{target}`, zero on the law [rad or m]."""
        return q[..., self.follower] - self.target(q)


def joint_equality_target(leader_q: np.ndarray, polycoef: Any, leader_zero: Any,
                          follower_zero: Any) -> np.ndarray:
    r"""MuJoCo's joint-equality law :math:`q_f = q_{f,0} + p(q_l - q_{l,0})`, the quartic
    :math:`p` of ``polycoef`` :math:`(c_0, \dots, c_4)` (Horner's form).

    The coefficients and zeros may be arrays, one entry per coupled joint (``polycoef``
    then (5, n)), to evaluate several couplings at once.

    Example:
        >>> float(joint_equality_target(np.array(0.5), (0.1, 2.0, 0.0, 0.0, 0.0), 0.0, 0.0))
        1.1
    """
    c0, c1, c2, c3, c4 = polycoef
    x = leader_q - leader_zero
    return follower_zero + c0 + x * (c1 + x * (c2 + x * (c3 + x * c4)))


def joint_equality_slope(leader_q: np.ndarray, polycoef: Any, leader_zero: Any) -> np.ndarray:
    """The derivative :math:`dq_f / dq_l` of :func:`joint_equality_target`.

    Example:
        >>> float(joint_equality_slope(np.array(1.0), (0.0, 1.0, 0.5, 0.0, 0.0), 0.0))
        2.0
    """
    _, c1, c2, c3, c4 = polycoef
    x = leader_q - leader_zero
    return c1 + x * (2.0 * c2 + x * (3.0 * c3 + x * 4.0 * c4))


@dataclass
class RobotModel:
    """A compiled MuJoCo model with its keypoint map and the structure derived from it.

    The robot is described by its map, not by a five-finger constant: :attr:`fingers` are
    the human fingers whose tip the map gives a robot point, and each finger's points, joints
    and tasks come from what is mapped (:attr:`mapped`).

    Attributes:
        name: Built-in name or the MJCF path it was loaded from.
        model: The compiled ``mujoco.MjModel``.
        keypoint_map: The map it was built with.
        sites: Per keypoint (MediaPipe order), its :class:`KeypointSite`, or None where the
            map gives none.
        mapped: Per keypoint, whether it has a robot point (21,) bool.
        fingers: The driven fingers (their tip is mapped), in
            :data:`~qpretarget.keypoints.FINGERS` order.
        hand_body: Name of the hand-frame body (the palm).
        joint_names: Names of the 1-DoF joints, in qpos order.
        finger_qpos / finger_dofs: Per driven finger, qpos / dof indices of its joints, palm
            outward.
        arm_qpos / arm_dofs: qpos / dof indices of the joints between world and palm.
        lower / upper: Joint limits per qpos entry [rad or m] (±inf where unlimited).
        xml_path: The MJCF file, when loaded from one.

    Example:
        >>> robot = load_model("shadow_ur10")
        >>> len(robot.arm_qpos), robot.model.nq
        (8, 30)
    """

    name: str
    model: mujoco.MjModel
    keypoint_map: KeypointMap
    sites: list[KeypointSite | None] = field(init=False)
    hand_body: str = field(init=False)
    xml_path: Path | None = None
    #: The MJCF text this model was compiled from, when it was not one file as it stands
    #: (a URDF converted, a scene cut down to the robot), and the files that text names.
    source_xml: str | None = None
    source_assets: dict[str, bytes] | None = None

    def __post_init__(self) -> None:
        model = self.model
        for j in range(model.njnt):
            if int(model.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE),
                                              int(mujoco.mjtJoint.mjJNT_SLIDE)):
                raise InvalidKeypointMap(
                    f"Joint {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j)!r} is not a "
                    "hinge or slide; qpretarget supports 1-DoF joints only. Weld the base "
                    "(remove free and ball joints) and load again.")
        source = self.keypoint_map.source
        entries = self.keypoint_map.entries
        self.sites = [_resolve_entry(model, n, entries[n], source) if n in entries else None
                      for n in KEYPOINT_NAMES]
        self.mapped = np.array([site is not None for site in self.sites])
        first = next(site for site in self.sites if site is not None)
        self.hand_body = self.keypoint_map.hand_frame or (
            self.sites[0].body if self.sites[0] is not None else first.body)
        self.hand_body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, self.hand_body)
        if self.hand_body_id < 0:
            raise InvalidKeypointMap(
                f"The hand frame {self.hand_body!r} ({source}) is not a body of the model.",
                missing=self.hand_body,
                available=_names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody))
        # An unmapped keypoint sits at the hand frame's origin for the arithmetic, and is
        # reported as NaN (keypoint_positions).
        self.keypoint_body_ids = np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, s.body) if s is not None
             else self.hand_body_id for s in self.sites])
        self.keypoint_offsets = np.array([s.offset if s is not None else np.zeros(3)
                                          for s in self.sites])
        self._unmapped = np.flatnonzero(~self.mapped)
        self.joint_names = _names(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt)
        self.arm_qpos = self._chain_joints(0, self.hand_body_id, include_last=True)
        self.fingers = tuple(f for f in FINGERS if self.mapped[FINGER_CHAINS[f][-1]])
        self.finger_qpos = {}
        for finger in self.fingers:
            tip = FINGER_CHAINS[finger][-1]
            tip_body = int(self.keypoint_body_ids[tip])
            joints = self._chain_joints(self.hand_body_id, tip_body, include_last=True)
            if joints.size == 0:
                raise InvalidKeypointMap(
                    f"The {finger} tip sits on body {model.body(tip_body).name!r},"
                    f" which no joint separates from the hand frame {self.hand_body!r}. Check "
                    "that the tip is mapped to the distal body and the hand frame to the palm.")
            self.finger_qpos[finger] = joints
        # With 1-DoF joints only, the joint index, its qpos address and its dof address agree.
        self.arm_dofs = self.arm_qpos
        self.finger_dofs = self.finger_qpos
        limited = model.jnt_limited.astype(bool)
        self.lower = np.where(limited, model.jnt_range[:, 0], -np.inf)
        self.upper = np.where(limited, model.jnt_range[:, 1], np.inf)

    def _chain_joints(self, ancestor: int, body: int, include_last: bool) -> np.ndarray:
        """Joint ids on the path from ``ancestor`` (exclusive) down to ``body``."""
        bodies = []
        current = body
        while current != ancestor:
            if current == 0:
                if ancestor == 0:
                    break
                raise InvalidKeypointMap(
                    f"Body {mujoco.mj_id2name(self.model, mujoco.mjtObj.mjOBJ_BODY, body)!r} "
                    f"is not below the hand frame {self.hand_body!r}; map finger points to "
                    "bodies of the fingers.")
            bodies.append(current)
            current = int(self.model.body_parentid[current])
        joints = [j for b in reversed(bodies)
                  for j in range(self.model.body_jntadr[b],
                                 self.model.body_jntadr[b] + self.model.body_jntnum[b])]
        return np.array(joints, dtype=int)

    @property
    def nq(self) -> int:
        """Number of configuration coordinates."""
        return int(self.model.nq)

    def finger_points(self, finger: str) -> tuple[int, ...]:
        """The mapped keypoints of a finger's chain, base to tip (MediaPipe indices).

        Example:
            >>> load_model("shadow_hand").finger_points("index")
            (5, 6, 7, 8)
        """
        return tuple(i for i in FINGER_CHAINS[finger] if self.mapped[i])

    @property
    def tip_points(self) -> tuple[int, ...]:
        """The fingertips of the driven fingers, in finger order.

        Example:
            >>> load_model("shadow_hand").tip_points
            (4, 8, 12, 16, 20)
        """
        return tuple(TIP_INDICES[f] for f in self.fingers)

    @property
    def dip_points(self) -> tuple[int, ...]:
        """The mapped DIP joints (thumb: IP) of the driven fingers, in finger order.

        Example:
            >>> load_model("shadow_hand").dip_points
            (3, 7, 11, 15, 19)
        """
        return tuple(DIP_INDICES[f] for f in self.fingers if self.mapped[DIP_INDICES[f]])

    def secondary_point(self, finger: str) -> int | None:
        """The point of a finger's second task (:class:`~qpretarget.tasks.DipTask`): its
        DIP (thumb: IP) where the map gives one, else the mapped point nearest below the
        tip above the finger's base (the PIP or the thumb MCP a dex-retargeting config
        names beside the tips); None when the map gives none.

        Example:
            >>> load_model("shadow_hand").secondary_point("index")
            7
        """
        for index in reversed(FINGER_CHAINS[finger][1:-1]):
            if self.mapped[index]:
                return index
        return None

    @property
    def secondary_points(self) -> tuple[int, ...]:
        """:meth:`secondary_point` of each driven finger that has one, in finger order.

        Example:
            >>> load_model("shadow_hand").secondary_points == load_model("shadow_hand").dip_points
            True
        """
        points = (self.secondary_point(f) for f in self.fingers)
        return tuple(p for p in points if p is not None)

    @property
    def palm_points(self) -> tuple[int, ...]:
        """The mapped points of :data:`~qpretarget.keypoints.PALM_INDICES`, which the hand
        pose is fitted on.

        Example:
            >>> load_model("shadow_hand").palm_points
            (0, 5, 9, 13, 17)
        """
        return tuple(i for i in PALM_INDICES if self.mapped[i])

    @property
    def side(self) -> str:
        """``"right"`` or ``"left"``: which hand the robot is, from its own keypoints.

        Its wrist, thumb base and MCPs at the initial configuration are fitted onto a
        right human hand's (:class:`~qpretarget.synth.HumanHand`): a proper rotation fits
        a right hand better, a reflection a left one (the sign of
        :func:`~qpretarget.registration.handedness_score`). A map whose points cannot tell
        (fewer than four of them, or all in one plane) is taken as a right hand.

        Example:
            >>> load_model("shadow_hand").side
            'right'
        """
        cached = self.__dict__.get("_side")
        if cached is None:
            from .registration import HANDEDNESS_INDICES, handedness_score
            from .synth import HumanHand, neutral

            rows = [i for i in HANDEDNESS_INDICES if self.mapped[i]]
            score = 0.0
            if len(rows) >= 4:
                human = HumanHand().keypoints(neutral())
                score = handedness_score(self.hand_frame_keypoints()[rows], human[rows])
            cached = self.__dict__["_side"] = "left" if score < -1e-9 else "right"
        return cached

    @property
    def joint_couplings(self) -> tuple[JointCoupling, ...]:
        """The model's active joint equalities (URDF mimic joints among them).

        Example:
            >>> load_model("shadow_hand").joint_couplings
            ()
        """
        cached = self.__dict__.get("_joint_couplings")
        if cached is None:
            model = self.model
            found = []
            for k in range(model.neq):
                if int(model.eq_type[k]) != int(mujoco.mjtEq.mjEQ_JOINT) or \
                        not model.eq_active0[k]:
                    continue
                follower, leader = int(model.eq_obj1id[k]), int(model.eq_obj2id[k])
                follower_adr = int(model.jnt_qposadr[follower])
                leader_adr = int(model.jnt_qposadr[leader]) if leader >= 0 else None
                found.append(JointCoupling(
                    follower_adr, leader_adr,
                    tuple(float(c) for c in model.eq_data[k, :5]),
                    float(model.qpos0[follower_adr]),
                    float(model.qpos0[leader_adr]) if leader_adr is not None else 0.0))
            cached = self.__dict__["_joint_couplings"] = tuple(found)
        return cached

    def put_on_couplings(self, q: np.ndarray) -> np.ndarray:
        """Put every coupled joint of ``q`` ((nq,) or (N, nq), in place) on its law,
        followers after their leaders; return ``q``.

        Example:
            >>> robot = load_model("shadow_hand")
            >>> q = robot.initial_q()
            >>> robot.put_on_couplings(q) is q  # no couplings: nothing to do
            True
        """
        couplings = self.joint_couplings
        if not couplings:
            return q
        laws = self.__dict__.get("_coupling_arrays")
        if laws is None:
            followers = {c.follower for c in couplings}
            # One evaluation for all pairs when no law waits on another's follower.
            together = all(c.leader is not None and c.leader not in followers
                           for c in couplings)
            laws = self.__dict__["_coupling_arrays"] = (together, *(
                (np.array([c.follower for c in couplings]),
                 np.array([c.leader for c in couplings]),
                 np.array([c.polycoef for c in couplings], dtype=float).T,
                 np.array([c.leader_zero for c in couplings]),
                 np.array([c.follower_zero for c in couplings])) if together else ()))
        if laws[0]:
            _, followers, leaders, polycoef, leader_zero, follower_zero = laws
            q[..., followers] = joint_equality_target(q[..., leaders], polycoef, leader_zero,
                                                      follower_zero)
            return q
        for coupling in couplings:
            q[..., coupling.follower] = coupling.target(q)
        return q

    def coupling_residual(self, q: np.ndarray) -> np.ndarray:
        """The largest joint-equality residual at each ``q`` ((nq,) or (N, nq)) [rad or m];
        0 for a model without joint equalities.

        Example:
            >>> float(load_model("shadow_hand").coupling_residual(np.zeros(24)))
            0.0
        """
        q = np.asarray(q, dtype=float)
        residuals = [np.abs(coupling.residual(q)) for coupling in self.joint_couplings]
        if not residuals:
            return np.zeros(q.shape[:-1])
        return np.max(residuals, axis=0)

    @property
    def has_equalities(self) -> bool:
        """Whether the model has equality constraints (kinematics then needs
        ``mj_makeConstraint`` for their Jacobians, as ``mink.Configuration.update`` does).

        Example:
            >>> load_model("shadow_hand").has_equalities
            False
        """
        return self.model.neq > 0

    @property
    def finger_joint_columns(self) -> np.ndarray:
        """The qpos indices of every finger joint, sorted (not the wrist, not the arm).

        Example:
            >>> len(load_model("shadow_hand").finger_joint_columns)
            22
        """
        return np.sort(np.concatenate([self.finger_qpos[f] for f in self.fingers]))

    @property
    def has_arm(self) -> bool:
        """True when joints beyond the two wrist joints move the palm (an arm); a floating
        base's six joints are no arm."""
        return len(self.arm_qpos) - (6 if self.floating_base else 0) > 2

    @property
    def floating_base(self) -> bool:
        """Whether the hand floats: its root body carries the six scalar joints of
        :func:`~qpretarget.urdf.add_floating_base` (dex-retargeting's dummy free joint).

        Example:
            >>> load_model("shadow_hand").floating_base
            False
        """
        from .urdf import FLOATING_BASE_JOINTS

        names = tuple(self.joint_names[:6])
        return names == FLOATING_BASE_JOINTS and \
            len({int(self.model.jnt_bodyid[j]) for j in range(6)}) == 1

    def home_frame_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation (3, 3) of the fixed frame that world-frame
        point targets are given in: the hand frame at ``initial_q()``
        (:meth:`home_hand_pose`), or, for a floating hand, the world itself, the frame its
        base's joints move it in: a URDF's root link (where dex-retargeting gives its
        targets), also when MuJoCo merges a root link named ``world`` into its world.

        Example:
            >>> robot = load_model("shadow_hand")
            >>> bool(np.allclose(robot.home_frame_pose()[0], robot.home_hand_pose()[0]))
            True
        """
        if not self.floating_base:
            return self.home_hand_pose()
        return np.zeros(3), np.eye(3)

    def initial_q(self) -> np.ndarray:
        """The start configuration: the ``home`` keyframe, else ``qpos0`` moved inside limits.

        Example:
            >>> robot = load_model("shadow_hand")
            >>> bool(np.all(robot.initial_q() > robot.lower))
            True
        """
        key = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, "home")
        q = self.model.key_qpos[key].copy() if key >= 0 else self.model.qpos0.copy()
        span = np.where(np.isfinite(self.upper - self.lower), self.upper - self.lower, 0.0)
        q = np.clip(q, self.lower + INITIAL_LIMIT_MARGIN * span,
                    self.upper - INITIAL_LIMIT_MARGIN * span)
        # Coupled joints start on their law (followers after their leaders).
        return self.put_on_couplings(q)

    def forward(self, data: mujoco.MjData, q: np.ndarray | None = None) -> None:
        """Run the kinematics (positions, frames, Jacobian prerequisites) at ``q``."""
        if q is not None:
            data.qpos[:] = q
        mujoco.mj_kinematics(self.model, data)
        mujoco.mj_comPos(self.model, data)

    def keypoint_positions(self, data: mujoco.MjData) -> np.ndarray:
        """World positions of the 21 robot keypoints, shape (21, 3) [m], after forward();
        NaN where the map gives a keypoint no robot point."""
        ids = self.keypoint_body_ids
        points = data.xpos[ids] + np.einsum("kij,kj->ki", data.xmat[ids].reshape(-1, 3, 3),
                                            self.keypoint_offsets)
        points[self._unmapped] = np.nan
        return points

    def keypoint_jacobian(self, data: mujoco.MjData, index: int,
                          out: np.ndarray | None = None) -> np.ndarray:
        """World-frame translational Jacobian (3, nv) of keypoint ``index`` after forward()."""
        if out is None:
            out = np.zeros((3, self.model.nv))
        body = int(self.keypoint_body_ids[index])
        point = data.xpos[body] + data.xmat[body].reshape(3, 3) @ self.keypoint_offsets[index]
        mujoco.mj_jac(self.model, data, out, None, point, body)
        return out

    def hand_pose(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) [m] and rotation (3, 3) of the hand frame after forward()."""
        return (data.xpos[self.hand_body_id].copy(),
                data.xmat[self.hand_body_id].reshape(3, 3).copy())

    def hand_frame_keypoints(self, q: np.ndarray | None = None) -> np.ndarray:
        """Robot keypoints in the hand frame [m] at ``q`` (default: initial_q()).

        ``q`` of shape (nq,) gives (21, 3); a sequence (N, nq) gives (N, 21, 3), computed
        with one MjData.

        Example:
            >>> robot = load_model("shadow_hand")
            >>> robot.hand_frame_keypoints(np.stack([robot.initial_q()] * 2)).shape
            (2, 21, 3)
        """
        return self._keypoints_in(q, fixed_frame=None)

    def home_hand_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) [m] and rotation (3, 3) of the hand frame at ``initial_q()``.

        On a hand without an arm this frame is fixed to the base (the forearm): targets
        given in it are world targets that the wrist joints can help to reach.

        Example:
            >>> robot = load_model("shadow_hand")
            >>> position, rotation = robot.home_hand_pose()
            >>> position.shape, bool(np.allclose(rotation @ rotation.T, np.eye(3)))
            ((3,), True)
        """
        data = mujoco.MjData(self.model)
        self.forward(data, self.initial_q())
        return self.hand_pose(data)

    def home_frame_keypoints(self, q: np.ndarray | None = None) -> np.ndarray:
        """Robot keypoints [m] at ``q`` in the fixed frame :meth:`home_frame_pose`.

        Equal to :meth:`hand_frame_keypoints` while the palm is at its home pose; when the
        wrist (or arm) has moved, these are where the keypoints are relative to the base.
        Shapes as in :meth:`hand_frame_keypoints`.

        Example:
            >>> robot = load_model("shadow_hand")
            >>> bool(np.allclose(robot.home_frame_keypoints(), robot.hand_frame_keypoints()))
            True
        """
        return self._keypoints_in(q, fixed_frame=self.home_frame_pose())

    def _keypoints_in(self, q: np.ndarray | None,
                      fixed_frame: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        """Keypoints in the palm frame at each q, or in ``fixed_frame`` when given."""
        data = mujoco.MjData(self.model)
        q = self.initial_q() if q is None else np.asarray(q, dtype=float)
        out = np.empty(q.shape[:-1] + (len(self.sites), 3))
        for index in np.ndindex(q.shape[:-1]):
            self.forward(data, q[index])
            position, rotation = (self.hand_pose(data) if fixed_frame is None
                                  else fixed_frame)
            out[index] = (self.keypoint_positions(data) - position) @ rotation
        return out

    def straight_q(self) -> np.ndarray:
        """The initial configuration with every finger joint at 0 (clipped into range)."""
        q = self.initial_q()
        for joints in self.finger_qpos.values():
            q[joints] = np.clip(0.0, self.lower[joints], self.upper[joints])
        return q

    def to_xml(self) -> str:
        """The MJCF of the compiled model, for results files (``model_xml`` of OUT.npz).

        It is MuJoCo's own (``mj_saveLastXML``, one file with the includes inlined) with
        two changes, so that it compiles to this model wherever it is read:

        * the joint ranges are written in full (``repr``) precision, so compiling it gives
          ``model.jnt_range`` bit for bit (MuJoCo writes six digits, up to 5e-6 rad off);
        * files (meshes, textures, height fields, skins) are named by the keys of
          :meth:`xml_assets` and the compiler's ``meshdir``, ``texturedir`` and ``assetdir``
          are dropped, so no path of this machine is stored and
          ``mujoco.MjModel.from_xml_string(xml, assets=robot.xml_assets())`` loads it
          from any folder. A model without files needs no assets.

        Other numbers keep MuJoCo's six significant digits. MuJoCo keeps only the last
        model it loaded from XML; when another model was loaded since, this one's file is
        loaded again (the same compiled model) and saved.

        Example:
            >>> hand = load_model("shadow_hand")
            >>> _ = load_model("shadow_ur10")  # now the last model MuJoCo loaded
            >>> compiled = mujoco.MjModel.from_xml_string(hand.to_xml())
            >>> bool(np.array_equal(compiled.jnt_range, hand.model.jnt_range))
            True
        """
        return _portable_mjcf(self._saved_xml(), self.model, self._file_folder(),
                              self.name, self.source_assets)[0]

    def xml_assets(self) -> dict[str, bytes]:
        """The files :meth:`to_xml` names, as ``{name: content}``: what
        ``mujoco.MjModel.from_xml_string(xml, assets=...)`` needs besides the text.

        Results files store them as ``model_assets`` (see :mod:`qpretarget.results`).

        Example:
            >>> load_model("shadow_hand").xml_assets()  # capsules and boxes: no files
            {}
        """
        return _portable_mjcf(self._saved_xml(), self.model, self._file_folder(),
                              self.name, self.source_assets)[1]

    def _file_folder(self) -> Path | None:
        """The folder the MJCF's relative file names start from (its file's folder)."""
        return self.xml_path.resolve().parent if self.xml_path is not None else None

    def _saved_xml(self) -> str:
        """The model's MJCF: its source text, else ``mj_saveLastXML`` of it (loading its
        file again when needed)."""
        if self.source_xml is not None:
            return self.source_xml
        import os
        import tempfile

        handle, path = tempfile.mkstemp(suffix=".xml")
        os.close(handle)
        try:
            try:
                mujoco.mj_saveLastXML(path, self.model)
            except mujoco.FatalError:
                if self.xml_path is None:
                    raise InvalidParameter(
                        f"The MJCF of {self.name} is gone: MuJoCo loaded another model since, "
                        "and this one has no file to load again. Load it from a file "
                        "(load_model(path)).") from None
                mujoco.mj_saveLastXML(path, mujoco.MjModel.from_xml_path(str(self.xml_path)))
            return Path(path).read_text(encoding="utf-8")
        finally:
            os.unlink(path)


#: MJCF elements that name files: the attributes that do, and the compiler attribute
#: holding the folder they are relative to (``assetdir`` stands in for both folders).
_FILE_ELEMENTS: dict[str, tuple[tuple[str, ...], str]] = {
    "mesh": (("file",), "meshdir"),
    "skin": (("file",), "meshdir"),
    "hfield": (("file",), "meshdir"),
    "texture": (("file", "fileright", "fileleft", "fileup", "filedown", "filefront",
                 "fileback"), "texturedir"),
}
_FOLDER_ATTRIBUTES = ("meshdir", "texturedir", "assetdir")


def _portable_mjcf(xml: str, model: mujoco.MjModel, folder: Path | None,
                   label: str, files: Mapping[str, bytes] | None = None,
                   ) -> tuple[str, dict[str, bytes]]:
    """MuJoCo's saved MJCF made exact in its joint ranges and free of file paths.

    Returns the new text and the files it names, by the names it gives them (each file's
    own name, numbered when two files share one).
    """
    from xml.etree import ElementTree

    root = ElementTree.fromstring(xml)
    folders: dict[str, str] = {}
    compiler = root.find("compiler")
    if compiler is not None:
        for attribute in _FOLDER_ATTRIBUTES:
            if attribute in compiler.attrib:
                folders[attribute] = compiler.attrib.pop(attribute)
    assets: dict[str, bytes] = {}
    names: dict[Path, str] = {}
    for element in root.iter():
        if element.tag not in _FILE_ELEMENTS:
            continue
        attributes, folder_attribute = _FILE_ELEMENTS[element.tag]
        subfolder = folders.get(folder_attribute, folders.get("assetdir", ""))
        for attribute in attributes:
            value = element.get(attribute)
            if not value:
                continue
            if files is not None and value in files:
                # A file the model carries itself (a converted URDF's meshes).
                if value not in assets:
                    assets[value] = files[value]
                continue
            source = _asset_file(value, subfolder, folder, label)
            if source not in names:
                name = source.name
                count = 1
                while name in assets:
                    name = f"{source.stem}_{count}{source.suffix}"
                    count += 1
                try:
                    assets[name] = source.read_bytes()
                except OSError as error:
                    raise InvalidParameter(
                        f"The model {label} uses the file {source}, which cannot be read "
                        f"({error.strerror or error}). Results files carry the model's "
                        "files; restore it, or load the model again.") from None
                names[source] = name
            element.set(attribute, names[source])
    worldbody = root.find("worldbody")
    if worldbody is not None:
        _write_exact_ranges(worldbody, model)
    return ElementTree.tostring(root, encoding="unicode") + "\n", assets


def _asset_file(value: str, subfolder: str, folder: Path | None, label: str) -> Path:
    """Where MuJoCo finds a file named ``value`` in an MJCF file of ``folder``."""
    path = Path(value)
    if not path.is_absolute():
        path = Path(subfolder) / path
    if not path.is_absolute():
        if folder is None:
            raise InvalidParameter(
                f"The model {label} names the file {value!r} relative to an MJCF file it "
                "was not loaded from. Load the model from its file (load_model(path)).")
        path = folder / path
    return path.resolve()


def _joint_elements(body):
    """The joint elements of ``body`` and its descendants, in MuJoCo's joint order: a
    body's own joints, then its children's, depth first."""
    for child in body:
        if child.tag in ("joint", "freejoint"):
            yield child
    for child in body:
        if child.tag in ("body", "frame"):
            yield from _joint_elements(child)


def _write_exact_ranges(worldbody, model: mujoco.MjModel) -> None:
    """Set every limited joint's ``range`` to ``model.jnt_range`` in full precision.

    Joints are matched by name; unnamed ones by their place in the body tree (MuJoCo's
    joint order), when the tree holds exactly the model's joints.
    """
    elements = list(_joint_elements(worldbody))
    in_order = len(elements) == model.njnt
    for index, element in enumerate(elements):
        name = element.get("name")
        if name:
            joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
        else:
            joint = index if in_order else -1
        if joint < 0 or element.tag == "freejoint" or not model.jnt_limited[joint]:
            continue
        low, high = (float(value) for value in model.jnt_range[joint])
        element.set("range", f"{low!r} {high!r}")


def _default_map(model: mujoco.MjModel, label: str) -> KeypointMap:
    site_names = set(_names(model, mujoco.mjtObj.mjOBJ_SITE, model.nsite))
    if set(KEYPOINT_NAMES) <= site_names:
        return KeypointMap.from_sites()
    body_names = set(_names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody))
    for map_name in BUILTIN_MAPS:
        candidate = KeypointMap.load(map_name)
        bodies = {spec["body"] for spec in candidate.entries.values() if "body" in spec}
        if bodies and bodies <= body_names:
            return candidate
    raise InvalidKeypointMap(
        f"Model {label} has no sites named after the 21 keypoints and matches no shipped map "
        f"({', '.join(BUILTIN_MAPS)}). Give its keypoint map with {{option}}=... (a shipped "
        "map's name, or a JSON file that maps each keypoint to a site, or to a body and an "
        "offset; the form is in the KeypointMap docstring).",
        available=sorted(site_names), parameter="keypoint_map")


def load_model(name: str | Path, keypoint_map: str | Path | Mapping[str, Any] |
               KeypointMap | None = None) -> RobotModel:
    """Load a built-in model by name, or any MJCF or URDF file by path, with its keypoint map.

    A URDF is converted by :func:`~qpretarget.urdf.compile_urdf` (meshes found beside it,
    inertias balanced, mimic joints as joint equalities) and is, from then on, a model like
    any other: its ``to_xml()`` and ``xml_assets()`` compile with plain MuJoCo. A map with
    ``floating_base`` puts the hand on six scalar joints at its root. A map that names its
    robot file (a dex-retargeting config names its URDF) given with a built-in model's
    name loads that file instead.

    Args:
        name: ``"shadow_hand"``, ``"shadow_ur10"``, or the path of an MJCF (``.xml``) or
            URDF (``.urdf``) file.
        keypoint_map: A shipped map's name, a JSON file, a dex-retargeting YAML config, a
            dict, or None to use the model's keypoint-named sites or the shipped map whose
            bodies the model has.

    Example:
        >>> load_model("shadow_ur10").hand_body
        'palm'
    """
    kmap_given = None if keypoint_map is None else KeypointMap.load(keypoint_map)
    label = str(name)
    if kmap_given is not None and kmap_given.model and label in BUILTIN_MODELS:
        label = kmap_given.model
    floating = bool(kmap_given is not None and kmap_given.floating_base)
    if label in BUILTIN_MODELS:
        path = assets_dir() / BUILTIN_MODELS[label]
    else:
        path = Path(label)
        if path.suffix.lower() == ".urdf":
            return _load_urdf(label, path, kmap_given, floating)
        if path.suffix.lower() != ".xml":
            raise ModelNotFound(label, BUILTIN_MODELS)
        if not path.exists():
            raise ModelFileNotFound(label, BUILTIN_MODELS)
        if not path.is_file():
            raise ModelNotFound(label, BUILTIN_MODELS,
                                f"The model {label!r} is a folder, not an MJCF file.")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as error:
        raise InvalidModelFile(label, str(error), BUILTIN_MODELS) from error
    kmap = _default_map(model, label) if kmap_given is None else kmap_given
    model, source_xml = _robot_part(path, model, kmap, label)
    robot = RobotModel(label, model, kmap, xml_path=path, source_xml=source_xml)
    if not floating:
        return robot
    from .urdf import add_floating_base

    # The model's own MJCF, made portable (its files by name), then the six base joints.
    text, assets = robot.to_xml(), robot.xml_assets()
    try:
        model = mujoco.MjModel.from_xml_string(add_floating_base(text), assets=assets)
    except ValueError as error:
        raise InvalidModelFile(label, f"on a floating base: {error}", BUILTIN_MODELS) from error
    return RobotModel(label, model, kmap, xml_path=path, source_xml=add_floating_base(text),
                      source_assets=assets)


def _load_urdf(label: str, path: Path, kmap: KeypointMap | None,
               floating: bool) -> RobotModel:
    """A URDF file as a RobotModel (see :func:`load_model`)."""
    from .urdf import compile_urdf

    if not path.exists():
        raise ModelFileNotFound(label, BUILTIN_MODELS)
    compiled = compile_urdf(path, floating_base=floating)
    if kmap is None:
        kmap = _default_map(compiled.model, label)
    return RobotModel(label, compiled.model, kmap, xml_path=path, source_xml=compiled.mjcf,
                      source_assets=dict(compiled.assets))


def _robot_part(path: Path, model: mujoco.MjModel, kmap: KeypointMap,
                label: str) -> tuple[mujoco.MjModel, str | None]:
    """The robot of a scene: the top-level bodies that carry a body the map names. A scene
    with other moving bodies (a Menagerie ``scene_*.xml`` and its object on a free joint)
    is compiled again without them and without its keyframes (whose qpos they sized);
    static geoms stay. Returns the model and its MJCF text (None when nothing was cut)."""
    named = {spec["body"] for spec in kmap.entries.values() if "body" in spec}
    for spec in kmap.entries.values():
        if "site" in spec:
            site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, spec["site"])
            if site >= 0:
                named.add(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY,
                                            int(model.site_bodyid[site])))
    if kmap.hand_frame:
        named.add(kmap.hand_frame)

    def top(body: int) -> int:
        while int(model.body_parentid[body]) != 0:
            body = int(model.body_parentid[body])
        return body

    robot = {top(b) for name in named
             if (b := mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)) > 0}
    others = {top(int(model.jnt_bodyid[j])) for j in range(model.njnt)} - robot
    if not robot or not others:
        return model, None
    spec = mujoco.MjSpec.from_file(str(path))
    kept = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) for b in robot}
    for body in list(spec.worldbody.bodies):
        if body.name not in kept:
            spec.delete(body)
    for key in list(spec.keys):
        spec.delete(key)
    try:
        return spec.compile(), spec.to_xml()
    except ValueError as error:
        raise InvalidModelFile(label, f"without the scene's other bodies: {error}",
                               BUILTIN_MODELS) from error
