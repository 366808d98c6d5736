"""mink's private names in one place (``qpretarget.solvers.mink_internals``): with every
private name taken away, the public fallbacks give the same steps, to 1e-12 relative."""

from __future__ import annotations

import dataclasses
import sys

import mink
import mujoco
import numpy as np
import pytest

from qpretarget.control import make_controller
from qpretarget.solvers import IKSolver, mink_internals
from qpretarget.solvers.mink_internals import (
    FrameIds,
    PrivateNames,
    PublicLieOperations,
    frame_id_lookup,
    lie_operations,
    limits_ball_joints,
    posture_leaves_dofs_out,
)
from qpretarget.solvers.rows import FrameRowWriter, row_writers
from qpretarget.targets import Targets
from qpretarget.tasks import DipTask, FingertipTask

#: Relative bound on |fallback - private| / max|private| (issue 21).
SAME = 1e-12

#: A free-floating base, a limited ball joint and a hinge: the cases the private names
#: answer on the Shadow Hand's hinges only in one way.
FLOATING_BALL = """
<mujoco>
  <worldbody>
    <body name="base">
      <freejoint/>
      <geom type="box" size="0.02 0.02 0.02"/>
      <body name="arm" pos="0.05 0 0">
        <joint name="ball" type="ball" range="0 1.2" limited="true"/>
        <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/>
        <body name="finger" pos="0.1 0 0">
          <joint name="hinge" type="hinge" axis="0 0 1" range="-1 1" limited="true"/>
          <geom type="capsule" fromto="0 0 0 0.05 0 0" size="0.01"/>
          <site name="tip" pos="0.05 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def relative(ours: np.ndarray, theirs: np.ndarray) -> float:
    return float(np.abs(ours - theirs).max() / max(np.abs(theirs).max(), 1e-300))


@pytest.fixture
def without_private_names(monkeypatch):
    """Every private name of mink read as missing: the names point at nothing in mink,
    and mink's compiled module cannot be imported."""
    missing = PrivateNames(**{field.name: f"{getattr(PrivateNames(), field.name)}_gone"
                              for field in dataclasses.fields(PrivateNames)})
    monkeypatch.setattr(mink_internals, "PRIVATE_NAMES", missing)
    monkeypatch.setitem(sys.modules, PrivateNames().lie_operations, None)
    return monkeypatch


def test_without_private_names_every_fallback_is_taken(without_private_names) -> None:
    model = mujoco.MjModel.from_xml_string(FLOATING_BALL)
    configuration = mink.Configuration(model)
    assert lie_operations() is PublicLieOperations
    assert isinstance(frame_id_lookup(configuration), FrameIds)
    task = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0)
    (writer,) = row_writers([task], configuration)
    assert isinstance(writer, FrameRowWriter)
    assert writer._operations is PublicLieOperations
    assert isinstance(writer._frame_id, FrameIds)


def test_the_private_names_are_mink_1_3s() -> None:
    """The fast path reads mink's own names (if this fails, mink renamed one: the
    fallbacks still work, but update PrivateNames)."""
    model = mujoco.MjModel.from_xml_string(FLOATING_BALL)
    configuration = mink.Configuration(model)
    assert lie_operations() is not PublicLieOperations
    assert not isinstance(frame_id_lookup(configuration), FrameIds)
    names = PrivateNames()
    assert hasattr(mink.PostureTask(model, cost=1.0), names.posture_excluded_dofs)
    assert hasattr(mink.ConfigurationLimit(model), names.limited_ball_joints)


@pytest.mark.parametrize("xml", ["shadow_hand", FLOATING_BALL])
def test_each_fallback_answers_as_its_private_name(xml: str, load_robot,
                                                   monkeypatch) -> None:
    model = load_robot(xml).model if xml == "shadow_hand" else mujoco.MjModel.from_xml_string(
        xml)
    configuration = mink.Configuration(model)
    posture, limit = mink.PostureTask(model, cost=1.0), mink.ConfigurationLimit(model)
    private = (posture_leaves_dofs_out(posture, model), limits_ball_joints(limit))
    lookup = frame_id_lookup(configuration)
    frames = {kind: [(name, kind) for index in range(count)
                     for name in (index, mujoco.mj_id2name(model, mink.constants.FRAME_TO_ENUM[
                         kind], index)) if name is not None]
              for kind, count in (("body", model.nbody), ("site", model.nsite),
                                  ("geom", model.ngeom))}
    ids = {frame: lookup(*frame) for kind in frames for frame in frames[kind]}
    missing = PrivateNames(posture_excluded_dofs="_gone", limited_ball_joints="_gone")
    monkeypatch.setattr(mink_internals, "PRIVATE_NAMES", missing)
    assert (posture_leaves_dofs_out(posture, model), limits_ball_joints(limit)) == private
    assert private == ((True, True) if xml != "shadow_hand" else (False, False))
    public = FrameIds(model)
    assert {frame: public(*frame) for frame in ids} == ids
    for wrong in (("no-such-frame", "body"), (10_000, "site"), (0, "camera")):
        with pytest.raises(mink.exceptions.MinkError) as theirs:
            lookup(*wrong)
        with pytest.raises(type(theirs.value)) as ours:
            public(*wrong)
        assert str(ours.value) == str(theirs.value)


