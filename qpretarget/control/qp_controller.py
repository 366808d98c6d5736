r"""What the QP controllers share: their settings, tasks and limits, targets into the tasks,
the loop.

A QP controller owns mink task objects (fingertips, DIPs, the palm pose when the targets
have one, posture, the optional J1/J2 coupling, and any tasks of yours) and limits (joint
limits, optional speed limits and finger collision, and any limits of yours). Each control
step writes the targets into the tasks and runs :attr:`~QPConfig.iterations` solves of
:mod:`qpretarget.solvers` on them, through the safety policy of
:mod:`qpretarget.control.safety`. The tasks are the only copy of their parameters: change a
cost, gain or damping on ``controller.tip_tasks[0]`` and the next step uses it.
``controller.tasks`` and ``controller.limits`` are the live lists of the QP: add, remove or
replace one between steps and the next step solves the changed problem.
:meth:`QPController.mink_problem` hands the same objects to ``mink.solve_ik``.

Example:
    >>> import mink
    >>> from qpretarget.control import make_controller
    >>> from qpretarget.models import load_model
    >>> robot = load_model("shadow_hand")
    >>> cost = np.zeros(robot.model.nv); cost[robot.arm_dofs] = 1.0  # the wrist's joints
    >>> wrist = mink.PostureTask(robot.model, cost=cost)
    >>> wrist.set_target(robot.initial_q())
    >>> controller = make_controller("qp-weighted", robot, extra_tasks=[wrist])
    >>> controller.tasks[-1] is wrist
    True
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import mink
import mujoco
import numpy as np

from ..exceptions import InvalidParameter, SolverNotInstalled
from ..keypoints import KEYPOINT_NAMES
from ..models import RobotModel
from ..settings import (
    Check,
    Choice,
    Config,
    Data,
    Flag,
    Integer,
    Number,
    Text,
    check_failure,
    setting,
)
from ..solvers.backend import clip
from ..solvers.registry import check_backend_options, installed_solvers
from ..targets import Targets
from ..tasks import DipTask, FingertipTask, PalmPoseTask, TendonCouplingTask
from ..tasks.coupling_law import (
    CouplingLaw,
    JointEqualityLaws,
    LinearCouplingLaw,
    PolynomialCouplingLaw,
)
from ..tasks.keypoint_position_task import KeypointPositionTask
from .base import Controller
from .safety import step_from
from .task_list import Revision, TaskList, is_single

__all__ = ["COUPLINGS", "POINT_FRAMES", "QPConfig", "QPController", "coupling_law_from_dict",
           "coupling_law_to_dict"]

#: Accepted values of ``point_frame`` (see :class:`QPConfig`).
POINT_FRAMES = ("hand", "world")

#: Accepted values of ``coupling`` (None: no coupling).
COUPLINGS = (None, "hard", "soft")


class Velocity(Check):
    """None, one positive speed, or one per dof (a tuple) [rad/s]."""

    def __call__(self, name: str, value: Any) -> float | tuple[float, ...] | None:
        if value is None:
            return None
        positive = Number(0.0, low_open=True, unit="rad/s",
                           hint="a joint speed bound, or null for none")
        if isinstance(value, numbers.Real) or (isinstance(value, np.ndarray)
                                                and value.ndim == 0):
            return positive(name, value.item() if isinstance(value, np.ndarray) else value)
        if isinstance(value, (str, Mapping)) or not isinstance(value, (Sequence, np.ndarray)):
            raise check_failure(name, "null, a positive number or a list of them [rad/s]", value)
        return tuple(float(positive(name, v.item() if isinstance(v, np.generic) else v) or 0.0)
                     for v in np.asarray(value, dtype=object).ravel())

    def data(self, name: str, value: Any) -> Any:
        return list(value) if isinstance(value, tuple) else value



def equality_task(robot: RobotModel) -> mink.Task | None:
    """The hard task of a model's equality constraints, or None for a model without any.

    Joint equalities alone (URDF mimic joints, MJCF ``<equality><joint>``, each with a
    leader) are stated from ``q`` by a :class:`~qpretarget.tasks.TendonCouplingTask` with
    their own laws (:class:`~qpretarget.tasks.JointEqualityLaws`): the rows of
    mink's ``EqualityConstraintTask`` without reading MuJoCo's constraint arrays, which
    cost a dense copy of the constraint Jacobian and a mask at every solve. Any other
    equality (connect, weld, tendon) keeps mink's task.

    Example:
        >>> from qpretarget.models import load_model
        >>> equality_task(load_model("shadow_hand")) is None
        True
    """
    if not robot.has_equalities:
        return None
    model = robot.model
    couplings = robot.joint_couplings
    active = int(np.count_nonzero(model.eq_active0))
    qpos_joint = {int(model.jnt_qposadr[j]): j for j in range(model.njnt)}
    pairs = [(_joint_name(model, qpos_joint[c.follower]),
              _joint_name(model, qpos_joint[c.leader])) for c in couplings
             if c.leader is not None]
    if len(pairs) != len(couplings) or len(couplings) != active or any(
            not name for pair in pairs for name in pair):
        return mink.EqualityConstraintTask(model, cost=1.0, gain=1.0)
    return TendonCouplingTask(robot, pairs=pairs, law=JointEqualityLaws(couplings), cost=1.0,
                              gain=1.0)


def _joint_name(model: mujoco.MjModel, joint: int) -> str:
    """A joint's name ("" when it has none)."""
    return mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, joint) or ""


