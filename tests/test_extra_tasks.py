"""A user's own mink tasks and limits in the QP controllers: at construction, as live lists
edited between steps, at a level of a strict hierarchy, through the Retargeter."""

from __future__ import annotations

import copy
import pickle

import mink
import numpy as np
import pytest

from qpretarget import Retargeter
from qpretarget.control import make_controller
from qpretarget.exceptions import InvalidParameter
from qpretarget.models import load_model
from qpretarget.solvers.registry import installed_solvers
from qpretarget.targets import Targets

DT = 0.01
SOLVERS = [solver for solver in ("daqp", "quadprog") if solver in installed_solvers()]


@pytest.fixture(scope="module")
def hand():
    return load_model("shadow_hand")


def wrist_posture(robot, cost: float = 10.0) -> mink.PostureTask:
    """A posture task on the wrist's joints alone, holding them where they start."""
    weights = np.zeros(robot.model.nv)
    weights[robot.arm_dofs] = cost
    task = mink.PostureTask(robot.model, cost=weights)
    task.set_target(robot.initial_q())
    return task


def goal_targets(robot) -> Targets:
    """Finger points of a pose with the fingers bent, shifted 3 cm sideways in the hand
    frame: only a turn of the wrist brings the fingertips there."""
    goal = robot.initial_q()
    for dofs in robot.finger_qpos.values():
        goal[dofs] += 0.25
    points = robot.hand_frame_keypoints(np.clip(goal, robot.lower, robot.upper))
    return Targets(points + np.array([0.03, 0.0, 0.0]))


def run(controller, targets: Targets, steps: int, q=None) -> tuple[np.ndarray, np.ndarray]:
    """The last configuration and every step's joint speed (steps, nv) [rad/s]."""
    q = controller.robot.initial_q() if q is None else q
    speeds = []
    for _ in range(steps):
        q_next = controller.step(q, targets, DT)
        speeds.append((q_next - q) / DT)
        q = q_next
    return q, np.array(speeds)


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_a_wrist_posture_of_yours_holds_the_wrist(name, solver, hand) -> None:
    """With the targets in the world frame the wrist helps the fingertips; a posture task
    of the user's on the wrist, at the top level for the hierarchy, keeps it still."""
    targets = goal_targets(hand)
    free = make_controller(name, hand, solver=solver, point_frame="world")
    q_free, _ = run(free, targets, 60)
    extra = wrist_posture(hand)
    held_tasks = [(0, extra)] if name == "qp-hierarchy" else [extra]
    held = make_controller(name, hand, solver=solver, point_frame="world",
                           extra_tasks=held_tasks)
    q_held, _ = run(held, targets, 60)
    start = hand.initial_q()[hand.arm_dofs]
    moved_free = np.abs(q_free[hand.arm_dofs] - start).max()
    moved_held = np.abs(q_held[hand.arm_dofs] - start).max()
    assert moved_free > 0.05
    assert moved_held < 0.1 * moved_free
    # The fingers still close toward their targets.
    fingers = [dof for dofs in hand.finger_qpos.values() for dof in dofs]
    assert np.abs(q_held[fingers] - hand.initial_q()[fingers]).max() > 0.1


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy", "mink-ik"])
def test_a_velocity_limit_of_yours_holds_a_joints_speed(name, hand) -> None:
    joint, bound = "FFJ3", 0.05
    dof = hand.model.joint(joint).dofadr[0]
    targets = goal_targets(hand)
    _, speeds_free = run(make_controller(name, hand, solver="daqp"), targets, 30)
    assert np.abs(speeds_free[:, dof]).max() > 10 * bound
    limit = mink.VelocityLimit(hand.model, {joint: bound})
    controller = make_controller(name, hand, solver="daqp", extra_limits=[limit])
    _, speeds = run(controller, targets, 30)
    assert np.abs(speeds[:, dof]).max() <= bound * (1 + 1e-6)


@pytest.mark.parametrize("name", ["qp-weighted", "qp-hierarchy", "mink-ik"])
def test_a_limit_appended_after_100_steps_counts_from_the_next_step(name, hand) -> None:
    """The solver objects are built at the first step; a change to the live list after
    that rebuilds them (it used to be ignored: 66 rad/s against a 0.05 rad/s limit)."""
    joint, bound = "MFJ3", 0.05
    dof = hand.model.joint(joint).dofadr[0]
    controller = make_controller(name, hand, solver="daqp")
    rest = hand.initial_q()
    q = rest
    for k in range(100):
        # Targets that keep moving, so the joint keeps a speed well above the bound.
        pose = rest.copy()
        for dofs in hand.finger_qpos.values():
            pose[dofs] += 0.3 * np.sin(0.2 * k)
        pose = np.clip(pose, hand.lower, hand.upper)
        q = controller.step(q, Targets(hand.hand_frame_keypoints(pose)), DT)
    controller.limits.append(mink.VelocityLimit(hand.model, {joint: bound}))
    far = goal_targets(hand)
    _, speeds = run(controller, far, 20, q=q)
    assert np.abs(speeds[:, dof]).max() <= bound * (1 + 1e-6)
    # And taken out again, the joint is free from the next step.
    controller.limits.pop()
    _, speeds = run(controller, Targets(hand.hand_frame_keypoints(hand.initial_q())), 5,
                    q=q)
    assert np.abs(speeds[:, dof]).max() > bound * 2


