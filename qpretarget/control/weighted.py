r"""``qp-weighted``: the priorities as weights orders of magnitude apart, in one QP per iteration.

Each iteration solves, for the configuration change :math:`\Delta q`,

.. math::

    \min_{\Delta q}\ \sum_t \big\| W_t (J_t \Delta q + \alpha\, e_t) \big\|^2
        + \Big(\mu + \sum_t \mu_t \|\alpha W_t e_t\|^2\Big) \|\Delta q\|^2
    \quad\text{s.t.}\quad
    \gamma (q_{\min} - q) \le \Delta q \le \gamma (q_{\max} - q),\
    |\Delta q| \le \dot q_{\max}\,\delta t,\
    A_c \Delta q = -\alpha\, e_c

over the controller's tasks (fingertips, DIPs, the palm pose for the arm, posture), the
joint limits as hard box bounds and the optional J1/J2 coupling as hard equalities (or a
soft task): :class:`~qpretarget.solvers.IKSolver` on the task objects, the same QP
``mink.solve_ik`` builds from :meth:`~qpretarget.control.qp_controller.QPController.mink_problem`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..solvers import IKSolver
from .base import register_controller
from .qp_controller import QPController
from .safety import step_from


@register_controller
class WeightedQP(QPController):
    r"""Hierarchical weighting: fingertips, then DIPs, then posture, by weights, in one QP.

    The priority levels are costs orders of magnitude apart (defaults: tips 1, DIPs 0.1,
    posture 1e-3, so squared weights 1, 1e-2, 1e-6); joint limits are hard box bounds at
    every step. Tasks of yours (``extra_tasks``, or ``controller.tasks``) join the same QP
    with their own costs. Parameters: see
    :class:`~qpretarget.control.qp_controller.QPController`; settings:
    :class:`~qpretarget.control.qp_controller.QPConfig`.

    Example:
        >>> import numpy as np
        >>> from qpretarget.models import load_model
        >>> from qpretarget.targets import Targets
        >>> robot = load_model("shadow_hand")
        >>> controller = WeightedQP(robot, solver="daqp")
        >>> q = robot.initial_q()
        >>> goal = robot.hand_frame_keypoints(np.clip(q + 0.3, robot.lower, robot.upper))
        >>> for _ in range(20):
        ...     q = controller.step(q, Targets(goal), dt=0.01)
        >>> bool(np.all((q >= robot.lower) & (q <= robot.upper)))
        True
    """

    name = "qp-weighted"
    daqp_warm_start = False

    def build_solver(self, palm: bool) -> IKSolver:
        config = self.config
        return IKSolver(self.configuration, self.active_tasks(palm), limits=self.limits,
                        constraints=self.constraints, solver=config.solver,
                        damping=config.damping, persistent=config.persistent,
                        solver_options=self.backend_options)

    def solve_iteration(self, solver: Any, dt: float) -> np.ndarray:
        # A control step of several iterations shares the speed limit's v dt among them.
        result = solver.compute_step(dt, dt / self.config.iterations)
        self.last_solve_time, self.last_status = result.solve_time, result.status
        return step_from(result, solver.lower, solver.upper, self.stats, self.config.solver)
