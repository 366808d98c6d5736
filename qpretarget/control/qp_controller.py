r"""What the QP controllers share: their tasks and limits, targets into the tasks, the loop.

A QP controller owns mink task objects (fingertips, DIPs, the palm pose when the targets
have one, posture, the optional J1/J2 coupling) and limits (joint limits, optional speed
limits and finger collision). Each control step writes the targets into the tasks and runs
:attr:`~QPController.iterations` solves of :mod:`qpretarget.solvers` on them, through the
safety policy of :mod:`qpretarget.control.safety`. The tasks are the only copy of their
parameters: change a cost, gain or damping on ``controller.tip_tasks[0]`` and the next
step uses it. :meth:`QPController.mink_problem` hands the same objects to
``mink.solve_ik``.
"""

from __future__ import annotations

import math
from typing import Any, ClassVar

import mink
import mujoco
import numpy as np

from ..config import POINT_FRAMES as POINT_FRAMES
from ..config import QPConfig
from ..exceptions import InvalidParameter, SolverNotInstalled
from ..keypoints import FINGERS, KEYPOINT_NAMES
from ..models import RobotModel
from ..solvers.backend import clip
from ..solvers.registry import installed_solvers
from ..targets import Targets
from ..tasks import DipTask, FingertipTask, PalmPoseTask, TendonCouplingTask
from ..tasks.keypoint_position_task import KeypointPositionTask
from .base import Controller


def _resolve_point_frame(robot: RobotModel, point_frame: str) -> str:
    """The point frame, checked against the robot (the values are checked by QPConfig)."""
    if point_frame == "world" and robot.has_arm:
        raise InvalidParameter(
            f"{{option}}='world' is for a hand without an arm; {robot.name} has an arm, whose "
            "palm task places the palm. Use {option}='hand'.", parameter="point_frame")
    return point_frame


