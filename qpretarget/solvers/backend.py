r"""The QP back-end interface: one dense problem in, a :class:`QPResult` out.

Every back-end solves

.. math::

    \min_x \tfrac12 x^T H x + c^T x \quad \text{s.t.} \quad
    l \le x \le u, \quad A x = b, \quad G x \le h

and never raises on a failed solve: it returns ``found=False`` with the solver's own words
in ``status`` (a back-end's exception is caught and its message kept), so the caller decides
what a failure means (:mod:`qpretarget.control.safety` holds the configuration).

Example:
    >>> import numpy as np
    >>> from qpretarget.solvers import make_backend
    >>> result = make_backend("quadprog").solve(np.eye(2), np.array([-1.0, -3.0]),
    ...                                         np.full(2, -2.0), np.full(2, 2.0))
    >>> result.found, result.x.round(6).tolist(), result.primal_residual
    (True, [1.0, 2.0], 0.0)
"""

from __future__ import annotations

import abc
import importlib
import math
import time
import types
from typing import Any

import numpy as np

#: Bounds beyond this magnitude are "no bound" for solvers that want finite numbers.
INFINITE_BOUND = 1e20

#: The most a solution may leave its box bounds by [rad or m] and still count as an
#: inaccurate answer to the problem, to be projected onto the box; beyond it, it is a wrong
#: answer and the solve counts as failed. OSQP at its library defaults (tolerances 1e-3)
#: left the box by up to 2.6e-3 on 10,000 random hand targets (``tests/test_qp.py``); a
#: control step itself rarely moves a joint by more than 0.1 rad.
MAX_PROJECTION = 1e-2


class QPResult:
    """Outcome of one solve.

    Attributes:
        x: The solution (n,), or None when none was found.
        found: True when the solver reported success with a finite solution.
        iterations: Solver iterations (0 when the solver does not say).
        solve_time: Wall seconds spent inside the solver call.
        status: The solver's own status text.
        primal_residual: Largest violation of the constraints at ``x`` (box, equality and
            inequality rows), in the units of ``x``; NaN when there is no solution. A
            back-end may pass the problem instead of the number (``problem=``), so that it
            is worked out only when asked for.

    Example:
        >>> QPResult(None, False, status="infeasible").primal_residual
        nan
        >>> QPResult(np.array([2.0]), True, problem=(np.zeros(1), np.ones(1))).primal_residual
        1.0
    """

    __slots__ = ("x", "found", "iterations", "solve_time", "status", "_residual", "_problem")

    def __init__(self, x: np.ndarray | None, found: bool, iterations: int = 0,
                 solve_time: float = 0.0, status: str = "", primal_residual: float = math.nan,
                 problem: tuple | None = None):
        self.x, self.found, self.iterations = x, found, iterations
        self.solve_time, self.status = solve_time, status
        self._residual, self._problem = primal_residual, problem

    @property
    def primal_residual(self) -> float:
        """See the class docstring."""
        if self._problem is not None:
            self._residual = primal_residual(self.x, *self._problem)
            self._problem = None
        return self._residual

    def __repr__(self) -> str:
        return (f"QPResult(x={self.x!r}, found={self.found}, iterations={self.iterations}, "
                f"solve_time={self.solve_time}, status={self.status!r}, "
                f"primal_residual={self.primal_residual})")


def clip(values: np.ndarray, lower: Any, upper: Any, out: np.ndarray | None = None) -> np.ndarray:
    """``np.clip`` as two ufunc calls: the same result at a fraction of np.clip's overhead.

    Example:
        >>> clip(np.array([-2.0, 0.5, 3.0]), -1.0, 1.0).tolist()
        [-1.0, 0.5, 1.0]
    """
    out = np.maximum(values, lower, out=out)
    return np.minimum(out, upper, out=out)


