"""A hand without an arm, in physics: on a six-dof mount driven by position actuators.

:func:`mounted_hand_scene` writes a scene (:class:`~qpretarget.sim.Scene`) in which any hand
the loader reads (an MJCF or URDF, :func:`~qpretarget.models.load_model`) stands in for the
arm and hand of another scene, before that scene's table and objects. The hand's root body
hangs from a *mount*: three slides (x, y, z of the world) and three hinges (about x, y, z, in
turn), each driven by a position actuator, so that the palm goes where the controller's palm
task sends it through forces, as an arm's would, with no weld and no teleport. The hand and
the mount are gravity-compensated (``gravcomp``), so the mount's servos carry what the hand
lifts and not its own weight, as an arm's controller compensates its payload's.

At zero mount joints the palm is where the built-in ``shadow_ur10`` puts it at home in the
table scene: about 0.80 m in front of the world origin, 0.45 m up, palm down, fingers along
+x, so the same demonstrations reach the same objects.

The mount's servo gains are ours, chosen for a critically damped 50 rad/s response of the
slides with a 0.75 kg hand (kp 2000 N/m, kv 80 N s/m: a 500 g object sags the palm by
2.5 mm) and 100 rad/s of the hinges (kp 30 N m/rad, kv 0.6 N m s/rad). The hand's own
actuators keep their gains; a ``kp_scale`` (see :func:`~qpretarget.sim.scene.apply_servo_gains`)
changes those of this scene's copy.

Example:
    >>> import tempfile
    >>> from qpretarget.models import load_model
    >>> from qpretarget.sim import Scene
    >>> folder = tempfile.TemporaryDirectory()
    >>> path = mounted_hand_scene(load_model("shadow_hand"), folder.name)
    >>> scene = Scene(path, keypoint_map=load_model("shadow_hand").keypoint_map)
    >>> robot = scene.robot_model()
    >>> robot.joint_names[:3], robot.has_arm
    (['mount_x', 'mount_y', 'mount_z'], True)
    >>> folder.cleanup()
"""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import IO, Any
from xml.etree import ElementTree

import numpy as np

from ..atomic_files import write_text_atomic, write_with
from ..exceptions import InvalidParameter
from ..models import RobotModel
from .demonstrations import planner_frame
from .scene import scene_path

#: The mount's joints: slides along the world's x, y, z, then hinges about x, y, z.
MOUNT_JOINTS: tuple[str, ...] = ("mount_x", "mount_y", "mount_z", "mount_rx", "mount_ry",
                                 "mount_rz")
#: Where the palm is at zero mount joints [m]: shadow_ur10's home palm in the table scene.
MOUNT_HOME = (0.80, 0.05, 0.45)
#: The slides' travel about that home [m] and the hinges' [rad].
SLIDE_RANGE = 0.5
HINGE_RANGE = 3.1
#: Servo gains (see the module's docstring): kp [N/m, N m/rad] and kv [N s/m, N m s/rad].
SLIDE_GAINS = (2000.0, 80.0)
HINGE_GAINS = (30.0, 0.6)
#: The mount body's own mass [kg] (MuJoCo needs one on a body with joints).
MOUNT_MASS = 0.05


def home_rotation(robot: RobotModel) -> np.ndarray:
    """The rotation (3, 3) of the hand frame in the world at zero mount joints: the palm
    frame the grasp planner places (:func:`~qpretarget.sim.demonstrations.planner_frame`)
    with its fingers along +x, the back of the hand up (the palm facing down) and, on a
    right hand, the thumb's side toward +y.

    Example:
        >>> from qpretarget.models import load_model
        >>> rotation = home_rotation(load_model("shadow_hand"))
        >>> bool(np.allclose(rotation @ rotation.T, np.eye(3)))
        True
    """
    _, axes = planner_frame(robot)
    # The planner's x (thumb side), y (back of the hand) and z (fingers) in the world.
    world = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    return world @ axes.T


def _matrix_to_quat(rotation: np.ndarray) -> np.ndarray:
    import mujoco

    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation, dtype=float).reshape(9))
    return quat