def test_adding_and_removing_a_task_between_steps_counts_at_the_next(hand) -> None:
    targets = goal_targets(hand)
    plain = make_controller("qp-weighted", hand, point_frame="world")
    edited = make_controller("qp-weighted", hand, point_frame="world")
    q = hand.initial_q()

    def same() -> bool:  # to rounding: a rebuilt solver starts without a warm start
        return np.allclose(plain.step(q, targets, DT), edited.step(q, targets, DT),
                           rtol=1e-10, atol=1e-12)

    assert same()
    task = wrist_posture(hand)
    edited.add_task(task)
    assert edited.user_tasks() == [task]
    assert not same()
    edited.remove_task(task)
    assert same()
    edited.tasks.append(task)   # the plain list method counts as well
    changed = edited.step(q, targets, DT)
    task.cost[:] = 0.0          # editing the task itself needs no rebuild
    assert same()
    assert not np.allclose(changed, plain.step(q, targets, DT))


def test_the_weighted_qp_with_your_task_is_mink_solve_ik_on_mink_problem(hand) -> None:
    """The fast path and mink's own solve of mink_problem() see the same extra tasks."""
    task = wrist_posture(hand, cost=0.5)
    limit = mink.VelocityLimit(hand.model, {"RFJ3": 0.2})
    controller = make_controller("qp-weighted", hand, solver="quadprog", point_frame="world",
                                 extra_tasks=[task], extra_limits=[limit], lm_damping=0.0)
    targets = goal_targets(hand)
    q = hand.initial_q()
    ours = controller.step(q, targets, DT)
    tasks, limits, constraints = controller.mink_problem(targets)
    assert task in tasks and limit in limits
    configuration = mink.Configuration(hand.model, q)
    velocity = mink.solve_ik(configuration, tasks, DT, "quadprog",
                             damping=controller.config.damping, limits=limits)
    np.testing.assert_allclose(ours, np.clip(q + velocity * DT, hand.lower, hand.upper),
                               rtol=1e-9, atol=1e-10)


def test_the_hierarchy_puts_your_task_at_the_level_you_name(hand) -> None:
    task = wrist_posture(hand)
    top = make_controller("qp-hierarchy", hand, extra_tasks={0: [task]})
    assert task in top.task_levels(palm=False)[0]
    pairs = make_controller("qp-hierarchy", hand, extra_tasks=[(1, task)])
    assert task in pairs.task_levels(palm=False)[1]
    alone = make_controller("qp-hierarchy", hand, extra_tasks=[task])
    assert alone.task_levels(palm=False)[-1] == [task]
    # Moving it between steps counts too.
    alone.levels[task] = 0
    assert task in alone.task_levels(palm=False)[0]
    with pytest.raises(InvalidParameter, match="whole number >= 0"):
        make_controller("qp-hierarchy", hand, extra_tasks=[(-1, task)])


def test_a_level_for_the_weighted_qp_is_refused_with_what_to_do(hand) -> None:
    with pytest.raises(InvalidParameter, match="use qp-hierarchy for levels"):
        make_controller("qp-weighted", hand, extra_tasks=[(0, wrist_posture(hand))])


@pytest.mark.parametrize("name", ["clik-single", "clik-augmented", "clik-prioritized"])
def test_the_baseline_refuses_extra_tasks_and_names_the_controllers_that_take_them(
        name, hand) -> None:
    with pytest.raises(InvalidParameter, match="mink-ik, qp-hierarchy, qp-weighted"):
        make_controller(name, hand, extra_tasks=[wrist_posture(hand)])
    with pytest.raises(InvalidParameter, match="takes no extra tasks or limits"):
        make_controller(name, hand, extra_limits=[mink.ConfigurationLimit(hand.model)])


