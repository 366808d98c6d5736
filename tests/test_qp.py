"""The QP controllers: mink's QP, the strict hierarchy, joint limits for every solver, safety.

``qp-weighted`` and ``qp-hierarchy`` are thin users of :mod:`qpretarget.solvers` (one path,
:class:`~qpretarget.solvers.IKSolver` / :class:`~qpretarget.solvers.HierarchicalIKSolver`
on the controller's task objects), ``mink-ik`` is plain ``mink.solve_ik`` on the same
objects. Solver-parametrised tests run over every solver qpsolvers finds; what each one
achieves on this library's QPs is written down once, in :data:`BEHAVIOUR` (measured with
the seeds used here), rather than in ad hoc ifs. An installed solver without an entry
fails (:func:`behaviour`).

Back-ends are injected where a test needs them through the solver objects the
controllers build once: ``controller.solver_for(palm).backend`` (weighted) and
``.backends[level]`` (hierarchy).
"""

from __future__ import annotations

import itertools
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import mink
import mujoco
import numpy as np
import pytest
import qpsolvers
from scipy.spatial.transform import Rotation

from qpretarget.control import HierarchicalQP, MinkIK, QPController, WeightedQP, make_controller
from qpretarget.exceptions import InvalidParameter, SolverFailureWarning, SolverNotInstalled
from qpretarget.keypoints import DIP_INDICES, FINGERS, TIP_AND_DIP_POINTS, TIP_INDICES, TIP_POINTS
from qpretarget.limits import FingerCollisionLimit
from qpretarget.models import RobotModel
from qpretarget.solvers import QPBackend, QPResult, make_backend
from qpretarget.solvers.daqp_backend import DaqpBackend
from qpretarget.solvers.osqp_backend import OsqpBackend
from qpretarget.solvers.proxqp_backend import ProxqpBackend
from qpretarget.targets import Targets
from qpretarget.tasks import (
    DipTask,
    FingertipTask,
    LinearCouplingLaw,
    PalmPoseTask,
    TendonCouplingTask,
)

pytestmark = [
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:OSQP exited with status"),
    # qpsolvers' OSQP call, in mink-ik and the mink references (ours passes raise_error).
    pytest.mark.filterwarnings("ignore:The default value of raise_error"),
]

INSTALLED = sorted(qpsolvers.available_solvers)
#: Exact (active-set) solvers, used for the reference solutions.
EXACT = [name for name in ("quadprog", "daqp") if name in INSTALLED]
DT = 0.01
TIPS = list(TIP_POINTS)
TEN = list(TIP_AND_DIP_POINTS)
DIPS = [DIP_INDICES[f] for f in FINGERS]

#: The problems of the mink comparison: model, coupling, point frame (ur10 cases carry a
#: palm pose).
PROBLEMS = {
    "hand": ("shadow_hand", None, "hand"),
    "hand-hard": ("shadow_hand", "hard", "hand"),
    "hand-soft": ("shadow_hand", "soft", "hand"),
    "ur10": ("shadow_ur10", None, "hand"),
    "ur10-hard": ("shadow_ur10", "hard", "hand"),
    "ur10-soft": ("shadow_ur10", "soft", "hand"),
    "world-hand": ("shadow_hand", None, "world"),
    "world-hand-soft": ("shadow_hand", "soft", "world"),
}


@dataclass(frozen=True)
class Behaviour:
    """What one solver does on this library's QPs, as measured here.

    Attributes:
        exact: An active-set solver: its Δq is the QP's minimiser to rounding.
        step_rtol: Per problem of :data:`PROBLEMS`, the bound asserted on
            max|Δq − Δq_mink| / max|Δq_mink| over 20 random cases (mink's QP solved by an
            exact solver). Measured maxima are in the comments of :data:`BEHAVIOUR`.
        step_failures: Failed solves allowed among those 20 cases per problem.
        hierarchy_rtol: Bound on the change of the level-1 residual when lower levels
            change, relative to the level-1 error.
        hierarchy_failures: Failed solves allowed over that sweep (a failed level keeps
            the level above's step), per setting ``hand`` / ``world`` / ``arm``.
        limit_hierarchy_steps: How many of the 10,000 random targets of the limit test go
            to ``qp-hierarchy`` on the hand and on the arm (the rest to ``qp-weighted``):
            OSQP's hierarchy levels run to the iteration limit on far targets, so it gets
            fewer.
        coupling_failures: Failed solves allowed while a hard coupling is tracked
            (:func:`coupling_residual`), by controller.
        infeasible_coupling_found: What the solver reports for a hard coupling that the
            joint limits make impossible.
    """

    exact: bool
    step_rtol: dict[str, float]
    step_failures: int
    hierarchy_rtol: float
    hierarchy_failures: dict[str, int]
    limit_hierarchy_steps: tuple[int, int]
    coupling_failures: dict[str, int]
    infeasible_coupling_found: bool = False


NO_FAILURES = {"hand": 0, "world": 0, "arm": 0}

#: Measured with the seeds of the tests below (numbers in the comments); bounds about ten
#: times the measured values, at most the bounds of the previous suite.
BEHAVIOUR: dict[str, Behaviour] = {
    # Against mink: <= 9.1e-12 (world-hand-soft), 4.3e-12 (hand-soft), <= 3.8e-13 on the
    # others (the former bound: 1e-6). Hierarchy sweep: level-1 change <= 1.8e-10, no
    # failed solve.
    "daqp": Behaviour(True, dict.fromkeys(PROBLEMS, 1e-9), 0, 1e-7, NO_FAILURES,
                      (2000, 300), {"qp-weighted": 0, "qp-hierarchy": 0}),
    # Against mink: <= 6.1e-12 (hand-soft), <= 3.1e-13 on the others. Hierarchy <= 1.8e-10,
    # no failed solve.
    "quadprog": Behaviour(True, dict.fromkeys(PROBLEMS, 1e-9), 0, 1e-7, NO_FAILURES,
                          (2000, 300), {"qp-weighted": 0, "qp-hierarchy": 0}),
    # Our defaults (eps 1e-10, polishing with 50 refinement steps). Against mink: hand
    # 1.5e-8, hand-hard 4.9e-14, hand-soft 8.0e-12 (and one failed solve of 20), ur10
    # 2.3e-7, ur10-hard 4.5e-13, ur10-soft 8.2e-8, world-hand 3.9e-8, world-hand-soft
    # 1.5e-7 (the former bounds: 1e-6 and 1e-3, three failures). Hierarchy sweep: change
    # <= 1.8e-10; failed solves hand 1, world 1, arm 0 (of 15 x 6 iterations each; 6 x 6
    # on the arm). Hard coupling: qp-hierarchy failed 6 of 900 level solves.
    "osqp": Behaviour(False, {"hand": 2e-7, "hand-hard": 1e-9, "hand-soft": 1e-10,
                              "ur10": 3e-6, "ur10-hard": 1e-11, "ur10-soft": 1e-6,
                              "world-hand": 4e-7, "world-hand-soft": 2e-6}, 1,
                      1e-7, {"hand": 2, "world": 2, "arm": 1}, (150, 50),
                      {"qp-weighted": 0, "qp-hierarchy": 9}),
    # Our defaults (eps_abs 1e-9). Against mink: hand 6.8e-7, hand-hard 1.1e-7, hand-soft
    # 9.4e-5, ur10 2.3e-5, ur10-hard 2.2e-5, ur10-soft 7.9e-6, world-hand 8.3e-6,
    # world-hand-soft 6.9e-5 (the former bound: 1e-2 on all). Hierarchy sweep: change
    # <= 1.1e-9; failed solves hand 2, world 2, arm 0. Hard coupling: qp-hierarchy 2.
    "proxqp": Behaviour(False, {"hand": 1e-5, "hand-hard": 1e-6, "hand-soft": 1e-3,
                                "ur10": 3e-4, "ur10-hard": 3e-4, "ur10-soft": 1e-4,
                                "world-hand": 1e-4, "world-hand-soft": 1e-3}, 0,
                        1e-7, {"hand": 3, "world": 3, "arm": 1}, (500, 150),
                        {"qp-weighted": 0, "qp-hierarchy": 3}),
}


def behaviour(solver: str) -> Behaviour:
    """The solver's entry of :data:`BEHAVIOUR`; a failure (not a skip) when it has none."""
    if solver not in BEHAVIOUR:
        pytest.fail(f"{solver} is installed but its behaviour on these QPs has not been "
                    "measured: add it to BEHAVIOUR")
    return BEHAVIOUR[solver]


def exact_reference() -> str:
    if not EXACT:
        pytest.skip("needs an exact QP solver for the reference (quadprog or daqp): "
                    "pip install qpsolvers[daqp]")
    return EXACT[0]


