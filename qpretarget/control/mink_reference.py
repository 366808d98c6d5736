"""``mink-ik``: plain ``mink.solve_ik`` on the QP controllers' tasks, the reference."""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import mink
import numpy as np

from ..solvers.backend import QPResult
from ..solvers.rows import split_limits
from .base import register_controller
from .qp_controller import QPController
from .safety import step_from


@register_controller
class MinkIK(QPController):
    """Plain ``mink.solve_ik`` on the same tasks and limits: the reference to compare with.

    Every iteration builds the QP through mink (``build_ik``) and solves it with the chosen
    solver through qpsolvers, as a mink user would; ``qp-weighted`` solves the same QP
    faster. Its outcome goes through the same policy as every QP controller's
    (:mod:`qpretarget.control.safety`): mink's ``NoSolutionFound``, anything the solver
    raises through qpsolvers, or a velocity that is not finite holds the configuration
    (counted, warned); a step outside the joint-limit box by more than rounding is
    projected onto it (the box-shaped limits are read as bounds for that check).
    Parameters: see :class:`~qpretarget.control.qp_controller.QPController`
    (``persistent`` and ``solver_options`` have no effect here).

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

    def build_solver(self, palm: bool) -> SimpleNamespace:
        # What mink.solve_ik is called with (its damping set at each step, as for ours).
        limits = list(self.limits)
        box, _ = split_limits(limits, self.configuration)
        return SimpleNamespace(tasks=self.active_tasks(palm), limits=limits,
                               constraints=list(self.constraints), box=box, damping=0.0)

    def reset(self, q: np.ndarray) -> None:
        """Nothing to reset: mink keeps no state between solves."""

    def solve_iteration(self, solver: Any, dt: float) -> np.ndarray:
        box, solver_name = solver.box, self.config.solver
        started = time.perf_counter()
        try:
            velocity = mink.solve_ik(self.configuration, solver.tasks, dt, solver_name,
                                     damping=solver.damping, limits=solver.limits,
                                     constraints=solver.constraints or None)
            step = np.asarray(velocity, dtype=float).reshape(self.robot.model.nv) * dt
            found = bool(np.isfinite(step.sum()))
            status = "solved" if found else "solved, but the solution is not finite"
        except Exception as error:  # noqa: BLE001 - the policy holds q, counts and warns
            step, found = None, False
            status = (str(error) if isinstance(error, mink.NoSolutionFound)
                      else f"{solver_name} raised {error!r} in mink.solve_ik")
        self.last_solve_time = time.perf_counter() - started
        self.last_status = status
        lower, upper = box.compute(dt)
        result = QPResult(step if found else None, found, 0, self.last_solve_time, status,
                          problem=(lower, upper))
        return step_from(result, lower, upper, self.stats, solver_name)
