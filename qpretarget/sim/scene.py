"""Scenes: an MJCF world holding the robot, a table and graspable objects, edited per trial.

A scene file (``assets/scenes/*.xml``, or a user's own) includes a robot model and adds
objects. An *object* is a body with a free joint and one collision geom of type box,
cylinder, sphere, capsule or ellipsoid; bodies without a joint whose names start with the
object's name and an underscore (``ball_post``) and geoms so named in static bodies are its
*fixtures*, which move and go with it. :class:`Scene` reads the file once and
:meth:`Scene.trial_model` builds the model of one trial: one object kept (the others and
their fixtures removed), moved and scaled. The result is exactly what is simulated, and its
MJCF (:attr:`TrialModel.xml`) compiles with plain ``mujoco.MjModel.from_xml_string``.

The robot the controllers drive is the scene's own robot, the scene without its objects
(:meth:`Scene.robot_model`), so its kinematics are those simulated, wherever the robot
stands in the scene.

A scene may set the position-servo gains of *its copy* of the robot, leaving the robot's
own MJCF as it is: a ``<custom>`` numeric named ``qpretarget.kp_scale:PATTERN`` multiplies
the stiffness ``kp`` of every position actuator whose name matches the shell pattern
(``fnmatch``) by its value (:data:`KP_SCALE_PREFIX`). The trial models carry the scaled
gains in their MJCF, without the numerics, so they simulate the same in plain MuJoCo.

Example:
    >>> scene = Scene.load("shadow_ur10_table")
    >>> sorted(scene.objects)
    ['ball', 'can', 'wood_block']
    >>> scene.objects["can"].shape
    'cylinder'
    >>> trial = scene.trial_model("can", position=[0.85, -0.1, 0.3075])
    >>> trial.model.nq - scene.robot_model().nq  # the can's free joint
    7
"""

from __future__ import annotations

import fnmatch
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from ..exceptions import InvalidParameter, InvalidScene, SceneNotFound
from ..keypoints import KEYPOINT_NAMES
from ..models import KeypointMap, RobotModel, assets_dir

#: The scenes shipped in ``assets/scenes/``, by name.
BUILTIN_SCENES: dict[str, str] = {
    "shadow_ur10_table": "shadow_ur10_table.xml",
    "shadow_hand_table": "shadow_hand_table.xml",
}

#: Geom types an object may have, by MuJoCo type.
OBJECT_SHAPES: dict[int, str] = {
    int(mujoco.mjtGeom.mjGEOM_BOX): "box",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinder",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "sphere",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsule",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "ellipsoid",
}


#: Name prefix of a scene's ``<custom><numeric>`` that scales position-servo gains.
KP_SCALE_PREFIX = "qpretarget.kp_scale:"


def apply_servo_gains(spec: mujoco.MjSpec) -> dict[str, float]:
    """Scale the position servos' stiffness as the scene's ``qpretarget.kp_scale:PATTERN``
    numerics ask, and remove those numerics from ``spec``.

    A position actuator has force ``kp (ctrl - q) - kv qdot``: its ``gainprm[0]`` is
    ``kp`` and its ``biasprm[1]`` is ``-kp``; both are multiplied, ``kv`` and the force
    range are kept.

    Returns:
        The factor applied, per actuator name.

    Example:
        >>> spec = mujoco.MjSpec.from_file(str(scene_path("shadow_ur10_table")))
        >>> scaled = apply_servo_gains(spec)
        >>> scaled["A_FFJ3"], "A_WRJ1" in scaled, len(spec.numerics)
        (2.0, False, 0)
    """
    scaled: dict[str, float] = {}
    for numeric in list(spec.numerics):
        if not numeric.name.startswith(KP_SCALE_PREFIX):
            continue
        pattern = numeric.name[len(KP_SCALE_PREFIX):]
        data = np.atleast_1d(np.asarray(numeric.data, dtype=float))
        factor = float(data[0]) if data.size else float("nan")
        if not (np.isfinite(factor) and factor > 0):
            raise InvalidScene(numeric.name, f"its data must be one positive factor, got "
                               f"{data.tolist()}")
        for actuator in spec.actuators:
            if (actuator.name and fnmatch.fnmatchcase(actuator.name, pattern)
                    and actuator.gaintype == mujoco.mjtGain.mjGAIN_FIXED
                    and actuator.biastype == mujoco.mjtBias.mjBIAS_AFFINE):
                actuator.gainprm[0] *= factor
                actuator.biasprm[1] *= factor
                scaled[actuator.name] = scaled.get(actuator.name, 1.0) * factor
        spec.delete(numeric)
    return scaled


