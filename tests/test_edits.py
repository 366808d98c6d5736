"""Edits made after construction count at the next call, for every task and every controller.

The tasks are the only copy of their parameters (issue 9): a solver built once reads each
task's target, cost, gain and damping at every solve. For each task type and each edit
(``set_cost``, ``cost[:] = ...``, ``gain = ...``, ``lm_damping = ...``, ``set_target``, ...)
the step after the edit is compared with

* the step of a solver built from scratch on a task that had the new value from the start
  (the same to 1e-11 relative; measured bit-identical or within 1.2e-12), and
* the step before the edit (it must differ: else the comparison shows nothing).

An in-place write into ``task.cost`` may instead be refused loudly (the point tasks hand
out a read-only view); then the task and the next step must be exactly as before. What no
edit may do is pass silently without effect.

The same holds for the controllers (their tasks are ``controller.tip_tasks``, ...), for
``solve_ik``'s kept solver, for the hierarchy, and for a task shared by two solvers (its
parameters then move between the solvers' parameter blocks).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import mink
import numpy as np
import pytest
from conftest import random_q

from qpretarget.control import make_controller
from qpretarget.keypoints import FINGERS
from qpretarget.models import RobotModel
from qpretarget.solvers import HierarchicalIKSolver, IKSolver, solve_ik
from qpretarget.targets import Targets
from qpretarget.tasks import (
    DipTask,
    FingertipTask,
    KeypointPositionTask,
    LinearCouplingLaw,
    PalmPoseTask,
    TendonCouplingTask,
)

DT = 0.01
SOLVER = "daqp"
#: Bound on |after the edit - fresh| / max|fresh|. Measured: 0 (bit-identical) for most
#: edits; at most 1.2e-12 where DAQP's kept workspace starts from the unedited problem's
#: active set while the fresh solver starts cold (a different pivot order on an H of
#: condition ~1e10), 8e-16 in the hierarchy, 6.5e-16 for CLIK. 1e-11 leaves a margin
#: of 8 and stays 1e5 below DIFFERENT.
SAME = 1e-11
#: Bound below which "the edit changed the step" would not count. Measured: every edit
#: moves the step by at least 1.8e-3 of its size, but the soft coupling's gain (1.2e-5:
#: one step has left it little error to act on); 1e-6 is 1e7 above SAME's rounding.
DIFFERENT = 1e-6


def relative(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def refused(apply: Callable, target) -> bool:
    """Apply an edit; True when it was refused loudly (a read-only array: ``ValueError``).

    An in-place write into a task's ``cost`` may be refused (the point tasks hand out a
    read-only view: use ``set_cost`` or assign) or count; what it may never do is neither,
    which the callers check: a refused edit must leave the task and the next step as
    they were.
    """
    try:
        apply(target)
    except ValueError as error:
        assert "read-only" in str(error)
        return True
    return False


# --- the task types and their edits ----------------------------------------------------------
@dataclass
class Kind:
    """A task type: how to build one with given parameters, and the edits to try.

    ``build(robot, goal, **params)`` makes the task, its target from the configuration
    ``goal`` (``params["target_shift"]`` moves it). Each edit is ``(params, apply)``:
    ``apply(task)`` edits a built task, ``params`` builds one with that value from the start.
    """

    build: Callable[..., mink.Task]
    edits: dict[str, tuple[dict, Callable[[mink.Task], None]]]
    arm_only: bool = False
    defaults: dict = field(default_factory=dict)


def _point(cls: type, name: str, frame: str = "hand") -> Callable[..., mink.Task]:
    def build(robot, goal, cost=1.0, gain=0.5, lm_damping=0.1, target_shift=0.0):
        task = cls(robot, name, cost=cost, gain=gain, lm_damping=lm_damping, frame=frame)
        task.set_target(task.position(goal) + target_shift)
        return task

    return build


def _set(attribute: str, value) -> Callable[[mink.Task], None]:
    return lambda task: setattr(task, attribute, value)


def _in_place(value) -> Callable[[mink.Task], None]:
    def apply(task):
        task.cost[:] = value

    return apply


def _shift_target(shift) -> Callable[[mink.Task], None]:
    return lambda task: task.set_target(task.target + np.asarray(shift))


SHIFT = np.array([0.004, -0.003, 0.002])
POINT_EDITS = {
    "set_cost(3.0)": ({"cost": 3.0}, lambda task: task.set_cost(3.0)),
    "cost = [1, 2, 3]": ({"cost": [1.0, 2.0, 3.0]}, _set("cost", [1.0, 2.0, 3.0])),
    "cost[:] = [0.5, 2, 1] (in place)": ({"cost": [0.5, 2.0, 1.0]}, _in_place([0.5, 2.0, 1.0])),
    "cost[1] *= 4 (in place)": ({"cost": [1.0, 4.0, 1.0]},
                                lambda task: task.cost.__setitem__(1, task.cost[1] * 4.0)),
    "gain = 0.9": ({"gain": 0.9}, _set("gain", 0.9)),
    "lm_damping = 5": ({"lm_damping": 5.0}, _set("lm_damping", 5.0)),
    "set_target": ({"target_shift": SHIFT}, _shift_target(SHIFT)),
}


def _palm(robot, goal, position_cost=1.0, orientation_cost=0.5, gain=0.5, lm_damping=0.1,
          target_shift=0.0):
    task = PalmPoseTask(robot, position_cost=position_cost, orientation_cost=orientation_cost,
                        gain=gain, lm_damping=lm_damping)
    position, rotation = robot.hand_pose(goal.data)
    task.set_target(position + target_shift, rotation)
    return task


def _posture(robot, goal, cost=1e-2, gain=0.5, lm_damping=0.1, target_shift=0.0):
    task = mink.PostureTask(robot.model, cost=cost, gain=gain, lm_damping=lm_damping)
    task.set_target(goal.q + target_shift)
    return task


def _frame(robot, goal, position_cost=1.0, orientation_cost=0.5, gain=0.5, lm_damping=0.1,
           target_shift=0.0):
    task = mink.FrameTask(robot.hand_body, "body", position_cost=position_cost,
                          orientation_cost=orientation_cost, gain=gain, lm_damping=lm_damping)
    pose = goal.get_transform_frame_to_world(robot.hand_body, "body")
    task.set_target(mink.SE3.from_translation(np.broadcast_to(target_shift, 3)) @ pose)
    return task


def _coupling(robot, goal, cost=1.0, gain=0.5, lm_damping=0.1, law=None):
    return TendonCouplingTask(robot, law=law, cost=cost, gain=gain, lm_damping=lm_damping)


KINDS: dict[str, Kind] = {
    "FingertipTask (hand)": Kind(_point(FingertipTask, "index"), POINT_EDITS),
    "FingertipTask (world)": Kind(_point(FingertipTask, "thumb", "world"), POINT_EDITS),
    "DipTask": Kind(_point(DipTask, "middle"), POINT_EDITS),
    "KeypointPositionTask": Kind(_point(KeypointPositionTask, "ring_pip"), POINT_EDITS),
    "PalmPoseTask": Kind(_palm, {
        "set_position_cost(3)": ({"position_cost": 3.0},
                                 lambda task: task.set_position_cost(3.0)),
        "set_orientation_cost([1, 2, 3])": ({"orientation_cost": [1.0, 2.0, 3.0]},
                                            lambda task: task.set_orientation_cost([1, 2, 3])),
        "cost[:3] = 2 (in place)": ({"position_cost": 2.0},
                                    lambda task: task.cost.__setitem__(slice(0, 3), 2.0)),
        "gain = 0.9": ({"gain": 0.9}, _set("gain", 0.9)),
        "lm_damping = 5": ({"lm_damping": 5.0}, _set("lm_damping", 5.0)),
        "set_target": ({"target_shift": SHIFT},
                       lambda task: task.set_target(task.target[0] + SHIFT, task.target[1])),
    }, arm_only=True),
    "TendonCouplingTask (soft)": Kind(_coupling, {
        "set_cost([1, 2, 3, 4])": ({"cost": [1.0, 2.0, 3.0, 4.0]},
                                   lambda task: task.set_cost([1.0, 2.0, 3.0, 4.0])),
        "cost[:] = 5 (in place)": ({"cost": 5.0}, _in_place(5.0)),
        "gain = 0.9": ({"gain": 0.9}, _set("gain", 0.9)),
        "lm_damping = 5": ({"lm_damping": 5.0}, _set("lm_damping", 5.0)),
        "laws = ratio 0.7": ({"law": LinearCouplingLaw(0.7, 0.0)},
                             _set("laws", [LinearCouplingLaw(0.7, 0.0)] * 4)),
    }),
    "mink.PostureTask": Kind(_posture, {
        "set_cost(0.1)": ({"cost": 0.1}, lambda task: task.set_cost(0.1)),
        "cost[:] = 0.05 (in place)": ({"cost": 0.05}, _in_place(0.05)),
        "gain = 0.9": ({"gain": 0.9}, _set("gain", 0.9)),
        "lm_damping = 5": ({"lm_damping": 5.0}, _set("lm_damping", 5.0)),
        "set_target": ({"target_shift": 0.05},
                       lambda task: task.set_target(task.target_q + 0.05)),
    }),
    "mink.FrameTask": Kind(_frame, {
        "set_position_cost(3)": ({"position_cost": 3.0},
                                 lambda task: task.set_position_cost(3.0)),
        "set_orientation_cost(2)": ({"orientation_cost": 2.0},
                                    lambda task: task.set_orientation_cost(2.0)),
        "gain = 0.9": ({"gain": 0.9}, _set("gain", 0.9)),
        "lm_damping = 5": ({"lm_damping": 5.0}, _set("lm_damping", 5.0)),
        "set_target": ({"target_shift": SHIFT}, lambda task: task.set_target(
            mink.SE3.from_translation(SHIFT) @ task.transform_target_to_world)),
    }),
}

EDIT_CASES = [(kind, edit) for kind in sorted(KINDS) for edit in sorted(KINDS[kind].edits)]


def context(robot: RobotModel, seed: int) -> tuple[mink.Configuration, mink.Configuration,
                                                   list]:
    """A configuration, a goal nearby, and other tasks solved with the edited one: point
    tasks of both frames around it (so that it sits inside runs of keypoint tasks) and a
    posture, which keeps H positive definite."""
    rng = np.random.default_rng(seed)
    q = random_q(robot, rng, margin=0.2)
    goal = mink.Configuration(robot.model, np.clip(q + rng.normal(0.0, 0.1, robot.nq),
                                                   robot.lower, robot.upper))
    others: list = [FingertipTask(robot, finger, cost=1.0, gain=0.5) for finger in FINGERS]
    others += [DipTask(robot, "little", cost=0.2, frame="world")]
    for task in others:
        task.set_target(task.position(goal) + rng.normal(0.0, 0.002, 3))
    posture = mink.PostureTask(robot.model, cost=1e-3)
    posture.set_target(robot.initial_q())
    return mink.Configuration(robot.model, q), goal, others + [posture]


def with_task(others: list, task: mink.Task) -> list:
    return others[:3] + [task] + others[3:]


def robot_for(kind: str, load_robot) -> RobotModel:
    return load_robot("shadow_ur10" if KINDS[kind].arm_only else "shadow_hand")


@dataclass
class EditCase:
    """One task of ``kind`` solved among the others by an IKSolver, before ``edit``."""

    kind: str
    robot: RobotModel
    configuration: mink.Configuration
    goal: mink.Configuration
    others: list
    params: dict
    apply: Callable
    task: mink.Task
    solver: IKSolver
    before: np.ndarray

    @classmethod
    def solved(cls, kind: str, edit: str, load_robot) -> EditCase:
        robot = robot_for(kind, load_robot)
        configuration, goal, others = context(robot, seed=1)
        params, apply = KINDS[kind].edits[edit]
        task = KINDS[kind].build(robot, goal)
        solver = IKSolver(configuration, with_task(others, task), solver=SOLVER)
        return cls(kind, robot, configuration, goal, others, params, apply, task, solver,
                   solver.solve(DT))

    def fresh(self) -> np.ndarray:
        """The step of a solver built on a task that had the edited value from the start."""
        task = KINDS[self.kind].build(self.robot, self.goal, **self.params)
        return IKSolver(self.configuration, with_task(self.others, task),
                        solver=SOLVER).solve(DT)


@pytest.mark.parametrize("kind, edit", EDIT_CASES)
def test_an_ik_solver_honours_an_edit_of_every_task(kind: str, edit: str, load_robot) -> None:
    case = EditCase.solved(kind, edit, load_robot)
    cost = np.array(case.task.cost)
    if refused(case.apply, case.task):
        np.testing.assert_array_equal(case.task.cost, cost)
        assert relative(case.solver.solve(DT), case.before) <= SAME
        return
    after = case.solver.solve(DT)
    assert relative(after, case.fresh()) <= SAME
    assert relative(after, case.before) > DIFFERENT, "the edit changed nothing: a void case"
    # mink, given the edited task, agrees (the equality of the routes is test_solve_api's).
    theirs = mink.solve_ik(case.configuration, with_task(case.others, case.task), DT, SOLVER)
    assert relative(after, theirs) <= 1e-9


@pytest.mark.parametrize("kind, edit", EDIT_CASES)
def test_a_copied_solver_honours_an_edit_of_its_copied_task(kind: str, edit: str,
                                                            load_robot) -> None:
    """A copy (pickle, as a worker process gets it) of a solver that has solved: its own
    copy of the task takes the edit (a view kept from before the copy would not see it),
    and the original, unedited, steps as before."""
    import pickle

    case = EditCase.solved(kind, edit, load_robot)
    twin = pickle.loads(pickle.dumps(case.solver))
    twin_task = twin.tasks[3]
    assert twin_task is not case.task
    if refused(case.apply, twin_task):
        return
    assert relative(twin.solve(DT), case.fresh()) <= SAME
    assert relative(case.solver.solve(DT), case.before) <= SAME


@pytest.mark.parametrize("kind, edit", EDIT_CASES)
def test_solve_ik_honours_an_edit_between_calls(kind: str, edit: str, load_robot) -> None:
    """``solve_ik`` keeps its solver for the same objects: the edit must still count."""
    robot = robot_for(kind, load_robot)
    configuration, goal, others = context(robot, seed=2)
    params, apply = KINDS[kind].edits[edit]
    task = KINDS[kind].build(robot, goal)
    tasks = with_task(others, task)
    before = solve_ik(configuration, tasks, DT, SOLVER)
    if refused(apply, task):
        assert relative(solve_ik(configuration, tasks, DT, SOLVER), before) <= SAME
        return
    after = solve_ik(configuration, tasks, DT, SOLVER)
    fresh = solve_ik(configuration, with_task(others, KINDS[kind].build(robot, goal, **params)),
                     DT, SOLVER)
    assert relative(after, fresh) <= SAME
    assert relative(after, before) > DIFFERENT


HIERARCHY_KINDS = ["FingertipTask (hand)", "DipTask", "PalmPoseTask", "mink.PostureTask",
                   "TendonCouplingTask (soft)"]


@pytest.mark.parametrize("kind, edit", [case for case in EDIT_CASES
                                        if case[0] in HIERARCHY_KINDS])
def test_a_hierarchy_honours_an_edit_at_every_level(kind: str, edit: str, load_robot) -> None:
    """The edited task at level 1 and, with another instance, at level 2."""
    robot = robot_for(kind, load_robot)
    configuration, goal, others = context(robot, seed=3)
    params, apply = KINDS[kind].edits[edit]
    tips, rest = others[:5], others[5:]
    for level in (0, 1):
        task = KINDS[kind].build(robot, goal)
        fresh_task = KINDS[kind].build(robot, goal, **params)

        def levels(task, level=level):
            built = [list(tips), list(rest)]
            built[level].append(task)
            return built

        solver = HierarchicalIKSolver(configuration, levels(task), solver=SOLVER)
        before = solver.solve(DT)
        if refused(apply, task):
            assert relative(solver.solve(DT), before) <= SAME
            continue
        after = solver.solve(DT)
        fresh = HierarchicalIKSolver(configuration, levels(fresh_task), solver=SOLVER).solve(DT)
        assert relative(after, fresh) <= SAME, f"level {level + 1}"
        assert relative(after, before) > DIFFERENT, f"level {level + 1}: the edit did nothing"


# --- tasks shared between solvers ------------------------------------------------------------
def test_a_task_shared_by_two_solvers_is_right_in_both(load_robot) -> None:
    """Each solver keeps its keypoint tasks' parameters in one block; a task in two solvers
    moves between their blocks. Both must use its current values, whatever the order of
    solves and edits."""
    robot = load_robot("shadow_hand")
    configuration, goal, _ = context(robot, seed=4)
    shared = FingertipTask(robot, "index", cost=1.0, gain=0.5)
    first = [FingertipTask(robot, "thumb"), shared]
    second = [shared, DipTask(robot, "index"), FingertipTask(robot, "middle")]
    for task in {id(t): t for t in first + second}.values():
        task.set_target(task.position(goal) + 0.002)
    posture = mink.PostureTask(robot.model, cost=1e-3)
    posture.set_target(robot.initial_q())
    a = IKSolver(configuration, first + [posture], solver=SOLVER)
    b = IKSolver(configuration, second + [posture], solver=SOLVER)

    def check(note: str) -> None:
        for solver, tasks in ((a, first), (b, second)):
            ours = solver.solve(DT)
            theirs = mink.solve_ik(configuration, tasks + [posture], DT, SOLVER)
            assert relative(ours, theirs) <= 1e-9, note

    check("as built")
    steps = {
        "cost edited": lambda: shared.set_cost([2.0, 1.0, 0.5]),
        "gain edited": lambda: setattr(shared, "gain", 1.0),
        "target edited": lambda: shared.set_target(shared.target + 0.003),
        "lm_damping edited": lambda: setattr(shared, "lm_damping", 2.0),
        "targets set together": lambda: KeypointPositionTask.set_targets(
            second, np.array([t.target + 0.001 for t in second])),
        "targets set on the other list": lambda: KeypointPositionTask.set_targets(
            first, np.array([t.target - 0.002 for t in first])),
    }
    for note, edit in steps.items():
        edit()
        check(note)
        # The other order of solves as well.
        a, b = b, a
        first, second = second, first
    # A third solver that takes the task and is then dropped leaves the others right.
    IKSolver(configuration, [shared], solver=SOLVER).solve(DT)
    shared.set_cost(0.7)
    check("after a third solver")


def test_a_task_listed_twice_counts_twice_with_its_current_values(load_robot,
                                                                 request) -> None:
    """mink.solve_ik sums a task listed twice; so must a solver built once (here both
    copies in one run of hand-frame point tasks, so in one parameter block)."""
    robot = load_robot("shadow_hand")
    configuration, goal, others = context(robot, seed=5)
    task = FingertipTask(robot, "ring")
    task.set_target(task.position(goal) + 0.003)
    tasks = [task] + others[:5] + [task] + others[5:]
    solver = IKSolver(configuration, tasks, solver=SOLVER)
    solver.solve(DT)
    task.set_cost(4.0)
    assert relative(solver.solve(DT), mink.solve_ik(configuration, tasks, DT, SOLVER)) <= 1e-9


# --- the controllers ------------------------------------------------------------------------------
QP_CONTROLLERS = ["qp-weighted", "qp-hierarchy", "mink-ik"]


def arm_targets(robot: RobotModel, seed: int) -> tuple[np.ndarray, Targets]:
    """A start in range and targets of a configuration 0.15 rad away (a palm pose on the
    arm)."""
    rng = np.random.default_rng(seed)
    q = random_q(robot, rng, margin=0.2)
    goal = np.clip(q + rng.normal(0.0, 0.15, robot.nq), robot.lower, robot.upper)
    points = robot.hand_frame_keypoints(goal)
    if not robot.has_arm:
        return q, Targets(points)
    configuration = mink.Configuration(robot.model, goal)
    return q, Targets(points, *robot.hand_pose(configuration.data))


@dataclass(frozen=True)
class ControllerEdit:
    """An edit of a controller's objects, and the constructor parameters giving the same
    problem from the start (None: the fresh controller gets the edit before its first step).
    """

    apply: Callable
    params: dict | None = None
    model: str = "shadow_hand"
    controller_params: dict = field(default_factory=dict)
    #: The start and targets (default :func:`arm_targets`).
    case: Callable | None = None
    #: The controllers the edit changes anything for (default: every QP controller).
    controllers: tuple[str, ...] = ("qp-weighted", "qp-hierarchy", "mink-ik")


def toward_the_lower_limits(robot: RobotModel) -> tuple[np.ndarray, Targets]:
    """Every joint 5 % of its range above its lower limit, the targets at the limits: the
    joint-limit bounds bind."""
    q = robot.lower + 0.05 * (robot.upper - robot.lower)
    return q, Targets(robot.hand_frame_keypoints(robot.lower))


def _each(attribute: str, method: str, *args) -> Callable:
    def apply(controller):
        for task in getattr(controller, attribute):
            getattr(task, method)(*args)

    return apply


def _every_task(setting: str, value: float) -> Callable:
    def apply(controller):
        for task in controller.point_tasks + [controller.palm_task, controller.posture_task]:
            setattr(task, setting, value)

    return apply


QP_EDITS: dict[str, ControllerEdit] = {
    "every DIP: set_cost(0.5)": ControllerEdit(_each("dip_tasks", "set_cost", 0.5),
                                               {"dip_cost": 0.5}),
    "every tip: set_cost(3)": ControllerEdit(_each("tip_tasks", "set_cost", 3.0),
                                             {"tip_cost": 3.0}),
    "posture: set_cost(0.05)": ControllerEdit(lambda c: c.posture_task.set_cost(0.05),
                                              {"posture_cost": 0.05}),
    "every task: gain = 0.5": ControllerEdit(_every_task("gain", 0.5), {"gain": 0.5}),
    "every task: lm_damping = 1": ControllerEdit(_every_task("lm_damping", 1.0),
                                                 {"lm_damping": 1.0}),
    "damping = 1e-3": ControllerEdit(_set("damping", 1e-3), {"damping": 1e-3}),
    "joint limits: gain = 0.3": ControllerEdit(lambda c: setattr(c.limits[0], "gain", 0.3),
                                               {"limit_gain": 0.3},
                                               case=toward_the_lower_limits),
    "index tip: cost[:] = [1, 4, 2]": ControllerEdit(
        lambda c: c.tip_tasks[1].cost.__setitem__(slice(None), [1.0, 4.0, 2.0])),
    "thumb DIP: gain = 0.2": ControllerEdit(lambda c: setattr(c.dip_tasks[0], "gain", 0.2)),
    "palm: set_position_cost(4)": ControllerEdit(
        lambda c: c.palm_task.set_position_cost(4.0), {"palm_position_cost": 4.0},
        model="shadow_ur10"),
    "palm: set_orientation_cost(0.1)": ControllerEdit(
        lambda c: c.palm_task.set_orientation_cost(0.1), {"palm_orientation_cost": 0.1},
        model="shadow_ur10"),
    # In qp-hierarchy the soft coupling sits at level 1 with the tips, which the finger
    # joints meet together exactly: its cost then changes nothing there (measured 1e-7).
    "soft coupling: set_cost(3)": ControllerEdit(
        lambda c: c.coupling_task.set_cost(3.0), {"coupling": "soft", "coupling_cost": 3.0},
        controller_params={"coupling": "soft", "coupling_cost": 0.01},
        controllers=("qp-weighted", "mink-ik")),
    "soft coupling: gain = 0.3": ControllerEdit(
        lambda c: setattr(c.coupling_task, "gain", 0.3), controller_params={"coupling": "soft"}),
    # (A hard coupling of gain 1 leaves no error after a step, so its gain has nothing to
    # act on; its law does.)
    "hard coupling: laws = ratio 0.8": ControllerEdit(
        lambda c: setattr(c.coupling_task, "laws", [LinearCouplingLaw(0.8, 0.0)] * 4),
        {"coupling": "hard", "coupling_law": LinearCouplingLaw(0.8, 0.0)},
        controller_params={"coupling": "hard"}),
    "speed limit: limit = 1.5": ControllerEdit(
        lambda c: setattr(c.limits[1], "limit", np.full_like(c.limits[1].limit, 1.5)),
        {"max_velocity": 1.5}, controller_params={"max_velocity": 4.0}),
}


@pytest.mark.parametrize("name, edit", [(name, edit) for name in QP_CONTROLLERS
                                         for edit in sorted(QP_EDITS)
                                         if name in QP_EDITS[edit].controllers])
def test_every_qp_controller_honours_an_edit_of_its_objects(name: str, edit: str,
                                                            load_robot) -> None:
    spec = QP_EDITS[edit]
    robot = load_robot(spec.model)
    q, targets = spec.case(robot) if spec.case else arm_targets(robot, seed=7)
    edited = make_controller(name, robot, solver=SOLVER, **spec.controller_params)
    unedited = make_controller(name, robot, solver=SOLVER, **spec.controller_params)
    if spec.params is None:
        fresh = make_controller(name, robot, solver=SOLVER, **spec.controller_params)
        fresh_refused = refused(spec.apply, fresh)
    else:
        fresh = make_controller(name, robot, solver=SOLVER, **spec.params)
        fresh_refused = False
    # One step before the edit (solvers built, blocks bound, warm starts set), then the edit.
    q1 = edited.step(q, targets, DT)
    assert np.array_equal(q1, unedited.step(q, targets, DT))
    if refused(spec.apply, edited):
        assert fresh_refused
        after, without = edited.step(q1, targets, DT), unedited.step(q1, targets, DT)
        assert relative(after - q1, without - q1) <= SAME
        return
    after = edited.step(q1, targets, DT) - q1
    expected = fresh.step(q1, targets, DT) - q1
    without = unedited.step(q1, targets, DT) - q1
    assert relative(after, expected) <= SAME
    assert relative(after, without) > DIFFERENT, "the edit changed nothing: a void case"


CLIK = ["clik-single", "clik-augmented", "clik-prioritized"]


def clik_steps(controller, q: np.ndarray, targets: Targets, steps: int = 3) -> np.ndarray:
    trajectory = [q]
    for _ in range(steps):
        trajectory.append(controller.step(trajectory[-1], targets, DT))
    return np.array(trajectory)


@pytest.mark.parametrize("name", ["clik-augmented", "clik-prioritized"])
def test_a_clik_controller_without_dip_cost_steps_as_the_single_task_one(name: str,
                                                                         load_robot) -> None:
    """Each task's rows are scaled by its cost: DIP tasks of cost 0 drop out of the
    augmented stack and the prioritized null-space term, leaving clik-single's law.
    Measured: 0 (augmented) and 0 (prioritized) difference; bound 1e-12 relative."""
    robot = load_robot("shadow_hand")
    q, targets = arm_targets(robot, seed=8)
    controller = make_controller(name, robot)
    single = make_controller("clik-single", robot)
    assert relative(clik_steps(controller, q, targets)[1:] - q,
                    clik_steps(single, q, targets)[1:] - q) > DIFFERENT
    controller.reset(q)
    single.reset(q)
    for task in controller.dip_tasks:
        task.set_cost(0.0)
    ours = clik_steps(controller, q, targets) - q
    theirs = clik_steps(single, q, targets) - q
    assert relative(ours, theirs) <= SAME


CLIK_EDITS: dict[str, Callable] = {
    "index tip: set_cost(3)": lambda c: c.tip_tasks[1].set_cost(3.0),
    "every tip: cost[:] = [1, 2, 1]": _each("tip_tasks", "set_cost", [1.0, 2.0, 1.0]),
    "palm: set_position_cost(0.2)": lambda c: c.palm_task.set_position_cost(0.2),
}


@pytest.mark.parametrize("edit", sorted(CLIK_EDITS))
@pytest.mark.parametrize("name", CLIK)
def test_every_clik_controller_honours_a_cost_edit(name: str, edit: str, load_robot) -> None:
    robot = load_robot("shadow_ur10" if edit.startswith("palm") else "shadow_hand")
    q, targets = arm_targets(robot, seed=9)
    edited, unedited, fresh = (make_controller(name, robot) for _ in range(3))
    CLIK_EDITS[edit](fresh)
    q1 = edited.step(q, targets, DT)
    assert np.array_equal(q1, unedited.step(q, targets, DT))
    fresh.step(q, targets, DT)  # the same history (joint-limit gradients) as the others
    CLIK_EDITS[edit](edited)
    after = edited.step(q1, targets, DT) - q1
    expected = fresh.step(q1, targets, DT) - q1
    without = unedited.step(q1, targets, DT) - q1
    assert relative(after, expected) <= SAME
    assert relative(after, without) > DIFFERENT
