"""The solve layer, in mink's vocabulary: tasks + limits + configuration -> a joint velocity.

* :func:`solve_ik` / :class:`IKSolver`: one weighted QP, a drop-in for ``mink.solve_ik``;
* :func:`solve_hierarchy` / :class:`HierarchicalIKSolver`: strict priorities, one QP per
  level, hard limits at every level;
* QP back-ends, one module each behind a registry (:func:`make_backend`), each returning a
  :class:`QPResult` with the primal residual, iterations and solve time, and each declaring
  what it can do (:class:`Capabilities`, :func:`backend_capabilities`); a user's back-end
  registers with one call (:func:`register_backend`).

Example:
    >>> import mink
    >>> from qpretarget.models import load_model
    >>> from qpretarget.solvers import solve_ik
    >>> robot = load_model("shadow_hand")
    >>> configuration = mink.Configuration(robot.model, robot.initial_q())
    >>> posture = mink.PostureTask(robot.model, cost=1.0)
    >>> posture.set_target(robot.initial_q())
    >>> solve_ik(configuration, [posture], 0.01, "daqp").shape
    (24,)
"""

from .backend import INFINITE_BOUND as INFINITE_BOUND
from .backend import Capabilities as Capabilities
from .backend import QPBackend as QPBackend
from .backend import QPResult as QPResult
from .hierarchy import SOLVERS_TAKING_DEPENDENT_EQUALITIES as SOLVERS_TAKING_DEPENDENT_EQUALITIES
from .hierarchy import HierarchicalIKSolver as HierarchicalIKSolver
from .hierarchy import HierarchyResult as HierarchyResult
from .hierarchy import solve_hierarchy as solve_hierarchy
from .ik_solver import IKSolver as IKSolver
from .ik_solver import solve_ik as solve_ik
from .registry import BACKENDS as BACKENDS
from .registry import DeclaredValues as DeclaredValues
from .registry import SolverNames as SolverNames
from .registry import backend_capabilities as backend_capabilities
from .registry import backend_class as backend_class
from .registry import check_backend_options as check_backend_options
from .registry import installed_solvers as installed_solvers
from .registry import make_backend as make_backend
from .registry import register_backend as register_backend
from .registry import registered_backend as registered_backend
from .registry import unregister_backend as unregister_backend

__all__ = [
    "BACKENDS",
    "INFINITE_BOUND",
    "SOLVERS_TAKING_DEPENDENT_EQUALITIES",
    "Capabilities",
    "DeclaredValues",
    "HierarchicalIKSolver",
    "HierarchyResult",
    "IKSolver",
    "QPBackend",
    "QPResult",
    "SolverNames",
    "backend_capabilities",
    "backend_class",
    "check_backend_options",
    "installed_solvers",
    "make_backend",
    "register_backend",
    "registered_backend",
    "solve_hierarchy",
    "solve_ik",
    "unregister_backend",
]