def scenes_dir() -> Path:
    """The folder of the shipped scenes (installed or in a checkout)."""
    return assets_dir() / "scenes"


def scene_path(scene: str | Path) -> Path:
    """The file of a shipped scene's name, or ``scene`` itself as a path.

    Raises:
        SceneNotFound: For a name that is not shipped and a path that is not a file.

    Example:
        >>> scene_path("shadow_ur10_table").name
        'shadow_ur10_table.xml'
    """
    if str(scene) in BUILTIN_SCENES:
        return scenes_dir() / BUILTIN_SCENES[str(scene)]
    path = Path(scene)
    if path.suffix.lower() != ".xml" or not path.is_file():
        raise SceneNotFound(str(scene), BUILTIN_SCENES)
    return path


@dataclass(frozen=True)
class SceneObject:
    """A graspable object of a scene: a free body with one collision geom.

    Attributes:
        name: The body's name.
        joint: The name of its free joint.
        geom: The name of its collision geom.
        shape: ``"box"``, ``"cylinder"``, ``"sphere"``, ``"capsule"`` or ``"ellipsoid"``.
        size: MuJoCo's size of the geom (half-sizes; radius, half-length) [m].
        position: The body's position in the file [m].
        quat: The body's orientation in the file (w, x, y, z).
        mass: Its mass [kg] (compiled).
        fixtures: Names of the static bodies and geoms that go with it.
    """

    name: str
    joint: str
    geom: str
    shape: str
    size: np.ndarray
    position: np.ndarray
    quat: np.ndarray
    mass: float
    fixtures: tuple[str, ...] = ()

    @property
    def half_height(self) -> float:
        """Half its extent along its own z axis [m] (its resting half-height upright)."""
        if self.shape in ("sphere",):
            return float(self.size[0])
        if self.shape == "capsule":
            return float(self.size[0] + self.size[1])
        if self.shape == "cylinder":
            return float(self.size[1])
        return float(self.size[2])


@dataclass
class TrialModel:
    """The compiled model of one trial and what the simulation needs to know about it.

    Attributes:
        model: The compiled scene (one object).
        xml: Its MJCF as one string; ``mujoco.MjModel.from_xml_string(xml, assets)`` gives
            the same model.
        obj: The object kept, with its size and place in this trial.
        robot_qpos: qpos address in ``model`` of each robot joint, in the robot's order.
        robot_dof: dof address in ``model`` of each robot joint, in the robot's order.
        actuator_joint: Per actuator of ``model``, the robot joint index it drives (-1 if
            it drives no robot joint with a position servo).
        assets: The files ``xml`` names (meshes, textures, height fields), by the names it
            gives them; empty for a scene of primitives, as the shipped ones are.
    """

    model: mujoco.MjModel
    xml: str
    obj: SceneObject
    robot_qpos: np.ndarray
    robot_dof: np.ndarray
    actuator_joint: np.ndarray
    settings: dict[str, Any] = field(default_factory=dict)
    assets: dict[str, bytes] = field(default_factory=dict)

    @property
    def object_qpos(self) -> int:
        """qpos address of the object's free joint (position 3, then quaternion 4)."""
        joint = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, self.obj.joint)
        return int(self.model.jnt_qposadr[joint])

    @property
    def object_geom_id(self) -> int:
        """The id of the object's collision geom in ``model``."""
        return int(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, self.obj.geom))


def _refuse_non_finite(model: mujoco.MjModel, path: str) -> None:
    """Refuse a compiled scene holding NaN or infinity (a ``pos="nan 0 0"``), which MuJoCo
    compiles and which would end a trial in a numerical error far from its cause."""
    # The fields a file writes before those MuJoCo derives from them, so the message
    # names the number to fix.
    written = ["body_pos", "body_quat", "body_ipos", "body_mass", "body_inertia", "geom_pos",
               "geom_quat", "geom_size", "site_pos", "site_quat", "jnt_pos", "jnt_axis",
               "jnt_range", "qpos0"]
    for name in sorted(dir(model), key=lambda name: (name not in written,
                                                     written.index(name) if name in written
                                                     else 0)):
        values = getattr(model, name, None) if not name.startswith("_") else None
        if (isinstance(values, np.ndarray) and values.dtype.kind == "f"
                and not np.isfinite(values).all()):
            row = int(np.argwhere(~np.isfinite(values))[0][0])
            try:  # body_pos[3] is the pos of the body model.body(3)
                owner = f" of {name.split('_')[0]} {getattr(model, name.split('_')[0])(row).name!r}"
            except (AttributeError, TypeError, IndexError, KeyError):
                owner = ""
            raise InvalidScene(path, (
                f"it holds NaN or infinity in MuJoCo's {name}[{row}]{owner}: give every "
                "position, size and other number of the file a finite value"))


