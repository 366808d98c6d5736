r"""The compiled step kernel: the hot path of an :class:`~qpretarget.solvers.IKSolver` solve
in one call to C, with the same steps as the pure-Python path.

What it does at a solve, in C (``qpretarget/solvers/_step_kernel.c``): the rows and errors
of the keypoint tasks (points, MuJoCo's point Jacobians from ``cdof`` and ``subtree_com``,
the hand or world frame, the LM term) and of ``mink.PostureTask``; :math:`H = R^T R`,
:math:`c = -R^T r` and the damping; the box of one ``mink.ConfigurationLimit``; and the
box QP of :class:`~qpretarget.solvers.daqp_backend.DaqpBackend`, first on the kept active
set (:mod:`.active_set`, one MuJoCo Cholesky) and else by DAQP's C API, with the same
scaling, finite checks, cold retry and residual. Everything the kernel has no compiled form
for stays in Python, in the same buffers, and is counted (:attr:`StepPlan.python_rows`):

* tasks other than keypoint and posture tasks (a palm pose, a frame task, a user's task)
  write their rows in Python before the call; a task with only a dense objective, a model
  whose ``nq`` differs from its ``nv``, or a back-end other than our DAQP one keeps the
  whole solve in Python (:attr:`StepPlan.reason`);
* limits other than one ``mink.ConfigurationLimit`` on every dof give their box in Python;
* coupled joints (a model's mimic joints and joint equalities, one hard
  :class:`~qpretarget.tasks.TendonCouplingTask` whose laws are quartics at most, no
  follower a leader) are eliminated in C: each follower moves with its leader, and the QP
  left in the other dofs is a box QP, with the same solution
  (:attr:`StepPlan.eliminated_couplings`);
* other equality or inequality rows (collision avoidance, a user's hard task): the kernel
  writes :math:`H`, :math:`c` and the box, and the back-end's Python ``solve`` takes the
  rows.

Why a plain CPython extension: it needs nothing to build but a C compiler and the Python
headers (no numpy headers, nanobind or CMake), and no library to link against: MuJoCo's
``mju_cholFactor``/``mju_cholSolve`` and DAQP's ``daqp_quadprog`` are looked up at run time
(ctypes) in the very libraries the installed ``mujoco`` and ``daqp`` packages load, and
handed to the kernel as addresses. No MuJoCo struct layout is used (the arrays are the
numpy views of ``MjData``); DAQP's three public structs are declared after daqp 0.11's
headers, so the kernel is used only with a daqp in :data:`DAQP_VERSIONS`, and only after one
solve through them matched daqp's own Python API.

Where the extension was not built (no compiler at ``pip install``), or with
``QPRETARGET_PURE_PYTHON=1`` in the environment, every solve runs in pure Python, and the
``qpretarget`` logger says so once, at import.

Example:
    >>> status = kernel_status()
    >>> status.startswith("compiled") or status.startswith("pure Python")
    True
"""

from __future__ import annotations

import ctypes
import glob
import importlib
import logging
import os
import sys
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import mink
import numpy as np

from ..tasks.coupling_law import (
    CouplingLaw,
    JointEqualityLaws,
    LinearCouplingLaw,
    PolynomialCouplingLaw,
)
from ..tasks.keypoint_position_task import KeypointTaskBlock, dof_chain
from ..tasks.palm_pose_task import SMALL_ANGLE, PalmPoseTask
from ..tasks.tendon_coupling_task import TendonCouplingTask
from .active_set import (
    DUAL_TOLERANCE,
    GUESS_UPDATES,
    PIVOT_TOLERANCE,
    SOLVED_ON_KEPT_ACTIVE_SET,
)
from .backend import INFINITE_BOUND, QPResult, guarded_solve
from .daqp_backend import DaqpBackend
from .rows import KeypointRows, OwnRowsWriter, PostureRowWriter

if TYPE_CHECKING:
    from .ik_solver import IKSolver

