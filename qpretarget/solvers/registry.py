"""The registry of QP back-ends, by solver name, and the queries of what they can do.

Our own back-ends (DAQP, OSQP, ProxQP, quadprog: a persistent workspace or a direct call)
and a user's register here with one call, :func:`register_backend`; any other solver
qpsolvers finds runs through
:class:`~qpretarget.solvers.qpsolvers_backend.QpsolversBackend`. The registry is asked
first, qpsolvers second, so a back-end qpsolvers does not know at all is a solver like any
other: :func:`installed_solvers` lists it and every controller, benchmark and test that
iterates solvers picks it up. What a solver can do is read from its back-end's declared
:class:`~qpretarget.solvers.backend.Capabilities` (:func:`backend_capabilities`,
:class:`SolverNames`), never from a list of names.

Example:
    >>> from qpretarget.solvers import backend_capabilities, make_backend
    >>> make_backend("quadprog").name, backend_capabilities("quadprog").exact
    ('quadprog', True)
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Iterable, Iterator, Mapping, Sequence, Set
from typing import Any, TypeVar

from ..exceptions import InvalidParameter, SolverNotInstalled
from .backend import Capabilities, QPBackend

#: Back-end classes by solver name: ours (a persistent workspace or a direct call) and the
#: user's (:func:`register_backend`).
BACKENDS: dict[str, type[QPBackend]] = {}

BackendType = TypeVar("BackendType", bound=type[QPBackend])
#: An item of what a set operation on :class:`SolverNames` returns.
Item = TypeVar("Item")

#: The modules of our own back-ends, imported (and so registered) before the registry is
#: first read.
_BUILT_IN_MODULES = tuple(f"{__package__}.{module}" for module in (
    "daqp_backend", "osqp_backend", "proxqp_backend", "quadprog_backend"))

#: Our own back-end classes by solver name, as shipped: a user's may replace one in
#: :data:`BACKENDS`, and the qpsolvers route still reads the solver's properties here.
_BUILT_IN: dict[str, type[QPBackend]] = {}

_loaded = False


def _load_built_in_backends() -> None:
    """Import (and so register) our back-ends, once, before anything reads the registry.

    Every query and :func:`register_backend` call this first, so a user's back-end
    registered under one of our names replaces ours for good (ours cannot register after
    it). The modules import their solver libraries only when a back-end is built.
    """
    global _loaded
    if _loaded:
        return
    _loaded = True  # first: our modules call register_backend while they are imported
    for module in _BUILT_IN_MODULES:
        importlib.import_module(module)


def built_in_backend(solver: str) -> type[QPBackend] | None:
    """Our own back-end class for ``solver`` as shipped, or None.

    Example:
        >>> built_in_backend("daqp").__name__, built_in_backend("my-solver")
        ('DaqpBackend', None)
    """
    _load_built_in_backends()
    return _BUILT_IN.get(solver)


def register_backend(cls: BackendType) -> BackendType:
    """Make ``cls`` the back-end of the solver named ``cls.name``; also a class decorator.

    One call is all a user's back-end needs, whether qpsolvers knows the solver or not:
    it replaces the back-end registered under that name, if any, and from then on
    :func:`make_backend`, :func:`installed_solvers`, the controllers and the benchmarks use
    it. Undo it with :func:`unregister_backend`, or register for a ``with`` block only with
    :func:`registered_backend`.

    Raises:
        InvalidParameter: For anything but a :class:`QPBackend` subclass with a ``name``
            and :class:`~qpretarget.solvers.backend.Capabilities`.

    Example:
        >>> import numpy as np
        >>> @register_backend
        ... class Example(QPBackend):
        ...     name = "example-solver"
        ...     def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
        ...         raise NotImplementedError
        >>> "example-solver" in installed_solvers()
        True
        >>> unregister_backend("example-solver") is Example
        True
    """
    if not (isinstance(cls, type) and issubclass(cls, QPBackend)) or not cls.name:
        raise InvalidParameter(
            f"register_backend takes a QPBackend subclass with a `name`, got {cls!r}.")
    if not isinstance(cls.capabilities, Capabilities):
        raise InvalidParameter(
            f"{cls.__name__}.capabilities must be a qpretarget.solvers.Capabilities, got "
            f"{cls.capabilities!r}; e.g. capabilities = Capabilities(exact=True).")
    _load_built_in_backends()
    BACKENDS[cls.name] = cls
    if cls.__module__ in _BUILT_IN_MODULES:
        _BUILT_IN[cls.name] = cls
    return cls


def unregister_backend(solver: str) -> type[QPBackend]:
    """Remove the back-end registered for ``solver`` and return it.

    A solver qpsolvers knows then runs through qpsolvers (even one of ours: register our
    class again, e.g. ``register_backend(built_in_backend("daqp"))``, to restore it).

    Raises:
        InvalidParameter: When no back-end is registered under that name.

    Example:
        >>> @register_backend
        ... class Temporary(QPBackend):
        ...     name = "temporary-solver"
        ...     def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
        ...         raise NotImplementedError
        >>> unregister_backend("temporary-solver").__name__
        'Temporary'
        >>> "temporary-solver" in installed_solvers()
        False
    """
    _load_built_in_backends()
    if solver not in BACKENDS:
        raise InvalidParameter(f"No back-end is registered for solver {solver!r}; the "
                               f"registered ones are {sorted(BACKENDS)}.")
    return BACKENDS.pop(solver)


@contextlib.contextmanager
def registered_backend(cls: BackendType) -> Iterator[BackendType]:
    """Register ``cls`` for a ``with`` block, then put back what was registered before.

    Example:
        >>> class Scoped(QPBackend):
        ...     name = "quadprog"
        ...     def solve(self, H, c, lower, upper, A=None, b=None, G=None, h=None):
        ...         raise NotImplementedError
        >>> with registered_backend(Scoped):
        ...     type(make_backend("quadprog")).__name__
        'Scoped'
        >>> type(make_backend("quadprog")).__name__
        'QuadprogBackend'
    """
    _load_built_in_backends()
    previous = BACKENDS.get(cls.name)
    register_backend(cls)
    try:
        yield cls
    finally:
        if BACKENDS.get(cls.name) is cls:
            if previous is None:
                del BACKENDS[cls.name]
            else:
                BACKENDS[cls.name] = previous


def _qpsolvers_solvers() -> list[str]:
    import qpsolvers

    return list(qpsolvers.available_solvers)


def installed_solvers() -> list[str]:
    """Names of the QP solvers usable here, sorted: the registered back-ends whose library
    is installed (:meth:`QPBackend.is_installed`), and the solvers qpsolvers finds.

    Example:
        >>> "daqp" in installed_solvers()
        True
    """
    _load_built_in_backends()
    names = {name for name, cls in BACKENDS.items() if cls.is_installed()}
    return sorted(names.union(_qpsolvers_solvers()))


def backend_class(solver: str, persistent: bool = True) -> type[QPBackend]:
    """The class of the back-end :func:`make_backend` builds for ``solver``.

    The registry is asked first (with ``persistent``), qpsolvers second
    (:class:`~qpretarget.solvers.qpsolvers_backend.QpsolversBackend`).

    Raises:
        SolverNotInstalled: For a solver neither the registry nor qpsolvers finds (the
            message says what to install).
        InvalidParameter: For ``persistent=False`` with a registered back-end that
            qpsolvers does not know (there is no qpsolvers route to take).

    Example:
        >>> backend_class("daqp").__name__, backend_class("daqp", persistent=False).__name__
        ('DaqpBackend', 'QpsolversBackend')
    """
    from .qpsolvers_backend import QpsolversBackend

    _load_built_in_backends()
    cls = BACKENDS.get(solver)
    installed = cls is not None and cls.is_installed()
    if persistent and cls is not None and installed:
        return cls
    if solver in _qpsolvers_solvers():
        return QpsolversBackend
    if installed:
        raise InvalidParameter(
            f"QP solver {solver!r} is a registered back-end that qpsolvers does not know, "
            "so it has no qpsolvers route: use persistent=True.")
    raise SolverNotInstalled(solver, installed_solvers())


def backend_capabilities(solver: str, persistent: bool = True) -> Capabilities:
    """What the back-end :func:`make_backend` builds for ``solver`` declares it can do.

    For a registered back-end, its class's declaration; through qpsolvers (a solver
    without one, or ``persistent=False``), the solver's own properties (``exact``,
    ``dependent_equalities``, as our back-end of that name declares them) without what
    our back-ends add (a kept workspace, a warm start, a measured real-time loop).

    Raises:
        SolverNotInstalled / InvalidParameter: As :func:`backend_class`.

    Example:
        >>> backend_capabilities("daqp").dependent_equalities
        True
        >>> backend_capabilities("osqp").kept_workspace
        '_solver'
        >>> backend_capabilities("osqp", persistent=False).kept_workspace is None
        True
    """
    from .qpsolvers_backend import QpsolversBackend

    cls = backend_class(solver, persistent)
    if cls is QpsolversBackend:
        return QpsolversBackend.capabilities_of(solver)
    return cls.capabilities


def _check_capability_names(names: Sequence[str]) -> None:
    unknown = sorted(set(names) - set(Capabilities.names()))
    if unknown:
        raise InvalidParameter(f"Unknown capabilities {unknown}: choose from "
                               f"{Capabilities.names()}.")


class SolverNames(Sequence[str], Set[str]):
    """The registered back-ends declaring some capabilities, by name: a live view.

    The names are read from :data:`BACKENDS` at every use (sorted), so a back-end
    registered later is in it too. It is a sequence (``names[0]``) and a set (``in``,
    ``<=``, ``&``), standing in for the name lists it replaces.

    Args:
        installed: Only the back-ends whose library is installed.
        wanted: Capabilities and the values they must have, e.g. ``exact=True``.

    Raises:
        InvalidParameter: For a name that is not a capability.

    Example:
        >>> exact = SolverNames(exact=True)
        >>> list(exact), "osqp" in exact, exact[0]
        (['daqp', 'quadprog'], False, 'daqp')
        >>> sorted(exact & {"quadprog", "osqp"})
        ['quadprog']
        >>> list(SolverNames())
        ['daqp', 'osqp', 'proxqp', 'quadprog']
    """

    def __init__(self, installed: bool = False, **wanted: Any):
        _check_capability_names(list(wanted))
        self.installed = installed
        self.wanted = wanted

    def _matches(self, cls: type[QPBackend]) -> bool:
        capabilities = cls.capabilities
        return (all(getattr(capabilities, key) == value for key, value in self.wanted.items())
                and (not self.installed or cls.is_installed()))

    def _names(self) -> list[str]:
        _load_built_in_backends()
        return sorted(name for name, cls in BACKENDS.items() if self._matches(cls))

    def __contains__(self, solver: object) -> bool:
        _load_built_in_backends()
        cls = BACKENDS.get(solver) if isinstance(solver, str) else None
        return cls is not None and self._matches(cls)

    def __iter__(self) -> Iterator[str]:
        return iter(self._names())

    def __len__(self) -> int:
        return len(self._names())

    def __getitem__(self, index):
        return self._names()[index]

    @classmethod
    def _from_iterable(cls, names: Iterable[Item]) -> frozenset[Item]:
        # What the set operations (&, |, -) return: the names, not another view.
        return frozenset(names)

    def __repr__(self) -> str:
        wanted = ", ".join(f"{key}={value!r}" for key, value in self.wanted.items())
        return f"SolverNames({wanted}) -> {self._names()}"


class DeclaredValues(Mapping[str, Any]):
    """Solver name to the value of one capability, for each registered back-end that
    declares it (a value other than empty, False or None): a live view, like
    :class:`SolverNames`.

    Example:
        >>> measured = DeclaredValues("real_time_measurement")
        >>> "osqp" in measured, "daqp" in measured, measured.get("daqp")
        (True, False, None)
    """

    def __init__(self, capability: str):
        _check_capability_names([capability])
        self.capability = capability

    def _values(self) -> dict[str, Any]:
        _load_built_in_backends()
        values = {name: getattr(cls.capabilities, self.capability)
                  for name, cls in sorted(BACKENDS.items())}
        return {name: value for name, value in values.items() if value}

    def __getitem__(self, solver: str) -> Any:
        return self._values()[solver]

    def __iter__(self) -> Iterator[str]:
        return iter(self._values())

    def __len__(self) -> int:
        return len(self._values())

    def __repr__(self) -> str:
        return f"DeclaredValues({self.capability!r}) -> {self._values()!r}"


def make_backend(solver: str, persistent: bool = True, **options: Any) -> QPBackend:
    """Return a back-end for ``solver``: the registered one, else qpsolvers'.

    Args:
        solver: e.g. ``"daqp"``, ``"osqp"``, ``"proxqp"``, ``"quadprog"``, or the name of
            a back-end registered with :func:`register_backend`.
        persistent: Use the registered back-end where there is one (:data:`BACKENDS`);
            False routes every solve through ``qpsolvers.solve_problem`` instead.
        options: Solver settings, passed through.

    Raises:
        SolverNotInstalled / InvalidParameter: As :func:`backend_class`.

    Example:
        >>> type(make_backend("daqp")).__name__, type(make_backend("daqp", False)).__name__
        ('DaqpBackend', 'QpsolversBackend')
    """
    from .qpsolvers_backend import QpsolversBackend

    cls = backend_class(solver, persistent)

    def build() -> QPBackend:
        try:
            return (QpsolversBackend(solver, **options) if cls is QpsolversBackend
                    else cls(**options))
        except (TypeError, ValueError, KeyError) as error:
            raise _bad_options(solver, options, f"{type(error).__name__}: {error}") from None

    known = getattr(cls, "option_names", None)
    if known is not None and set(options) - known:
        raise _bad_options(solver, options, (
            f"it reads {', '.join(sorted(known))}, not {', '.join(sorted(set(options) - known))}"
            if known else "it takes no settings"))
    return build()


def check_backend_options(solver: str, persistent: bool = True, **options: Any) -> None:
    """Refuse ``options`` the back-end of ``solver`` cannot solve with, before any solve.

    Options are the back-end's own: a name it does not know, or a value it cannot solve
    with, would show only in the solves, each one failing (and held). So they are tried
    once here, on a back-end of their own, on a small QP with each kind of row the
    back-end takes; and where a back-end ignores names it does not read
    (:attr:`~qpretarget.solvers.backend.QPBackend.option_names`), those are refused.

    Raises:
        InvalidParameter: About ``solver_options``, saying what the back-end made of them.

    Example:
        >>> check_backend_options("daqp", iter_limit=100)
        >>> try:
        ...     check_backend_options("daqp", no_such_setting=1)
        ... except InvalidParameter as error:
        ...     print(error.parameter)
        solver_options
    """
    _trial_solve(make_backend(solver, persistent, **options), solver, options)


def _bad_options(solver: str, options: Mapping[str, Any], why: str) -> InvalidParameter:
    return InvalidParameter(
        f"{{option}} {dict(options)!r}: the {solver} back-end does not solve with them "
        f"({why}). Give the {solver} solver's own setting names and values (see its "
        "documentation), or leave them out.", parameter="solver_options")


def _trial_solve(backend: QPBackend, solver: str, options: Mapping[str, Any]) -> None:
    """Solve a small QP with every kind of row the back-end takes (each kind may take
    another path through the solver), refusing the options when one fails."""
    import numpy as np

    H, c = np.diag([2.0, 1.0, 1.0]), np.array([1.0, -1.0, 0.5])
    lower, upper = -np.ones(3), np.ones(3)
    rows: dict[str, Any] = {}
    if backend.capabilities.inequalities:
        rows.update(G=np.array([[1.0, 1.0, 0.0]]), h=np.array([0.5]))
    if backend.capabilities.equalities:
        rows.update(A=np.array([[0.0, 0.0, 1.0]]), b=np.array([0.1]))
    for problem in ({}, rows) if rows else ({},):
        try:
            result = backend.solve(H, c, lower, upper, **problem)
        except Exception as error:  # a back-end's own error for its own settings
            raise _bad_options(solver, options, f"{type(error).__name__}: {error}") from None
        if not result.found:
            raise _bad_options(solver, options, "a trial solve of a 3-variable QP failed: "
                               f"{result.status or 'no solution'}")