class Scene:
    """A scene file read once: its robot, its objects, and trial models built from it.

    Args:
        path: The scene's MJCF file.
        keypoint_map: The robot's keypoint map, when its sites are not named after the
            keypoints (see :func:`~qpretarget.models.load_model`).

    Raises:
        InvalidScene: When MuJoCo cannot compile the file, or it holds no object.

    Example:
        >>> scene = Scene.load("shadow_ur10_table")
        >>> scene.robot_model().has_arm, scene.objects["ball"].fixtures
        (True, ('ball_post',))
    """

    def __init__(self, path: str | Path,
                 keypoint_map: str | Path | Mapping[str, Any] | KeypointMap | None = None):
        self.path = Path(path)
        self.name = self.path.stem
        try:
            spec = mujoco.MjSpec.from_file(str(self.path))
            model = spec.compile()
        except ValueError as error:
            raise InvalidScene(str(self.path), f"MuJoCo cannot compile it: {error}") from None
        _refuse_non_finite(model, str(self.path))
        self.model = model
        self.objects = self._read_objects(spec, model)
        if not self.objects:
            raise InvalidScene(str(self.path), (
                "it holds no object: add a body with a <freejoint/> and one collision geom "
                f"of type {', '.join(OBJECT_SHAPES.values())}"))
        self._keypoint_map = keypoint_map
        self._robot: RobotModel | None = None
        #: The files the scene names (meshes, textures, height fields), read once.
        self.assets = _named_files(spec, self.path.parent)

    @classmethod
    def load(cls, scene: str | Path, keypoint_map: Any = None) -> Scene:
        """Read a shipped scene by name or a scene file by path (see :func:`scene_path`)."""
        return cls(scene_path(scene), keypoint_map)

    # --- reading ------------------------------------------------------------------------
    @staticmethod
    def _read_objects(spec: mujoco.MjSpec, model: mujoco.MjModel) -> dict[str, SceneObject]:
        objects: dict[str, SceneObject] = {}
        static_bodies = [body for body in spec.bodies if body.name and not body.joints
                         and body.name != "world"]
        static_geoms = [geom for body in spec.bodies if not body.joints
                        for geom in body.geoms if geom.name]
        for body in spec.bodies:
            free = [joint for joint in body.joints if joint.type == mujoco.mjtJoint.mjJNT_FREE]
            if not free:
                continue
            geoms = [geom for geom in body.geoms if int(geom.type) in OBJECT_SHAPES]
            if len(geoms) != 1 or not geoms[0].name or not free[0].name or not body.name:
                raise InvalidScene(str(body.name), (
                    "an object body needs a name, a named <freejoint/> and exactly one named "
                    f"collision geom of type {', '.join(OBJECT_SHAPES.values())}"))
            geom = geoms[0]
            prefix = body.name + "_"
            fixtures = tuple(sorted({b.name for b in static_bodies if b.name.startswith(prefix)}
                                    | {g.name for g in static_geoms
                                       if g.name.startswith(prefix)}))
            body_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body.name)
            objects[body.name] = SceneObject(
                name=body.name, joint=free[0].name, geom=geom.name,
                shape=OBJECT_SHAPES[int(geom.type)], size=np.array(geom.size, dtype=float),
                position=np.array(body.pos, dtype=float),
                quat=np.array(body.quat, dtype=float),
                mass=float(model.body_subtreemass[body_id]), fixtures=fixtures)
        return objects

    def robot_model(self) -> RobotModel:
        """The scene's robot: the scene with its objects and their fixtures removed.

        Its joints are the scene's joints that are not free joints, in the scene's order;
        its world is the scene's world.
        """
        if self._robot is None:
            spec = mujoco.MjSpec.from_file(str(self.path))
            apply_servo_gains(spec)
            for obj in self.objects.values():
                _remove_object(spec, obj)
            model = spec.compile()
            if self._keypoint_map is not None:
                kmap = KeypointMap.load(self._keypoint_map)
            else:
                sites = {model.site(i).name for i in range(model.nsite)}
                if not set(KEYPOINT_NAMES) <= sites:
                    raise InvalidScene(str(self.path), (
                        "its robot has no sites named after the 21 keypoints; give the "
                        "robot's keypoint map (keypoint_map=... / --keypoint-map)"))
                kmap = KeypointMap.from_sites()
            self._robot = RobotModel(f"{self.name} robot", model, kmap)
        return self._robot

    # --- trials ---------------------------------------------------------------------------
    def trial_model(self, name: str, position: Sequence[float] | None = None,
                    yaw: float = 0.0, scale: float | Sequence[float] = 1.0,
                    quat: Sequence[float] | None = None) -> TrialModel:
        """The model of one trial: object ``name`` only, at ``position``, turned by ``yaw``
        about the vertical, its geom's size times ``scale``.

        Args:
            name: The object to keep (a key of :attr:`objects`).
            position: Where its body goes [m] (default: where the file puts it). Its
                fixtures move with it across the table (x and y): they stand on it, so an
                object raised to rest on them at another scale leaves them where they are.
            yaw: Turn about the world z axis [rad], on top of the file's orientation.
            scale: A factor on the geom's size (one number, or one per size entry); the
                mass scales with the volume.
            quat: The body's orientation (w, x, y, z), instead of the file's turned by
                ``yaw``.

        Raises:
            InvalidParameter: For an unknown object or a scale that is not positive.
        """
        if name not in self.objects:
            raise InvalidParameter(
                f"The scene {self.name} has no object {name!r}; it has "
                f"{', '.join(sorted(self.objects))}.", parameter="object")
        obj = self.objects[name]
        factor = np.broadcast_to(np.asarray(scale, dtype=float), (3,)).copy()
        if not np.all(factor > 0):
            raise InvalidParameter(f"An object's scale must be positive, got {scale}.")
        spec = mujoco.MjSpec.from_file(str(self.path))
        servo_gains = apply_servo_gains(spec)
        for other in self.objects.values():
            if other.name != name:
                _remove_object(spec, other)
        body = spec.body(name)
        new_position = obj.position if position is None else np.asarray(position, dtype=float)
        shift = new_position - obj.position
        _move_fixtures(spec, obj, np.array([shift[0], shift[1], 0.0]))
        body.pos = new_position
        turn = np.zeros(4)
        mujoco.mju_axisAngle2Quat(turn, np.array([0.0, 0.0, 1.0]), float(yaw))
        if quat is None:
            orientation = np.zeros(4)
            mujoco.mju_mulQuat(orientation, turn, obj.quat / np.linalg.norm(obj.quat))
        else:
            orientation = np.asarray(quat, dtype=float) / np.linalg.norm(quat)
        body.quat = orientation
        geom = spec.geom(obj.geom)
        size = obj.size * factor
        geom.size = size
        volume_ratio = volume(obj.shape, size) / volume(obj.shape, obj.size)
        if geom.mass is not None and np.isfinite(geom.mass) and geom.mass > 0:
            geom.mass = float(geom.mass) * volume_ratio
        model = spec.compile()
        xml = spec.to_xml()
        placed = SceneObject(name, obj.joint, obj.geom, obj.shape, size, new_position, orientation,
                             float(model.body_subtreemass[model.body(name).id]), obj.fixtures)
        robot = self.robot_model()
        robot_qpos = np.array([model.jnt_qposadr[model.joint(joint).id]
                               for joint in robot.joint_names], dtype=int)
        robot_dof = np.array([model.jnt_dofadr[model.joint(joint).id]
                              for joint in robot.joint_names], dtype=int)
        joint_index = {model.joint(joint).id: i for i, joint in enumerate(robot.joint_names)}
        actuator_joint = np.full(model.nu, -1, dtype=int)
        for actuator in range(model.nu):
            if (model.actuator_trntype[actuator] == mujoco.mjtTrn.mjTRN_JOINT
                    and model.actuator_biastype[actuator] == mujoco.mjtBias.mjBIAS_AFFINE):
                actuator_joint[actuator] = joint_index.get(int(model.actuator_trnid[actuator, 0]),
                                                           -1)
        return TrialModel(model, xml, placed, robot_qpos, robot_dof, actuator_joint,
                          assets=self.assets, settings={"scene": self.name, "object": name,
                                    "position": new_position.tolist(), "yaw": float(yaw),
                                    "scale": factor.tolist(), "kp_scale": servo_gains})


