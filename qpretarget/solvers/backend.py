r"""The QP back-end interface: one dense problem in, a :class:`QPResult` out.

Every back-end solves

.. math::

    \min_x \tfrac12 x^T H x + c^T x \quad \text{s.t.} \quad
    l \le x \le u, \quad A x = b, \quad G x \le h

and never raises on a failed solve: it returns ``found=False`` with the solver's own words
in ``status`` (a back-end's exception is caught and its message kept), so the caller decides
what a failure means (:mod:`qpretarget.control.safety` holds the configuration). Each
back-end declares what it can do (:class:`Capabilities`) on its class.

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
import dataclasses
import importlib
import importlib.util
import math
import time
import types
from typing import Any, ClassVar

import numpy as np

from ..exceptions import InvalidParameter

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
        problem = self._problem
        if problem is not None:
            x = self.x
            assert x is not None, "a problem is kept only with a solution (_finish)"
            self._residual = primal_residual(x, *problem)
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


def guarded_solve(backend: QPBackend, H: np.ndarray, c: np.ndarray, lower: np.ndarray,
                  upper: np.ndarray, *rows: np.ndarray | None) -> QPResult:
    """``backend.solve(H, c, lower, upper, *rows)`` (``rows``: ``A, b, G, h``), with whatever
    it raises or returns that is not a finite solution turned into a failed
    :class:`QPResult`: a user's back-end may do either.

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
        result = backend.solve(H, c, lower, upper, *rows)
    except Exception as error:  # noqa: BLE001 - reported as a failed solve, not hidden
        return QPResult(None, False, 0, 0.0, f"{backend.name or type(backend).__name__} "
                        f"raised {error!r}")
    if not isinstance(result, QPResult):
        return QPResult(None, False, 0, 0.0, f"{backend.name} returned {type(result).__name__}"
                        ", not a QPResult")
    if backend.finite_when_found or not result.found:
        return result
    x, size = result.x, c.shape[0]
    try:
        iterations = int(result.iterations)
        x = None if x is None else np.asarray(x, dtype=float).reshape(size)
    except (TypeError, ValueError):
        shape = () if result.x is None else np.shape(result.x)
        return QPResult(None, False, 0, 0.0, f"{backend.name} returned a solution of shape "
                        f"{shape} or iterations {result.iterations!r}, for a "
                        f"problem of {size} variables")
    if x is None or not math.isfinite(float(x.sum())):
        return QPResult(None, False, iterations, result.solve_time,
                        f"{result.status}, but the solution is not finite")
    result.x, result.iterations = x, iterations
    return result


@dataclasses.dataclass(frozen=True)
class Capabilities:
    """What a QP back-end can do: declared once, on its class (:attr:`QPBackend.capabilities`).

    The controllers, the hierarchy, the benchmarks and the tests read these instead of
    keeping lists of solver names, so a back-end registered with
    :func:`~qpretarget.solvers.register_backend` is treated by what it declares. The
    defaults describe a back-end that solves the whole problem of the module docstring
    iteratively, with no warm start: a user's back-end declares what it does better (or
    cannot do).

    Attributes:
        exact: An active-set or direct solver: its answer is the QP's minimiser to
            rounding, not to an iterative tolerance (DAQP, quadprog; not OSQP or ProxQP).
            The benchmarks take an exact solver's answer as the reference.
        real_time: Measured to keep ``qp-hierarchy`` (one QP per level) within a 10 ms
            control period on the real stream (``qpretarget.control.hierarchy``);
            ``qp-hierarchy`` built with any other solver warns that it is not for a
            real-time loop.
        real_time_measurement: What was measured when it was not real-time (the warning
            quotes it); empty when nothing was.
        warm_start: Starts a solve from what the last one left (active set, iterates).
        kept_workspace: The attribute holding a solver workspace that is set up once per
            problem shape and kept between solves, or None.
        equalities: Takes equality rows ``A x = b`` (hard tasks, a hierarchy's lower
            levels); a problem with some is refused at construction otherwise.
        inequalities: Takes general rows ``G x <= h`` (limits that are not box bounds);
            a problem with some is refused at construction otherwise.
        dependent_equalities: Solves consistent but linearly dependent equality rows
            correctly, so the hierarchy hands it the kept rows as they are instead of an
            orthonormal basis of them (an SVD a level).

    Example:
        >>> from qpretarget.solvers import backend_capabilities
        >>> class BoxOnly(QPBackend):
        ...     name = "box-only"
        ...     capabilities = Capabilities(exact=True, equalities=False, inequalities=False)
        ...     def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
        ...         raise NotImplementedError
        >>> BoxOnly.capabilities.exact, BoxOnly.capabilities.equalities
        (True, False)
        >>> backend_capabilities("daqp").exact, backend_capabilities("osqp").exact
        (True, False)
    """

    exact: bool = False
    real_time: bool = False
    real_time_measurement: str = ""
    warm_start: bool = False
    kept_workspace: str | None = None
    equalities: bool = True
    inequalities: bool = True
    dependent_equalities: bool = False

    @classmethod
    def names(cls) -> list[str]:
        """The names of the capabilities, in declaration order.

        Example:
            >>> Capabilities.names()[:2]
            ['exact', 'real_time']
        """
        return [field.name for field in dataclasses.fields(cls)]