__all__ = ["DAQP_VERSIONS", "ENVIRONMENT_SWITCH", "StepPlan", "kernel_status", "plan_for"]

#: Set to 1 (at install or at run time) for the pure-Python path.
ENVIRONMENT_SWITCH = "QPRETARGET_PURE_PYTHON"

#: The daqp releases whose public structs the kernel's declarations match (0.11.x).
DAQP_VERSIONS = ((0, 11), (0, 12))

_logger = logging.getLogger("qpretarget")


def _library(directory: str, patterns: Sequence[str]) -> ctypes.CDLL:
    for pattern in patterns:
        for path in sorted(glob.glob(os.path.join(directory, pattern))):
            return ctypes.CDLL(path)
    raise OSError(f"no {' or '.join(patterns)} in {directory}")


def _functions() -> tuple[tuple[int, ...], Any]:
    """The addresses of the C functions the kernel calls, and the daqp module."""
    from importlib.metadata import version as installed_version

    import daqp
    import mujoco

    daqp_version = installed_version("daqp")  # the module has no __version__
    version = tuple(int(part) for part in daqp_version.split(".")[:2])
    if not DAQP_VERSIONS[0] <= version < DAQP_VERSIONS[1]:
        raise ImportError(f"daqp {daqp_version}: the kernel's DAQP structs are those of "
                          "daqp 0.11")
    mujoco_library = _library(os.path.dirname(mujoco.__file__),
                              ("libmujoco.so*", "libmujoco*.dylib", "mujoco.dll"))
    daqp_library = ctypes.CDLL(daqp.__file__)

    def address(library: ctypes.CDLL, name: str) -> int:
        value = ctypes.cast(getattr(library, name), ctypes.c_void_p).value
        if not value:
            raise ImportError(f"{name} has no address")
        return value

    return (address(mujoco_library, "mju_cholFactor"), address(mujoco_library, "mju_cholSolve"),
            address(daqp_library, "daqp_quadprog"),
            address(daqp_library, "daqp_default_settings"),
            address(mujoco_library, "mj_kinematics"), address(mujoco_library, "mj_comPos"),
            address(mujoco_library, "mju_mat2Quat"), address(mujoco_library, "mju_negQuat"),
            address(mujoco_library, "mju_mulQuat"), address(mujoco_library, "mju_quat2Vel")), daqp


def _checked_kernel() -> tuple[Any, tuple[int, ...] | None, str]:
    """The extension module, the function addresses and the status (or None and why)."""
    if os.environ.get(ENVIRONMENT_SWITCH, "").strip() not in ("", "0"):
        return None, None, f"pure Python ({ENVIRONMENT_SWITCH}={os.environ[ENVIRONMENT_SWITCH]})"
    try:
        _step_kernel = importlib.import_module(f"{__package__}._step_kernel")
    except ImportError:
        return None, None, ("pure Python (the compiled step kernel was not built: "
                            "reinstall qpretarget where a C compiler works)")
    try:
        functions, daqp = _functions()
        if (_step_kernel.PIVOT_TOLERANCE != PIVOT_TOLERANCE
                or _step_kernel.DUAL_TOLERANCE != DUAL_TOLERANCE
                or _step_kernel.INFINITE_BOUND != INFINITE_BOUND
                or getattr(_step_kernel, "GUESS_UPDATES", None) != GUESS_UPDATES
                or not hasattr(_step_kernel.Kernel, "add_palms")):
            raise ImportError("the kernel's tolerances differ from qpretarget's")
        # One solve through the declared structs against daqp's Python API: a layout that
        # does not hold shows here, not in a control loop.
        H = np.array([[4.0, 1.0, 0.0], [1.0, 3.0, 0.5], [0.0, 0.5, 2.0]])
        f = np.array([-8.0, 1.0, -3.0])
        upper, lower = np.array([1.0, 1.0, 1.0]), np.array([-1.0, -0.25, -1.0])
        x, lam = np.zeros(3), np.zeros(3)
        exitflag = _step_kernel.daqp_solve_box(functions[2:4], (("zero_tol", 1e-15),), H.copy(),
                                               f.copy(), upper.copy(), lower.copy(), x, lam)
        expected, _, expected_flag, info = daqp.solve(H, f, np.zeros((0, 3)), upper, lower,
                                                      np.zeros(3, dtype=np.intc),
                                                      zero_tol=1e-15)
        if (exitflag != expected_flag or not np.allclose(x, expected, rtol=0, atol=1e-12)
                or not np.allclose(lam, info["lam"], rtol=0, atol=1e-12)):
            raise ImportError("DAQP's C API gave another answer than its Python API")
    except (ImportError, OSError, AttributeError, ValueError, LookupError) as error:
        return None, None, f"pure Python (the compiled step kernel is not usable: {error})"
    return _step_kernel, functions, "compiled"


