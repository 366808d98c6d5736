"""The controller interface shared by the CLIK baseline and the QP controllers, and its registry.

Example:
    >>> from qpretarget.control.base import CONTROLLERS
    >>> {"clik-single", "clik-augmented", "clik-prioritized"} <= set(CONTROLLERS)
    True
"""

from __future__ import annotations

import abc
import inspect
import math
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar, TypeVar

import numpy as np

from ..exceptions import InvalidParameter, UnknownController
from ..models import RobotModel
from ..settings import Config
from ..targets import Targets

__all__ = ["CLAMP_COUNT_TOLERANCE", "CONTROLLERS", "Controller", "ControllerStats", "Setting",
           "controller_config_class", "controller_parameters", "make_controller",
           "register_controller"]

#: Registered controllers by name. The CLIK baseline registers ``clik-single``,
#: ``clik-augmented`` and ``clik-prioritized``; the QP controllers ``qp-weighted`` and
#: ``qp-hierarchy``.
CONTROLLERS: dict[str, type[Controller]] = {}

ControllerType = TypeVar("ControllerType", bound="type[Controller]")

#: Excursions past a limit up to this size are clamped but not counted [rad or m]: they are
#: rounding-level pushes of a joint that already sits on its limit (the joint-limit
#: weighting makes its velocity tiny, but not exactly zero).
CLAMP_COUNT_TOLERANCE = 1e-9


@dataclass
class ControllerStats:
    """Counters of what a controller did since construction.

    Attributes:
        steps: Control steps taken.
        clamped_steps: Steps whose raw result left the limits by more than
            :data:`CLAMP_COUNT_TOLERANCE` and was clamped.
        clamped_joints: Joint entries so clamped, summed over steps.
        skipped_steps: Steps that held the configuration because the targets (or the step
            computed from them) were not finite.
        gain_clipped_steps: CLIK steps whose gain was clipped to 1 / dt.
        failed_solves: QP solves that failed; the step (or the level below the first of a
            hierarchy) kept what it had.
        projected_solves: QP solutions outside their box bounds by more than rounding,
            projected onto them.
        solver_iterations: Solver iterations, summed (0 where a solver does not say).
        basis_retries: Hierarchy levels solved again on a basis of the kept rows.

    Example:
        >>> ControllerStats(steps=3).as_dict()["steps"]
        3
    """

    steps: int = 0
    clamped_steps: int = 0
    clamped_joints: int = 0
    skipped_steps: int = 0
    gain_clipped_steps: int = 0
    failed_solves: int = 0
    projected_solves: int = 0
    solver_iterations: int = 0
    basis_retries: int = 0

    def as_dict(self) -> dict[str, int]:
        """The counters by name (for JSON and results files)."""
        return asdict(self)


class Setting:
    """A controller's attribute that is a setting of its configuration (``controller.gain``
    reads ``controller.config.gain``), so that a setting has one home.

    Assigning it is allowed for the settings the controller reads at every step (its
    class's :attr:`~Controller.live_settings`): the value is checked as the configuration
    checks it and the configuration is replaced. Any other setting shapes what the
    controller builds (its tasks, solvers, limits) and is refused with what to do instead.

    Example:
        >>> from qpretarget.models import load_model
        >>> controller = make_controller("clik-single", load_model("shadow_hand"))
        >>> controller.gain = 5.0
        >>> controller.config.gain
        5.0
        >>> controller.gain = float("nan")
        Traceback (most recent call last):
        ...
        qpretarget.exceptions.InvalidParameter: gain must be > 0 [1/s], got nan.
    """

    def __init__(self, name: str):
        self.name = name

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, controller: Any, owner: type | None = None) -> Any:
        if controller is None:
            return self
        return getattr(controller.config, self.name)

    def __set__(self, controller: Any, value: Any) -> None:
        if self.name not in type(controller).live_settings:
            raise InvalidParameter(
                f"{controller.name}'s {self.name} shapes what the controller builds, so it "
                f"is fixed once it is built; make a new one (make_controller(..., "
                f"{self.name}=...), or CLI --config with \"controller_config\": "
                f"{{\"{self.name}\": ...}}).", parameter=self.name)
        controller.config = controller.config.replace(**{self.name: value})


