"""``mink-ik``: plain ``mink.solve_ik`` on the QP controllers' tasks, the reference."""

from __future__ import annotations

import time
import warnings
from typing import Any

import mink
import numpy as np

from ..exceptions import SolverFailureWarning
from .base import register_controller
from .qp_controller import QPController


@register_controller
class MinkIK(QPController):
    """Plain ``mink.solve_ik`` on the same tasks and limits: the reference to compare with.

    Every iteration builds the QP through mink (``build_ik``) and solves it with the chosen
    solver through qpsolvers, as a mink user would; ``qp-weighted`` solves the same QP
    faster. A failed solve holds the configuration (counted, warned), as for every QP
    controller. Parameters: see
    :class:`~qpretarget.control.qp_controller.QPController` (``persistent`` and
    ``solver_options`` have no effect here).

    Example:
        >>> from qpretarget.models import load_model
        >>> from qpretarget.targets import Targets
        >>> robot = load_model("shadow_hand")
        >>> controller = MinkIK(robot, solver="daqp")
        >>> controller.step(robot.initial_q(), Targets(robot.hand_frame_keypoints()),
        ...                 0.01).shape
        (24,)
    """

    name = "mink-ik"

    def build_solver(self, palm: bool) -> tuple[list, list, list]:
        return self.tasks(palm), list(self.limits), self.constraints()

    def reset(self, q: np.ndarray) -> None:
        """Nothing to reset: mink keeps no state between solves."""

    def solver_for(self, palm: bool) -> Any:
        built = self._solvers.get(palm)
        if built is None:
            built = self._solvers[palm] = self.build_solver(palm)
        return built

    def solve_iteration(self, solver: Any, dt: float) -> np.ndarray:
        tasks, limits, constraints = solver
        started = time.perf_counter()
        try:
            velocity = mink.solve_ik(self.configuration, tasks, dt, self.solver,
                                     damping=self.damping, limits=limits,
                                     constraints=constraints or None)
        except mink.NoSolutionFound as error:
            self.stats.failed_solves += 1
            self.last_status = str(error)
            warnings.warn(f"mink.solve_ik failed ({error}); the configuration is held.",
                          SolverFailureWarning, stacklevel=3)
            return np.zeros(self.robot.model.nv)
        self.last_solve_time = time.perf_counter() - started
        return velocity * dt
