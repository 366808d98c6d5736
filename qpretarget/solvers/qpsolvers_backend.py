"""Any solver of ``qpsolvers.available_solvers``, through ``qpsolvers.solve_problem``."""

from __future__ import annotations

import time
from typing import Any

from .backend import QPBackend, QPResult, finite_bounds, objective_scale


class QpsolversBackend(QPBackend):
    """Any solver of ``qpsolvers.available_solvers``, through ``qpsolvers.solve_problem``."""

    finite_when_found = True

    def __init__(self, solver: str, **options: Any):
        super().__init__(**options)
        import qpsolvers

        self._qpsolvers = qpsolvers
        self.name = solver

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