def test_public_lie_operations_match_minks_compiled_ones() -> None:
    native = lie_operations()
    if native is PublicLieOperations:
        pytest.skip("mink's compiled SE(3) operations are not available here")
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, b = (mink.SE3.sample_uniform().wxyz_xyz for _ in range(2))
        xmat, xpos = mink.SO3.sample_uniform().as_matrix().reshape(-1), rng.normal(size=3)
        for function, arguments in (("xmat_xpos_to_wxyz_xyz", (xmat, xpos)),
                                    ("se3_rminus", (a, b)),
                                    ("se3_inverse_multiply", (a, b)),
                                    ("se3_jlog", (a,))):
            theirs = getattr(native, function)(*arguments)
            ours = getattr(PublicLieOperations, function)(*arguments)
            assert relative(ours, theirs) <= SAME, function


def _ik_steps(robot, seed: int = 5) -> np.ndarray:
    """IKSolver steps on the Shadow Hand with every route the private names serve: a
    mink.FrameTask (SE(3) operations, frame lookup), mink.PostureTask (its excluded dofs)
    and mink.ConfigurationLimit (its ball joints), with our point tasks beside them."""
    rng = np.random.default_rng(seed)
    model = robot.model
    steps = []
    for _ in range(6):
        q = np.clip(robot.initial_q() + rng.normal(0.0, 0.3, robot.nq), robot.lower,
                    robot.upper)
        goal = mink.Configuration(model, np.clip(q + rng.normal(0.0, 0.4, robot.nq),
                                                 robot.lower, robot.upper))
        configuration = mink.Configuration(model, q)
        body = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(rng.integers(1,
                                                                                  model.nbody)))
        frame = mink.FrameTask(body, "body", position_cost=1.0, orientation_cost=0.1,
                               lm_damping=0.1)
        frame.set_target_from_configuration(goal)
        posture = mink.PostureTask(model, cost=1e-3)
        posture.set_target_from_configuration(goal)
        tip, dip = FingertipTask(robot, "index"), DipTask(robot, "ring")
        tip.set_target_from_configuration(goal)
        dip.set_target_from_configuration(goal)
        limits = [mink.ConfigurationLimit(model), mink.VelocityLimit(model, {
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j): 2.0
            for j in range(model.njnt)})]
        solver = IKSolver(configuration, [frame, posture, tip, dip], limits=limits,
                          solver="daqp")
        steps.append(solver.solve(0.01))
    return np.array(steps)


def test_ik_steps_are_the_same_without_private_names(load_robot, monkeypatch) -> None:
    robot = load_robot("shadow_hand")
    private = _ik_steps(robot)
    missing = PrivateNames(**{field.name: f"{getattr(PrivateNames(), field.name)}_gone"
                              for field in dataclasses.fields(PrivateNames)})
    monkeypatch.setattr(mink_internals, "PRIVATE_NAMES", missing)
    public = _ik_steps(robot)
    assert np.abs(private).max() > 1e-2  # real steps [rad/s]
    # Measured 4.0e-14: mink.SE3 in Python against mink's compiled operations.
    assert relative(public, private) <= SAME


def test_a_qp_weighted_step_is_the_same_without_private_names(load_robot,
                                                              without_private_names) -> None:
    robot = load_robot("shadow_hand")
    rng = np.random.default_rng(2)
    goal = np.clip(robot.initial_q() + rng.normal(0.0, 0.4, robot.nq), robot.lower,
                   robot.upper)
    targets = Targets(robot.hand_frame_keypoints(goal))
    public = make_controller("qp-weighted", robot, solver="daqp")
    q_public = public.step(robot.initial_q(), targets, 0.01)
    without_private_names.undo()
    private = make_controller("qp-weighted", robot, solver="daqp")
    q_private = private.step(robot.initial_q(), targets, 0.01)
    step = q_private - robot.initial_q()
    assert np.abs(step).max() > 1e-3
    assert relative(q_public - robot.initial_q(), step) <= SAME