class QPController(Controller):
    """Shared machinery of the QP controllers: tasks, limits, targets, iterations, safety.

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
        max_velocity: Joint speed bound [rad/s] (scalar or (nv,)), or None
            (a ``mink.VelocityLimit``).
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
        **params: The fields a subclass's configuration adds (``rank_tolerance`` of
            ``qp-hierarchy``).

    The arguments are the fields of :attr:`config_class` (:class:`~qpretarget.config.QPConfig`),
    which checks them; ``make_controller(name, robot, config)`` builds from a
    configuration.

    Raises:
        InvalidParameter: For a value out of range (``error.parameter`` names it), an
            unknown parameter, or ``point_frame="world"`` on a robot with an arm.

    Attributes:
        config: The :class:`~qpretarget.config.QPConfig` it was built with.
        tip_tasks / dip_tasks: The point tasks (:class:`~qpretarget.tasks.FingertipTask`,
            :class:`~qpretarget.tasks.DipTask`), in finger order.
        palm_task: The palm pose task, used when the targets carry a palm pose.
        posture_task: ``mink.PostureTask`` toward the initial configuration (used when
            ``posture_cost > 0``).
        coupling_task: The :class:`~qpretarget.tasks.TendonCouplingTask`, or None.
        limits: The mink limits of every solve.
        configuration: The ``mink.Configuration`` the tasks read.
    """

    #: Whether DAQP starts from the previous step's active set. Measured on the benchmark's
    #: stream: it saves the hierarchy's equality-constrained levels about a third of their
    #: time, but costs the single weighted QP iterations (2.1 against 1.8 a step).
    daqp_warm_start: bool = True

    config_class: ClassVar[type[QPConfig]] = QPConfig
    config: QPConfig

    def __init__(self, robot: RobotModel, *, solver: str = QPConfig.solver,
                 gain: float = QPConfig.gain, iterations: int = QPConfig.iterations,
                 tip_cost: float = QPConfig.tip_cost, dip_cost: float = QPConfig.dip_cost,
                 posture_cost: float = QPConfig.posture_cost,
                 palm_position_cost: float = QPConfig.palm_position_cost,
                 palm_orientation_cost: float = QPConfig.palm_orientation_cost,
                 lm_damping: float = QPConfig.lm_damping, damping: float = QPConfig.damping,
                 limit_gain: float = QPConfig.limit_gain,
                 max_velocity: float | np.ndarray | None = QPConfig.max_velocity,
                 coupling: str | None = QPConfig.coupling,
                 coupling_law: Any = QPConfig.coupling_law,
                 coupling_cost: float = QPConfig.coupling_cost,
                 collision: bool = QPConfig.collision,
                 solver_options: dict[str, Any] | None = None,
                 persistent: bool = QPConfig.persistent,
                 point_frame: str = QPConfig.point_frame, **params: Any):
        super().__init__(robot)
        # Every value is checked once, by the configuration (``params``: the fields of a
        # subclass's configuration, e.g. the hierarchy's rank_tolerance).
        self.config = config = self.config_class.create(
            f"Controller {self.name!r}", solver=solver, gain=gain, iterations=iterations,
            tip_cost=tip_cost, dip_cost=dip_cost, posture_cost=posture_cost,
            palm_position_cost=palm_position_cost, palm_orientation_cost=palm_orientation_cost,
            lm_damping=lm_damping, damping=damping, limit_gain=limit_gain,
            max_velocity=max_velocity, coupling=coupling, coupling_law=coupling_law,
            coupling_cost=coupling_cost, collision=collision, solver_options=solver_options,
            persistent=persistent, point_frame=point_frame, **params)
        self.point_frame = _resolve_point_frame(robot, config.point_frame)
        # The solver objects are built at the first step; refuse a missing solver now.
        installed = installed_solvers()
        if config.solver not in installed:
            raise SolverNotInstalled(config.solver, installed)
        self.solver = config.solver
        self.gain = gain = config.gain
        self.iterations = config.iterations
        self.damping = config.damping
        lm_damping = config.lm_damping
        tip_cost, dip_cost, posture_cost = config.tip_cost, config.dip_cost, config.posture_cost
        self.coupling = coupling = config.coupling
        self.collision = config.collision
        self.solver_options = dict(config.solver_options)
        if self.solver == "daqp" and config.persistent:
            self.solver_options.setdefault("warm_start", self.daqp_warm_start)
        self.persistent = config.persistent
        model = robot.model
        self.configuration = mink.Configuration(model)
        frame = self.point_frame
        self.tip_tasks = [FingertipTask(robot, f, cost=tip_cost, gain=gain,
                                        lm_damping=lm_damping, frame=frame) for f in FINGERS]
        self.dip_tasks = ([DipTask(robot, f, cost=dip_cost, gain=gain, lm_damping=lm_damping,
                                   frame=frame) for f in FINGERS] if dip_cost > 0 else [])
        self.point_tasks: list[KeypointPositionTask] = self.tip_tasks + self.dip_tasks
        self._points = np.array([task.keypoint for task in self.point_tasks], dtype=int)
        # The frame of the point targets when it is fixed (world): the palm at home.
        self._anchor = robot.home_hand_pose() if frame == "world" else None
        self.palm_task = PalmPoseTask(robot, position_cost=config.palm_position_cost,
                                      orientation_cost=config.palm_orientation_cost, gain=gain,
                                      lm_damping=lm_damping)
        self.posture_task = mink.PostureTask(model, cost=posture_cost, gain=gain,
                                             lm_damping=lm_damping)
        self.posture_task.set_target(robot.initial_q())
        self._use_posture = posture_cost > 0
        law = (list(config.coupling_law) if isinstance(config.coupling_law, tuple)
               else config.coupling_law)
        self.coupling_task = (TendonCouplingTask(robot, law=law, cost=config.coupling_cost,
                                                 gain=gain if coupling == "soft" else 1.0)
                              if coupling else None)
        self.limits: list[Any] = [mink.ConfigurationLimit(model, gain=config.limit_gain)]
        if config.max_velocity is not None:
            try:
                velocity = np.broadcast_to(np.asarray(config.max_velocity, dtype=float),
                                           (model.nv,))
            except ValueError:
                raise InvalidParameter(
                    f"{{option}} must be one speed or {model.nv} (one per dof of "
                    f"{robot.name}) [rad/s], got {len(config.max_velocity)}.",
                    parameter="max_velocity") from None
            self.limits.append(mink.VelocityLimit(model, {
                robot.joint_names[i]: float(v) for i, v in enumerate(velocity)}))
        if self.collision:
            from ..limits import FingerCollisionLimit

            self.limits.append(FingerCollisionLimit(robot))
        self._solvers: dict[bool, Any] = {}
        self._target_rows = np.zeros((len(self.point_tasks), 3))
        self.last_solve_time = 0.0
        self.last_status = ""

    @property
    def tracked_points(self) -> tuple[int, ...]:
        """Keypoints driven by the point tasks: fingertips, then DIPs when they have a cost."""
        return tuple(int(p) for p in self._points)

    @property
    def max_velocity(self) -> np.ndarray | None:
        """The joint speed bound [rad/s] per dof, or None (read from the speed limit)."""
        for limit in self.limits:
            if isinstance(limit, mink.VelocityLimit):
                bound = np.full(self.robot.model.nv, np.inf)
                bound[limit.indices] = limit.limit
                return bound
        return None

    def target_frame(self, data: Any) -> tuple[np.ndarray, np.ndarray]:
        if self._anchor is None:
            return super().target_frame(data)
        return self._anchor[0].copy(), self._anchor[1].copy()

    # --- the problem as task objects ----------------------------------------------------
    def task_levels(self, palm: bool) -> list[list[Any]]:
        """The tasks by priority: tips (+ palm, + soft coupling), DIPs, posture."""
        first: list[Any] = list(self.tip_tasks)
        if palm:
            first.append(self.palm_task)
        if self.coupling == "soft":
            first.append(self.coupling_task)
        levels = [first]
        if self.dip_tasks:
            levels.append(list(self.dip_tasks))
        if self._use_posture:
            levels.append([self.posture_task])
        return levels

    def tasks(self, palm: bool) -> list[Any]:
        """All tasks in one list, points first (mink's order for the same QP)."""
        tasks: list[Any] = list(self.point_tasks)
        if palm:
            tasks.append(self.palm_task)
        if self._use_posture:
            tasks.append(self.posture_task)
        if self.coupling == "soft":
            tasks.append(self.coupling_task)
        return tasks

    def constraints(self) -> list[Any]:
        """Hard tasks: the coupling when ``coupling="hard"``."""
        return [self.coupling_task] if self.coupling == "hard" else []

    def set_points(self, points: np.ndarray) -> None:
        """Write the tracked points (P, 3), hand frame, into the point tasks (no check)."""
        if self._anchor is not None:
            points = self._anchor[0] + points @ self._anchor[1].T
        KeypointPositionTask.set_targets(self.point_tasks, points)

    def set_task_targets(self, targets: Targets) -> None:
        """Write ``targets`` into the task objects (the hot path: no second check)."""
        self.set_points(self._tracked_targets(targets))
        if targets.has_palm_pose:
            self.palm_task.set_target(targets.palm_position, targets.palm_rotation,
                                      check=False)

    def mink_problem(self, targets: Targets) -> tuple[list, list, list]:
        """The (tasks, limits, constraints) that make ``mink.solve_ik`` solve this QP.

        Example:
            >>> from qpretarget.control import make_controller
            >>> from qpretarget.models import load_model
            >>> from qpretarget.targets import Targets
            >>> robot = load_model("shadow_hand")
            >>> controller = make_controller("qp-weighted", robot)
            >>> tasks, limits, constraints = controller.mink_problem(
            ...     Targets(robot.hand_frame_keypoints()))
            >>> len(tasks), len(limits), constraints
            (11, 1, [])
        """
        self.set_task_targets(targets)
        return self.tasks(targets.has_palm_pose), list(self.limits), self.constraints()

    # --- the loop ------------------------------------------------------------------------
    def solver_for(self, palm: bool) -> Any:
        """The solver object of the problem with (or without) the palm task, made once."""
        built = self._solvers.get(palm)
        if built is None:
            built = self._solvers[palm] = self.build_solver(palm)
        built.damping = self.damping
        return built

    def build_solver(self, palm: bool) -> Any:
        """A solver object for the problem with or without the palm task (subclasses)."""
        raise NotImplementedError

    def solve_iteration(self, solver: Any, dt: float) -> np.ndarray:
        """One QP iteration at the configuration: the safe step (subclasses)."""
        raise NotImplementedError

    def reset(self, q: np.ndarray) -> None:
        for built in self._solvers.values():
            built.reset()

    def _tracked_targets(self, targets: Targets) -> np.ndarray:
        """The tracked points (P, 3) of ``targets`` (a new array; a flat take is fastest)."""
        flat = self.__dict__.get("_flat_points")
        if flat is None:
            flat = self._flat_points = (self._points[:, None] * 3 + np.arange(3)).ravel()
        return targets.hand_points.take(flat).reshape(-1, 3)

    def _targets_finite(self, targets: Targets) -> bool:
        # A sum is non-finite exactly when an entry is NaN or infinite (hot path: one pass).
        rows = self._tracked_targets(targets)
        self._target_rows[:] = rows
        total = float(rows.sum())
        if targets.has_palm_pose:
            total += float(targets.palm_position.sum()) + float(targets.palm_rotation.sum())
        return math.isfinite(total)

    def update_configuration(self, q: np.ndarray) -> None:
        """Kinematics at ``q``: what ``mink.Configuration.update`` does, minus its checks."""
        model, data = self.robot.model, self.configuration.data
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        if self.robot.has_equalities:
            mujoco.mj_makeConstraint(model, data)

    def step(self, q: np.ndarray, targets: Targets, dt: float) -> np.ndarray:
        """Return the next configuration after :attr:`iterations` QP iterations."""
        points = self._tracked_targets(targets)
        palm = targets.palm_position is not None
        # One test for the common case, a float q of the right shape, a good dt and finite
        # targets (a NaN or infinity makes the sum of squares fail the comparison);
        # anything else takes the checks that say what is wrong.
        fast = (type(q) is np.ndarray and q.dtype == np.float64
                and q.shape == self.robot.lower.shape and 0.0 < dt < math.inf)
        if fast:
            flat = points.reshape(-1)
            total = q.dot(q) + flat.dot(flat)
            if palm:
                position, rotation = targets.palm_position, targets.palm_rotation.reshape(-1)
                total += position.dot(position) + rotation.dot(rotation)
            fast = total < math.inf
        if fast:
            self.stats.steps += 1
        else:
            q = self.check_step_inputs(q, dt)
            self.stats.steps += 1
            if not self._targets_finite(targets):
                self.stats.skipped_steps += 1
                return self.clamp(q.copy())
            points = self._target_rows
        self.set_points(points)
        if palm:
            self.palm_task.set_target(targets.palm_position, targets.palm_rotation,
                                      check=False)
        solver = self.solver_for(palm)
        current = q
        for _ in range(self.iterations):
            self.update_configuration(current)
            # Hinge and slide joints only (models.py): q and Δq add directly.
            current = current + self.solve_iteration(solver, dt)
        # Each Δq lies inside the box bounds, and the box inside the limits, so only
        # rounding can remain to clip: no count (projections are counted by the policy).
        return clip(current, self.robot.lower, self.robot.upper, out=current)

    def status(self) -> str:
        """Per task: error with units and priority level, and the last solve (PlaCo-style).

        Example:
            >>> from qpretarget.control import make_controller
            >>> from qpretarget.models import load_model
            >>> from qpretarget.targets import Targets
            >>> robot = load_model("shadow_hand")
            >>> controller = make_controller("qp-weighted", robot)
            >>> _ = controller.step(robot.initial_q(), Targets(robot.hand_frame_keypoints()),
            ...                     0.01)
            >>> print(controller.status().splitlines()[1])
              level 1  thumb_tip       0.000 mm   cost 1
        """
        lines = [f"{self.name} with {self.solver}: last solve {self.last_solve_time * 1e6:.0f} "
                 f"us ({self.last_status})"]
        configuration = self.configuration
        for level, tasks in enumerate([self.tip_tasks, self.dip_tasks], start=1):
            for task in tasks:
                if np.isnan(task._record[0]):
                    continue  # no target yet, so no error
                error = np.linalg.norm(task.compute_error(configuration)) * 1e3
                lines.append(f"  level {level}  {KEYPOINT_NAMES[task.keypoint]:12s} "
                             f"{error:8.3f} mm   cost {task.cost[0]:g}")
        return "\n".join(lines)
