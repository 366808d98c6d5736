"""The back-end registry (``qpretarget.solvers.registry``): a user's back-end that qpsolvers
does not know registers with one call and is then a solver like the others, and every
question about what a solver can do is answered by its back-end's declared capabilities."""

from __future__ import annotations

import time

import numpy as np
import pytest
import qpsolvers

from qpretarget.apps.bench import BENCH_SOLVERS, EXACT_SOLVERS
from qpretarget.control import make_controller
from qpretarget.control.hierarchy import MEASURED_ON_THE_REAL_STREAM, REAL_TIME_SOLVERS
from qpretarget.exceptions import (
    InvalidParameter,
    IterativeSolverDeadlineWarning,
    SolverNotInstalled,
)
from qpretarget.solvers import (
    BACKENDS,
    SOLVERS_TAKING_DEPENDENT_EQUALITIES,
    Capabilities,
    DeclaredValues,
    QPBackend,
    QPResult,
    SolverNames,
    backend_capabilities,
    backend_class,
    installed_solvers,
    make_backend,
    register_backend,
    registered_backend,
    unregister_backend,
)
from qpretarget.targets import Targets

#: The user's solver name, which qpsolvers does not know.
USER_SOLVER = "numpy-box-qp"


def box_qp(H: np.ndarray, c: np.ndarray, lower: np.ndarray,
           upper: np.ndarray) -> tuple[np.ndarray | None, int]:
    r""":math:`\min \tfrac12 x^T H x + c^T x` on :math:`l \le x \le u` (H positive definite),
    by a primal active-set method: exact, in a finite number of steps.

    From a feasible start, each step minimises over the free variables with the others held
    at their bounds; a bound in the way stops the step there and holds that variable; at a
    minimiser of the free variables, the held variable whose bound pulls the wrong way (its
    multiplier's sign) is freed, until none does.
    """
    n = c.shape[0]
    x = np.clip(np.zeros(n), lower, upper)
    at_lower, at_upper = x <= lower, x >= upper
    scale = float(np.abs(c).max() + np.abs(H).max()) if n else 1.0
    for iteration in range(1, 10 * n + 10):
        free = ~(at_lower | at_upper)
        step = np.zeros(n)
        if free.any():
            step[free] = np.linalg.solve(H[np.ix_(free, free)], -(H @ x + c)[free])
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(step > 0, (upper - x) / step,
                            np.where(step < 0, (lower - x) / step, np.inf))
        blocking = int(np.argmin(room)) if n else 0
        if n and room[blocking] < 1.0:
            x += room[blocking] * step
            if step[blocking] > 0:
                x[blocking], at_upper[blocking] = upper[blocking], True
            else:
                x[blocking], at_lower[blocking] = lower[blocking], True
            continue
        x += step
        gradient = H @ x + c
        # A held variable whose gradient points into its box would lower the cost if freed.
        pull = np.where(at_lower, -gradient, 0.0) + np.where(at_upper, gradient, 0.0)
        worst = int(np.argmax(pull)) if n else 0
        if not n or pull[worst] <= 1e-14 * scale:
            return x, iteration
        at_lower[worst] = at_upper[worst] = False
    return None, iteration


class NumpyBoxQP(QPBackend):
    """A user's back-end: the exact box-QP solver :func:`box_qp`, rows refused."""

    name = USER_SOLVER
    capabilities = Capabilities(exact=True, equalities=False, inequalities=False)

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        started = time.perf_counter()
        x, iterations = box_qp(H, c, lower, upper)
        return self._finish(x, x is not None, iterations, started,
                            "solved" if x is not None else "iteration limit", lower, upper)


@pytest.fixture
def user_backend():
    """The user's back-end, registered with one call for the test and removed after it."""
    assert USER_SOLVER not in qpsolvers.available_solvers
    register_backend(NumpyBoxQP)
    try:
        yield NumpyBoxQP
    finally:
        unregister_backend(USER_SOLVER)


def test_box_qp_gives_quadprogs_answers() -> None:
    rng = np.random.default_rng(0)
    quadprog = make_backend("quadprog")
    for _ in range(50):
        n = int(rng.integers(1, 9))
        rows = rng.normal(size=(n + 2, n))
        H, c = rows.T @ rows + 1e-3 * np.eye(n), rng.normal(size=n)
        lower, upper = -rng.uniform(0.0, 1.0, n), rng.uniform(0.0, 1.0, n)
        x, _ = box_qp(H, c, lower, upper)
        np.testing.assert_allclose(x, quadprog.solve(H, c, lower, upper).x, atol=1e-12)


def test_a_users_backend_is_a_solver_like_the_others(user_backend) -> None:
    assert USER_SOLVER in installed_solvers()
    assert type(make_backend(USER_SOLVER)) is NumpyBoxQP
    assert backend_class(USER_SOLVER) is NumpyBoxQP
    assert backend_capabilities(USER_SOLVER).exact
    # The live views of the registry see it, by what it declares.
    assert USER_SOLVER in BENCH_SOLVERS and USER_SOLVER in EXACT_SOLVERS
    assert USER_SOLVER not in REAL_TIME_SOLVERS
    assert USER_SOLVER not in SOLVERS_TAKING_DEPENDENT_EQUALITIES
    assert USER_SOLVER not in MEASURED_ON_THE_REAL_STREAM
    # There is no qpsolvers route for it.
    with pytest.raises(InvalidParameter, match="persistent=True"):
        make_backend(USER_SOLVER, persistent=False)


