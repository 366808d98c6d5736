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
from dataclasses import asdict, dataclass
from typing import Any, ClassVar, TypeVar

import numpy as np

from ..config import Config
from ..exceptions import InvalidParameter, UnknownController
from ..keypoints import TIP_AND_DIP_POINTS
from ..models import RobotModel
from ..targets import Targets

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
        skipped_steps: Steps that held the configuration because the targets were not
            finite.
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


class Controller(abc.ABC):
    """A control law that moves the robot toward the current targets, one step at a time.

    A step takes the current configuration, the targets and the time step and returns the
    *next* configuration (the joint command): finite and within
    ``[robot.lower, robot.upper]``. Subclasses set :attr:`name`, implement :meth:`step`
    and register with :func:`register_controller`.

    A controller whose parameters are data declares their :class:`~qpretarget.config.Config`
    subclass as :attr:`config_class`, builds :attr:`config` from its keyword arguments and
    takes its values from it: the checks live in the configuration, once.

    Attributes:
        name: The registry name, e.g. ``"clik-prioritized"``.
        robot: The robot model the controller drives.
        stats: Counters of what happened since construction (:class:`ControllerStats`).
        config: The configuration it was built with (None for a controller without a
            :attr:`config_class`). Tasks edited afterwards are not written back into it.

    Example:
        >>> from qpretarget.models import load_model
        >>> controller = make_controller("clik-single", load_model("shadow_hand"))
        >>> controller.stats.steps, controller.tracked_points
        (0, (4, 8, 12, 16, 20))
    """

    name: ClassVar[str] = ""
    #: The configuration class of the parameters (None: the constructor's own arguments).
    config_class: ClassVar[type[Config] | None] = None
    config: Config | None = None

    def __init__(self, robot: RobotModel, **params: Any):
        if params:
            raise InvalidParameter(
                f"{type(self).__name__} got unknown parameters {sorted(params)}; see its "
                "docstring for the accepted ones.")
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
        config = cls.config_class.coerce(config, owner=f"Controller {cls.name!r}")
        return cls(robot, **config.to_kwargs())

    @property
    def tracked_points(self) -> tuple[int, ...]:
        """Keypoint indices (MediaPipe order) whose targets this controller drives."""
        return TIP_AND_DIP_POINTS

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
    return tuple(p for p in signature.parameters if p not in ("self", "robot"))


def make_controller(name: str, robot: RobotModel, config: Config | dict[str, Any] | None = None,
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
        **params: Parameters that override ``config``'s (see the controller's docstring).

    Raises:
        UnknownController: For a name that is not registered (the message lists them).
        InvalidParameter: For a parameter the controller does not take (the message lists
            those it takes) or out of range.

    Example:
        >>> from qpretarget.config import QPConfig
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> make_controller("clik-prioritized", robot, gain=10.0).gain
        10.0
        >>> controller = make_controller("qp-weighted", robot, QPConfig(iterations=3),
        ...                              solver="quadprog")
        >>> controller.config.solver, controller.config.iterations
        ('quadprog', 3)
    """
    if name not in CONTROLLERS:
        raise UnknownController(name, CONTROLLERS)
    cls = CONTROLLERS[name]
    owner = f"Controller {name!r}"
    if cls.config_class is not None:
        config = cls.config_class.coerce(config, owner=owner)
        cls.config_class.refuse_unknown(params, owner)
        return cls(robot, **dict(config.to_kwargs(), **params))
    if config is not None:
        raise InvalidParameter(f"{owner} has no configuration class; pass its parameters as "
                               "keyword arguments.")
    accepted = controller_parameters(name)
    unknown = sorted(set(params) - set(accepted)) if accepted is not None else []
    if unknown:
        raise InvalidParameter(
            f"{owner} does not take {', '.join(unknown)}; it takes: "
            f"{', '.join(accepted) or 'no parameters'}.")
    return cls(robot, **params)