def _number_list(values: Any) -> str:
    return " ".join(repr(float(v)) for v in values)


def mounted_hand_scene(robot: RobotModel, out_dir: str | Path,
                       like: str | Path = "shadow_ur10_table",
                       name: str | None = None, kp_scale: float | None = None) -> Path:
    """Write a scene of ``robot`` on a six-dof mount before the table and objects of the
    scene ``like`` (a shipped scene's name or a scene file); return the scene file's path.

    The folder gets the scene file and the hand's mesh files (by name). The robot of the
    scene is the hand with the mount's six joints first (:data:`MOUNT_JOINTS`); its keypoint
    map is ``robot``'s (``Scene(path, keypoint_map=robot.keypoint_map)``). ``kp_scale``
    multiplies the stiffness of the hand's own position servos in the scene's copy (a
    ``qpretarget.kp_scale`` numeric per actuator; the mount's are left as they are).

    Raises:
        InvalidParameter: For a hand whose map lacks the points that orient it, or whose
            root body already has joints (a floating base: load it without one).
    """
    if robot.floating_base:
        raise InvalidParameter(
            f"{robot.name} is loaded on a floating base; load it without one (a map without "
            "floating_base) to put it on the mount.")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    root = ElementTree.fromstring(robot.to_xml())
    worldbody = root.find("worldbody")
    bodies = [] if worldbody is None else worldbody.findall("body")
    if worldbody is None or len(bodies) != 1 or bodies[0].find("joint") is not None \
            or bodies[0].find("freejoint") is not None:
        raise InvalidParameter(
            f"{robot.name} needs one root body without joints to go on the mount.")
    hand_root = bodies[0]
    # The hand frame's pose in its root body's frame, to put the hand frame at the home.
    import mujoco

    data = mujoco.MjData(robot.model)
    robot.forward(data, robot.initial_q())
    root_id = robot.model.body(hand_root.get("name")).id if hand_root.get("name") else 1
    root_position, root_rotation = data.xpos[root_id].copy(), data.xmat[root_id].reshape(3, 3)
    hand_position, hand_rotation = robot.hand_pose(data)
    in_root_position = root_rotation.T @ (hand_position - root_position)
    in_root_rotation = root_rotation.T @ hand_rotation
    # World rotation of the root body so that the hand frame has home_rotation.
    world_hand = home_rotation(robot)
    world_root = world_hand @ in_root_rotation.T
    home = np.asarray(MOUNT_HOME, dtype=float)
    root_at = home - world_root @ in_root_position
    for key in ("pos", "quat", "euler", "axisangle", "xyaxes", "zaxis"):
        hand_root.attrib.pop(key, None)
    hand_root.set("quat", _number_list(_matrix_to_quat(world_root)))
    worldbody.remove(hand_root)
    mount = ElementTree.SubElement(worldbody, "body", name="mount", pos=_number_list(root_at),
                                   gravcomp="1")
    ElementTree.SubElement(mount, "inertial", pos="0 0 0", mass=f"{MOUNT_MASS}",
                           diaginertia="1e-5 1e-5 1e-5")
    for joint, axis in zip(MOUNT_JOINTS, ("1 0 0", "0 1 0", "0 0 1") * 2, strict=True):
        hinge = joint.startswith("mount_r")
        reach = HINGE_RANGE if hinge else SLIDE_RANGE
        # Every attribute explicit: the model's main default class must not change them.
        ElementTree.SubElement(mount, "joint", name=joint, type="hinge" if hinge else "slide",
                               axis=axis, pos="0 0 0", range=f"{-reach} {reach}",
                               limited="true", ref="0", stiffness="0", damping="0",
                               frictionloss="0", armature="0.001")
    # The hinges turn the hand about the palm's home point, not the mount's origin.
    mount.set("pos", _number_list(home))
    hand_root.set("pos", _number_list(root_at - home))
    mount.append(hand_root)
    for body in mount.iter("body"):
        body.set("gravcomp", "1")
    actuators = root.find("actuator")
    if actuators is None:
        actuators = ElementTree.SubElement(root, "actuator")
    for joint in MOUNT_JOINTS:
        hinge = joint.startswith("mount_r")
        kp, kv = HINGE_GAINS if hinge else SLIDE_GAINS
        reach = HINGE_RANGE if hinge else SLIDE_RANGE
        # Before the hand's own (the order of the joints).
        actuators.insert(MOUNT_JOINTS.index(joint), ElementTree.Element(
            "position", name=f"A_{joint}", joint=joint, kp=f"{kp}", kv=f"{kv}",
            ctrlrange=f"{-reach} {reach}", ctrllimited="true", forcelimited="false",
            gear="1"))
    # Keyframes: the mount's joints and servos come first, at zero.
    for keyframe in root.iter("key"):
        for attribute in ("qpos", "qvel", "ctrl"):
            if keyframe.get(attribute):
                keyframe.set(attribute, "0 0 0 0 0 0 " + keyframe.get(attribute, ""))
    _add_scene_parts(root, Path(scene_path(like)))
    if kp_scale is not None:
        if not (np.isfinite(kp_scale) and kp_scale > 0):
            raise InvalidParameter(f"{{option}} must be a positive factor, got {kp_scale}.",
                                   parameter="kp_scale")
        custom = root.find("custom")
        if custom is None:
            custom = ElementTree.SubElement(root, "custom")
        for actuator in actuators:
            actuator_name = actuator.get("name")
            if actuator_name and actuator_name not in {f"A_{j}" for j in MOUNT_JOINTS}:
                ElementTree.SubElement(custom, "numeric",
                                       name=f"qpretarget.kp_scale:{actuator_name}",
                                       data=f"{float(kp_scale)}")
    for file_name, content in robot.xml_assets().items():
        write_with(out / file_name, partial(_write_bytes, content))
    path = out / f"{name or _scene_name(robot)}.xml"
    write_text_atomic(path, ElementTree.tostring(root, encoding="unicode") + "\n")
    return path


