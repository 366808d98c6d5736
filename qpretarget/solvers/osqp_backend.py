"""OSQP with one persistent workspace: ``setup`` once, then ``update`` and a warm start."""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from .backend import Capabilities, QPBackend, QPResult, box_excess, objective_scale
from .registry import register_backend

if TYPE_CHECKING:
    import osqp  # at run time imported in __init__, when a back-end is made

#: Status of a problem solved without OSQP: no inequality is active at its solution.
MINIMISER_STATUS = "solved without OSQP: no inequality active"

#: Largest equality-row residual [rad or m] of a minimiser taken without OSQP (OSQP's own
#: ``eps_abs`` here).
EQUALITY_TOLERANCE = 1e-10

#: A minimiser outside its bounds by at most this [rad or m] is solved by OSQP without
#: polishing: measured on the real stream, OSQP's polishing found no active set (and said
#: so on stdout) on bounds crossed by 3e-9 to 1.5e-7, where its answer is unpolished anyway.
WEAKLY_ACTIVE = 1e-6


@register_backend
class OsqpBackend(QPBackend):
    """OSQP with one workspace: ``setup`` once, then ``update`` and a warm start.

    The sparsity pattern is that of a dense problem (all of H's upper triangle; the
    identity for the box rows, then every entry of A and G), so numerical zeros never
    change it. A new problem size sets the workspace up again, and so does a warm-started
    solve that does not end "solved" (it is repeated cold). The objective is scaled to
    unit size (:func:`_objective_scale`; the solution is unchanged). Options are OSQP
    settings; when none are given, ``eps_abs = eps_rel = 1e-10`` and ``polishing = True``
    with ``polish_refine_iter = 50`` are used, because OSQP's defaults (1e-3) are coarser
    than the millimetre-scale steps of a hand, and because 1e-7 with OSQP's 3 refinement
    steps still left solutions up to 30 % (of max |x|) away from the optimum on this
    problem. Even so OSQP is an approximate solver here: see ``tests/test_qp.py`` for
    the accuracy measured per problem.

    With polishing on, OSQP 1.x prints "Polishing not needed - no active set detected at
    optimal point" through Python's ``sys.stdout``, whatever ``verbose`` says, whenever no
    constraint is active at its answer. No file descriptor or ``sys.stdout`` is touched to
    hide it (that is process-wide: two threads doing so left stdout on /dev/null for
    good). Instead such a problem is not given to OSQP: the minimiser under the equality
    rows alone (:math:`-H^{-1} c` without any; one KKT solve with them) is computed first,
    and when it lies strictly within the bounds and below every inequality row it is the
    solution, exactly, and returned (status :data:`MINIMISER_STATUS`). OSQP then sees
    only problems with an inequality active at the optimum, where its polishing has work
    and prints nothing (unless an equality-only answer had multipliers OSQP reads as
    zero). The same check makes the hierarchy's lower levels, whose kept rows often leave
    no bound active, exact and fast.
    """

    finite_when_found = True
    # An OSQPSolver (its iterates, step size and factorisation) cannot be copied:
    # copies set it up anew, the original too (QPBackend.__getstate__).
    fresh_on_copy = ("_solver", "_shape")
    name = "osqp"
    library = "osqp"
    # Iterative (ADMM) to eps 1e-10, warm-started in its kept workspace. Not real-time
    # in qp-hierarchy, as measured on the real stream (control/hierarchy.py).
    capabilities = Capabilities(
        warm_start=True, kept_workspace="_solver",
        real_time_measurement=(
            "its step took 2.8-8.3 ms at the median and 44-65 ms at the 99th percentile "
            "(27-43 % of steps over a 10 ms period) and 1.8 % of its solves failed: OSQP "
            "iterates to a tolerance, about 1,500 iterations a step on the lower levels, "
            "where DAQP takes 0.2 ms at the median, exactly"))

    def __init__(self, **options: Any):
        if not options:
            options = {"eps_abs": 1e-10, "eps_rel": 1e-10, "polishing": True,
                       "polish_refine_iter": 50}
        options.setdefault("verbose", False)
        super().__init__(**options)
        import osqp
        from scipy import sparse

        self._osqp = osqp
        self._sparse = sparse
        self._solver: osqp.OSQP | None = None
        self._shape: tuple[int, int] | None = None

    def reset(self) -> None:
        super().reset()
        self._solver = None
        self._shape = None

    def _pattern(self, n: int, m: int):
        sparse = self._sparse
        rows, cols = np.triu_indices(n)
        order = np.lexsort((rows, cols))  # CSC order: by column, then row
        self._p_rows, self._p_cols = rows[order], cols[order]
        P = sparse.csc_matrix((np.ones(rows.size), (self._p_rows, self._p_cols)), shape=(n, n))
        # Box rows (identity) then the general rows, dense, in CSC order.
        a_rows = [np.arange(n)]
        a_cols = [np.arange(n)]
        if m:
            general_rows, general_cols = np.meshgrid(np.arange(m) + n, np.arange(n),
                                                     indexing="ij")
            a_rows.append(general_rows.ravel())
            a_cols.append(general_cols.ravel())
        a_rows_all, a_cols_all = np.concatenate(a_rows), np.concatenate(a_cols)
        order = np.lexsort((a_rows_all, a_cols_all))
        self._a_order = order
        A = sparse.csc_matrix((np.ones(a_rows_all.size), (a_rows_all[order],
                                                          a_cols_all[order])), shape=(n + m, n))
        return P, A

    @staticmethod
    def _run(solver: osqp.OSQP, polish: bool = True) -> Any:
        """``solver.solve()`` (an ``osqp.OSQP`` that is set up), polishing or not."""
        # osqp >= 1.0 warns on every solve() that the default of raise_error will change;
        # failures are read from the status here, so ask for no exception explicitly.
        if not polish:
            solver.update_settings(polishing=False)
        try:
            return solver.solve(raise_error=False)
        except TypeError:  # an osqp without the raise_error argument
            return solver.solve()
        finally:
            if not polish:
                solver.update_settings(polishing=True)

    @staticmethod
    def _equality_minimiser(H, c, lower, upper, A, b, G, h
                            ) -> tuple[np.ndarray | None, float, np.ndarray | None]:
        """The minimiser under the equality rows alone (none: :math:`-H^{-1} c`), how far
        it leaves the bounds and inequality rows (negative: strictly inside, and then it is
        the problem's solution, no inequality active; see the class docstring), and the
        equality rows' multipliers; ``(None, inf, None)`` when there is none to trust."""
        failed = None, math.inf, None
        multipliers = None
        try:
            if A is None:
                x = np.linalg.solve(H, -c)
            else:
                n, m = c.shape[0], A.shape[0]
                kkt = np.zeros((n + m, n + m))
                kkt[:n, :n], kkt[:n, n:], kkt[n:, :n] = H, A.T, A
                solution = np.linalg.solve(kkt, np.concatenate([-c, b]))
                x, multipliers = solution[:n], solution[n:]
                if not float(np.abs(A @ x - b).max()) <= EQUALITY_TOLERANCE:
                    return failed  # dependent rows, or too ill-conditioned to trust
        except np.linalg.LinAlgError:
            return failed
        excess = box_excess(x, lower, upper) if x.size else -math.inf
        if G is not None and G.shape[0]:
            excess = max(excess, float((G @ x - h).max()))
        return (x, excess, multipliers) if math.isfinite(float(x.sum())) else failed

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        invalid = self._invalid(H, c, lower, upper, A, b, G, h)
        if invalid is not None:
            return invalid
        n = c.shape[0]
        rows = [m for m in (A, G) if m is not None]
        general = np.vstack(rows) if rows else np.zeros((0, n))
        m = general.shape[0]
        lo = np.concatenate([lower, [] if b is None else b,
                             np.full(0 if G is None else G.shape[0], -np.inf)])
        hi = np.concatenate([upper, [] if b is None else b, [] if h is None else h])
        scale = objective_scale(H)
        H, c = H * scale, c * scale
        started = time.perf_counter()
        polish = bool(self.options.get("polishing"))
        if polish:
            x, excess, multipliers = self._equality_minimiser(H, c, lower, upper, A, b, G, h)
            if excess < 0.0:
                solver = self._solver
                if self._shape == (n, m):
                    assert solver is not None  # a shape is kept with its workspace
                    # Keep the workspace's start at this solution, as a solve of OSQP's
                    # would have (multipliers: box rows, equality rows, inequality rows).
                    duals = np.zeros(n + m)
                    if multipliers is not None:
                        duals[n:n + multipliers.size] = multipliers
                    solver.warm_start(x=x, y=duals)
                return self._finish(x, True, 0, started, MINIMISER_STATUS,
                                    lower, upper, A, b, G, h)
            # Just outside: the bound it crosses binds with a multiplier OSQP reads as
            # zero, so polishing would find no active set (and print so): skip it.
            polish = not excess <= WEAKLY_ACTIVE
        try:
            result = None
            solver = self._solver
            if self._shape == (n, m):
                assert solver is not None  # a shape is kept with its workspace
                solver.update(Px=H[self._p_rows, self._p_cols], q=c,
                              Ax=np.concatenate([np.ones(n), general.ravel()])[self._a_order],
                              l=lo, u=hi)
                result = self._run(solver, polish)
                if result.info.status_val != 1:
                    result = None  # Warm-started from an unrelated problem: retry cold.
            if result is None:
                P, A_pattern = self._pattern(n, m)
                P.data[:] = H[self._p_rows, self._p_cols]
                A_pattern.data[:] = np.concatenate([np.ones(n), general.ravel()])[self._a_order]
                self._solver = solver = self._osqp.OSQP()
                solver.setup(P, c, A_pattern, lo, hi, **self.options)
                self._shape = (n, m)
                result = self._run(solver, polish)
        except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
            self._shape = None
            return self._finish(None, False, 0, started, f"osqp raised {error!r}",
                            lower, upper, A, b, G, h)
        status = str(result.info.status)
        found = result.info.status_val in (1, 2)  # solved, solved inaccurate
        return self._finish(np.array(result.x), found, result.info.iter, started, status,
                            lower, upper, A, b, G, h)