def _in_the_command() -> bool:
    """Whether this process is the ``qpretarget`` command, which says which path its steps
    took after each run's summary instead (a line at import would precede every one-line
    error)."""
    return bool(getattr(sys.modules.get("qpretarget"), "_THE_COMMAND", False))


KERNEL, _FUNCTIONS, _STATUS = _checked_kernel()
if KERNEL is None:
    _logger.log(logging.INFO if ENVIRONMENT_SWITCH in _STATUS or _in_the_command()
                else logging.WARNING, "qpretarget solves in %s", _STATUS)


def kernel_status() -> str:
    """``"compiled"``, or ``"pure Python (why)"``: the path solves take in this process.

    Example:
        >>> kernel_status() in ("compiled",) or "pure Python" in kernel_status()
        True
    """
    return _STATUS


#: DaqpBackend's own solve, which the kernel stands in for.
_DAQP_SOLVE = DaqpBackend.solve

#: The DAQP settings the kernel takes by name (DaqpBackend's options beyond these keep the
#: solve in Python).
_DAQP_SETTINGS = frozenset({
    "primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol", "cycle_tol",
    "iter_limit", "fval_bound", "eps_prox", "eta_prox", "rho_soft", "rel_subopt",
    "abs_subopt", "sing_tol", "refactor_tol", "time_limit", "w_soft", "eq_reduction",
    "presolve"})