def _write_bytes(content: bytes, stream: IO[bytes]) -> None:
    stream.write(content)


def _scene_name(robot: RobotModel) -> str:
    stem = Path(str(robot.name)).stem or "hand"
    return f"{stem}_mounted_table"


def _add_scene_parts(root: ElementTree.Element, scene_file: Path) -> None:
    """Add the table, objects and what they need of the scene file to the hand's MJCF
    ``root``: its default classes, its assets made in the file (materials, built-in
    textures) and the bodies and geoms of its world that are not its robot's (a body is the
    robot's when a joint other than a free joint is in its subtree). Its ``<include>``,
    ``<custom>`` and the rest stay out, so a scene that includes its robot or holds it
    inline (a generated set's ``scene.xml``) gives the same parts."""
    scene = ElementTree.parse(scene_file).getroot()
    defaults = root.find("default")
    if defaults is None:
        defaults = ElementTree.SubElement(root, "default")
    classes = {element.get("class") for element in root.iter("default")}
    for section in scene.findall("default"):
        for child in section.iter("default"):
            if child is not section and child.get("class") not in classes and \
                    child in list(section):
                defaults.append(child)
    assets = root.find("asset")
    if assets is None:
        assets = ElementTree.SubElement(root, "asset")
    named = {(child.tag, child.get("name")) for child in assets}
    for section in scene.findall("asset"):
        for child in list(section):
            if child.tag in ("material", "texture") and child.get("file") is None and \
                    (child.tag, child.get("name")) not in named:
                assets.append(child)
    worldbody = root.find("worldbody")
    assert worldbody is not None
    # A light or camera of the hand's own model of the same name (the scene's copy of it)
    # stays the hand's.
    taken = {(element.tag, element.get("name")) for element in root.iter()
             if element.get("name")}
    for section in scene.findall("worldbody"):
        for child in list(section):
            if child.get("name") and (child.tag, child.get("name")) in taken:
                continue
            if child.tag == "body" and any(joint.tag == "joint" and joint.get("type") != "free"
                                           for joint in child.iter()):
                continue  # the scene's robot
            if child.tag in ("body", "geom", "site", "light", "camera", "frame"):
                worldbody.append(child)