class Controller(abc.ABC):
    """A control law that moves the robot toward the current targets, one step at a time.

    A step takes the current configuration, the targets and the time step and returns the
    *next* configuration (the joint command): finite and within
    ``[robot.lower, robot.upper]``. Subclasses set :attr:`name`, implement :meth:`step`
    and register with :func:`register_controller`.

    A controller whose parameters are data declares their
    :class:`~qpretarget.settings.Config` subclass as :attr:`config_class`; it is built as
    ``Controller(robot, config, **settings)`` (a configuration, its dict or JSON file, or
    None for the defaults, then single settings that override it, checked against the
    configuration's fields) and reads its values from :attr:`config`. Each setting is an
    attribute too (:class:`Setting`): the defaults, checks and documentation of a setting
    are written once, in the configuration class.

    Controllers that solve a QP take the user's own mink tasks and limits
    (``extra_tasks=``, ``extra_limits=``; :attr:`takes_extra_tasks`); the others refuse
    them, saying which controllers take them.

    Attributes:
        name: The registry name, e.g. ``"clik-prioritized"``.
        robot: The robot model the controller drives.
        stats: Counters of what happened since construction (:class:`ControllerStats`).
        config: Its configuration (None for a controller without a :attr:`config_class`).
            Tasks edited afterwards are not written back into it.

    Example:
        >>> from qpretarget.models import load_model
        >>> controller = make_controller("clik-single", load_model("shadow_hand"))
        >>> controller.stats.steps, controller.tracked_points
        (0, (4, 8, 12, 16, 20))
    """

    name: ClassVar[str] = ""
    #: The configuration class of the parameters (None: the constructor's own arguments).
    config_class: ClassVar[type[Config] | None] = None
    #: The settings that may be assigned after construction (see :class:`Setting`).
    live_settings: ClassVar[frozenset[str]] = frozenset()
    #: Whether the controller takes ``extra_tasks`` and ``extra_limits``.
    takes_extra_tasks: ClassVar[bool] = False
    config: Any = None

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        # Each setting readable as an attribute, unless the class defines that name itself.
        if cls.config_class is not None:
            for item in fields(cls.config_class):
                if not hasattr(cls, item.name):
                    setattr(cls, item.name, Setting(item.name))

    def __init__(self, robot: RobotModel, config: Config | Mapping[str, Any] | str | None = None,
                 *, extra_tasks: Any = None, extra_limits: Iterable[Any] | None = None,
                 **settings: Any):
        owner = f"Controller {self.name!r}" if self.name else type(self).__name__
        if (extra_tasks is not None or extra_limits is not None) and not self.takes_extra_tasks:
            takers = sorted(name for name, cls in CONTROLLERS.items() if cls.takes_extra_tasks)
            raise InvalidParameter(
                f"{owner} takes no extra tasks or limits: it solves its own fixed task "
                f"stacks. The controllers that take mink tasks and limits of yours are "
                f"{', '.join(takers)}.", parameter="extra_tasks")
        if self.config_class is None:
            if config is not None or settings:
                raise InvalidParameter(
                    f"{owner} got parameters {sorted(settings) or ['config']} it does not "
                    "take; see its docstring for the accepted ones.")
        else:
            self.config = self.config_class.build(config, settings, owner=owner)
        self.robot = robot
        self.stats = ControllerStats()

    @classmethod
    def from_config(cls, robot: RobotModel, config: Config | dict[str, Any] | None = None,
                    ) -> Controller:
        """Build the controller from its configuration (an instance of
        :attr:`config_class`, its dict, or None for the defaults).

        Example:
            >>> from qpretarget.control import SingleTaskCLIK
            >>> from qpretarget.models import load_model
            >>> SingleTaskCLIK.from_config(load_model("shadow_hand"), {"gain": 5.0}).gain
            5.0
        """
        if cls.config_class is None:
            raise InvalidParameter(
                f"{cls.__name__} has no config_class; pass its parameters as keyword "
                "arguments.")
        return cls(robot, config)

    @property
    def tracked_points(self) -> tuple[int, ...]:
        """Keypoint indices (MediaPipe order) whose targets this controller drives: by
        default the robot's mapped fingertips and their secondary points (the DIPs, or
        where a map gives none the mapped point below the tip)."""
        return self.robot.tip_points + self.robot.secondary_points

    #: Where the finger-point targets (given in the hand frame) are anchored: ``"hand"``,
    #: the palm where it is now (the arm and wrist cannot move a finger point relative to
    #: it), or ``"world"``, the palm's home pose fixed to the base, so the wrist helps too.
    point_frame: str = "hand"

    def target_frame(self, data: Any) -> tuple[np.ndarray, np.ndarray]:
        """World position (3,) and rotation (3, 3) of the frame the point targets are in.

        Args:
            data: ``mujoco.MjData`` with the kinematics of the current configuration.

        Example:
            >>> import mujoco
            >>> from qpretarget.models import load_model
            >>> robot = load_model("shadow_hand")
            >>> data = mujoco.MjData(robot.model)
            >>> robot.forward(data, robot.initial_q())
            >>> controller = make_controller("clik-single", robot)
            >>> position, rotation = controller.target_frame(data)
            >>> bool(np.allclose(position, robot.hand_pose(data)[0]))
            True
        """
        return self.robot.hand_pose(data)

    def reached_points(self, q: np.ndarray) -> np.ndarray:
        """The robot's 21 keypoints at ``q`` (nq,) or (N, nq) in the frame of the targets.

        Compare them with ``Targets.hand_points`` to get this controller's tracking error.

        Example:
            >>> from qpretarget.models import load_model
            >>> robot = load_model("shadow_hand")
            >>> make_controller("clik-single", robot).reached_points(robot.initial_q()).shape
            (21, 3)
        """
        if self.point_frame == "world":
            return self.robot.home_frame_keypoints(q)
        return self.robot.hand_frame_keypoints(q)

    def reset(self, q: np.ndarray) -> None:  # noqa: B027 (a no-op default is intended)
        """Clear the state carried between steps (e.g. previous joint-limit gradients).

        Args:
            q: The configuration the next step will start from, shape (nq,) [rad or m].
        """

    @abc.abstractmethod
    def step(self, q: np.ndarray, targets: Targets, dt: float) -> np.ndarray:
        """Return the next configuration, ``q`` moved toward ``targets`` over ``dt``.

        Args:
            q: Current configuration, shape (nq,) [rad or m].
            targets: Hand-frame finger points and the optional palm pose.
            dt: Control period [s].

        Returns:
            The next configuration (nq,), finite and within the joint limits.
        """

    def clamp(self, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Clamp ``q`` into the joint limits and count it in :attr:`stats`.

        Every entry is clamped; entries beyond a limit by more than
        :data:`CLAMP_COUNT_TOLERANCE` are counted.

        Example:
            >>> from qpretarget.models import load_model
            >>> controller = make_controller("clik-single", load_model("shadow_hand"))
            >>> q = controller.clamp(controller.robot.upper + 1.0)
            >>> controller.stats.clamped_joints
            24
        """
        outside = int(np.count_nonzero((q < self.robot.lower - CLAMP_COUNT_TOLERANCE)
                                       | (q > self.robot.upper + CLAMP_COUNT_TOLERANCE)))
        if outside:
            self.stats.clamped_steps += 1
            self.stats.clamped_joints += outside
        return np.clip(q, self.robot.lower, self.robot.upper, out=out)

    def check_step_inputs(self, q: np.ndarray, dt: float) -> np.ndarray:
        """Validate ``q`` and ``dt`` of a step; return ``q`` as a float array.

        Raises:
            InvalidParameter: For a ``q`` of the wrong shape or not finite, or a ``dt``
                that is not a positive finite number.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (self.robot.nq,) or not math.isfinite(float(q.sum())):
            self._raise_bad_q(q)
        if not (dt > 0.0 and math.isfinite(dt)):
            raise InvalidParameter(f"dt must be a positive finite time step [s], got {dt}.")
        return q

    def _raise_bad_q(self, q: np.ndarray) -> None:
        if q.shape != (self.robot.nq,):
            raise InvalidParameter(
                f"q must have shape ({self.robot.nq},) for model {self.robot.name}, got "
                f"{q.shape}.")
        raise InvalidParameter(
            "q holds NaN or infinity; step from the last good configuration "
            "(e.g. robot.initial_q()) and call reset(q).")


def register_controller(cls: ControllerType) -> ControllerType:
    """Class decorator: add a :class:`Controller` subclass to :data:`CONTROLLERS` by its name.

    Raises:
        InvalidParameter: When the class has no name or the name is taken by another class.

    Example:
        >>> @register_controller
        ... class Hold(Controller):
        ...     name = "hold-example"
        ...     def step(self, q, targets, dt):
        ...         return self.clamp(np.array(q, dtype=float))
        >>> "hold-example" in CONTROLLERS
        True
        >>> del CONTROLLERS["hold-example"]
    """
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise InvalidParameter(f"register_controller takes a Controller subclass, got {cls!r}.")
    name = cls.name
    if not name:
        raise InvalidParameter(f"{cls.__name__} needs a non-empty `name` class attribute.")
    known = CONTROLLERS.get(name)
    if known is not None and known is not cls and known.__qualname__ != cls.__qualname__:
        raise InvalidParameter(
            f"Controller name {name!r} is taken by {known.__module__}.{known.__qualname__}; "
            "choose another name.")
    CONTROLLERS[name] = cls
    return cls


def controller_parameters(name: str) -> tuple[str, ...] | None:
    """The parameters a registered controller takes, or None when it takes any keyword.

    They are the fields of its :attr:`~Controller.config_class`, or, for a controller
    without one, its constructor's keyword arguments.

    Raises:
        UnknownController: For a name that is not registered.

    Example:
        >>> controller_parameters("qp-hierarchy")[-1]
        'rank_tolerance'
    """
    if name not in CONTROLLERS:
        raise UnknownController(name, CONTROLLERS)
    cls = CONTROLLERS[name]
    if cls.config_class is not None:
        return cls.config_class.keys()
    signature = inspect.signature(cls.__init__)
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in signature.parameters.values()):
        return None
    return tuple(p for p in signature.parameters
                 if p not in ("self", "robot", "config", "extra_tasks", "extra_limits"))