def need(solver: str) -> Behaviour:
    """For tests about one named solver: skip when it is not installed (only then)."""
    if solver not in INSTALLED:
        pytest.skip(f"QP solver {solver} is not installed: pip install qpsolvers[{solver}]")
    return behaviour(solver)


def test_every_installed_solver_has_a_behaviour_entry() -> None:
    assert not sorted(set(INSTALLED) - set(BEHAVIOUR))


# --- problem generators and one iteration ----------------------------------------------
def palm_pose(robot: RobotModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    data = mujoco.MjData(robot.model)
    robot.forward(data, q)
    return robot.hand_pose(data)


def random_case(robot: RobotModel, rng: np.random.Generator) -> tuple[np.ndarray, Targets]:
    """A random in-range q and targets near a random nearby configuration (5 mm off)."""
    span = robot.upper - robot.lower
    q = robot.lower + rng.uniform(0.05, 0.95, robot.nq) * span
    goal = np.clip(q + rng.normal(0.0, 0.1, robot.nq), robot.lower, robot.upper)
    points = robot.hand_frame_keypoints(goal) + rng.normal(0.0, 0.005, (21, 3))
    if not robot.has_arm:
        return q, Targets(points)
    position, rotation = palm_pose(robot, goal)
    turn = Rotation.from_rotvec(rng.normal(0.0, 0.05, 3)).as_matrix()
    return q, Targets(points, position + rng.normal(0.0, 0.01, 3), turn @ rotation)


def one_iteration(controller: QPController, q: np.ndarray, targets: Targets) -> np.ndarray:
    """One QP iteration at q through the controller's solver and safety policy: Δq."""
    controller.set_task_targets(targets)
    solver = controller.solver_for(targets.has_palm_pose)
    controller.update_configuration(q)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolverFailureWarning)
        return np.array(controller.solve_iteration(solver, DT))


def mink_step(controller: QPController, q: np.ndarray, targets: Targets,
              solver: str) -> np.ndarray:
    """Δq of ``mink.solve_ik`` on ``controller.mink_problem(targets)`` at q."""
    tasks, limits, constraints = controller.mink_problem(targets)
    configuration = mink.Configuration(controller.robot.model, q)
    return DT * mink.solve_ik(configuration, tasks, DT, solver, damping=controller.damping,
                              limits=limits, constraints=constraints or None)


def solver_backends(controller: QPController, palm: bool = False) -> list[QPBackend]:
    built = controller.solver_for(palm)
    return list(built.backends) if isinstance(controller, HierarchicalQP) else [built.backend]


def replace_backends(controller: QPController, make: Callable[[QPBackend], QPBackend],
                     palm: bool = False) -> list[QPBackend]:
    """Put ``make(old)`` in place of every back-end of the controller's solver."""
    built = controller.solver_for(palm)
    if isinstance(controller, HierarchicalQP):
        built.backends = [make(backend) for backend in built.backends]
        return list(built.backends)
    built.backend = make(built.backend)
    return [built.backend]


# --- every controller, every solver -----------------------------------------------------------
@pytest.mark.parametrize("persistent", [True, False])
@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy", "mink-ik"])
@pytest.mark.parametrize("solver", INSTALLED)
def test_every_controller_takes_every_installed_solver(solver: str, name: str,
                                                       persistent: bool, load_robot) -> None:
    behaviour(solver)
    robot = load_robot("shadow_hand")
    controller = make_controller(name, robot, solver=solver, persistent=persistent)
    q0 = robot.initial_q()
    goal = robot.hand_frame_keypoints(np.clip(q0 + 0.2, robot.lower, robot.upper))
    q = q0
    for _ in range(5):
        q = controller.step(q, Targets(goal), DT)
    assert np.all(np.isfinite(q)) and np.all((q >= robot.lower) & (q <= robot.upper))
    before = np.linalg.norm(controller.reached_points(q0)[TIPS] - goal[TIPS])
    after = np.linalg.norm(controller.reached_points(q)[TIPS] - goal[TIPS])
    assert after < 0.1 * before
    assert controller.stats.failed_solves == 0 and controller.stats.steps == 5


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy", "mink-ik"])
def test_unknown_solver_is_refused_with_the_installed_ones(name: str, load_robot) -> None:
    with pytest.raises(SolverNotInstalled, match="pip install"):
        make_controller(name, load_robot("shadow_hand"), solver="nope")


def test_the_controllers_build_their_solver_once_on_their_own_objects(load_robot) -> None:
    robot = load_robot("shadow_ur10")
    weighted = WeightedQP(robot, solver=exact_reference(), coupling="hard", max_velocity=3.0)
    built = weighted.solver_for(True)
    assert weighted.solver_for(True) is built and weighted.solver_for(False) is not built
    assert built.tasks == weighted.active_tasks(True)
    assert built.constraints == [weighted.coupling_task]
    assert built.limits == weighted.limits
    assert all(any(task is mine for mine in built.tasks) for task in weighted.point_tasks)
    hierarchy = HierarchicalQP(robot, solver=exact_reference())
    levels = hierarchy.solver_for(True).levels
    assert levels == hierarchy.task_levels(True)
    assert levels[0] == hierarchy.tip_tasks + [hierarchy.palm_task]
    assert len(hierarchy.solver_for(True).backends) == 3


# --- qp-weighted is mink's QP -----------------------------------------------------------------
@pytest.mark.parametrize("problem", sorted(PROBLEMS))
@pytest.mark.parametrize("solver", INSTALLED)
def test_weighted_equals_mink_solve_ik(solver: str, problem: str, load_robot) -> None:
    """Δq of qp-weighted equals mink.solve_ik on controller.mink_problem(targets).

    The reference is mink.solve_ik with the same solver for exact solvers, and with an
    exact solver otherwise (qpsolvers' own OSQP/ProxQP tolerances are coarser than ours).
    """
    known = behaviour(solver)
    reference_solver = solver if known.exact else exact_reference()
    model, coupling, frame = PROBLEMS[problem]
    robot = load_robot(model)
    controller = WeightedQP(robot, solver=solver, coupling=coupling, point_frame=frame)
    rng = np.random.default_rng(sorted(PROBLEMS).index(problem))
    errors, failures = [], 0
    for _ in range(20):
        q, targets = random_case(robot, rng)
        failed = controller.stats.failed_solves
        ours = one_iteration(controller, q, targets)
        if controller.stats.failed_solves > failed:
            failures += 1
            np.testing.assert_array_equal(ours, 0.0)  # A failed solve moves nothing.
            continue
        reference = mink_step(controller, q, targets, reference_solver)
        errors.append(np.abs(ours - reference).max() / np.abs(reference).max())
    worst = max(errors)
    print(f"{solver} {problem}: max |dq - dq_mink| / max |dq_mink| = {worst:.1e}, "
          f"{failures} failed solves")
    assert failures <= known.step_failures
    assert worst <= known.step_rtol[problem], f"measured {worst:.2e}"


def test_mink_problem_lists_the_tasks_of_the_qp(load_robot) -> None:
    robot = load_robot("shadow_ur10")
    q, targets = random_case(robot, np.random.default_rng(3))
    hard = WeightedQP(robot, coupling="hard")
    tasks, limits, constraints = hard.mink_problem(targets)
    assert len(tasks) == 5 + 5 + 1 + 1 and hard.palm_task in tasks
    assert constraints == [hard.coupling_task]
    assert isinstance(limits[0], mink.ConfigurationLimit)
    soft = WeightedQP(robot, coupling="soft", dip_cost=0.0, posture_cost=0.0)
    tasks, _, constraints = soft.mink_problem(Targets(targets.hand_points))
    assert len(tasks) == 5 + 1 and soft.coupling_task in tasks and constraints == []
    # The tasks hold the targets it was given (what mink.solve_ik then reads).
    np.testing.assert_array_equal(hard.tip_tasks[1].target,
                                  targets.hand_points[TIP_INDICES["index"]])
    np.testing.assert_array_equal(hard.palm_task.target[0], targets.palm_position)
    speed = WeightedQP(robot, max_velocity=2.0, collision=True)
    _, limits, _ = speed.mink_problem(targets)
    assert [type(limit) for limit in limits] == [mink.ConfigurationLimit, mink.VelocityLimit,
                                                 FingerCollisionLimit]


@pytest.mark.parametrize("solver", EXACT or ["daqp"])
@pytest.mark.parametrize("model, coupling, frame", [("shadow_hand", None, "hand"),
                                                    ("shadow_hand", None, "world"),
                                                    ("shadow_hand", "hard", "hand"),
                                                    ("shadow_ur10", None, "hand")])
