r"""The base of a task that writes its weighted rows into the solver's buffers.

A task with a fixed number of rows ``k`` and a ``qp_rows_into(configuration, rows,
errors)`` that writes mink's weighted residual, rows :math:`W J` and errors
:math:`-\alpha W e`, into the caller's arrays (the fast route of
:mod:`qpretarget.solvers.rows`) gets mink's ``compute_qp_residual`` from this class: the
same rows, in fresh arrays, so that ``mink.solve_ik`` solves the same QP.

Example:
    >>> import mink
    >>> from qpretarget.models import load_model
    >>> from qpretarget.tasks import PalmPoseTask
    >>> robot = load_model("shadow_ur10")
    >>> configuration = mink.Configuration(robot.model, robot.initial_q())
    >>> task = PalmPoseTask(robot)
    >>> task.set_target(*robot.home_hand_pose())
    >>> rows, errors, lm_term = task.compute_qp_residual(configuration)
    >>> rows.shape, errors.shape
    ((6, 30), (6,))
"""

from __future__ import annotations

import numpy as np
from mink import Configuration, Task

__all__ = ["RowsIntoTask"]


class RowsIntoTask(Task):
    """A ``mink.Task`` whose residual comes from its own :meth:`qp_rows_into`."""

    k: int

    def qp_rows_into(self, configuration: Configuration, rows: np.ndarray,
                     errors: np.ndarray) -> float:
        """Write rows (k, nv) and errors (k,); return the Levenberg-Marquardt term."""
        raise NotImplementedError

    def compute_qp_residual(self, configuration: Configuration
                            ) -> tuple[np.ndarray, np.ndarray, float]:
        """The weighted residual mink fuses into its QP (fresh arrays)."""
        rows = np.empty((self.k, configuration.model.nv))
        errors = np.empty(self.k)
        lm_term = self.qp_rows_into(configuration, rows, errors)
        return rows, errors, lm_term
