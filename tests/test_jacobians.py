"""Finite-difference checks of every Jacobian: one harness, every task class, every model.

:func:`fd_jacobian` is the one finite-difference harness of the suite: central differences
with a step of ``FD_STEP`` = 1e-6 along each tangent direction, the configuration moved by
``mujoco.mj_integratePos``. Its truncation error is O(h^2) ~ 1e-12 and its rounding error
~ 1e-16 |f| / h ~ 1e-10 for values within 1 m, so analytic Jacobians must match it to
``FD_ATOL`` + ``FD_RTOL`` of their largest entry (bounds and measured errors below).

It runs over every task class (keypoint points in the hand and world frames, fingertips,
DIPs, the palm pose, the tendon coupling with linear, polynomial and per-pair laws, mink's
PostureTask) on ``shadow_hand``, ``shadow_ur10`` and, when ``../shared`` is there, the
Menagerie hand, at random in-range configurations; also over the robot's keypoint
Jacobian and the CLIK joint-limit gradient. The rows the solvers write for a run of
keypoint tasks (``KeypointRowWriter``) are checked against the tasks' own error and
Jacobian weighted as mink weighs them.
"""

from __future__ import annotations

from collections.abc import Callable

import mink
import mujoco
import numpy as np
import pytest
from conftest import random_q
from scipy.spatial.transform import Rotation

from qpretarget.control.pseudo_inverse import joint_limit_criterion, joint_limit_gradient
from qpretarget.keypoints import FINGER_CHAINS, FINGERS, KEYPOINT_NAMES, NUM_KEYPOINTS
from qpretarget.models import RobotModel
from qpretarget.tasks import (
    DipTask,
    FingertipTask,
    KeypointPositionTask,
    LinearCouplingLaw,
    PalmPoseTask,
    PolynomialCouplingLaw,
    TendonCouplingTask,
)
from qpretarget.tasks.keypoint_position_task import (
    KeypointRowWriter,
    PointJacobians,
    dofs_below,
)

FD_STEP = 1e-6
#: The analytic Jacobian J must satisfy |J - J_fd| <= FD_ATOL + FD_RTOL max|J_fd| entry by
#: entry. Measured over every spec and model below: at most 7.5e-10 absolute (mink's
#: PostureTask on shadow_ur10, |J| = 1: the rounding of q ~ 3 rad over h) and 3.8e-9 of the
#: largest entry (hand-frame points, |J| ~ 0.05 m/rad): within the bound by 8x or more.
#: The former bounds (1e-6 of max(1, max|J|)) were about 100 times wider.
FD_RTOL = 1e-8
FD_ATOL = 1e-9
SEEDS = 3


def fd_jacobian(model: mujoco.MjModel, q: np.ndarray,
                function: Callable[[np.ndarray], np.ndarray],
                dofs: range | np.ndarray | None = None, step: float = FD_STEP) -> np.ndarray:
    """Central-difference Jacobian (m, len(dofs)) of ``function(qpos)`` at ``q``.

    Each column i is (f(q (+) h e_i) - f(q (+) -h e_i)) / 2h, where (+) is
    ``mujoco.mj_integratePos`` (so ball and free joints would be moved on their manifold).
    """
    columns = []
    for dof in range(model.nv) if dofs is None else dofs:
        direction = np.zeros(model.nv)
        direction[dof] = 1.0
        values = []
        for sign in (1.0, -1.0):
            moved = np.array(q, dtype=float)
            mujoco.mj_integratePos(model, moved, direction, sign * step)
            values.append(np.asarray(function(moved), dtype=float).reshape(-1))
        columns.append((values[0] - values[1]) / (2.0 * step))
    return np.column_stack(columns)


def task_function(task: mink.Task, model: mujoco.MjModel) -> Callable[[np.ndarray],
                                                                     np.ndarray]:
    """q -> the task's error, on a configuration of its own."""
    configuration = mink.Configuration(model)

    def error(q: np.ndarray) -> np.ndarray:
        configuration.update(q)
        return task.compute_error(configuration)

    return error


