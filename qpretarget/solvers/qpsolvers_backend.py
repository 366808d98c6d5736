"""Any solver of ``qpsolvers.available_solvers``, through ``qpsolvers.solve_problem``."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

from .backend import Capabilities, QPBackend, QPResult, finite_bounds, objective_scale


class QpsolversBackend(QPBackend):
    """Any solver of ``qpsolvers.available_solvers``, through ``qpsolvers.solve_problem``.

    Its :attr:`capabilities` are the solver's (:meth:`capabilities_of`): qpsolvers sets
    a solver up anew at every call, so nothing is kept between solves (the previous
    solution goes in as ``initvals``, which a solver may ignore).

    Example:
        >>> QpsolversBackend("quadprog").capabilities.exact
        True
    """

    finite_when_found = True
    library = "qpsolvers"

    def __init__(self, solver: str, **options: Any):
        super().__init__(**options)
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.name = solver
        self.capabilities = self.capabilities_of(solver)

    @classmethod
    def capabilities_of(cls, solver: str) -> Capabilities:
        """What ``solver`` can do through qpsolvers: the properties of the solver itself
        (``exact``, ``dependent_equalities``) as our back-end of that name declares them,
        none of what our back-ends add (a kept workspace, a warm start, a real-time loop).

        Example:
            >>> QpsolversBackend.capabilities_of("daqp").dependent_equalities
            True
            >>> QpsolversBackend.capabilities_of("daqp").real_time
            False
        """
        from .registry import built_in_backend

        ours = built_in_backend(solver)
        if ours is None:
            return cls.capabilities
        return dataclasses.replace(cls.capabilities, exact=ours.capabilities.exact,
                                   dependent_equalities=ours.capabilities.dependent_equalities)

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        invalid = self._invalid(H, c, lower, upper, A, b, G, h)
        if invalid is not None:
            return invalid
        qpsolvers = self._qpsolvers
        scale = objective_scale(H)
        problem = qpsolvers.Problem(H * scale, c * scale, G, h, A, b, finite_bounds(lower),
                                    finite_bounds(upper))
        started = time.perf_counter()
        try:
            solution = qpsolvers.solve_problem(problem, solver=self.name,
                                               initvals=self.previous, **self.options)
        except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
            return self._finish(None, False, 0, started, f"{self.name} raised {error!r}",
                            lower, upper, A, b, G, h)
        return self._finish(solution.x, bool(solution.found), 0, started,
                            "found" if solution.found else "not found",
                            lower, upper, A, b, G, h)
