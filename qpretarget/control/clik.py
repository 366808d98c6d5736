"""The paper's closed-loop IK baseline: single-task, augmented and prioritized CLIK.

Each finger is solved on its own joints in the hand frame (finger joints do not move the
palm), and the arm on a 6-D palm pose task in the world frame (Sec. III-D/E of the paper,
eq. 12-17 and Algorithm 1, corrected by ``paper-notes.md`` items 1-4).

Example:
    >>> import numpy as np
    >>> from qpretarget.models import load_model
    >>> from qpretarget.targets import Targets
    >>> robot = load_model("shadow_hand")
    >>> controller = PrioritizedTaskCLIK(robot)
    >>> q = robot.initial_q()
    >>> q_next = controller.step(q, Targets(robot.hand_frame_keypoints(q)), dt=0.01)
    >>> float(np.max(np.abs(q_next - q))) < 1e-9     # targets already met: no motion
    True
"""

from __future__ import annotations

from typing import ClassVar, Literal

import mujoco
import numpy as np

from ..exceptions import InvalidParameter
from ..keypoints import DIP_INDICES, FINGERS, TIP_AND_DIP_POINTS, TIP_INDICES, TIP_POINTS
from ..models import RobotModel
from ..targets import Targets
from .base import Controller, register_controller
from .pseudo_inverse import DEFAULT_LIMIT_EPS, JointLimitWeighting, prioritized_solution

Task = tuple[np.ndarray, np.ndarray]