def box_excess(x: np.ndarray, lower: Any, upper: Any, above: np.ndarray | None = None,
               below: np.ndarray | None = None) -> float:
    r"""The most ``x`` leaves ``[lower, upper]`` by: :math:`\max_i \max(x_i - u_i, l_i - x_i)`,
    negative when ``x`` stays inside (by that much). ``above`` and ``below``, buffers of
    ``x``'s shape, take the two differences instead of new arrays; ``x`` must not be empty.

    Example:
        >>> box_excess(np.array([1.5, 0.2]), np.zeros(2), np.ones(2))
        0.5
    """
    above = np.subtract(x, upper, out=above)
    return float(np.maximum(above, np.subtract(lower, x, out=below), out=above).max())


def finite_bounds(values: np.ndarray) -> np.ndarray:
    """Bounds with infinities replaced by :data:`INFINITE_BOUND`, for solvers that need it."""
    return clip(values, -INFINITE_BOUND, INFINITE_BOUND)


def objective_scale(H: np.ndarray) -> float:
    """1 / max|H|, the factor that brings the objective to unit scale (1 if H is zero).

    Every back-end scales H and c by it. That leaves the minimiser unchanged, but the
    solvers' absolute tolerances then mean the same on every problem: a hand's H is about
    1e-4 at most (m/rad Jacobians, posture weight 1e-6), on which, unscaled, ProxQP
    reported feasible problems as primal infeasible, OSQP stopped 10 % away from the
    optimum, and DAQP's solutions of the hierarchy's semi-definite levels were up to 4 %
    (of the objective) from optimal. H is positive semi-definite, so its largest entry
    is on its diagonal (|H_ij| <= sqrt(H_ii H_jj)): reading the diagonal is enough.

    Example:
        >>> objective_scale(np.diag([1e-4, 2e-4]))
        5000.0
    """
    top = float(H.diagonal().max()) if H.size else 0.0
    return 1.0 / top if math.isfinite(top) and top > 0.0 else 1.0


def primal_residual(x: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                    A: np.ndarray | None = None, b: np.ndarray | None = None,
                    G: np.ndarray | None = None, h: np.ndarray | None = None) -> float:
    """Largest constraint violation at ``x``: box, ``|Ax - b|`` and ``Gx - h`` (0 if none).

    Example:
        >>> primal_residual(np.array([1.5]), np.array([0.0]), np.array([1.0]))
        0.5
    """
    residual = box_excess(x, lower, upper) if x.size else 0.0
    if A is not None and A.shape[0]:
        residual = max(residual, float(np.abs(A @ x - b).max()))
    if G is not None and G.shape[0]:
        residual = max(residual, float((G @ x - h).max()))
    return max(residual, 0.0)


def guarded_solve(backend: QPBackend, *problem: np.ndarray | None) -> QPResult:
    """``backend.solve(*problem)``, with whatever it raises or returns that is not a finite
    solution turned into a failed :class:`QPResult`: a user's back-end may do either.

    A back-end that does not promise finite solutions (:attr:`QPBackend.finite_when_found`
    False, e.g. a user's) is also checked for a solution of the problem's size, and its
    iteration count taken as a number.

    Example:
        >>> class Broken(QPBackend):
        ...     name = "broken"
        ...     def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
        ...         raise RuntimeError("out of memory")
        >>> guarded_solve(Broken(), np.eye(1), np.ones(1), -np.ones(1), np.ones(1)).status
        "broken raised RuntimeError('out of memory')"
    """
    try:
        result = backend.solve(*problem)
    except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
        return QPResult(None, False, 0, 0.0, f"{backend.name or type(backend).__name__} "
                        f"raised {error!r}")
    if not isinstance(result, QPResult):
        return QPResult(None, False, 0, 0.0, f"{backend.name} returned {type(result).__name__}"
                        ", not a QPResult")
    if backend.finite_when_found or not result.found:
        return result
    x, size = result.x, problem[1].shape[0]
    try:
        iterations = int(result.iterations)
        x = None if x is None else np.asarray(x, dtype=float).reshape(size)
    except (TypeError, ValueError):
        return QPResult(None, False, 0, 0.0, f"{backend.name} returned a solution of shape "
                        f"{np.shape(result.x)} or iterations {result.iterations!r}, for a "
                        f"problem of {size} variables")
    if x is None or not math.isfinite(float(x.sum())):
        return QPResult(None, False, iterations, result.solve_time,
                        f"{result.status}, but the solution is not finite")
    result.x, result.iterations = x, iterations
    return result