def _named_files(spec: mujoco.MjSpec, folder: Path) -> dict[str, bytes]:
    """The files of ``spec``'s meshes, textures and height fields, read from ``folder``, by
    the names its MJCF gives them (joined to the compiler's folder for them)."""
    files: dict[str, bytes] = {}
    kinds = ((spec.meshes, spec.compiler.meshdir), (spec.textures, spec.compiler.texturedir),
             (spec.hfields, spec.compiler.meshdir))
    for elements, subfolder in kinds:
        for element in elements:
            name = str(getattr(element, "file", "") or "")
            if not name:
                continue
            key = str(Path(subfolder) / name) if subfolder else name
            path = Path(key) if Path(key).is_absolute() else folder / key
            if path.is_file():
                files[key] = path.read_bytes()
    return files


def volume(shape: str, size: np.ndarray) -> float:
    """The volume [m^3] of a MuJoCo primitive of ``size`` (MuJoCo's half-sizes, radius
    and half-length).

    Example:
        >>> round(volume("box", np.array([0.025, 0.025, 0.05])) * 1e6, 1)  # 50x50x100 mm
        250.0
    """
    size = np.asarray(size, dtype=float)
    if shape == "box":
        return float(8.0 * size[0] * size[1] * size[2])
    if shape == "cylinder":
        return float(np.pi * size[0] ** 2 * 2.0 * size[1])
    if shape == "sphere":
        return float(4.0 / 3.0 * np.pi * size[0] ** 3)
    if shape == "capsule":
        return float(np.pi * size[0] ** 2 * (2.0 * size[1] + 4.0 / 3.0 * size[0]))
    if shape == "ellipsoid":
        return float(4.0 / 3.0 * np.pi * size[0] * size[1] * size[2])
    raise InvalidParameter(f"Unknown object shape {shape!r}.")


