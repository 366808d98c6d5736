"""The paper's closed-loop IK baseline: single-task, augmented and prioritized CLIK.

Each finger is solved on its own joints in the hand frame (finger joints do not move the
palm), and the arm on a 6-D palm pose task in the world frame (Sec. III-D/E of the paper,
eq. 12-17 and Algorithm 1, corrected by ``paper-notes.md`` items 1-4). The errors and
Jacobians come from the same task objects the QP controllers solve
(:class:`~qpretarget.tasks.FingertipTask`, :class:`~qpretarget.tasks.DipTask`,
:class:`~qpretarget.tasks.PalmPoseTask`); the paper's equations are in
:mod:`qpretarget.control.pseudo_inverse`.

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

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import mink
import numpy as np

from ..models import RobotModel
from ..settings import Choice, Config, Flag, Number, setting
from ..targets import Targets
from ..tasks import DipTask, FingertipTask, PalmPoseTask
from ..tasks.keypoint_position_task import KeypointPositionTask, KeypointRowWriter
from .base import Controller, register_controller
from .pseudo_inverse import (
    JointLimitWeighting,
    TowardMiddleWeighting,
    adaptive_damping,
    as_coded_prioritized_solution,
    prioritized_solution,
)

__all__ = ["CLIK_PRESETS", "DAMPING_MODES", "POSE_BLENDS", "PRIORITIZATIONS", "WEIGHTING_RULES",
           "AugmentedTaskCLIK", "CLIKConfig", "CLIKController", "PrioritizedTaskCLIK",
           "SingleTaskCLIK"]

Task = tuple[np.ndarray, np.ndarray]

#: Accepted values of the CLIK baseline's variants (see :class:`CLIKConfig`).
PRIORITIZATIONS = ("textbook", "as-coded")
WEIGHTING_RULES = ("gradient-growth", "toward-middle")
DAMPING_MODES = ("constant", "adaptive")
POSE_BLENDS = ("slerp", "linear")


@dataclass(frozen=True)
class CLIKConfig(Config):
    """Every parameter of the paper's CLIK baseline (``clik-single``, ``clik-augmented``,
    ``clik-prioritized``), with its default.

    :class:`CLIKController` is built from it, and each setting is also an attribute of
    the controller; those it reads at every step may be assigned on a built controller
    (``controller.gain = 5.0``, checked as here). The reasons for each default are in
    :class:`SingleTaskCLIK`.

    Attributes:
        gain: Finger task gain :math:`K` > 0 [1/s]. 20 gives :math:`K \\Delta t = 0.2` at
            100 Hz (the error falls by a fifth per step, no overshoot); clipped to
            :math:`1/\\Delta t` at slow rates.
        damping: Damping :math:`\\lambda` of the finger tasks, >= 0 [m/rad]. 0.01 m/rad
            keeps joint speeds below :math:`|v| / (2\\lambda)` at singular (straight)
            fingers while barely touching a bent finger, whose tip Jacobian has singular
            values of 0.01-0.1 m/rad (a straight finger's smallest is about 1e-3 m/rad, or
            0).
        palm_gain: Palm pose task gain > 0 [1/s].
        palm_damping: Damping of the palm task, >= 0 [m/rad, rad/rad]; the arm's Jacobian
            entries are of order 0.1-1, so 0.05 only acts near arm singularities.
        joint_limit_weighting: Apply the eq. 16 joint-limit weights.
        first_weighting: ``"growing"`` (the paper) or ``"unit"``: the weights of the first
            step after a reset.
        limit_eps: Distance to a limit, as a fraction of the range, below which the
            joint-limit gradient is clipped, in (0, 0.5) [-] (the default is
            :data:`~qpretarget.control.pseudo_inverse.DEFAULT_LIMIT_EPS`).
        prioritization: ``"textbook"`` (Algorithm 1 corrected, ``paper-notes.md`` item 4)
            or ``"as-coded"`` (each task's own pseudo-inverse under the accumulated
            projector, as the authors' code: item 14). Only ``clik-prioritized`` has two
            levels; for one task both are the same.
        weighting_rule: When eq. 16 weighs a joint: ``"gradient-growth"`` (when
            :math:`|\\partial H/\\partial q|` grew, item 3) or ``"toward-middle"`` (unless
            it moves toward the middle of its range, as the authors' code: item 15).
        feed_forward: Add :math:`\\dot x_d` of eq. 14, the difference of the last two
            readings' targets over the time between them, held until the next reading
            (item 13); False: :math:`\\dot x_d = 0`.
        damping_mode: ``"constant"`` (:math:`\\lambda` = ``damping``) or ``"adaptive"``
            (``damping`` is :math:`\\lambda_{max}`, reached as the task's smallest singular
            value falls below ``damping_threshold``: the authors' later branch, item 12).
        damping_threshold: :math:`\\varepsilon` of the adaptive damping, > 0 [m/rad].
        control_rate: The rate the baseline's loop runs at [Hz]; a
            :class:`~qpretarget.retarget.Retargeter` built with this configuration steps
            at it in place of its own ``control_rate``. None: the Retargeter's.
        pose_blend: How the palm pose's rotation is low-pass filtered by a Retargeter
            with this configuration: ``"slerp"`` (the geodesic,
            :class:`~qpretarget.filters.PoseLowPassFilter`) or ``"linear"`` (the
            quaternions blended linearly and normalised, as the authors' code: item 16).

    :meth:`paper` is the preset with the authors' settings.

    Example:
        >>> CLIKConfig(gain=10.0).replace(damping=0.02).to_dict()["damping"]
        0.02
        >>> CLIKConfig.from_json(CLIKConfig.paper().to_json()) == CLIKConfig.paper()
        True
    """

    gain: float = setting(20.0, Number(0.0, low_open=True, unit="1/s"))
    damping: float = setting(0.01, Number(0.0, unit="m/rad"))
    palm_gain: float = setting(10.0, Number(0.0, low_open=True, unit="1/s"))
    palm_damping: float = setting(0.05, Number(0.0, unit="m/rad"))
    joint_limit_weighting: bool = setting(True, Flag())
    first_weighting: str = setting("growing", Choice(("growing", "unit"),
                                                       "growing is the paper's"))
    limit_eps: float = setting(1e-6, Number(0.0, 0.5, low_open=True, high_open=True,
                                              hint="a fraction of the joint's range"))
    prioritization: str = setting("textbook", Choice(PRIORITIZATIONS, "as-coded is the "
                                                       "authors' code"))
    weighting_rule: str = setting("gradient-growth", Choice(WEIGHTING_RULES, "toward-middle "
                                                              "is the authors' code"))
    feed_forward: bool = setting(False, Flag())
    damping_mode: str = setting("constant", Choice(DAMPING_MODES, "adaptive is the "
                                                     "authors' later branch"))
    damping_threshold: float = setting(1e-3, Number(0.0, low_open=True, unit="m/rad"))
    control_rate: float | None = setting(None, Number(0.0, low_open=True, unit="Hz",
                                                        optional=True,
                                                        hint="null: the Retargeter's"))
    pose_blend: str = setting("slerp", Choice(POSE_BLENDS, "linear is the authors' code"))

    @classmethod
    def paper(cls) -> CLIKConfig:
        """The preset of the authors' released code (``paper-notes.md`` items 11-16).

        Control at 20 Hz (item 11); gain K = 2 (item 12); the constant damping
        :math:`W_2 = 10^{-5} I` of their code, which is :math:`\\lambda = \\sqrt{10^{-5}}`
        = 3.16e-3 m/rad here (:math:`W_2 = \\lambda^2 I`, item 12); the feed-forward
        velocity (item 13); as-coded prioritization (item 14); the toward-middle
        joint-limit weighting, every joint weighted at the first step as their zero
        initial velocity does (item 15); the linear quaternion blend of the palm pose
        (item 16). The palm task keeps our gain and damping (their arm followed the palm
        by the simulator's own IK), and alpha is the Retargeter's (theirs: 0.2).
        ``qpretarget retarget --preset paper`` runs it, and so does
        ``Retargeter(config=RetargeterConfig(controller="clik-prioritized",
        controller_config=CLIKConfig.paper()))``.

        Example:
            >>> preset = CLIKConfig.paper()
            >>> preset.gain, preset.control_rate, preset.prioritization, preset.pose_blend
            (2.0, 20.0, 'as-coded', 'linear')
            >>> round(preset.damping ** 2, 12)
            1e-05
        """
        return cls(gain=2.0, damping=math.sqrt(1e-5), prioritization="as-coded",
                   weighting_rule="toward-middle", first_weighting="growing",
                   feed_forward=True, damping_mode="constant", control_rate=20.0,
                   pose_blend="linear")


#: The presets of the CLIK baseline by name (``--preset``): each a CLIKConfig factory.
CLIK_PRESETS = {"paper": CLIKConfig.paper}


class CLIKController(Controller):
    r"""Base of the three CLIK controllers: a subclass only chooses each finger's task stack.

    Per control step, at the configuration :math:`q` and with the period :math:`\Delta t`:

    1. joint-limit weights :math:`w = ` :class:`JointLimitWeighting` (eq. 16-17), one call
       per step on all joints;
    2. per finger, on its own joints: the hand-frame points and Jacobians of the tracked
       points, from :attr:`tip_tasks` and :attr:`dip_tasks`, errors :math:`e = x_d - x`
       (eq. 15, the tasks' error with mink's sign flipped), task velocities
       :math:`v = \dot x_d + K e` (eq. 14) with :math:`\dot x_d = 0`, each task's rows
       scaled by its ``cost`` (1 by default, which leaves the paper's law as it is), and
       :math:`\dot q_f` from the damped weighted pseudo-inverse (eq. 12) or Algorithm 1;
    3. when the targets have a palm pose, the arm joints on the 6-D palm task
       (:attr:`palm_task`, with its exact Jacobian :math:`J_l^{-1} J_\omega` of the
       rotation vector) with its own gain and damping; otherwise the arm holds;
    4. :math:`q^+ = q + \dot q\, \Delta t`, clamped into the joint limits, with the clamp
       counted in :attr:`stats` (``clamped_steps``, ``clamped_joints``).

    By default :math:`\dot x_d = 0` because the targets are piecewise constant: they change
    only when an HPE frame arrives (at 2.5-30 Hz) and hold between frames, while the
    controller runs at 100 Hz - 1 kHz. With ``feed_forward`` the authors' term is added
    (``paper-notes.md`` item 13): when a step sees a new reading (a new ``Targets`` object,
    or new values in the one it saw), :math:`\dot x_d` of each tracked point becomes the
    difference of its target from the previous reading's, over the time between the steps
    that first saw them (the sum of their ``dt``: the time between the readings, to within
    one control period), and it is held until the next reading; zero until the second
    reading and after :meth:`reset`. The palm task gets no feed-forward (the authors' arm
    followed the palm by the simulator's IK).

    The variants of the authors' released code (``paper-notes.md`` items 12-15) are options:
    ``prioritization``, ``weighting_rule``, ``feed_forward`` and ``damping_mode`` (see
    :class:`CLIKConfig`); :meth:`CLIKConfig.paper` sets them all.

    The effective gain is :math:`\min(K, 1/\Delta t)`: in discrete time the error shrinks
    by about :math:`1 - K \Delta t` per step, which overshoots for :math:`K \Delta t > 1`
    and diverges beyond 2; clipped steps are counted in ``gain_clipped_steps``.

    Parameters are those of :class:`SingleTaskCLIK`. A subclass sets ``name`` and
    ``uses_dip`` and implements :meth:`finger_tasks`.

    Example:
        >>> issubclass(PrioritizedTaskCLIK, CLIKController), PrioritizedTaskCLIK.uses_dip
        (True, True)
    """

    #: Whether the controller needs the DIP points (every mode but the single task).
    uses_dip: ClassVar[bool] = True

    config_class: ClassVar[type[CLIKConfig]] = CLIKConfig
    config: CLIKConfig

    live_settings: ClassVar[frozenset[str]] = frozenset({
        "gain", "damping", "palm_gain", "palm_damping", "joint_limit_weighting",
        "feed_forward", "damping_mode", "damping_threshold"})

    def __init__(self, robot: RobotModel, config: Any = None, **settings: Any):
        super().__init__(robot, config, **settings)
        config = self.config
        self._solve = (as_coded_prioritized_solution if config.prioritization == "as-coded"
                       else prioritized_solution)
        self._toward_middle = config.weighting_rule == "toward-middle"
        self.weighting: JointLimitWeighting | TowardMiddleWeighting = (
            TowardMiddleWeighting(robot.lower, robot.upper, config.first_weighting)
            if self._toward_middle else
            JointLimitWeighting(robot.lower, robot.upper, config.first_weighting,
                                config.limit_eps))
        model = robot.model
        self.configuration = mink.Configuration(model)
        self.data = self.configuration.data
        #: The point tasks whose errors and Jacobians the law uses (hand frame).
        # The robot's driven fingers; a finger whose DIP the map leaves out has its tip task
        # alone (in every mode).
        with_dip = [f for f in robot.fingers if robot.secondary_point(f) is not None] \
            if self.uses_dip else []
        self.tip_tasks = [FingertipTask(robot, finger) for finger in robot.fingers]
        self.dip_tasks = [DipTask(robot, finger) for finger in with_dip]
        self.point_tasks: list[KeypointPositionTask] = [*self.tip_tasks, *self.dip_tasks]
        #: The palm pose task of the arm.
        self.palm_task = PalmPoseTask(robot)
        self._points = KeypointRowWriter(self.point_tasks, self.configuration)
        self._q_next = np.zeros(model.nq)
        self._ones = np.ones(model.nv)
        #: Joint velocity of the last step, before the clamp [rad/s or m/s].
        self.last_qdot = np.zeros(model.nv)
        #: Joint-limit weights of the last step [-].
        self.last_weights = np.ones(model.nv)
        tips = len(self.tip_tasks)
        # A coupled joint (a joint equality, a URDF mimic joint) whose leader moves the same
        # finger is no unknown of its own: the finger is solved in its independent joints,
        # with J_l + (dq_f/dq_l) J_f for a leader's column, and the follower moves with it.
        self._couplings = robot.joint_couplings
        self._fingers: list[tuple[np.ndarray, int, int | None, list[tuple[int, int, Any]]]] = []
        for k, finger in enumerate(robot.fingers):
            dofs = [int(d) for d in robot.finger_dofs[finger]]
            followed = [(coupling.follower, dofs.index(coupling.leader), coupling)
                        for coupling in self._couplings
                        if coupling.follower in dofs and coupling.leader in dofs]
            independent = np.array([d for d in dofs
                                    if d not in {f for f, _, _ in followed}], dtype=int)
            followed = [(f, [int(d) for d in independent].index(dofs[leader_col]), coupling)
                        for f, leader_col, coupling in followed]
            self._fingers.append((independent, k,
                                  tips + with_dip.index(finger) if finger in with_dip else None,
                                  followed))
        self._tracked = np.array(self.tracked_points)
        self._target_rows = np.zeros((len(self.point_tasks), 3))
        #: Feed-forward target velocity of each tracked point, hand frame [m/s] (item 13).
        self.target_velocity = np.zeros((len(self.point_tasks), 3))
        self._reading_points = np.zeros((len(self.point_tasks), 3))
        self._reading: Targets | None = None
        self._since_reading = 0.0

    @property
    def adaptive_damping(self) -> bool:
        """Whether the finger tasks' damping adapts (``damping_mode="adaptive"``)."""
        return self.config.damping_mode == "adaptive"

    @property
    def tracked_points(self) -> tuple[int, ...]:
        """Fingertips, then (unless single-task) the mapped DIP joints, in finger order."""
        return tuple(task.keypoint for task in self.point_tasks)

    def reset(self, q: np.ndarray) -> None:
        """Forget the previous joint-limit state, velocity and readings (a first call)."""
        self.weighting.reset()
        self.last_qdot[:] = 0.0
        self.target_velocity[:] = 0.0
        self._reading = None
        self._since_reading = 0.0

    def _track_readings(self, targets: Targets, tracked: np.ndarray, dt: float) -> None:
        """Update :attr:`target_velocity` when ``targets`` is a new reading (item 13)."""
        if targets is not self._reading or not np.array_equal(tracked, self._reading_points):
            if self._reading is not None and self._since_reading > 0.0:
                np.subtract(tracked, self._reading_points, out=self.target_velocity)
                self.target_velocity /= self._since_reading
            else:
                self.target_velocity[:] = 0.0
            self._reading_points[:] = tracked
            self._reading = targets
            self._since_reading = 0.0
        self._since_reading += dt

    def finger_tasks(self, tip: Task, dip: Task | None) -> list[Task]:
        """The task stack of one finger, highest priority first, from its tip and DIP tasks.

        Args:
            tip: ``(J_h, v)`` of the fingertip: (3, n_f) [m/rad] and (3,) [m/s].
            dip: The same for the DIP point, or None when ``uses_dip`` is False.
        """
        raise NotImplementedError(f"{type(self).__name__} must implement finger_tasks().")

    def step(self, q: np.ndarray, targets: Targets, dt: float) -> np.ndarray:
        """Return the next configuration, ``q`` moved toward ``targets`` over ``dt``.

        Targets whose tracked points (or palm pose, when given) are not finite, or so far
        off that the step overflows, are skipped: the configuration is held and
        ``skipped_steps`` counts it.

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
        self.stats.steps += 1
        points = targets.hand_points
        position, rotation = targets.palm_position, targets.palm_rotation
        palm = position is not None and rotation is not None
        tracked = np.take(points, self._tracked, axis=0, out=self._target_rows)
        if not np.all(np.isfinite(tracked)) or (
                position is not None and rotation is not None
                and not (np.all(np.isfinite(position)) and np.all(np.isfinite(rotation)))):
            self.stats.skipped_steps += 1
            return self.clamp(q, out=np.empty_like(q))
        config = self.config  # read once a step: a live setting changes between steps
        gain = min(config.gain, 1.0 / dt)
        palm_gain = min(config.palm_gain, 1.0 / dt)
        if gain < config.gain or (palm and palm_gain < config.palm_gain):
            self.stats.gain_clipped_steps += 1
        robot, configuration = self.robot, self.configuration
        configuration.update(q)
        KeypointPositionTask.set_targets(self.point_tasks, tracked)
        if config.feed_forward:
            self._track_readings(targets, tracked, dt)
        errors, jacobians, costs = self._points.errors_and_jacobians()
        if not config.joint_limit_weighting:
            weights = self._ones
        elif isinstance(self.weighting, TowardMiddleWeighting):
            # The previous step's velocity says which way each joint moves (item 15).
            weights = self.weighting.weights(q, self.last_qdot)
        else:
            weights = self.weighting.weights(q)
        self.last_weights[:] = weights
        qdot = self.last_qdot
        qdot[:] = 0.0
        velocity = self.target_velocity

        def task(row: int, dofs: np.ndarray, followed: list) -> Task:
            # The tasks' error is x - x_d (mink's sign); the paper's is x_d - x.
            cost = costs[row]
            if config.feed_forward:
                wanted = cost * (velocity[row] - gain * errors[row])
            else:
                wanted = -gain * (cost * errors[row])
            jacobian = jacobians[row][:, dofs]
            if followed:
                jacobian = jacobian.copy()
                for follower, leader_col, coupling in followed:
                    jacobian[:, leader_col] += coupling.slope(q) * jacobians[row][:, follower]
            return cost[:, None] * jacobian, wanted

        for dofs, tip_row, dip_row, followed in self._fingers:
            dip = None if dip_row is None else task(dip_row, dofs, followed)
            stack = self.finger_tasks(task(tip_row, dofs, followed), dip)
            damping: float | list[float] = (
                [adaptive_damping(jacobian, config.damping, config.damping_threshold)
                 for jacobian, _ in stack] if self.adaptive_damping else config.damping)
            qdot[dofs] = self._solve(stack, damping, weights[dofs])
            for follower, leader_col, coupling in followed:
                qdot[follower] = coupling.slope(q) * qdot[dofs[leader_col]]
        if position is not None and rotation is not None and len(robot.arm_dofs):
            # A fixed-base hand has only the two wrist joints here, so the 6-D task is
            # met as far as they allow: the damping keeps the rest finite (best effort).
            self.palm_task.set_target(position, rotation, check=False)
            arm = robot.arm_dofs
            cost = self.palm_task.cost
            jacobian = cost[:, None] * self.palm_task.compute_jacobian(configuration)[:, arm]
            error = -palm_gain * (cost * self.palm_task.compute_error(configuration))
            qdot[arm] = prioritized_solution([(jacobian, error)], config.palm_damping,
                                             weights[arm])
        # Joints are hinges and slides only, so qpos and qvel index alike (models.py).
        np.multiply(qdot, dt, out=self._q_next)
        self._q_next += q
        # Back onto every coupling law: the step above follows it to first order only.
        self.robot.put_on_couplings(self._q_next)
        if not math.isfinite(float(self._q_next.sum())):
            # Finite targets far enough off overflow the step (1e308 m): hold, as for
            # targets that are not finite, rather than return NaN within "limits".
            self.stats.skipped_steps += 1
            return self.clamp(q, out=np.empty_like(q))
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
        config: Its settings: a :class:`CLIKConfig`, its dict, a JSON file's path, or None
            for the defaults (whose reasons :class:`CLIKConfig` gives).
        **settings: Single settings that override ``config``'s (its fields).

    Raises:
        InvalidParameter: For a gain that is not positive, a negative damping, or an unknown
            ``first_weighting`` (``error.parameter`` names the argument).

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
        """One task: the tip and DIP rows stacked (the tip alone for a finger without a
        mapped DIP)."""
        if dip is None:
            return [tip]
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
        """The tip task first, the DIP task second (the tip alone without a mapped DIP)."""
        return [tip] if dip is None else [tip, dip]
