r"""The grasp assist: inside a QP controller's own QP, or on any controller's joint command.

:class:`GraspAssist` presses the fingertips near the object a bounded depth into it
(:class:`~qpretarget.tasks.GraspAssistTask`) in one of two ways.

**In the controller's QP** (:meth:`GraspAssist.attach`, for ``qp-weighted`` and
``qp-hierarchy``): the task joins the controller's own tasks through its public extension
API (``controller.add_task``), at level 0 of ``qp-hierarchy`` (with the fingertips). Its
rows: per finger, the press :math:`e_i = d_i - d_i^*` on that finger's own joints at the
cost :math:`w_a = \kappa\, w_{tip}` (:data:`IN_QP_COST_RATIO` :math:`\kappa = 10` times
the fingertip cost), and per joint of a pressed finger a step row of zero error at
:math:`w_s` = :data:`IN_QP_STEP_COST` = 0.3 / rad. Before each controller step
:meth:`GraspAssist.prepare` gives the task the object's pose and decides which fingers it
presses (from the fingertips moved onto their human targets: the controller's own
configuration holds the presses); the controller's QP then solves

.. math::

    \min_{\Delta q}\ \sum_t \|W_t (J_t \Delta q + \alpha e_t)\|^2
        + \sum_{i\ \mathrm{pressed}} \Big( w_a^2 (J_i \Delta q + e_i)^2
        + w_s^2 \|\Delta q_{(i)}\|^2 \Big) \quad \text{s.t. the controller's limits}

(for ``qp-hierarchy``, the press is in its top level's sum). The numbers:

* :math:`\kappa = 10`: where a finger is pressed, its press and its fingertip task pull
  along the contact normal toward points up to :math:`g = r + \delta` = 35 mm apart (the
  activation range plus the depth); the weighted least squares settles
  :math:`g / (1 + \kappa^2)` from the press, 0.35 mm at most, so the press wins, while the
  weights stay within four orders of magnitude of the fingertips' (the QP is as well
  conditioned as the controller's own). Higher costs (30, 100, 1000) did not help against
  the chatter below.
* the step rows (damped least squares on the pressed finger: a step row of zero error
  leaves the fixed point where it is and only shortens the steps toward it): without
  them, fingers whose press runs into joint limits (the ball, seed 0: the index and little
  fingers, with joints at their limits) chattered between two configurations, 1-2 rad a
  step, at every press cost tried, as a Gauss-Newton step does on a least-squares problem
  with a large residual; the post-hoc layer does not, as it starts from the controller's
  command at every step. At 0.03 / rad a finger still chattered (p95 of the
  second differences of the command 500 mrad a step); at 0.1, 0.3 and 1 / rad none did
  (p95 30-100 mrad, as without the assist) and 7 of 7 trials that had failed or chattered
  lifted. 0.3 / rad against a press row of about :math:`w_a |J_i|` = 0.5 / rad leaves
  three quarters of a well-conditioned press step per iteration.
* a pressed finger stays pressed while its opposing contact is more than 96 degrees
  across (:data:`IN_QP_KEEP_OPPOSITION` 0.1; taken at 102): decided from the fingertips
  moved onto the targets, the normals of fingers across the can hovered about 102 degrees
  apart, and with one threshold they were let go and taken again every few steps, each
  time restarting the ramp. With the assist in the QP, 20 trials per object and
  controller (120): one threshold 113 lifted (7 cans slipped out), kept to 90 degrees 119
  (a ball pushed off its post), to 96 degrees 120. On the command the test keeps one
  threshold: there the 90-degree hysteresis lost 4 of 60 CLIK trials (fingers kept
  pressed that pushed the ball off its post).

No hold task is needed: the rows use the finger's own joints only, and the controller's
own tasks hold the arm, the wrist and the other fingers. A finger not pressed has zero
rows; and while no finger is pressed the task is out of ``controller.tasks`` altogether
(:meth:`GraspAssist.prepare` adds it back at the first step that presses one), so such a
step is the plain controller's to the last bit. Zero rows alone give the same step in
``qp-weighted`` but not in ``qp-hierarchy``, where they change the rounding of the
equality rows its lower levels keep (measured on random walks of the targets: 1e-15 rad
typically, up to 1e-10 rad at ill-conditioned steps); the price is a rebuild of the
controller's solvers at each change (0.5-0.7 ms on this project's 2-core machine), which a
grasp makes a few times.

**On the command** (:meth:`GraspAssist.command`, the CLIK baseline's only way, as it
solves no QP): the controller's command :math:`q_c` becomes

.. math::

    q = q_c + \Delta q, \qquad
    \Delta q = \arg\min_{\Delta q}\ \|W_a (J_a \Delta q + e_a)\|^2
        + \|W_h (q_c + \Delta q - q_c)\|^2
    \quad\text{s.t.}\quad q_{\min} \le q_c + \Delta q \le q_{\max},

with a hold task (mink's posture task toward :math:`q_c`) that keeps the arm and wrist
where the controller put them (cost :attr:`GraspAssist.hold_cost` on those joints, a small
one on the fingers), solved by :class:`~qpretarget.solvers.IKSolver` for a few
iterations: a second QP after the controller's. The controller's own state is left alone.

Either way it is off unless asked for.
"""