def test_mink_ik_gives_the_weighted_trajectory(solver: str, model: str,
                                               coupling: str | None, frame: str,
                                               load_robot) -> None:
    """50 closed-loop steps of mink-ik and qp-weighted: the same trajectory to 1e-9.

    Each runs on its own output. Differences are relative to the largest step and to the
    largest excursion from the start (near convergence the steps shrink to rounding).
    Measured: steps <= 4.2e-11 (the arm), 1.7e-12 on the trajectory (the former bound:
    1e-6).
    """
    need(solver)
    robot = load_robot(model)
    weighted = make_controller("qp-weighted", robot, solver=solver, coupling=coupling,
                               point_frame=frame)
    reference = make_controller("mink-ik", robot, solver=solver, coupling=coupling,
                                point_frame=frame)
    assert isinstance(reference, MinkIK)
    rng = np.random.default_rng(5)
    start = robot.initial_q()
    goal = np.clip(start + rng.normal(0.0, 0.3, robot.nq), robot.lower, robot.upper)
    ours, theirs = [start.copy()], [start.copy()]
    step_difference, largest_step = 0.0, 0.0
    for k in range(50):
        q_goal = start + (goal - start) * min(1.0, (k + 1) / 30)
        points = robot.hand_frame_keypoints(q_goal)
        targets = (Targets(points, *palm_pose(robot, q_goal)) if robot.has_arm
                   else Targets(points))
        ours.append(weighted.step(ours[-1], targets, DT))
        theirs.append(reference.step(theirs[-1], targets, DT))
        step_ours, step_mink = ours[-1] - ours[-2], theirs[-1] - theirs[-2]
        step_difference = max(step_difference, np.abs(step_ours - step_mink).max())
        largest_step = max(largest_step, np.abs(step_mink).max())
    ours, theirs = np.array(ours), np.array(theirs)
    excursion = np.abs(theirs - start).max()
    print(f"{model} {coupling} {frame} {solver}: step difference "
          f"{step_difference / largest_step:.1e}, trajectory "
          f"{np.abs(ours - theirs).max() / excursion:.1e}")
    assert excursion > 0.05 and reference.stats.failed_solves == 0
    assert weighted.stats.failed_solves == 0
    assert step_difference <= 1e-9 * largest_step, f"{step_difference / largest_step:.2e}"
    assert np.abs(ours - theirs).max() <= 1e-9 * excursion


# --- qp-hierarchy: the strict priority -------------------------------------------------------
def _stack(parts: list[np.ndarray]) -> float:
    return float(np.linalg.norm(np.concatenate(parts)))


def task_target(robot: RobotModel, task: FingertipTask, targets: Targets) -> np.ndarray:
    """The task's target from hand-frame targets: as given, or (world task) placed at the
    palm's home pose, as a controller with point_frame="world" does."""
    point = targets.hand_points[task.keypoint]
    if task.frame == "world":
        position, rotation = robot.home_hand_pose()
        return position + rotation @ point
    return point


def level_residual(robot: RobotModel, tasks: list, q: np.ndarray, targets: Targets,
                   dq: np.ndarray) -> tuple[float, float]:
    """||W (J dq + alpha e)|| and its scale ||W alpha e|| of point tasks (+ palm), from the
    tasks' own compute_error / compute_jacobian on a fresh mink.Configuration."""
    configuration = mink.Configuration(robot.model, q)
    residual, scale = [], []
    for task in tasks:
        if isinstance(task, PalmPoseTask):
            task.set_target(targets.palm_position, targets.palm_rotation)
        else:
            task.set_target(task_target(robot, task, targets))
        error = task.compute_error(configuration)
        jacobian = task.compute_jacobian(configuration)
        residual.append(task.cost * (jacobian @ dq + task.gain * error))
        scale.append(task.cost * task.gain * error)
    return _stack(residual), _stack(scale)


def level1_tasks(robot: RobotModel, palm: bool, frame: str = "hand") -> list:
    """The fingertips at the controller's default cost 1 (+ the palm pose, costs 1 / 0.5)."""
    tasks: list = [FingertipTask(robot, finger, cost=1.0, frame=frame) for finger in FINGERS]
    if palm:
        tasks.append(PalmPoseTask(robot, position_cost=1.0, orientation_cost=0.5))
    return tasks


def hierarchy_cases(robot: RobotModel, count: int, seed: int):
    """Random q and targets: reachable ones (level 1 feasible) and, every third, points
    3 cm off at random (level 1 infeasible within the bounds)."""
    rng = np.random.default_rng(seed)
    span = robot.upper - robot.lower
    for case in range(count):
        q = robot.lower + rng.uniform(0.02, 0.98, robot.nq) * span
        goal = np.clip(q + rng.normal(0.0, 0.15, robot.nq), robot.lower, robot.upper)
        points = robot.hand_frame_keypoints(goal)
        if case % 3 == 2:
            points = points + rng.normal(0.0, 0.03, points.shape)
        if robot.has_arm:
            yield q, Targets(points, *palm_pose(robot, goal)), rng
        else:
            yield q, Targets(points), rng


VARIANTS = {
    "dip_cost=1": {"dip_cost": 1.0},
    "DIPs removed (dip_cost=0)": {"dip_cost": 0.0},
    "posture_cost=0.1": {"posture_cost": 0.1},
    "tips only": {"dip_cost": 0.0, "posture_cost": 0.0},
}
#: The controller-level sweep (the full one, on solve_hierarchy with more variants and
#: cases, is in test_solve_api.py): cases per setting.
CONTROLLER_SWEEP = {"hand": ("shadow_hand", "hand", 15), "world": ("shadow_hand", "world", 15),
                    "arm": ("shadow_ur10", "hand", 6)}


@pytest.mark.parametrize("setting", sorted(CONTROLLER_SWEEP))
@pytest.mark.parametrize("solver", INSTALLED)
def test_lower_levels_never_change_the_level_1_residual(solver: str, setting: str,
                                                        load_robot) -> None:
    """The defining property of qp-hierarchy, on a seeded sweep of its controller.

    For random q and targets, one iteration is solved; then the lower levels change (other
    DIP targets, another posture target, another DIP cost, DIPs removed, posture removed)
    and the level-1 residual ||W1 (J1 dq + alpha e1)|| (tips, + palm on the arm), computed
    independently from the tasks, stays the same to hierarchy_rtol of ||W1 alpha e1||.
    The failed solves of every controller are counted: lower levels that fail keep level
    1's step, which would pass the residual check without showing anything.
    """
    known = behaviour(solver)
    model, frame, count = CONTROLLER_SWEEP[setting]
    robot = load_robot(model)
    base = HierarchicalQP(robot, solver=solver, point_frame=frame)
    variants = {name: HierarchicalQP(robot, solver=solver, point_frame=frame, **params)
                for name, params in VARIANTS.items()}
    worst, worst_case = 0.0, ""
    for index, (q, targets, rng) in enumerate(hierarchy_cases(robot, count, seed=11)):
        tasks = level1_tasks(robot, targets.has_palm_pose, frame)
        reference, scale = level_residual(robot, tasks, q, targets,
                                          one_iteration(base, q, targets))
        residuals = {name: level_residual(robot, tasks, q, targets,
                                          one_iteration(controller, q, targets))[0]
                     for name, controller in variants.items()}
        moved = targets.hand_points.copy()
        moved[DIPS] += rng.normal(0.0, 0.02, (len(DIPS), 3))
        other = Targets(moved, targets.palm_position, targets.palm_rotation)
        residuals["other DIP targets"] = level_residual(
            robot, tasks, q, targets, one_iteration(base, q, other))[0]
        posture = base.posture_task.target_q.copy()
        base.posture_task.set_target(robot.lower + rng.uniform(0.0, 1.0, robot.nq) * (
            robot.upper - robot.lower))
        residuals["other posture target"] = level_residual(
            robot, tasks, q, targets, one_iteration(base, q, targets))[0]
        base.posture_task.set_target(posture)
        for name, residual in residuals.items():
            change = abs(residual - reference) / scale
            if change > worst:
                worst, worst_case = change, f"case {index}, {name}"
    failed = base.stats.failed_solves + sum(c.stats.failed_solves for c in variants.values())
    print(f"{solver} {setting}: worst level-1 residual change {worst:.1e} ({worst_case}), "
          f"{failed} failed solves")
    assert failed <= known.hierarchy_failures[setting]
    assert worst <= known.hierarchy_rtol, f"{worst:.2e} at {worst_case}"


