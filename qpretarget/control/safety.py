"""What a QP controller does with a solve's outcome: project it, or hold the configuration.

One policy for every QP controller (``qp-weighted``, ``qp-hierarchy``, ``mink-ik``) and every
back-end, ours or a user's; a step never raises for a solver's sake and never returns a
non-finite configuration:

* a failed solve moves nothing: the step is zero, the configuration is held,
  ``stats.failed_solves`` counts it and a
  :class:`~qpretarget.exceptions.SolverFailureWarning` says so. Failed means: the back-end
  raised (its exception is caught by :func:`~qpretarget.solvers.backend.guarded_solve`,
  its words kept in the status), returned None or anything but a result, reported no
  solution, or a solution that is not finite (NaN or infinite, even with success), of the
  wrong size, or outside its box bounds by more than
  :data:`~qpretarget.solvers.backend.MAX_PROJECTION` (a wrong answer, not an inaccurate
  one);
* a solution outside its box bounds by more than rounding
  (:data:`~qpretarget.control.base.CLAMP_COUNT_TOLERANCE`) but at most
  :data:`~qpretarget.solvers.backend.MAX_PROJECTION` (OSQP at its library defaults lands
  up to 3e-3 rad outside) is an inaccurate answer: it is projected onto the box, counted in
  ``stats.projected_solves``, and warned
  (:class:`~qpretarget.exceptions.InaccurateSolutionWarning`) when it is more than
  :data:`QUIET_PROJECTION` (DAQP's primal tolerance) outside; within rounding it is clipped
  silently;
* in a strict hierarchy, a level below the first that fails keeps the level above's step
  (counted in ``stats.failed_solves``, warned).

A failure leaves nothing behind: the next step solves again at the held configuration, so
the controller recovers as soon as the solver does, without ``reset()``. A warning points
at the caller's ``step`` line and its text changes only with the solver's status words, so
Python's default filter shows a repeated failure once, not at every step of the loop.

Example:
    >>> import numpy as np
    >>> from qpretarget.control.base import ControllerStats
    >>> from qpretarget.solvers import QPResult
    >>> stats = ControllerStats()
    >>> inaccurate = QPResult(np.array([1.005]), True, primal_residual=0.005)
    >>> step_from(inaccurate, np.array([-1.0]), np.array([1.0]), stats, "osqp").tolist()
    [1.0]
    >>> wrong = QPResult(np.array([2.0]), True, primal_residual=1.0)
    >>> step_from(wrong, np.array([-1.0]), np.array([1.0]), stats, "osqp").tolist()
    [0.0]
    >>> stats.projected_solves, stats.failed_solves
    (1, 1)
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..exceptions import InaccurateSolutionWarning, SolverFailureWarning
from ..solvers.backend import MAX_PROJECTION, box_excess, clip
from .base import CLAMP_COUNT_TOLERANCE, ControllerStats

#: Projections up to this excess [rad or m] are counted but not warned: DAQP's own primal
#: tolerance (1e-6) leaves its answers up to that far outside (it is the accuracy asked
#: for, and the default path would warn at every few steps otherwise).
QUIET_PROJECTION = 1e-6


def _warn(solver: str, status: str, consequence: str,
          category: type[Warning] = SolverFailureWarning) -> None:
    # stacklevel 5: _warn, step_from, solve_iteration, Controller.step, and the caller of
    # step, the line the user wrote.
    what = "was inaccurate" if category is InaccurateSolutionWarning else "failed"
    warnings.warn(
        f"{solver} {what} ({status}); {consequence}. Try another solver or tighter "
        "solver_options.", category, stacklevel=5)


def step_from(result: Any, lower: np.ndarray, upper: np.ndarray, stats: ControllerStats,
              solver: str) -> np.ndarray:
    """The step to take for a solve's ``result`` (a ``QPResult`` or ``HierarchyResult``).

    Args:
        result: The solve's outcome, with ``x``, ``found``, ``iterations``, ``status`` and
            ``primal_residual`` (a hierarchy's also ``failed_levels``, ``basis_retries``
            and ``projected``).
        lower / upper: The box bounds of that solve.
        stats: The controller's counters, updated here.
        solver: The solver's name, for the warning.

    Returns:
        The step, within ``[lower, upper]``; zeros when the solve failed.
    """
    stats.solver_iterations += result.iterations
    x = result.x
    # A found solution is finite: every back-end is checked for that
    # (qpretarget.solvers.backend.guarded_solve), so no second pass over x here.
    if not result.found or x is None:
        stats.failed_solves += 1
        _warn(solver, result.status or "no solution",
              "the configuration is held for this iteration")
        return np.zeros_like(lower)
    failed_levels = getattr(result, "failed_levels", 0)
    if failed_levels:
        stats.failed_solves += failed_levels
        # The failed level's status: the result's own is the last level's, which may
        # have solved ("osqp failed (solved)" said nothing).
        _warn(solver, getattr(result, "failed_status", "") or result.status,
              "a level that failed keeps the solution of the level above it")
    stats.basis_retries += getattr(result, "basis_retries", 0)
    residual = result.primal_residual
    projected = getattr(result, "projected", False)
    if not projected:
        if residual <= 0.0:
            return x  # inside its box already (the common case): nothing to clip
        if residual <= CLAMP_COUNT_TOLERANCE:
            return clip(x, lower, upper, out=x)  # rounding
    # Beyond rounding, or a back-end that did not say (NaN): how far outside the box?
    excess = box_excess(x, lower, upper) if x.size else 0.0
    if not excess <= MAX_PROJECTION:
        stats.failed_solves += 1
        _warn(solver, "its solution leaves the joint-limit bounds by more than "
              f"{MAX_PROJECTION:g}", "the configuration is held for this iteration")
        return np.zeros_like(lower)
    if projected or residual > CLAMP_COUNT_TOLERANCE or excess > CLAMP_COUNT_TOLERANCE:
        stats.projected_solves += 1
        if max(excess, getattr(result, "box_excess", 0.0)) > QUIET_PROJECTION:
            _warn(solver, "its solution leaves the joint-limit bounds by more than "
                  f"{QUIET_PROJECTION:g}", "it was projected onto them",
                  InaccurateSolutionWarning)
    return clip(x, lower, upper, out=x)
