"""The registry of QP back-ends, by qpsolvers' solver name.

Back-ends with a persistent workspace or a direct call (DAQP, OSQP, ProxQP, quadprog)
register here; any other solver qpsolvers finds runs through
:class:`~qpretarget.solvers.qpsolvers_backend.QpsolversBackend`.

Example:
    >>> from qpretarget.solvers import make_backend
    >>> make_backend("quadprog").name
    'quadprog'
"""

from __future__ import annotations

from typing import Any, TypeVar

from ..exceptions import InvalidParameter, SolverNotInstalled
from .backend import QPBackend

#: Back-end classes with a persistent workspace or a direct call, by solver name.
BACKENDS: dict[str, type[QPBackend]] = {}

BackendType = TypeVar("BackendType", bound=type[QPBackend])


def register_backend(cls: BackendType) -> BackendType:
    """Class decorator: make ``cls`` the back-end of the solver named ``cls.name``.

    Example:
        >>> import numpy as np
        >>> @register_backend
        ... class Example(QPBackend):
        ...     name = "example-solver"
        ...     def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
        ...         raise NotImplementedError
        >>> BACKENDS.pop("example-solver") is Example
        True
    """
    if not (isinstance(cls, type) and issubclass(cls, QPBackend)) or not cls.name:
        raise InvalidParameter(
            f"register_backend takes a QPBackend subclass with a `name`, got {cls!r}.")
    BACKENDS[cls.name] = cls
    return cls


def installed_solvers() -> list[str]:
    """Names of the QP solvers qpsolvers finds on this machine, sorted.

    Example:
        >>> "daqp" in installed_solvers()
        True
    """
    import qpsolvers

    return sorted(qpsolvers.available_solvers)


def make_backend(solver: str, persistent: bool = True, **options: Any) -> QPBackend:
    """Return a back-end for ``solver`` (a name in ``qpsolvers.available_solvers``).

    Args:
        solver: e.g. ``"daqp"``, ``"osqp"``, ``"proxqp"``, ``"quadprog"``.
        persistent: Use our own adapter where there is one (:data:`BACKENDS`); False routes
            every solve through ``qpsolvers.solve_problem`` instead.
        options: Solver settings, passed through.

    Raises:
        SolverNotInstalled: For a solver qpsolvers does not find (the message says what
            to install).

    Example:
        >>> type(make_backend("daqp")).__name__, type(make_backend("daqp", False)).__name__
        ('DaqpBackend', 'QpsolversBackend')
    """
    # Importing the modules registers their back-ends.
    from . import daqp_backend, osqp_backend, proxqp_backend, quadprog_backend  # noqa: F401
    from .qpsolvers_backend import QpsolversBackend

    available = installed_solvers()
    if solver not in available:
        raise SolverNotInstalled(solver, available)
    if persistent and solver in BACKENDS:
        return BACKENDS[solver](**options)
    return QpsolversBackend(solver, **options)