@pytest.mark.parametrize("frame", ["hand", "world"])
@pytest.mark.parametrize("solver", EXACT or ["daqp"])
def test_level_1_is_optimal_and_dips_improve_on_tips_only(solver: str, frame: str,
                                                          load_robot) -> None:
    """Level 1 reaches the optimum of the tip task alone (computed with qpsolvers from the
    independent Jacobians, with the controller's step damping); within it, the DIP residual
    is never above the tip-only solution's and is lower in most cases."""
    need(solver)
    robot = load_robot("shadow_hand")
    hierarchy = HierarchicalQP(robot, solver=solver, point_frame=frame)
    tips_only = HierarchicalQP(robot, solver=solver, dip_cost=0.0, posture_cost=0.0,
                               point_frame=frame)
    tips = level1_tasks(robot, palm=False, frame=frame)
    dips = [DipTask(robot, finger, cost=0.1, frame=frame) for finger in FINGERS]
    lowered = 0
    cases = list(hierarchy_cases(robot, 30, seed=12))
    lm_damping = hierarchy.tip_tasks[0].lm_damping
    limit_gain = hierarchy.limits[0].gain
    for q, targets, _ in cases:
        dq = one_iteration(hierarchy, q, targets)
        dq_tips = one_iteration(tips_only, q, targets)
        tip_residual, tip_scale = level_residual(robot, tips, q, targets, dq)
        # The independent optimum of level 1 alone, box bounds as the controller's.
        configuration = mink.Configuration(robot.model, q)
        for task in tips:
            task.set_target(task_target(robot, task, targets))
        J = np.vstack([task.compute_jacobian(configuration) for task in tips])
        e = np.concatenate([task.compute_error(configuration) for task in tips])
        # Level 1's damping: the step damping plus LM's share of the squared tip error.
        mu = hierarchy.damping + lm_damping * float(e @ e)
        H = J.T @ J + mu * np.eye(robot.nq)
        scale = 1.0 / np.abs(H).max()
        optimum = qpsolvers.solve_qp(scale * H, scale * (J.T @ e),
                                     lb=limit_gain * (robot.lower - q),
                                     ub=limit_gain * (robot.upper - q), solver=solver)
        best = float(np.linalg.norm(J @ optimum + e))
        # The same damped problem as level 1's: the controller may not be worse than it.
        assert tip_residual <= best + 1e-7 * tip_scale
        dip_residual, dip_scale = level_residual(robot, dips, q, targets, dq)
        dip_tips_only, _ = level_residual(robot, dips, q, targets, dq_tips)
        assert dip_residual <= dip_tips_only + 1e-9 * dip_scale
        lowered += dip_residual < 0.99 * dip_tips_only
    assert hierarchy.stats.failed_solves == 0
    assert lowered >= 0.8 * len(cases), f"DIP residual lowered in {lowered}/{len(cases)}"


@pytest.mark.parametrize("solver", EXACT or ["daqp"])
def test_weighted_qp_has_no_strict_priority(solver: str, load_robot) -> None:
    """The same check fails for qp-weighted: its tip residual moves with the DIP targets,
    so the hierarchy test above can fail."""
    need(solver)
    robot = load_robot("shadow_hand")
    weighted = WeightedQP(robot, solver=solver)
    tips = level1_tasks(robot, palm=False)
    changed, cases = 0, list(hierarchy_cases(robot, 30, seed=11))
    for q, targets, rng in cases:
        reference, scale = level_residual(robot, tips, q, targets,
                                          one_iteration(weighted, q, targets))
        moved = targets.hand_points.copy()
        moved[DIPS] += rng.normal(0.0, 0.02, (len(DIPS), 3))
        residual = level_residual(robot, tips, q, targets,
                                  one_iteration(weighted, q, Targets(moved)))[0]
        changed += abs(residual - reference) > 1e-4 * scale
    assert changed >= 0.5 * len(cases), f"tip residual changed in {changed}/{len(cases)}"


class DependentRowsFail(QPBackend):
    """DAQP, except that equality rows that are linearly dependent make it fail."""

    name = "daqp"

    def __init__(self) -> None:
        super().__init__()
        self.inner = DaqpBackend()
        self.refused = 0

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        if A is not None and np.linalg.matrix_rank(A) < A.shape[0]:
            self.refused += 1
            return QPResult(None, False, status="dependent rows refused")
        return self.inner.solve(H, c, lower, upper, A, b, G, h)

    def reset(self) -> None:
        self.inner.reset()


def test_a_lower_level_that_fails_on_dependent_rows_is_solved_on_a_basis(load_robot) -> None:
    need("daqp")
    need("quadprog")
    robot = load_robot("shadow_hand")
    controller = HierarchicalQP(robot, solver="daqp", point_frame="world")
    reference = HierarchicalQP(robot, solver="quadprog", point_frame="world")
    built = controller.solver_for(False)
    built.backends[1:] = [DependentRowsFail(), DependentRowsFail()]
    q, targets = random_case(robot, np.random.default_rng(3))
    dq = one_iteration(controller, q, targets)
    refused = sum(backend.refused for backend in built.backends[1:])
    # The world frame's kept rows (15 tips + 15 DIPs on 24 joints) are dependent.
    assert refused >= 1 and controller.stats.basis_retries == refused
    assert controller.stats.failed_solves == 0
    np.testing.assert_allclose(dq, one_iteration(reference, q, targets), atol=1e-7)


# --- joint limits, for every solver -------------------------------------------------------------
LIMIT_TARGETS = 10_000
#: The library's own OSQP defaults (eps 1e-3), which land joints up to 1e-3 rad outside.
OSQP_LIBRARY_DEFAULTS = {"eps_abs": 1e-3, "eps_rel": 1e-3, "polishing": False}


class RecordingBackend(QPBackend):
    """Wraps a back-end and records how far its raw solutions left the box bounds."""

    def __init__(self, inner: QPBackend):
        super().__init__()
        self.inner, self.name, self.excursion = inner, inner.name, 0.0

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        result = self.inner.solve(H, c, lower, upper, A, b, G, h)
        if result.found:
            outside = max(np.max(lower - result.x), np.max(result.x - upper))
            self.excursion = max(self.excursion, float(outside))
        return result

    def reset(self) -> None:
        self.inner.reset()


_POOLS: dict[str, tuple[np.ndarray, np.ndarray]] = {}


def reachable_pool(robot: RobotModel, size: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """The home keypoints and ``size`` keypoint sets of random in-range configurations."""
    if robot.name in _POOLS:
        return _POOLS[robot.name]
    rng = np.random.default_rng(99)
    span = robot.upper - robot.lower
    data = mujoco.MjData(robot.model)
    pool = []
    for _ in range(size):
        robot.forward(data, robot.lower + rng.uniform(0.0, 1.0, robot.nq) * span)
        position, rotation = robot.hand_pose(data)
        pool.append((robot.keypoint_positions(data) - position) @ rotation)
    _POOLS[robot.name] = robot.hand_frame_keypoints(), np.array(pool)
    return _POOLS[robot.name]


def random_targets(robot: RobotModel, rng: np.random.Generator, k: int) -> Targets:
    """Reachable, near, inside a 0.6 m box, and metres away, in turn; random palm poses."""
    home, pool = reachable_pool(robot)
    kind = k % 4
    if kind == 0:
        points = pool[rng.integers(len(pool))]
    elif kind == 1:
        points = home + rng.normal(0.0, 0.03, home.shape)
    elif kind == 2:
        points = rng.uniform(-0.3, 0.3, home.shape)
    else:
        points = home + rng.normal(0.0, 1.0, home.shape)
    if not robot.has_arm:
        return Targets(points)
    return Targets(points, rng.uniform(-1.5, 1.5, 3), Rotation.random(random_state=rng)
                   .as_matrix())


def limit_run(controller: QPController, steps: int, seed: int) -> tuple[int, int]:
    """Step through random targets from random, limit-touching starts; count bad outputs
    and the steps that moved the robot."""
    robot = controller.robot
    rng = np.random.default_rng(seed)
    bad = moved = 0
    q = robot.initial_q()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolverFailureWarning)
        for k in range(steps):
            if k % 100 == 0:  # A new start: every joint at a limit, in the middle, or random.
                pick = rng.integers(0, 3, robot.nq)
                q = np.choose(pick, [robot.lower, robot.upper,
                                     robot.lower + rng.uniform(0, 1, robot.nq) * (
                                         robot.upper - robot.lower)])
                q = np.where(np.isfinite(q), q, 0.0)
            q_next = controller.step(q, random_targets(robot, rng, k), DT)
            bad += int(not (np.all(np.isfinite(q_next)) and np.all(q_next >= robot.lower)
                            and np.all(q_next <= robot.upper)))
            moved += int(np.abs(q_next - q).max() > 1e-9)
            q = q_next
    return bad, moved


