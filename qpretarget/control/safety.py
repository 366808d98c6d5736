"""What a QP controller does with a solve's outcome: project it, or hold the configuration.

One policy for every QP controller and every back-end, ours or a user's:

* a failed solve (no solution, or a non-finite one) moves nothing: the step is zero, the
  configuration is held, ``stats.failed_solves`` counts it and a
  :class:`~qpretarget.exceptions.SolverFailureWarning` says so;
* a solution outside its box bounds by more than rounding (OSQP at its default tolerances
  lands up to 1e-3 rad outside) is projected onto them and counted in
  ``stats.projected_solves``;
* in a strict hierarchy, a level below the first that fails keeps the level above's step
  (counted in ``stats.failed_solves``, warned).

So no solver can make a controller's output NaN or leave the joint limits.

Example:
    >>> import numpy as np
    >>> from qpretarget.control.base import ControllerStats
    >>> from qpretarget.solvers import QPResult
    >>> stats = ControllerStats()
    >>> result = QPResult(np.array([2.0]), True, primal_residual=1.0)
    >>> step_from(result, np.array([-1.0]), np.array([1.0]), stats, "daqp").tolist()
    [1.0]
    >>> stats.projected_solves
    1
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from ..exceptions import SolverFailureWarning
from ..solvers.backend import clip
from .base import CLAMP_COUNT_TOLERANCE, ControllerStats


def _warn(solver: str, status: str, consequence: str) -> None:
    # stacklevel 5: _warn, step_from, solve_iteration, Controller.step, and the caller of
    # step, the line the user wrote.
    warnings.warn(
        f"{solver} failed ({status}); {consequence}. Try another solver or tighter "
        "solver_options.", SolverFailureWarning, stacklevel=5)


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
        _warn(solver, result.status, "a level that failed keeps the solution of the level "
              "above it")
    stats.basis_retries += getattr(result, "basis_retries", 0)
    residual = result.primal_residual
    if residual > CLAMP_COUNT_TOLERANCE or getattr(result, "projected", False):
        stats.projected_solves += 1
    elif residual <= 0.0:
        return x  # inside its box already (the common case): nothing to clip
    return clip(x, lower, upper, out=x)