from __future__ import annotations

from typing import Any

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidParameter
from ..keypoints import KEYPOINT_INDEX
from ..models import RobotModel
from ..solvers import IKSolver
from ..tasks.grasp_assist_task import (
    DEFAULT_DEPTH,
    DEFAULT_OPPOSITION,
    DEFAULT_RAMP_TIME,
    DEFAULT_RANGE,
    GraspAssistTask,
)

#: The in-QP press's cost over the controller's fingertip cost (see the module docstring:
#: a press and a fingertip target up to 35 mm apart settle 35 / (1 + 10^2) = 0.35 mm from
#: the press).
IN_QP_COST_RATIO = 10.0

#: The weight [cost]/[rad] of the in-QP step rows on a pressed finger's joints (see the
#: module docstring: without them, fingers pressed against their joint limits chattered).
IN_QP_STEP_COST = 0.3

#: The opposition that keeps a finger pressed in the QP: its opposing contact's normal at
#: more than arccos(-0.1) = 96 degrees from its own (taken at 102; see the module
#: docstring).
IN_QP_KEEP_OPPOSITION = 0.1

#: The level of the in-QP press in ``qp-hierarchy``: the top one, with the fingertips (a
#: lower level could not move a fingertip its tracking task holds).
IN_QP_LEVEL = 0

#: Accepted values of :func:`assist_mode` and ``TrialSpec.assist_mode``: ``"auto"`` (in
#: the controller's QP when it solves one, else on its command), ``"qp"``, ``"post"``.
ASSIST_MODES = ("auto", "qp", "post")


def assist_mode(mode: str, controller: Any) -> str:
    """Where the assist goes for ``controller``: ``"qp"`` (its own QP) or ``"post"`` (a
    second QP on its command), from ``mode`` (one of :data:`ASSIST_MODES`).

    Raises:
        InvalidParameter: For an unknown mode, or ``"qp"`` with a controller that solves
            no QP of tasks (the CLIK baseline).

    Example:
        >>> from qpretarget.control import make_controller
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> assist_mode("auto", make_controller("qp-hierarchy", robot))
        'qp'
        >>> assist_mode("auto", make_controller("clik-prioritized", robot))
        'post'
    """
    if mode not in ASSIST_MODES:
        raise InvalidParameter(f"{{option}} must be one of {', '.join(ASSIST_MODES)}, got "
                               f"{mode!r}.", parameter="assist_mode")
    takes = bool(getattr(controller, "takes_extra_tasks", False))
    if mode == "qp" and not takes:
        raise InvalidParameter(
            f"{getattr(controller, 'name', controller)!r} solves no QP of tasks, so the "
            "assist cannot join it; use {option}='post' (a second QP on its command).",
            parameter="assist_mode")
    if mode == "auto":
        return "qp" if takes else "post"
    return mode