def assert_matches(analytic: np.ndarray, numeric: np.ndarray, note: str = "") -> float:
    """The harness's tolerance; returns the largest absolute difference."""
    np.testing.assert_allclose(analytic, numeric, rtol=0.0,
                               atol=FD_ATOL + FD_RTOL * float(np.abs(numeric).max()),
                               err_msg=note)
    return float(np.abs(analytic - numeric).max())


# --- every task class ---------------------------------------------------------------------
TASK_SPECS = (
    [f"tip-{finger}-{frame}" for finger in FINGERS for frame in ("hand", "world")]
    + [f"dip-{finger}-{frame}" for finger in FINGERS for frame in ("hand", "world")]
    + ["keypoint-index_pip-hand", "keypoint-thumb_mcp-world", "keypoint-wrist-world",
       "palm", "coupling-linear", "coupling-polynomial", "coupling-per-pair", "posture"]
)


def make_task(robot: RobotModel, spec: str, rng: np.random.Generator) -> mink.Task:
    """The task named by ``spec``, with a random target."""
    kind, *rest = spec.split("-")
    if kind in ("tip", "dip", "keypoint"):
        name, frame = rest
        cls = {"tip": FingertipTask, "dip": DipTask, "keypoint": KeypointPositionTask}[kind]
        task: mink.Task = cls(robot, name, frame=frame)
        task.set_target(rng.normal(scale=0.05, size=3))
        return task
    if kind == "palm":
        task = PalmPoseTask(robot, position_cost=1.0, orientation_cost=0.5)
        # Keep the rotation error away from pi, where log is not differentiable.
        task.set_target(rng.normal(scale=0.2, size=3),
                        Rotation.from_rotvec(rng.normal(scale=0.5, size=3)).as_matrix())
        return task
    if kind == "posture":
        task = mink.PostureTask(robot.model, cost=1.0)
        task.set_target(random_q(robot, rng))
        return task
    law = rest[0]
    if law == "linear":
        return TendonCouplingTask(robot, law=LinearCouplingLaw(0.7, 0.05))
    if law == "polynomial":
        return TendonCouplingTask(robot, law=PolynomialCouplingLaw((0.1, 0.4, -0.3, 0.2)))
    laws = [LinearCouplingLaw(0.7, 0.05), PolynomialCouplingLaw((0.0, 0.2, 0.6)),
            LinearCouplingLaw(), PolynomialCouplingLaw((0.0, 0.0, 0.0, 0.4))]
    return TendonCouplingTask(robot, law=laws)


def test_every_task_class_is_covered() -> None:
    kinds = {spec.split("-")[0] for spec in TASK_SPECS}
    assert kinds == {"tip", "dip", "keypoint", "palm", "coupling", "posture"}


@pytest.mark.parametrize("spec", TASK_SPECS)
def test_task_jacobian_matches_finite_differences(robot: RobotModel, spec: str) -> None:
    rng = np.random.default_rng(TASK_SPECS.index(spec))
    task = make_task(robot, spec, rng)
    error = task_function(task, robot.model)
    for _ in range(SEEDS):
        q = random_q(robot, rng)
        jacobian = task.compute_jacobian(mink.Configuration(robot.model, q))
        assert jacobian.shape == (task.k, robot.model.nv)
        assert_matches(jacobian, fd_jacobian(robot.model, q, error), f"{robot.name} {spec}")


# --- the robot's keypoints and the hand frame ------------------------------------------------
def test_keypoint_jacobians_match_finite_differences(robot: RobotModel) -> None:
    scratch = mujoco.MjData(robot.model)

    def positions(qpos: np.ndarray) -> np.ndarray:
        robot.forward(scratch, qpos)
        return robot.keypoint_positions(scratch)

    data = mujoco.MjData(robot.model)
    rng = np.random.default_rng(0)
    for _ in range(SEEDS):
        q = random_q(robot, rng)
        numeric = fd_jacobian(robot.model, q, positions)
        robot.forward(data, q)
        for index in range(NUM_KEYPOINTS):
            assert_matches(robot.keypoint_jacobian(data, index),
                           numeric[3 * index:3 * index + 3], KEYPOINT_NAMES[index])