#: Measured over the 10,000 targets (seeds as below; 4.8 to 19 s a solver on this 2-core
#: machine), by solver and defaults: bad outputs / failed solves / projected solves /
#: how far raw solutions left the box:
#:   daqp 0 / 0 / 33 / 9.8e-7 (DAQP's primal tolerance, 1e-6, on the box rows)
#:   quadprog 0 / 0 / 0 / 7.9e-16
#:   proxqp 0 / 16-17 / 19-20 / 1.0e-9 (ProxQP's counts vary between runs)
#:   osqp 0 / 18 / 0 / 8.0e-10
#:   osqp at its library defaults 0 / 0-1 / 9906-9908 / 2.4e-3 to 1.1e-2 (the projection
#:   keeps it inside; its failures are answers more than MAX_PROJECTION outside the box,
#:   or not "solved"). At OSQP's loose 1e-3 the run is chaotic: rounding (numpy 1.26 or
#:   2.x, the order of a product) changes which of its steps fail. Over 16 runs, 8 sets of
#:   seeds with each numpy: 0 failed solves in 13, 1 in 3.
#: Every run moved the robot at all 10,000 steps. Failed solves allowed (measured + 40 %,
#: and 2 for OSQP's library defaults):
LIMIT_FAILURES = {("daqp", "ours"): 0, ("quadprog", "ours"): 0, ("proxqp", "ours"): 24,
                  ("osqp", "ours"): 25, ("osqp", "osqp library defaults"): 2}
#: Every installed solver with our defaults; OSQP also at its library defaults, which are
#: loose.
LIMIT_RUNS = [(solver, "ours") for solver in INSTALLED] + (
    [("osqp", "osqp library defaults")] if "osqp" in INSTALLED else [])


# A seeded sweep of 10,000 solves per solver (5-19 s each here): in CI's `long` stage, not
# the default run; every controller and solver also meets fuzzed readings there and in
# `qpretarget bench robust --quick --check` (limit violations fail it).
@pytest.mark.long
@pytest.mark.parametrize("solver, defaults", LIMIT_RUNS)
def test_no_limit_violation_over_10000_random_targets(solver: str, defaults: str,
                                                      load_robot) -> None:
    """Zero joint-limit violations and no NaN, for every solver, on 10,000 random targets:
    mostly qp-weighted on the 24-joint hand, then qp-hierarchy, then the arm with palm
    poses. With OSQP at its library defaults the raw solutions leave the box, and the
    projection is what keeps the output inside."""
    known = behaviour(solver)
    options = OSQP_LIBRARY_DEFAULTS if defaults != "ours" else None
    hand, arm = load_robot("shadow_hand"), load_robot("shadow_ur10")
    hand_hierarchy, arm_hierarchy = known.limit_hierarchy_steps
    arm_weighted = 300
    runs = [
        (WeightedQP(hand, solver=solver, solver_options=options),
         LIMIT_TARGETS - hand_hierarchy - arm_hierarchy - arm_weighted),
        (HierarchicalQP(hand, solver=solver, solver_options=options), hand_hierarchy),
        (WeightedQP(arm, solver=solver, solver_options=options, coupling="hard"),
         arm_weighted),
        (HierarchicalQP(arm, solver=solver, solver_options=options), arm_hierarchy),
    ]
    recorders = []
    for controller, _ in runs:
        recorders += replace_backends(controller, RecordingBackend,
                                      palm=controller.robot.has_arm)
    total = sum(steps for _, steps in runs)
    assert total == LIMIT_TARGETS
    outcomes = [limit_run(controller, steps, seed) for seed, (controller, steps)
                in enumerate(runs)]
    bad, moved = (sum(counts) for counts in zip(*outcomes, strict=True))
    stats = {key: sum(getattr(c.stats, key) for c, _ in runs)
             for key in ("failed_solves", "projected_solves", "clamped_steps")}
    excursion = max(recorder.excursion for recorder in recorders)
    print(f"{solver} ({defaults}): {total} targets, {bad} bad outputs, {moved} steps moved, "
          f"{stats}, raw solutions up to {excursion:.1e} outside the box")
    assert bad == 0
    # A controller that held q at every step would pass the check above: it must move,
    # and fail no more often than measured.
    assert moved >= 0.99 * LIMIT_TARGETS
    assert stats["failed_solves"] <= LIMIT_FAILURES[solver, defaults]
    assert sum(c.stats.steps for c, _ in runs) == LIMIT_TARGETS
    if defaults != "ours":
        assert stats["projected_solves"] > 0, "OSQP's raw solutions should leave the box"
        assert excursion > 1e-6


# --- the speed limit (issue 13: "max_velocity ignored" must fail a test) ----------------------
SPEED = 2.0  # rad/s: 0.02 rad per 10 ms step


def largest_joint_steps(controller: QPController, steps: int = 40) -> np.ndarray:
    """|q_next - q| per step and joint while chasing far, changing targets from home."""
    robot = controller.robot
    rng = np.random.default_rng(17)
    q = robot.initial_q()
    moves = []
    for k in range(steps):
        if k % 10 == 0:
            goal = robot.lower + rng.uniform(0.0, 1.0, robot.nq) * (robot.upper - robot.lower)
            points = robot.hand_frame_keypoints(goal)
            targets = (Targets(points, *palm_pose(robot, goal)) if robot.has_arm
                       else Targets(points))
        q_next = controller.step(q, targets, DT)
        moves.append(np.abs(q_next - q))
        q = q_next
    return np.array(moves)


@pytest.mark.parametrize("model", ["shadow_hand", "shadow_ur10"])
@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy", "mink-ik"])
def test_max_velocity_bounds_every_step_of_every_joint(name: str, model: str, load_robot) -> None:
    """With max_velocity = v every step moves each joint by at most v dt (+ 1e-12); without
    it the same targets move some joint by more (measured: up to 1.68 rad in a step on
    the hand, 2.5 on the arm), so the bound is not met by accident; with it the largest
    step is the bound (0.0200 rad). A per-joint limit binds per joint."""
    robot = load_robot(model)
    solver = exact_reference()
    free = largest_joint_steps(make_controller(name, robot, solver=solver))
    limited_controller = make_controller(name, robot, solver=solver, max_velocity=SPEED)
    limited = largest_joint_steps(limited_controller)
    print(f"{name} {model}: largest step {free.max():.3f} rad without the limit, "
          f"{limited.max():.4f} with it (bound {SPEED * DT})")
    assert free.max() > 3 * SPEED * DT
    assert limited.max() <= SPEED * DT + 1e-12
    assert limited.max() >= 0.99 * SPEED * DT  # the limit binds: it is what stopped it
    np.testing.assert_array_equal(limited_controller.max_velocity, SPEED)
    assert limited_controller.stats.failed_solves == 0
    # One speed per joint: the slow half of the joints at a fifth of the speed.
    per_joint = np.where(np.arange(robot.nq) % 2 == 0, SPEED, SPEED / 5)
    varied = largest_joint_steps(make_controller(name, robot, solver=solver,
                                                 max_velocity=per_joint))
    assert np.all(varied.max(axis=0) <= per_joint * DT + 1e-12)
    assert varied[:, 1::2].max() >= 0.99 * SPEED / 5 * DT


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy"])
def test_max_velocity_bounds_a_step_of_several_iterations(name: str, load_robot) -> None:
    robot = load_robot("shadow_hand")
    controller = make_controller(name, robot, solver=exact_reference(), max_velocity=SPEED,
                                 iterations=3)
    assert largest_joint_steps(controller).max() <= SPEED * DT + 1e-12


# --- failures: hold, count, warn, never NaN -------------------------------------------------------
class NotFound(QPBackend):
    name = "not-found"

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        return QPResult(None, False, status="injected failure")


class NanSolution(QPBackend):
    """Claims success with a NaN solution (found=True: not through ``_finish``)."""

    name = "nan"

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        return QPResult(np.full(c.shape, np.nan), True, 1, 0.0, "solved (NaN)")


class InfiniteSolution(QPBackend):
    """Claims success with an infinite solution."""

    name = "inf"

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        return QPResult(np.full(c.shape, np.inf), True, 1, 0.0, "solved (inf)")


class Raising(QPBackend):
    """A user back-end that breaks the contract and raises."""

    name = "raising"

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        raise RuntimeError("injected crash of a user back-end")


def raising_daqp() -> QPBackend:
    """DAQP whose library raises inside the solve (the back-end catches it)."""
    need("daqp")
    backend = make_backend("daqp")

    class Crashing:
        @staticmethod
        def solve(*args, **kwargs):
            raise RuntimeError("injected crash inside the solver")

    backend._daqp = Crashing()
    return backend


FAILING: dict[str, Callable[[], QPBackend]] = {
    "not found": NotFound, "NaN solution, found=True": NanSolution,
    "infinite solution, found=True": InfiniteSolution, "raises inside the solver": raising_daqp,
    "a user back-end raises": Raising,
}
#: Library defects these cases show, by (controller, failure); strict, so a fix is noticed.
FAILURE_BUGS: dict = {}


