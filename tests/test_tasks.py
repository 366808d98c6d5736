"""Tests of qpretarget.tasks: conventions, targets, costs and errors, the parameter record,
closed-loop behaviour through ``mink.solve_ik`` and ``qpretarget.solvers.solve_ik`` on every
installed solver, and the tendon coupling.

The finite-difference checks of every task's Jacobian are in ``tests/test_jacobians.py``
(one harness for the suite).
"""

from __future__ import annotations

import copy
import pickle

import mink
import mujoco
import numpy as np
import pytest
import qpsolvers
from conftest import random_q
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from qpretarget import exceptions
from qpretarget.keypoints import DIP_INDICES, FINGERS, TIP_INDICES
from qpretarget.models import RobotModel, load_model
from qpretarget.solvers import solve_ik
from qpretarget.tasks import (
    DipTask,
    FingertipTask,
    KeypointPositionTask,
    LinearCouplingLaw,
    PalmPoseTask,
    PolynomialCouplingLaw,
    PostureTask,
    TendonCouplingTask,
    fixed_tendon_pairs,
)
from qpretarget.tasks.keypoint_position_task import KeypointTaskBlock

DT = 0.01

INSTALLED = sorted(qpsolvers.available_solvers)

#: Settings ``mink.solve_ik`` passes to each solver through qpsolvers: known solver
#: behaviours instead of ad hoc ifs. OSQP's default tolerance (eps_abs = 1e-3) stalls
#: convergence at the millimetre level; the tests ask it for the accuracy the active-set
#: solvers reach by construction. (``qpretarget.solvers.solve_ik`` runs every solver with
#: its own tight defaults.) An installed solver without an entry fails the tests.
SOLVER_SETTINGS: dict[str, dict[str, object]] = {
    "daqp": {},
    "quadprog": {},
    "proxqp": {},
    "osqp": {"eps_abs": 1e-10, "eps_rel": 0.0, "polishing": True},
}

pytestmark = [
    # qpsolvers converts dense matrices for OSQP and calls osqp 1.x's solve() without
    # raise_error: both warnings are about qpsolvers/osqp, not about the tasks.
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:The default value of raise_error"),
]

APIS = ["mink.solve_ik", "qpretarget.solve_ik"]


@pytest.fixture(params=APIS)
def api(request: pytest.FixtureRequest) -> str:
    """Which solve_ik a closed-loop test runs through: mink's, or ours (the same QP)."""
    return request.param


def solve(configuration: mink.Configuration, tasks: list, solver: str, api: str,
          **kwargs) -> np.ndarray:
    """One solve_ik step (velocity [rad/s]) with the solver's test settings."""
    if solver not in SOLVER_SETTINGS:
        pytest.fail(f"{solver} is installed but has no SOLVER_SETTINGS entry: add one")
    if api == "mink.solve_ik":
        return mink.solve_ik(configuration, tasks, DT, solver, **SOLVER_SETTINGS[solver],
                             **kwargs)
    return solve_ik(configuration, tasks, DT, solver, **kwargs)


# --- conventions ------------------------------------------------------------------------


@pytest.mark.parametrize("finger", FINGERS)
def test_hand_frame_point_ignores_the_arm(robot: RobotModel, finger: str) -> None:
    rng = np.random.default_rng(7)
    q = random_q(robot, rng)
    configuration = mink.Configuration(robot.model, q)
    task = FingertipTask(robot, finger)
    task.set_target(np.zeros(3))
    assert np.abs(task.compute_jacobian(configuration)[:, robot.arm_dofs]).max() < 1e-12
    before = task.compute_error(configuration)
    moved = q.copy()
    moved[robot.arm_qpos] = random_q(robot, rng)[robot.arm_qpos]
    configuration.update(moved)
    np.testing.assert_allclose(task.compute_error(configuration), before, atol=1e-12)