def test_only_a_fingers_own_joints_move_its_points_in_the_hand_frame(robot: RobotModel) -> None:
    """The decoupling the CLIK baseline relies on: in the hand frame, no joint outside a
    finger's chain (arm, wrist, other fingers) moves that finger's points; the tasks'
    Jacobians have exactly zero columns there (``dofs_below`` masks the wrist and arm)."""
    rng = np.random.default_rng(1)
    q = random_q(robot, rng)
    configuration = mink.Configuration(robot.model, q)
    mask = dofs_below(robot.model, robot.hand_body_id)
    np.testing.assert_array_equal(mask[robot.arm_dofs], 0.0)
    assert mask.sum() == sum(len(dofs) for dofs in robot.finger_dofs.values())
    for finger in FINGERS:
        others = np.setdiff1d(np.arange(robot.model.nv), robot.finger_dofs[finger])
        for index in FINGER_CHAINS[finger][1:]:
            task = KeypointPositionTask(robot, index)
            task.set_target(np.zeros(3))
            jacobian = task.compute_jacobian(configuration)
            np.testing.assert_array_equal(jacobian[:, others], 0.0)
            numeric = fd_jacobian(robot.model, q, task_function(task, robot.model), others)
            np.testing.assert_allclose(numeric, 0.0, atol=FD_ATOL)


def test_only_the_arm_and_wrist_move_the_palm(robot: RobotModel) -> None:
    rng = np.random.default_rng(2)
    q = random_q(robot, rng)
    task = make_task(robot, "palm", rng)
    others = np.setdiff1d(np.arange(robot.model.nv), robot.arm_dofs)
    jacobian = task.compute_jacobian(mink.Configuration(robot.model, q))
    np.testing.assert_array_equal(jacobian[:, others], 0.0)
    numeric = fd_jacobian(robot.model, q, task_function(task, robot.model), others)
    np.testing.assert_allclose(numeric, 0.0, atol=FD_ATOL)


# --- the solvers' batched rows ----------------------------------------------------------------
@pytest.mark.parametrize("costs", ["isotropic", "per axis"])
@pytest.mark.parametrize("frame", ["hand", "world"])
def test_keypoint_row_writer_is_the_tasks_weighted_as_mink_does(robot: RobotModel, frame: str,
                                                               costs: str) -> None:
    """The rows a solver gets for a run of tasks with their own costs, gains and dampings
    are each task's mink residual (W J, -alpha W e, mu |alpha W e|^2, from its own
    compute_jacobian / compute_error): per task, the same contributions to H = R^T R and
    c = -R^T r and the same error norm (the writer may express a hand-frame task's rows in
    world axes, which changes none of these), and the same LM term. Measured: 1e-17."""
    rng = np.random.default_rng(3)
    tasks = [KeypointPositionTask(robot, index, frame=frame,
                                  cost=(rng.uniform(0.1, 2.0, 3) if costs == "per axis"
                                        else rng.uniform(0.1, 2.0)),
                                  gain=rng.uniform(0.1, 1.0), lm_damping=rng.uniform(0, 1))
             for index in rng.permutation(NUM_KEYPOINTS)[:8]]
    for task in tasks:
        task.set_target(rng.normal(scale=0.05, size=3))
    configuration = mink.Configuration(robot.model, random_q(robot, rng))
    writer = KeypointRowWriter(tasks, configuration)
    nv = robot.model.nv
    rows, errors = np.full((writer.rows, nv), np.nan), np.full(writer.rows, np.nan)
    lm_term = writer.write(rows, errors)
    expected_lm = 0.0
    for i, task in enumerate(tasks):
        block = slice(3 * i, 3 * i + 3)
        J = task.compute_jacobian(configuration)
        e = task.compute_error(configuration)
        mink_rows, mink_errors, mink_lm = mink.Task.compute_qp_residual(task, configuration)
        np.testing.assert_allclose(mink_rows, task.cost[:, None] * J, rtol=0, atol=1e-15)
        np.testing.assert_allclose(mink_errors, -task.gain * task.cost * e, rtol=0,
                                   atol=1e-15)
        ours_rows, ours_errors = rows[block], errors[block]
        np.testing.assert_allclose(ours_rows.T @ ours_rows, mink_rows.T @ mink_rows,
                                   rtol=0, atol=1e-15, err_msg=task.keypoint_name)
        np.testing.assert_allclose(ours_rows.T @ ours_errors, mink_rows.T @ mink_errors,
                                   rtol=0, atol=1e-15, err_msg=task.keypoint_name)
        assert np.linalg.norm(ours_errors) == pytest.approx(np.linalg.norm(mink_errors),
                                                            rel=1e-12, abs=1e-16)
        expected_lm += mink_lm
    assert lm_term == pytest.approx(expected_lm, rel=1e-12)
    # The unweighted pieces, for the CLIK baseline, are the tasks' own.
    point_errors, jacobians, point_costs = writer.errors_and_jacobians()
    for i, task in enumerate(tasks):
        np.testing.assert_allclose(point_errors[i], task.compute_error(configuration),
                                   atol=1e-15)
        np.testing.assert_allclose(jacobians[i], task.compute_jacobian(configuration),
                                   atol=1e-15)
        np.testing.assert_array_equal(point_costs[i], task.cost)