def check_rows_taken(backend: QPBackend, equalities: bool, inequalities: bool) -> None:
    """Refuse, at construction, a problem with rows that ``backend`` declares it cannot take.

    Args:
        backend: The back-end that will solve the problem.
        equalities: Whether the problem has equality rows (hard tasks, lower levels).
        inequalities: Whether it has general inequality rows (limits other than boxes).

    Raises:
        InvalidParameter: Naming the rows, the solver and what to do instead.

    Example:
        >>> from qpretarget.solvers import make_backend
        >>> check_rows_taken(make_backend("quadprog"), equalities=True, inequalities=True)
    """
    capabilities = backend.capabilities
    if equalities and not capabilities.equalities:
        rows, cause = ("equality rows (A x = b)", "hard tasks (constraints=, coupling='hard') "
                       "or the levels below the first of a hierarchy")
    elif inequalities and not capabilities.inequalities:
        rows, cause = ("inequality rows (G x <= h)", "limits that are not box bounds, such "
                       "as collision avoidance")
    else:
        return
    raise InvalidParameter(
        f"QP solver {backend.name!r} takes no {rows} (its back-end's Capabilities say so), "
        f"and this problem has some, from {cause}. Choose a solver that takes them (e.g. "
        "solver='daqp'), or leave those tasks or limits out.")


class QPBackend(abc.ABC):
    """A QP solver behind one ``solve`` call; subclasses may keep a workspace.

    Subclasses set :attr:`name`, implement :meth:`solve`, declare what they can do in
    :attr:`capabilities` and register with :func:`~qpretarget.solvers.register_backend`.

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
    #: What this back-end can do (:class:`Capabilities`); read by the registry's queries.
    capabilities: Capabilities = Capabilities()
    #: The module the back-end imports its solver from; the back-end counts as installed
    #: when that module can be found (:meth:`is_installed`). None: nothing to import.
    library: ClassVar[str | None] = None
    #: Whether :meth:`solve` itself never reports ``found`` with a non-finite ``x`` (ours
    #: check; a user's back-end is checked by :func:`guarded_solve`).
    finite_when_found: bool = False
    #: Attributes a copy cannot carry (a solver's own workspace object, or a cache keyed on
    #: another object's identity): copying sets them to None in the original *and* the
    #: copy, so both start their next solve the same way (see :meth:`__getstate__`).
    fresh_on_copy: tuple[str, ...] = ()
    #: The option names the back-end reads, when it ignores any other (so that
    #: :func:`~qpretarget.solvers.make_backend` refuses an unknown one); None when the
    #: solver itself refuses what it does not know.
    option_names: ClassVar[frozenset[str] | None] = None

    def __init__(self, **options: Any):
        self.options = dict(options)
        self.previous: np.ndarray | None = None

    @classmethod
    def is_installed(cls) -> bool:
        """Whether the solver library of :attr:`library` can be imported here.

        Example:
            >>> from qpretarget.solvers.quadprog_backend import QuadprogBackend
            >>> QuadprogBackend.is_installed()
            True
        """
        return cls.library is None or importlib.util.find_spec(cls.library) is not None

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
