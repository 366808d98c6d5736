"""QP solver back-ends for the controllers, with persistent workspaces where solvers keep one.

Every back-end solves the same dense problem

.. math::

    \\min_x \\tfrac12 x^T H x + c^T x \\quad \\text{s.t.} \\quad
    l \\le x \\le u, \\quad A x = b, \\quad G x \\le h

and returns a :class:`QPResult`. ``qpsolvers`` sets OSQP and ProxQP up anew on every call;
a 1 kHz loop cannot afford that, so :class:`OsqpBackend` calls ``setup`` once and then only
``update`` (values of a fixed sparsity pattern) and warm-starts from the previous solution,
and :class:`ProxqpBackend` keeps one ``proxqp.dense.QP`` and warm-starts with its previous
result. DAQP and quadprog are called directly (no workspace to keep; DAQP's warm start is the
previous active set). Any other solver of ``qpsolvers.available_solvers`` runs through qpsolvers,
with the previous solution as ``initvals``.

A back-end never raises on a failed solve: it returns ``found=False`` (backend exceptions
are caught and their message kept in ``status``), and the controller decides what to do
(see :class:`~qpretarget.control.qp.WeightedQP`).

Example:
    >>> import numpy as np
    >>> backend = make_backend("daqp")
    >>> result = backend.solve(np.eye(2), np.array([-1.0, -3.0]), np.full(2, -2.0),
    ...                        np.full(2, 2.0))
    >>> result.found, result.x.round(6).tolist()
    (True, [1.0, 2.0])
"""

from __future__ import annotations

import abc
import contextlib
import math
import os
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..exceptions import SolverNotInstalled

#: Bounds beyond this magnitude are "no bound" for solvers that want finite numbers.
INFINITE_BOUND = 1e20


@dataclass
class QPResult:
    """Outcome of one solve.

    Attributes:
        x: The solution (n,), or None when none was found.
        found: True when the solver reported success with a finite solution.
        iterations: Solver iterations (0 when the solver does not say).
        solve_time: Wall seconds spent inside the solver call.
        status: The solver's own status text.
    """

    x: np.ndarray | None
    found: bool
    iterations: int = 0
    solve_time: float = 0.0
    status: str = ""


def _finite_bounds(values: np.ndarray) -> np.ndarray:
    return _clip(values, -INFINITE_BOUND, INFINITE_BOUND)


def _objective_scale(H: np.ndarray) -> float:
    """1 / max|H|, the factor that brings the objective to unit scale (1 if H is zero).

    Every back-end scales H and c by it. That leaves the minimiser unchanged, but the
    solvers' absolute tolerances then mean the same on every problem: a hand's H is about
    1e-4 at most (m/rad Jacobians, posture weight 1e-6), on which, unscaled, ProxQP
    reported feasible problems as primal infeasible, OSQP stopped 10 % away from the
    optimum, and DAQP's solutions of the hierarchy's semi-definite levels were up to 4 %
    (of the objective) from optimal. H is positive semi-definite, so its largest entry
    is on its diagonal (|H_ij| <= sqrt(H_ii H_jj)): reading the diagonal is enough.
    """
    top = float(H.diagonal().max()) if H.size else 0.0
    return 1.0 / top if math.isfinite(top) and top > 0.0 else 1.0


def _clip(values: np.ndarray, lower, upper, out: np.ndarray | None = None) -> np.ndarray:
    """``np.clip`` as two ufunc calls: the same result, a fraction of np.clip's overhead."""
    out = np.maximum(values, lower, out=out)
    return np.minimum(out, upper, out=out)


@contextlib.contextmanager
def _c_stdout_silenced():
    """Point file descriptor 1 at /dev/null inside the block (for C code that prints).

    Python's own ``sys.stdout`` is flushed first, so nothing of ours is lost; where the
    descriptor cannot be duplicated (no real stdout), the block runs as it is.
    """
    try:
        sys.stdout.flush()
        saved = os.dup(1)
    except (OSError, ValueError, AttributeError):
        yield
        return
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(null)


