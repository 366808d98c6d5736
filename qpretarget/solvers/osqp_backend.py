"""OSQP with one persistent workspace: ``setup`` once, then ``update`` and a warm start."""

from __future__ import annotations

import contextlib
import os
import sys
import time
from typing import Any

import numpy as np

from .backend import QPBackend, QPResult, objective_scale
from .registry import register_backend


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
    """

    finite_when_found = True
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
        scale = objective_scale(H)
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
            return self._finish(None, False, 0, started, f"osqp raised {error!r}",
                            lower, upper, A, b, G, h)
        status = str(result.info.status)
        found = result.info.status_val in (1, 2)  # solved, solved inaccurate
        return self._finish(np.array(result.x), found, result.info.iter, started, status,
                            lower, upper, A, b, G, h)
