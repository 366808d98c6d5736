"""quadprog (Goldfarb-Idnani dual active set), called directly with reused buffers."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .backend import INFINITE_BOUND, Capabilities, QPBackend, QPResult, objective_scale
from .registry import register_backend


@register_backend
class QuadprogBackend(QPBackend):
    """quadprog (Goldfarb-Idnani dual active set), called directly with reused buffers.

    quadprog takes ``C^T x >= b`` with the equalities first; the box becomes the rows
    ``x >= l`` and ``-x >= -u`` (finite bounds only). The objective is scaled to unit
    size like every back-end's. quadprog needs H positive definite; it raises on a
    semi-definite or infeasible problem, which is reported as a failed solve.
    """

    finite_when_found = True
    name = "quadprog"
    library = "quadprog"
    # An exact dual active-set solver, started cold at every solve. qp-hierarchy on the
    # real stream (control/hierarchy.py): step median 0.53 ms, p99 8.9 ms, 0.5 % of steps
    # over 10 ms, no failed solve.
    capabilities = Capabilities(exact=True, real_time=True)
    option_names = frozenset()  # quadprog's solve takes no settings

    def __init__(self, **options: Any):
        super().__init__(**options)
        import quadprog

        self._quadprog = quadprog
        self._shape: tuple[int, ...] | None = None

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        invalid = self._invalid(H, c, lower, upper, A, b, G, h)
        if invalid is not None:
            return invalid
        n = c.shape[0]
        finite_lower = np.flatnonzero(lower > -INFINITE_BOUND)
        finite_upper = np.flatnonzero(upper < INFINITE_BOUND)
        n_eq = 0 if A is None else A.shape[0]
        n_in = 0 if G is None else G.shape[0]
        shape = (n, n_eq, n_in, finite_lower.size, finite_upper.size)
        if self._shape != shape:
            total = n_eq + n_in + finite_lower.size + finite_upper.size
            self._C = np.zeros((n, total))
            self._b = np.zeros(total)
            self._shape = shape
        C, bound = self._C, self._b
        if n_eq:
            C[:, :n_eq] = A.T
            bound[:n_eq] = b
        if n_in:
            C[:, n_eq:n_eq + n_in] = -G.T
            bound[n_eq:n_eq + n_in] = -h
        start = n_eq + n_in
        box = C[:, start:]
        box[:] = 0.0
        box[finite_lower, np.arange(finite_lower.size)] = 1.0
        box[finite_upper, finite_lower.size + np.arange(finite_upper.size)] = -1.0
        bound[start:start + finite_lower.size] = lower[finite_lower]
        bound[start + finite_lower.size:] = -upper[finite_upper]
        scale = objective_scale(H)
        started = time.perf_counter()
        try:
            # No constraint at all: quadprog takes no C then (an (n, 0) one it refuses).
            constraints = (C, bound, n_eq) if C.shape[1] else ()
            x, *_, iterations, _, _ = self._quadprog.solve_qp(H * scale, -c * scale,
                                                               *constraints)
        except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
            return self._finish(None, False, 0, started, f"quadprog raised {error!r}",
                            lower, upper, A, b, G, h)
        return self._finish(x, True, int(iterations[0]), started, "solved",
                            lower, upper, A, b, G, h)