def test_unregistering_removes_it_everywhere(user_backend) -> None:
    unregister_backend(USER_SOLVER)
    try:
        assert USER_SOLVER not in installed_solvers() and USER_SOLVER not in BENCH_SOLVERS
        with pytest.raises(SolverNotInstalled):
            make_backend(USER_SOLVER)
    finally:
        register_backend(NumpyBoxQP)  # for the fixture's own clean-up
    with pytest.raises(InvalidParameter, match="registered ones"):
        unregister_backend("no-such-solver")


def test_qp_weighted_with_a_users_backend_steps_as_with_quadprog(user_backend,
                                                                 load_robot) -> None:
    """The same ``qp-weighted`` steps, to rounding, with the user's exact box-QP solver and
    with quadprog: built by name, as any solver is."""
    robot = load_robot("shadow_hand")
    ours = make_controller("qp-weighted", robot, solver=USER_SOLVER)
    reference = make_controller("qp-weighted", robot, solver="quadprog")
    rng = np.random.default_rng(3)
    q_ours = q_reference = robot.initial_q()
    worst, moved = 0.0, 0.0
    for _ in range(8):
        goal = np.clip(robot.initial_q() + rng.normal(0.0, 0.4, robot.nq), robot.lower,
                       robot.upper)
        targets = Targets(robot.hand_frame_keypoints(goal))
        for _ in range(3):
            q_ours = ours.step(q_ours, targets, 0.01)
            q_reference = reference.step(q_reference, targets, 0.01)
        moved = max(moved, float(np.abs(q_reference - robot.initial_q()).max()))
        worst = max(worst, float(np.abs(q_ours - q_reference).max()))
    print(f"max |q_ours - q_quadprog| {worst:.1e} rad over motions up to {moved:.2f} rad")
    assert ours.stats.failed_solves == 0 and reference.stats.failed_solves == 0
    # The joints moved, and bounds stopped some of box_qp's steps (more than one iteration
    # a solve): the comparison shows something. Measured: 2.1e-14 rad.
    assert moved > 0.1 and ours.stats.solver_iterations > ours.stats.steps
    assert worst <= 1e-12


def test_a_problem_with_rows_the_backend_does_not_take_is_refused(user_backend,
                                                                  load_robot) -> None:
    robot = load_robot("shadow_hand")
    targets = Targets(robot.hand_frame_keypoints())
    with pytest.warns(IterativeSolverDeadlineWarning, match="not measured"):
        hierarchy = make_controller("qp-hierarchy", robot, solver=USER_SOLVER)
    with pytest.raises(InvalidParameter, match="takes no equality rows"):
        hierarchy.step(robot.initial_q(), targets, 0.01)


def test_registered_backend_puts_back_what_was_there() -> None:
    class Zero(QPBackend):
        name = "daqp"

        def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
            return self._finish(np.zeros_like(c), True, 0, time.perf_counter(), "zero",
                                lower, upper)

    original = BACKENDS["daqp"]
    with registered_backend(Zero):
        assert type(make_backend("daqp")) is Zero
        assert backend_capabilities("daqp") == Capabilities()  # it declares nothing
        assert "daqp" not in REAL_TIME_SOLVERS
        # The qpsolvers route still has DAQP's own properties.
        assert backend_capabilities("daqp", persistent=False).dependent_equalities
    assert BACKENDS["daqp"] is original and "daqp" in REAL_TIME_SOLVERS


def test_capabilities_must_be_declared_as_capabilities() -> None:
    class Careless(QPBackend):
        name = "careless"
        capabilities = {"exact": True}  # type: ignore[assignment]

        def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
            raise NotImplementedError

    with pytest.raises(InvalidParameter, match="Capabilities"):
        register_backend(Careless)
    assert "careless" not in BACKENDS


def test_views_refuse_unknown_capabilities() -> None:
    with pytest.raises(InvalidParameter, match="exactness"):
        SolverNames(exactness=True)
    with pytest.raises(InvalidParameter, match="real_time_measurement"):
        DeclaredValues("measurement")


def test_views_are_sequences_and_sets() -> None:
    exact = SolverNames(exact=True)
    assert exact[0] == "daqp" and list(exact) == sorted(exact)
    assert exact <= SolverNames() and {"daqp", "quadprog"} <= set(exact)
    assert exact & {"quadprog", "osqp"} == {"quadprog"} and exact | {"x"} >= {"daqp", "x"}
    assert len(REAL_TIME_SOLVERS) == len(list(REAL_TIME_SOLVERS))
    assert dict(MEASURED_ON_THE_REAL_STREAM) == {
        "osqp": backend_capabilities("osqp").real_time_measurement}


def test_every_registered_backend_declares_capabilities_and_a_library() -> None:
    for name, cls in BACKENDS.items():
        assert isinstance(cls.capabilities, Capabilities), name
        assert cls.is_installed() == (name in installed_solvers()), name
