"""The QP controllers: mink's QP, the strict hierarchy, joint limits for every solver, safety.

Solver-parametrised tests run over every solver of :data:`ALL_KNOWN` that qpsolvers finds
and skip the others with the reason. What each solver achieves on this library's QPs is
written down once, in :data:`BEHAVIOUR` (measured with the seeds used here), rather than in
ad hoc ifs.
"""

from __future__ import annotations

import functools
import itertools
import warnings
from dataclasses import dataclass

import mink
import mujoco
import numpy as np
import pytest
import qpsolvers
from scipy.spatial.transform import Rotation

from qpretarget.control import make_controller
from qpretarget.control.qp import (
    HierarchicalQP,
    QPController,
    SolverFailureWarning,
    WeightedQP,
    solve_mink_step,
)
from qpretarget.control.solvers import (
    DaqpBackend,
    OsqpBackend,
    ProxqpBackend,
    QPBackend,
    QPResult,
)
from qpretarget.exceptions import InvalidParameter, SolverNotInstalled
from qpretarget.keypoints import DIP_INDICES, FINGERS, TIP_AND_DIP_POINTS, TIP_INDICES, TIP_POINTS
from qpretarget.models import RobotModel, load_model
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
    # qpsolvers' OSQP call, in mink-ik and solve_mink_step (ours passes raise_error).
    pytest.mark.filterwarnings("ignore:The default value of raise_error"),
]

#: Solvers these tests know; absent ones are skipped with a reason.
ALL_KNOWN = ("clarabel", "daqp", "osqp", "piqp", "proxqp", "quadprog")
INSTALLED = sorted(set(qpsolvers.available_solvers) & set(ALL_KNOWN))
#: Exact (active-set) solvers, used for the reference solutions.
EXACT = [name for name in ("quadprog", "daqp") if name in INSTALLED]
DT = 0.01
TIPS = list(TIP_POINTS)
TEN = list(TIP_AND_DIP_POINTS)
DIPS = [DIP_INDICES[f] for f in FINGERS]