class StepPlan:
    """How an :class:`~qpretarget.solvers.IKSolver` solves: the compiled kernel's plan.

    Attributes:
        compiled: Whether the kernel serves the solves (else all of it is Python).
        reason: Why not, when it does not ("" when it does).
        compiled_rows / python_rows: The tasks written by the kernel, and those whose rows
            Python writes into the same buffer (type names, in order).
        python_box: The box limits are computed in Python (not one ConfigurationLimit).
        python_solve: The QP is solved by the back-end's Python ``solve`` (the problem has
            equality or inequality rows the kernel does not eliminate).
        eliminated_couplings: The coupled pairs the kernel eliminates (0 for none).

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> from qpretarget.solvers import IKSolver
        >>> from qpretarget.tasks import FingertipTask
        >>> robot = load_model("shadow_hand")
        >>> configuration = mink.Configuration(robot.model, robot.initial_q())
        >>> posture = mink.PostureTask(robot.model, cost=1e-3)
        >>> plan = IKSolver(configuration, [FingertipTask(robot, "index"), posture]).plan
        >>> plan.compiled == (kernel_status() == "compiled"), plan.python_rows
        (True, [])
    """

    def __init__(self, solver: IKSolver):
        self.solver = solver
        self.compiled = False
        self.reason = ""
        self.compiled_rows: list[str] = []
        self.python_rows: list[str] = []
        self.python_box = False
        self.python_solve = False
        self.eliminated_couplings = 0
        self._couplings: tuple | None = None  # the coupling task and its laws, when eliminated
        self._box_n = solver._c.shape[0]  # the box QP's variables
        self._box_indices: np.ndarray | None = None  # the dofs the box's limit holds
        self._kernel: Any = None
        self._backend = solver.backend
        self._python_slices: tuple = ()
        self._iterates = False
        # the point tasks, bindings and anchor step() bound
        self._step_binding: tuple = (None, -1, None)
        self._build()

    def summary(self) -> str:
        """One line: the path and what of it stays in Python.

        Example:
            >>> import mink
            >>> from qpretarget.models import load_model
            >>> from qpretarget.solvers import IKSolver
            >>> robot = load_model("shadow_hand")
            >>> configuration = mink.Configuration(robot.model, robot.initial_q())
            >>> plan = IKSolver(configuration, [mink.PostureTask(robot.model, cost=1.0)],
            ...                 solver="quadprog").plan
            >>> plan.summary() in ("pure Python (the back-end is quadprog, not daqp)",
            ...                    kernel_status())  # the latter: no kernel in this process
            True
        """
        if not self.compiled:
            return self.reason
        parts = []
        if self.python_rows:
            parts.append("Python rows: " + ", ".join(self.python_rows))
        if self.python_box:
            parts.append("box in Python")
        if self.python_solve:
            parts.append("rows solved in Python")
        if self.eliminated_couplings:
            parts.append(f"{self.eliminated_couplings} coupled joints eliminated")
        return "compiled" + (f" ({'; '.join(parts)})" if parts else "")

    def _refuse(self, reason: str) -> None:
        self.compiled, self.reason = False, f"pure Python ({reason})"

    def _build(self) -> None:
        solver = self.solver
        configuration = solver.configuration
        model, data = configuration.model, configuration.data
        backend = solver.backend
        if KERNEL is None or _FUNCTIONS is None:
            self.reason = _STATUS
            return
        if not solver.use_kernel:
            self._refuse("asked for")
            return
        if type(backend) is not DaqpBackend:
            self._refuse(f"the back-end is {backend.name or type(backend).__name__}, not daqp")
            return
        unknown = sorted(set(backend.options) - _DAQP_SETTINGS)
        if unknown:
            self._refuse(f"DAQP options it does not take: {', '.join(unknown)}")
            return
        if solver._dense:
            self._refuse("a task gives only a dense objective: "
                         + ", ".join(type(task.task).__name__ for task in solver._dense))
            return
        if model.nq != model.nv:
            self._refuse("the model has ball or free joints")
            return
        nv = model.nv
        keypoint_blocks, postures, keypoint_writers, posture_writers = [], [], [], []
        palms, python_slices = [], []
        start = 0
        for writer, (write, rows, errors) in zip(solver._writers, solver._slices, strict=True):
            if isinstance(writer, KeypointRows):
                inner = writer.writer
                hand = -1 if inner._hand is None else int(inner._hand)
                bodies = np.array([task.body_id for task in writer.tasks], dtype=np.intc)
                roots = np.array([model.body_rootid[body] for body in bodies], dtype=np.intc)
                keypoint_blocks.append((start, hand, bodies, roots,
                                        np.ascontiguousarray(inner._offsets.reshape(-1, 3)),
                                        inner._row_weights, inner._error_scale,
                                        inner._lm_rows,
                                        np.ascontiguousarray(inner._mask.reshape(-1, nv))))
                keypoint_writers.append(inner)
                self.compiled_rows += [type(task).__name__ for task in writer.tasks]
            elif isinstance(writer, PostureRowWriter):
                postures.append(start)
                posture_writers.append(writer)
                self.compiled_rows.append(type(writer.task).__name__)
            elif isinstance(writer, OwnRowsWriter) and type(writer.task) is PalmPoseTask:
                body = writer.task.body_id
                palms.append((start, body, int(model.body_rootid[body]),
                              dof_chain(model, body), writer.task))
                self.compiled_rows.append("PalmPoseTask")
            else:
                python_slices.append((write, rows, errors))
                self.python_rows += [type(task).__name__ for task in writer.tasks]
            start += writer.rows
        box_limits = solver._box.limits
        self._box_limit = None
        if (len(box_limits) == 1 and type(box_limits[0]) is mink.ConfigurationLimit
                and limits_dofs_of_the_model(box_limits[0], nv)):
            self._box_limit = box_limits[0]
        self.python_box = self._box_limit is None
        couplings = (None if solver._inequalities.limits
                     else _eliminable_couplings(solver.constraints, nv))
        self.python_solve = couplings is None and bool(
            solver.constraints or solver._inequalities.limits)
        self._lam = np.zeros(nv)
        options = backend.options
        fallback = backend._fallback
        try:
            self._kernel = KERNEL.Kernel(
                (solver._rows, solver._errors, solver._H, solver._c, solver.lower,
                 solver.upper, data.qpos, data.xpos, data.xmat, data.subtree_com, data.cdof,
                 self._lam),
                tuple(keypoint_blocks), tuple(postures), _FUNCTIONS[:6], tuple(options.items()),
                None if fallback is None else tuple(fallback.items()), model._address,
                data._address)
            if palms:
                self._kernel.add_palms(tuple(palms), _FUNCTIONS[6:10], data.xquat,
                                       SMALL_ANGLE)
            limit = self._box_limit
            if limit is not None and limit.indices.size != nv:
                # a model with unlimited joints (a free hand base): those stay unbounded
                self._kernel.limit_dofs(np.ascontiguousarray(limit.indices, dtype=np.intc))
            self._box_indices = None if limit is None else limit.indices
            if couplings is not None:
                task, followers, leaders, coefficients, leader_zero, follower_zero = couplings
                self._kernel.add_couplings(followers, leaders, coefficients, leader_zero,
                                           follower_zero, task)
                self._couplings = (task, task.laws, tuple(task.laws), task.j1_dofs,
                                   task.j2_dofs, task.j1_qpos, task.j2_qpos)
                self.eliminated_couplings = followers.shape[0]
                self._box_n = nv - followers.shape[0]
        except (ValueError, TypeError, KeyError) as error:
            self._refuse(f"the kernel refused the problem: {error}")
            return
        self._keypoint_writers = tuple(keypoint_writers)
        self._posture_writers = tuple(posture_writers)
        self._python_slices = tuple(python_slices)
        self.compiled = True
        self._iterates = not (self._python_slices or self.python_box or self.python_solve)

    def kinematics(self, q: np.ndarray) -> None:
        """``data.qpos[:] = q``, ``mj_kinematics`` and ``mj_comPos`` in one call (what a
        solve reads; the plan must be :attr:`compiled`)."""
        self._kernel.kinematics(q)

    @property
    def serves(self) -> bool:
        """Whether the kernel solves now: :attr:`compiled`, the solver's back-end still the
        one the plan was made for, and its ``solve`` still DaqpBackend's own (a back-end
        set in its place, or a ``solve`` replaced on the class or the object, is called in
        Python)."""
        backend = self._backend
        return (self.compiled and self.solver.backend is backend
                and DaqpBackend.solve is _DAQP_SOLVE and "solve" not in backend.__dict__
                and self._couplings_as_planned() and self._limit_as_planned())

    @property
    def iterates(self) -> bool:
        """Whether :meth:`iterate` serves: :attr:`serves`, with nothing that reads the
        kinematics in Python (rows or box) or solves in Python."""
        backend = self._backend
        return (self._iterates and self.solver.backend is backend
                and DaqpBackend.solve is _DAQP_SOLVE and "solve" not in backend.__dict__
                and self._couplings_as_planned() and self._limit_as_planned())

    def _limit_as_planned(self) -> bool:
        """Whether the box's limit still holds the dofs the kernel was told of (mink keeps
        them in a read-only ``indices``; one set anew is solved in Python)."""
        limit = self._box_limit
        return limit is None or limit.indices is self._box_indices

    def _couplings_as_planned(self) -> bool:
        """Whether the eliminated coupling task is still the one the kernel was given: the
        solver's only constraint, with the same laws and joints (its gain is read at every
        solve); an edited one is solved in Python from then on, as its rows say."""
        couplings = self._couplings
        if couplings is None:
            return True
        task, laws, law_items = couplings[:3]
        constraints = self.solver.constraints
        return (len(constraints) == 1 and constraints[0] is task and task.laws is laws
                and tuple(laws) == law_items and task.j1_dofs is couplings[3]
                and task.j2_dofs is couplings[4] and task.j1_qpos is couplings[5]
                and task.j2_qpos is couplings[6])

    def _parameters(self) -> tuple[tuple, tuple]:
        """What the kernel reads of the tasks at this solve (see the writers'
        ``kernel_parameters``)."""
        return (tuple(writer.kernel_parameters() for writer in self._keypoint_writers),
                tuple(writer.kernel_parameters() for writer in self._posture_writers))

    def _box(self) -> tuple[np.ndarray, np.ndarray, float] | None:
        limit = self._box_limit
        return None if limit is None else (limit.lower, limit.upper, float(limit.gain))

    def _result(self, x: np.ndarray, outcome: tuple) -> QPResult:
        """The :class:`QPResult` of a box solve (the kernel's ``outcome``), with the
        back-end's bookkeeping done as its ``_solve_box`` does it."""
        code, iterations, elapsed, residual, _, exitflag, changed, fixed = outcome
        backend = self.solver.backend
        assert isinstance(backend, DaqpBackend)
        if code == KERNEL.KEPT:
            # The kernel wrote the guess it updated on the way (BoxActiveSet.solve).
            if changed and backend._kept is not None:
                backend._kept.sign_written(fixed)
            backend.previous = x
            return QPResult(x, True, 0, elapsed, SOLVED_ON_KEPT_ACTIVE_SET, 0.0)
        if code == KERNEL.SOLVED:
            # The kernel wrote the kept active set's new sign (remember_multipliers).
            if changed and backend._kept is not None:
                backend._kept.sign_written(fixed)
            if backend.warm_start:
                backend._box_active = (self._lam[:self._box_n] != 0).astype(np.intc)
            backend.previous = x
            return QPResult(x, True, iterations, elapsed, "solved", residual)
        if code == KERNEL.FAILED:
            backend._box_active = None
            return QPResult(None, False, iterations, elapsed, f"exitflag {exitflag}")
        return QPResult(None, False, 0, 0.0, "problem holds NaN or infinite values")

    def compute_step(self, dt: float, velocity_dt: float | None) -> QPResult:
        """:meth:`IKSolver.compute_step <qpretarget.solvers.IKSolver.compute_step>` through
        the kernel (the plan must :attr:`serve <serves>`)."""
        solver = self.solver
        lm_term = 0.0
        for write, rows, errors in self._python_slices:
            lm_term += write(rows, errors)
        box = self._box()
        if box is None:
            solver._box.compute(dt, velocity_dt)
        keypoint, posture = self._parameters()
        backend = solver.backend
        x = np.empty(solver._c.shape[0])
        if self.python_solve:
            self._kernel.solve(x, solver.damping, lm_term, keypoint, posture, box, None, None,
                               False)
            G, h = (solver._inequalities.compute(dt) if solver._inequalities.limits
                    else (None, None))
            A, b = solver._equalities.compute() if solver.constraints else (None, None)
            return guarded_solve(backend, solver._H, solver._c, solver.lower, solver.upper,
                                 A, b, G, h)
        assert isinstance(backend, DaqpBackend)
        kept = backend.box_buffers(self._box_n)
        outcome = self._kernel.solve(x, solver.damping, lm_term, keypoint, posture, box,
                                     None if kept is None else kept._sign,
                                     backend._box_active if backend.warm_start else None, True)
        return self._result(x, outcome)

    def iterate(self, q: np.ndarray, limits: tuple[np.ndarray, np.ndarray] | None = None
                ) -> tuple[QPResult, np.ndarray | None]:
        """One QP iteration from ``q`` in one call (the plan must :attr:`iterate
        <iterates>`): the kinematics at ``q``, the solve, and ``q + x`` (clipped to
        ``limits``, lower and upper, when given) when the solve found a step inside its
        box, else None (the caller's safety policy then takes the result). The result is
        also the solver's ``last_result``."""
        solver = self.solver
        backend = solver.backend
        assert isinstance(backend, DaqpBackend)
        keypoint = tuple([writer.kernel_parameters() for writer in self._keypoint_writers])
        posture = tuple([writer.kernel_parameters() for writer in self._posture_writers])
        n, box_n = q.shape[0], self._box_n
        x, moved = np.empty(n), np.empty(n)
        kept = backend._kept if backend._box_size == box_n else backend.box_buffers(box_n)
        outcome = self._kernel.iterate(q, moved, x, solver.damping, 0.0, keypoint, posture,
                                       self._box(), None if kept is None else kept._sign,
                                       backend._box_active if backend.warm_start else None,
                                       limits)
        result = solver.last_result = self._result(x, outcome)
        code = outcome[0]
        inside = code == KERNEL.KEPT or (code == KERNEL.SOLVED and outcome[3] <= 0.0)
        return result, (moved if inside else None)

    def step(self, q: np.ndarray, points: np.ndarray, dt: float, point_tasks: Sequence[Any],
             flat: np.ndarray, limits: tuple[np.ndarray, np.ndarray] | None = None,
             anchor: tuple[np.ndarray, np.ndarray] | None = None
             ) -> tuple[QPResult, np.ndarray | None] | None:
        """A control step of one QP iteration in one call (the plan must :attr:`iterate
        <iterates>`): when ``q`` is a float64 array of nv numbers, ``dt`` a float in
        (0, inf) and ``q`` and the tracked points finite, the tracked points (``points``,
        the 21 hand points, at the flat indices ``flat``, intc (3 P,)) written as the
        targets of ``point_tasks`` (in the fixed frame ``anchor``, a position (3,) and a
        rotation (3, 3), when given: :math:`p_0 + R p`), then what :meth:`iterate` does;
        None, with nothing changed, for any other inputs (the caller's checks then say what
        is wrong).

        The tasks' parameters are read at the step as :meth:`iterate` reads them: a run
        of keypoint tasks' again when its block's version (bumped by their setters) or a
        binding of blocks changed, a posture task's and the limit's every time.
        """
        binding = self._step_binding
        if binding[0] is not point_tasks or binding[1] != KeypointTaskBlock.bindings or (
                binding[2] is not anchor):
            self._bind_step(point_tasks, flat, anchor)
        solver = self.solver
        backend = solver.backend
        assert isinstance(backend, DaqpBackend)
        n, box_n = solver._c.shape[0], self._box_n
        x, moved = np.empty(n), np.empty(n)
        kept = backend._kept if backend._box_size == box_n else backend.box_buffers(box_n)
        outcome = self._kernel.step(q, points, dt, moved, x, solver.damping,
                                    None if kept is None else kept._sign,
                                    backend._box_active if backend.warm_start else None,
                                    limits)
        if outcome is None:
            return None
        result = solver.last_result = self._result(x, outcome)
        code = outcome[0]
        inside = code == KERNEL.KEPT or (code == KERNEL.SOLVED and outcome[3] <= 0.0)
        return result, (moved if inside else None)

    def _bind_step(self, point_tasks: Sequence[Any], flat: np.ndarray,
                   anchor: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        """Tell the kernel where :meth:`step` writes the targets and reads the tasks."""
        KeypointTaskBlock.settle(point_tasks)
        writers = self._keypoint_writers
        self._kernel.bind_step(np.ndarray, tuple(task._record for task in point_tasks),
                               np.ascontiguousarray(flat, dtype=np.intc), tuple(writers),
                               tuple(writer.block for writer in writers), KeypointTaskBlock,
                               tuple(writer.task for writer in self._posture_writers),
                               self._posture_writers, self._box_limit,
                               None if anchor is None else tuple(anchor))
        self._step_binding = (point_tasks, KeypointTaskBlock.bindings, anchor)


def limits_dofs_of_the_model(limit: mink.ConfigurationLimit, nv: int) -> bool:
    """Whether ``limit`` bounds dofs of the model, each once, with a bound per dof
    (``lower`` and ``upper`` of length nv): what the kernel's box reads."""
    indices = np.asarray(limit.indices)
    return (np.shape(limit.lower) == (nv,) and np.shape(limit.upper) == (nv,)
            and indices.ndim == 1 and np.unique(indices).size == indices.size
            and bool(np.all((indices >= 0) & (indices < nv))))


def _law_quartics(law: CouplingLaw, pairs: int) -> tuple[np.ndarray, np.ndarray,
                                                          np.ndarray] | None:
    """A coupling law as MuJoCo's joint-equality quartic per pair: ``(coefficients (pairs,
    5), leader_zero, follower_zero)``, or None for a law of no such form."""
    zeros = np.zeros(pairs)
    if type(law) is JointEqualityLaws:
        if len(law.couplings) != pairs:
            return None
        return (np.ascontiguousarray(law._polycoef.T), law._leader_zero.copy(),
                law._follower_zero.copy())
    coefficients: tuple[float, ...]
    if type(law) is LinearCouplingLaw:
        coefficients = (law.offset, law.ratio, 0.0, 0.0, 0.0)
    elif type(law) is PolynomialCouplingLaw and len(law.coefficients) <= 5:
        coefficients = tuple(law.coefficients) + (0.0,) * (5 - len(law.coefficients))
    else:
        return None
    return np.tile(np.array(coefficients, dtype=float), (pairs, 1)), zeros, zeros.copy()


def _eliminable_couplings(constraints: Sequence[Any], nv: int) -> tuple | None:
    """What the kernel needs to eliminate the solver's hard rows, when they are one
    :class:`~qpretarget.tasks.TendonCouplingTask` of one law for all pairs (or one per pair)
    of quartic form at most, each follower once and none a leader: ``(task, followers,
    leaders, coefficients, leader_zero, follower_zero)``; else None."""
    if len(constraints) != 1 or type(constraints[0]) is not TendonCouplingTask:
        return None
    task = constraints[0]
    followers = np.ascontiguousarray(task.j1_dofs, dtype=np.intc)
    leaders = np.ascontiguousarray(task.j2_dofs, dtype=np.intc)
    pairs = followers.shape[0]
    if (pairs == 0 or pairs >= nv or np.unique(followers).size != pairs
            or np.intersect1d(followers, leaders).size
            or not np.array_equal(task.j1_dofs, task.j1_qpos)
            or not np.array_equal(task.j2_dofs, task.j2_qpos)):
        return None
    laws = task.laws
    if all(law is laws[0] for law in laws):
        quartics = _law_quartics(laws[0], pairs)
        if quartics is None:
            return None
        coefficients, leader_zero, follower_zero = quartics
    else:
        per_pair = [_law_quartics(law, 1) for law in laws]
        if any(item is None or type(law) is JointEqualityLaws
               for item, law in zip(per_pair, laws, strict=True)):
            return None
        coefficients = np.vstack([item[0] for item in per_pair])  # type: ignore[index]
        leader_zero, follower_zero = np.zeros(pairs), np.zeros(pairs)
    return task, followers, leaders, coefficients, leader_zero, follower_zero


def plan_for(solver: IKSolver) -> StepPlan:
    """The :class:`StepPlan` of ``solver`` (made when its buffers are made)."""
    return StepPlan(solver)