def controller_config_class(name: str) -> type[Config] | None:
    """The configuration class of a registered controller, or None if it has none.

    Raises:
        UnknownController: For a name that is not registered.

    Example:
        >>> controller_config_class("qp-hierarchy").__name__
        'HierarchyConfig'
    """
    if name not in CONTROLLERS:
        raise UnknownController(name, CONTROLLERS)
    return CONTROLLERS[name].config_class


def make_controller(name: str, robot: RobotModel,
                    config: Config | Mapping[str, Any] | str | None = None, *,
                    extra_tasks: Any = None, extra_limits: Iterable[Any] | None = None,
                    **params: Any) -> Controller:
    """Build a registered controller by name, from its configuration and/or keywords.

    Args:
        name: A key of :data:`CONTROLLERS`, e.g. ``"clik-prioritized"``.
        robot: The robot model to drive.
        config: Its configuration: an instance of the controller's
            :attr:`~Controller.config_class` (:class:`~qpretarget.config.QPConfig`,
            :class:`~qpretarget.config.HierarchyConfig`,
            :class:`~qpretarget.config.CLIKConfig`), its dict, a JSON file's path, or None
            for the defaults.
        extra_tasks: Your own mink tasks, for the QP controllers (see
            :class:`~qpretarget.control.qp_controller.QPController`): a list of tasks, for
            ``qp-hierarchy`` also ``(level, task)`` pairs or a mapping level -> tasks.
        extra_limits: Your own mink limits, for the QP controllers.
        **params: Settings that override ``config``'s (the fields of its configuration).

    Raises:
        UnknownController: For a name that is not registered (the message lists them).
        InvalidParameter: For a parameter the controller does not take (the message lists
            those it takes) or out of range, or extra tasks for a controller that takes
            none.

    Example:
        >>> import mink
        >>> from qpretarget.config import QPConfig
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> make_controller("clik-prioritized", robot, gain=10.0).gain
        10.0
        >>> controller = make_controller("qp-weighted", robot, QPConfig(iterations=3),
        ...                              solver="quadprog")
        >>> controller.config.solver, controller.config.iterations
        ('quadprog', 3)
        >>> speed = mink.VelocityLimit(robot.model, {"WRJ1": 0.1})
        >>> make_controller("qp-weighted", robot, extra_limits=[speed]).limits[-1] is speed
        True
    """
    if name not in CONTROLLERS:
        raise UnknownController(name, CONTROLLERS)
    cls = CONTROLLERS[name]
    extras: dict[str, Any] = {}
    if extra_tasks is not None:
        extras["extra_tasks"] = extra_tasks
    if extra_limits is not None:
        extras["extra_limits"] = extra_limits
    if cls.config_class is not None:
        return cls(robot, config, **extras, **params)
    owner = f"Controller {name!r}"
    if config is not None:
        raise InvalidParameter(f"{owner} has no configuration class; pass its parameters as "
                               "keyword arguments.")
    accepted = controller_parameters(name)
    if accepted is not None and set(params) - set(accepted):
        raise InvalidParameter(
            f"{owner} does not take {', '.join(sorted(set(params) - set(accepted)))}; it "
            f"takes: {', '.join(accepted) or 'no parameters'}.")
    return cls(robot, **extras, **params)