def test_what_is_not_a_task_or_limit_is_refused_at_once(hand) -> None:
    with pytest.raises(InvalidParameter, match="take a mink task"):
        make_controller("qp-weighted", hand, extra_tasks=["posture"])
    controller = make_controller("qp-weighted", hand)
    with pytest.raises(InvalidParameter, match="take a mink limit"):
        controller.limits.append(wrist_posture(hand))
    with pytest.raises(InvalidParameter, match="take a mink task"):
        controller.tasks[0] = 3.0


def test_the_retargeter_passes_your_tasks_and_limits_to_its_controller() -> None:
    robot = load_model("shadow_ur10")
    task = wrist_posture(robot, cost=1.0)
    limit = mink.VelocityLimit(robot.model, {"WRJ1": 0.1})
    retargeter = Retargeter(robot, extra_tasks=[task], extra_limits=[limit])
    assert retargeter.controller.user_tasks() == [task]
    assert retargeter.controller.user_limits() == [limit]
    assert retargeter.settings["extra_tasks"] == ["PostureTask"]
    assert retargeter.settings["extra_limits"] == ["VelocityLimit"]
    with pytest.raises(InvalidParameter, match="controller.add_task"):
        Retargeter(robot, controller=retargeter.controller, extra_tasks=[task])


@pytest.mark.parametrize("copier", [copy.deepcopy, lambda x: pickle.loads(pickle.dumps(x))])
def test_a_copy_keeps_your_tasks_and_its_own_live_lists(copier, hand) -> None:
    controller = make_controller("qp-hierarchy", hand, point_frame="world",
                                 extra_tasks=[(0, wrist_posture(hand))])
    targets = goal_targets(hand)
    q = controller.step(hand.initial_q(), targets, DT)
    twin = copier(controller)
    assert len(twin.user_tasks()) == 1 and twin.user_tasks()[0] is not controller.tasks[-1]
    assert twin.levels[twin.user_tasks()[0]] == 0
    np.testing.assert_array_equal(twin.step(q, targets, DT), controller.step(q, targets, DT))
    twin.limits.append(mink.VelocityLimit(hand.model, {"FFJ3": 0.01}))
    assert len(controller.limits) == len(twin.limits) - 1


def test_every_change_of_a_live_list_is_a_list_change_and_counts_once(hand) -> None:
    """Each mutating method of TaskList does what list's does, checks what it adds, and
    bumps the shared revision exactly once (so the controller rebuilds its solvers)."""
    from qpretarget.control.task_list import Revision, TaskList

    tasks = [mink.PostureTask(hand.model, cost=float(k + 1)) for k in range(4)]
    changes = [
        ("append", lambda x: x.append(tasks[3])),
        ("extend", lambda x: x.extend([tasks[3], tasks[0]])),
        ("insert", lambda x: x.insert(1, tasks[3])),
        ("remove", lambda x: x.remove(tasks[1])),
        ("pop", lambda x: x.pop()),
        ("pop(0)", lambda x: x.pop(0)),
        ("clear", lambda x: x.clear()),
        ("sort", lambda x: x.sort(key=lambda task: -float(task.cost[0]))),
        ("reverse", lambda x: x.reverse()),
        ("setitem", lambda x: x.__setitem__(0, tasks[3])),
        ("setslice", lambda x: x.__setitem__(slice(0, 2), [tasks[3]])),
        ("delitem", lambda x: x.__delitem__(1)),
        ("iadd", lambda x: x.__iadd__([tasks[3]])),
        ("imul", lambda x: x.__imul__(2)),
    ]
    for name, change in changes:
        revision = Revision()
        live, plain = TaskList(tasks[:3], revision=revision), list(tasks[:3])
        returned_live, returned_plain = change(live), change(plain)
        assert list(live) == plain, name
        assert revision.count == 1, name
        if name.startswith("pop"):
            assert returned_live is returned_plain, name
    live = TaskList(tasks[:3])
    for bad in (lambda: live.insert(0, "x"), lambda: live.extend([tasks[0], 1]),
                lambda: live.__setitem__(slice(0, 1), ["x"])):
        with pytest.raises(InvalidParameter, match="take a mink task"):
            bad()
    assert list(live) == tasks[:3] and live.revision.count == 0


def test_in_place_operators_keep_the_live_list_and_the_levels_count_their_changes(hand):
    from qpretarget.control.task_list import TaskLevels, TaskList

    first, second = (mink.PostureTask(hand.model, cost=1.0) for _ in range(2))
    live = TaskList([first])
    same = live
    live += [second]
    live *= 2
    assert live is same and list(live) == [first, second] * 2
    levels = TaskLevels(default=3)
    levels[first] = 1
    assert first in levels and second not in levels and len(levels) == 1
    assert list(levels) == [first] and levels[second] == 3
    del levels[first]
    assert levels.revision.count == 2 and first not in levels and levels[first] == 3