class GraspAssist:
    """Press the fingertips near the object into it: in a QP controller's own QP
    (:meth:`attach`, then :meth:`prepare` before each step) or on any controller's
    command (:meth:`command`, the CLIK baseline's only way).

    Args:
        robot: The controllers' robot model.
        scene: The simulated model (robot and object).
        object_geom: The object's geom (name or id in ``scene``).
        depth: Press depth [m] (:class:`~qpretarget.tasks.GraspAssistTask`).
        activation_range: Distance at which a fingertip is taken into the grasp [m].
        release_range: How far a finger's target opens, in the hand frame, to let it go [m].
        ramp_time: Time over which a press ramps in [s].
        opposition: The opposition test's tolerance (None: no test); see
            :class:`~qpretarget.tasks.GraspAssistTask`.
        solver: QP solver name (of the second QP, on the command).
        iterations: QP iterations per control step (of the second QP).
        hold_cost: Cost [cost]/[rad] keeping the arm and wrist joints at the command (the
            second QP).
        finger_hold_cost: The same for the finger joints (small: they do the pressing).

    Attributes:
        controller: The QP controller the task is in (:meth:`attach`), or None.
        task: The :class:`~qpretarget.tasks.GraspAssistTask`.

    Example:
        >>> from qpretarget.sim import Scene
        >>> scene = Scene.load("shadow_ur10_table")
        >>> trial = scene.trial_model("ball")
        >>> robot = scene.robot_model()
        >>> assist = GraspAssist(robot, trial.model, trial.obj.geom)
        >>> q = robot.initial_q()
        >>> bool(np.array_equal(assist.command(q, None, trial.model.qpos0), q))  # far away
        True
    """

    def __init__(self, robot: RobotModel, scene: mujoco.MjModel, object_geom: str | int, *,
                 depth: float = DEFAULT_DEPTH, activation_range: float = DEFAULT_RANGE,
                 release_range: float | None = None, ramp_time: float = DEFAULT_RAMP_TIME,
                 opposition: float | None = DEFAULT_OPPOSITION, solver: str = "daqp",
                 iterations: int = 2, hold_cost: float = 10.0,
                 finger_hold_cost: float = 1e-2):
        self.robot = robot
        self._scene = (scene, object_geom)
        self._task_settings: dict[str, Any] = {
            "depth": depth, "activation_range": activation_range,
            "release_range": release_range, "ramp_time": ramp_time,
            "opposition": opposition}
        self.task = self._post_task = GraspAssistTask(robot, scene, object_geom,
                                                      **self._task_settings)
        self.configuration = mink.Configuration(robot.model)
        self.hold = mink.PostureTask(robot.model, cost=1.0)
        cost = np.full(robot.model.nv, float(hold_cost))
        finger_joints = sorted({int(i) for joints in robot.finger_qpos.values() for i in joints})
        cost[finger_joints] = float(finger_hold_cost)
        self.hold.cost[:] = cost
        self.iterations = int(iterations)
        self.solver = IKSolver(self.configuration, [self.task, self.hold],
                               limits=[mink.ConfigurationLimit(robot.model, gain=1.0)],
                               solver=solver)
        self.tip_points = [KEYPOINT_INDEX[f"{finger}_tip"] for finger in self.task.fingers]
        self.active_steps = 0
        self.controller: Any = None
        self._in_tasks = False
        #: Times the task entered the controller's QP (each a rebuild of its solvers).
        self.insertions = 0

    @property
    def active(self) -> np.ndarray:
        """Which fingers were pressed at the last command."""
        return self.task.active.copy()

    @property
    def in_qp(self) -> bool:
        """Whether the task is in a controller's QP (:meth:`attach`)."""
        return self.controller is not None

    def attach(self, controller: Any, cost: float | None = None) -> GraspAssist:
        """Put the press into a QP controller's own QP, from its next step.

        :attr:`task` becomes a :class:`~qpretarget.tasks.GraspAssistTask` that decides from
        the fingertips moved onto their human targets (``activation_from="targets"``: the
        controller's configuration holds the presses), with each finger's rows on its own
        joints, the press at the cost ``cost`` (default :data:`IN_QP_COST_RATIO` times the
        controller's fingertip cost) and step rows at :data:`IN_QP_STEP_COST`, at level
        :data:`IN_QP_LEVEL` of ``qp-hierarchy``. Call :meth:`prepare` before each of the
        controller's steps: it puts the task into ``controller.tasks`` for the steps that
        press a finger and takes it out for the others (see the module docstring);
        :meth:`command` then hands the controller's command on as it is.

        Args:
            controller: A controller that takes extra tasks (``qp-weighted``,
                ``qp-hierarchy``), or a :class:`~qpretarget.Retargeter` of one.
            cost: The press's cost per finger [cost]/[m].

        Returns:
            The assist itself.

        Raises:
            InvalidParameter: For a controller that takes no tasks (the CLIK baseline: use
                :meth:`command`), or when it is attached already.

        Example:
            >>> from qpretarget import Retargeter
            >>> from qpretarget.sim import Scene
            >>> scene = Scene.load("shadow_ur10_table")
            >>> trial, robot = scene.trial_model("ball"), scene.robot_model()
            >>> retargeter = Retargeter(robot, controller="qp-hierarchy")
            >>> assist = GraspAssist(robot, trial.model, trial.obj.geom).attach(retargeter)
            >>> assist.in_qp, float(assist.task.cost[0]), assist.task.k
            (True, 10.0, 27)
            >>> assist.task in retargeter.controller.tasks  # until a finger is pressed
            False
        """
        controller = getattr(controller, "controller", controller)
        if self.controller is not None:
            raise InvalidParameter("The assist is in a controller's QP already; detach() it "
                                   "first.", parameter="controller")
        assist_mode("qp", controller)  # refuses a controller that takes no tasks
        tip_cost = float(controller.config.tip_cost)
        scene, object_geom = self._scene
        self.task = GraspAssistTask(
            self.robot, scene, object_geom, **self._task_settings,
            cost=IN_QP_COST_RATIO * tip_cost if cost is None else cost,
            activation_from="targets", finger_joints_only=True, step_cost=IN_QP_STEP_COST,
            keep_opposition=IN_QP_KEEP_OPPOSITION)
        self.controller = controller
        self._in_tasks = False
        return self

    def _enter(self, inside: bool) -> None:
        """Put the task into the controller's QP, or take it out."""
        if inside == self._in_tasks:
            return
        controller = self.controller
        if inside:
            if hasattr(controller, "levels"):
                controller.add_task(self.task, level=IN_QP_LEVEL)
            else:
                controller.add_task(self.task)
            self.insertions += 1
        else:
            controller.remove_task(self.task)
        self._in_tasks = inside

    def detach(self) -> None:
        """Take the task out of the controller's QP (from its next step); the assist then
        works on the command again.

        Example:
            >>> from qpretarget.sim import Scene
            >>> scene = Scene.load("shadow_ur10_table")
            >>> trial, robot = scene.trial_model("ball"), scene.robot_model()
            >>> assist = GraspAssist(robot, trial.model, trial.obj.geom)
            >>> assist.detach(); assist.in_qp   # not attached: nothing to do
            False
        """
        if self.controller is None:
            return
        self._enter(False)
        self.controller = None
        self.task = self._post_task
        self.task.release()

    def reset(self) -> None:
        """Let every finger go (out of the controller's QP) and drop the solver's warm
        start."""
        self.task.release()
        self.solver.reset()
        self.active_steps = 0
        if self.controller is not None:
            self._enter(False)

    def prepare(self, q: np.ndarray, tip_targets: np.ndarray | None,
                scene_qpos: np.ndarray, dt: float = 0.01) -> np.ndarray:
        """Before a controller step, in its QP: decide which fingers the step presses.

        Args:
            q: The configuration the controller steps from (its own command, presses
                included).
            tip_targets: The human fingertip targets in the world (5, 3), thumb first, as
                the controller tracks them at ``q``, or None.
            scene_qpos: The simulation's qpos (where the object is now).
            dt: The control period [s]: it advances the presses' ramps.

        Returns:
            Which fingers are pressed (5,); all False and nothing done when the assist is
            not in a controller's QP (:meth:`command` does its work then).

        Example:
            >>> from qpretarget import Retargeter
            >>> from qpretarget.sim import Scene
            >>> scene = Scene.load("shadow_ur10_table")
            >>> trial, robot = scene.trial_model("ball"), scene.robot_model()
            >>> retargeter = Retargeter(robot, controller="qp-weighted")
            >>> assist = GraspAssist(robot, trial.model, trial.obj.geom).attach(retargeter)
            >>> assist.prepare(robot.initial_q(), None, trial.model.qpos0).tolist()  # far
            [False, False, False, False, False]
        """
        if self.controller is None:
            return np.zeros(self.task.n, dtype=bool)
        self.task.set_scene_state(scene_qpos)
        # The task reads only q (it measures in its own copy of the scene), so the
        # configuration's own kinematics are not needed.
        self.configuration.data.qpos[:] = q
        active = self.task.update(self.configuration, tip_targets, dt)
        pressing = bool(active.any())
        self.active_steps += pressing
        self._enter(pressing)
        return active

    def command(self, q: np.ndarray, tip_targets: np.ndarray | None,
                scene_qpos: np.ndarray, dt: float = 0.01) -> np.ndarray:
        """The assisted command for the controller's command ``q`` (a second QP on it).

        In a controller's QP (:meth:`attach`) the press is in ``q`` already, which is
        returned as it is.

        Args:
            q: The controller's joint command (nq,).
            tip_targets: The human fingertip targets in the world (5, 3), thumb first, or
                None.
            scene_qpos: The simulation's qpos (where the object is now).
            dt: Time since the last command [s] (the control period): it advances the
                presses' ramps.

        Returns:
            The command for the actuators (nq,): ``q`` itself when no finger is near.
        """
        if self.controller is not None:
            return q
        self.task.set_scene_state(scene_qpos)
        self.configuration.update(q)
        if not self.task.update(self.configuration, tip_targets, dt).any():
            return q
        self.active_steps += 1
        self.hold.set_target(q)
        current = np.array(q, dtype=float)
        dt = 1.0
        for _ in range(self.iterations):
            self.configuration.update(current)
            velocity = self.solver.solve(dt)
            current = current + velocity * dt
        return np.clip(current, self.robot.lower, self.robot.upper)
