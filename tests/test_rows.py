"""How tasks and limits feed the QP (qpretarget.solvers.rows): each route against
mink.solve_ik on the same objects, on models that take the less common branches."""

from __future__ import annotations

import mink
import mujoco
import numpy as np
import pytest
import qpsolvers

from qpretarget.solvers import SolverNames, solve_ik
from qpretarget.solvers.mink_internals import PublicLieOperations
from qpretarget.solvers.rows import (
    BoxBounds,
    FrameRowWriter,
    row_writers,
    split_limits,
)

DT = 0.01
#: The exact solvers to compare with mink.solve_ik, which solves through qpsolvers.
EXACT = [solver for solver in SolverNames(exact=True, installed=True)
         if solver in qpsolvers.available_solvers]
#: Relative bound on |ours - mink| / max|mink| with an exact solver (measured <= 1e-12).
SAME = 1e-9

#: A chain of three hinges, the middle one unlimited, and a free-floating second body: a
#: partial ConfigurationLimit (not every dof limited) and a model with a free joint.
CHAIN = """
<mujoco>
  <compiler angle="radian"/>
  <worldbody>
    <body name="a">
      <joint name="j1" type="hinge" axis="0 0 1" range="-1 1" limited="true"/>
      <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/>
      <body name="b" pos="0.1 0 0">
        <joint name="j2" type="hinge" axis="0 0 1" limited="false"/>
        <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/>
        <body name="c" pos="0.1 0 0">
          <joint name="j3" type="hinge" axis="0 1 0" range="-0.5 0.5" limited="true"/>
          <geom type="capsule" fromto="0 0 0 0.1 0 0" size="0.01"/>
          <site name="tip" pos="0.1 0 0"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""

FLOATING = CHAIN.replace('<body name="a">', '<body name="base"><freejoint/>'
                         '<geom type="box" size="0.02 0.02 0.02"/><body name="a">').replace(
    "</worldbody>", "</body></worldbody>")


def relative(ours: np.ndarray, theirs: np.ndarray) -> float:
    return float(np.abs(ours - theirs).max() / max(np.abs(theirs).max(), 1e-300))


def posture(model: mujoco.MjModel, offset: float) -> tuple[mink.Configuration, list]:
    configuration = mink.Configuration(model)
    task = mink.PostureTask(model, cost=1.0)
    target = configuration.q.copy()
    target[-3:] += offset
    task.set_target(target)
    return configuration, [task]


@pytest.mark.parametrize("sign", [1.0, -1.0])  # the upper bounds bind, or the lower ones
@pytest.mark.parametrize("solver", EXACT)
def test_two_configuration_limits_intersect_as_minks_rows_do(solver: str, sign: float) -> None:
    """The second limit takes the "not first" branch of the full-index box."""
    model = mujoco.MjModel.from_xml_string(CHAIN.replace('limited="false"',
                                                         'range="-2 2" limited="true"'))
    configuration, tasks = posture(model, 3.0 * sign)
    limits = [mink.ConfigurationLimit(model, gain=0.95),
              mink.ConfigurationLimit(model, gain=0.3, min_distance_from_limits=0.2)]
    ours = solve_ik(configuration, tasks, DT, solver, limits=limits)
    theirs = mink.solve_ik(configuration, tasks, DT, solver, limits=limits)
    assert relative(ours, theirs) <= SAME
    # The tighter limit binds every joint: 0.3 (range - 0.2) from q = 0.
    np.testing.assert_allclose(ours * DT, sign * np.array([0.24, 0.54, 0.09]), rtol=1e-6)


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("solver", EXACT)
def test_a_limit_on_some_dofs_only_leaves_the_others_free(solver: str, sign: float) -> None:
    model = mujoco.MjModel.from_xml_string(CHAIN)
    configuration, tasks = posture(model, 3.0 * sign)
    limits = [mink.ConfigurationLimit(model, gain=0.5)]
    assert 0 < limits[0].indices.size < model.nv
    ours = solve_ik(configuration, tasks, DT, solver, limits=limits)
    theirs = mink.solve_ik(configuration, tasks, DT, solver, limits=limits)
    assert relative(ours, theirs) <= SAME
    step = ours * DT
    assert abs(step[1]) == pytest.approx(3.0, rel=1e-6)  # the unlimited joint goes all the way
    assert abs(step[0]) <= 0.5 + 1e-9 and abs(step[2]) <= 0.25 + 1e-9
    # Two such limits: the second one intersects on its dofs only.
    limits.append(mink.ConfigurationLimit(model, gain=0.2))
    ours = solve_ik(configuration, tasks, DT, solver, limits=limits)
    theirs = mink.solve_ik(configuration, tasks, DT, solver, limits=limits)
    assert relative(ours, theirs) <= SAME
    assert abs(ours[0] * DT) <= 0.2 + 1e-9


def test_a_model_with_a_free_joint_takes_minks_rows() -> None:
    """A ConfigurationLimit on a model whose qpos and dofs differ is not a box here."""
    model = mujoco.MjModel.from_xml_string(FLOATING)
    assert model.nq != model.nv
    limit = mink.ConfigurationLimit(model)
    assert not BoxBounds.takes(limit, model)
    configuration, tasks = posture(model, 3.0)
    box, others = split_limits([limit], configuration)
    assert box.limits == [] and others.limits == [limit]
    ours = solve_ik(configuration, tasks, DT, "quadprog", limits=[limit])
    theirs = mink.solve_ik(configuration, tasks, DT, "quadprog", limits=[limit])
    assert relative(ours, theirs) <= SAME


def test_a_posture_without_a_target_raises_minks_error() -> None:
    model = mujoco.MjModel.from_xml_string(CHAIN)
    configuration = mink.Configuration(model)
    with pytest.raises(mink.TargetNotSet):
        solve_ik(configuration, [mink.PostureTask(model, cost=1.0)], DT, "daqp")


class TipPosition(mink.Task):
    """A mink task with no ``k`` attribute: the residual-less route (its objective)."""

    def __init__(self, model: mujoco.MjModel, target: np.ndarray):
        super().__init__(cost=np.ones(3), gain=1.0)
        self.model, self.target = model, target
        self.site = model.site("tip").id

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return configuration.data.site_xpos[self.site] - self.target

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        jacobian = np.zeros((3, self.model.nv))
        mujoco.mj_jacSite(self.model, configuration.data, jacobian, None, self.site)
        return jacobian


def test_a_mink_task_without_k_is_solved_through_its_objective() -> None:
    model = mujoco.MjModel.from_xml_string(CHAIN)
    configuration = mink.Configuration(model, np.array([0.2, -0.3, 0.1]))
    task = TipPosition(model, np.array([0.2, 0.1, 0.02]))
    assert not hasattr(task, "k")
    ours = solve_ik(configuration, [task], DT, "quadprog", damping=1e-3)
    theirs = mink.solve_ik(configuration, [task], DT, "quadprog", damping=1e-3)
    assert relative(ours, theirs) <= SAME and np.abs(ours).max() > 0


def test_an_inactive_collision_limit_adds_no_rows(load_robot) -> None:
    """Geoms far apart: the limit gives no active row, and the solve is the box's alone."""
    robot = load_robot("shadow_hand")
    configuration = mink.Configuration(robot.model, robot.initial_q())
    thumb = [g for g in range(robot.model.ngeom)
             if "th" in (robot.model.geom(g).name or "")][:1]
    little = [g for g in range(robot.model.ngeom)
              if "lf" in (robot.model.geom(g).name or "")][:1]
    if not thumb or not little:
        pytest.skip("the built-in hand names no thumb and little-finger geoms")
    far = mink.CollisionAvoidanceLimit(robot.model, [(thumb, little)],
                                       collision_detection_distance=1e-4)
    posture_task = mink.PostureTask(robot.model, cost=1.0)
    posture_task.set_target(robot.initial_q() + 0.01)
    limits = [mink.ConfigurationLimit(robot.model), far]
    box_only = [mink.ConfigurationLimit(robot.model)]
    ours = solve_ik(configuration, [posture_task], DT, "daqp", limits=limits)
    np.testing.assert_allclose(ours, solve_ik(configuration, [posture_task], DT, "daqp",
                                              limits=box_only), rtol=1e-12, atol=1e-14)


