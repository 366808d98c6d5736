r"""Strict task priorities: one QP per level, the levels above kept as equality constraints.

Level :math:`k` (tasks :math:`T_k`, weighted rows :math:`R_k = [W_t J_t]_{t \in T_k}`,
errors :math:`r_k`) solves

.. math::

    \Delta q_k = \arg\min_{\Delta q} \| R_k \Delta q - r_k \|^2
        + (\lambda + \mu_k) \|\Delta q\|^2
    \quad\text{s.t.}\quad l \le \Delta q \le u,\ G \Delta q \le h,\
    C_{<k}\, \Delta q = C_{<k}\, \Delta q_{k-1}

where the rows of :math:`C_{<k}` span those of :math:`[A_c; R_1; \dots; R_{k-1}]`
(:math:`A_c`: the hard tasks, imposed as :math:`A_c \Delta q = -\alpha e_c` at level 1).
Because a least-squares objective is strictly convex in its task velocity
:math:`R_j \Delta q`, the optimal set of level :math:`j` within the bounds is exactly
:math:`\{\Delta q : R_j \Delta q = R_j \Delta q_j\}`, so each level is solved in the set of
optimal solutions of the levels above, with the limits hard at every level: changing or
adding a lower-level task never changes a higher level's residual (to the solver's
tolerance). mink offers weights only; the paper's null-space method has no inequalities.

A back-end that declares ``dependent_equalities`` (DAQP: it drops linearly dependent
equalities itself; :class:`~qpretarget.solvers.backend.Capabilities`) takes the kept rows as
they are; the others get an orthonormal basis of them from an SVD. A level below the first
whose solve fails keeps the level above's solution (counted in the result); with a back-end
that took the rows as they are, it is first solved again on a basis of the same rows
(``basis_retries``).

Example:
    >>> import mink
    >>> import numpy as np
    >>> from qpretarget.models import load_model
    >>> from qpretarget.solvers import solve_ik
    >>> from qpretarget.tasks import DipTask, FingertipTask
    >>> robot = load_model("shadow_hand")
    >>> configuration = mink.Configuration(robot.model, robot.initial_q())
    >>> tip, dip = FingertipTask(robot, "index"), DipTask(robot, "index")
    >>> goal = mink.Configuration(robot.model, robot.initial_q() + 0.05)
    >>> tip.set_target_from_configuration(goal)
    >>> dip.set_target(dip.position(goal) + [0.0, 0.003, 0.0])   # out of reach with the tip
    >>> velocity = solve_hierarchy(configuration, [[tip], [dip]], 0.01, "daqp")
    >>> tip_only = solve_ik(configuration, [tip], 0.01, "daqp", damping=1e-12)
    >>> J = tip.compute_jacobian(configuration)
    >>> bool(np.allclose(J @ velocity, J @ tip_only, atol=1e-8))   # the DIP leaves the tip be
    True
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import mink
import numpy as np

from ..exceptions import InvalidParameter, NoSolutionFound
from ..tasks.keypoint_position_task import KeypointPositionTask
from .backend import (
    MAX_PROJECTION,
    QPBackend,
    QPResult,
    box_excess,
    check_rows_taken,
    clip,
    guarded_solve,
)
from .ik_solver import RebuiltWhenCopied, cached_solver
from .registry import SolverNames, make_backend
from .rows import Equalities, row_writers, split_limits

#: The registered solvers whose back-end declares that it solves equality rows that are
#: linearly dependent (but consistent) correctly, so the hierarchy skips reducing them to
#: a basis (``Capabilities.dependent_equalities``; a live view of the registry).
SOLVERS_TAKING_DEPENDENT_EQUALITIES = SolverNames(dependent_equalities=True)

#: Slack [rad or m] on the box bounds of the levels below the first: the bounds a higher
#: level left active are implied by the kept equalities, and rounding then makes them look
#: violated and dependent, which quadprog reports as infeasible. The result is clipped back
#: into the true bounds.
BOUND_SLACK = 1e-10


def points_at_level_boundaries(levels: Sequence[Sequence[Any]]) -> list[list[Any]]:
    """Each level's tasks, keypoint tasks last in the 1st, 3rd, ... level, first in the others.

    A level's last keypoint tasks and the next level's first are then neighbours in the
    stacked rows, one run for :func:`~qpretarget.solvers.rows.row_writers`. The order
    within a level changes nothing but rounding (its Gram matrix is a sum over its rows).

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> from qpretarget.tasks import DipTask, FingertipTask, PalmPoseTask
        >>> robot = load_model("shadow_ur10")
        >>> posture = mink.PostureTask(robot.model, cost=1e-3)
        >>> levels = [[FingertipTask(robot, "index"), PalmPoseTask(robot)],
        ...           [posture, DipTask(robot, "index")],
        ...           [DipTask(robot, "ring"), posture], [DipTask(robot, "thumb"), posture]]
        >>> for level in points_at_level_boundaries(levels):
        ...     print([type(task).__name__ for task in level])
        ['PalmPoseTask', 'FingertipTask']
        ['DipTask', 'PostureTask']
        ['PostureTask', 'DipTask']
        ['DipTask', 'PostureTask']
    """
    ordered = []
    for index, level in enumerate(levels):
        points = [task for task in level if isinstance(task, KeypointPositionTask)]
        others = [task for task in level if not isinstance(task, KeypointPositionTask)]
        ordered.append(others + points if index % 2 == 0 else points + others)
    return ordered


def row_basis(rows: np.ndarray, tolerance: float) -> np.ndarray:
    """An orthonormal basis (r, n) of the row space of ``rows`` (relative cut-off).

    Example:
        >>> row_basis(np.array([[1.0, 0.0], [2.0, 0.0]]), 1e-9).shape
        (1, 2)
    """
    if rows.shape[0] == 0:
        return rows
    _, singular, vt = np.linalg.svd(rows, full_matrices=False)
    rank = int(np.sum(singular > tolerance * max(singular[0], 1e-300)))
    return vt[:rank]


@dataclass
class HierarchyResult:
    """Outcome of one hierarchical solve.

    Attributes:
        x: The step of the lowest level solved (n,), or None when level 1 failed.
        found: Whether level 1 was solved.
        level_solutions: Each level's step, in order (a failed level repeats the one above).
        failed_levels: Levels below the first whose solve failed (they kept the level
            above's step).
        basis_retries: Levels solved again on an orthonormal basis of the kept rows.
        iterations / solve_time: Summed over the levels.
        status: The last level's solver status.
        failed_status: The first failed level's number (1 is the top) and its solver's
            status, ``"level 2: primal infeasible"``; empty when no level failed. (The
            last level's ``status`` may read "solved" after a level above it failed.)
        primal_residual: Largest box violation of ``x`` before clipping.
        projected: Whether any level's answer was clipped into the box by more than
            rounding (1e-9).
        box_excess: The most any level's answer left the box by before clipping (0 when
            none did).
    """

    x: np.ndarray | None
    found: bool
    level_solutions: list[np.ndarray] = field(default_factory=list)
    failed_levels: int = 0
    basis_retries: int = 0
    iterations: int = 0
    solve_time: float = 0.0
    status: str = ""
    failed_status: str = ""
    primal_residual: float = float("nan")
    projected: bool = False
    box_excess: float = 0.0


class HierarchicalIKSolver(RebuiltWhenCopied):
    """A reusable strict hierarchy: levels of mink tasks, hard limits at every level.

    Args:
        configuration: The ``mink.Configuration`` the tasks read.
        levels: Task lists, highest priority first.
        limits: mink limits (None: one ``mink.ConfigurationLimit``), hard at every level.
        constraints: Hard tasks, imposed at level 1 and kept below it.
        solver: A solver of :func:`~qpretarget.solvers.installed_solvers` whose back-end
            takes equality rows (with more than one level); each level keeps a back-end
            of its own, so that its workspace and warm start last from solve to solve.
        damping: Tikhonov damping at every level [cost]/[rad]^2.
        rank_tolerance: Relative singular-value cut-off of the kept rows' basis.
        persistent / solver_options: As :class:`~qpretarget.solvers.IKSolver`.

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> from qpretarget.tasks import FingertipTask
        >>> robot = load_model("shadow_hand")
        >>> configuration = mink.Configuration(robot.model, robot.initial_q())
        >>> tip = FingertipTask(robot, "thumb")
        >>> tip.set_target_from_configuration(configuration)
        >>> posture = mink.PostureTask(robot.model, cost=1e-3)
        >>> posture.set_target_from_configuration(configuration)
        >>> solver = HierarchicalIKSolver(configuration, [[tip], [posture]])
        >>> result = solver.compute_step(0.01)
        >>> result.found, len(result.level_solutions)
        (True, 2)
    """

    def __init__(self, configuration: mink.Configuration, levels: Sequence[Sequence[Any]],
                 limits: Sequence[Any] | None = None,
                 constraints: Sequence[Any] | None = None, solver: str = "daqp",
                 damping: float = 1e-12, rank_tolerance: float = 1e-9,
                 persistent: bool = True, solver_options: dict[str, Any] | None = None):
        if not levels or any(len(level) == 0 for level in levels):
            raise InvalidParameter("levels must be a non-empty list of non-empty task lists.")
        if not (np.isfinite(rank_tolerance) and rank_tolerance > 0):
            raise InvalidParameter(f"rank_tolerance must be > 0, got {rank_tolerance}.")
        self.configuration = configuration
        self.levels = [list(level) for level in levels]
        self.limits = None if limits is None else list(limits)
        self.constraints = list(constraints or [])
        self.solver = solver
        self.damping = float(damping)
        self.rank_tolerance = float(rank_tolerance)
        options = dict(solver_options or {})
        self.backends: list[QPBackend] = [make_backend(solver, persistent=persistent,
                                                       **options)
                                          for _ in self.levels]
        self.last_result: HierarchyResult | None = None
        self._build()

    def _build(self) -> None:
        """The row writers, limits and buffers, with their views (also after a copy)."""
        configuration = self.configuration
        self._box, self._inequalities = split_limits(self.limits, configuration)
        self._equalities = Equalities(self.constraints, configuration)
        nv = configuration.model.nv
        # Keypoint tasks at the end of one level and the start of the next make one run,
        # written in one pass at the upper level (each Python call counts at 1 kHz). Only
        # where a level's rows lie in the buffer changes, not what they are.
        ordered = points_at_level_boundaries(self.levels)
        writers = row_writers([task for level in ordered for task in level], configuration)
        level_of_task = [index for index, level in enumerate(ordered) for _ in level]
        task_rows = [writer.rows // len(writer.tasks) for writer in writers
                     for _ in writer.tasks]
        bounds, start, position = [], 0, 0
        for level in ordered:
            count = sum(task_rows[position:position + len(level)])
            bounds.append((start, start + count))
            start, position = start + count, position + len(level)
        # Every level's rows in one buffer, one level after the other, so that the kept
        # rows of a level are a slice of it, not a new stack.
        # The last column holds the negated errors: one product per level gives H and c.
        self._stacked = np.zeros((start, nv + 1))
        self._rows, self._errors = self._stacked[:, :nv], self._stacked[:, nv]
        slices: list[list[tuple]] = [[] for _ in ordered]
        offset, position = 0, 0
        for writer in writers:
            stop = offset + writer.rows
            levels = sorted(set(level_of_task[position:position + len(writer.tasks)]))
            # The levels below the first that the writer's rows reach: (level, first row,
            # last row) within the writer's rows, for their share of its LM term.
            shares = [(later, bounds[later][0] - offset, min(bounds[later][1], stop) - offset)
                      for later in levels[1:]]
            slices[levels[0]].append((writer.write, self._rows[offset:stop],
                                      self._errors[offset:stop], writer, shares))
            offset, position = stop, position + len(writer.tasks)
        self._gram = np.zeros((len(self.levels), nv + 1, nv + 1))
        # Per level, views made once: its writers, rows, negated errors, Gram matrix (the
        # product's output), H's diagonal in it, and H and c.
        self._levels = []
        for index, (level_slices, (first, last)) in enumerate(zip(slices, bounds,
                                                                  strict=True)):
            gram = self._gram[index]
            self._levels.append((level_slices, first, last, self._stacked[first:last].T,
                                 self._errors[first:last], gram,
                                 gram.reshape(-1)[: nv * (nv + 2): nv + 2],
                                 gram[:nv, :nv], gram[:nv, nv]))
        # The LM terms that a level's rows got from a writer of a level above (this step).
        self._carried_lm = [0.0] * len(ordered)
        self.lower, self.upper = self._box.lower, self._box.upper
        self._slack_lower, self._slack_upper = np.zeros(nv), np.zeros(nv)
        self._above, self._below = np.zeros(nv), np.zeros(nv)
        capabilities = self.backends[0].capabilities
        self._reduce = not capabilities.dependent_equalities
        check_rows_taken(self.backends[0],
                         equalities=bool(self.constraints) or len(self.levels) > 1,
                         inequalities=bool(self._inequalities.limits))

    #: What a copy is made of: the arguments and each level's back-end.
    _COPIED = ("configuration", "levels", "limits", "constraints", "solver", "damping",
               "rank_tolerance", "backends", "last_result")

    def reset(self) -> None:
        """Drop every level's workspace and warm start."""
        for backend in self.backends:
            backend.reset()

    def _level_objective(self, level: int) -> tuple[np.ndarray, np.ndarray]:
        slices, _, _, stacked_t, errors, gram, diagonal, H, c = self._levels[level]
        lm_term = self._carried_lm[level]
        for write, writer_rows, writer_errors, writer, shares in slices:
            term = write(writer_rows, writer_errors)
            for later, first_row, last_row in shares:
                share = writer.lm_term_of_rows(first_row, last_row)
                self._carried_lm[later] = share
                term -= share
            lm_term += term
        np.negative(errors, out=errors)
        np.matmul(stacked_t, stacked_t.T, out=gram)
        diagonal += self.damping + lm_term
        return H, c

    def compute_step(self, dt: float, velocity_dt: float | None = None) -> HierarchyResult:
        """Solve the levels in turn at the configuration; never raises on a failed solve."""
        lower, upper = self._box.compute(dt, velocity_dt)
        G, h = self._inequalities.compute(dt) if self._inequalities.limits else (None, None)
        A_hard, b_hard = self._equalities.compute() if self.constraints else (None, None)
        nv = self.configuration.model.nv
        # The lower levels' bounds, with their rounding slack (see BOUND_SLACK).
        self._slack_bounds = (np.subtract(lower, BOUND_SLACK, out=self._slack_lower),
                              np.add(upper, BOUND_SLACK, out=self._slack_upper))
        result = HierarchyResult(None, False)
        solution = np.zeros(nv)
        kept = None if A_hard is None else A_hard
        for level in range(len(self.levels)):
            H, c = self._level_objective(level)
            start, stop = self._levels[level][1:3]
            if level == 0:
                A, b = A_hard, b_hard
            else:
                A = kept
                b = A @ solution
            candidate = self._solve_level(level, H, c, lower, upper, A, b, G, h, result)
            if candidate is not None:
                excess = box_excess(candidate, lower, upper, self._above, self._below)
                if not excess <= MAX_PROJECTION:
                    # A wrong answer, not an inaccurate one: the level failed.
                    candidate = None
                    result.status = (f"{result.status}, but the solution leaves its bounds "
                                     f"by more than {MAX_PROJECTION:g}")
            if candidate is None:
                if level == 0:
                    self.last_result = result
                    return result
                result.failed_levels += 1
                if not result.failed_status:
                    result.failed_status = f"level {level + 1}: {result.status}"
            else:
                if level == 0:
                    result.primal_residual = max(excess, 0.0)
                if excess > 1e-9:
                    result.projected = True
                    result.box_excess = max(result.box_excess, excess)
                # Inside the box (the common case) there is nothing to clip.
                solution = candidate if excess <= 0.0 else clip(candidate, lower, upper,
                                                                out=candidate)
            result.level_solutions.append(solution.copy())
            if level == 0:
                result.found = True
            if level == len(self.levels) - 1:
                break  # no level below needs this one's optimum as a constraint
            rows = self._rows[start:stop]
            if self._reduce:
                stacked = rows if kept is None else np.vstack([kept, rows])
                kept = row_basis(stacked, self.rank_tolerance)
                if kept.shape[0] >= nv:
                    break  # no freedom left for the levels below
            elif A_hard is None:
                kept = self._rows[:stop]
            else:
                kept = np.vstack([A_hard, self._rows[:stop]])
        result.x = solution
        self.last_result = result
        return result

    def _solve_level(self, level: int, H, c, lower, upper, A, b, G, h,
                     result: HierarchyResult) -> np.ndarray | None:
        """One level's step, or None when it fails (after a retry on a basis with DAQP)."""
        backend = self.backends[level]
        low, high = self._slack_bounds if level else (lower, upper)
        outcome: QPResult = guarded_solve(backend, H, c, low, high, A, b, G, h)
        result.iterations += outcome.iterations
        result.solve_time += outcome.solve_time
        result.status = outcome.status
        if outcome.found:
            return outcome.x
        if level and not self._reduce:
            # DAQP takes dependent equality rows, but now and then (measured: 3 in 1,500
            # steps on the real stream) calls them infeasible together with the bounds
            # they make active. A basis of the same rows is exact.
            result.basis_retries += 1
            basis = row_basis(A, self.rank_tolerance)
            outcome = guarded_solve(backend, H, c, low, high, basis,
                                    basis @ result.level_solutions[-1], G, h)
            result.iterations += outcome.iterations
            result.solve_time += outcome.solve_time
            result.status = outcome.status
            if outcome.found:
                return outcome.x
        return None

    def solve(self, dt: float) -> np.ndarray:
        """The velocity of the lowest level solved, :math:`\\Delta q / dt` (nv,).

        Raises:
            NoSolutionFound: When level 1 has no solution.
        """
        result = self.compute_step(dt)
        x = result.x
        if not result.found:
            raise NoSolutionFound(self.solver, result)
        assert x is not None  # level 1 was solved
        return x / dt


def solve_hierarchy(configuration: mink.Configuration, levels: Sequence[Sequence[Any]],
                    dt: float, solver: str, damping: float = 1e-12,
                    limits: Sequence[Any] | None = None,
                    constraints: Sequence[Any] | None = None, **kwargs: Any) -> np.ndarray:
    """Strict priorities over ``levels`` (lists of mink tasks), hard limits at every level.

    The arguments are :func:`~qpretarget.solvers.solve_ik`'s, with ``levels`` for
    ``tasks``; the :class:`HierarchicalIKSolver` behind it is kept between calls with the
    same objects. Returns the velocity :math:`\\Delta q / dt`.

    Raises:
        NoSolutionFound: When level 1 has no solution.

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> configuration = mink.Configuration(robot.model, robot.initial_q())
        >>> posture = mink.PostureTask(robot.model, cost=1.0)
        >>> posture.set_target(robot.initial_q())
        >>> solve_hierarchy(configuration, [[posture]], 0.01, "daqp").shape
        (24,)
    """
    built = cached_solver(HierarchicalIKSolver, configuration, levels, limits, constraints,
                          solver, damping, **kwargs)
    return built.solve(dt)