def coupling_law_to_dict(law: CouplingLaw) -> dict[str, Any]:
    """A coupling law as data: ``{"kind": "linear", "ratio": r, "offset": c}`` or
    ``{"kind": "polynomial", "coefficients": [c0, c1, ...]}``.

    Raises:
        InvalidParameter: For a law of another class, which has no data form.

    Example:
        >>> coupling_law_to_dict(LinearCouplingLaw(ratio=0.5))
        {'kind': 'linear', 'ratio': 0.5, 'offset': 0.0}
    """
    if type(law) is LinearCouplingLaw:
        return {"kind": "linear", "ratio": float(law.ratio), "offset": float(law.offset)}
    if type(law) is PolynomialCouplingLaw:
        return {"kind": "polynomial", "coefficients": [float(c) for c in law.coefficients]}
    raise InvalidParameter(
        f"{{option}} is a {type(law).__name__}, which has no data form; write it as a "
        "LinearCouplingLaw or PolynomialCouplingLaw to save or load the configuration.",
        parameter="coupling_law")


def coupling_law_from_dict(data: Mapping[str, Any]) -> CouplingLaw:
    """The coupling law of :func:`coupling_law_to_dict`'s form.

    Example:
        >>> coupling_law_from_dict({"kind": "polynomial", "coefficients": [0, 0.2, 0.5]})
        PolynomialCouplingLaw(coefficients=(0.0, 0.2, 0.5))
    """
    kinds = {"linear": (LinearCouplingLaw, ("ratio", "offset")),
             "polynomial": (PolynomialCouplingLaw, ("coefficients",))}
    kind = data.get("kind")
    if kind not in kinds:
        raise InvalidParameter(
            f"{{option}} needs \"kind\": one of {', '.join(map(repr, kinds))}, got {kind!r}.",
            parameter="coupling_law")
    cls, keys = kinds[kind]
    unknown = sorted(set(data) - {"kind", *keys})
    if unknown:
        raise InvalidParameter(
            f"{{option}} of kind {kind!r} takes {', '.join(keys)}, not {', '.join(unknown)}.",
            parameter="coupling_law")
    try:
        return cls(**{key: data[key] for key in keys if key in data})
    except (TypeError, ValueError) as error:
        raise InvalidParameter(f"{{option}}: {error}", parameter="coupling_law") from None


class CouplingLawSetting(Check):
    """None (J1 = J2), a law object, its data form, or a list of them (one per pair)."""

    def __call__(self, name: str, value: Any) -> Any:
        if value is None or isinstance(value, CouplingLaw):
            return value
        if isinstance(value, Mapping):
            return coupling_law_from_dict(value)
        if isinstance(value, Sequence) and not isinstance(value, str) and value:
            return tuple(self(name, item) for item in value)
        raise check_failure(name, "null, a CouplingLaw or {\"kind\": \"linear\" | "
                            "\"polynomial\", ...} (or a list of them, one per finger)", value)

    def data(self, name: str, value: Any) -> Any:
        if value is None:
            return None
        if isinstance(value, tuple):
            return [coupling_law_to_dict(law) for law in value]
        return coupling_law_to_dict(value)



#: The most QP iterations a control step may run: 1000 solves take about 0.1 s on the
#: Shadow hand, already ten control periods at 100 Hz; more would only make a step hang.
MAX_ITERATIONS = 1000

_FRACTION_HINT = "the fraction of the task error each QP iteration removes; 1 removes it all"


