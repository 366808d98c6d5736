"""ProxQP (proxsuite) with one dense workspace, warm-started with its previous result."""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .backend import (
    INFINITE_BOUND,
    Capabilities,
    QPBackend,
    QPResult,
    finite_bounds,
    objective_scale,
)
from .registry import register_backend

if TYPE_CHECKING:
    from proxsuite import proxqp  # at run time imported in __init__, when a back-end is made


@register_backend
class ProxqpBackend(QPBackend):
    """ProxQP (proxsuite) with one dense workspace, warm-started with its previous result.

    The objective is scaled to unit size (:func:`_objective_scale`). A warm-started solve
    that fails is repeated once from a cold start in a fresh workspace: warm-started from
    an unrelated previous problem, ProxQP reported feasible problems as infeasible.

    Options: ``eps_abs`` (default 1e-9), ``eps_rel`` (default 0), ``max_iter``.
    """

    finite_when_found = True
    # A proxqp.dense.QP (its previous result, the next warm start) cannot be copied:
    # copies set it up anew, the original too (QPBackend.__getstate__).
    fresh_on_copy = ("_qp", "_shape")
    name = "proxqp"
    library = "proxsuite"
    # Iterative (proximal augmented Lagrangian) to eps_abs, warm-started in its kept
    # workspace. qp-hierarchy on the real stream (control/hierarchy.py): step median
    # 0.64 ms, p99 11.5 ms, 1.4 % of steps over 10 ms, 0.12 % of solves failed.
    capabilities = Capabilities(real_time=True, warm_start=True, kept_workspace="_qp")
    option_names = frozenset({"eps_abs", "eps_rel", "max_iter"})

    def __init__(self, eps_abs: float = 1e-9, eps_rel: float = 0.0, max_iter: int = 1000,
                 **options: Any):
        super().__init__(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, **options)
        from proxsuite import proxqp

        self._proxqp = proxqp
        self._qp: proxqp.dense.QP | None = None
        self._shape: tuple[int, int, int] | None = None

    def reset(self) -> None:
        super().reset()
        self._qp = None
        self._shape = None

    def _cold_solve(self, n: int, n_eq: int, n_in: int, *problem: np.ndarray
                    ) -> proxqp.dense.QP:
        """Set a fresh workspace up, solve from a cold start, then turn warm starts on; the
        workspace (also :attr:`_qp`)."""
        proxqp = self._proxqp
        self._qp = qp = proxqp.dense.QP(n, n_eq, n_in, True)
        settings = qp.settings
        settings.eps_abs = self.options["eps_abs"]
        settings.eps_rel = self.options["eps_rel"]
        settings.max_iter = self.options["max_iter"]
        settings.verbose = False
        qp.init(*problem)
        qp.solve()
        # Only now is there a previous result: asking ProxQP to warm-start from it
        # before the first solve reads uninitialised memory (a crash).
        settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._shape = (n, n_eq, n_in)
        return qp

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        invalid = self._invalid(H, c, lower, upper, A, b, G, h)
        if invalid is not None:
            return invalid
        proxqp = self._proxqp
        n = c.shape[0]
        n_eq = 0 if A is None else A.shape[0]
        n_in = 0 if G is None else G.shape[0]
        A_ = np.zeros((0, n)) if A is None else A
        b_ = np.zeros(0) if b is None else b
        C_ = np.zeros((0, n)) if G is None else G
        u_ = np.zeros(0) if h is None else h
        l_ = np.full(n_in, -INFINITE_BOUND)
        lb, ub = finite_bounds(lower), finite_bounds(upper)
        scale = objective_scale(H)
        H, c = H * scale, c * scale
        started = time.perf_counter()
        try:
            if self._shape != (n, n_eq, n_in):
                qp = self._cold_solve(n, n_eq, n_in, H, c, A_, b_, C_, l_, u_, lb, ub)
            else:
                qp = self._qp
                assert qp is not None  # a shape is kept with its workspace
                qp.update(H, c, A_, b_, C_, l_, u_, lb, ub)
                qp.solve()
                if qp.results.info.status != proxqp.QPSolverOutput.PROXQP_SOLVED:
                    qp = self._cold_solve(n, n_eq, n_in, H, c, A_, b_, C_, l_, u_, lb, ub)
        except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
            self._shape = None
            return self._finish(None, False, 0, started, f"proxqp raised {error!r}",
                            lower, upper, A, b, G, h)
        info = qp.results.info
        found = info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
        return self._finish(qp.results.x.copy(), found, info.iter, started,
                            str(info.status),
                            lower, upper, A, b, G, h)