@pytest.mark.parametrize("iterations", [1, 2])
@pytest.mark.parametrize("failure", sorted(FAILING))
@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy"])
def test_a_failing_solver_holds_the_configuration(name: str, failure: str, iterations: int,
                                                  request: pytest.FixtureRequest,
                                                  load_robot) -> None:
    """Every level's back-end fails: the step holds q exactly, warns, and counts one failed
    solve per iteration (level 1's failure fails the whole iteration); nothing is clamped."""
    if (name, failure) in FAILURE_BUGS:
        request.applymarker(pytest.mark.xfail(reason=FAILURE_BUGS[name, failure],
                                              strict=True))
    robot = load_robot("shadow_hand")
    controller = make_controller(name, robot, iterations=iterations)
    replace_backends(controller, lambda _: FAILING[failure]())
    q = robot.initial_q()
    targets = Targets(robot.hand_frame_keypoints(np.clip(q + 0.3, robot.lower, robot.upper)))
    with pytest.warns(SolverFailureWarning, match="held"):
        q_next = controller.step(q, targets, DT)
    np.testing.assert_array_equal(q_next, q)
    assert controller.stats.failed_solves == iterations
    assert controller.stats.clamped_steps == 0 and controller.stats.steps == 1


@pytest.mark.parametrize("failure", ["not found", "NaN solution, found=True",
                                     "infinite solution, found=True"])
def test_a_failing_lower_level_keeps_level_1s_step(failure: str,
                                                   request: pytest.FixtureRequest,
                                                   load_robot) -> None:
    """Level 1 solves; the DIP and posture levels fail: the step is level 1's alone (the
    tips-only controller's), with two failed solves counted and a warning."""
    if ("lower level", failure) in FAILURE_BUGS:
        request.applymarker(pytest.mark.xfail(
            reason=FAILURE_BUGS["lower level", failure], strict=True))
    robot = load_robot("shadow_hand")
    solver = exact_reference()
    controller = HierarchicalQP(robot, solver=solver)
    tips_only = HierarchicalQP(robot, solver=solver, dip_cost=0.0, posture_cost=0.0)
    controller.solver_for(False).backends[1:] = [FAILING[failure](), FAILING[failure]()]
    q, targets = random_case(robot, np.random.default_rng(4))
    with pytest.warns(SolverFailureWarning, match="keeps the solution of the level above"):
        q_next = controller.step(q, targets, DT)
    np.testing.assert_allclose(q_next, tips_only.step(q, targets, DT), rtol=0, atol=1e-12)
    assert controller.stats.failed_solves == 2 and np.all(np.isfinite(q_next))


@pytest.mark.parametrize("solver", INSTALLED)
def test_an_impossible_hard_coupling_is_a_counted_failure(solver: str, load_robot) -> None:
    """J1 = J2 + 2 rad cannot hold within [0, pi/2]: every solver reports it (BEHAVIOUR),
    the step holds q, and mink-ik, through mink.NoSolutionFound, does the same."""
    known = behaviour(solver)
    robot = load_robot("shadow_hand")
    q = robot.initial_q()
    targets = Targets(robot.hand_frame_keypoints())
    for name in ("qp-weighted", "qp-hierarchy", "mink-ik"):
        controller = make_controller(name, robot, solver=solver, coupling="hard",
                                     coupling_law=LinearCouplingLaw(ratio=1.0, offset=2.0))
        with pytest.warns(SolverFailureWarning):
            q_next = controller.step(q, targets, DT)
        assert (controller.stats.failed_solves == 0) == known.infeasible_coupling_found
        np.testing.assert_array_equal(q_next, q)


def test_non_finite_targets_skip_the_step(load_robot) -> None:
    robot = load_robot("shadow_hand")
    controller = make_controller("qp-weighted", robot)
    points = robot.hand_frame_keypoints()
    points[TIP_INDICES["index"], 0] = np.nan
    q = robot.initial_q()
    np.testing.assert_array_equal(controller.step(q, Targets(points), DT), q)
    assert controller.stats.skipped_steps == 1 and controller.stats.failed_solves == 0
    with pytest.raises(InvalidParameter, match="NaN"):
        controller.step(np.full(robot.nq, np.nan), Targets(robot.hand_frame_keypoints()), DT)


def _step_targets(robot: RobotModel) -> Targets:
    points = robot.hand_frame_keypoints()
    if not robot.has_arm:
        return Targets(points)
    data = mujoco.MjData(robot.model)
    robot.forward(data, robot.initial_q())
    position, rotation = robot.hand_pose(data)
    return Targets(points, position, rotation)


def _spoiled(targets: Targets, where: str, value: float) -> Targets:
    points = targets.hand_points.copy()
    position = None if targets.palm_position is None else targets.palm_position.copy()
    rotation = None if targets.palm_rotation is None else targets.palm_rotation.copy()
    if where == "tip":
        points[TIP_INDICES["ring"], 2] = value
    elif where == "dip":
        points[DIP_INDICES["thumb"], 0] = value
    elif where == "palm position":
        position[1] = value
    else:
        rotation[2, 0] = value
    return Targets(points, position, rotation)


@pytest.mark.parametrize("model", ["shadow_hand", "shadow_ur10"])
@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy"])
def test_every_bad_input_is_caught_and_every_step_counted(name: str, model: str,
                                                          load_robot) -> None:
    """The step's one-test fast path hands every input it cannot take to the checks: a q
    or dt that is not right raises, a non-finite tracked target skips the step (q comes
    back as it was, no solve fails), on the fast path and the checked one alike (a list q
    takes the checked one). A good q in any form gives the same step, and each step
    that does not raise is counted once."""
    robot = load_robot(model)
    controller = make_controller(name, robot)
    q, good = robot.initial_q(), _step_targets(robot)
    single = q.astype(np.float32)
    counted = 0
    for forms in ((q, q.copy(), q.tolist()), (single.astype(np.float64), single)):
        reference = controller.step(forms[0], good, DT)
        for same in forms[1:]:
            controller.reset(q)
            np.testing.assert_array_equal(controller.step(same, good, DT), reference)
        controller.reset(q)
        counted += len(forms)
    bad_q = [np.append(q, 0.0), q[:, None], q[:-1]]
    for value in (np.nan, np.inf, -np.inf):
        spoiled = q.copy()
        spoiled[3] = value
        bad_q.append(spoiled)
    for bad in bad_q:
        with pytest.raises(InvalidParameter):
            controller.step(bad, good, DT)
    for dt in (0.0, -DT, np.inf, np.nan):
        with pytest.raises(InvalidParameter, match="dt"):
            controller.step(q, good, dt)
    places = ["tip", "dip"] + (["palm position", "palm rotation"] if robot.has_arm else [])
    for where in places:
        for value in (np.nan, np.inf, -np.inf):
            for form in (q, q.tolist()):
                skipped = controller.stats.skipped_steps
                out = controller.step(form, _spoiled(good, where, value), DT)
                np.testing.assert_array_equal(out, q)
                assert controller.stats.skipped_steps == skipped + 1, (where, value)
                counted += 1
    assert controller.stats.failed_solves == 0
    assert controller.stats.steps == counted


@pytest.mark.parametrize("point_frame", ["hand", "world"])
def test_the_target_frame_is_the_palm_or_its_home_pose(point_frame: str, load_robot) -> None:
    robot = load_robot("shadow_hand")
    controller = WeightedQP(robot, point_frame=point_frame)
    data = mujoco.MjData(robot.model)
    robot.forward(data, np.clip(robot.initial_q() + 0.3, robot.lower, robot.upper))
    expected = robot.hand_pose(data) if point_frame == "hand" else robot.home_hand_pose()
    for got, want in zip(controller.target_frame(data), expected, strict=True):
        np.testing.assert_allclose(got, want, atol=1e-15)


def test_hard_coupling_meets_its_law_in_one_step_whatever_the_task_gain(load_robot) -> None:
    """The hard coupling is imposed dead-beat (its own gain 1, not the tasks' gain): the
    law is linear in q, so one step from a configuration off it lands on it."""
    robot = load_robot("shadow_hand")
    controller = WeightedQP(robot, coupling="hard", gain=0.5)
    task = controller.coupling_task
    q = robot.initial_q()
    q[task.j2_qpos] = 0.6
    q[task.j1_qpos] = 0.5  # 0.1 rad off J1 = J2, within the limits either way
    configuration = mink.Configuration(robot.model, q)
    assert np.abs(task.compute_error(configuration)).max() > 0.05
    q_next = controller.step(q, Targets(robot.hand_frame_keypoints(q)), DT)
    configuration.update(q_next)
    assert np.abs(task.compute_error(configuration)).max() < 1e-9