def test_point_tasks_agree_with_the_robot_model(robot: RobotModel) -> None:
    q = random_q(robot, np.random.default_rng(3))
    configuration = mink.Configuration(robot.model, q)
    hand_points = robot.hand_frame_keypoints(q)
    world_points = robot.keypoint_positions(configuration.data)
    for finger in FINGERS:
        for task_class, index in ((FingertipTask, TIP_INDICES[finger]),
                                  (DipTask, DIP_INDICES[finger])):
            np.testing.assert_allclose(task_class(robot, finger).position(configuration),
                                       hand_points[index], atol=1e-12)
            np.testing.assert_allclose(
                task_class(robot, finger, frame="world").position(configuration),
                world_points[index], atol=1e-12)
            task = task_class(robot, finger, frame="world")
            task.set_target(world_points[index] + [0.01, -0.02, 0.03])
            # The Euclidean difference, not an SE(3) logarithm.
            np.testing.assert_allclose(task.compute_error(configuration),
                                       [-0.01, 0.02, -0.03], atol=1e-12)


def test_palm_pose_error_is_world_rotation_vector(robot: RobotModel) -> None:
    rng = np.random.default_rng(11)
    configuration = mink.Configuration(robot.model, random_q(robot, rng))
    position, rotation = robot.hand_pose(configuration.data)
    target_rotation = Rotation.from_rotvec(rng.normal(scale=0.6, size=3)).as_matrix()
    task = PalmPoseTask(robot)
    task.set_target(position + [0.1, 0.0, -0.2], target_rotation)
    error = task.compute_error(configuration)
    np.testing.assert_allclose(error[:3], [-0.1, 0.0, 0.2], atol=1e-12)
    expected = Rotation.from_matrix(rotation @ target_rotation.T).as_rotvec()
    np.testing.assert_allclose(error[3:], expected, atol=1e-9)
    # A (w, x, y, z) quaternion target gives the same error as its matrix.
    x, y, z, w = Rotation.from_matrix(target_rotation).as_quat()
    task.set_target(position + [0.1, 0.0, -0.2], [w, x, y, z])
    np.testing.assert_allclose(task.compute_error(configuration), error, atol=1e-9)
    # A target turned by 1.9 pi about z: the error takes the short way round, 0.1 pi.
    long_way = Rotation.from_rotvec([0.0, 0.0, 1.9 * np.pi]).as_matrix()
    task.set_target(position, long_way @ rotation)
    np.testing.assert_allclose(task.compute_error(configuration)[3:],
                               [0.0, 0.0, 0.1 * np.pi], atol=1e-9)


