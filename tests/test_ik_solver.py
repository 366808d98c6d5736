"""IKSolver's own pieces: its objective is mink's, reset starts cold, solve_ik keeps a few
solvers and follows mink's defaults (the velocities themselves: test_solve_api.py)."""

from __future__ import annotations

import mink
import numpy as np
import pytest

from qpretarget.solvers import IKSolver, solve_ik
from qpretarget.solvers import ik_solver as ik_solver_module
from qpretarget.tasks import DipTask, FingertipTask, PalmPoseTask


@pytest.fixture
def problem(load_robot):
    robot = load_robot("shadow_ur10")
    rng = np.random.default_rng(3)
    q = np.clip(robot.initial_q() + rng.normal(0.0, 0.2, robot.nq), robot.lower, robot.upper)
    configuration = mink.Configuration(robot.model, q)
    goal = mink.Configuration(robot.model, np.clip(q + rng.normal(0.0, 0.1, robot.nq),
                                                   robot.lower, robot.upper))
    tasks = [FingertipTask(robot, "index", lm_damping=0.5),
             DipTask(robot, "ring", cost=[0.2, 0.3, 0.4]), PalmPoseTask(robot, lm_damping=0.2)]
    for task in tasks:
        task.set_target_from_configuration(goal)
    posture = mink.PostureTask(robot.model, cost=0.05, lm_damping=1.0)
    posture.set_target(robot.initial_q())
    return robot, configuration, [*tasks, posture]


def test_the_objective_is_minks_entry_for_entry(problem) -> None:
    """H and c against mink.build_ik's, with a damping large enough that adding it to the
    wrong entries would show (measured 1e-16 relative)."""
    _, configuration, tasks = problem
    H, c = IKSolver(configuration, tasks, damping=0.3).objective()
    reference = mink.build_ik(configuration, tasks, 0.01, damping=0.3)
    np.testing.assert_allclose(H, reference.P, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(c, reference.q, rtol=1e-12, atol=1e-14)


def test_reset_drops_the_back_ends_warm_start(problem) -> None:
    _, configuration, tasks = problem
    solver = IKSolver(configuration, tasks, solver="daqp")
    solver.solve(0.01)
    assert solver.backend.previous is not None
    solver.reset()
    assert solver.backend.previous is None


def test_solve_ik_keeps_the_last_eight_solvers_most_recent_first(problem) -> None:
    _, configuration, tasks = problem
    ik_solver_module._SOLVER_CACHE.clear()
    lists = [[tasks[3]] * (k + 1) for k in range(9)]  # nine different task lists
    for task_list in lists:
        solve_ik(configuration, task_list, 0.01, "daqp")
    cache = ik_solver_module._SOLVER_CACHE
    assert len(cache) == 8
    kept = [entry[1][1] for entry in cache.values()]
    assert tuple(lists[0]) not in kept and tuple(lists[-1]) == kept[-1]
    # Using one again makes it the most recent, so the next new one evicts another.
    first_kept = next(iter(cache.values()))[0]
    solve_ik(configuration, lists[1], 0.01, "daqp")
    assert next(reversed(cache.values()))[0] is first_kept
    ik_solver_module._SOLVER_CACHE.clear()


def test_solve_ik_checks_the_limits_as_mink_does_by_default(problem) -> None:
    """mink.solve_ik's safety_break is False: outside its limits, the configuration is only
    logged; True raises mink's NotWithinConfigurationLimits."""
    robot, _, tasks = problem
    outside = robot.initial_q()
    outside[robot.finger_qpos["index"][0]] = robot.upper[robot.finger_qpos["index"][0]] + 0.1
    configuration = mink.Configuration(robot.model, outside)
    velocity = solve_ik(configuration, tasks, 0.01, "daqp", limits=[])
    np.testing.assert_allclose(velocity, mink.solve_ik(configuration, tasks, 0.01, "daqp",
                                                       limits=[]), rtol=1e-9, atol=1e-12)
    with pytest.raises(mink.NotWithinConfigurationLimits):
        solve_ik(configuration, tasks, 0.01, "daqp", safety_break=True)
