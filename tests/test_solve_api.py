"""The solve API in mink's vocabulary: ``solve_ik`` / ``IKSolver`` against ``mink.solve_ik``,
and the strict hierarchy of ``solve_hierarchy`` / ``HierarchicalIKSolver``.

``solve_ik`` is a drop-in for ``mink.solve_ik``: for the same tasks, limits and constraints
it returns the same velocity to 1e-9 relative with an exact solver (DAQP, quadprog; both
called by mink through qpsolvers). Every route of :mod:`qpretarget.solvers.rows` is
covered: keypoint rows (hand, world and mixed frames), a task's own rows (the palm pose),
``mink.PostureTask``, a mink task through its residual (``FrameTask``, ``ComTask``), a task
with only ``compute_qp_objective`` (dense), each box-shaped limit and the ``G, h`` limits.

The hierarchy's defining property is checked on a seeded sweep for every installed solver:
changing or adding a lower-level task never changes the level-1 residual, and no level is
allowed to fail (a sweep whose lower levels never solve would pass the residual check).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import mink
import numpy as np
import pytest
import qpsolvers
from conftest import random_q
from mink.tasks import BaseTask

from qpretarget import exceptions
from qpretarget.keypoints import FINGERS
from qpretarget.limits import (
    FingerCollisionLimit,
    JointPositionBoxLimit,
    finger_collision_pairs,
)
from qpretarget.models import RobotModel
from qpretarget.solvers import (
    HierarchicalIKSolver,
    IKSolver,
    SolverNames,
    installed_solvers,
    solve_hierarchy,
    solve_ik,
)
from qpretarget.tasks import (
    DipTask,
    FingertipTask,
    KeypointPositionTask,
    LinearCouplingLaw,
    PalmPoseTask,
    TendonCouplingTask,
)

pytestmark = [
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:The default value of raise_error"),
    pytest.mark.filterwarnings("ignore:OSQP exited with status"),
]

DT = 0.01
INSTALLED = installed_solvers()
#: The exact solvers the equality with mink is asserted for: those whose back-end declares
#: itself exact (mink solves through qpsolvers, so it must know them too: exact_solver).
EXACT = list(SolverNames(exact=True))
MODELS = ("shadow_hand", "shadow_ur10")
#: max |v - v_mink| / max |v_mink| allowed (issue 9). Measured over 8 seeded cases per
#: problem below: at most 2.2e-12 with quadprog and 1.9e-12 with DAQP (shadow_ur10,
#: world-frame points); posture and ComTask 1e-15 to 1e-16; with each limit <= 4.2e-14.
MINK_RTOL = 1e-9


def exact_solver(solver: str) -> str:
    if solver not in INSTALLED:
        pytest.skip(f"QP solver {solver} is not installed: pip install qpsolvers[{solver}]")
    if solver not in qpsolvers.available_solvers:
        pytest.skip(f"qpsolvers does not know {solver}, so mink cannot solve with it")
    return solver


class PullTask(BaseTask):
    """A task with only ``compute_qp_objective``: a diagonal pull toward a configuration,
    :math:`\\tfrac12 \\Delta q^T W \\Delta q - (W (q^* - q))^T \\Delta q` (no ``k``, no rows)."""

    def __init__(self, target: np.ndarray, weight: np.ndarray):
        self.target, self.weight = target, weight

    def compute_qp_objective(self, configuration: mink.Configuration) -> mink.Objective:
        return mink.Objective(np.diag(self.weight),
                              -self.weight * (self.target - configuration.q))


# --- random problems ---------------------------------------------------------------------------
def point_tasks(robot: RobotModel, frame: str, goal: mink.Configuration,
                rng: np.random.Generator) -> list[KeypointPositionTask]:
    """Tips (cost 1) and DIPs (cost 0.1) with gain 0.5 and LM damping, targets 3 mm off
    the points at ``goal``."""
    tasks: list[KeypointPositionTask] = [
        FingertipTask(robot, finger, cost=1.0, gain=0.5, lm_damping=1e-2, frame=frame)
        for finger in FINGERS]
    tasks += [DipTask(robot, finger, cost=0.1, gain=0.5, lm_damping=1e-2, frame=frame)
              for finger in FINGERS]
    for task in tasks:
        task.set_target(task.position(goal) + rng.normal(0.0, 0.003, 3))
    return tasks


def posture_task(robot: RobotModel, rng: np.random.Generator) -> mink.PostureTask:
    posture = mink.PostureTask(robot.model, cost=1e-2, gain=0.7, lm_damping=0.1)
    posture.set_target(random_q(robot, rng))
    return posture


Problem = tuple[list, list | None, list | None]


def _points(frame: str) -> Callable:
    return lambda robot, goal, rng, q: (point_tasks(robot, frame, goal, rng), None, None)


def _mixed(robot, goal, rng, q) -> Problem:
    # Runs of keypoint tasks split by frame: hand, world, hand again.
    hand, world = point_tasks(robot, "hand", goal, rng), point_tasks(robot, "world", goal, rng)
    return hand[:3] + world[:4] + hand[3:], None, None


def _frame_task(robot, goal, rng, q) -> Problem:
    palm = mink.FrameTask(robot.hand_body, "body", position_cost=1.0, orientation_cost=0.5,
                          gain=0.8, lm_damping=1e-2)
    palm.set_target_from_configuration(goal)
    return point_tasks(robot, "hand", goal, rng)[:5] + [palm], None, None


def _frame_task_on(frame_type: str) -> Callable:
    def build(robot, goal, rng, q) -> Problem:
        model = robot.model
        # A site or geom of a finger, by name and by id: any frame mink takes.
        frame = (model.site(int(rng.integers(model.nsite))).name if frame_type == "site"
                 else int(rng.integers(1, model.ngeom)))
        task = mink.FrameTask(frame, frame_type, position_cost=[1.0, 0.5, 2.0],
                              orientation_cost=0.3, gain=0.6, lm_damping=0.5)
        task.set_target_from_configuration(goal)
        return [task, posture_task(robot, rng)], None, None

    return build


def _palm_pose(robot, goal, rng, q) -> Problem:
    palm = PalmPoseTask(robot, position_cost=1.0, orientation_cost=0.5, gain=0.8,
                        lm_damping=1e-2)
    palm.set_target_from_configuration(goal)
    return point_tasks(robot, "hand", goal, rng)[:5] + [palm], None, None


def _posture(robot, goal, rng, q) -> Problem:
    return [posture_task(robot, rng)], None, None


def _com(robot, goal, rng, q) -> Problem:
    com = mink.ComTask(cost=1.0, gain=0.9)
    com.set_target(goal.data.subtree_com[1])
    return [com, posture_task(robot, rng)], None, None


def _dense(robot, goal, rng, q) -> Problem:
    pull = PullTask(random_q(robot, rng), rng.uniform(1e-3, 1e-2, robot.model.nv))
    return point_tasks(robot, "hand", goal, rng)[:5] + [pull], None, None


def _coupling(robot, goal, rng, q) -> Problem:
    coupling = TendonCouplingTask(robot)
    # Near the law, so that the hard constraint is feasible within the joint limits.
    q[coupling.j1_qpos] = np.clip(q[coupling.j2_qpos] + rng.normal(0.0, 0.02, coupling.k),
                                  robot.lower[coupling.j1_qpos], robot.upper[coupling.j1_qpos])
    return point_tasks(robot, "hand", goal, rng), None, [coupling]


#: Task lists by the route of :mod:`qpretarget.solvers.rows` they take.
TASK_PROBLEMS: dict[str, Callable] = {
    "points, hand frame": _points("hand"),
    "points, world frame": _points("world"),
    "points, mixed frames": _mixed,
    "mink.FrameTask on the palm": _frame_task,
    "mink.FrameTask on a site (name)": _frame_task_on("site"),
    "mink.FrameTask on a geom (id)": _frame_task_on("geom"),
    "PalmPoseTask (own rows)": _palm_pose,
    "mink.PostureTask": _posture,
    "mink.ComTask (residual)": _com,
    "compute_qp_objective only (dense)": _dense,
    "constraints=[TendonCouplingTask]": _coupling,
}

#: Library bugs by problem name; strict, so that a fix is noticed.
KNOWN_BUGS: dict = {}


def _limits(name: str) -> Callable[[RobotModel], list | None]:
    def build(robot: RobotModel) -> list | None:
        model = robot.model
        if name == "None (mink's default)":
            return None
        if name == "[]":
            return []
        if name == "ConfigurationLimit(gain=0.5)":
            return [mink.ConfigurationLimit(model, gain=0.5)]
        if name == "ConfigurationLimit + VelocityLimit":
            return [mink.ConfigurationLimit(model), mink.VelocityLimit(
                model, {joint: 1.0 + 0.1 * i for i, joint in enumerate(robot.joint_names)})]
        if name == "VelocityLimit on half the joints":
            return [mink.VelocityLimit(model, dict.fromkeys(robot.joint_names[::2], 0.5))]
        if name == "JointPositionBoxLimit(velocities, gain=0.8)":
            return [JointPositionBoxLimit(robot, velocities=np.full(model.nv, 2.0), gain=0.8)]
        if name == "CollisionAvoidanceLimit (G, h)":
            return [mink.ConfigurationLimit(model), mink.CollisionAvoidanceLimit(
                model, finger_collision_pairs(robot), minimum_distance_from_collisions=0.002,
                collision_detection_distance=0.05)]
        assert name == "FingerCollisionLimit (G, h)"
        # recover=False: a pair found inside the margin (random configurations interpenetrate)
        # may not close further, rather than having to open by gain (d_min - d) in one step,
        # which the joint limits can make infeasible (mink.solve_ik then fails as well).
        return [mink.ConfigurationLimit(model),
                FingerCollisionLimit(robot, collision_detection_distance=0.05, recover=False)]

    return build


LIMIT_NAMES = ["None (mink's default)", "[]", "ConfigurationLimit(gain=0.5)",
               "ConfigurationLimit + VelocityLimit", "VelocityLimit on half the joints",
               "JointPositionBoxLimit(velocities, gain=0.8)", "CollisionAvoidanceLimit (G, h)",
               "FingerCollisionLimit (G, h)"]
#: Limits that must change the answer in some of the cases (else the comparison with mink
#: would not show that they are applied): all but the default and none. Measured: binding
#: in 7-8 of the 8 cases on the hand, 1-8 on the arm (the default: 4 and 1).
BINDING_LIMITS = set(LIMIT_NAMES) - {"None (mink's default)", "[]"}
#: Library bugs by (solver, limits).
LIMIT_BUGS: dict = {}

CASES = 8


def random_case(robot: RobotModel, rng: np.random.Generator) -> tuple[np.ndarray,
                                                                      mink.Configuration]:
    q = random_q(robot, rng)
    goal = np.clip(q + rng.normal(0.0, 0.1, robot.nq), robot.lower, robot.upper)
    return q, mink.Configuration(robot.model, goal)


def relative_difference(ours: np.ndarray, theirs: np.ndarray) -> float:
    return float(np.abs(ours - theirs).max() / np.abs(theirs).max())


@pytest.mark.parametrize("problem", sorted(TASK_PROBLEMS))
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("solver", EXACT)
def test_solve_ik_equals_mink_for_every_task_route(solver: str, model: str, problem: str,
                                                   load_robot,
                                                   request: pytest.FixtureRequest) -> None:
    exact_solver(solver)
    if problem in KNOWN_BUGS:
        request.applymarker(pytest.mark.xfail(reason=KNOWN_BUGS[problem], strict=True))
    robot = load_robot(model)
    rng = np.random.default_rng(sorted(TASK_PROBLEMS).index(problem))
    worst = 0.0
    for _ in range(CASES):
        q, goal = random_case(robot, rng)
        tasks, limits, constraints = TASK_PROBLEMS[problem](robot, goal, rng, q)
        configuration = mink.Configuration(robot.model, q)
        theirs = mink.solve_ik(configuration, tasks, DT, solver, limits=limits,
                               constraints=constraints)
        ours = solve_ik(configuration, tasks, DT, solver, limits=limits,
                        constraints=constraints)
        assert np.abs(theirs).max() > 1e-3  # a real step [rad/s], not a zero one
        worst = max(worst, relative_difference(ours, theirs))
    print(f"{solver} {model} {problem}: max relative difference to mink {worst:.1e}")
    assert worst <= MINK_RTOL


@pytest.mark.parametrize("limits", LIMIT_NAMES)
@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("solver", EXACT)
def test_solve_ik_equals_mink_for_every_limit(solver: str, model: str, limits: str,
                                              load_robot,
                                              request: pytest.FixtureRequest) -> None:
    exact_solver(solver)
    if (solver, limits) in LIMIT_BUGS:
        request.applymarker(pytest.mark.xfail(reason=LIMIT_BUGS[solver, limits], strict=True))
    robot = load_robot(model)
    rng = np.random.default_rng(100 + LIMIT_NAMES.index(limits))
    worst, binding = 0.0, 0
    for _ in range(CASES):
        q, goal = random_case(robot, rng)
        tasks = point_tasks(robot, "hand", goal, rng) + [posture_task(robot, rng)]
        configuration = mink.Configuration(robot.model, q)
        built = _limits(limits)(robot)
        theirs = mink.solve_ik(configuration, tasks, DT, solver, limits=built)
        ours = solve_ik(configuration, tasks, DT, solver, limits=built)
        free = mink.solve_ik(configuration, tasks, DT, solver, limits=[])
        binding += relative_difference(free, theirs) > 1e-6
        worst = max(worst, relative_difference(ours, theirs))
    print(f"{solver} {model} {limits}: max relative difference to mink {worst:.1e}, "
          f"binding in {binding}/{CASES}")
    assert worst <= MINK_RTOL
    if limits in BINDING_LIMITS:
        assert binding >= 1, "the limit never changed the answer: the case shows nothing"


def test_collision_limits_bind_somewhere(load_robot) -> None:
    """The collision rows do change answers (so their equality with mink means something):
    measured binding in 5 and 7 of 8 hand cases."""
    robot = load_robot("shadow_hand")
    solver = exact_solver("daqp")
    for name in ("CollisionAvoidanceLimit (G, h)", "FingerCollisionLimit (G, h)"):
        rng = np.random.default_rng(100 + LIMIT_NAMES.index(name))
        binding = 0
        for _ in range(CASES):
            q, goal = random_case(robot, rng)
            tasks = point_tasks(robot, "hand", goal, rng) + [posture_task(robot, rng)]
            configuration = mink.Configuration(robot.model, q)
            with_limit = solve_ik(configuration, tasks, DT, solver, limits=_limits(name)(robot))
            default = solve_ik(configuration, tasks, DT, solver)
            binding += relative_difference(default, with_limit) > 1e-6
        assert binding >= 3, name


def test_solve_ik_checks_limits_as_mink_does(load_robot) -> None:
    robot = load_robot("shadow_hand")
    solver = exact_solver("daqp")
    configuration = mink.Configuration(robot.model, robot.upper + 0.1)
    posture = mink.PostureTask(robot.model, cost=1.0)
    posture.set_target(robot.initial_q())
    with pytest.raises(mink.NotWithinConfigurationLimits):
        mink.solve_ik(configuration, [posture], DT, solver, safety_break=True)
    with pytest.raises(mink.NotWithinConfigurationLimits):
        solve_ik(configuration, [posture], DT, solver, safety_break=True)


# --- the reusable solver ----------------------------------------------------------------------
#: Bound on max |v_reused - v_fresh| / max |v_fresh|: a solver kept over many solves (warm
#: workspace, warm start) against one built for each. Measured over 12 configurations of the
#: hand: DAQP 1.9e-15, quadprog 0 (no warm start), OSQP 1.5e-12, ProxQP 1.8e-6 (warm-started
#: from the previous solution it stops elsewhere within its tolerance).
REUSE_RTOL = {"daqp": 1e-12, "quadprog": 1e-12, "osqp": 1e-11, "proxqp": 5e-6}


@pytest.mark.parametrize("solver", INSTALLED)
def test_a_reused_solver_gives_what_a_fresh_one_gives(solver: str, load_robot) -> None:
    if solver not in REUSE_RTOL:
        pytest.fail(f"{solver} is installed but has no REUSE_RTOL entry: measure it")
    robot = load_robot("shadow_hand")
    rng = np.random.default_rng(4)
    q, goal = random_case(robot, rng)
    tasks = point_tasks(robot, "hand", goal, rng) + [posture_task(robot, rng)]
    configuration = mink.Configuration(robot.model, q)
    limits = [mink.ConfigurationLimit(robot.model)]
    reused = IKSolver(configuration, tasks, limits=limits, solver=solver, damping=1e-6)
    worst = 0.0
    for _ in range(12):
        configuration.update(random_q(robot, rng))
        for task in tasks[:10]:
            task.set_target(task.position(goal) + rng.normal(0.0, 0.003, 3))
        velocity = reused.solve(DT)
        fresh = IKSolver(configuration, tasks, limits=limits, solver=solver,
                         damping=1e-6).solve(DT)
        worst = max(worst, relative_difference(velocity, fresh))
    print(f"{solver}: reused against fresh {worst:.1e}")
    assert worst <= REUSE_RTOL[solver]


def test_solve_ik_keeps_its_solver_for_the_same_objects(load_robot) -> None:
    robot = load_robot("shadow_hand")
    solver = exact_solver("daqp")
    configuration = mink.Configuration(robot.model, robot.initial_q())
    rng = np.random.default_rng(8)
    tasks = point_tasks(robot, "hand", mink.Configuration(robot.model, random_q(robot, rng)),
                        rng)
    from qpretarget.solvers.ik_solver import _SOLVER_CACHE

    solve_ik(configuration, tasks, DT, solver)
    kept = next(reversed(_SOLVER_CACHE.values()))[0]
    solve_ik(configuration, tasks, DT, solver)
    assert next(reversed(_SOLVER_CACHE.values()))[0] is kept
    # The damping of each call counts, the solver being kept or not.
    damped = solve_ik(configuration, tasks, DT, solver, damping=1.0)
    assert next(reversed(_SOLVER_CACHE.values()))[0] is kept
    np.testing.assert_allclose(damped, mink.solve_ik(configuration, tasks, DT, solver,
                                                     damping=1.0), rtol=1e-9, atol=1e-15)
    solve_ik(configuration, tasks[:5], DT, solver)
    assert next(reversed(_SOLVER_CACHE.values()))[0] is not kept


@pytest.mark.parametrize("solver", INSTALLED)
def test_an_infeasible_hard_constraint_raises_no_solution_found(solver: str,
                                                                load_robot) -> None:
    """J1 = J2 + 2 rad cannot hold within J1's range [0, pi/2]: ours raises our
    NoSolutionFound, which is also mink's, as mink.solve_ik does."""
    robot = load_robot("shadow_hand")
    configuration = mink.Configuration(robot.model, robot.initial_q())
    coupling = TendonCouplingTask(robot, law=LinearCouplingLaw(ratio=1.0, offset=2.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(mink.NoSolutionFound):
            mink.solve_ik(configuration, [], DT, solver, constraints=[coupling])
        with pytest.raises(exceptions.NoSolutionFound, match=solver) as raised:
            solve_ik(configuration, [], DT, solver, constraints=[coupling])
        with pytest.raises(mink.NoSolutionFound):
            IKSolver(configuration, [], constraints=[coupling], solver=solver).solve(DT)
    assert isinstance(raised.value, mink.NoSolutionFound)
    assert raised.value.solver == solver and not raised.value.result.found
    result = IKSolver(configuration, [], constraints=[coupling], solver=solver).compute_step(DT)
    assert not result.found and result.x is None  # compute_step reports, never raises


def test_tasks_that_are_not_mink_tasks_are_refused(load_robot) -> None:
    robot = load_robot("shadow_hand")
    configuration = mink.Configuration(robot.model, robot.initial_q())
    with pytest.raises(exceptions.InvalidTaskDefinition, match="not a mink task"):
        IKSolver(configuration, [object()])


# --- the strict hierarchy ----------------------------------------------------------------------
#: The controllers' defaults (qp-hierarchy): damping 3e-6, LM damping 1e-2, gain 1.
DAMPING, LM_DAMPING = 3e-6, 1e-2


def hierarchy_cases(robot: RobotModel, count: int, seed: int):
    """Random q and goals: reachable targets, and every third one 3 cm off at random
    (level 1 then cannot be met within the limits)."""
    rng = np.random.default_rng(seed)
    for case in range(count):
        q = random_q(robot, rng, margin=0.02)
        goal = np.clip(q + rng.normal(0.0, 0.15, robot.nq), robot.lower, robot.upper)
        yield q, mink.Configuration(robot.model, goal), case % 3 == 2, rng


@dataclass
class Levels:
    """The tasks of one hierarchy: tips (+ palm) / DIPs / posture, as qp-hierarchy has."""

    tips: list
    dips: list
    posture: mink.PostureTask
    palm: PalmPoseTask | None

    @property
    def first(self) -> list:
        return self.tips + ([self.palm] if self.palm is not None else [])


def build_levels(robot: RobotModel, frame: str, goal: mink.Configuration, far: bool,
                 rng: np.random.Generator) -> Levels:
    tips = [FingertipTask(robot, f, cost=1.0, lm_damping=LM_DAMPING, frame=frame)
            for f in FINGERS]
    dips = [DipTask(robot, f, cost=0.1, lm_damping=LM_DAMPING, frame=frame) for f in FINGERS]
    for task in tips + dips:
        task.set_target(task.position(goal) + (rng.normal(0.0, 0.03, 3) if far else 0.0))
    posture = mink.PostureTask(robot.model, cost=1e-3, lm_damping=LM_DAMPING)
    posture.set_target(robot.initial_q())
    palm = None
    if robot.has_arm:
        palm = PalmPoseTask(robot, position_cost=1.0, orientation_cost=0.5,
                            lm_damping=LM_DAMPING)
        palm.set_target_from_configuration(goal)
    return Levels(tips, dips, posture, palm)


def level_residual(tasks: list, configuration: mink.Configuration,
                   dq: np.ndarray) -> tuple[float, float]:
    """||W (J dq + alpha e)|| and its scale ||W alpha e||, from the tasks' own
    compute_error and compute_jacobian (not the solver's rows)."""
    residual, scale = [], []
    for task in tasks:
        error = task.compute_error(configuration)
        jacobian = task.compute_jacobian(configuration)
        residual.append(task.cost * (jacobian @ dq + task.gain * error))
        scale.append(task.cost * task.gain * error)
    return (float(np.linalg.norm(np.concatenate(residual))),
            float(np.linalg.norm(np.concatenate(scale))))


def pip_tasks(robot: RobotModel, frame: str, goal: mink.Configuration,
              rng: np.random.Generator) -> list:
    tasks = [KeypointPositionTask(robot, f"{finger}_pip", cost=0.3, frame=frame)
             for finger in FINGERS[1:]]
    for task in tasks:
        task.set_target(task.position(goal) + rng.normal(0.0, 0.01, 3))
    return tasks


def hierarchy_variants(robot: RobotModel, frame: str, levels: Levels,
                       goal: mink.Configuration, rng: np.random.Generator) -> dict[str, list]:
    """Other lower levels over the same level 1 (other targets, costs, tasks, levels)."""
    moved_dips = [DipTask(robot, t.finger, cost=0.1, lm_damping=LM_DAMPING, frame=frame)
                  for t in levels.dips]
    for task, original in zip(moved_dips, levels.dips, strict=True):
        task.set_target(original.target + rng.normal(0.0, 0.02, 3))
    heavy_dips = [DipTask(robot, t.finger, cost=1.0, lm_damping=LM_DAMPING, frame=frame)
                  for t in levels.dips]
    for task, original in zip(heavy_dips, levels.dips, strict=True):
        task.set_target(original.target)
    other_posture = mink.PostureTask(robot.model, cost=1e-3, lm_damping=LM_DAMPING)
    other_posture.set_target(random_q(robot, rng, margin=0.0))
    strong_posture = mink.PostureTask(robot.model, cost=0.1, lm_damping=LM_DAMPING)
    strong_posture.set_target(robot.initial_q())
    first = levels.first
    return {
        "other DIP targets": [first, moved_dips, [levels.posture]],
        "DIP cost 1": [first, heavy_dips, [levels.posture]],
        "DIPs removed": [first, [levels.posture]],
        "other posture target": [first, levels.dips, [other_posture]],
        "posture cost 0.1": [first, levels.dips, [strong_posture]],
        "tips only": [first],
        "PIPs added to level 2": [first, levels.dips + pip_tasks(robot, frame, goal, rng),
                                  [levels.posture]],
        "a fourth level": [first, levels.dips, pip_tasks(robot, frame, goal, rng),
                           [levels.posture]],
    }


@dataclass(frozen=True)
class HierarchyBehaviour:
    """What one solver does on the sweep.

    Attributes:
        rtol: Bound on the change of the level-1 residual, relative to ||W1 alpha e1||.
        failed_levels: Failed levels allowed over the sweep, per setting.
    """

    rtol: float
    failed_levels: dict[str, int]


#: Measured on the sweep below (hand 60 cases, world 60, arm 15; 9 solves a case, the
#: lower levels attempted in brackets). The level-1 residual changed by at most (relative):
HIERARCHY: dict[str, HierarchyBehaviour] = {
    # hand 1.6e-10, world 3.0e-10, arm 7.1e-11; no level failed (of 840 / 840 / 210).
    "daqp": HierarchyBehaviour(1e-7, {"hand": 0, "world": 0, "arm": 0}),
    # hand 1.6e-10, world 3.0e-10, arm 7.1e-11; no level failed (of 840 / 420 / 210: with
    # the world frame's 30 kept rows on 24 joints the posture level has no freedom left).
    "quadprog": HierarchyBehaviour(1e-7, {"hand": 0, "world": 0, "arm": 0}),
    # hand 1.2e-10, world 2.3e-10, arm 7.1e-11; failed levels: hand 8 (of 841), world 50
    # (of 426), arm 1 (of 210): OSQP stops at its iteration limit on some lower levels of
    # far targets. Bounds: measured + 30 %.
    "osqp": HierarchyBehaviour(1e-7, {"hand": 11, "world": 65, "arm": 2}),
    # hand 1.0e-9, world 2.2e-9, arm 2.2e-10; failed levels: hand 2 (of 840), world 30
    # (of 425), arm 1 (of 210). Bounds: measured + 30 %.
    "proxqp": HierarchyBehaviour(1e-7, {"hand": 3, "world": 39, "arm": 2}),
}

SWEEP = {"hand": ("shadow_hand", "hand", 60), "world": ("shadow_hand", "world", 60),
         "arm": ("shadow_ur10", "hand", 15)}


def solve_levels(configuration: mink.Configuration, levels: list, solver: str):
    built = HierarchicalIKSolver(configuration, levels, solver=solver, damping=DAMPING)
    return built.compute_step(DT)


# A seeded sweep (4-19 s a solver and setting here): in CI's `long` stage, not the default
# run, which keeps tests/test_qp.py's sweep of the same property through the controller.
@pytest.mark.long
@pytest.mark.parametrize("setting", sorted(SWEEP))
@pytest.mark.parametrize("solver", INSTALLED)
def test_lower_levels_never_change_the_level_1_residual(solver: str, setting: str,
                                                        load_robot) -> None:
    """The defining property of the hierarchy, on a seeded sweep.

    For random q and targets, the three levels are solved; then the lower levels change
    (:func:`hierarchy_variants`) and the level-1 residual ||W1 (J1 dq + alpha e1)|| (tips,
    + the palm on the arm), computed from the tasks, stays the same to ``rtol`` of
    ||W1 alpha e1||. Every level of every solve is counted: the sweep must not pass
    because lower levels fail (a failed level keeps the one above's step).
    """
    if solver not in HIERARCHY:
        pytest.fail(f"{solver} is installed but has no HIERARCHY entry: measure it")
    known = HIERARCHY[solver]
    model, frame, count = SWEEP[setting]
    robot = load_robot(model)
    worst, worst_case, failed, solved_below = 0.0, "", 0, 0
    for index, (q, goal, far, rng) in enumerate(hierarchy_cases(robot, count, seed=11)):
        configuration = mink.Configuration(robot.model, q)
        levels = build_levels(robot, frame, goal, far, rng)
        base = solve_levels(configuration, [levels.first, levels.dips, [levels.posture]],
                            solver)
        assert base.found
        failed += base.failed_levels
        reference, scale = level_residual(levels.first, configuration, base.x)
        for name, variant in hierarchy_variants(robot, frame, levels, goal, rng).items():
            result = solve_levels(configuration, variant, solver)
            assert result.found
            failed += result.failed_levels
            solved_below += len(result.level_solutions) - 1 - result.failed_levels
            residual, _ = level_residual(levels.first, configuration, result.x)
            change = abs(residual - reference) / scale
            if change > worst:
                worst, worst_case = change, f"case {index}, {name}"
    print(f"{solver} {setting}: worst level-1 residual change {worst:.1e} ({worst_case}), "
          f"{failed} failed levels, {solved_below} lower levels solved")
    assert failed <= known.failed_levels[setting]
    assert solved_below > 0
    assert worst <= known.rtol, f"{worst:.2e} at {worst_case}"


@pytest.mark.parametrize("setting", sorted(SWEEP))
def test_each_level_objective_is_that_of_its_own_tasks(setting: str, load_robot) -> None:
    """A level's (H, c) is the weighted QP objective of its tasks alone, although the
    hierarchy writes the keypoint rows of neighbouring levels in one pass and splits that
    pass's LM term between them: the LM dampings here differ from task to task (and are 0
    for the PIPs of one variant, and for every point task in the first case), so a share
    given to the wrong level shows on a diagonal."""
    model, frame, _ = SWEEP[setting]
    robot = load_robot(model)
    worst = 0.0
    for case, (q, goal, far, rng) in enumerate(hierarchy_cases(robot, 4, seed=5)):
        configuration = mink.Configuration(robot.model, q)
        levels = build_levels(robot, frame, goal, far, rng)
        for index, task in enumerate(levels.tips + levels.dips):
            task.lm_damping = 0.01 * (index + 1) if case else 0.0
        variants = hierarchy_variants(robot, frame, levels, goal, rng)
        # Here a run of keypoint tasks spans three levels, and every task has its own LM.
        for index, task in enumerate(variants["a fourth level"][2]):
            task.lm_damping = 0.02 * (index + 1)
        for variant in variants.values():
            built = HierarchicalIKSolver(configuration, variant, solver="daqp",
                                         damping=DAMPING)
            for level, tasks in enumerate(variant):
                H, c = built._level_objective(level)
                alone_H, alone_c = IKSolver(configuration, tasks, limits=[],
                                            damping=DAMPING).objective()
                scale = float(np.abs(alone_H).max())
                worst = max(worst, float(np.abs(H - alone_H).max()) / scale,
                            float(np.abs(c - alone_c).max()) / scale)
    assert worst <= 1e-12


@pytest.mark.parametrize("solver", INSTALLED)
def test_the_weighted_qp_has_no_strict_priority(solver: str, load_robot) -> None:
    """The same check fails for one weighted QP of the same tasks (solve_ik): its tip
    residual moves with the DIP targets, so the test above can fail."""
    robot = load_robot("shadow_hand")
    changed, cases = 0, list(hierarchy_cases(robot, 15, seed=11))
    for q, goal, far, rng in cases:
        configuration = mink.Configuration(robot.model, q)
        levels = build_levels(robot, "hand", goal, far, rng)
        tasks = levels.tips + levels.dips + [levels.posture]
        dq = IKSolver(configuration, tasks, solver=solver, damping=DAMPING).solve(DT) * DT
        reference, scale = level_residual(levels.tips, configuration, dq)
        for task in levels.dips:
            task.set_target(task.target + rng.normal(0.0, 0.02, 3))
        dq = IKSolver(configuration, tasks, solver=solver, damping=DAMPING).solve(DT) * DT
        changed += abs(level_residual(levels.tips, configuration, dq)[0] - reference) \
            > 1e-4 * scale
    assert changed >= 0.5 * len(cases), f"tip residual changed in {changed}/{len(cases)}"


@pytest.mark.parametrize("model", MODELS)
@pytest.mark.parametrize("solver", INSTALLED)
def test_one_level_is_solve_ik(solver: str, model: str, load_robot) -> None:
    """A hierarchy of one level is the weighted QP of its tasks, with its answer clipped
    into the box bounds (which only the approximate solvers leave, by up to 1e-10):
    measured identical (0.0) with every solver, asserted to 1e-12 relative."""
    robot = load_robot(model)
    rng = np.random.default_rng(6)
    worst = 0.0
    for _ in range(5):
        q, goal = random_case(robot, rng)
        tasks, _, constraints = _coupling(robot, goal, rng, q)
        tasks.append(posture_task(robot, rng))
        configuration = mink.Configuration(robot.model, q)
        ours = solve_hierarchy(configuration, [tasks], DT, solver, damping=DAMPING,
                               constraints=constraints)
        weighted = IKSolver(configuration, tasks, constraints=constraints, solver=solver,
                            damping=DAMPING)
        step = np.clip(weighted.solve(DT) * DT, weighted.lower, weighted.upper)
        worst = max(worst, relative_difference(ours, step / DT))
    assert worst <= 1e-12


def test_hierarchy_refuses_empty_levels(load_robot) -> None:
    robot = load_robot("shadow_hand")
    configuration = mink.Configuration(robot.model, robot.initial_q())
    tip = FingertipTask(robot, "index")
    tip.set_target_from_configuration(configuration)
    for levels in ([], [[tip], []]):
        with pytest.raises(exceptions.InvalidParameter, match="non-empty"):
            HierarchicalIKSolver(configuration, levels)
    with pytest.raises(exceptions.InvalidParameter, match="rank_tolerance"):
        HierarchicalIKSolver(configuration, [[tip]], rank_tolerance=0.0)


def test_hierarchy_refuses_dense_tasks(load_robot) -> None:
    robot = load_robot("shadow_hand")
    configuration = mink.Configuration(robot.model, robot.initial_q())
    tip = FingertipTask(robot, "index")
    tip.set_target_from_configuration(configuration)
    pull = PullTask(robot.initial_q(), np.ones(robot.model.nv))
    with pytest.raises(exceptions.InvalidTaskDefinition, match="strict hierarchy needs rows"):
        HierarchicalIKSolver(configuration, [[tip], [pull]])


@pytest.mark.parametrize("solver", INSTALLED)
def test_hierarchy_raises_no_solution_found_when_level_1_fails(solver: str,
                                                               load_robot) -> None:
    robot = load_robot("shadow_hand")
    configuration = mink.Configuration(robot.model, robot.initial_q())
    tip = FingertipTask(robot, "index")
    tip.set_target_from_configuration(configuration)
    coupling = TendonCouplingTask(robot, law=LinearCouplingLaw(ratio=1.0, offset=2.0))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with pytest.raises(mink.NoSolutionFound):
            solve_hierarchy(configuration, [[tip]], DT, solver, constraints=[coupling])
        result = HierarchicalIKSolver(configuration, [[tip]], constraints=[coupling],
                                      solver=solver).compute_step(DT)
    assert not result.found and result.x is None and result.level_solutions == []


def _daqp_levels(load_robot):
    """A hand's three-level hierarchy (tips / DIPs / posture) on DAQP at a random case."""
    if "daqp" not in INSTALLED:
        pytest.skip("QP solver daqp is not installed: pip install qpsolvers[daqp]")
    robot = load_robot("shadow_hand")
    rng = np.random.default_rng(3)
    q, goal, _, _ = next(hierarchy_cases(robot, 1, seed=3))
    levels = build_levels(robot, "hand", goal, False, rng)
    configuration = mink.Configuration(robot.model, q)
    solver = HierarchicalIKSolver(configuration, [levels.first, levels.dips, [levels.posture]],
                                  solver="daqp", damping=DAMPING)
    return solver


def _recorded(backend) -> list:
    """Every result ``backend.solve`` returns, in order (the solve itself unchanged)."""
    seen, solve = [], backend.solve

    def recording(*problem):
        result = solve(*problem)
        seen.append(result)
        return result

    backend.solve = recording
    return seen


def test_hierarchy_result_sums_its_levels(load_robot) -> None:
    """iterations and solve_time are the sums over the levels' solves; the step is the last
    level's; nothing was retried or projected on this reachable case."""
    solver = _daqp_levels(load_robot)
    solver.compute_step(DT)  # warm every level
    seen = [_recorded(backend) for backend in solver.backends]
    result = solver.compute_step(DT)
    outcomes = [results[-1] for results in seen]
    assert all(len(results) == 1 for results in seen)
    assert result.found and len(result.level_solutions) == 3
    assert result.iterations == sum(outcome.iterations for outcome in outcomes) > 0
    assert result.solve_time == pytest.approx(sum(o.solve_time for o in outcomes), rel=1e-12)
    assert result.solve_time > 0.0
    np.testing.assert_array_equal(result.x, result.level_solutions[-1])
    assert (result.failed_levels, result.basis_retries, result.projected) == (0, 0, False)
    assert result.box_excess == 0.0 and 0.0 <= result.primal_residual <= 1e-9


def test_a_failed_lower_level_is_named_with_its_status_in_the_warning(load_robot) -> None:
    """A level that fails while the one below it solves: the result's status is the last
    level's ("...solved..."), its failed_status the failed level's, and the controller's
    warning quotes that one (it said "osqp failed (solved)")."""
    import warnings

    from qpretarget.control.base import ControllerStats
    from qpretarget.control.safety import step_from
    from qpretarget.exceptions import SolverFailureWarning
    from qpretarget.solvers import QPResult

    solver = _daqp_levels(load_robot)
    backend = solver.backends[1]
    backend.solve = lambda *problem: QPResult(None, False, 4, 1e-6, "exitflag -1")
    result = solver.compute_step(DT)
    assert result.found and result.failed_levels == 1 and result.basis_retries == 1
    assert result.failed_status == "level 2: exitflag -1"
    assert result.status != result.failed_status  # the last level's, which solved
    lower, upper = solver._box.compute(DT)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        step_from(result, lower, upper, ControllerStats(), "daqp")
    [warning] = [w for w in caught if w.category is SolverFailureWarning]
    assert "daqp failed (level 2: exitflag -1); a level that failed keeps" in str(
        warning.message)


def test_hierarchy_solves_a_level_daqp_refuses_again_on_a_basis(load_robot) -> None:
    """DAQP takes the kept rows as they are (dependent ones included); when it calls a
    lower level infeasible, the level is solved again on an orthonormal basis of the same
    rows: the same constraint set, so the same step, and counted in basis_retries."""
    from qpretarget.solvers import QPResult

    solver = _daqp_levels(load_robot)
    expected = solver.compute_step(DT)
    backend = solver.backends[1]
    solve, calls = backend.solve, []

    def refuses_the_raw_rows(H, c, lower, upper, A=None, b=None, G=None, h=None):
        calls.append(A.shape[0])
        if len(calls) == 1:
            return QPResult(None, False, 4, 1e-6, "exitflag -1")
        return solve(H, c, lower, upper, A, b, G, h)

    backend.solve = refuses_the_raw_rows
    others = [_recorded(solver.backends[level]) for level in (0, 2)]
    retried = _recorded(backend)  # records what refuses_the_raw_rows returns
    result = solver.compute_step(DT)
    assert result.found and result.failed_levels == 0 and result.basis_retries == 1
    outcomes = [*retried, *(seen[-1] for seen in others)]
    assert len(retried) == 2 and not retried[0].found and retried[1].found
    # Both attempts of the retried level count, the refused one's 4 iterations included.
    assert result.iterations == sum(outcome.iterations for outcome in outcomes)
    assert result.solve_time == pytest.approx(sum(o.solve_time for o in outcomes), rel=1e-12)
    # The retry's rows are a basis of the first call's: as many as their rank.
    kept = solver._rows[: solver._levels[0][2]]
    assert calls == [kept.shape[0], np.linalg.matrix_rank(kept, tol=1e-9 * np.linalg.norm(kept, 2))]
    for ours, reference in zip(result.level_solutions, expected.level_solutions, strict=True):
        np.testing.assert_allclose(ours, reference, rtol=0.0,
                                   atol=1e-9 * max(np.abs(reference).max(), 1e-12))


def test_hierarchy_reset_starts_every_level_cold(load_robot) -> None:
    solver = _daqp_levels(load_robot)
    solver.compute_step(DT)
    assert all(backend._box_size is not None or backend._shape is not None
               for backend in solver.backends)
    solver.reset()
    assert all(backend._box_size is None and backend._shape is None
               and backend._active is None for backend in solver.backends)


@pytest.mark.parametrize("level", [0, 1])
def test_hierarchy_reports_a_level_answer_it_projected(level: int, load_robot) -> None:
    """A level's answer 1e-6 outside its box bounds (an inaccurate solver's) is clipped
    into them, and the result says so: projected, the excess, and at level 1 the primal
    residual; an answer inside them reports none."""
    solver = _daqp_levels(load_robot)
    clean = solver.compute_step(DT)
    assert not clean.projected and clean.box_excess == 0.0
    backend = solver.backends[level]
    solve = backend.solve

    def outside(*problem):
        result = solve(*problem)
        upper = problem[3]
        result.x = result.x.copy()
        result.x[0] = upper[0] + 1e-6
        return result

    backend.solve = outside
    result = solver.compute_step(DT)
    assert result.found and result.projected
    assert result.box_excess == pytest.approx(1e-6, rel=1e-3)
    assert result.primal_residual == (pytest.approx(1e-6, rel=1e-3) if level == 0 else
                                      pytest.approx(clean.primal_residual, abs=1e-12))
    assert np.all(result.x <= solver.upper) and np.all(result.x >= solver.lower)
