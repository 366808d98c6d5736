"""Grasps planned from the geometry (issue 23, item 2): the approach, the placement and the
closing chosen from the object's shape, size and pose, for the hand the robot model gives."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from qpretarget.models import load_model
from qpretarget.preprocess import Preprocessor
from qpretarget.sim import Scene
from qpretarget.sim.demonstrations import (
    GraspPlan,
    _arm_clearance,
    _arm_geoms,
    _chain_angles,
    _flat_surface,
    grasp_demonstration,
    grasp_kind,
    grasp_palm,
    pinch_geometry,
    squeeze_direction,
)
from qpretarget.sim.scene import SceneObject
from qpretarget.synth import FINGER_ANGLE_SLICES, HumanHand

TABLE = 0.25
RADIAL = np.array([1.0, 0.0, 0.0])  # an object in front of the robot's base


def make(shape: str, size, position, quat=(1.0, 0.0, 0.0, 0.0)) -> SceneObject:
    return SceneObject("thing", "thing_joint", "thing_geom", shape, np.array(size, float),
                       np.array(position, float), np.array(quat, float), 0.2)


def turned(axis, angle) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_axisAngle2Quat(quat, np.array(axis, float), angle)
    return quat


def rotation(quat) -> np.ndarray:
    matrix = np.zeros(9)
    mujoco.mju_quat2Mat(matrix, np.asarray(quat, float))
    return matrix.reshape(3, 3)


@pytest.fixture(scope="module")
def robot():
    return Scene.load("shadow_ur10_table").robot_model()


def test_a_lying_cylinder_is_squeezed_across_its_axis_whichever_way_it_points():
    for yaw in (0.0, 0.7, 1.4, -1.0):
        quat = np.zeros(4)
        mujoco.mju_mulQuat(quat, turned([0, 0, 1], yaw), turned([1, 0, 0], np.pi / 2))
        bottle = make("cylinder", [0.03, 0.09], [0.85, 0.0, TABLE + 0.03], quat)
        direction, width = squeeze_direction(bottle, rotation(quat), RADIAL,
                                             max_width=GraspPlan().top_max_width)
        axis = rotation(quat)[:, 2]
        assert abs(direction @ axis) < 1e-9 and width == pytest.approx(0.06)
        assert direction @ RADIAL >= 0  # the fingers point away from the base


def test_a_box_is_squeezed_square_to_a_face_the_one_turned_least_from_the_reach():
    quat = turned([0, 0, 1], 0.3)
    box = make("box", [0.03, 0.06, 0.05], [0.85, 0.0, TABLE + 0.05], quat)
    direction, width = squeeze_direction(box, rotation(quat), RADIAL,
                                          max_width=GraspPlan().top_max_width)
    assert np.allclose(direction, rotation(quat)[:, 0])  # its 60 mm face normal, 0.3 rad
    assert width == pytest.approx(0.06)
    # Wider than the hand takes that way, it is squeezed across its narrower side.
    direction, width = squeeze_direction(box, rotation(quat), RADIAL, max_width=0.05)
    assert np.allclose(direction, rotation(quat)[:, 0]) and width == pytest.approx(0.06)
    # Round about the vertical, it is squeezed along the reach.
    can = make("cylinder", [0.033, 0.06], [0.85, 0.3, TABLE + 0.06])
    reach = can.position * [1, 1, 0] / np.linalg.norm(can.position[:2])
    direction, _ = squeeze_direction(can, np.eye(3), reach, max_width=0.105)
    assert np.allclose(direction, reach)


@pytest.mark.parametrize("shape, size, quat, height, kind", [
    ("box", [0.025, 0.025, 0.05], (1, 0, 0, 0), 0.05, "top"),          # a standing block
    ("cylinder", [0.033, 0.06], (1, 0, 0, 0), 0.06, "top"),             # a standing can
    ("box", [0.09, 0.035, 0.015], (1, 0, 0, 0), 0.015, "pinch"),        # a flat box, lying
    ("cylinder", [0.02, 0.08], tuple(turned([1, 0, 0], np.pi / 2)), 0.02, "pinch"),  # lying
    ("capsule", [0.02, 0.03], tuple(turned([1, 0, 0], np.pi / 2)), 0.02, "pinch"),
    ("ellipsoid", [0.04, 0.03, 0.02], (1, 0, 0, 0), 0.02, "pinch"),
    ("sphere", [0.02], (1, 0, 0, 0), 0.02, "pinch"),                    # a small ball
    ("sphere", [0.06], (1, 0, 0, 0), 0.06, "side"),                     # 12 cm across
    ("cylinder", [0.06, 0.05], (1, 0, 0, 0), 0.05, "side"),             # a wide pot
])
def test_the_grasp_is_chosen_from_the_shape_size_and_pose(shape, size, quat, height, kind):
    obj = make(shape, size, [0.85, 0.0, TABLE + height], quat)
    assert grasp_kind(obj, GraspPlan(), support_height=TABLE) == kind


def test_an_object_raised_on_a_post_is_grasped_from_the_top_not_pinched():
    ball = make("sphere", [0.0335], [0.85, 0.25, TABLE + 0.05 + 0.0335])
    assert grasp_kind(ball, GraspPlan(), support_height=TABLE) == "top"
    assert grasp_kind(ball, GraspPlan(), support_height=TABLE + 0.05) == "pinch"


def test_a_pinch_closes_the_retargeted_thumb_and_fingertips_on_the_objects_sides(robot):
    """The pinch is placed from the robot's own retargeted fingertips: where the thumb tip
    and the index and middle tips are the object's width apart, their midpoint is below
    the object's centre by plan.pinch_drop of its half-height and the thumb on the side
    nearer the robot."""
    quat = turned([0, 0, 1], 0.4)
    obj = make("box", [0.02, 0.05, 0.015], [0.85, -0.05, TABLE + 0.015], quat)
    plan = GraspPlan()
    assert grasp_kind(obj, plan, support_height=TABLE) == "pinch"
    hand = HumanHand()
    palm = grasp_palm(robot, obj, obj.position, rotation(quat), plan, TABLE, None, hand)
    point, _ = pinch_geometry(robot, hand, 0.04)
    below = plan.pinch_drop * 0.015  # the box lies flat, 30 mm tall
    assert plan.pinch_drop == 0.5
    assert np.allclose(palm[0] + palm[1] @ point, obj.position - [0.0, 0.0, below],
                       atol=1e-9)
    # pinch_drop 0: at the centre
    centred = grasp_palm(robot, obj, obj.position, rotation(quat),
                         GraspPlan(pinch_drop=0.0), TABLE, None, hand)
    assert np.allclose(centred[0] + centred[1] @ point, obj.position, atol=1e-9)
    # The palm faces down (within the turn that keeps the arm off the table).
    assert (palm[1] @ np.array([0.0, -1.0, 0.0]))[2] < -0.5
    # The retargeted tips at that closure: the thumb on the near side, the fingers far.
    pre = Preprocessor(robot, alpha=1.0, hpe_to_world=(np.zeros(3), np.eye(3)))
    closures = np.linspace(0, 1, 41)
    gaps = []
    for s in closures:
        angles = np.zeros(20)
        for finger in ("thumb", "index", "middle", "ring", "little"):
            angles[FINGER_ANGLE_SLICES[finger]] = _chain_angles(finger, s, "pinch")
        tips = pre.process(hand.keypoints(angles, check_limits=False)).hand_points
        gaps.append((np.linalg.norm(0.5 * (tips[8] + tips[12]) - tips[4]), tips))
    _, tips = min(gaps, key=lambda g: abs(g[0] - (0.04 + 0.018)))
    thumb, fingers = palm[0] + palm[1] @ tips[4], palm[0] + palm[1] @ (0.5 * (tips[8] + tips[12]))
    across = rotation(quat)[:, 0]  # the box's 40 mm side, turned 0.4 rad from the reach
    assert (thumb - obj.position) @ across < 0 < (fingers - obj.position) @ across


def test_a_low_top_grasp_pitches_the_palm_to_keep_the_arm_off_the_table(robot):
    plan = GraspPlan(pinch_max_height=0.0)  # a palm on its top, not a pinch
    obj = make("box", [0.04, 0.03, 0.03], [0.8, 0.0, TABLE + 0.03])
    surface = _flat_surface(obj, obj.position, np.eye(3), TABLE)
    flat = grasp_palm(robot, obj, obj.position, np.eye(3), GraspPlan(
        pinch_max_height=0.0, top_max_pitch=0.0), TABLE)
    assert _arm_clearance(_arm_geoms(robot, palm=flat), flat, surface) < plan.arm_clearance
    palm = grasp_palm(robot, obj, obj.position, np.eye(3), plan, TABLE)
    assert _arm_clearance(_arm_geoms(robot, palm=palm), palm, surface) >= plan.arm_clearance
    assert palm[1][2, 2] < -0.05  # the fingers pitched down
    # With nothing under the arm there is nothing to keep clear: the palm stays flat.
    free = grasp_palm(robot, obj, obj.position, np.eye(3), plan, TABLE, lambda x, y: None)
    assert abs(free[1][2, 2]) < 1e-9


def test_the_arm_is_posed_for_the_palm_it_must_reach(robot):
    """The arm's geoms are taken where the arm stands with its palm at the grasp (solved
    for it), not where they sit at the home pose."""
    from qpretarget.sim.demonstrations import _arm_inverse_kinematics

    data = mujoco.MjData(robot.model)
    home = robot.home_hand_pose()
    target = (home[0] + np.array([0.05, 0.15, -0.12]), home[1])
    q = _arm_inverse_kinematics(robot, data, robot.initial_q(), target)
    robot.forward(data, q)
    reached = robot.hand_pose(data)
    assert np.linalg.norm(reached[0] - target[0]) < 2e-3
    assert np.allclose(reached[1], target[1], atol=1e-2)
    posed = {g.position.round(4).tobytes() for g in _arm_geoms(robot, palm=target)}
    at_home = {g.position.round(4).tobytes() for g in _arm_geoms(robot)}
    assert posed != at_home


def test_the_planner_serves_another_hand_from_its_model():
    """Nothing in the planner is Shadow-on-an-arm specific: a hand on its fixed mount
    gets its grasps from its own palm, fingertips and keypoint map."""
    hand_robot = load_model("shadow_hand")
    data = mujoco.MjData(hand_robot.model)
    hand_robot.forward(data, hand_robot.initial_q())
    palm_position, _ = hand_robot.hand_pose(data)
    obj = make("box", [0.02, 0.04, 0.012], palm_position + np.array([0.0, -0.1, 0.0]))
    demo = grasp_demonstration(hand_robot, obj, obj.position, obj.quat,
                               support_height=float(obj.position[2] - 0.012))
    assert demo.meta["plan"]["grasp"] == "auto"
    assert np.all(np.isfinite(demo.trajectory.keypoints))
    assert any(np.all(np.isfinite(v)) for v in demo.contact.values())  # fingers touch it