class QPBackend(abc.ABC):
    """A QP solver behind one ``solve`` call; subclasses may keep a workspace."""

    name: str = ""

    def __init__(self, **options: Any):
        self.options = dict(options)
        self.previous: np.ndarray | None = None

    def reset(self) -> None:
        """Drop the workspace and the warm start."""
        self.previous = None

    @abc.abstractmethod
    def solve(self, H: np.ndarray, c: np.ndarray, lower: np.ndarray, upper: np.ndarray,
              A: np.ndarray | None = None, b: np.ndarray | None = None,
              G: np.ndarray | None = None, h: np.ndarray | None = None) -> QPResult:
        """Solve the problem of the module docstring; never raises on solver failure."""

    @staticmethod
    def _invalid(H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult | None:
        """A failed result for a problem holding NaN (or infinite costs), else None.

        Such a problem is not passed to the solver: ProxQP, for one, iterates to its
        iteration limit on it (seconds through qpsolvers). Infinite bounds are allowed.
        Sums stand in for element-wise checks (a NaN or infinity makes a sum non-finite),
        because this runs on every solve of a 1 kHz loop.
        """
        total = float(H.sum()) + float(c.sum())
        for matrix in (A, b, G):
            if matrix is not None:
                total += float(matrix.sum())
        # upper - lower is NaN only where a bound is NaN (or both are the same infinity).
        gaps = float((upper - lower).min()) if upper.size else 0.0
        if h is not None and np.isnan(h).any():
            gaps = math.nan
        if math.isfinite(total) and not math.isnan(gaps):
            return None
        return QPResult(None, False, 0, 0.0, "problem holds NaN or infinite values")

    def _finish(self, x: np.ndarray | None, found: bool, iterations: int, started: float,
                status: str) -> QPResult:
        elapsed = time.perf_counter() - started
        ok = bool(found and x is not None and math.isfinite(float(x.sum())))
        if ok:
            self.previous = x
        return QPResult(x if ok else None, ok, int(iterations), elapsed, status)


class DaqpBackend(QPBackend):
    """DAQP (dual active set), called directly; warm-started with the previous active set.

    Options are DAQP settings (``primal_tol``, ``iter_limit``, ...). The warm start marks
    the constraints that were active at the previous solution (``sense`` flag 1) instead of
    passing ``primal_start``: a qpsolvers change that passed ``primal_start`` to DAQP made
    Pink IK a silent no-op with daqp 0.7.2 (IsaacLab#5902).

    ``zero_tol`` defaults to 1e-15 (DAQP's own default is 1e-11): the hierarchy's levels
    are semi-definite but for the damping (1e-12 of a unit-scaled H), which DAQP's default
    takes for zero; it then regularises on its own and the level-1 solution moved by up to
    5e-4 of the tip error with the warm start (on ``shadow_ur10``). A solve that fails so is
    repeated once, cold, with DAQP's 1e-11 (unless the caller set ``zero_tol``).
    """

    name = "daqp"

    def __init__(self, warm_start: bool = True, **options: Any):
        # Without a zero_tol of the caller's, a failed solve is repeated cold with DAQP's
        # own (more robust on degenerate far-target levels, less accurate) 1e-11.
        self._fallback = None if "zero_tol" in options else {**options, "zero_tol": 1e-11}
        options.setdefault("zero_tol", 1e-15)
        super().__init__(**options)
        import daqp

        self._daqp = daqp
        self.warm_start = warm_start
        self._active: np.ndarray | None = None
        self._shape: tuple[int, int, int] | None = None

    def reset(self) -> None:
        super().reset()
        self._active = None
        self._shape = None

    def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None) -> QPResult:
        # The NaN check and the objective scale share one pass over H's diagonal: a NaN
        # anywhere in the rows of a Gram matrix shows on its diagonal.
        top = float(H.diagonal().max()) if H.size else 0.0
        n = c.shape[0]
        n_in = 0 if G is None else G.shape[0]
        n_eq = 0 if A is None else A.shape[0]
        if self._shape != (n, n_in, n_eq):
            # Buffers for this problem size, reused by every later solve of that size.
            total = n + n_in + n_eq
            self._bupper, self._blower = np.empty(total), np.empty(total)
            self._blower[n:n + n_in] = -INFINITE_BOUND
            self._sense = np.zeros(total, dtype=np.intc)
            self._sense_base = self._sense.copy()
            self._sense_base[n + n_in:] = 5  # equality rows
            self._general = np.zeros((n_in + n_eq, n))
            self._H, self._c = np.empty((n, n)), np.empty(n)
            self._shape = (n, n_in, n_eq)
            self._active = None
        bupper, blower, general = self._bupper, self._blower, self._general
        # Infinite bounds become DAQP's large finite "no bound"; a NaN bound survives
        # the clip and shows in the sums below.
        np.minimum(upper, INFINITE_BOUND, out=bupper[:n])
        np.maximum(lower, -INFINITE_BOUND, out=blower[:n])
        total = float(c.sum()) + float(bupper[:n].sum()) + float(blower[:n].sum())
        # The rows' own sums (not _invalid's pass over H and c again): the hierarchy's
        # levels below the first solve with equality rows at every step.
        if A is not None:
            total += float(A.sum()) + float(b.sum())
        if G is not None:
            total += float(G.sum()) + (math.nan if np.isnan(h).any() else 0.0)
        invalid = math.isnan(top) or not math.isfinite(total)
        if invalid:
            return QPResult(None, False, 0, 0.0, "problem holds NaN or infinite values")
        scale = 1.0 / top if top > 0.0 else 1.0
        if n_in:
            general[:n_in] = G
            bupper[n:n + n_in] = h
        if n_eq:
            general[n_in:] = A
            bupper[n + n_in:] = b
            blower[n + n_in:] = b
        sense = self._sense
        sense[:] = self._sense_base
        H = np.multiply(H, scale, out=self._H)
        c = np.multiply(c, scale, out=self._c)
        if self.warm_start and self._active is not None:
            sense[: n + n_in] |= self._active
        started = time.perf_counter()
        attempts = [self.options] + ([self._fallback] if self._fallback else [])
        try:
            for attempt, options in enumerate(attempts):
                if attempt:
                    sense[:] = self._sense_base  # the retry starts cold
                x, _, exitflag, info = self._daqp.solve(H, c, general, bupper, blower, sense,
                                                        **options)
                if exitflag > 0:
                    break
        except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
            return self._finish(None, False, 0, started, f"daqp raised {error!r}")
        if exitflag > 0 and self.warm_start:
            self._active = (info["lam"][: n + n_in] != 0).astype(np.intc)
        else:
            self._active = None
        return self._finish(x, exitflag > 0, info.get("iterations", 0), started,
                            "solved" if exitflag > 0 else f"exitflag {exitflag}")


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
    """

    name = "osqp"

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
        self._solver = None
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

    def _run(self):
        # osqp >= 1.0 warns on every solve() that the default of raise_error will change;
        # failures are read from the status here, so ask for no exception explicitly.
        # Its C code also prints "Polishing not needed ..." whatever `verbose` says, once
        # per solve: file descriptor 1 is pointed at /dev/null for the call.
        with _c_stdout_silenced():
            try:
                return self._solver.solve(raise_error=False)
            except TypeError:  # an osqp without the raise_error argument
                return self._solver.solve()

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
        scale = _objective_scale(H)
        H, c = H * scale, c * scale
        started = time.perf_counter()
        try:
            result = None
            if self._shape == (n, m):
                self._solver.update(Px=H[self._p_rows, self._p_cols], q=c,
                                    Ax=np.concatenate([np.ones(n), general.ravel()])[self._a_order],
                                    l=lo, u=hi)
                result = self._run()
                if result.info.status_val != 1:
                    result = None  # Warm-started from an unrelated problem: retry cold.
            if result is None:
                P, A_pattern = self._pattern(n, m)
                P.data[:] = H[self._p_rows, self._p_cols]
                A_pattern.data[:] = np.concatenate([np.ones(n), general.ravel()])[self._a_order]
                self._solver = self._osqp.OSQP()
                self._solver.setup(P, c, A_pattern, lo, hi, **self.options)
                self._shape = (n, m)
                result = self._run()
        except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
            self._shape = None
            return self._finish(None, False, 0, started, f"osqp raised {error!r}")
        status = str(result.info.status)
        found = result.info.status_val in (1, 2)  # solved, solved inaccurate
        return self._finish(np.array(result.x), found, result.info.iter, started, status)


class ProxqpBackend(QPBackend):
    """ProxQP (proxsuite) with one dense workspace, warm-started with its previous result.

    The objective is scaled to unit size (:func:`_objective_scale`). A warm-started solve
    that fails is repeated once from a cold start in a fresh workspace: warm-started from
    an unrelated previous problem, ProxQP reported feasible problems as infeasible.

    Options: ``eps_abs`` (default 1e-9), ``eps_rel`` (default 0), ``max_iter``.
    """

    name = "proxqp"

    def __init__(self, eps_abs: float = 1e-9, eps_rel: float = 0.0, max_iter: int = 1000,
                 **options: Any):
        super().__init__(eps_abs=eps_abs, eps_rel=eps_rel, max_iter=max_iter, **options)
        from proxsuite import proxqp

        self._proxqp = proxqp
        self._qp = None
        self._shape: tuple[int, int, int] | None = None

    def reset(self) -> None:
        super().reset()
        self._qp = None
        self._shape = None

    def _cold_solve(self, n: int, n_eq: int, n_in: int, *problem: np.ndarray) -> None:
        """Set a fresh workspace up, solve from a cold start, then turn warm starts on."""
        proxqp = self._proxqp
        self._qp = proxqp.dense.QP(n, n_eq, n_in, True)
        settings = self._qp.settings
        settings.eps_abs = self.options["eps_abs"]
        settings.eps_rel = self.options["eps_rel"]
        settings.max_iter = self.options["max_iter"]
        settings.verbose = False
        self._qp.init(*problem)
        self._qp.solve()
        # Only now is there a previous result: asking ProxQP to warm-start from it
        # before the first solve reads uninitialised memory (a crash).
        settings.initial_guess = proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        self._shape = (n, n_eq, n_in)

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
        lb, ub = _finite_bounds(lower), _finite_bounds(upper)
        scale = _objective_scale(H)
        H, c = H * scale, c * scale
        started = time.perf_counter()
        try:
            if self._shape != (n, n_eq, n_in):
                self._cold_solve(n, n_eq, n_in, H, c, A_, b_, C_, l_, u_, lb, ub)
            else:
                self._qp.update(H, c, A_, b_, C_, l_, u_, lb, ub)
                self._qp.solve()
                if self._qp.results.info.status != proxqp.QPSolverOutput.PROXQP_SOLVED:
                    self._cold_solve(n, n_eq, n_in, H, c, A_, b_, C_, l_, u_, lb, ub)
        except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
            self._shape = None
            return self._finish(None, False, 0, started, f"proxqp raised {error!r}")
        info = self._qp.results.info
        found = info.status == proxqp.QPSolverOutput.PROXQP_SOLVED
        return self._finish(self._qp.results.x.copy(), found, info.iter, started,
                            str(info.status))


class QuadprogBackend(QPBackend):
    """quadprog (Goldfarb-Idnani dual active set), called directly with reused buffers.

    quadprog takes ``C^T x >= b`` with the equalities first; the box becomes the rows
    ``x >= l`` and ``-x >= -u`` (finite bounds only). The objective is scaled to unit
    size like every back-end's. quadprog needs H positive definite; it raises on a
    semi-definite or infeasible problem, which is reported as a failed solve.
    """

    name = "quadprog"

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
        scale = _objective_scale(H)
        started = time.perf_counter()
        try:
            x, *_, iterations, _, _ = self._quadprog.solve_qp(H * scale, -c * scale, C, bound,
                                                               n_eq)
        except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
            return self._finish(None, False, 0, started, f"quadprog raised {error!r}")
        return self._finish(x, True, int(iterations[0]), started, "solved")


class QpsolversBackend(QPBackend):
    """Any solver of ``qpsolvers.available_solvers``, through ``qpsolvers.solve_problem``."""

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
        scale = _objective_scale(H)
        problem = qpsolvers.Problem(H * scale, c * scale, G, h, A, b, _finite_bounds(lower),
                                    _finite_bounds(upper))
        started = time.perf_counter()
        try:
            solution = qpsolvers.solve_problem(problem, solver=self.name,
                                               initvals=self.previous, **self.options)
        except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
            return self._finish(None, False, 0, started, f"{self.name} raised {error!r}")
        return self._finish(solution.x, bool(solution.found), 0, started,
                            "found" if solution.found else "not found")


#: Back-ends with a persistent workspace or a direct call, by qpsolvers' solver name.
PERSISTENT_BACKENDS: dict[str, type[QPBackend]] = {
    "daqp": DaqpBackend,
    "osqp": OsqpBackend,
    "proxqp": ProxqpBackend,
    "quadprog": QuadprogBackend,
}


def installed_solvers() -> list[str]:
    """Names of the QP solvers qpsolvers finds on this machine, sorted."""
    import qpsolvers

    return sorted(qpsolvers.available_solvers)


def make_backend(solver: str, persistent: bool = True, **options: Any) -> QPBackend:
    """Return a back-end for ``solver`` (a name in ``qpsolvers.available_solvers``).

    Args:
        solver: e.g. ``"daqp"``, ``"osqp"``, ``"proxqp"``, ``"quadprog"``.
        persistent: Use our own persistent adapter where there is one (DAQP, OSQP, ProxQP);
            False routes every solve through ``qpsolvers.solve_problem`` instead.
        options: Solver settings, passed through.

    Example:
        >>> make_backend("quadprog").name
        'quadprog'
    """
    available = installed_solvers()
    if solver not in available:
        raise SolverNotInstalled(solver, available)
    if persistent and solver in PERSISTENT_BACKENDS:
        return PERSISTENT_BACKENDS[solver](**options)
    return QpsolversBackend(solver, **options)