def test_status_reports_each_point_task(load_robot) -> None:
    robot = load_robot("shadow_hand")
    controller = make_controller("qp-hierarchy", robot)
    # Before any step: no solve yet, and no target, so no task line.
    assert controller.status() == "qp-hierarchy with daqp: last solve 0 us ()"
    goal = robot.hand_frame_keypoints(np.clip(robot.initial_q() + 0.2, robot.lower,
                                              robot.upper))
    controller.step(robot.initial_q(), Targets(goal), DT)
    lines = controller.status().splitlines()
    assert len(lines) == 1 + 10
    assert lines[1].split()[:3] == ["level", "1", "thumb_tip"]
    assert lines[6].split()[:3] == ["level", "2", "thumb_ip"]
    controller.tip_tasks[0].set_cost(4.0)
    assert "cost 4" in controller.status().splitlines()[1]
    # The error in mm, of the configuration the last solve saw (the step's q: 1 iteration).
    tip = controller.tip_tasks[0]
    tip.set_target(tip.position(controller.configuration) + [0.002, 0.0, 0.0])
    assert controller.status().splitlines()[1].split()[3:5] == ["2.000", "mm"]


# --- workspaces are kept between control steps ------------------------------------------
WORKSPACE = {OsqpBackend: "_solver", ProxqpBackend: "_qp"}


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy"])
@pytest.mark.parametrize("solver", ["osqp", "proxqp"])
def test_solver_workspaces_live_across_control_steps(solver: str, name: str, load_robot) -> None:
    need(solver)
    robot = load_robot("shadow_hand")
    # In the hand frame the tip and DIP rows leave the posture level room (rank 22 < 24), so
    # all three levels solve; in the world frame the wrist columns make them span all 24
    # joints and the posture level is skipped.
    controller = make_controller(name, robot, solver=solver, point_frame="hand")
    trajectory = smooth_trajectory(robot, seed=0)
    # OSQP's back-end solves a problem with no bound active without OSQP (so OSQP never
    # prints "Polishing not needed"); targets beyond the hand's reach make the joint limits
    # bind, so that OSQP is called and set up (the hierarchy's: 5 % beyond, as 15 % made
    # its levels fail now and then, and a failed level is set up again).
    reach = {"qp-weighted": 1.3, "qp-hierarchy": 1.05}[name] if solver == "osqp" else 1.0

    def targets(t: float) -> Targets:
        return Targets(reach * robot.hand_frame_keypoints(trajectory(t)))

    q = trajectory(0.0)
    q = controller.step(q, targets(DT), DT)
    backends = solver_backends(controller)
    assert len(backends) == (3 if isinstance(controller, HierarchicalQP) else 1)
    assert all(type(b) in WORKSPACE for b in backends)
    workspaces = [getattr(b, WORKSPACE[type(b)]) for b in backends]
    # OSQP's levels with no bound active are solved without OSQP until one binds: their
    # workspace is set up then, and kept from there.
    lazy = solver == "osqp" and name == "qp-hierarchy"
    assert lazy or all(w is not None for w in workspaces)
    for k in range(2, 30):
        q = controller.step(q, targets(k * DT), DT)
        for index, backend in enumerate(backends):
            if workspaces[index] is None:
                workspaces[index] = getattr(backend, WORKSPACE[type(backend)])
        assert [getattr(b, WORKSPACE[type(b)]) for b in backends] == workspaces
    assert any(w is not None for w in workspaces)
    assert solver_backends(controller) == backends
    assert controller.stats.failed_solves == 0
    controller.reset(q)
    assert all(getattr(b, WORKSPACE[type(b)]) is None for b in backends)


# --- accuracy on reachable targets --------------------------------------------------------------
def smooth_trajectory(robot: RobotModel, seed: int, frequency: float = 0.2):
    """q(t) = clip(mid + A sin(w t + phi)): A up to a quarter of each range, w around
    2 pi frequency; it stays inside [lower + 25 %, upper - 25 %] of every range."""
    rng = np.random.default_rng(seed)
    span = robot.upper - robot.lower
    middle = 0.5 * (robot.lower + robot.upper)
    amplitude = 0.25 * span * rng.uniform(0.5, 1.0, robot.nq)
    omega = 2 * np.pi * frequency * rng.uniform(0.5, 1.5, robot.nq)
    phase = rng.uniform(0.0, 2 * np.pi, robot.nq)
    return lambda t: np.clip(middle + amplitude * np.sin(omega * t + phase), robot.lower,
                             robot.upper)


def track(controller: QPController, seconds: float, settle: float, seed: int = 0):
    """Track FK targets of a smooth trajectory at 100 Hz from q(0); errors [m] after
    ``settle`` seconds, (steps, 10) in TIP_AND_DIP_POINTS order."""
    robot = controller.robot
    trajectory = smooth_trajectory(robot, seed)
    times = np.arange(0.0, seconds, DT)
    span = robot.upper - robot.lower
    q = trajectory(0.0)
    errors = []
    for t in times:
        q_target = trajectory(t)
        # Reachable by construction, and no limit saturates the reference.
        assert np.all(q_target > robot.lower + 0.2 * span)
        assert np.all(q_target < robot.upper - 0.2 * span)
        goal = robot.hand_frame_keypoints(q_target)
        q = controller.step(q, Targets(goal), DT)
        errors.append(np.linalg.norm(controller.reached_points(q)[TEN] - goal[TEN], axis=1))
    return np.array(errors)[int(round(settle / DT)):]


#: What the accuracy targets (tips < 0.1 mm, all ten points < 0.5 mm) needed: two QP
#: iterations per 10 ms step, a trajectory of about 0.2 Hz, and for qp-weighted no posture
#: task. With the default posture_cost = 1e-3 the posture pulls the DIPs 3.2 mm off (their
#: weight 0.1 is only 25 times the posture's on the tip's null space); one iteration leaves
#: qp-hierarchy's DIPs 0.5-1 mm behind; at 0.5 Hz the thumb IP lags 0.75 mm.
ACCURACY_SETTINGS = {
    "qp-weighted": {"posture_cost": 0.0, "iterations": 2},
    "qp-hierarchy": {"iterations": 2},
}
#: Bounds [m] on the worst tip and worst of all ten points with those settings. Measured
#: (the same with every solver): qp-weighted 0.0014 / 0.149 mm, qp-hierarchy 0.0084 /
#: 0.330 mm (the former bounds: 0.1 / 0.5 mm for both).
ACCURACY_BOUNDS = {"qp-weighted": (5e-6, 3e-4), "qp-hierarchy": (3e-5, 4.5e-4)}
#: Bounds [m] on the worst tip with the default settings. Measured: qp-weighted
#: 0.0766 mm (its DIPs 3.24 mm, pulled by the posture), qp-hierarchy 0.0149 mm (DIPs
#: 0.469 mm).
DEFAULT_TIP_BOUND = {"qp-weighted": 1e-4, "qp-hierarchy": 5e-5}


@pytest.mark.parametrize("name", sorted(ACCURACY_SETTINGS))
@pytest.mark.parametrize("solver", INSTALLED)
def test_reachable_targets_are_met(solver: str, name: str, load_robot) -> None:
    behaviour(solver)
    robot = load_robot("shadow_hand")
    controller = make_controller(name, robot, solver=solver, **ACCURACY_SETTINGS[name])
    errors = track(controller, seconds=2.0, settle=0.2)
    tip, ten = errors[:, :5].max(), errors.max()
    print(f"{name} {solver}: tip {tip * 1e3:.4f} mm, all ten {ten * 1e3:.4f} mm")
    tip_bound, ten_bound = ACCURACY_BOUNDS[name]
    assert tip < tip_bound, f"fingertip error {tip * 1e3:.4f} mm"
    assert ten < ten_bound, f"tip/DIP error {ten * 1e3:.4f} mm"
    assert controller.stats.failed_solves == 0


@pytest.mark.parametrize("name", sorted(ACCURACY_SETTINGS))
def test_default_settings_meet_the_fingertip_target(name: str, load_robot) -> None:
    robot = load_robot("shadow_hand")
    controller = make_controller(name, robot, solver=exact_reference())
    errors = track(controller, seconds=2.0, settle=0.2)
    print(f"{name} defaults: tip {errors[:, :5].max() * 1e3:.4f} mm, DIPs "
          f"{errors[:, 5:].max() * 1e3:.4f} mm")
    assert errors[:, :5].max() < DEFAULT_TIP_BOUND[name]


