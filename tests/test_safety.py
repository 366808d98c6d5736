"""The hold-or-project policy of qpretarget.control.safety, branch by branch and counter by
counter, on hand-made solve outcomes (the controllers' use of it is tested in test_qp.py)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from qpretarget.control.base import CLAMP_COUNT_TOLERANCE, ControllerStats
from qpretarget.control.safety import step_from
from qpretarget.exceptions import SolverFailureWarning
from qpretarget.solvers import HierarchyResult, QPResult

LOWER, UPPER = np.array([-1.0, -1.0]), np.array([1.0, 1.0])


def run(result) -> tuple[np.ndarray, ControllerStats, list[warnings.WarningMessage]]:
    stats = ControllerStats()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        step = step_from(result, LOWER.copy(), UPPER.copy(), stats, "daqp")
    return step, stats, caught


def test_a_solution_inside_its_box_is_taken_as_it_is_and_its_iterations_counted() -> None:
    x = np.array([0.25, -0.5])
    step, stats, caught = run(QPResult(x, True, iterations=7, primal_residual=0.0))
    assert step is x and step.tolist() == [0.25, -0.5]
    assert stats.solver_iterations == 7
    assert stats.projected_solves == 0 and stats.failed_solves == 0 and stats.basis_retries == 0
    assert caught == []


@pytest.mark.parametrize("x, found", [(None, False), (np.array([0.5, 0.5]), False),
                                      (None, True)])
def test_a_failed_solve_holds_counts_and_warns_with_the_solvers_words(x, found) -> None:
    step, stats, caught = run(QPResult(x, found, iterations=3, status="exitflag -1"))
    np.testing.assert_array_equal(step, np.zeros(2))
    assert stats.failed_solves == 1 and stats.solver_iterations == 3
    assert len(caught) == 1 and issubclass(caught[0].category, SolverFailureWarning)
    message = str(caught[0].message)
    assert "daqp failed (exitflag -1)" in message and "held" in message
    # The warning points at the code that called step_from, not at the policy itself.
    assert caught[0].filename != step_from.__code__.co_filename


def test_a_failure_without_a_status_says_no_solution() -> None:
    _, _, caught = run(QPResult(None, False, status=""))
    assert "daqp failed (no solution)" in str(caught[0].message)


def test_a_solution_outside_its_box_is_projected_and_counted() -> None:
    x = np.array([1.5, -0.25])
    step, stats, caught = run(QPResult(x, True, primal_residual=0.5))
    assert step.tolist() == [1.0, -0.25]
    assert stats.projected_solves == 1 and stats.failed_solves == 0
    assert caught == []


def test_rounding_outside_the_box_is_clipped_but_not_counted() -> None:
    """Up to CLAMP_COUNT_TOLERANCE outside (DAQP's own tolerance leaves up to 1e-6) the
    answer is clipped back into the box without counting a projection."""
    for excess in (0.5 * CLAMP_COUNT_TOLERANCE, CLAMP_COUNT_TOLERANCE):
        x = np.array([1.0 + excess, 0.0])
        step, stats, _ = run(QPResult(x, True, primal_residual=excess))
        assert step[0] == 1.0 and stats.projected_solves == 0


def test_a_hierarchy_counts_its_failed_levels_retries_and_projections() -> None:
    x = np.array([0.5, 0.5])
    result = HierarchyResult(x, True, failed_levels=2, basis_retries=1, iterations=9,
                             status="exitflag -2", primal_residual=0.0, projected=True)
    step, stats, caught = run(result)
    assert step.tolist() == [0.5, 0.5]
    assert stats.failed_solves == 2 and stats.basis_retries == 1
    assert stats.projected_solves == 1 and stats.solver_iterations == 9
    assert len(caught) == 1 and "keeps the solution of the level above" in str(
        caught[0].message)


def test_a_hierarchy_without_trouble_counts_nothing_but_its_iterations() -> None:
    x = np.array([0.5, 0.5])
    result = HierarchyResult(x, True, iterations=4, primal_residual=0.0)
    _, stats, caught = run(result)
    assert stats.as_dict() == ControllerStats(solver_iterations=4).as_dict()
    assert caught == []


def test_a_controllers_warning_points_at_the_users_call_of_step(load_robot) -> None:
    from qpretarget.control import make_controller
    from qpretarget.solvers import QPBackend
    from qpretarget.targets import Targets

    class NotFound(QPBackend):
        name = "not-found"

        def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
            return QPResult(None, False, status="made to fail")

    robot = load_robot("shadow_hand")
    controller = make_controller("qp-weighted", robot)
    controller.solver_for(False).backend = NotFound()
    q = robot.initial_q()
    with pytest.warns(SolverFailureWarning) as caught:
        controller.step(q, Targets(robot.hand_frame_keypoints(q + 0.05)), 0.01)
    assert caught[0].filename == __file__