class QPBackend(abc.ABC):
    """A QP solver behind one ``solve`` call; subclasses may keep a workspace.

    Subclasses set :attr:`name`, implement :meth:`solve` and register with
    :func:`~qpretarget.solvers.register_backend`.

    Example:
        >>> class Zero(QPBackend):
        ...     name = "zero"
        ...     def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
        ...         return self._finish(np.zeros_like(c), True, 0, time.perf_counter(),
        ...                             "solved", lower, upper)
        >>> Zero().solve(np.eye(1), np.ones(1), -np.ones(1), np.ones(1)).found
        True
    """

    name: str = ""
    #: Whether :meth:`solve` itself never reports ``found`` with a non-finite ``x`` (ours
    #: check; a user's back-end is checked by :func:`guarded_solve`).
    finite_when_found: bool = False
    #: Attributes a copy cannot carry (a solver's own workspace object, or a cache keyed on
    #: another object's identity): copying sets them to None in the original *and* the
    #: copy, so both start their next solve the same way (see :meth:`__getstate__`).
    fresh_on_copy: tuple[str, ...] = ()

    def __init__(self, **options: Any):
        self.options = dict(options)
        self.previous: np.ndarray | None = None

    def reset(self) -> None:
        """Drop the workspace and the warm start."""
        self.previous = None

    def __getstate__(self) -> dict[str, Any]:
        """The state a copy (``pickle``, ``copy.deepcopy``, ``cloudpickle``) is made of.

        Imported solver modules are kept by name and imported again. A solver workspace
        (:attr:`fresh_on_copy`) holds state that cannot be read out (OSQP's iterates and
        step size, a kept DAQP workspace's working set) but changes the next solutions
        (a copy that alone started afresh drifted from its original by 7e-14 rad with DAQP,
        up to 1.7e-4 rad with ProxQP, within 90 steps); so copying drops it in the original
        too, and the original and the copy then give the same outputs, bit for bit, from
        the same inputs, at the price of one cold solve for the original. Warm starts
        held as arrays (DAQP's active sets, ``previous``) are copied as they are.
        """
        for name in self.fresh_on_copy:
            setattr(self, name, None)
        state, modules = {}, {}
        for key, value in self.__dict__.items():
            if isinstance(value, types.ModuleType):
                modules[key] = value.__name__
            else:
                state[key] = value
        state["_copied_modules"] = modules
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        state = dict(state)
        modules = state.pop("_copied_modules", {})
        self.__dict__.update(state)
        for key, module in modules.items():
            setattr(self, key, importlib.import_module(module))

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
                status: str, lower: np.ndarray, upper: np.ndarray,
                A: np.ndarray | None = None, b: np.ndarray | None = None,
                G: np.ndarray | None = None, h: np.ndarray | None = None) -> QPResult:
        """The result of a solve that started at ``started`` (``time.perf_counter``)."""
        elapsed = time.perf_counter() - started
        # x . x is finite exactly when x is, barring entries beyond 1e154 (no step is).
        ok = bool(found and x is not None and math.isfinite(float(x.dot(x))))
        if not ok:
            return QPResult(None, False, int(iterations), elapsed, status)
        self.previous = x
        return QPResult(x, True, int(iterations), elapsed, status,
                        problem=(lower, upper, A, b, G, h))