def test_keypoint_row_writer_refuses_mixed_runs(shadow_hand: RobotModel,
                                                shadow_ur10: RobotModel) -> None:
    from qpretarget.exceptions import InvalidParameter

    configuration = mink.Configuration(shadow_hand.model)
    with pytest.raises(InvalidParameter, match="one robot and frame"):
        KeypointRowWriter([FingertipTask(shadow_hand, "index"),
                           FingertipTask(shadow_hand, "thumb", frame="world")], configuration)
    with pytest.raises(InvalidParameter, match="dofs"):
        KeypointRowWriter([FingertipTask(shadow_ur10, "index")], configuration)


#: Two trees (so two roots), with a free joint, a ball joint, a slide, hinges, a body
#: without joints between moving ones, and a body welded to the world.
TWO_TREES = """
<mujoco><worldbody>
  <body name="base" pos="0.1 0.2 0.3">
    <freejoint/><geom type="sphere" size="0.02"/>
    <body name="upper" pos="0 0 0.1"><joint type="ball"/><geom type="sphere" size="0.01"/>
      <body name="welded" pos="0.05 0 0"><geom type="sphere" size="0.01"/>
        <body name="lower" pos="0 0.1 0"><joint axis="1 0 0"/><joint type="slide"/>
          <geom type="sphere" size="0.01"/></body></body></body></body>
  <body name="arm" pos="-0.3 0 0"><joint axis="0 0 1"/><geom type="sphere" size="0.01"/>
    <body name="hand" pos="0 0.2 0"><joint axis="0 1 0"/><geom type="sphere" size="0.01"/>
    </body></body>
  <body name="fixed" pos="0 0 -0.2"><geom type="sphere" size="0.01"/></body>
</worldbody></mujoco>"""