#: The problems of the mink comparison: model and coupling (ur10 cases carry a palm pose).
PROBLEMS = {
    # model, coupling, point_frame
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
        step_failures: Failed solves allowed among those 20 cases.
        hierarchy_rtol: Bound on the change of the level-1 residual when lower levels
            change, relative to the level-1 error (measured over 60 cases).
        limit_hierarchy_steps: How many of the 10,000 random targets of the limit test go
            to ``qp-hierarchy`` on the hand and on the arm (the rest to ``qp-weighted``):
            OSQP's hierarchy levels run to the iteration limit on far targets (12 ms a
            step on the hand, 30 ms on the arm), so it gets fewer.
        infeasible_coupling_found: What the solver reports for a hard coupling that the
            joint limits make impossible.
    """

    exact: bool
    step_rtol: dict[str, float]
    step_failures: int
    hierarchy_rtol: float
    limit_hierarchy_steps: tuple[int, int]
    infeasible_coupling_found: bool = False


BEHAVIOUR: dict[str, Behaviour] = {
    # Measured here: <= 1.4e-10 on every problem; hierarchy <= 3.8e-10.
    "daqp": Behaviour(True, dict.fromkeys(PROBLEMS, 1e-6), 0, 1e-7, (2000, 300)),
    "quadprog": Behaviour(True, dict.fromkeys(PROBLEMS, 1e-6), 0, 1e-7, (2000, 300)),
    # Our defaults (eps 1e-10, polishing with 50 refinement steps). On these 20 cases
    # per problem: <= 2.6e-10, up to three failed solves (hand-soft one, world-hand-soft
    # three: the world frame gives the wrist columns); hierarchy 4.1e-9. Over 100
    # cases per problem: hand 7.7e-7, hand-hard 2e-12, hand-soft 2.2e-4, ur10 8e-5,
    # ur10-hard one failed solve, ur10-soft 3.3e-4. So OSQP does not hold 1e-6 once the
    # soft coupling (cost 1 on rad) or the arm widen H's spectrum; the bounds say so.
    "osqp": Behaviour(False, {"hand": 1e-6, "world-hand": 1e-6, "hand-hard": 1e-6,
                              "hand-soft": 1e-3, "world-hand-soft": 1e-3,
                              "ur10": 1e-3, "ur10-hard": 1e-3, "ur10-soft": 1e-3}, 3,
                      1e-7, (150, 50)),
    # Our defaults (eps_abs 1e-9). Here: hand 9e-6, hand-hard 2e-6, the others 2e-3
    # (4e-3 over 100 cases): ProxQP does not hold 1e-6. Hierarchy 2.5e-9.
    "proxqp": Behaviour(False, dict.fromkeys(PROBLEMS, 1e-2), 0, 1e-7, (500, 150)),
}


def behaviour(solver: str) -> Behaviour:
    if solver not in INSTALLED:
        pytest.skip(f"QP solver {solver} is not installed (qpsolvers finds: "
                    f"{', '.join(qpsolvers.available_solvers) or 'none'}); "
                    f"pip install qpsolvers[{solver}]")
    if solver not in BEHAVIOUR:
        pytest.skip(f"{solver}'s behaviour on these QPs has not been measured; add it to "
                    "BEHAVIOUR")
    return BEHAVIOUR[solver]


def exact_reference() -> str:
    if not EXACT:
        pytest.skip("needs an exact QP solver for the reference (quadprog or daqp)")
    return EXACT[0]


@functools.cache
def robot_named(name: str) -> RobotModel:
    return load_model(name)


# --- problem generators -------------------------------------------------------------------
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


def quiet_step(controller: QPController, q: np.ndarray, targets: Targets) -> np.ndarray:
    """One QP iteration at q (the kinematics updated first), failures not warned."""
    controller.configuration.update(q)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SolverFailureWarning)
        return controller.solve_step(targets, q, DT).copy()


# --- every controller, every solver -----------------------------------------------------------
@pytest.mark.parametrize("persistent", [True, False])
@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy", "mink-ik"])
@pytest.mark.parametrize("solver", sorted(qpsolvers.available_solvers))
def test_every_controller_takes_every_installed_solver(solver: str, name: str,
                                                       persistent: bool) -> None:
    robot = robot_named("shadow_hand")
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
    assert controller.stats["failed_solves"] == 0


def test_unknown_solver_is_refused_with_the_installed_ones() -> None:
    with pytest.raises(SolverNotInstalled, match="pip install"):
        make_controller("qp-weighted", robot_named("shadow_hand"), solver="nope")


# --- qp-weighted is mink's QP -----------------------------------------------------------------
@pytest.mark.parametrize("problem", sorted(PROBLEMS))
@pytest.mark.parametrize("solver", ALL_KNOWN)
def test_weighted_equals_mink_solve_ik(solver: str, problem: str) -> None:
    """Δq of qp-weighted equals mink.solve_ik on controller.mink_problem(targets).

    The reference is solve_mink_step with the same solver for exact solvers, and with an
    exact solver otherwise (qpsolvers' own OSQP/ProxQP tolerances are coarser than ours).
    """
    known = behaviour(solver)
    reference_solver = solver if known.exact else exact_reference()
    model, coupling, frame = PROBLEMS[problem]
    robot = robot_named(model)
    controller = WeightedQP(robot, solver=solver, coupling=coupling, point_frame=frame)
    rng = np.random.default_rng(sorted(PROBLEMS).index(problem))
    errors, failures = [], 0
    for _ in range(20):
        q, targets = random_case(robot, rng)
        failed = controller.stats["failed_solves"]
        ours = quiet_step(controller, q, targets)
        if controller.stats["failed_solves"] > failed:
            failures += 1
            np.testing.assert_array_equal(ours, 0.0)  # A failed solve moves nothing.
            continue
        reference = solve_mink_step(controller, q, targets, DT, solver=reference_solver)
        errors.append(np.abs(ours - reference).max() / np.abs(reference).max())
    worst = max(errors)
    print(f"{solver} {problem}: max |dq - dq_mink| / max |dq_mink| = {worst:.1e}, "
          f"{failures} failed solves")
    assert failures <= known.step_failures
    assert worst <= known.step_rtol[problem], f"measured {worst:.2e}"


def test_mink_problem_lists_the_tasks_of_the_qp() -> None:
    robot = robot_named("shadow_ur10")
    q, targets = random_case(robot, np.random.default_rng(3))
    hard = WeightedQP(robot, coupling="hard")
    tasks, limits, constraints = hard.mink_problem(targets)
    assert len(tasks) == 5 + 5 + 1 + 1 and hard.palm_task in tasks
    assert constraints == [hard.coupling_task]
    assert isinstance(limits[0], mink.ConfigurationLimit)
    soft = WeightedQP(robot, coupling="soft", dip_cost=0.0, posture_cost=0.0)
    tasks, _, constraints = soft.mink_problem(Targets(targets.hand_points))
    assert len(tasks) == 5 + 1 and soft.coupling_task in tasks and constraints == []


@pytest.mark.parametrize("solver", EXACT or ["daqp"])
@pytest.mark.parametrize("model, coupling, frame", [("shadow_hand", None, "hand"),
                                                    ("shadow_hand", None, "world"),
                                                    ("shadow_hand", "hard", "hand"),
                                                    ("shadow_ur10", None, "hand")])
def test_mink_ik_gives_the_weighted_trajectory(solver: str, model: str,
                                               coupling: str | None, frame: str) -> None:
    """50 closed-loop steps of mink-ik and qp-weighted: the same trajectory to 1e-6.

    Each runs on its own output. Differences are relative to the largest step and to the
    largest excursion from the start (near convergence the steps shrink to rounding).
    """
    behaviour(solver)
    robot = robot_named(model)
    weighted = make_controller("qp-weighted", robot, solver=solver, coupling=coupling,
                               point_frame=frame)
    reference = make_controller("mink-ik", robot, solver=solver, coupling=coupling,
                                point_frame=frame)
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
    assert excursion > 0.05 and reference.stats["failed_solves"] == 0
    assert step_difference <= 1e-6 * largest_step, f"{step_difference / largest_step:.2e}"
    assert np.abs(ours - theirs).max() <= 1e-6 * excursion


# --- qp-hierarchy: the strict priority -------------------------------------------------------
def _stack(parts: list[np.ndarray]) -> float:
    return float(np.linalg.norm(np.concatenate(parts)))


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


def task_target(robot: RobotModel, task: FingertipTask, targets: Targets) -> np.ndarray:
    """The task's target from hand-frame targets: as given, or (world task) placed at the
    palm's home pose, as a controller with point_frame="world" does."""
    point = targets.hand_points[task.keypoint]
    if task.frame == "world":
        position, rotation = robot.home_hand_pose()
        return position + rotation @ point
    return point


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


@pytest.mark.parametrize("model, count, frame", [("shadow_hand", 60, "hand"),
                                                ("shadow_hand", 60, "world"),
                                                ("shadow_ur10", 15, "hand")])
@pytest.mark.parametrize("solver", ALL_KNOWN)
def test_lower_levels_never_change_the_level_1_residual(solver: str, model: str,
                                                        count: int, frame: str) -> None:
    """The defining property of qp-hierarchy, on a seeded sweep.

    For random q and targets, one iteration is solved; then the lower levels change (other
    DIP targets, another posture target, another DIP cost, DIPs removed, posture removed)
    and the level-1 residual ||W1 (J1 dq + alpha e1)|| (tips, + palm on the arm), computed
    independently from the tasks, stays the same to hierarchy_rtol of ||W1 alpha e1||.
    """
    known = behaviour(solver)
    robot = robot_named(model)
    base = HierarchicalQP(robot, solver=solver, point_frame=frame)
    variants = {name: HierarchicalQP(robot, solver=solver, point_frame=frame, **params)
                for name, params in VARIANTS.items()}
    worst, worst_case = 0.0, ""
    for index, (q, targets, rng) in enumerate(hierarchy_cases(robot, count, seed=11)):
        tasks = level1_tasks(robot, targets.has_palm_pose, frame)
        reference, scale = level_residual(robot, tasks, q, targets, quiet_step(base, q, targets))
        residuals = {name: level_residual(robot, tasks, q, targets,
                                          quiet_step(controller, q, targets))[0]
                     for name, controller in variants.items()}
        moved = targets.hand_points.copy()
        moved[DIPS] += rng.normal(0.0, 0.02, (len(DIPS), 3))
        other = Targets(moved, targets.palm_position, targets.palm_rotation)
        residuals["other DIP targets"] = level_residual(
            robot, tasks, q, targets, quiet_step(base, q, other))[0]
        posture = base.posture_target
        base.posture_target = robot.lower + rng.uniform(0.0, 1.0, robot.nq) * (
            robot.upper - robot.lower)
        residuals["other posture target"] = level_residual(
            robot, tasks, q, targets, quiet_step(base, q, targets))[0]
        base.posture_target = posture
        for name, residual in residuals.items():
            change = abs(residual - reference) / scale
            if change > worst:
                worst, worst_case = change, f"case {index}, {name}"
    print(f"{solver} {model}: worst level-1 residual change {worst:.1e} ({worst_case})")
    assert worst <= known.hierarchy_rtol, f"{worst:.2e} at {worst_case}"


@pytest.mark.parametrize("frame", ["hand", "world"])
@pytest.mark.parametrize("solver", EXACT or ["daqp"])
def test_level_1_is_optimal_and_dips_improve_on_tips_only(solver: str, frame: str) -> None:
    """Level 1 reaches the optimum of the tip task alone (computed with qpsolvers from the
    independent Jacobians, with the controller's step damping); within it, the DIP residual
    is never above the tip-only solution's and is lower in most cases."""
    behaviour(solver)
    robot = robot_named("shadow_hand")
    hierarchy = HierarchicalQP(robot, solver=solver, point_frame=frame)
    tips_only = HierarchicalQP(robot, solver=solver, dip_cost=0.0, posture_cost=0.0,
                               point_frame=frame)
    tips = level1_tasks(robot, palm=False, frame=frame)
    dips = [DipTask(robot, finger, cost=0.1, frame=frame) for finger in FINGERS]
    lowered = 0
    cases = list(hierarchy_cases(robot, 30, seed=12))
    for q, targets, _ in cases:
        dq = quiet_step(hierarchy, q, targets)
        dq_tips = quiet_step(tips_only, q, targets)
        tip_residual, tip_scale = level_residual(robot, tips, q, targets, dq)
        # The independent optimum of level 1 alone, box bounds as the controller's.
        configuration = mink.Configuration(robot.model, q)
        for task in tips:
            task.set_target(task_target(robot, task, targets))
        J = np.vstack([task.compute_jacobian(configuration) for task in tips])
        e = np.concatenate([task.compute_error(configuration) for task in tips])
        # Level 1's damping: the step damping plus LM's share of the squared tip error.
        mu = hierarchy.damping + hierarchy.lm_damping * float(e @ e)
        H = J.T @ J + mu * np.eye(robot.nq)
        scale = 1.0 / np.abs(H).max()
        optimum = qpsolvers.solve_qp(scale * H, scale * (J.T @ e), lb=0.95 * (robot.lower - q),
                                     ub=0.95 * (robot.upper - q), solver=solver)
        best = float(np.linalg.norm(J @ optimum + e))
        # The same damped problem as level 1's: the controller may not be worse than it.
        assert tip_residual <= best + 1e-7 * tip_scale
        dip_residual, dip_scale = level_residual(robot, dips, q, targets, dq)
        dip_tips_only, _ = level_residual(robot, dips, q, targets, dq_tips)
        assert dip_residual <= dip_tips_only + 1e-9 * dip_scale
        lowered += dip_residual < 0.99 * dip_tips_only
    assert lowered >= 0.8 * len(cases), f"DIP residual lowered in {lowered}/{len(cases)}"


@pytest.mark.parametrize("solver", EXACT or ["daqp"])
def test_weighted_qp_has_no_strict_priority(solver: str) -> None:
    """The same check fails for qp-weighted: its tip residual moves with the DIP targets,
    so the hierarchy test above can fail."""
    behaviour(solver)
    robot = robot_named("shadow_hand")
    weighted = WeightedQP(robot, solver=solver)
    tips = level1_tasks(robot, palm=False)
    changed, cases = 0, list(hierarchy_cases(robot, 30, seed=11))
    for q, targets, rng in cases:
        reference, scale = level_residual(robot, tips, q, targets,
                                          quiet_step(weighted, q, targets))
        moved = targets.hand_points.copy()
        moved[DIPS] += rng.normal(0.0, 0.02, (len(DIPS), 3))
        residual = level_residual(robot, tips, q, targets,
                                  quiet_step(weighted, q, Targets(moved)))[0]
        changed += abs(residual - reference) > 1e-4 * scale
    assert changed >= 0.5 * len(cases), f"tip residual changed in {changed}/{len(cases)}"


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


@functools.cache
def reachable_pool(name: str, size: int = 200) -> tuple[np.ndarray, np.ndarray]:
    """The home keypoints and ``size`` keypoint sets of random in-range configurations."""
    robot = robot_named(name)
    rng = np.random.default_rng(99)
    span = robot.upper - robot.lower
    data = mujoco.MjData(robot.model)
    pool = []
    for _ in range(size):
        robot.forward(data, robot.lower + rng.uniform(0.0, 1.0, robot.nq) * span)
        position, rotation = robot.hand_pose(data)
        pool.append((robot.keypoint_positions(data) - position) @ rotation)
    return robot.hand_frame_keypoints(), np.array(pool)


def random_targets(robot: RobotModel, rng: np.random.Generator, k: int) -> Targets:
    """Reachable, near, inside a 0.6 m box, and metres away, in turn; random palm poses."""
    home, pool = reachable_pool(robot.name)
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


def limit_run(controller: QPController, steps: int, seed: int) -> int:
    """Step through random targets from random, limit-touching starts; count bad outputs."""
    robot = controller.robot
    rng = np.random.default_rng(seed)
    bad = 0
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
            q = controller.step(q, random_targets(robot, rng, k), DT)
            bad += int(not (np.all(np.isfinite(q)) and np.all(q >= robot.lower)
                            and np.all(q <= robot.upper)))
    return bad


@pytest.mark.parametrize("defaults", ["ours", "library"])
@pytest.mark.parametrize("solver", ALL_KNOWN)
def test_no_limit_violation_over_10000_random_targets(solver: str, defaults: str) -> None:
    """Zero joint-limit violations and no NaN, for every solver, on 10,000 random targets:
    mostly qp-weighted on the 24-joint hand, then qp-hierarchy, then the arm with palm
    poses. With OSQP at its library defaults the raw solutions leave the box, and the
    projection is what keeps the output inside."""
    known = behaviour(solver)
    if defaults == "library" and solver != "osqp":
        pytest.skip("library defaults are tested for OSQP, whose defaults are loose")
    options = OSQP_LIBRARY_DEFAULTS if defaults == "library" else None
    hand, arm = robot_named("shadow_hand"), robot_named("shadow_ur10")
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
        controller.backend = RecordingBackend(controller.backend)
        recorders.append(controller.backend)
        if isinstance(controller, HierarchicalQP):  # levels 2 and 3 have back-ends too
            controller.level_backends = [RecordingBackend(controller.level_backend(level))
                                         for level in (1, 2)]
            recorders += controller.level_backends
    total = sum(steps for _, steps in runs)
    assert total == LIMIT_TARGETS
    bad = sum(limit_run(controller, steps, seed) for seed, (controller, steps)
              in enumerate(runs))
    stats = {key: sum(c.stats[key] for c, _ in runs)
             for key in ("failed_solves", "projected_solves", "clamped_steps")}
    excursion = max(recorder.excursion for recorder in recorders)
    print(f"{solver} ({defaults} defaults): {total} targets, {bad} bad outputs, {stats}, "
          f"raw solutions up to {excursion:.1e} outside the box")
    assert bad == 0
    if defaults == "library":
        assert stats["projected_solves"] > 0, "OSQP's raw solutions should leave the box"
        assert excursion > 1e-6


# --- failures: hold, count, warn, never NaN -------------------------------------------------------
class NotFound(QPBackend):
    name = "not-found"

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        return QPResult(None, False, status="injected failure")


class NanSolution(QPBackend):
    name = "nan"

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        return self._finish(np.full(c.shape, np.nan), True, 1, 0.0, "solved (NaN)")


def raising_daqp() -> QPBackend:
    if "daqp" not in INSTALLED:
        pytest.skip("daqp is not installed")
    backend = DaqpBackend()

    class Crashing:
        @staticmethod
        def solve(*args, **kwargs):
            raise RuntimeError("injected crash inside the solver")

    backend._daqp = Crashing()
    return backend


FAILING = {"not found": NotFound, "NaN solution": NanSolution, "raises inside": raising_daqp}


@pytest.mark.parametrize("iterations", [1, 2])
@pytest.mark.parametrize("failure", sorted(FAILING))
@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy"])
def test_a_failing_solver_holds_the_configuration(name: str, failure: str,
                                                  iterations: int) -> None:
    robot = robot_named("shadow_hand")
    controller = make_controller(name, robot, iterations=iterations)
    backend = FAILING[failure]()
    controller.backend = backend
    if isinstance(controller, HierarchicalQP):
        controller.level_backends = [backend, backend]
    q = robot.initial_q()
    targets = Targets(robot.hand_frame_keypoints(np.clip(q + 0.3, robot.lower, robot.upper)))
    with pytest.warns(SolverFailureWarning, match="held"):
        q_next = controller.step(q, targets, DT)
    np.testing.assert_array_equal(q_next, q)
    levels = 3 if isinstance(controller, HierarchicalQP) else 1
    assert controller.stats["failed_solves"] == iterations * levels
    assert controller.stats["clamped_steps"] == 0


@pytest.mark.parametrize("solver", ALL_KNOWN)
def test_an_impossible_hard_coupling_is_a_counted_failure(solver: str) -> None:
    """J1 = J2 + 2 rad cannot hold within [0, pi/2]: every solver reports it (BEHAVIOUR),
    the step holds q, and mink-ik, through mink.NoSolutionFound, does the same."""
    known = behaviour(solver)
    robot = robot_named("shadow_hand")
    q = robot.initial_q()
    targets = Targets(robot.hand_frame_keypoints())
    for name in ("qp-weighted", "qp-hierarchy", "mink-ik"):
        controller = make_controller(name, robot, solver=solver, coupling="hard",
                                     coupling_law=LinearCouplingLaw(ratio=1.0, offset=2.0))
        with pytest.warns(SolverFailureWarning):
            q_next = controller.step(q, targets, DT)
        assert (controller.stats["failed_solves"] == 0) == known.infeasible_coupling_found
        np.testing.assert_array_equal(q_next, q)


def test_non_finite_targets_skip_the_step() -> None:
    robot = robot_named("shadow_hand")
    controller = make_controller("qp-weighted", robot)
    points = robot.hand_frame_keypoints()
    points[TIP_INDICES["index"], 0] = np.nan
    q = robot.initial_q()
    np.testing.assert_array_equal(controller.step(q, Targets(points), DT), q)
    assert controller.stats["skipped_steps"] == 1 and controller.stats["failed_solves"] == 0


# --- workspaces are kept between control steps ------------------------------------------
def _workspace(backend: QPBackend):
    return backend._solver if isinstance(backend, OsqpBackend) else backend._qp


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy"])
@pytest.mark.parametrize("solver", ["osqp", "proxqp"])
def test_solver_workspaces_live_across_control_steps(solver: str, name: str) -> None:
    behaviour(solver)
    robot = robot_named("shadow_hand")
    # In the hand frame the tip and DIP rows leave the posture level room (rank 22 < 24), so
    # all three levels solve; in the world frame the wrist columns make them span all 24
    # joints and the posture level is skipped.
    controller = make_controller(name, robot, solver=solver, point_frame="hand")
    trajectory = smooth_trajectory(robot, seed=0)
    q = trajectory(0.0)
    q = controller.step(q, Targets(robot.hand_frame_keypoints(trajectory(DT))), DT)
    backends = [controller.backend]
    if isinstance(controller, HierarchicalQP):
        backends += controller.level_backends
        assert len(backends) == 3
    assert all(isinstance(b, (OsqpBackend, ProxqpBackend)) for b in backends)
    workspaces = [_workspace(b) for b in backends]
    assert all(w is not None for w in workspaces)
    for k in range(2, 30):
        q = controller.step(q, Targets(robot.hand_frame_keypoints(trajectory(k * DT))), DT)
    assert [_workspace(b) for b in backends] == workspaces
    assert controller.stats["failed_solves"] == 0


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


@pytest.mark.parametrize("name", sorted(ACCURACY_SETTINGS))
@pytest.mark.parametrize("solver", ALL_KNOWN)
def test_reachable_targets_are_met(solver: str, name: str) -> None:
    behaviour(solver)
    robot = robot_named("shadow_hand")
    controller = make_controller(name, robot, solver=solver, **ACCURACY_SETTINGS[name])
    errors = track(controller, seconds=2.0, settle=0.2)
    tip, ten = errors[:, :5].max(), errors.max()
    print(f"{name} {solver}: tip {tip * 1e3:.4f} mm, all ten {ten * 1e3:.4f} mm")
    assert tip < 1e-4, f"fingertip error {tip * 1e3:.4f} mm"
    assert ten < 5e-4, f"tip/DIP error {ten * 1e3:.4f} mm"
    assert controller.stats["failed_solves"] == 0


@pytest.mark.parametrize("name", sorted(ACCURACY_SETTINGS))
def test_default_settings_meet_the_fingertip_target(name: str) -> None:
    robot = robot_named("shadow_hand")
    controller = make_controller(name, robot, solver=exact_reference())
    errors = track(controller, seconds=2.0, settle=0.2)
    print(f"{name} defaults: tip {errors[:, :5].max() * 1e3:.4f} mm, DIPs "
          f"{errors[:, 5:].max() * 1e3:.4f} mm")
    assert errors[:, :5].max() < 1e-4


# --- coupling -----------------------------------------------------------------------------
def coupling_residual(controller: QPController, steps: int = 300) -> float:
    """max |q_J1 - q_J2| from the coupled home over random reachable targets."""
    robot = controller.robot
    task = TendonCouplingTask(robot)
    rng = np.random.default_rng(7)
    q = robot.initial_q()
    assert np.abs(q[task.j1_qpos] - q[task.j2_qpos]).max() == 0.0  # coupled home
    worst = 0.0
    for k in range(steps):
        if k % 3 == 0:
            goal = robot.lower + rng.uniform(0.0, 1.0, robot.nq) * (robot.upper - robot.lower)
            targets = Targets(robot.hand_frame_keypoints(goal))
        q = controller.step(q, targets, DT)
        worst = max(worst, float(np.abs(q[task.j1_qpos] - q[task.j2_qpos]).max()))
    return worst


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy"])
@pytest.mark.parametrize("solver", ALL_KNOWN)
def test_hard_coupling_holds(solver: str, name: str) -> None:
    behaviour(solver)
    controller = make_controller(name, robot_named("shadow_hand"), solver=solver,
                                 coupling="hard")
    worst = coupling_residual(controller)
    assert worst <= 1e-6, f"|J1 - J2| reached {worst:.2e} rad"
    if behaviour(solver).exact:
        # OSQP / ProxQP fail some hierarchy levels here (measured 19 and 1 of 900
        # iterations); a failed level keeps the level above, which meets the coupling.
        assert controller.stats["failed_solves"] == 0


def test_soft_coupling_stays_small_and_none_drifts() -> None:
    robot = robot_named("shadow_hand")
    solver = exact_reference()
    soft = coupling_residual(make_controller("qp-weighted", robot, solver=solver,
                                             coupling="soft"))
    free = coupling_residual(make_controller("qp-weighted", robot, solver=solver))
    print(f"|J1 - J2|: soft {soft:.1e} rad, uncoupled {free:.2f} rad")
    assert soft <= 5e-3  # measured 7.5e-4 rad
    assert free > 0.1  # measured 1.5 rad: the test can fail


# --- collision avoidance ----------------------------------------------------------------------
#: How far below the margin the closest pair may come, per point frame [m]. The limit is
#: linearised per step; the world frame's first steps also swing the wrist, so its
#: transient dips deeper. Measured: hand 1.997 mm, world 1.836 mm (at step 7; it then
#: settles at 1.957 mm), margin 2 mm.
COLLISION_TOLERANCE = {"hand": 1e-4, "world": 2.5e-4}


@pytest.mark.parametrize("frame", sorted(COLLISION_TOLERANCE))
@pytest.mark.parametrize("solver", ["daqp", "quadprog"])
def test_closest_fingertips_driven_together_keep_the_margin(solver: str, frame: str) -> None:
    behaviour(solver)
    robot = robot_named("shadow_hand")
    home = robot.hand_frame_keypoints()
    first, second = min(itertools.combinations(FINGERS, 2), key=lambda pair: np.linalg.norm(
        home[TIP_INDICES[pair[0]]] - home[TIP_INDICES[pair[1]]]))
    points = home.copy()
    points[[TIP_INDICES[first], TIP_INDICES[second]]] = 0.5 * (
        home[TIP_INDICES[first]] + home[TIP_INDICES[second]])

    def closest(collision: bool) -> float:
        controller = make_controller("qp-weighted", robot, solver=solver, collision=collision,
                                     point_frame=frame)
        pairs = (controller.extra_limits[0].geom_id_pairs if collision
                 else controller.__class__(robot, collision=True).extra_limits[0].geom_id_pairs)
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
    print(f"{first}-{second}: closest {kept * 1e3:.3f} mm with collision=True")
    assert kept >= margin - COLLISION_TOLERANCE[frame]
    assert closest(False) < margin, "without the limit the fingers must come closer"


# --- point frames: hand (the palm as it is) or world (the palm's home pose) -----------------
def test_point_frame_is_hand_by_default_and_world_only_without_an_arm() -> None:
    assert make_controller("qp-weighted", robot_named("shadow_hand")).point_frame == "hand"
    assert make_controller("qp-hierarchy", robot_named("shadow_ur10")).point_frame == "hand"
    assert make_controller("clik-single", robot_named("shadow_hand")).point_frame == "hand"
    assert make_controller("mink-ik", robot_named("shadow_hand"),
                           point_frame="world").point_frame == "world"
    with pytest.raises(InvalidParameter, match="has an arm"):
        make_controller("qp-weighted", robot_named("shadow_ur10"), point_frame="world")
    with pytest.raises(InvalidParameter, match="point_frame must be one of"):
        make_controller("qp-weighted", robot_named("shadow_hand"), point_frame="palm")


def wrist_needed_case(robot: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """A goal whose fingertips, seen from the palm's home pose, need the wrist turned: the
    points are the goal's keypoints in the home frame, with the wrist 0.3 rad off home."""
    goal = robot.initial_q()
    goal[robot.arm_dofs] += np.array([0.3, -0.3])[: len(robot.arm_dofs)]
    goal = np.clip(goal, robot.lower, robot.upper)
    return goal, robot.home_frame_keypoints(goal)


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy", "mink-ik"])
def test_world_frame_turns_the_wrist_for_the_fingertips(name: str) -> None:
    robot = robot_named("shadow_hand")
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


def test_world_frame_targets_sit_at_the_home_palm_pose() -> None:
    robot = robot_named("shadow_hand")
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


class DependentRowsFail(QPBackend):
    """DAQP, except that equality rows that are linearly dependent make it fail."""

    def __init__(self) -> None:
        self.inner = DaqpBackend()
        self.refused = 0

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        if A is not None and np.linalg.matrix_rank(A) < A.shape[0]:
            self.refused += 1
            return QPResult(None, False, status="dependent rows refused")
        return self.inner.solve(H, c, lower, upper, A, b, G, h)

    def reset(self) -> None:
        self.inner.reset()


def test_a_lower_level_that_fails_on_dependent_rows_is_solved_on_a_basis() -> None:
    robot = robot_named("shadow_hand")
    controller = HierarchicalQP(robot, solver="daqp")
    reference = HierarchicalQP(robot, solver="quadprog")
    controller.level_backends = [DependentRowsFail(), DependentRowsFail()]
    q, targets = random_case(robot, np.random.default_rng(3))
    dq = quiet_step(controller, q, targets)
    refused = sum(backend.refused for backend in controller.level_backends)
    assert refused >= 1 and controller.stats["basis_retries"] == refused
    assert controller.stats["failed_solves"] == 0
    np.testing.assert_allclose(dq, quiet_step(reference, q, targets), atol=1e-7)


# --- the direct DAQP path gives the general path's steps ------------------------------------
@pytest.mark.parametrize("iterations", [1, 3])
@pytest.mark.parametrize("frame", ["hand", "world"])
@pytest.mark.parametrize("cls", [WeightedQP, HierarchicalQP])
def test_the_direct_path_takes_the_general_paths_steps(cls, frame: str,
                                                       iterations: int) -> None:
    """The hot path (DAQP called directly, world rows) against the general one, on random
    cases and a closed loop: the same next q to 1e-8 of the step, the same counters."""
    behaviour("daqp")
    robot = robot_named("shadow_hand")
    direct = cls(robot, solver="daqp", point_frame=frame, iterations=iterations)
    general = cls(robot, solver="daqp", point_frame=frame, iterations=iterations)
    general._direct = None
    assert direct._direct is not None
    rng = np.random.default_rng(21)
    worst = 0.0
    q_direct = q_general = robot.initial_q()
    for _ in range(60):
        q, targets = random_case(robot, rng)
        stepped = general.step(q, targets, DT)
        worst = max(worst, np.abs(direct.step(q, targets, DT) - stepped).max()
                    / max(np.abs(stepped - q).max(), 1e-12))
        q_direct, q_general = direct.step(q_direct, targets, DT), general.step(q_general,
                                                                              targets, DT)
    print(f"{cls.name} {frame} x{iterations}: worst relative difference {worst:.1e}, "
          f"closed loop {np.abs(q_direct - q_general).max():.1e} rad")
    assert worst <= 1e-8
    # In the closed loop the hierarchy's world-frame levels (30 kept rows on 24 joints)
    # amplify rounding: measured 2.4e-7 rad after 60 steps, and a rounding-level excess
    # over a bound that one path counts as a projection and the other does not.
    np.testing.assert_allclose(q_direct, q_general, atol=1e-6)
    projected = "projected_solves"
    assert abs(direct.stats[projected] - general.stats[projected]) <= 1
    assert ({k: v for k, v in direct.stats.items() if k != projected}
            == {k: v for k, v in general.stats.items() if k != projected})


def test_the_direct_path_is_left_where_it_does_not_apply() -> None:
    hand, arm = robot_named("shadow_hand"), robot_named("shadow_ur10")
    assert WeightedQP(hand)._direct is not None
    for params in ({"solver": "quadprog"}, {"coupling": "hard"}, {"persistent": False},
                   {"max_velocity": 3.0}, {"collision": True}):
        assert WeightedQP(hand, **params)._direct is None, params
    assert HierarchicalQP(hand, solver="osqp")._direct is None
    # With an arm the targets carry the palm pose, which the general path takes.
    controller = WeightedQP(arm)
    q, targets = random_case(arm, np.random.default_rng(2))
    reference = WeightedQP(arm)
    reference._direct = None
    np.testing.assert_array_equal(controller.step(q, targets, DT),
                                  reference.step(q, targets, DT))
    # Bad input still gets the general path's errors.
    with pytest.raises(InvalidParameter, match="NaN"):
        WeightedQP(hand).step(np.full(hand.nq, np.nan), Targets(hand.hand_frame_keypoints()), DT)
