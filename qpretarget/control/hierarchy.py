r"""``qp-hierarchy``: strict priorities, one QP per level, higher levels kept as constraints.

Level 1 holds the fingertips (and the palm pose, and a soft coupling), level 2 the DIPs,
level 3 posture; each is solved within the optimal set of the levels above, with the joint
limits hard at every level (:class:`~qpretarget.solvers.HierarchicalIKSolver`, whose
docstring states the maths). Changing or adding a lower-level task never changes a higher
level's residual. Neither mink (weights only) nor the paper's null-space method (no
inequalities) offers this.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from ..exceptions import IterativeSolverDeadlineWarning
from ..models import RobotModel
from ..settings import Config, Number, setting
from ..solvers import DeclaredValues, HierarchicalIKSolver, SolverNames, backend_capabilities
from .base import register_controller
from .qp_controller import QPConfig, QPController
from .safety import step_from
from .task_list import TaskLevels

__all__ = ["BUILT_IN_LEVELS", "HierarchicalQP", "HierarchyConfig", "REAL_TIME_SOLVERS"]

#: The built-in levels: 0 the fingertips (with the palm pose and a soft coupling), 1 the
#: DIPs, 2 posture. A task of yours without a level is solved at a level of its own below
#: them (:data:`BUILT_IN_LEVELS`).
BUILT_IN_LEVELS = 3


@dataclass(frozen=True)
class HierarchyConfig(QPConfig):
    """:class:`~qpretarget.control.qp_controller.QPConfig` plus the hierarchy's
    ``rank_tolerance`` (``qp-hierarchy``, :class:`HierarchicalQP`).

    Attributes:
        rank_tolerance: Relative singular-value cut-off of the kept rows' basis, > 0 [-].

    Example:
        >>> HierarchyConfig(iterations=2).rank_tolerance
        1e-09
    """

    rank_tolerance: float = setting(1e-9, Number(0.0, low_open=True))


#: Solvers whose back-end declares ``real_time`` (``qpretarget.solvers.Capabilities``):
#: measured to keep ``qp-hierarchy`` within a 10 ms control period at the 99th percentile
#: on the real stream (below); any other solver is warned about at construction. A live
#: view of the registry: a back-end registered later counts by what it declares.
REAL_TIME_SOLVERS = SolverNames(real_time=True)

#: ``qp-hierarchy`` on the real MediaPipe landmarks of ``shared/data`` (621 frames at 30 Hz)
#: on the Menagerie Shadow Hand, 5 control steps a frame (the stream benchmark's set-up),
#: 3,105 steps, garbage collector off, on a 2-core machine under a load average of 4 to 6
#: (other test runs), three runs: step time median / p99 [ms], share of steps over 10 ms,
#: failed solves. daqp 0.18-0.20 / 4.4-8.4 / 0-0.3 % / 0; quadprog 0.53 / 8.9 / 0.5 % / 0;
#: proxqp 0.64 / 11.5 / 1.4 % / 0.12 %; osqp 2.8-8.3 / 44-65 / 27-43 % / 1.8 % (about
#: 1,500 OSQP iterations a step; with eps 1e-8 or 1e-6 instead of 1e-10, p99 30-35 ms on
#: the first 300 frames, with more projected answers).
#: Each back-end declares its own figures (``Capabilities.real_time_measurement``, which
#: the warning quotes for a solver that is not real-time): a live view of them.
MEASURED_ON_THE_REAL_STREAM = DeclaredValues("real_time_measurement")


def _warn_if_not_real_time(solver: str) -> None:
    """Say at construction why ``qp-hierarchy`` with ``solver`` will miss a control period."""
    capabilities = backend_capabilities(solver)
    if capabilities.real_time:
        return
    measured = capabilities.real_time_measurement
    kind = "a solver" if capabilities.exact else "an iterative solver"
    reason = (f"measured on real hand landmarks (5 steps per 30 Hz frame), {measured}"
              if measured else f"{solver} is {kind} not measured to meet a control period here")
    warnings.warn(IterativeSolverDeadlineWarning(
        f"qp-hierarchy with solver {solver!r} is not for a real-time loop: {reason}. In a "
        "control loop use solver='daqp' (CLI: --solver daqp) or 'quadprog'; for offline "
        "use, silence this with warnings.simplefilter('ignore', "
        "qpretarget.exceptions.IterativeSolverDeadlineWarning)."), stacklevel=3)


@register_controller
class HierarchicalQP(QPController):
    r"""A strict priority hierarchy: one QP per level, higher levels' optima kept as constraints.

    A level whose solve fails keeps the previous level's solution (counted in
    ``stats.failed_solves``); with DAQP a lower level that fails is first solved again on
    an orthonormal basis of the kept rows (``stats.basis_retries``). Each level keeps a
    back-end of its own, so that its workspace and warm start last from step to step.
    Parameters: see :class:`~qpretarget.control.qp_controller.QPController`; settings:
    :class:`HierarchyConfig` (``rank_tolerance`` added to the QP controllers').

    Built with a solver outside :data:`REAL_TIME_SOLVERS` (OSQP, or any solver not
    measured here) it issues an
    :class:`~qpretarget.exceptions.IterativeSolverDeadlineWarning` with the measured
    reason: a strict hierarchy solves one QP per level, and an iterative solver's
    lower levels took OSQP past a 10 ms period on 27-43 % of the steps of the real stream
    (:data:`MEASURED_ON_THE_REAL_STREAM`).

    Tasks of yours (``extra_tasks``) go at a level you name: ``[(level, task), ...]`` or
    ``{level: [tasks]}``, level 0 the top (the fingertips' level; 1 the DIPs', 2
    posture's, higher numbers new levels below them); a task given alone goes to a level
    of its own below the built-in ones (:data:`BUILT_IN_LEVELS`). Levels without a task
    are skipped. :attr:`levels` holds every task's level, live like :attr:`tasks`:
    ``controller.levels[task] = 1`` moves a task from the next step.

    Attributes:
        levels: The level of each task (:class:`~qpretarget.control.task_list.TaskLevels`).
        last_level_solutions: Each level's step of the last iteration.

    Example:
        >>> from qpretarget.models import load_model
        >>> from qpretarget.targets import Targets
        >>> robot = load_model("shadow_hand")
        >>> controller = HierarchicalQP(robot, solver="daqp")
        >>> q = controller.step(robot.initial_q(), Targets(robot.hand_frame_keypoints()), 0.01)
        >>> q.shape
        (24,)
    """

    name = "qp-hierarchy"
    config_class: ClassVar[type[Config]] = HierarchyConfig
    config: HierarchyConfig

    def __init__(self, robot: RobotModel, config: Any = None, *, extra_tasks: Any = None,
                 extra_limits: Iterable[Any] | None = None, **settings: Any):
        # The levels exist before the base class adds the extra tasks to them.
        self.levels = TaskLevels(default=BUILT_IN_LEVELS)
        super().__init__(robot, config, extra_tasks=extra_tasks, extra_limits=extra_limits,
                         **settings)
        self.levels.revision = self._revision
        built_in: list[tuple[Any, int]] = [(task, 0) for task in self.tip_tasks]
        built_in.append((self.palm_task, 0))
        if self.coupling_task is not None and self.config.coupling == "soft":
            built_in.append((self.coupling_task, 0))
        built_in += [(task, 1) for task in self.dip_tasks] + [(self.posture_task, 2)]
        for task, level in built_in:
            self.levels[task] = level
        self._solvers_revision = self._revision.count  # nothing built yet
        _warn_if_not_real_time(self.config.solver)
        self.last_level_solutions: list[np.ndarray] = []

    def add_task(self, task: Any, level: int | None = None) -> None:
        """Add a task of yours at ``level`` (0 the top; None: a level of its own below the
        built-in ones), from the next step.

        Example:
            >>> import mink
            >>> from qpretarget.models import load_model
            >>> robot = load_model("shadow_hand")
            >>> controller = HierarchicalQP(robot)
            >>> posture = mink.PostureTask(robot.model, cost=1.0)
            >>> controller.add_task(posture, level=1)
            >>> [len(level) for level in controller.task_levels(palm=False)]
            [5, 6, 1]
        """
        if level is not None:
            self.levels[task] = level
        self.tasks.append(task)

    def remove_task(self, task: Any) -> None:
        super().remove_task(task)
        if task in self.levels:
            del self.levels[task]

    def task_levels(self, palm: bool) -> list[list[Any]]:
        """The tasks by priority, top first: :attr:`tasks` grouped by :attr:`levels`, in
        their order in :attr:`tasks`, empty levels left out."""
        by_level: dict[int, list[Any]] = {}
        levels = self.levels
        for task in self.active_tasks(palm):
            by_level.setdefault(levels[task], []).append(task)
        return [by_level[level] for level in sorted(by_level)]

    def build_solver(self, palm: bool) -> HierarchicalIKSolver:
        config = self.config
        return HierarchicalIKSolver(
            self.configuration, self.task_levels(palm), limits=self.limits,
            constraints=self.constraints, solver=config.solver, damping=config.damping,
            rank_tolerance=config.rank_tolerance, persistent=config.persistent,
            solver_options=self.backend_options)

    def solve_iteration(self, solver: Any, dt: float) -> np.ndarray:
        # A control step of several iterations shares the speed limit's v dt among them.
        result = solver.compute_step(dt, dt / self.config.iterations)
        self.last_solve_time, self.last_status = result.solve_time, result.status
        self.last_level_solutions = result.level_solutions
        return step_from(result, solver.lower, solver.upper, self.stats, self.config.solver)