def test_tasks_raise_our_errors_which_are_also_minks() -> None:
    robot = load_model("shadow_hand")
    configuration = mink.Configuration(robot.model, robot.initial_q())
    for task in (FingertipTask(robot, "index"), PalmPoseTask(robot)):
        with pytest.raises(exceptions.TargetNotSet, match="set_target"):
            task.compute_error(configuration)
        with pytest.raises(mink.exceptions.TargetNotSet):
            task.compute_jacobian(configuration)
        with pytest.raises(mink.exceptions.TargetNotSet):
            _ = task.target
    with pytest.raises(exceptions.UnknownFinger, match="thumb, index, middle, ring, little"):
        FingertipTask(robot, "pinky")
    with pytest.raises(exceptions.UnknownFinger):
        DipTask(robot, "index_finger")
    with pytest.raises(exceptions.UnknownKeypoint, match="index_tip"):
        KeypointPositionTask(robot, "index_nail")
    with pytest.raises(exceptions.UnknownKeypoint):
        KeypointPositionTask(robot, 21)
    with pytest.raises(exceptions.UnknownTaskFrame, match="hand, world"):
        FingertipTask(robot, "index", frame="palm")
    with pytest.raises(mink.exceptions.TaskDefinitionError):
        FingertipTask(robot, "index", cost=[1.0, 2.0])
    with pytest.raises(exceptions.InvalidTaskDefinition):
        PalmPoseTask(robot, orientation_cost=-1.0)
    with pytest.raises(mink.exceptions.InvalidGain):
        FingertipTask(robot, "index", gain=1.5)
    with pytest.raises(mink.exceptions.InvalidTarget):
        FingertipTask(robot, "index").set_target([0.0, np.nan, 0.0])
    with pytest.raises(exceptions.InvalidRotation):
        PalmPoseTask(robot).set_target(np.zeros(3), 2.0 * np.eye(3))
    task = FingertipTask(robot, "index", cost=[1.0, 2.0, 3.0])
    task.set_target([0.1, 0.2, 0.3])
    np.testing.assert_array_equal(task.target, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(task.cost, [1.0, 2.0, 3.0])


# --- the parameter record of the point tasks ----------------------------------------------


def test_point_task_parameters_are_properties_of_one_record(shadow_hand: RobotModel) -> None:
    task = FingertipTask(shadow_hand, "index", cost=[1.0, 2.0, 3.0], gain=0.5,
                         lm_damping=0.2)
    assert (task.gain, task.lm_damping) == (0.5, 0.2)
    view = task.cost
    try:  # an in-place write either counts or is refused (a read-only view)
        view[0] = 7.0
    except ValueError:
        np.testing.assert_array_equal(task.cost, [1.0, 2.0, 3.0])
    else:
        np.testing.assert_array_equal(task.cost, [7.0, 2.0, 3.0])
    task.cost = 2.0
    np.testing.assert_array_equal(task.cost, [2.0, 2.0, 2.0])
    task.gain, task.lm_damping = 1.0, 0.0
    assert (task.gain, task.lm_damping) == (1.0, 0.0)
    # Checked as at construction (which raises mink's own InvalidGain / InvalidDamping;
    # the setters raise our InvalidTaskDefinition, a mink TaskDefinitionError: both are
    # mink errors).
    for setting, value in (("gain", 1.5), ("gain", -0.1), ("lm_damping", -1.0),
                           ("cost", [1.0, -1.0, 1.0]), ("cost", [1.0, np.nan, 1.0])):
        with pytest.raises(mink.exceptions.TaskDefinitionError):
            setattr(task, setting, value)
        with pytest.raises(mink.exceptions.MinkError):
            FingertipTask(shadow_hand, "index", **{setting: value})
    assert (task.gain, task.lm_damping) == (1.0, 0.0)
    np.testing.assert_array_equal(task.cost, [2.0, 2.0, 2.0])
    with pytest.raises(AttributeError):
        task.frame = "world"  # fixed at construction
    task.set_target([0.1, 0.2, 0.3])
    target = task.target
    target[0] = 5.0  # a copy
    np.testing.assert_array_equal(task.target, [0.1, 0.2, 0.3])
    assert "index_tip" in repr(task) and "hand" in repr(task)


def test_set_targets_sets_each_task_in_a_block_or_not(shadow_hand: RobotModel) -> None:
    tasks = [KeypointPositionTask(shadow_hand, k) for k in (4, 8, 12)]
    points = np.arange(9.0).reshape(3, 3)
    KeypointPositionTask.set_targets(tasks, points)  # no block yet: one by one
    for task, point in zip(tasks, points, strict=True):
        np.testing.assert_array_equal(task.target, point)
    block = KeypointTaskBlock.of(tasks)
    assert KeypointTaskBlock.of(tasks) is block
    KeypointPositionTask.set_targets(tasks, points + 1.0)  # the block's fast path
    np.testing.assert_array_equal(block.records[:, :3], points + 1.0)
    for task, point in zip(tasks, points + 1.0, strict=True):
        np.testing.assert_array_equal(task.target, point)
    # Another block takes the middle task: both lists still set what they are given.
    other = KeypointTaskBlock.of([tasks[1]])
    KeypointPositionTask.set_targets(tasks, points + 2.0)
    np.testing.assert_array_equal(tasks[1].target, points[1] + 2.0)
    KeypointPositionTask.set_targets([tasks[1]], points[:1])
    np.testing.assert_array_equal(tasks[1].target, points[0])
    assert block.intact() and tasks[1]._block is block
    np.testing.assert_array_equal(block.records[1, :3], points[0])
    assert other.intact() and tasks[1]._block is other
    with pytest.raises(ValueError):
        KeypointPositionTask.set_targets(tasks[:2], points)


@pytest.mark.parametrize("copier", ["deepcopy", "pickle"])
def test_a_copied_point_task_owns_its_parameters(shadow_hand: RobotModel,
                                                 copier: str) -> None:
    configuration = mink.Configuration(shadow_hand.model, shadow_hand.initial_q())
    tasks = [FingertipTask(shadow_hand, finger) for finger in ("thumb", "index")]
    for task in tasks:
        task.set_target_from_configuration(configuration)
    KeypointTaskBlock.of(tasks)  # bound, as a solver binds them
    original = tasks[1]
    copied = (copy.deepcopy(original) if copier == "deepcopy"
              else pickle.loads(pickle.dumps(original)))
    copied.set_cost(5.0)
    copied.set_target([0.0, 0.0, 0.1])
    np.testing.assert_array_equal(original.cost, [1.0, 1.0, 1.0])
    assert not np.array_equal(original.target, copied.target)
    original.gain = 0.3
    assert copied.gain == 1.0
    np.testing.assert_allclose(copied.compute_error(configuration),
                               original.position(configuration) - [0.0, 0.0, 0.1])
    with pytest.raises(TypeError, match="rebuilt by the solver"):
        pickle.dumps(original._block)


# --- mink.solve_ik, every installed solver ------------------------------------------


@pytest.mark.parametrize("solver", INSTALLED)
def test_no_task_gives_zero_step(hand: RobotModel, solver: str, api: str) -> None:
    configuration = mink.Configuration(hand.model, hand.initial_q())
    np.testing.assert_allclose(solve(configuration, [], solver, api), 0.0, atol=1e-12)


@pytest.mark.parametrize("solver", INSTALLED)
def test_satisfied_tasks_give_zero_step(robot: RobotModel, solver: str, api: str) -> None:
    configuration = mink.Configuration(robot.model, robot.initial_q())
    tasks: list[mink.Task] = []
    for finger in FINGERS:
        for task in (FingertipTask(robot, finger), DipTask(robot, finger, frame="world")):
            task.set_target_from_configuration(configuration)
            tasks.append(task)
    palm = PalmPoseTask(robot)
    palm.set_target_from_configuration(configuration)
    posture = PostureTask(robot.model, cost=1e-3)
    posture.set_target_from_configuration(configuration)
    tasks += [palm, posture, TendonCouplingTask(robot)]
    velocity = solve(configuration, tasks, solver, api)
    np.testing.assert_allclose(velocity * DT, 0.0, atol=1e-9)


@pytest.mark.parametrize("solver", INSTALLED)
def test_fingertip_error_decreases_and_converges(hand: RobotModel, solver: str, api: str) -> None:
    """From the initial pose to FK-made targets: strictly decreasing, below 0.1 mm."""
    for seed, finger in enumerate(FINGERS):
        rng = np.random.default_rng(seed)
        target_q = hand.initial_q()
        joints = hand.finger_qpos[finger]
        target_q[joints] = random_q(hand, rng, margin=0.1)[joints]
        configuration = mink.Configuration(hand.model, target_q)
        # gain 0.5 and LM damping keep the first steps short near the straight-finger
        # singularity, so the error falls at every step instead of overshooting once.
        task = FingertipTask(hand, finger, gain=0.5, lm_damping=1.0)
        task.set_target_from_configuration(configuration)
        configuration.update(hand.initial_q())
        errors = [float(np.linalg.norm(task.compute_error(configuration)))]
        for _ in range(60):
            configuration.integrate_inplace(solve(configuration, [task], solver, api), DT)
            errors.append(float(np.linalg.norm(task.compute_error(configuration))))
            if errors[-1] < 1e-5:
                break
        assert errors[0] > 1e-3, "the target should start away from the tip"
        assert np.all(np.diff(errors) < 0.0), f"{finger}: {errors}"
        assert errors[-1] < 1e-4, f"{finger} stopped {errors[-1] * 1e3:.3f} mm off"


@pytest.mark.parametrize("solver", INSTALLED)
def test_point_task_as_hard_constraint(hand: RobotModel, solver: str, api: str) -> None:
    rng = np.random.default_rng(2)
    q = random_q(hand, rng, 0.2)
    configuration = mink.Configuration(hand.model, q)
    task = FingertipTask(hand, "middle", gain=0.5)
    joints = hand.finger_qpos["middle"]
    q[joints] += rng.normal(scale=0.05, size=len(joints))
    configuration.update(q)
    task.set_target_from_configuration(configuration)  # A reachable target near the start.
    configuration.update(random_q(hand, np.random.default_rng(2), 0.2))
    velocity = solve(configuration, [], solver, api, constraints=[task])
    # mink imposes J dq = -gain e exactly.
    np.testing.assert_allclose(task.compute_jacobian(configuration) @ (velocity * DT),
                               -0.5 * task.compute_error(configuration), atol=1e-8)


# --- tendon coupling ----------------------------------------------------------------

TWO_JOINT_FINGER = """
<mujoco>
  <worldbody>
    <body name="proximal">
      <joint name="J2" range="0 1.57"/>
      <geom type="capsule" size="0.008" fromto="0 0 0 0 0 0.04"/>
      <body name="distal" pos="0 0 0.04">
        <joint name="J1" range="0 1.57"/>
        <geom type="capsule" size="0.008" fromto="0 0 0 0 0 0.03"/>
      </body>
    </body>
  </worldbody>
  {tendon}
</mujoco>
"""
# The distal joint is listed first: J1 is found from the tree, not from the wrap order.
FIXED_TENDON = """<tendon><fixed name="J0"><joint joint="J1" coef="1"/>
  <joint joint="J2" coef="1"/></fixed></tendon>"""


def test_tendon_pairs_put_the_distal_joint_first(robot: RobotModel) -> None:
    pairs = fixed_tendon_pairs(robot.model)
    fingers = {"FF", "MF", "RF", "LF"}
    assert len(pairs) == 4
    for tendon, j1, j2 in pairs:
        assert tendon.endswith("J0") and j1.endswith("J1") and j2.endswith("J2")
        assert j1[:-2] == j2[:-2] == tendon[:-2] and tendon[-4:-2] in fingers
        model = robot.model
        body = int(model.jnt_bodyid[model.joint(j1).id])
        ancestor = int(model.jnt_bodyid[model.joint(j2).id])
        while body not in (ancestor, 0):
            body = int(model.body_parentid[body])
        assert body == ancestor, f"{j1} is not below {j2}"
    task = TendonCouplingTask(robot)
    assert task.pairs == [(j1, j2) for _, j1, j2 in pairs]
    assert task.tendons == [tendon for tendon, _, _ in pairs]


def test_coupling_on_inline_models() -> None:
    model = mujoco.MjModel.from_xml_string(TWO_JOINT_FINGER.format(tendon=FIXED_TENDON))
    assert fixed_tendon_pairs(model) == [("J0", "J1", "J2")]
    bare = mujoco.MjModel.from_xml_string(TWO_JOINT_FINGER.format(tendon=""))
    with pytest.raises(exceptions.NoCoupledJoints, match="pairs="):
        TendonCouplingTask(bare)
    with pytest.raises(exceptions.UnknownJoint, match="J1, J2"):
        TendonCouplingTask(bare, pairs=[("J1", "J3")])
    task = TendonCouplingTask(bare, pairs=[("J1", "J2")], law=LinearCouplingLaw(0.5, 0.1))
    configuration = mink.Configuration(bare, np.array([0.4, 0.9]))  # qpos: J2, J1
    np.testing.assert_allclose(task.compute_error(configuration), [0.9 - (0.5 * 0.4 + 0.1)])
    np.testing.assert_allclose(task.compute_jacobian(configuration), [[-0.5, 1.0]])


def _coupled(robot: RobotModel, task: TendonCouplingTask, q: np.ndarray) -> np.ndarray:
    q = q.copy()
    q[task.j1_qpos] = task.laws[0].value(q[task.j2_qpos])
    return q


@pytest.mark.parametrize("solver", INSTALLED)
@pytest.mark.parametrize("law", [LinearCouplingLaw(), PolynomialCouplingLaw((0.0, 0.5, 0.3))],
                         ids=["linear", "polynomial"])
def test_coupling_as_hard_constraint(hand: RobotModel, solver: str, law, api: str) -> None:
    """Fingertips chase FK targets of a coupled pose; J1 stays on the law throughout."""
    coupling = TendonCouplingTask(hand, law=law)
    rng = np.random.default_rng(5)
    configuration = mink.Configuration(hand.model,
                                       _coupled(hand, coupling, random_q(hand, rng, 0.2)))
    tips = [FingertipTask(hand, finger, gain=0.5, lm_damping=1.0)
            for finger in ("index", "middle", "ring", "little")]
    for task in tips:
        task.set_target_from_configuration(configuration)
    configuration.update(_coupled(hand, coupling, random_q(hand, rng, 0.2)))
    worst = 0.0
    for _ in range(100):
        configuration.integrate_inplace(
            solve(configuration, tips, solver, api, constraints=[coupling]), DT)
        worst = max(worst, float(np.abs(coupling.compute_error(configuration)).max()))
    if isinstance(law, LinearCouplingLaw):
        assert worst < 1e-6  # A linear law is kept exactly at every step.
    # A curved law drifts at second order within a step; gain 1 removes it on the next.
    assert np.abs(coupling.compute_error(configuration)).max() < 1e-6
    assert max(np.linalg.norm(t.compute_error(configuration)) for t in tips) < 1e-4


#: Residual below which the soft coupling's decrease is not asserted, per (API, solver):
#: rounding (1e-12) unless measured otherwise. Our OSQP back-end stops decreasing at
#: 1.1e-8 (measured; warm-started, it keeps part of the previous step in the directions
#: that only the 1e-12 damping prices).
SOFT_COUPLING_FLOOR = {("qpretarget.solve_ik", "osqp"): 2e-8}
#: Library defects by (API, solver); strict, so that a fix is noticed.
SOFT_COUPLING_BUGS = {
    ("qpretarget.solve_ik", "proxqp"): "qpretarget/solvers/proxqp_backend.py warm start "
    "(WARM_START_WITH_PREVIOUS_RESULT): with mink's default damping 1e-12 the warm-started "
    "solutions sit up to 1.6e-2 rad from the exact ones (cold: 1e-9) and the loop stalls "
    "at a residual of 7e-7 to 6e-5 rad (it varies between runs), then grows; without the "
    "warm start it reaches 1.9e-9",
}


@pytest.mark.parametrize("solver", INSTALLED)
def test_coupling_as_soft_task_shrinks_the_residual(hand: RobotModel, solver: str, api: str,
                                                    request: pytest.FixtureRequest) -> None:
    if (api, solver) in SOFT_COUPLING_BUGS:
        request.applymarker(pytest.mark.xfail(reason=SOFT_COUPLING_BUGS[api, solver],
                                              strict=True))
    coupling = TendonCouplingTask(hand, law=PolynomialCouplingLaw((0.05, 0.6, 0.2)),
                                  cost=1.0, gain=0.5)
    q = random_q(hand, np.random.default_rng(9), 0.2)
    configuration = mink.Configuration(hand.model, q)
    residuals = [float(np.linalg.norm(coupling.compute_error(configuration)))]
    for _ in range(30):
        configuration.integrate_inplace(solve(configuration, [coupling], solver, api), DT)
        residuals.append(float(np.linalg.norm(coupling.compute_error(configuration))))
    residuals_array = np.array(residuals)
    assert residuals_array[0] > 0.05
    above_floor = residuals_array[:-1] > SOFT_COUPLING_FLOOR.get((api, solver), 1e-12)
    assert np.all(np.diff(residuals_array)[above_floor] < 0.0), residuals
    # Measured: 9.3e-10 (exact solvers, either API; ProxQP and OSQP through mink), 1.3e-8
    # with our OSQP back-end; from 1.03 rad.
    assert residuals_array[-1] < 1e-6 * residuals_array[0]


@settings(max_examples=50, deadline=None)
@given(coefficients=st.lists(st.floats(-2.0, 2.0), min_size=1, max_size=5),
       q=st.floats(-1.0, 2.0))
def test_polynomial_law_derivative(coefficients: list[float], q: float) -> None:
    law = PolynomialCouplingLaw(tuple(coefficients))
    step = 1e-6
    expected = (law.value(q + step) - law.value(q - step)) / (2 * step)
    assert float(law.derivative(q)) == pytest.approx(float(expected), abs=1e-6)


def test_laws_reject_bad_parameters() -> None:
    with pytest.raises(exceptions.InvalidParameter):
        LinearCouplingLaw(ratio=np.nan)
    with pytest.raises(exceptions.InvalidParameter):
        PolynomialCouplingLaw(())
    robot = load_model("shadow_hand")
    with pytest.raises(exceptions.InvalidParameter, match="one per pair"):
        TendonCouplingTask(robot, law=[LinearCouplingLaw()] * 3)