@pytest.mark.parametrize("seed", range(3))
def test_point_jacobians_are_mujocos_for_every_body(seed: int) -> None:
    """PointJacobians (one product for all points) against ``mj_jac`` point by point, on
    two trees with free, ball, slide and hinge joints; with one root and with several."""
    model = mujoco.MjModel.from_xml_string(TWO_TREES)
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    mujoco.mj_integratePos(model, data.qpos, rng.normal(size=model.nv), 1.0)
    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    every_body = list(range(model.nbody))
    one_tree = [model.body(name).id for name in ("base", "upper", "welded", "lower")]
    for bodies in (every_body, one_tree, one_tree[-1:]):
        points = data.xpos[bodies] + rng.normal(scale=0.05, size=(len(bodies), 3))
        batch = PointJacobians(model, data, bodies)
        ours = batch.compute(points) * batch.chains
        for i, body in enumerate(bodies):
            theirs = np.zeros((3, model.nv))
            mujoco.mj_jac(model, data, theirs, None, points[i], body)
            np.testing.assert_allclose(ours[i], theirs, rtol=0, atol=1e-14)
    chains = PointJacobians(model, data, every_body).chains[:, 0]
    # The world and the welded-to-the-world body move with no dof; "welded" with its
    # ancestors' nine (six of the free joint, three of the ball).
    assert not chains[0].any() and not chains[model.body("fixed").id].any()
    assert chains[model.body("welded").id].sum() == 9


# --- the CLIK joint-limit gradient ---------------------------------------------------------------
def chain_model(lower: np.ndarray, upper: np.ndarray) -> mujoco.MjModel:
    """A chain of hinges with the given ranges (infinite: unlimited)."""
    bodies, closing = "", ""
    for i, (low, high) in enumerate(zip(lower, upper, strict=True)):
        limited = np.isfinite(low) and np.isfinite(high)
        joint_range = (f'limited="true" range="{low:.17g} {high:.17g}"' if limited
                       else 'limited="false"')
        bodies += (f'<body name="b{i}" pos="0 0 0.1"><joint name="j{i}" axis="0 1 0" '
                   f'{joint_range}/><geom type="sphere" size="0.01"/>')
        closing += "</body>"
    return mujoco.MjModel.from_xml_string(
        f"<mujoco><compiler angle='radian'/><worldbody>{bodies}{closing}</worldbody>"
        "</mujoco>")


@pytest.mark.parametrize("seed", range(5))
def test_joint_limit_gradient_matches_finite_differences_of_the_criterion(seed: int) -> None:
    """Measured: at most 5.8e-9 relative, entry by entry (the former bound: 1e-5 relative
    plus 1e-6 absolute); bound 1e-7 relative."""
    rng = np.random.default_rng(seed)
    lower = rng.uniform(-2.0, 0.0, 8)
    upper = lower + rng.uniform(0.1, 3.0, 8)
    q = lower + rng.uniform(0.02, 0.98, 8) * (upper - lower)
    lower[0], upper[0], q[0] = -np.inf, np.inf, 0.3  # an unlimited joint contributes nothing
    model = chain_model(lower, upper)
    analytic = joint_limit_gradient(q, lower, upper)
    numeric = fd_jacobian(model, q, lambda x: [joint_limit_criterion(x, lower, upper)])[0]
    np.testing.assert_allclose(analytic, numeric, rtol=1e-7, atol=1e-12)
    assert analytic[0] == 0.0


@pytest.mark.parametrize("way", ["deepcopy", "pickle"])
def test_a_copy_of_point_jacobians_computes_on_its_own_data(way: str) -> None:
    """Copied with its data, a PointJacobians views the copy's data, not the original's."""
    import copy
    import pickle

    model = mujoco.MjModel.from_xml_string(TWO_TREES)
    data = mujoco.MjData(model)
    bodies = list(range(1, model.nbody))
    batch = PointJacobians(model, data, bodies)
    twin_data, twin = (copy.deepcopy((data, batch)) if way == "deepcopy"
                       else pickle.loads(pickle.dumps((data, batch))))
    mujoco.mj_integratePos(model, twin_data.qpos, np.linspace(0.1, 1.0, model.nv), 1.0)
    mujoco.mj_kinematics(model, twin_data)
    mujoco.mj_comPos(model, twin_data)
    points = twin_data.xpos[bodies] + 0.01
    ours = twin.compute(points) * twin.chains
    for i, body in enumerate(bodies):
        theirs = np.zeros((3, model.nv))
        mujoco.mj_jac(model, twin_data, theirs, None, points[i], body)
        np.testing.assert_allclose(ours[i], theirs, rtol=0, atol=1e-14)