def static_surface_height(model: mujoco.MjModel, data: mujoco.MjData, x: float, y: float,
                          top: float = 3.0) -> tuple[float, int] | None:
    """The height [m] and geom of the highest static surface at (x, y) (a table, a post;
    None where there is none): a ray cast down from ``top``, through everything that
    moves (the robot, the objects), after ``mj_forward``.

    Example:
        >>> model = Scene.load("shadow_ur10_table").robot_model().model
        >>> data = mujoco.MjData(model)
        >>> mujoco.mj_forward(model, data)
        >>> height, geom = static_surface_height(model, data, 0.85, -0.15)
        >>> round(height, 3), model.geom(geom).name
        (0.25, 'table_top')
    """
    origin = np.array([x, y, top])
    down = np.array([0.0, 0.0, -1.0])
    geom = np.zeros(1, dtype=np.int32)
    for _ in range(64):
        distance = mujoco.mj_ray(model, data, origin, down, None, 1, -1, geom)
        if distance < 0:
            return None
        hit = origin[2] - distance
        if model.body_weldid[model.geom_bodyid[geom[0]]] == 0:
            return float(hit), int(geom[0])
        origin = np.array([x, y, hit - 1e-6])
    return None


def _remove_object(spec: mujoco.MjSpec, obj: SceneObject, keep: set[str] | None = None) -> None:
    """Delete an object's body and its fixtures (but those in ``keep``) from ``spec``."""
    keep = keep or set()
    spec.delete(spec.body(obj.name))
    for fixture in obj.fixtures:
        if fixture in keep:
            continue
        body = spec.body(fixture)
        if body is not None:
            spec.delete(body)
            continue
        geom = spec.geom(fixture)
        if geom is not None:
            spec.delete(geom)


def _move_fixtures(spec: mujoco.MjSpec, obj: SceneObject, shift: np.ndarray) -> None:
    """Move an object's fixtures by ``shift`` (world frame; fixtures' parents are static)."""
    if not np.any(shift):
        return
    for fixture in obj.fixtures:
        element = spec.body(fixture) or spec.geom(fixture)
        if element is None:
            continue
        # A fixture geom sits in a static body: shift it in that body's frame (the scene's
        # static bodies are not turned, the case the shipped scenes use).
        element.pos = np.asarray(element.pos, dtype=float) + shift
