r"""``qp-hierarchy``: strict priorities, one QP per level, higher levels kept as constraints.

Level 1 holds the fingertips (and the palm pose, and a soft coupling), level 2 the DIPs,
level 3 posture; each is solved within the optimal set of the levels above, with the joint
limits hard at every level (:class:`~qpretarget.solvers.HierarchicalIKSolver`, whose
docstring states the maths). Changing or adding a lower-level task never changes a higher
level's residual. Neither mink (weights only) nor the paper's null-space method (no
inequalities) offers this.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from ..config import HierarchyConfig
from ..models import RobotModel
from ..solvers import HierarchicalIKSolver
from .base import register_controller
from .qp_controller import QPController
from .safety import step_from


@register_controller
class HierarchicalQP(QPController):
    r"""A strict priority hierarchy: one QP per level, higher levels' optima kept as constraints.

    A level whose solve fails keeps the previous level's solution (counted in
    ``stats.failed_solves``); with DAQP a lower level that fails is first solved again on
    an orthonormal basis of the kept rows (``stats.basis_retries``). Each level keeps a
    back-end of its own, so that its workspace and warm start last from step to step.
    Parameters: see :class:`~qpretarget.control.qp_controller.QPController`, plus
    ``rank_tolerance``, the relative singular-value cut-off for the constraint basis; its
    configuration is a :class:`~qpretarget.config.HierarchyConfig`.

    Attributes:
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
    config_class: ClassVar[type[HierarchyConfig]] = HierarchyConfig
    config: HierarchyConfig

    def __init__(self, robot: RobotModel, *,
                 rank_tolerance: float = HierarchyConfig.rank_tolerance, **params: Any):
        super().__init__(robot, rank_tolerance=rank_tolerance, **params)
        self.rank_tolerance = self.config.rank_tolerance
        self.last_level_solutions: list[np.ndarray] = []

    def build_solver(self, palm: bool) -> HierarchicalIKSolver:
        return HierarchicalIKSolver(
            self.configuration, self.task_levels(palm), limits=self.limits,
            constraints=self.constraints(), solver=self.solver, damping=self.damping,
            rank_tolerance=self.rank_tolerance, persistent=self.persistent,
            solver_options=self.solver_options)

    def solve_iteration(self, solver: Any, dt: float) -> np.ndarray:
        # A control step of several iterations shares the speed limit's v dt among them.
        result = solver.compute_step(dt, dt / self.iterations)
        self.last_solve_time, self.last_status = result.solve_time, result.status
        self.last_level_solutions = result.level_solutions
        return step_from(result, solver.lower, solver.upper, self.stats, self.solver)