# --- coupling -----------------------------------------------------------------------------
def coupling_residual(controller: QPController, steps: int = 300) -> float:
    """max |q_J1 - q_J2| from the coupled home over random reachable targets."""
    robot = controller.robot
    task = TendonCouplingTask(robot)
    rng = np.random.default_rng(7)
    q = robot.initial_q()
    assert np.abs(q[task.j1_qpos] - q[task.j2_qpos]).max() == 0.0  # coupled home
    worst = 0.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolverFailureWarning)
        for k in range(steps):
            if k % 3 == 0:
                goal = robot.lower + rng.uniform(0.0, 1.0, robot.nq) * (
                    robot.upper - robot.lower)
                targets = Targets(robot.hand_frame_keypoints(goal))
            q = controller.step(q, targets, DT)
            worst = max(worst, float(np.abs(q[task.j1_qpos] - q[task.j2_qpos]).max()))
    return worst


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy"])
@pytest.mark.parametrize("solver", INSTALLED)
def test_hard_coupling_holds(solver: str, name: str, load_robot) -> None:
    known = behaviour(solver)
    controller = make_controller(name, load_robot("shadow_hand"), solver=solver,
                                 coupling="hard")
    worst = coupling_residual(controller)
    print(f"{name} {solver}: |J1 - J2| <= {worst:.1e} rad, "
          f"{controller.stats.failed_solves} failed solves")
    assert worst <= 1e-6, f"|J1 - J2| reached {worst:.2e} rad"
    # A failed (lower) level keeps the level above, which meets the coupling.
    assert controller.stats.failed_solves <= known.coupling_failures[name]


def test_soft_coupling_stays_small_and_none_drifts(load_robot) -> None:
    robot = load_robot("shadow_hand")
    solver = exact_reference()
    soft = coupling_residual(make_controller("qp-weighted", robot, solver=solver,
                                             coupling="soft"))
    free = coupling_residual(make_controller("qp-weighted", robot, solver=solver))
    print(f"|J1 - J2|: soft {soft:.1e} rad, uncoupled {free:.2f} rad")
    assert soft <= 2e-3  # measured 6.7e-4 rad (the former bound: 5e-3)
    assert free > 0.5  # measured 1.49 rad: the test can fail


# --- collision avoidance ----------------------------------------------------------------------
#: How far below the margin the closest pair may come, per point frame [m]. The limit is
#: linearised per step; the world frame's first steps also swing the wrist, so its
#: transient dips deeper. Measured (daqp and quadprog): hand 1.998 mm, world 1.908 mm,
#: margin 2 mm (the former tolerances: 0.1 and 0.25 mm).
COLLISION_TOLERANCE = {"hand": 2e-5, "world": 1.5e-4}


@pytest.mark.parametrize("frame", sorted(COLLISION_TOLERANCE))
@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_closest_fingertips_driven_together_keep_the_margin(solver: str, frame: str,
                                                            load_robot) -> None:
    """The controllers' ``collision=True`` (the limit itself is tested in test_limits.py)."""
    need(solver)
    robot = load_robot("shadow_hand")
    home = robot.hand_frame_keypoints()
    first, second = min(itertools.combinations(FINGERS, 2), key=lambda pair: np.linalg.norm(
        home[TIP_INDICES[pair[0]]] - home[TIP_INDICES[pair[1]]]))
    points = home.copy()
    points[[TIP_INDICES[first], TIP_INDICES[second]]] = 0.5 * (
        home[TIP_INDICES[first]] + home[TIP_INDICES[second]])
    pairs = FingerCollisionLimit(robot).geom_id_pairs

    def closest(collision: bool) -> float:
        controller = make_controller("qp-weighted", robot, solver=solver, collision=collision,
                                     point_frame=frame)
        assert any(isinstance(limit, FingerCollisionLimit)
                   for limit in controller.limits) == collision
        data, fromto = mujoco.MjData(robot.model), np.zeros(6)
        q, distance = robot.initial_q(), np.inf
        for _ in range(200):
            q = controller.step(q, Targets(points), DT)
            robot.forward(data, q)
            distance = min(distance, min(mujoco.mj_geomDistance(
                robot.model, data, a, b, 0.05, fromto) for a, b in pairs))
        return distance

    margin = 0.002  # FingerCollisionLimit's default
    kept = closest(True)
    print(f"{first}-{second} {frame}: closest {kept * 1e3:.3f} mm with collision=True")
    assert kept >= margin - COLLISION_TOLERANCE[frame]
    assert closest(False) < margin, "without the limit the fingers must come closer"


# --- point frames: hand (the palm as it is) or world (the palm's home pose) -----------------
def test_point_frame_is_hand_by_default_and_world_only_without_an_arm(load_robot) -> None:
    assert make_controller("qp-weighted", load_robot("shadow_hand")).point_frame == "hand"
    assert make_controller("qp-hierarchy", load_robot("shadow_ur10")).point_frame == "hand"
    assert make_controller("clik-single", load_robot("shadow_hand")).point_frame == "hand"
    assert make_controller("mink-ik", load_robot("shadow_hand"),
                           point_frame="world").point_frame == "world"
    with pytest.raises(InvalidParameter, match="has an arm"):
        make_controller("qp-weighted", load_robot("shadow_ur10"), point_frame="world")
    with pytest.raises(InvalidParameter, match="point_frame must be one of"):
        make_controller("qp-weighted", load_robot("shadow_hand"), point_frame="palm")
    world = make_controller("qp-weighted", load_robot("shadow_hand"), point_frame="world")
    assert all(task.frame == "world" for task in world.point_tasks)


def wrist_needed_case(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """A goal whose fingertips, seen from the palm's home pose, need the wrist turned: the
    points are the goal's keypoints in the home frame, with the wrist 0.3 rad off home."""
    goal = robot.initial_q()
    goal[robot.arm_dofs] += np.array([0.3, -0.3])[: len(robot.arm_dofs)]
    goal = np.clip(goal, robot.lower, robot.upper)
    return goal, robot.home_frame_keypoints(goal)


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy", "mink-ik"])
def test_world_frame_turns_the_wrist_for_the_fingertips(name: str, load_robot) -> None:
    robot = load_robot("shadow_hand")
    goal, points = wrist_needed_case(robot)
    errors = {}
    for frame in ("hand", "world"):
        controller = make_controller(name, robot, solver=exact_reference(), point_frame=frame,
                                     posture_cost=0.0)
        q = robot.initial_q()
        for _ in range(30):
            q = controller.step(q, Targets(points), DT)
        errors[frame] = np.linalg.norm(controller.reached_points(q)[TIPS] - points[TIPS],
                                       axis=1).max()
        wrist_moved = np.abs(q[robot.arm_dofs] - robot.initial_q()[robot.arm_dofs]).max()
        assert (wrist_moved > 0.05) == (frame == "world")
    print(f"{name}: worst tip error hand frame {errors['hand'] * 1e3:.2f} mm, world frame "
          f"{errors['world'] * 1e3:.4f} mm")
    assert errors["world"] < 1e-4
    assert errors["hand"] > 5e-3  # fingers alone cannot make up for a wrist 0.3 rad off


def test_world_frame_targets_sit_at_the_home_palm_pose(load_robot) -> None:
    robot = load_robot("shadow_hand")
    controller = make_controller("qp-weighted", robot, point_frame="world")
    goal, points = wrist_needed_case(robot)
    position, rotation = robot.home_hand_pose()
    controller.set_task_targets(Targets(points))
    for task in controller.tip_tasks:
        np.testing.assert_allclose(task.target, position + rotation @ points[task.keypoint])
    data = mujoco.MjData(robot.model)
    robot.forward(data, goal)
    frame_position, frame_rotation = controller.target_frame(data)
    np.testing.assert_array_equal(frame_position, position)
    np.testing.assert_array_equal(frame_rotation, rotation)
    # Where the palm is at home, both frames give the same keypoints.
    np.testing.assert_allclose(controller.reached_points(robot.initial_q()),
                               robot.hand_frame_keypoints(), atol=1e-12)


# --- qp-hierarchy in a real-time loop (issue 10, case 8) -------------------------------------
@pytest.mark.parametrize("solver", INSTALLED)
def test_qp_hierarchy_says_at_construction_when_its_solver_misses_a_control_period(
        solver: str, load_robot) -> None:
    from qpretarget.control.hierarchy import MEASURED_ON_THE_REAL_STREAM, REAL_TIME_SOLVERS
    from qpretarget.exceptions import IterativeSolverDeadlineWarning

    robot = load_robot("shadow_hand")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        make_controller("qp-hierarchy", robot, solver=solver)
        make_controller("qp-weighted", robot, solver=solver)  # one QP a step: no warning
    deadline = [w for w in caught if issubclass(w.category, IterativeSolverDeadlineWarning)]
    if solver in REAL_TIME_SOLVERS:
        assert deadline == []
        return
    assert len(deadline) == 1
    message = str(deadline[0].message)
    assert "--solver daqp" in message and "real-time" in message
    if solver in MEASURED_ON_THE_REAL_STREAM:
        assert "99th percentile" in message and "failed" in message