@dataclass(frozen=True)
class QPConfig(Config):
    r"""Every setting of a QP controller (``qp-weighted``, ``mink-ik``), with its default.

    :class:`QPController` is built from it (``make_controller(name, robot, config,
    **settings)``), and each setting is also an attribute of the controller.

    Attributes:
        solver: A name in ``qpsolvers.available_solvers`` or a registered back-end
            (``daqp``, ``osqp``, ``proxqp``, ``quadprog``, ...).
        gain: Task gain :math:`\alpha \in (0, 1]`: the fraction of the error each
            iteration removes (1 = dead-beat, mink's default).
        iterations: QP iterations (re-linearisations) per control step, in [1,
            :data:`MAX_ITERATIONS`] (1000). It may be
            assigned on a built controller (``controller.iterations = 3``).
        tip_cost: Fingertip task cost, > 0 [cost]/[m].
        dip_cost: DIP task cost, >= 0 [cost]/[m] (0 leaves the DIPs out).
        posture_cost: Posture regularisation toward the initial configuration, >= 0
            [cost]/[rad]. The default 1e-3 resolves the null space (0 let the thumb wander:
            2.4 mm tip error on the real landmarks) at the price of pulling qp-weighted's
            DIPs off reachable targets by up to a few mm (tips stay under 0.1 mm); use
            qp-hierarchy, or a lower posture cost, when the DIPs matter.
        palm_position_cost: The arm's palm position task, >= 0 [cost]/[m], used when the
            targets carry a palm pose.
        palm_orientation_cost: Its orientation, >= 0 [cost]/[rad].
        lm_damping: Levenberg-Marquardt damping of every task (mink's ``lm_damping``),
            >= 0: each task adds lm_damping times its squared weighted error to :math:`H`'s
            diagonal, so far targets get short, well-linearised steps and met ones none.
            The default 1e-2 stops the first step from the home pose overshooting (on
            the real landmarks, first frame, one iteration: 6.8 mm instead of 83 mm with
            the wrist in the world frame) and lowers the tip error at one iteration per
            frame from 0.79 to 0.57 mm; at five it is 0.284 mm either way.
        damping: Tikhonov damping :math:`\mu` added to :math:`H`'s diagonal (mink's
            ``damping``), >= 0 [cost]/[rad]^2. It penalises the step, not the distance to a
            target, so converged solutions are unchanged. The default 3e-6 (a 1 rad step
            costs as much as a 1.7 mm tip error) keeps nearly singular fingers from taking
            steps the joint limits then cut short; chosen by a sweep on the real landmarks
            (Menagerie hand, point frame world, alpha 0.2, 5 iterations per frame, no LM
            damping): tip error 0.34 mm at mink's 1e-12, 0.29 at 1e-6 to 5e-6, 0.42 at
            1e-7. It may be assigned on a built controller.
        limit_gain: :math:`\gamma \in (0, 1]` of the joint-limit bounds (mink's
            ``ConfigurationLimit`` gain): the fraction of the distance to a limit a step
            may cover.
        max_velocity: Joint speed bound [rad/s]: None, one number, or one per dof (a
            ``mink.VelocityLimit``).
        coupling: None, ``"hard"`` (equality constraints) or ``"soft"`` (a task): the
            J1/J2 coupling read from the model's fixed tendons.
        coupling_law: None (J1 = J2), a :class:`~qpretarget.tasks.CouplingLaw`, or as data
            ``{"kind": "linear", "ratio": r, "offset": c}`` /
            ``{"kind": "polynomial", "coefficients": [c0, c1, ...]}`` (a list of them: one
            per coupled pair).
        coupling_cost: Cost of the soft coupling task, > 0 [cost]/[rad].
        collision: Finger-to-finger collision avoidance
            (:class:`~qpretarget.limits.FingerCollisionLimit`).
        solver_options: Settings passed to the solver (JSON data).
        persistent: Keep solver workspaces between steps and warm-start them (DAQP, OSQP,
            ProxQP, quadprog); False goes through ``qpsolvers.solve_problem``.
        point_frame: Where the hand-frame point targets are anchored. ``"hand"``
            (default): the palm where it is, so only finger joints move a finger point, as
            in the paper. ``"world"``: the palm's home pose
            (:meth:`~qpretarget.models.RobotModel.home_hand_pose`), fixed to the base, so
            the wrist joints also move the fingertips toward their targets, as a plain mink
            pipeline with world-frame targets does; only for a hand without an arm (with an
            arm, the palm task places the palm: the controller checks it against its
            robot). It trades the knuckles for the tips: on the real landmarks (Menagerie
            hand, 5 iterations per frame) tips 0.28 against 0.66 mm, all finger points 3.8
            against 2.3 mm, since the turned wrist carries the MCPs and PIPs, which no task
            holds, off their targets. Errors are then measured in that frame
            (:meth:`~qpretarget.control.Controller.reached_points`). A floating hand
            (:attr:`~qpretarget.models.RobotModel.floating_base`) always tracks in the
            world: its base's six joints are solved with the fingers.

    Example:
        >>> config = QPConfig(solver="quadprog", coupling="hard",
        ...                   coupling_law={"kind": "linear", "ratio": 0.5, "offset": 0.0})
        >>> config.coupling_law
        LinearCouplingLaw(ratio=0.5, offset=0.0)
        >>> QPConfig.from_dict(config.to_dict()) == config
        True
    """

    solver: str = setting("daqp", Text("a name in qpsolvers.available_solvers, e.g. daqp"))
    gain: float = setting(1.0, Number(0.0, 1.0, low_open=True, hint=_FRACTION_HINT))
    iterations: int = setting(1, Integer(1, "QP iterations per control step",
                                         maximum=MAX_ITERATIONS))
    tip_cost: float = setting(1.0, Number(0.0, low_open=True, unit="cost/m"))
    dip_cost: float = setting(0.1, Number(0.0, unit="cost/m", hint="0 leaves the DIPs out"))
    posture_cost: float = setting(1e-3, Number(0.0, unit="cost/rad",
                                                 hint="0 leaves posture out"))
    palm_position_cost: float = setting(1.0, Number(0.0, unit="cost/m"))
    palm_orientation_cost: float = setting(0.5, Number(0.0, unit="cost/rad"))
    lm_damping: float = setting(1e-2, Number(0.0))
    damping: float = setting(3e-6, Number(0.0, unit="cost/rad^2"))
    limit_gain: float = setting(0.95, Number(0.0, 1.0, low_open=True,
                                               hint="the fraction of the distance to a "
                                               "joint limit a step may cover"))
    max_velocity: float | tuple[float, ...] | None = setting(None, Velocity())
    coupling: str | None = setting(None, Choice(COUPLINGS, "the J1/J2 coupling from the "
                                                  "model's fixed tendons, or null for none"))
    coupling_law: Any = setting(None, CouplingLawSetting())
    coupling_cost: float = setting(1.0, Number(0.0, low_open=True, unit="cost/rad"))
    collision: bool = setting(False, Flag())
    solver_options: dict[str, Any] = setting(check=Data(), factory=dict)
    persistent: bool = setting(True, Flag())
    point_frame: str = setting("hand", Choice(POINT_FRAMES, "world is for a hand "
                                                "without an arm"))