def hand_frame_point(robot: RobotModel, data: mujoco.MjData, index: int, dofs: np.ndarray,
                     jac_buffer: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""A keypoint and its Jacobian in the hand frame, on the given joints, after forward().

    .. math::

        p_h = R^T (p_w - o), \qquad J_h = R^T J_w[:, \text{dofs}]

    with :math:`(o, R)` the hand-frame pose in the world. This is the hand-frame
    Jacobian for the finger joints only: they do not move the hand frame, so
    :math:`o, R` do not depend on them. (The arm joints move :math:`p_w` but not
    :math:`p_h`.)

    Args:
        robot: The robot model.
        data: MuJoCo data after :meth:`RobotModel.forward`.
        index: Keypoint index (MediaPipe order).
        dofs: Dof indices of the columns to keep (a finger's joints).
        jac_buffer: Optional (3, nv) scratch array, to avoid an allocation.

    Returns:
        ``p_h`` (3,) [m] and ``J_h`` (3, len(dofs)) [m/rad].

    Example:
        >>> import mujoco
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> data = mujoco.MjData(robot.model); robot.forward(data, robot.initial_q())
        >>> point, jac = hand_frame_point(robot, data, 8, robot.finger_dofs["index"])
        >>> jac.shape
        (3, 4)
    """
    body = int(robot.keypoint_body_ids[index])
    rotation = data.xmat[robot.hand_body_id].reshape(3, 3)
    point_world = data.xpos[body] + data.xmat[body].reshape(3, 3) @ robot.keypoint_offsets[index]
    if jac_buffer is None:
        jac_buffer = np.zeros((3, robot.model.nv))
    mujoco.mj_jac(robot.model, data, jac_buffer, None, point_world, body)
    point = rotation.T @ (point_world - data.xpos[robot.hand_body_id])
    return point, rotation.T @ jac_buffer[:, dofs]


def palm_pose_error(robot: RobotModel, data: mujoco.MjData, position: np.ndarray,
                    rotation: np.ndarray, dofs: np.ndarray | None = None,
                    jac_buffer: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    r"""Error and Jacobian of the 6-D palm pose task in the world frame, after forward().

    .. math::

        e = \begin{bmatrix} p_d - o \\ \log(R_d R^T)^\vee \end{bmatrix}, \qquad
        J = \begin{bmatrix} J_p \\ J_\omega \end{bmatrix}[:, \text{dofs}]

    :math:`o, R` are the hand-frame (palm body) origin and orientation, the orientation
    error is the rotation vector of :math:`R_d R^T` (world frame, angle in
    :math:`[0, \pi]`), and :math:`J_p, J_\omega` come from ``mujoco.mj_jacBody``
    (translational at the body origin, angular in the world frame). CLIK uses
    :math:`\dot e_\omega \approx -\omega`, exact for small errors.

    Args:
        robot: The robot model.
        data: MuJoCo data after :meth:`RobotModel.forward`.
        position: Desired palm origin in the world (3,) [m].
        rotation: Desired palm orientation in the world, a rotation matrix (3, 3).
        dofs: Dof indices of the columns to keep; default ``robot.arm_dofs``.
        jac_buffer: Optional (6, nv) scratch array, to avoid an allocation.

    Returns:
        ``e`` (6,) [m, rad] and ``J`` (6, len(dofs)) [m/rad; rad/rad].

    Example:
        >>> import mujoco
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> data = mujoco.MjData(robot.model); robot.forward(data, robot.initial_q())
        >>> error, jac = palm_pose_error(robot, data, *robot.hand_pose(data))
        >>> float(np.abs(error).max()), jac.shape
        (0.0, (6, 2))
    """
    if dofs is None:
        dofs = robot.arm_dofs
    if jac_buffer is None:
        jac_buffer = np.zeros((6, robot.model.nv))
    body = robot.hand_body_id
    mujoco.mj_jacBody(robot.model, data, jac_buffer[:3], jac_buffer[3:], body)
    error = np.empty(6)
    error[:3] = position - data.xpos[body]
    difference = rotation @ data.xmat[body].reshape(3, 3).T
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, difference.reshape(9))
    # quat2Vel maps the quaternion to axis * angle with the angle wrapped into [-pi, pi].
    mujoco.mju_quat2Vel(error[3:], quat, 1.0)
    return error, jac_buffer[:, dofs]


def _check_positive(name: str, value: float, unit: str) -> float:
    value = float(value)
    if not (np.isfinite(value) and value > 0.0):
        raise InvalidParameter(f"{name} must be a positive finite number [{unit}], got {value}.")
    return value


def _check_nonnegative(name: str, value: float, unit: str) -> float:
    value = float(value)
    if not (np.isfinite(value) and value >= 0.0):
        raise InvalidParameter(f"{name} must be a finite number >= 0 [{unit}], got {value}.")
    return value


class CLIKController(Controller):
    r"""Base of the three CLIK controllers: a subclass only chooses each finger's task stack.

    Per control step, at the configuration :math:`q` and with the period :math:`\Delta t`:

    1. joint-limit weights :math:`w = ` :class:`JointLimitWeighting` (eq. 16-17), one call
       per step on all joints;
    2. per finger, on its own joints: hand-frame points and Jacobians of the tracked
       points (:func:`hand_frame_point`), errors :math:`e = x_d - x` (eq. 15), task
       velocities :math:`v = \dot x_d + K e` (eq. 14) with :math:`\dot x_d = 0`, and
       :math:`\dot q_f` from the damped weighted pseudo-inverse (eq. 12) or Algorithm 1;
    3. when the targets have a palm pose, the arm joints on the 6-D palm task
       (:func:`palm_pose_error`) with its own gain and damping; otherwise the arm holds;
    4. :math:`q^+ = q + \dot q\, \Delta t`, clamped into the joint limits, with the clamp
       counted in :attr:`stats` (``clamped_steps``, ``clamped_joints``).

    :math:`\dot x_d = 0` because the targets are piecewise constant: they change only when
    an HPE frame arrives (at 2.5-30 Hz) and hold between frames, while the controller runs
    at 100 Hz - 1 kHz. The effective gain is :math:`\min(K, 1/\Delta t)`: in discrete time
    the error shrinks by about :math:`1 - K \Delta t` per step, which overshoots for
    :math:`K \Delta t > 1` and diverges beyond 2; clipped steps are counted in
    ``gain_clipped_steps``.

    Parameters are those of :class:`SingleTaskCLIK`. A subclass sets ``name`` and
    ``uses_dip`` and implements :meth:`finger_tasks`.

    Example:
        >>> issubclass(PrioritizedTaskCLIK, CLIKController), PrioritizedTaskCLIK.uses_dip
        (True, True)
    """

    #: Whether the controller needs the DIP points (every mode but the single task).
    uses_dip: ClassVar[bool] = True

    def __init__(self, robot: RobotModel, *, gain: float = 20.0, damping: float = 0.01,
                 palm_gain: float = 10.0, palm_damping: float = 0.05,
                 joint_limit_weighting: bool = True,
                 first_weighting: Literal["growing", "unit"] = "growing",
                 limit_eps: float = DEFAULT_LIMIT_EPS):
        super().__init__(robot)
        self.gain = _check_positive("gain", gain, "1/s")
        self.damping = _check_nonnegative("damping", damping, "m/rad")
        self.palm_gain = _check_positive("palm_gain", palm_gain, "1/s")
        self.palm_damping = _check_nonnegative("palm_damping", palm_damping, "m/rad")
        self.joint_limit_weighting = bool(joint_limit_weighting)
        self.weighting = JointLimitWeighting(robot.lower, robot.upper, first_weighting,
                                             limit_eps)
        self.stats["gain_clipped_steps"] = 0
        model = robot.model
        # Preallocated per-step state: the step is a hot path.
        self.data = mujoco.MjData(model)
        self._point_jac = np.zeros((3, model.nv))
        self._palm_jac = np.zeros((6, model.nv))
        self._q_next = np.zeros(model.nq)
        self._ones = np.ones(model.nv)
        #: Joint velocity of the last step, before the clamp [rad/s or m/s].
        self.last_qdot = np.zeros(model.nv)
        #: Joint-limit weights of the last step [-].
        self.last_weights = np.ones(model.nv)
        self._fingers = [(robot.finger_dofs[f], TIP_INDICES[f], DIP_INDICES[f])
                         for f in FINGERS]
        self._tracked = np.array(self.tracked_points)

    @property
    def tracked_points(self) -> tuple[int, ...]:
        """Fingertips, then (unless single-task) the DIP joints, in finger order."""
        return TIP_AND_DIP_POINTS if self.uses_dip else TIP_POINTS

    def reset(self, q: np.ndarray) -> None:
        """Forget the previous joint-limit gradient (the next step is a first call)."""
        self.weighting.reset()
        self.last_qdot[:] = 0.0

    def finger_tasks(self, tip: Task, dip: Task | None) -> list[Task]:
        """The task stack of one finger, highest priority first, from its tip and DIP tasks.

        Args:
            tip: ``(J_h, v)`` of the fingertip: (3, n_f) [m/rad] and (3,) [m/s].
            dip: The same for the DIP point, or None when ``uses_dip`` is False.
        """
        raise NotImplementedError(f"{type(self).__name__} must implement finger_tasks().")

    def step(self, q: np.ndarray, targets: Targets, dt: float) -> np.ndarray:
        """Return the next configuration, ``q`` moved toward ``targets`` over ``dt``.

        Targets whose tracked points (or palm pose, when given) are not finite are
        skipped: the configuration is held and ``skipped_steps`` counts it.

        Args:
            q: Current configuration (nq,) [rad or m].
            targets: Hand-frame finger points and the optional palm pose.
            dt: Control period [s].

        Returns:
            The next configuration (nq,), within the joint limits (a new array).

        Raises:
            InvalidParameter: For a ``q`` of the wrong shape or not finite, or a bad ``dt``.
        """
        q = self.check_step_inputs(q, dt)
        self.stats["steps"] += 1
        points = targets.hand_points
        palm = targets.has_palm_pose
        if not np.all(np.isfinite(points[self._tracked])) or (palm and not (
                np.all(np.isfinite(targets.palm_position))
                and np.all(np.isfinite(targets.palm_rotation)))):
            self.stats["skipped_steps"] += 1
            return self.clamp(q, out=np.empty_like(q))
        gain = min(self.gain, 1.0 / dt)
        palm_gain = min(self.palm_gain, 1.0 / dt)
        if gain < self.gain or (palm and palm_gain < self.palm_gain):
            self.stats["gain_clipped_steps"] += 1
        robot, data = self.robot, self.data
        robot.forward(data, q)
        weights = self.weighting.weights(q) if self.joint_limit_weighting else self._ones
        self.last_weights[:] = weights
        qdot = self.last_qdot
        qdot[:] = 0.0
        for dofs, tip_index, dip_index in self._fingers:
            point, jac = hand_frame_point(robot, data, tip_index, dofs, self._point_jac)
            tip = (jac, gain * (points[tip_index] - point))
            dip = None
            if self.uses_dip:
                point, jac = hand_frame_point(robot, data, dip_index, dofs, self._point_jac)
                dip = (jac, gain * (points[dip_index] - point))
            qdot[dofs] = prioritized_solution(self.finger_tasks(tip, dip), self.damping,
                                              weights[dofs])
        if palm and len(robot.arm_dofs):
            # A fixed-base hand has only the two wrist joints here, so the 6-D task is
            # met as far as they allow: the damping keeps the rest finite (best effort).
            error, jac = palm_pose_error(robot, data, targets.palm_position,
                                         targets.palm_rotation, robot.arm_dofs,
                                         self._palm_jac)
            qdot[robot.arm_dofs] = prioritized_solution(
                [(jac, palm_gain * error)], self.palm_damping, weights[robot.arm_dofs])
        # Joints are hinges and slides only, so qpos and qvel index alike (models.py).
        np.multiply(qdot, dt, out=self._q_next)
        self._q_next += q
        return self.clamp(self._q_next, out=np.empty_like(q))


@register_controller
class SingleTaskCLIK(CLIKController):
    r"""CLIK on the fingertip only (eq. 12-17): one damped weighted pseudo-inverse per finger.

    .. math::

        \dot q_f = J^*_{tip}\, K (x_{d,tip} - x_{tip}), \qquad
        J^* = W_1^{-1} J^T (J W_1^{-1} J^T + \lambda^2 I_3)^{-1}

    with :math:`W_1 = \mathrm{diag}(w)` the joint-limit weights (eq. 16, ``paper-notes.md``
    item 3) and :math:`J` the hand-frame tip Jacobian on the finger's joints. The paper's
    W1/W2 sizes are swapped in its text (``paper-notes.md`` item 1); here W1 is
    (n_f, n_f) and W2 = λ² I (3, 3). The finger's spare degree of freedom is left free
    (minimum weighted norm), which is why the paper adds the DIP task.

    The Shadow Hand's J1/J2 coupling is not modelled by the baseline: every joint moves on
    its own, as in the paper's simulation.

    Args:
        robot: The robot model.
        gain: Finger task gain :math:`K` [1/s]. 20 gives :math:`K \Delta t = 0.2` at
            100 Hz (the error falls by a fifth per step, no overshoot); clipped to
            :math:`1/\Delta t` at slow rates.
        damping: :math:`\lambda` of the finger tasks [m/rad]. 0.01 m/rad keeps joint speeds
            below :math:`|v| / (2\lambda)` at singular (straight) fingers while barely
            touching a bent finger, whose tip Jacobian has singular values of 0.01-0.1 m/rad
            (a straight finger's smallest is about 1e-3 m/rad, or 0).
        palm_gain: Palm pose task gain [1/s].
        palm_damping: :math:`\lambda` of the palm task [m/rad, rad/rad]; the arm's
            Jacobian entries are of order 0.1-1, so 0.05 only acts near arm singularities.
        joint_limit_weighting: Apply the eq. 16 weights (False: :math:`W_1 = I`).
        first_weighting: The weights of the first step after a reset, which has no previous
            gradient: ``"growing"`` (the paper: every joint weighted, a slow start,
            ``paper-notes.md`` item 9) or ``"unit"``.
        limit_eps: Distance to a limit, as a fraction of the range, below which the
            joint-limit gradient is clipped (keeps it finite on a limit) [-].

    Raises:
        InvalidParameter: For a gain that is not positive, a negative damping, or an unknown
            ``first_weighting``.

    Example:
        >>> import numpy as np
        >>> from qpretarget.models import load_model
        >>> from qpretarget.targets import Targets
        >>> robot = load_model("shadow_hand")
        >>> controller = SingleTaskCLIK(robot, gain=20.0)
        >>> goal = robot.initial_q(); goal[robot.finger_qpos["index"]] += 0.3
        >>> targets, q = Targets(robot.hand_frame_keypoints(goal)), robot.initial_q()
        >>> for _ in range(200):
        ...     q = controller.step(q, targets, dt=0.01)
        >>> error = robot.hand_frame_keypoints(q)[8] - targets.hand_points[8]
        >>> bool(np.linalg.norm(error) < 1e-3)
        True
    """

    name = "clik-single"
    uses_dip = False

    def finger_tasks(self, tip: Task, dip: Task | None) -> list[Task]:
        """The fingertip task alone."""
        return [tip]


@register_controller
class AugmentedTaskCLIK(CLIKController):
    r"""CLIK on the stacked tip and DIP tasks (task augmentation, Sec. III-E 1).

    .. math::

        \dot q_f = J_a^* \begin{bmatrix} K e_{tip} \\ K e_{dip} \end{bmatrix}, \qquad
        J_a = \begin{bmatrix} J_{tip} \\ J_{dip} \end{bmatrix} \in \mathbb{R}^{6 \times n_f}

    One damped weighted pseudo-inverse (eq. 12) of the (6, n_f) Jacobian: with 4-5 finger
    joints the 6 rows cannot all be met, and the damped least-squares compromise shares
    the error between the tip and the DIP. Parameters as :class:`SingleTaskCLIK`.

    Example:
        >>> from qpretarget.models import load_model
        >>> AugmentedTaskCLIK(load_model("shadow_hand")).tracked_points
        (4, 8, 12, 16, 20, 3, 7, 11, 15, 19)
    """

    name = "clik-augmented"

    def finger_tasks(self, tip: Task, dip: Task | None) -> list[Task]:
        """One task: the tip and DIP rows stacked."""
        assert dip is not None
        return [(np.vstack((tip[0], dip[0])), np.concatenate((tip[1], dip[1])))]


@register_controller
class PrioritizedTaskCLIK(CLIKController):
    r"""CLIK with the DIP task in the null space of the tip task (Algorithm 1, corrected).

    .. math::

        \dot q_1 = J_{tip}^* K e_{tip}, \qquad
        \dot q_f = \dot q_1 + (J_{dip} N_1)^* (K e_{dip} - J_{dip} \dot q_1), \qquad
        N_1 = I - J_{tip}^\dagger J_{tip}

    in the weighted coordinates of :func:`prioritized_solution` (``paper-notes.md``
    item 4). Both pseudo-inverses are damped (eq. 12); the projector uses the exact
    pseudo-inverse, so the DIP task never changes the tip velocity
    :math:`J_{tip} \dot q_f = J_{tip} \dot q_1` of the single-task controller at the same
    configuration and weights. Parameters as :class:`SingleTaskCLIK`.

    Example:
        >>> from qpretarget.models import load_model
        >>> make = PrioritizedTaskCLIK(load_model("shadow_hand"), damping=0.02)
        >>> make.name, make.damping
        ('clik-prioritized', 0.02)
    """

    name = "clik-prioritized"

    def finger_tasks(self, tip: Task, dip: Task | None) -> list[Task]:
        """The tip task first, the DIP task second."""
        assert dip is not None
        return [tip, dip]