def test_a_limit_on_one_dof_bounds_that_dof() -> None:
    model = mujoco.MjModel.from_xml_string(CHAIN.replace(
        'range="-1 1" limited="true"', 'limited="false"'))
    limit = mink.ConfigurationLimit(model, gain=0.5)
    assert limit.indices.tolist() == [2]
    configuration, tasks = posture(model, 3.0)
    ours = solve_ik(configuration, tasks, DT, "quadprog", limits=[limit])
    assert relative(ours, mink.solve_ik(configuration, tasks, DT, "quadprog",
                                        limits=[limit])) <= SAME
    np.testing.assert_allclose(ours * DT, [3.0, 3.0, 0.25], rtol=1e-6)


class NeverActive(mink.Limit):
    """A limit that gives no row (mink's inactive Constraint)."""

    def compute_qp_inequalities(self, configuration, dt):
        return mink.Constraint()


def test_a_limit_without_rows_leaves_the_problem_as_it_is() -> None:
    model = mujoco.MjModel.from_xml_string(CHAIN)
    configuration, tasks = posture(model, 0.5)
    limits = [mink.ConfigurationLimit(model), NeverActive()]
    ours = solve_ik(configuration, tasks, DT, "daqp", limits=limits)
    assert relative(ours, mink.solve_ik(configuration, tasks, DT, "daqp",
                                        limits=limits)) <= SAME


