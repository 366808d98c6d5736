r"""QP controllers on mink tasks: hierarchical weighting (``qp-weighted``).

Each control step solves, for the configuration change :math:`\Delta q`,

.. math::

    \min_{\Delta q}\ \sum_t \big\| w_t \odot (J_t \Delta q + \alpha\, e_t) \big\|^2
        + \mu \|\Delta q\|^2
    \quad\text{s.t.}\quad
    \gamma (q_{\min} - q) \le \Delta q \le \gamma (q_{\max} - q),\
    |\Delta q| \le \dot q_{\max}\,\delta t,\
    A_c \Delta q = -\alpha\, e_c

with the tasks of :mod:`qpretarget.tasks` (fingertips, DIPs, the palm pose for the arm,
posture), the joint limits as hard box bounds, and the optional J1/J2 coupling as hard
equalities (or a soft task). This is exactly the problem ``mink.solve_ik`` builds from the
same tasks with ``mink.ConfigurationLimit(gain=γ)``; :meth:`QPController.mink_problem`
returns those tasks and limits so the two can be compared line for line. The step here is
faster because it fills one preallocated Jacobian for all point tasks, forms :math:`H` with
one product and passes the limits as box bounds. With DAQP and point tasks and posture only
(no palm pose, coupling, collision or speed limit), both controllers take a direct path
that builds the same QP from world-frame rows and calls DAQP itself (``_direct_step``;
tests hold it to the general path's steps).

The finger-point targets come in the hand frame. With ``point_frame="hand"`` (default)
they stay there, so only finger joints move a finger point; with ``"world"``, on a hand
without an arm, they are placed at the palm's home pose, so the wrist helps the fingertips.

Safety policy, for every solver: the QP's solution is projected onto the box bounds (OSQP at
its default tolerances lands up to 1e-3 rad outside them) and counted in
``stats["projected_solves"]``; a failed or non-finite solve moves nothing for that iteration
(the configuration is held) and is counted in ``stats["failed_solves"]``; the result is
finally clamped into the joint limits like every controller's. So no solver can make the
output NaN or leave the limits.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidParameter, QPRetargetWarning
from ..keypoints import FINGERS, KEYPOINT_NAMES
from ..models import RobotModel
from ..targets import Targets
from ..tasks import DipTask, FingertipTask, PalmPoseTask, TendonCouplingTask
from .base import CLAMP_COUNT_TOLERANCE, Controller, register_controller
from .solvers import INFINITE_BOUND, DaqpBackend, QPBackend, _clip, make_backend


class SolverFailureWarning(QPRetargetWarning):
    """A QP solve failed inside the control loop; the configuration was held."""


def _positive(name: str, value: float, allow_zero: bool = False) -> float:
    value = float(value)
    if not np.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise InvalidParameter(f"{name} must be {bound}, got {value}.")
    return value


#: Accepted values of ``point_frame``.
POINT_FRAMES = ("hand", "world")


def _resolve_point_frame(robot: RobotModel, point_frame: str) -> str:
    if point_frame not in POINT_FRAMES:
        raise InvalidParameter(
            f"point_frame must be one of {', '.join(POINT_FRAMES)}, got {point_frame!r}.")
    if point_frame == "world" and robot.has_arm:
        raise InvalidParameter(
            f"point_frame='world' is for a hand without an arm; {robot.name} has an arm, whose "
            "palm task places the palm. Use point_frame='hand'.")
    return point_frame


class QPController(Controller):
    """Shared machinery of the QP controllers: tasks, compiled kinematics, solver, safety.

    Args:
        robot: The robot model.
        solver: A name in ``qpsolvers.available_solvers`` (``daqp``, ``osqp``, ``proxqp``,
            ``quadprog``, ...).
        gain: Task gain :math:`\\alpha \\in (0, 1]`: the fraction of the error each
            iteration removes (1 = dead-beat, mink's default).
        iterations: QP iterations (re-linearisations) per control step.
        tip_cost: Fingertip task cost [cost]/[m].
        dip_cost: DIP task cost [cost]/[m] (0 leaves the DIPs out).
        posture_cost: Posture regularisation toward the initial configuration
            [cost]/[rad]. The default 1e-3 resolves the null space (0 let the thumb wander:
            2.4 mm tip error on the real landmarks) at the price of pulling qp-weighted's
            DIPs off reachable targets by up to a few mm (tips stay under 0.1 mm); use
            qp-hierarchy, or a lower posture cost, when the DIPs matter.
        palm_position_cost / palm_orientation_cost: The arm's palm pose task
            [cost]/[m], [cost]/[rad], used when the targets carry a palm pose.
        lm_damping: Levenberg-Marquardt damping of every task (mink's ``lm_damping``):
            each task adds lm_damping times its squared weighted error to :math:`H`'s
            diagonal, so far targets get short, well-linearised steps and met ones none.
            The default 1e-2 stops the first step from the home pose overshooting (on
            the real landmarks, first frame, one iteration: 6.8 mm instead of 83 mm with
            the wrist in the world frame) and lowers the tip error at one iteration per
            frame from 0.79 to 0.57 mm; at five it is 0.284 mm either way.
        damping: Tikhonov damping :math:`\\mu` added to :math:`H`'s diagonal (mink's
            ``damping``) [cost]/[rad]^2. It penalises the step, not the distance to a
            target, so converged solutions are unchanged. The default 3e-6 (a 1 rad step
            costs as much as a 1.7 mm tip error) keeps nearly singular fingers from taking
            steps the joint limits then cut short; chosen by a sweep on the real landmarks
            (Menagerie hand, point frame world, alpha 0.2, 5 iterations per frame, no LM
            damping): tip error 0.34 mm at mink's 1e-12, 0.29 at 1e-6 to 5e-6, 0.42 at
            1e-7.
        limit_gain: :math:`\\gamma \\in (0, 1]` of the joint-limit bounds (mink's
            ``ConfigurationLimit`` gain).
        max_velocity: Joint speed bound [rad/s] (scalar or (nv,)), or None.
        coupling: ``None``, ``"hard"`` (equality constraints) or ``"soft"`` (a task) for
            the J1/J2 coupling read from the model's fixed tendons.
        coupling_law: A :class:`~qpretarget.tasks.CouplingLaw` (default J1 = J2).
        coupling_cost: Cost of the soft coupling task [cost]/[rad].
        collision: Add finger-to-finger collision avoidance
            (:class:`~qpretarget.limits.FingerCollisionLimit`).
        solver_options: Settings passed to the solver.
        persistent: Keep solver workspaces between steps (OSQP, ProxQP) and warm-start.
        point_frame: Where the hand-frame point targets are anchored. ``"hand"`` (default):
            the palm where it is, so only finger joints move a finger point, as in the
            paper. ``"world"``: the palm's home pose
            (:meth:`~qpretarget.models.RobotModel.home_hand_pose`), fixed to the base, so
            the wrist joints also move the fingertips toward their targets, as a plain mink
            pipeline with world-frame targets does; only for a hand without an arm (with an
            arm, the palm task places the palm). It trades the knuckles for the tips: on
            the real landmarks (Menagerie hand, 5 iterations per frame) tips 0.28 against
            0.66 mm, all finger points 3.8 against 2.3 mm, since the turned wrist carries
            the MCPs and PIPs, which no task holds, off their targets. Errors are then
            measured in that frame (:meth:`~qpretarget.control.Controller.reached_points`).
    """

    #: Whether DAQP starts from the previous step's active set. Measured on the benchmark's
    #: stream: it saves the hierarchy's equality-constrained levels about a third of their
    #: time, but costs the single weighted QP iterations (2.1 against 1.8 a step).
    daqp_warm_start: bool = True

    def __init__(self, robot: RobotModel, *, solver: str = "daqp", gain: float = 1.0,
                 iterations: int = 1, tip_cost: float = 1.0, dip_cost: float = 0.1,
                 posture_cost: float = 1e-3, palm_position_cost: float = 1.0,
                 palm_orientation_cost: float = 0.5, lm_damping: float = 1e-2,
                 damping: float = 3e-6, limit_gain: float = 0.95,
                 max_velocity: float | np.ndarray | None = None, coupling: str | None = None,
                 coupling_law: Any = None, coupling_cost: float = 1.0,
                 collision: bool = False, solver_options: dict[str, Any] | None = None,
                 persistent: bool = True, point_frame: str = "hand"):
        super().__init__(robot)
        if not 0.0 < gain <= 1.0:
            raise InvalidParameter(f"gain must be in (0, 1] (fraction per iteration), got {gain}.")
        if int(iterations) < 1:
            raise InvalidParameter(f"iterations must be >= 1, got {iterations}.")
        if not 0.0 < limit_gain <= 1.0:
            raise InvalidParameter(f"limit_gain must be in (0, 1], got {limit_gain}.")
        if coupling not in (None, "hard", "soft"):
            raise InvalidParameter(f"coupling must be None, 'hard' or 'soft', got {coupling!r}.")
        self.point_frame = _resolve_point_frame(robot, point_frame)
        self.solver = solver
        self.gain = float(gain)
        self.iterations = int(iterations)
        self.tip_cost = _positive("tip_cost", tip_cost)
        self.dip_cost = _positive("dip_cost", dip_cost, allow_zero=True)
        self.posture_cost = _positive("posture_cost", posture_cost, allow_zero=True)
        self.lm_damping = _positive("lm_damping", lm_damping, allow_zero=True)
        self.damping = _positive("damping", damping, allow_zero=True)
        self.limit_gain = float(limit_gain)
        self.coupling = coupling
        self.collision = bool(collision)
        options = dict(solver_options or {})
        if solver == "daqp" and persistent:
            options.setdefault("warm_start", self.daqp_warm_start)
        self._backend_args = (solver, persistent, options)
        self.backend: QPBackend = make_backend(solver, persistent=persistent, **options)
        model = robot.model
        nv = model.nv
        self.configuration = mink.Configuration(model)
        fingers, frame = FINGERS, self.point_frame
        self.tip_tasks = [FingertipTask(robot, f, cost=tip_cost, gain=gain,
                                        lm_damping=lm_damping, frame=frame) for f in fingers]
        self.dip_tasks = ([DipTask(robot, f, cost=dip_cost, gain=gain, lm_damping=lm_damping,
                                   frame=frame)
                           for f in fingers] if self.dip_cost > 0 else [])
        # The frame of the point targets when it is fixed (world): the palm at home.
        self._anchor = robot.home_hand_pose() if frame == "world" else None
        self.palm_task = PalmPoseTask(robot, position_cost=palm_position_cost,
                                      orientation_cost=palm_orientation_cost, gain=gain,
                                      lm_damping=lm_damping)
        self.posture_task = mink.PostureTask(model, cost=max(self.posture_cost, 1e-300),
                                             gain=gain, lm_damping=lm_damping)
        self.posture_target = robot.initial_q()
        self.posture_task.set_target(self.posture_target)
        self.coupling_task = (TendonCouplingTask(robot, law=coupling_law, cost=coupling_cost,
                                                 gain=gain if coupling == "soft" else 1.0)
                              if coupling else None)
        self.extra_limits: list[mink.Limit] = []
        if self.collision:
            from ..limits import FingerCollisionLimit

            self.extra_limits.append(FingerCollisionLimit(robot))
        if max_velocity is None:
            self.max_velocity = None
        else:
            self.max_velocity = np.broadcast_to(np.asarray(max_velocity, dtype=float),
                                                (nv,)).copy()
            if np.any(self.max_velocity <= 0):
                raise InvalidParameter("max_velocity must be positive [rad/s].")

        # Compiled form of the point tasks: bodies, offsets and per-row costs.
        point_tasks = self.tip_tasks + self.dip_tasks
        self._points = np.array([task.keypoint for task in point_tasks], dtype=int)
        self._bodies = robot.keypoint_body_ids[self._points]
        self._offsets = robot.keypoint_offsets[self._points]
        self._row_cost = np.repeat([task.cost[0] for task in point_tasks], 3)
        self._finger_columns = np.zeros(nv)
        for dofs in robot.finger_dofs.values():
            self._finger_columns[dofs] = 1.0
        if frame == "world":
            # Against a fixed frame every joint moves a finger point (the wrist too).
            self._finger_columns[:] = 1.0
        count = len(point_tasks)
        self._body_list = [int(body) for body in self._bodies]
        self._jac_world = np.zeros((count, 3, nv))
        self._point_buffer = np.zeros((count, 3))
        self._jacobian_arguments = [(self._jac_world[i], self._point_buffer[i],
                                     self._body_list[i]) for i in range(count)]
        self._jac_hand = np.zeros((count, 3, nv))
        # Row weights: the task cost, zero in the columns of joints outside the fingers.
        self._row_weights = self._row_cost[:, None] * self._finger_columns[None, :]
        self._row_error_scale = -self.gain * self._row_cost
        # Point-task rows first, then room for the palm task's six: one H product for all.
        self._rows_all = np.zeros((3 * count + 6, nv))
        self._errors_all = np.zeros(3 * count + 6)
        self._rows = self._rows_all[: 3 * count]
        self._errors = self._errors_all[: 3 * count]
        self._identity = np.eye(nv)
        self.stats.update(failed_solves=0, projected_solves=0, solver_iterations=0)
        self.last_solve_time = 0.0
        self.last_status = ""
        self._mink_limits: list | None = None
        self._has_equalities = model.neq > 0
        self._H, self._c, self._posture_error = np.zeros((nv, nv)), np.zeros(nv), np.zeros(nv)
        self._target_rows = np.zeros((count, 3))
        # gamma * limits, with "no limit" as a large finite number so the bounds stay finite.
        self._scaled_lower = self.limit_gain * np.maximum(robot.lower, -1e20)
        self._scaled_upper = self.limit_gain * np.minimum(robot.upper, 1e20)

    # --- direct point rows: the point tasks' weighted rows with few Python calls ----------
    def _direct_buffers(self) -> dict[str, Any] | None:
        """Buffers of :meth:`_direct_point_rows`, or None where a step needs the general path.

        The direct path covers the common case: point tasks and posture only (no palm pose,
        coupling, collision, speed limit or model equality constraints).
        """
        if (self.coupling is not None or self.extra_limits or self.max_velocity is not None
                or self._has_equalities):
            return None
        nv, count = self.robot.model.nv, len(self._points)
        data = self.configuration.data
        coordinates = np.arange(3)
        return {
            "point_rows": np.zeros((3 * count, nv)), "point_errors": np.zeros((count, 3)),
            "error_scale": (self.gain * self._row_cost).reshape(count, 3),
            "target_index": (self._points[:, None] * 3 + coordinates).ravel(),
            "xpos_index": (self._bodies[:, None] * 3 + coordinates).ravel(),
            "xmat_index": (self._bodies[:, None] * 9 + np.arange(9)).ravel(),
            "qpos": data.qpos, "xpos": data.xpos, "xpos_flat": data.xpos.reshape(-1),
            "xmat": data.xmat, "xmat_flat": data.xmat.reshape(-1),
            "offsets": np.ascontiguousarray(self._offsets[:, :, None]),
            "anchor_rotation_t": (None if self._anchor is None
                                  else np.ascontiguousarray(self._anchor[1].T)),
        }

    def _direct_inputs(self, q: Any, targets: Targets,
                       dt: float) -> tuple[np.ndarray, np.ndarray] | None:
        """(q, the tracked targets (p, 3)) when both are finite and dt is good, else None.

        One test for finite q and targets (NaN fails it, and so does a value too large to
        square); a None sends the step to the general path, which says what is wrong.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (self.robot.nq,) or not (dt > 0.0 and math.isfinite(dt)):
            return None
        points = targets.hand_points.take(self._direct["target_index"])
        if not q.dot(q) + points.dot(points) < 1e36:
            return None
        return q, points.reshape(-1, 3)

    def _direct_point_rows(self, q: np.ndarray, targets: np.ndarray) -> None:
        """Kinematics at ``q``, then the point rows and errors into the direct buffers.

        Rows are cost * J_world (the row weights mask the columns), errors
        gain * cost * (p - o - R t) in the world: no rotation into the target frame,
        because a point's three rows share one cost and a rotation is orthogonal, so
        (R^T J)^T (R^T J) = J^T J and (R^T J)^T R^T e = J^T e give the same H and c as
        the target-frame rows of :meth:`_point_rows`.
        """
        buffers = self._direct
        model, data = self.robot.model, self.configuration.data
        points, point_errors = self._point_buffer, buffers["point_errors"]
        buffers["qpos"][:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        np.matmul(buffers["xmat_flat"].take(buffers["xmat_index"]).reshape(-1, 3, 3),
                  buffers["offsets"], out=points[:, :, None])
        points += buffers["xpos_flat"].take(buffers["xpos_index"]).reshape(-1, 3)
        for jacobian, point, body in self._jacobian_arguments:
            mujoco.mj_jac(model, data, jacobian, None, point, body)
        if self._anchor is None:
            hand = self.robot.hand_body_id
            origin = buffers["xpos"][hand]
            rotation_t = buffers["xmat"][hand].reshape(3, 3).T
        else:
            origin, rotation_t = self._anchor[0], buffers["anchor_rotation_t"]
        targets.dot(rotation_t, out=point_errors)
        np.subtract(points, point_errors, out=point_errors)
        point_errors -= origin
        point_errors *= buffers["error_scale"]
        np.multiply(self._jac_world.reshape(-1, model.nv), self._row_weights,
                    out=buffers["point_rows"])

    @property
    def tracked_points(self) -> tuple[int, ...]:
        """Keypoints driven by the point tasks: fingertips, then DIPs when they have a cost."""
        return tuple(int(p) for p in self._points)

    # --- the tasks as mink objects -------------------------------------------------------
    def target_frame(self, data: Any) -> tuple[np.ndarray, np.ndarray]:
        if self._anchor is None:
            return super().target_frame(data)
        return self._anchor[0].copy(), self._anchor[1].copy()

    def set_task_targets(self, targets: Targets) -> None:
        """Write ``targets`` into the task objects (for mink.solve_ik or inspection)."""
        points = targets.hand_points
        if self._anchor is not None:
            points = self._anchor[0] + points @ self._anchor[1].T
        for task in self.tip_tasks + self.dip_tasks:
            task.set_target(points[task.keypoint])
        if targets.has_palm_pose:
            self.palm_task.set_target(targets.palm_position, targets.palm_rotation)

    def mink_problem(self, targets: Targets) -> tuple[list, list, list]:
        """The (tasks, limits, constraints) that make ``mink.solve_ik`` solve this QP.

        Example:
            >>> import mink, numpy as np
            >>> from qpretarget.models import load_model
            >>> from qpretarget.targets import Targets
            >>> robot = load_model("shadow_hand")
            >>> controller = WeightedQP(robot)
            >>> tasks, limits, constraints = controller.mink_problem(
            ...     Targets(robot.hand_frame_keypoints()))
            >>> len(tasks), len(limits), constraints
            (11, 1, [])
        """
        self.set_task_targets(targets)
        tasks: list = list(self.tip_tasks) + list(self.dip_tasks)
        if targets.has_palm_pose:
            tasks.append(self.palm_task)
        if self.posture_cost > 0:
            tasks.append(self.posture_task)
        constraints: list = []
        if self.coupling == "soft":
            tasks.append(self.coupling_task)
        elif self.coupling == "hard":
            constraints.append(self.coupling_task)
        return tasks, self.mink_limits, constraints

    @property
    def mink_limits(self) -> list:
        """The joint-limit (and speed and collision) limits as mink objects, built once."""
        if self._mink_limits is None:
            limits: list = [mink.ConfigurationLimit(self.robot.model, gain=self.limit_gain)]
            if self.max_velocity is not None:
                names = {self.robot.joint_names[i]: float(v)
                         for i, v in enumerate(self.max_velocity)}
                limits.append(mink.VelocityLimit(self.robot.model, names))
            self._mink_limits = limits + self.extra_limits
        return self._mink_limits


    # --- building one QP -----------------------------------------------------------------
    def _point_rows(self, targets: Targets) -> tuple[np.ndarray, np.ndarray]:
        """Cost-weighted Jacobian rows (3p, nv) and weighted errors (3p,) of point tasks.

        The returned arrays are buffers reused by the next call.
        """
        model, data = self.robot.model, self.configuration.data
        bodies, jac_world = self._bodies, self._jac_world
        points = self._point_buffer
        np.matmul(data.xmat[bodies].reshape(-1, 3, 3), self._offsets[:, :, None],
                  out=points[:, :, None])
        points += data.xpos[bodies]
        # Views made once: the loop then only calls MuJoCo.
        for jacobian, point, body in self._jacobian_arguments:
            mujoco.mj_jac(model, data, jacobian, None, point, body)
        if self._anchor is None:
            hand = self.robot.hand_body_id
            origin, rotation_t = data.xpos[hand], data.xmat[hand].reshape(3, 3).T
        else:
            # A fixed frame: rotating world rows by a constant keeps the same QP.
            origin, rotation_t = self._anchor[0], self._anchor[1].T
        # In the hand frame only the finger joints move a finger point: the palm's own
        # motion cancels exactly, so the arm and wrist columns are zero (row weights).
        np.matmul(rotation_t, jac_world, out=self._jac_hand)
        np.multiply(self._jac_hand.reshape(-1, model.nv), self._row_weights, out=self._rows)
        error = (points - origin) @ rotation_t.T
        error -= np.take(targets.hand_points, self._points, axis=0, out=self._target_rows)
        np.multiply(error.reshape(-1), self._row_error_scale, out=self._errors)
        return self._rows, self._errors

    def _task_rows(self, task: mink.Task) -> tuple[np.ndarray, np.ndarray, float]:
        # mink >= 1.3 offers the weighted residual directly; older versions do not.
        compute_residual = getattr(task, "compute_qp_residual", None)
        residual = compute_residual(self.configuration) if compute_residual else None
        if residual is not None:
            return residual
        error = task.compute_error(self.configuration)
        jacobian = task.compute_jacobian(self.configuration)
        weighted_error = task.cost * (-task.gain * error)
        weighted = task.cost[:, None] * jacobian
        return weighted, weighted_error, task.lm_damping * float(weighted_error @ weighted_error)

    def _lm(self, weighted_error: np.ndarray, lm_damping: float) -> float:
        return lm_damping * float(weighted_error @ weighted_error)

    def level_rows(self, targets: Targets) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """Weighted (rows, errors, lm term) per priority level: tips(+palm), DIPs, posture.

        Assumes ``self.configuration`` holds the current kinematics.
        """
        rows, errors = self._point_rows(targets)
        tips = 3 * len(self.tip_tasks)
        tip_rows, tip_errors = rows[:tips], errors[:tips]
        level1 = [(tip_rows, tip_errors, self._lm(tip_errors, self.lm_damping))]
        if targets.has_palm_pose:
            self.palm_task.set_target(targets.palm_position, targets.palm_rotation,
                                      check=False)
            level1.append(self._task_rows(self.palm_task))
        levels = [level1]
        if self.dip_tasks:
            levels.append([(rows[tips:], errors[tips:], self._lm(errors[tips:],
                                                                 self.lm_damping))])
        if self.posture_cost > 0:
            w = self.posture_cost
            error = w * (-self.gain) * (self.configuration.q - self.posture_target)
            levels.append([(w * self._identity, error, self._lm(error, self.lm_damping))])
        if self.coupling == "soft":
            levels[0].append(self._task_rows(self.coupling_task))
        return levels

    def bounds(self, q: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Box bounds on :math:`\\Delta q` from the joint limits (and speed limits)."""
        scaled_q = self.limit_gain * q
        lower = self._scaled_lower - scaled_q
        upper = self._scaled_upper - scaled_q
        if self.max_velocity is not None:
            np.maximum(lower, -self.max_velocity * dt, out=lower)
            np.minimum(upper, self.max_velocity * dt, out=upper)
        return lower, upper

    def constraints(self, dt: float):
        """Equality rows (A, b) and inequality rows (G, h) beyond the box bounds."""
        A = b = G = h = None
        if self.coupling == "hard":
            A = self.coupling_task.compute_jacobian(self.configuration)
            b = -self.coupling_task.gain * self.coupling_task.compute_error(self.configuration)
        if self.extra_limits:
            rows, values = [], []
            for limit in self.extra_limits:
                inequality = limit.compute_qp_inequalities(self.configuration, dt)
                if not inequality.inactive:
                    rows.append(inequality.G)
                    values.append(inequality.h)
            if rows:
                G, h = np.vstack(rows), np.concatenate(values)
        return A, b, G, h

    def solve_box(self, H, c, lower, upper, A=None, b=None, G=None, h=None,
                  backend: QPBackend | None = None,
                  on_failure: str | None = "the configuration is held for this iteration"
                  ) -> np.ndarray | None:
        """Solve one QP with the safety policy: project, or hold on failure (counted).

        ``backend`` defaults to :attr:`backend`; ``on_failure`` says in the warning what the
        caller does with a failed solve (the zero step returned here holds the
        configuration). With ``on_failure=None`` a failure returns None, uncounted and
        unwarned, for a caller that tries again another way.
        """
        result = (backend or self.backend).solve(H, c, lower, upper, A, b, G, h)
        self.last_solve_time = result.solve_time
        self.last_status = result.status
        self.stats["solver_iterations"] += result.iterations
        if not result.found:
            if on_failure is None:
                return None
            self.stats["failed_solves"] += 1
            warnings.warn(
                f"{self.solver} failed ({result.status}); {on_failure}. Try another solver "
                "or tighter solver_options.",
                SolverFailureWarning, stacklevel=3)
            return np.zeros_like(c)
        x = result.x
        if float(np.maximum(x - upper, lower - x).max()) > CLAMP_COUNT_TOLERANCE:
            self.stats["projected_solves"] += 1
        return _clip(x, lower, upper, out=x)

    def reset(self, q: np.ndarray) -> None:
        self.backend.reset()

    def _targets_finite(self, targets: Targets) -> bool:
        # A sum is non-finite exactly when an entry is NaN or infinite (hot path: one pass).
        total = float(np.take(targets.hand_points, self._points, axis=0,
                              out=self._target_rows).sum())
        if targets.has_palm_pose:
            total += float(targets.palm_position.sum()) + float(targets.palm_rotation.sum())
        return math.isfinite(total)

    def step(self, q: np.ndarray, targets: Targets, dt: float) -> np.ndarray:
        """Return the next configuration after :attr:`iterations` QP iterations."""
        q = self.check_step_inputs(q, dt)
        self.stats["steps"] += 1
        if not self._targets_finite(targets):
            self.stats["skipped_steps"] += 1
            return self.clamp(q.copy())
        current = q
        model, data = self.robot.model, self.configuration.data
        for _ in range(self.iterations):
            # What mink's Configuration.update does, minus its checks (hot path).
            data.qpos[:] = current
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            if self._has_equalities:
                mujoco.mj_makeConstraint(model, data)
            # Hinge and slide joints only (models.py): q and Δq add directly.
            current = current + self.solve_step(targets, current, dt)
        # Each Δq lies inside the box bounds, and the box inside the limits, so only
        # rounding can remain to clip: no count (projections are counted in solve_box).
        return _clip(current, self.robot.lower, self.robot.upper, out=current)

    def solve_step(self, targets: Targets, q: np.ndarray, dt: float) -> np.ndarray:
        """One QP iteration at ``q`` (kinematics already in ``self.configuration``)."""
        raise NotImplementedError

    def status(self) -> str:
        """Per task: error with units and priority level, and the last solve (PlaCo-style)."""
        lines = [f"{self.name} with {self.solver}: last solve {self.last_solve_time * 1e6:.0f} "
                 f"us ({self.last_status})"]
        configuration = self.configuration
        for level, tasks in enumerate([self.tip_tasks, self.dip_tasks], start=1):
            for task in tasks:
                try:
                    error = np.linalg.norm(task.compute_error(configuration)) * 1e3
                except Exception:  # noqa: BLE001 - a task without target has no error yet
                    continue
                lines.append(f"  level {level}  {KEYPOINT_NAMES[task.keypoint]:12s} "
                             f"{error:8.3f} mm   cost {task.cost[0]:g}")
        return "\n".join(lines)


@register_controller
class WeightedQP(QPController):
    r"""Hierarchical weighting: fingertips, then DIPs, then posture, by weights, in one QP.

    The priority levels are costs orders of magnitude apart (defaults: tips 1, DIPs 0.1,
    posture 1e-3, so squared weights 1, 1e-2, 1e-6); joint limits are hard box bounds at
    every step. One QP per iteration, the same one ``mink.solve_ik`` would build from
    :meth:`mink_problem`. Parameters: see :class:`QPController`.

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

    def __init__(self, robot: RobotModel, **params: Any):
        super().__init__(robot, **params)
        backend = self.backend
        self._direct = (self._direct_buffers()
                        if isinstance(backend, DaqpBackend) and not backend.warm_start
                        and np.all(np.abs(self._scaled_lower) < INFINITE_BOUND)
                        and np.all(np.abs(self._scaled_upper) < INFINITE_BOUND) else None)
        if self._direct is not None:
            nv, count = robot.model.nv, len(self._points)
            buffers = self._direct
            posture_weight = self.posture_cost ** 2 if self.posture_cost > 0 else 0.0
            # Rows [point rows; posture_weight * gain * I] against errors [point errors;
            # q - q_posture]: one product gives the linear term, posture included.
            rows = np.zeros((3 * count + nv, nv))
            rows[3 * count:] = posture_weight * self.gain * np.eye(nv)
            errors = np.zeros(3 * count + nv)
            buffers.update(
                rows=rows, point_rows=rows[: 3 * count], errors=errors,
                point_errors=errors[: 3 * count].reshape(count, 3),
                posture_errors=errors[3 * count:],
                diagonal=self._H.reshape(-1)[:: nv + 1],  # a view of H's diagonal
                diagonal_add=self.damping + posture_weight,
                posture_lm_weight=posture_weight * self.gain ** 2,
                scaled_H=np.zeros((nv, nv)), scaled_c=np.zeros(nv), lower=np.zeros(nv),
                upper=np.zeros(nv), scaled_q=np.zeros(nv), no_rows=np.zeros((0, nv)),
                sense=np.zeros(nv, dtype=np.intc), clipped=np.zeros(nv),
                excess=np.zeros(nv), solve=backend._daqp.solve, options=backend.options,
                backend=backend)

    # --- the direct DAQP step: the same QP with fewer Python calls -------------------------
    def step(self, q: np.ndarray, targets: Targets, dt: float) -> np.ndarray:
        # A back-end swapped in after construction (a user's, a test's) takes the general
        # path, which calls it.
        if (self._direct is not None and targets.palm_position is None
                and self.backend is self._direct["backend"]):
            checked = self._direct_inputs(q, targets, dt)
            if checked is not None:
                return self._direct_step(*checked, dt)
        return super().step(q, targets, dt)

    def _direct_step(self, q: np.ndarray, targets: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`step` with DAQP called directly, for the case :meth:`_direct_buffers` covers.

        Needs DAQP without warm start (the default here) and finite scaled limits; the
        inputs are checked by :meth:`_direct_inputs`. The same QP as :meth:`solve_step`
        (a test holds them equal to 1e-9), built with about half the Python calls: the
        1 kHz hot path.
        """
        buffers = self._direct
        self.stats["steps"] += 1
        point_rows, H = buffers["point_rows"], self._H
        current = q
        for _ in range(self.iterations):
            self._direct_point_rows(current, targets)
            point_rows.T.dot(point_rows, out=H)
            posture_errors = np.subtract(current, self.posture_target,
                                         out=buffers["posture_errors"])
            diagonal = buffers["diagonal_add"]
            if self.lm_damping:
                point_errors = buffers["point_errors"].reshape(-1)
                diagonal += self.lm_damping * (
                    point_errors.dot(point_errors)
                    + buffers["posture_lm_weight"] * posture_errors.dot(posture_errors))
            buffers["diagonal"] += diagonal
            c = buffers["errors"].dot(buffers["rows"], out=self._c)
            step = self._direct_solve(H, c, current)
            if step is None:  # the general path, with its fallback, count and warning
                lower, upper = self.bounds(current, dt)
                step = self.solve_box(H, c, lower, upper)
            current = current + step
        return _clip(current, self.robot.lower, self.robot.upper, out=current)

    def _direct_solve(self, H: np.ndarray, c: np.ndarray, q: np.ndarray) -> np.ndarray | None:
        """DAQP on the box-bounded QP, as :class:`DaqpBackend` solves it; None on failure."""
        buffers = self._direct
        top = float(buffers["diagonal"].max())
        if not (top > 0.0 and math.isfinite(top + c.dot(c))):
            return None
        scaled_q = np.multiply(q, self.limit_gain, out=buffers["scaled_q"])
        lower = np.subtract(self._scaled_lower, scaled_q, out=buffers["lower"])
        upper = np.subtract(self._scaled_upper, scaled_q, out=buffers["upper"])
        scale = 1.0 / top
        started = time.perf_counter()
        x, _, exitflag, info = buffers["solve"](
            np.multiply(H, scale, out=buffers["scaled_H"]),
            np.multiply(c, scale, out=buffers["scaled_c"]), buffers["no_rows"], upper, lower,
            buffers["sense"], **buffers["options"])
        self.last_solve_time = time.perf_counter() - started
        if exitflag <= 0 or not math.isfinite(x.dot(x)):
            return None
        self.last_status = "solved"
        self.stats["solver_iterations"] += info["iterations"]
        clipped = _clip(x, lower, upper, out=buffers["clipped"])
        excess = np.subtract(x, clipped, out=buffers["excess"])
        # The sum of squares screens (one call); the max decides, as in solve_box.
        if (excess.dot(excess) > CLAMP_COUNT_TOLERANCE ** 2
                and float(np.abs(excess).max()) > CLAMP_COUNT_TOLERANCE):
            self.stats["projected_solves"] += 1
        self.backend.previous = clipped
        # The next step must not write into the array handed out as `previous`.
        buffers["clipped"] = x
        return clipped

    def solve_step(self, targets: Targets, q: np.ndarray, dt: float) -> np.ndarray:
        rows, errors = self._point_rows(targets)
        if targets.has_palm_pose:
            self.palm_task.set_target(targets.palm_position, targets.palm_rotation,
                                      check=False)
            points = rows.shape[0]
            self.palm_task.weighted_residual_into(self.configuration, self._rows_all[points:],
                                                  self._errors_all[points:])
            rows, errors = self._rows_all, self._errors_all
        # Preallocated outputs: fewer allocations, steadier step times.
        H = np.matmul(rows.T, rows, out=self._H)
        c = np.matmul(errors, rows, out=self._c)
        diagonal = self.damping
        if self.lm_damping:
            diagonal += self.lm_damping * float(errors @ errors)
        if self.posture_cost > 0:
            weight = self.posture_cost * self.posture_cost
            posture_error = np.subtract(q, self.posture_target, out=self._posture_error)
            diagonal += weight
            if self.lm_damping:
                diagonal += self.lm_damping * weight * self.gain ** 2 * float(
                    posture_error @ posture_error)
            posture_error *= weight * self.gain
            c -= posture_error
        if self.coupling == "soft":
            weighted, weighted_error, lm_term = self._task_rows(self.coupling_task)
            H += weighted.T @ weighted
            c += weighted_error @ weighted
            diagonal += lm_term
        H.reshape(-1)[:: H.shape[0] + 1] += diagonal
        np.negative(c, out=c)
        lower, upper = self.bounds(q, dt)
        return self.solve_box(H, c, lower, upper, *self.constraints(dt))


#: Solvers measured to solve equality constraints whose rows are linearly dependent (but
#: consistent) correctly, so the hierarchy can skip reducing them to a basis.
SOLVERS_TAKING_DEPENDENT_EQUALITIES = frozenset({"daqp"})

#: Slack [rad or m] on the box bounds of the hierarchy's levels below the first (see
#: :meth:`HierarchicalQP.solve_step`).
BOUND_SLACK = 1e-10


def _row_basis(rows: np.ndarray, tolerance: float) -> np.ndarray:
    """An orthonormal basis (r, n) of the row space of ``rows``."""
    if rows.shape[0] == 0:
        return rows
    _, singular, vt = np.linalg.svd(rows, full_matrices=False)
    rank = int(np.sum(singular > tolerance * max(singular[0], 1e-300)))
    return vt[:rank]


@register_controller
class HierarchicalQP(QPController):
    r"""A strict priority hierarchy: one QP per level, higher levels' optima kept as constraints.

    Level :math:`k` (1: fingertips and the palm pose, 2: DIPs, 3: posture) solves

    .. math::

        \Delta q_k = \arg\min_{\Delta q} \| W_k (J_k \Delta q + \alpha e_k) \|^2
            + \mu \|\Delta q\|^2
        \quad\text{s.t.}\quad \text{box bounds},\ \ C_{<k}\, \Delta q = C_{<k}\, \Delta q_{k-1}

    where the rows of :math:`C_{<k}` span the row space of
    :math:`[A_c; W_1 J_1; \dots; W_{k-1} J_{k-1}]` (:math:`A_c`: the hard coupling rows,
    imposed as :math:`A_c \Delta q = -\alpha e_c` at level 1): those rows themselves for
    DAQP, which takes linearly dependent (consistent) equalities, an orthonormal basis
    from an SVD for the other solvers (:data:`SOLVERS_TAKING_DEPENDENT_EQUALITIES`).
    Because a least-squares objective is strictly convex in its task velocity
    :math:`J_j \Delta q`, the optimal set of level :math:`j` within the bounds is exactly
    :math:`\{\Delta q : J_j \Delta q = J_j \Delta q_j\}`, so each level is solved in the
    set of optimal solutions of the levels above, with the joint
    limits hard at every level. Changing or adding a lower-level task therefore never
    changes a higher level's residual (up to the solver's tolerance). Neither mink (weights
    only) nor the paper's null-space method (no inequalities) offers this.

    A level whose solve fails keeps the previous level's solution (counted in
    ``stats["failed_solves"]``). With DAQP, which gets the kept rows as they are, a lower
    level that fails is first solved again on an orthonormal basis of those rows (counted
    in ``stats["basis_retries"]``). Level 1 uses :attr:`backend`, each lower level a back-end
    of its own (:attr:`level_backends`), so that every level's problem keeps its solver
    workspace and warm start from step to step (the levels' problems differ in size).
    Parameters: see :class:`QPController`, plus ``rank_tolerance``, the relative
    singular-value cut-off for the constraint basis.

    Example:
        >>> import numpy as np
        >>> from qpretarget.models import load_model
        >>> from qpretarget.targets import Targets
        >>> robot = load_model("shadow_hand")
        >>> controller = HierarchicalQP(robot, solver="daqp")
        >>> q = controller.step(robot.initial_q(), Targets(robot.hand_frame_keypoints()), 0.01)
        >>> q.shape
        (24,)
    """

    name = "qp-hierarchy"

    def __init__(self, robot: RobotModel, *, rank_tolerance: float = 1e-9, **params: Any):
        super().__init__(robot, **params)
        self.rank_tolerance = _positive("rank_tolerance", rank_tolerance)
        self.last_level_solutions: list[np.ndarray] = []
        self.stats["basis_retries"] = 0
        self._direct = (self._direct_buffers()
                        if self.solver in SOLVERS_TAKING_DEPENDENT_EQUALITIES else None)
        if self._direct is not None:
            nv = robot.model.nv
            tips, points = 3 * len(self.tip_tasks), 3 * len(self._points)
            # Per level: where its rows end in the point rows (None: the posture level),
            # and where the kept rows of the levels above end.
            ends = [tips] + ([points] if self.dip_tasks else [])
            ends += [None] if self.posture_cost > 0 else []
            weight = self.posture_cost ** 2
            H = np.zeros((len(ends), nv, nv))
            self._direct.update(
                level_ends=ends, kept_ends=[0] + [end or points for end in ends[:-1]],
                H=H, c=np.zeros((len(ends), nv)),
                diagonals=[H[level].reshape(-1)[:: nv + 1] for level in range(len(ends))],
                posture_H=(weight + self.damping) * np.eye(nv),
                posture_scale=weight * self.gain, posture_lm_weight=weight * self.gain ** 2)
        #: Back-ends of levels 2, 3, ... (level 1 uses ``backend``), made on first use.
        self.level_backends: list[QPBackend] = []

    def level_backend(self, level: int) -> QPBackend:
        """The back-end of priority level ``level`` (0 is level 1, :attr:`backend`)."""
        if level == 0:
            return self.backend
        solver, persistent, options = self._backend_args
        while len(self.level_backends) < level:
            self.level_backends.append(make_backend(solver, persistent=persistent, **options))
        return self.level_backends[level - 1]

    def reset(self, q: np.ndarray) -> None:
        super().reset(q)
        for backend in self.level_backends:
            backend.reset()

    def solve_step(self, targets: Targets, q: np.ndarray, dt: float) -> np.ndarray:
        lower, upper = self.bounds(q, dt)
        A_extra, b_extra, G, h = self.constraints(dt)
        nv = self.robot.model.nv
        kept = np.zeros((0, nv))
        solution = np.zeros(nv)
        self.last_level_solutions = []
        levels = self.level_rows(targets)
        reduce = self.solver not in SOLVERS_TAKING_DEPENDENT_EQUALITIES
        for level, terms in enumerate(levels):
            if len(terms) == 1:
                rows, errors, lm_term = terms[0]
            else:
                rows = np.vstack([term[0] for term in terms])
                errors = np.concatenate([term[1] for term in terms])
                lm_term = sum(term[2] for term in terms)
            H = rows.T @ rows
            H.reshape(-1)[:: nv + 1] += self.damping + lm_term
            c = -(errors @ rows)
            # Level 1 takes the hard constraints (coupling) as they are; below it they are
            # part of the kept rows (the higher levels' solution meets them), since
            # stacking them beside a basis that already spans them makes the equalities
            # linearly dependent, which quadprog, OSQP and ProxQP report as infeasible.
            A, b = (kept, kept @ solution) if kept.shape[0] else (A_extra, b_extra)
            solution = self._solve_level(level, H, c, lower, upper, solution, A, b, G, h,
                                         lower_level=bool(kept.shape[0]), reduced=reduce)
            if level == len(levels) - 1:
                break  # no level below needs this one's optimum as a constraint
            stacked = (np.vstack([kept, rows]) if kept.shape[0] or A_extra is None
                       else np.vstack([A_extra, rows]))
            # The kept rows only need to span the higher levels' task space. Solvers that
            # take linearly dependent equality rows (DAQP drops them itself) get them as
            # they are; the others an orthonormal basis (an SVD, the slow part).
            kept = _row_basis(stacked, self.rank_tolerance) if reduce else stacked
            if reduce and kept.shape[0] >= nv:
                break
        return solution

    def _solve_level(self, level: int, H: np.ndarray, c: np.ndarray, lower: np.ndarray,
                     upper: np.ndarray, solution: np.ndarray, A, b, G, h, lower_level: bool,
                     reduced: bool) -> np.ndarray:
        """Solve one level; return its solution, or ``solution`` (the level above's) if it
        fails. ``lower_level``: A holds the kept rows of the levels above."""
        # Below level 1 the bounds a higher level left active are implied by the kept
        # equalities; rounding then makes them look violated and dependent, which
        # quadprog reports as infeasible. A rounding-level slack avoids that; the
        # result is clipped back into the true bounds.
        slack = BOUND_SLACK if lower_level else 0.0
        failed_before = self.stats["failed_solves"]
        backend = self.level_backend(level)
        candidate = None
        if lower_level and not reduced:
            candidate = self.solve_box(H, c, lower - slack, upper + slack, A, b, G, h,
                                       backend=backend, on_failure=None)
            if candidate is None:
                # DAQP takes dependent equality rows, but now and then (measured: 3 in
                # 1,500 steps on the real stream) calls them infeasible together with
                # the bounds they make active. A basis of the same rows is exact.
                self.stats["basis_retries"] += 1
                A = _row_basis(A, self.rank_tolerance)
                b = A @ solution
        if candidate is None:
            candidate = self.solve_box(
                H, c, lower - slack, upper + slack, A, b, G, h, backend=backend,
                on_failure=(f"this iteration keeps the solution of level {level}" if level
                            else "the configuration is held for this iteration"))
        if self.stats["failed_solves"] == failed_before:
            solution = _clip(candidate, lower, upper, out=candidate)
        self.last_level_solutions.append(solution.copy())
        return solution

    # --- the direct path: the same levels from the direct point rows ----------------------
    def step(self, q: np.ndarray, targets: Targets, dt: float) -> np.ndarray:
        if self._direct is not None and targets.palm_position is None:
            checked = self._direct_inputs(q, targets, dt)
            if checked is not None:
                return self._direct_step(*checked, dt)
        return super().step(q, targets, dt)

    def _direct_step(self, q: np.ndarray, targets: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`step` from :meth:`_direct_point_rows`, for the case they cover, with DAQP.

        The same levels as :meth:`solve_step` (a test holds them equal to 1e-9): the
        tips' and DIPs' rows lie one after the other in one buffer, so the kept rows of a
        level are a slice of it rather than a new stack.
        """
        self.stats["steps"] += 1
        buffers = self._direct
        rows, errors = buffers["point_rows"], buffers["point_errors"].reshape(-1)
        tips, nv = 3 * len(self.tip_tasks), self.robot.model.nv
        current = q
        for _ in range(self.iterations):
            self._direct_point_rows(current, targets)
            lower, upper = self.bounds(current, dt)
            self.last_level_solutions = []
            solution = np.zeros(nv)
            for level, end in enumerate(buffers["level_ends"]):
                if end is None:  # posture: (weight + damping) I, the target q_posture
                    H = buffers["H"][level]
                    np.copyto(H, buffers["posture_H"])
                    c = np.subtract(current, self.posture_target, out=buffers["c"][level])
                    lm_term = buffers["posture_lm_weight"] * c.dot(c)
                    c *= buffers["posture_scale"]
                else:
                    begin = 0 if level == 0 else tips
                    level_rows, level_errors = rows[begin:end], errors[begin:end]
                    H = level_rows.T.dot(level_rows, out=buffers["H"][level])
                    H_diagonal = buffers["diagonals"][level]
                    H_diagonal += self.damping
                    c = level_errors.dot(level_rows, out=buffers["c"][level])
                    lm_term = level_errors.dot(level_errors)
                if self.lm_damping:
                    buffers["diagonals"][level] += self.lm_damping * lm_term
                kept = rows[: buffers["kept_ends"][level]]
                solution = self._solve_level(
                    level, H, c, lower, upper, solution, kept if level else None,
                    kept.dot(solution) if level else None, None, None,
                    lower_level=level > 0, reduced=False)
            current = current + solution
        return _clip(current, self.robot.lower, self.robot.upper, out=current)


@register_controller
class MinkIK(QPController):
    """Plain ``mink.solve_ik`` on the same tasks and limits: the reference to compare with.

    Every iteration builds the QP through mink (``build_ik``) and solves it with the chosen
    solver through qpsolvers, as a mink user would; ``qp-weighted`` solves the same QP
    faster. Parameters: see :class:`QPController` (``persistent`` has no effect here).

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

    def solve_step(self, targets: Targets, q: np.ndarray, dt: float) -> np.ndarray:
        tasks, limits, constraints = self.mink_problem(targets)
        started = time.perf_counter()
        try:
            velocity = mink.solve_ik(self.configuration, tasks, dt, self.solver,
                                     damping=self.damping, limits=limits,
                                     constraints=constraints or None)
        except mink.NoSolutionFound as error:
            self.stats["failed_solves"] += 1
            self.last_status = str(error)
            warnings.warn(f"mink.solve_ik failed ({error}); the configuration is held.",
                          SolverFailureWarning, stacklevel=3)
            return np.zeros(self.robot.model.nv)
        self.last_solve_time = time.perf_counter() - started
        return velocity * dt


def solve_mink_step(controller: QPController, q: np.ndarray, targets: Targets, dt: float,
                    solver: str | None = None) -> np.ndarray:
    """One iteration of the controller's QP through ``mink.solve_ik``, returning Δq.

    Example:
        >>> import numpy as np
        >>> from qpretarget.models import load_model
        >>> from qpretarget.targets import Targets
        >>> robot = load_model("shadow_hand")
        >>> controller = WeightedQP(robot)
        >>> q = robot.initial_q()
        >>> targets = Targets(robot.hand_frame_keypoints(q + 0.05))
        >>> controller.configuration.update(q)
        >>> ours = controller.solve_step(targets, q, 0.01)
        >>> reference = solve_mink_step(controller, q, targets, 0.01)
        >>> bool(np.abs(ours - reference).max() <= 1e-6 * np.abs(reference).max())
        True
    """
    configuration = mink.Configuration(controller.robot.model, q)
    tasks, limits, constraints = controller.mink_problem(targets)
    velocity = mink.solve_ik(configuration, tasks, dt, solver or controller.solver,
                             damping=controller.damping, limits=limits,
                             constraints=constraints or None)
    return velocity * dt