def _resolve_point_frame(robot: RobotModel, point_frame: str) -> str:
    """The point frame, checked against the robot (the values are checked by QPConfig).

    A floating hand tracks its points in the world: its base's six joints are unknowns of
    the same QP, as dex-retargeting solves its dummy free joint with the fingers."""
    if robot.floating_base:
        return "world"
    if point_frame == "world" and robot.has_arm:
        raise InvalidParameter(
            f"{{option}}='world' is for a hand without an arm; {robot.name} has an arm, whose "
            "palm task places the palm. Use {option}='hand'.", parameter="point_frame")
    return point_frame


class QPController(Controller):
    """Shared machinery of the QP controllers: tasks, limits, targets, iterations, safety.

    Args:
        robot: The robot model.
        config: Its settings: a :class:`QPConfig` (a
            :class:`~qpretarget.control.hierarchy.HierarchyConfig` for ``qp-hierarchy``),
            its dict, a JSON file's path, or None for the defaults.
        extra_tasks: Tasks of yours, any ``mink.Task`` (ours or a user's), solved with the
            controller's own: ``qp-weighted`` adds each to its one QP with the task's own
            cost; ``qp-hierarchy`` also takes ``(level, task)`` pairs or a mapping
            ``{level: [tasks]}`` (level 0 is the top, with the fingertips; see
            :class:`~qpretarget.control.hierarchy.HierarchicalQP`).
        extra_limits: Limits of yours, any ``mink.Limit``, hard at every solve.
        **settings: Single settings that override ``config``'s: the fields of
            :class:`QPConfig`, whose docstring says what each does and why its default is
            what it is.

    Raises:
        InvalidParameter: For a value out of range (``error.parameter`` names it), an
            unknown setting, ``point_frame="world"`` on a robot with an arm, or something
            in ``extra_tasks`` / ``extra_limits`` that is not a mink task / limit.

    Attributes:
        config: The :class:`QPConfig` it was built with.
        tasks: The live list of the QP's tasks: the built-in ones (tips, DIPs, palm,
            posture, a soft coupling; the palm task is solved only when the targets carry a
            palm pose), then yours. Change it between steps and the next step uses it.
        limits: The live list of the limits of every solve (joint limits first).
        constraints: The live list of hard tasks, :math:`J \\Delta q = -\\alpha e` (the
            hard coupling).
        tip_tasks / dip_tasks: The point tasks (:class:`~qpretarget.tasks.FingertipTask`,
            :class:`~qpretarget.tasks.DipTask`), in finger order.
        palm_task: The palm pose task, used when the targets carry a palm pose.
        posture_task: ``mink.PostureTask`` toward the initial configuration (in
            :attr:`tasks` when ``posture_cost > 0``).
        coupling_task: The :class:`~qpretarget.tasks.TendonCouplingTask`, or None.
        configuration: The ``mink.Configuration`` the tasks read.

    Example:
        >>> import mink
        >>> from qpretarget.control import make_controller
        >>> from qpretarget.models import load_model
        >>> from qpretarget.targets import Targets
        >>> robot = load_model("shadow_hand")
        >>> controller = make_controller("qp-weighted", robot, iterations=2)
        >>> q = controller.step(robot.initial_q(), Targets(robot.hand_frame_keypoints()), 0.01)
        >>> controller.limits.append(mink.VelocityLimit(robot.model, {"WRJ2": 0.05}))
        >>> q = controller.step(q, Targets(robot.hand_frame_keypoints()), 0.01)  # honoured
    """

    #: Whether DAQP starts from the previous step's active set. Measured on the benchmark's
    #: stream: it saves the hierarchy's equality-constrained levels about a third of their
    #: time, but costs the single weighted QP iterations (2.1 against 1.8 a step).
    daqp_warm_start: bool = True

    config_class: ClassVar[type[Config]] = QPConfig
    config: QPConfig
    live_settings: ClassVar[frozenset[str]] = frozenset({"iterations", "damping"})
    takes_extra_tasks: ClassVar[bool] = True

    def __init__(self, robot: RobotModel, config: Any = None, *, extra_tasks: Any = None,
                 extra_limits: Iterable[Any] | None = None, **settings: Any):
        super().__init__(robot, config, **settings)
        config = self.config
        self.point_frame = _resolve_point_frame(robot, config.point_frame)
        # The solver objects are built at the first step; refuse a missing solver now.
        installed = installed_solvers()
        if config.solver not in installed:
            raise SolverNotInstalled(config.solver, installed)
        #: The options handed to the back-end: the configuration's, and DAQP's warm start.
        self.backend_options = dict(config.solver_options)
        if config.solver == "daqp" and config.persistent:
            self.backend_options.setdefault("warm_start", self.daqp_warm_start)
        if config.solver_options:  # the user's: refused now, not in every solve
            check_backend_options(config.solver, config.persistent, **self.backend_options)
        gain, lm_damping, frame = config.gain, config.lm_damping, self.point_frame
        model = robot.model
        self.configuration = mink.Configuration(model)
        # The robot's driven fingers, and the DIPs its map gives a point.
        self.tip_tasks = [FingertipTask(robot, f, cost=config.tip_cost, gain=gain,
                                        lm_damping=lm_damping, frame=frame)
                          for f in robot.fingers]
        self.dip_tasks = ([DipTask(robot, f, cost=config.dip_cost, gain=gain,
                                   lm_damping=lm_damping, frame=frame)
                           for f in robot.fingers if robot.secondary_point(f) is not None]
                          if config.dip_cost > 0 else [])
        self.point_tasks: list[KeypointPositionTask] = [*self.tip_tasks, *self.dip_tasks]
        self._points = np.array([task.keypoint for task in self.point_tasks], dtype=int)
        # The frame of the point targets when it is fixed (world): the palm at home.
        self._anchor: tuple[np.ndarray, np.ndarray] | None = None
        if frame == "world":
            position, rotation = robot.home_frame_pose()
            self._anchor = (np.ascontiguousarray(position, dtype=float),
                            np.ascontiguousarray(rotation, dtype=float))
        self.palm_task = PalmPoseTask(robot, position_cost=config.palm_position_cost,
                                      orientation_cost=config.palm_orientation_cost, gain=gain,
                                      lm_damping=lm_damping)
        self.posture_task = mink.PostureTask(model, cost=config.posture_cost, gain=gain,
                                             lm_damping=lm_damping)
        self.posture_task.set_target(robot.initial_q())
        law = (list(config.coupling_law) if isinstance(config.coupling_law, tuple)
               else config.coupling_law)
        self.coupling_task = (TendonCouplingTask(robot, law=law, cost=config.coupling_cost,
                                                 gain=gain if config.coupling == "soft"
                                                 else 1.0)
                              if config.coupling else None)
        # The live lists share one revision: any change rebuilds the solvers at the next
        # step. Their order is mink's for the same QP: points, palm, posture, coupling.
        self._revision = Revision()
        self._solvers_revision = 0
        tasks: list[Any] = [*self.point_tasks, self.palm_task]
        if config.posture_cost > 0:
            tasks.append(self.posture_task)
        if config.coupling == "soft":
            tasks.append(self.coupling_task)
        name = self.name or type(self).__name__
        self.tasks = TaskList(tasks, kind="task", revision=self._revision,
                              owner=f"{name}'s tasks")
        hard: list[Any] = [self.coupling_task] if config.coupling == "hard" else []
        #: The model's own equality constraints (MJCF <equality>, URDF mimic joints) as
        #: hard rows at every solve, dead-beat; None for a model without them.
        self.equality_task: mink.Task | None = equality_task(robot)
        if self.equality_task is not None:
            hard.append(self.equality_task)
        # The hard rows (dead-beat, gain 1) keep a linear coupling law to rounding; a
        # curved one (a polycoef beyond the linear term), or a follower without a leader,
        # only to first order: those are put back on their laws after each step.
        self._couplings = tuple(c for c in robot.joint_couplings
                                if c.leader is None or any(c.polycoef[2:]))
        # One call to the compiled kernel serves a step where nothing of it needs Python
        # (_kernel_step says when, step by step).
        self._kernel_steps = not self._couplings
        self._flat_points_intc = np.ascontiguousarray(
            (self._points[:, None] * 3 + np.arange(3)).ravel(), dtype=np.intc)
        self.constraints = TaskList(hard, kind="task", revision=self._revision,
                                    owner=f"{name}'s constraints")
        # Whether a solve reads MuJoCo's constraint rows (mink's EqualityConstraintTask),
        # which the kernel's kinematics leave out: told again whenever the solvers are
        # made (solver_for), read at every step.
        self._has_equalities = self._reads_constraint_rows()
        limits: list[Any] = [mink.ConfigurationLimit(model, gain=config.limit_gain)]
        if config.max_velocity is not None:
            try:
                velocity = np.broadcast_to(np.asarray(config.max_velocity, dtype=float),
                                           (model.nv,))
            except ValueError:
                raise InvalidParameter(
                    f"{{option}} must be one speed or {model.nv} (one per dof of "
                    f"{robot.name}) [rad/s], got {np.size(config.max_velocity)}.",
                    parameter="max_velocity") from None
            limits.append(mink.VelocityLimit(model, {
                robot.joint_names[i]: float(v) for i, v in enumerate(velocity)}))
        if config.collision:
            from ..limits import FingerCollisionLimit

            limits.append(FingerCollisionLimit(robot))
        self.limits = TaskList(limits, kind="limit", revision=self._revision,
                               owner=f"{name}'s limits")
        # The objects themselves, not their ids: a copy of the controller keeps the relation.
        self._built_in = [*tasks, *self.constraints, *limits, self.posture_task]
        for level, task in self._extra_task_entries(extra_tasks):
            self.add_task(task, level)
        if extra_limits is not None:
            if is_single(extra_limits):
                extra_limits = [extra_limits]
            self.limits.extend(extra_limits)
        self._solvers: dict[bool, Any] = {}
        self._target_rows = np.zeros((len(self.point_tasks), 3))
        self.last_solve_time = 0.0
        self.last_status = ""

    # --- your own tasks -------------------------------------------------------------------
    @staticmethod
    def _extra_task_entries(extra_tasks: Any) -> list[tuple[int | None, Any]]:
        """``extra_tasks`` as (level or None, task) pairs."""
        if extra_tasks is None:
            return []
        if isinstance(extra_tasks, Mapping):
            return [(level, task) for level, tasks in extra_tasks.items()
                    for task in ([tasks] if is_single(tasks) else tasks)]
        if is_single(extra_tasks):
            return [(None, extra_tasks)]
        if not isinstance(extra_tasks, Iterable) or isinstance(extra_tasks, str):
            raise InvalidParameter(
                f"extra_tasks takes a list of mink tasks, (level, task) pairs or a mapping "
                f"level -> tasks, not {type(extra_tasks).__name__}.", parameter="extra_tasks")
        entries: list[tuple[int | None, Any]] = []
        for item in extra_tasks:
            if isinstance(item, tuple) and len(item) == 2 and not is_single(item) and \
                    isinstance(item[0], numbers.Real):
                entries.append((item[0], item[1]))  # type: ignore[arg-type]
            else:
                entries.append((None, item))
        return entries

    def user_tasks(self) -> list[Any]:
        """The tasks of :attr:`tasks` that are yours, not the controller's own.

        Example:
            >>> import mink
            >>> from qpretarget.control import make_controller
            >>> from qpretarget.models import load_model
            >>> robot = load_model("shadow_hand")
            >>> posture = mink.PostureTask(robot.model, cost=1e-2)
            >>> make_controller("qp-weighted", robot, extra_tasks=[posture]).user_tasks() == [
            ...     posture]
            True
        """
        built_in = {id(item) for item in self._built_in}
        return [task for task in self.tasks if id(task) not in built_in]

    def user_limits(self) -> list[Any]:
        """The limits of :attr:`limits` that are yours, not the controller's own."""
        built_in = {id(item) for item in self._built_in}
        return [limit for limit in self.limits if id(limit) not in built_in]

    def add_task(self, task: Any, level: int | None = None) -> None:
        """Add a task of yours to the QP from the next step (``level``: see the subclass).

        Example:
            >>> import mink
            >>> from qpretarget.control import make_controller
            >>> from qpretarget.models import load_model
            >>> robot = load_model("shadow_hand")
            >>> controller = make_controller("qp-weighted", robot)
            >>> controller.add_task(mink.PostureTask(robot.model, cost=1e-2))
            >>> len(controller.tasks)
            13
        """
        if level is not None:
            raise InvalidParameter(
                f"{self.name} solves one QP, where a task's cost is its priority: give the "
                f"task without a level (got level {level!r}), or use qp-hierarchy for "
                "levels.", parameter="extra_tasks")
        self.tasks.append(task)

    def remove_task(self, task: Any) -> None:
        """Take a task out of the QP from the next step.

        Raises:
            InvalidParameter: When the task is not among :attr:`tasks`.
        """
        for index, item in enumerate(self.tasks):
            if item is task:
                del self.tasks[index]
                return
        raise InvalidParameter(f"{task!r} is not one of {self.name}'s tasks.",
                               parameter="extra_tasks")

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
    def active_tasks(self, palm: bool) -> list[Any]:
        """The tasks of a solve, in :attr:`tasks`' order: all of them, less the palm task
        when the targets carry no palm pose (``palm`` False)."""
        if palm:
            return list(self.tasks)
        palm_task = self.palm_task
        return [task for task in self.tasks if task is not palm_task]

    def task_levels(self, palm: bool) -> list[list[Any]]:
        """The tasks by priority, top first; one level for a controller without levels."""
        return [self.active_tasks(palm)]

    def set_points(self, points: np.ndarray) -> None:
        """Write the tracked points (P, 3), hand frame, into the point tasks (no check)."""
        if self._anchor is not None:
            points = self._anchor[0] + points @ self._anchor[1].T
        KeypointPositionTask.set_targets(self.point_tasks, points)

    def set_task_targets(self, targets: Targets) -> None:
        """Write ``targets`` into the task objects (the hot path: no second check)."""
        self.set_points(self._tracked_targets(targets))
        position, rotation = targets.palm_position, targets.palm_rotation
        if position is not None and rotation is not None:
            self.palm_task.set_target(position, rotation, check=False)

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
        return (self.active_tasks(targets.has_palm_pose), list(self.limits),
                list(self.constraints))

    # --- the loop ------------------------------------------------------------------------
    def solver_for(self, palm: bool) -> Any:
        """The solver object of the problem with (or without) the palm task, made once and
        again after a change of :attr:`tasks`, :attr:`limits` or :attr:`constraints`."""
        if self._revision.count != self._solvers_revision:
            self._solvers.clear()
            self._solvers_revision = self._revision.count
            self._has_equalities = self._reads_constraint_rows()
        built = self._solvers.get(palm)
        if built is None:
            built = self._solvers[palm] = self.build_solver(palm)
        built.damping = self.config.damping
        return built

    def build_solver(self, palm: bool) -> Any:
        """A solver object for the problem with or without the palm task (subclasses)."""
        raise NotImplementedError

    def solve_iteration(self, solver: Any, dt: float) -> np.ndarray:
        """One QP iteration at the configuration: the safe step (subclasses)."""
        raise NotImplementedError

    def kernel_iteration(self, solver: Any, q: np.ndarray, final: bool = False) -> np.ndarray:
        """One QP iteration from ``q`` through the compiled kernel of ``solver`` (an
        :class:`~qpretarget.solvers.IKSolver` whose plan :attr:`iterates
        <qpretarget.solvers.kernel.StepPlan.iterates>`): what ``update_configuration``,
        ``solve_iteration`` and the addition do, in one call when the step is inside its
        box; any other result takes the safety policy (``step_from``). ``final``: the last
        iteration of a step, clipped to the joint limits as :meth:`step` clips."""
        robot = self.robot
        result, moved = solver.plan.iterate(q, (robot.lower, robot.upper) if final else None)
        self.last_solve_time, self.last_status = result.solve_time, result.status
        if moved is not None:
            self.stats.solver_iterations += result.iterations
            return moved
        moved = q + step_from(result, solver.lower, solver.upper, self.stats, self.config.solver)
        return clip(moved, robot.lower, robot.upper, out=moved) if final else moved

    def _kernel_step(self, q: Any, points: np.ndarray, dt: Any) -> np.ndarray | None:
        """:meth:`step` of one iteration without a palm target in one call to the compiled
        kernel (:meth:`StepPlan.step <qpretarget.solvers.kernel.StepPlan.step>`), or None,
        with nothing changed, where that does not serve (the solver not built yet or to be
        built again, a plan that does not iterate, more iterations, inputs to check)."""
        solver = self._solvers.get(False)
        config = self.config
        if (solver is None or self._revision.count != self._solvers_revision
                or config.iterations != 1):
            return None
        plan = getattr(solver, "plan", None)
        if plan is None or not plan.iterates:
            return None
        solver.damping = config.damping
        robot = self.robot
        try:
            answer = plan.step(q, points, dt, self.point_tasks, self._flat_points_intc,
                               (robot.lower, robot.upper), self._anchor)
        except BaseException:
            self.stats.steps += 1  # as step counts a step that raised
            raise
        if answer is None:
            return None
        self.stats.steps += 1
        result, moved = answer
        self.last_solve_time, self.last_status = result.solve_time, result.status
        if moved is not None:
            self.stats.solver_iterations += result.iterations
            return moved
        moved = q + step_from(result, solver.lower, solver.upper, self.stats, config.solver)
        return clip(moved, robot.lower, robot.upper, out=moved)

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
        position, rotation = targets.palm_position, targets.palm_rotation
        if position is not None and rotation is not None:
            total += float(position.sum()) + float(rotation.sum())
        return math.isfinite(total)

    def _reads_constraint_rows(self) -> bool:
        """Whether a task or constraint is mink's ``EqualityConstraintTask``, which reads
        MuJoCo's constraint rows (``mj_makeConstraint``) of a model with equalities."""
        if not self.robot.has_equalities:
            return False
        return any(isinstance(task, mink.EqualityConstraintTask)
                   for task in [*self.tasks, *self.constraints])

    def update_configuration(self, q: np.ndarray) -> None:
        """Kinematics at ``q``: what ``mink.Configuration.update`` does, minus its checks."""
        model, data = self.robot.model, self.configuration.data
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        if self._has_equalities:
            mujoco.mj_makeConstraint(model, data)

    def step(self, q: np.ndarray, targets: Targets, dt: float) -> np.ndarray:
        """Return the next configuration after :attr:`iterations` QP iterations."""
        if self._kernel_steps and not self._has_equalities and (
                targets.palm_position is None or targets.palm_rotation is None):
            stepped = self._kernel_step(q, targets.hand_points, dt)
            if stepped is not None:
                return stepped
        points = self._tracked_targets(targets)
        position, rotation = targets.palm_position, targets.palm_rotation
        palm = position is not None and rotation is not None
        # One test for the common case, a float q of the right shape, a good dt and finite
        # targets (a NaN or infinity makes the sum of squares fail the comparison);
        # anything else takes the checks that say what is wrong.
        fast = (type(q) is np.ndarray and q.dtype == np.float64
                and q.shape == self.robot.lower.shape and 0.0 < dt < math.inf)
        if fast:
            flat = points.reshape(-1)
            total = q.dot(q) + flat.dot(flat)
            if position is not None and rotation is not None:
                flat_rotation = rotation.reshape(-1)
                total += position.dot(position) + flat_rotation.dot(flat_rotation)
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
        if position is not None and rotation is not None:
            self.palm_task.set_target(position, rotation, check=False)
        solver = self.solver_for(palm)
        current = q
        # The compiled step kernel where it serves the solver (qpretarget.solvers.kernel):
        # each iteration one call, the same steps.
        plan = getattr(solver, "plan", None)
        if plan is not None and plan.iterates and not self._has_equalities:
            if self.config.iterations == 1 and not self._couplings:
                return self.kernel_iteration(solver, q, final=True)
            for _ in range(self.config.iterations):
                current = self.kernel_iteration(solver, current)
        else:
            # A plan that serves but not in one call (Python rows, say) still takes the
            # kernel's kinematics: what update_configuration does, less the constraint rows
            # a model with equalities needs.
            kinematics = (plan.kinematics if plan is not None and plan.serves
                          and not self._has_equalities else self.update_configuration)
            for _ in range(self.config.iterations):
                kinematics(current)
                # Hinge and slide joints only (models.py): q and Δq add directly.
                current = current + self.solve_iteration(solver, dt)
        if self._couplings:
            # A curved law is met exactly by putting each follower back on it.
            self.robot.put_on_couplings(current)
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
        lines = [f"{self.name} with {self.config.solver}: last solve "
                 f"{self.last_solve_time * 1e6:.0f} us ({self.last_status})"]
        configuration = self.configuration
        point_levels: list[list[KeypointPositionTask]] = [list(self.tip_tasks),
                                                          list(self.dip_tasks)]
        for level, tasks in enumerate(point_levels, start=1):
            for task in tasks:
                if np.isnan(task._record[0]):
                    continue  # no target yet, so no error
                error = np.linalg.norm(task.compute_error(configuration)) * 1e3
                lines.append(f"  level {level}  {KEYPOINT_NAMES[task.keypoint]:12s} "
                             f"{error:8.3f} mm   cost {task.cost[0]:g}")
        return "\n".join(lines)