@pytest.mark.parametrize("frame_type", ["body", "site", "geom"])
def test_a_frame_task_writes_minks_own_residual(frame_type: str, load_robot) -> None:
    """FrameRowWriter gives FrameTask.compute_qp_residual's rows, error and LM term (to
    rounding) for every frame type, by name or id, also in a copy."""
    import pickle

    robot = load_robot("shadow_ur10")
    model, rng = robot.model, np.random.default_rng(4)
    worst = 0.0
    for case in range(6):
        q = np.clip(robot.initial_q() + rng.normal(0.0, 0.3, robot.nq), robot.lower,
                    robot.upper)
        configuration = mink.Configuration(model, q)
        goal = mink.Configuration(model, np.clip(q + rng.normal(0.0, 0.5, robot.nq),
                                                 robot.lower, robot.upper))
        count = {"body": model.nbody, "site": model.nsite, "geom": model.ngeom}[frame_type]
        frame = int(rng.integers(1, count))
        if case % 2:
            frame = mujoco.mj_id2name(model, mink.constants.FRAME_TO_ENUM[frame_type], frame)
        task = mink.FrameTask(frame, frame_type, position_cost=rng.uniform(0.1, 2.0, 3),
                              orientation_cost=rng.uniform(0.1, 2.0), gain=rng.uniform(0.1, 1),
                              lm_damping=rng.uniform(0.0, 1.0))
        task.set_target_from_configuration(goal)
        (writer,) = row_writers([task], configuration)
        assert isinstance(writer, FrameRowWriter)
        if case == 5:
            writer = pickle.loads(pickle.dumps(writer))
            configuration, task = writer.configuration, writer.task
        rows, errors = np.zeros((6, model.nv)), np.zeros(6)
        lm_term = writer.write(rows, errors)
        theirs = task.compute_qp_residual(configuration)
        worst = max(worst, relative(rows, theirs[0]), relative(errors, theirs[1]),
                    abs(lm_term - theirs[2]) / max(theirs[2], 1e-300))
    assert worst <= 1e-12


def test_a_frame_task_without_minks_compiled_operations_takes_minks_public_se3(
        monkeypatch) -> None:
    """With MINK_DISABLE_NATIVE (mink's own switch to its Python SE3), the frame rows are
    formed with mink.SE3 too, and still give the task's own residual."""
    model = mujoco.MjModel.from_xml_string(CHAIN)
    configuration = mink.Configuration(model, np.array([0.3, -0.4, 0.2]))
    task = mink.FrameTask("tip", "site", position_cost=1.0, orientation_cost=1.0)
    task.set_target(mink.SE3.from_translation(np.array([0.2, 0.1, 0.05])))
    monkeypatch.setenv("MINK_DISABLE_NATIVE", "1")
    (writer,) = row_writers([task], configuration)
    assert isinstance(writer, FrameRowWriter)
    assert writer._operations is PublicLieOperations
    rows, errors = np.zeros((6, model.nv)), np.zeros(6)
    writer.write(rows, errors)
    theirs = task.compute_qp_residual(configuration)
    assert relative(rows, theirs[0]) <= 1e-12 and relative(errors, theirs[1]) <= 1e-12
    monkeypatch.delenv("MINK_DISABLE_NATIVE")
    assert row_writers([task], configuration)[0]._operations is not PublicLieOperations
