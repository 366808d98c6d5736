"""The Retargeter: an HPE keypoint stream in, joint commands out.

Example:
    >>> from qpretarget import Retargeter
    >>> from qpretarget.synth import HumanHand, neutral
    >>> retargeter = Retargeter("shadow_hand", controller="clik-prioritized")
    >>> retargeter.update(HumanHand().keypoints(neutral()))
    True
    >>> q = retargeter.step()
    >>> q.shape
    (24,)
"""

from __future__ import annotations

import functools
import math
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import mujoco
import numpy as np

from .config import RetargeterConfig, keypoint_map_to_dict
from .control import make_controller
from .control.base import Controller
from .control.qp_controller import QPController
from .exceptions import BadReading, InvalidParameter, RunTooLarge
from .filters import ArrayFilter, LinearQuaternionPoseFilter
from .keypoints import NUM_KEYPOINTS, as_float_array, check_sequence
from .metrics import ERROR_SAMPLE_RATE
from .models import KeypointMap, RobotModel, load_model
from .preprocess import Preprocessor
from .results import RetargetResult
from .settings import Number
from .targets import Targets

#: The most memory [bytes] :meth:`Retargeter.run` may allocate for its logs and the
#: resampled readings: 2 GiB, about 870,000 control steps of ``shadow_ur10`` (2.4 h at
#: 100 Hz). A run that would need more (a tiny frame rate, a time stamp far off) is refused
#: before anything is allocated; raise it here or with ``run(max_bytes=...)``.
MAX_RUN_BYTES = 2**31

#: What ``run(duplicate_times=...)`` does with a reading whose time stamp repeats the
#: previous one's: drop it and count it (``skipped_readings["duplicate_time"]``), or refuse.
DUPLICATE_TIMES: tuple[str, ...] = ("drop", "refuse")


_Method = TypeVar("_Method", bound=Callable[..., Any])


def _serialized(method: _Method) -> _Method:
    """Run the method under the retargeter's lock: one call at a time, each whole."""
    @functools.wraps(method)
    def locked(self: Retargeter, *args: Any, **kwargs: Any) -> Any:
        with self._lock:
            return method(self, *args, **kwargs)
    return locked  # type: ignore[return-value]


class Retargeter:
    """Pre-processing, a controller and the robot state, stepped at the control rate.

    Feed HPE readings with :meth:`update` whenever they arrive and call :meth:`step` at the
    control rate; the controller keeps converging toward the last targets between readings.
    :meth:`run` does both for a recorded stream.

    Threads: one retargeter may be shared. :meth:`update`, :meth:`step`, :meth:`run`,
    :meth:`reset`, :meth:`robot_points` and :meth:`tracking_error` take its lock, so each
    call runs whole, one at a time (a camera thread may call :meth:`update` while a control
    thread calls :meth:`step`). The parts it holds (``controller``, ``preprocessor``,
    ``robot``'s data) are not thread-safe on their own: call them through the retargeter,
    or give each thread its own.

    Everything it is built from is a :class:`~qpretarget.config.RetargeterConfig`
    (:attr:`config`): pass one (or its dict, or a JSON file's path) as ``config``, and the
    other arguments change single settings of it. An argument left at None keeps the
    configuration's value, whose defaults are: ``shadow_ur10``, ``qp-weighted`` with DAQP,
    alpha 0.2, 100 Hz.

    Args:
        robot: A :class:`RobotModel`, a built-in model name or an MJCF path.
        controller: A registered controller name (``qp-weighted``, ``qp-hierarchy``,
            ``mink-ik``, and the paper's baseline ``clik-single``, ``clik-augmented``,
            ``clik-prioritized``) or a :class:`Controller` instance.
        alpha: Low-pass factor of the paper's eq. 2, in (0, 1].
        control_rate: Control steps per second [Hz]; a CLIK configuration with its own
            ``control_rate`` (the paper preset's 20 Hz) steps at that one instead.
        keypoint_map: Keypoint map for an external model (see :func:`load_model`).
        track_palm: Drive the palm pose with the arm (default: when the model has an arm).
        pose_alpha: Low-pass factor of the palm pose (default: ``alpha``).
        keypoint_filter: Filter of the raw keypoints: the paper's ``"lowpass"`` (default,
            with ``alpha``), ``"one-euro"``, or a filter object (see
            :class:`~qpretarget.preprocess.Preprocessor`).
        filter_params: Arguments of a filter given by name, e.g.
            ``{"min_cutoff": 0.5, "beta": 20.0}`` for ``"one-euro"``.
        hand: The human hand the input shows: ``"right"`` (the configuration's default:
            a reading that is the mirror image of the robot's right hand is skipped as
            ``"wrong_hand"``), ``"left"`` (every reading mirrored) or ``"auto"`` (judged
            and mirrored per reading); see :class:`~qpretarget.preprocess.Preprocessor`.
        strict: Raise :class:`~qpretarget.exceptions.BadReading` from :meth:`update` for
            a bad reading, instead of skipping and counting it (default False).
        config: A :class:`~qpretarget.config.RetargeterConfig`, its dict or a JSON file's
            path (``settings["config"]`` of a results file rebuilds that run).
        extra_tasks: mink tasks of yours for the controller to solve with its own (the QP
            controllers; see :func:`~qpretarget.control.make_controller`): build them on
            the robot's model (pass ``robot`` as a :class:`RobotModel` to have it first).
            They are objects, not data: ``settings`` names their classes, and a run rebuilt
            from ``config`` does not have them.
        extra_limits: mink limits of yours, hard at every solve of the QP controllers.
        controller_params: Parameters of the controller, over those of the configuration
            (e.g. ``solver="osqp"``, ``iterations=3``).

    Raises:
        InvalidParameter: For a setting out of range (``error.parameter`` names it), or
            controller parameters for a controller given as an instance.

    Example:
        >>> retargeter = Retargeter("shadow_ur10", controller="clik-single", alpha=0.5)
        >>> retargeter.q.shape, retargeter.config.alpha
        ((30,), 0.5)
        >>> Retargeter(config=retargeter.config.to_dict()).config == retargeter.config
        True
        >>> import mink
        >>> robot = load_model("shadow_ur10")
        >>> wrist_speed = mink.VelocityLimit(robot.model, {"WRJ1": 0.5})
        >>> Retargeter(robot, extra_limits=[wrist_speed]).controller.limits[-1] is wrist_speed
        True
    """

    def __init__(self, robot: RobotModel | str | Path | None = None,
                 controller: str | Controller | None = None, alpha: float | None = None,
                 control_rate: float | None = None,
                 keypoint_map: str | Path | Mapping[str, Any] | KeypointMap | None = None,
                 track_palm: bool | None = None, pose_alpha: float | None = None,
                 keypoint_filter: str | ArrayFilter | None = None,
                 filter_params: dict[str, Any] | None = None, *,
                 config: RetargeterConfig | Mapping[str, Any] | str | Path | None = None,
                 hand: str | None = None, strict: bool | None = None,
                 extra_tasks: Any = None, extra_limits: Any = None,
                 **controller_params: Any):
        base = RetargeterConfig.coerce(config, owner="Retargeter")
        changes: dict[str, Any] = {}
        robot_model = robot if isinstance(robot, RobotModel) else None
        if robot_model is not None:
            if keypoint_map is not None:
                raise InvalidParameter(
                    "{option} applies to a model given by name or path; this RobotModel "
                    "has its keypoint map already (load_model(name, keypoint_map)).",
                    parameter="keypoint_map")
            changes["model"] = robot_model.name
            changes["keypoint_map"] = _map_setting(robot_model.keypoint_map)
        elif robot is not None:
            changes["model"] = str(robot)
        if keypoint_map is not None:
            changes["keypoint_map"] = keypoint_map
        instance = controller if isinstance(controller, Controller) else None
        if instance is not None:
            if controller_params:
                raise InvalidParameter(
                    f"Controller parameters ({', '.join(sorted(controller_params))}) apply to "
                    "a controller given by name; this one is built already.")
            if extra_tasks is not None or extra_limits is not None:
                raise InvalidParameter(
                    "extra_tasks and extra_limits apply to a controller given by name; add "
                    "them to this one's live lists (controller.add_task(task), "
                    "controller.limits.append(limit)).", parameter="extra_tasks")
            changes["controller"] = instance.name
            changes["controller_config"] = instance.config
        elif controller is not None:
            changes["controller"] = controller
        for key, value in (("alpha", alpha), ("control_rate", control_rate),
                           ("track_palm", track_palm), ("pose_alpha", pose_alpha),
                           ("keypoint_filter", keypoint_filter),
                           ("filter_params", filter_params), ("hand", hand),
                           ("strict", strict)):
            if value is not None:
                changes[key] = value
        #: The configuration this retargeter was built from (frozen; see RetargeterConfig).
        self.config: RetargeterConfig = base.updated(controller_params, **changes)
        config = self.config
        self.robot = robot_model or load_model(config.model, config.keypoint_map)
        self.controller = instance or make_controller(
            config.controller, self.robot, config.controller_config, extra_tasks=extra_tasks,
            extra_limits=extra_limits)
        # A configuration meant for one loop rate (CLIKConfig.control_rate, 20 Hz in the
        # paper preset) steps at it; otherwise the Retargeter's own rate counts.
        own_rate = getattr(config.controller_config, "control_rate", None)
        self.control_rate = config.control_rate if own_rate is None else own_rate
        self.dt = 1.0 / self.control_rate
        self.track_palm = self.robot.has_arm if config.track_palm is None else config.track_palm
        self.preprocessor = Preprocessor(self.robot, alpha=config.alpha,
                                         pose_alpha=config.pose_alpha,
                                         keypoint_filter=config.keypoint_filter,
                                         filter_params=config.filter_params,
                                         hand=config.hand, strict=config.strict,
                                         check_reach=self.track_palm)
        if getattr(config.controller_config, "pose_blend", "slerp") == "linear":
            # The authors' palm-pose filter (paper-notes item 16), chosen by the preset.
            self.preprocessor.pose_filter = LinearQuaternionPoseFilter(
                self.preprocessor.pose_alpha)
        self._data = mujoco.MjData(self.robot.model)
        self._lock = threading.RLock()  # reentrant: run() calls update() and step()
        self.q = self.robot.initial_q()
        self.controller.reset(self.q)
        self.targets: Targets | None = None
        self.settings: dict[str, Any] = {
            "model": self.robot.name, "controller": self.controller.name,
            "alpha": config.alpha, "pose_alpha": self.preprocessor.pose_alpha,
            "keypoint_filter": type(self.preprocessor.keypoint_filter).__name__,
            "filter_params": dict(config.filter_params),
            "control_rate": self.control_rate, "track_palm": self.track_palm,
            "keypoint_map": self.robot.keypoint_map.source,
            "hand": config.hand, "strict": config.strict,
            "controller_params": {k: v for k, v in controller_params.items()
                                  if isinstance(v, (int, float, str, bool))},
            "config": _config_data(config),
        }
        controller = self.controller
        if isinstance(controller, QPController) and (extra_tasks is not None
                                                     or extra_limits is not None):
            # Objects, not data: their classes say what the run had beside its config.
            self.settings["extra_tasks"] = [type(task).__name__
                                            for task in controller.user_tasks()]
            self.settings["extra_limits"] = [type(limit).__name__
                                             for limit in controller.user_limits()]

    def __getstate__(self) -> dict[str, Any]:
        # A copy (pickle, deepcopy, a worker process) gets a lock of its own.
        state = self.__dict__.copy()
        del state["_lock"]
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._lock = threading.RLock()

    @_serialized
    def reset(self, q: np.ndarray | None = None) -> None:
        """Return to ``q`` (default: the initial configuration) and forget all state."""
        self.q = self.robot.initial_q() if q is None else np.array(q, dtype=float)
        self.controller.reset(self.q)
        self.preprocessor.reset()
        self.targets = None

    @_serialized
    def update(self, keypoints: np.ndarray, t: float | None = None) -> bool:
        """Take one HPE reading (21, 3) [m] taken at ``t`` [s]; False if it was skipped.

        A bad reading (a non-finite coordinate, a time stamp that does not increase,
        degenerate palm points, a hand out of scale, the other hand than ``hand`` says, a
        palm target out of the arm's reach) is skipped and counted by reason in
        ``preprocessor.stats.skipped``, nothing of it enters a filter, and the previous
        targets stay in force; with ``strict=True`` it raises
        :class:`~qpretarget.exceptions.BadReading` instead. ``t`` matters to the time
        checks and to a filter that uses time (``"one-euro"``); None means now (the
        monotonic clock).

        Raises:
            InvalidKeypoints: The reading is not (21, 3) real numbers (in every mode).

        Example:
            >>> retargeter = Retargeter("shadow_hand")
            >>> retargeter.update(np.zeros((21, 3)))  # every point at one spot
            False
            >>> retargeter.preprocessor.stats.skipped["degenerate"]
            1
        """
        targets = self.preprocessor.process(keypoints, t)
        if targets is None:
            return False
        if not self.track_palm:
            targets.palm_position = None
            targets.palm_rotation = None
        self.targets = targets
        return True

    @_serialized
    def step(self, dt: float | None = None) -> np.ndarray:
        """Advance one control step toward the current targets; return the configuration.

        The configuration is returned as a new array: writing into it changes nothing of
        the retargeter (its own is :attr:`q`).

        Example:
            >>> retargeter = Retargeter("shadow_hand")
            >>> q = retargeter.step()
            >>> q[:] = 0.0
            >>> bool(retargeter.q.any())
            True
        """
        if self.targets is not None:
            self.q = self.controller.step(self.q, self.targets, self.dt if dt is None else dt)
        return self.q.copy()

    @_serialized
    def robot_points(self, q: np.ndarray | None = None) -> np.ndarray:
        """World positions (21, 3) [m] of the robot's keypoint points at ``q``."""
        self.robot.forward(self._data, self.q if q is None else q)
        return self.robot.keypoint_positions(self._data)

    @_serialized
    def tracking_error(self, keypoints: Sequence[int] | None = None) -> float:
        """Mean distance [m] of the robot's ``keypoints`` (default: the fingertips of its
        driven fingers) at the current configuration from their current targets, in the
        frame the controller tracks them in; NaN before the first reading.

        Example:
            >>> from qpretarget.synth import HumanHand, fist
            >>> retargeter = Retargeter("shadow_hand")
            >>> _ = retargeter.update(HumanHand().keypoints(fist()))
            >>> before = retargeter.tracking_error()
            >>> for _ in range(20):
            ...     _ = retargeter.step()
            >>> bool(retargeter.tracking_error() < 0.1 * before)
            True
        """
        if self.targets is None:
            return float("nan")
        points = list(self.robot.tip_points if keypoints is None else keypoints)
        reached = self.controller.reached_points(self.q)[points]
        return float(np.mean(np.linalg.norm(reached - self.targets.hand_points[points],
                                            axis=-1)))

    @_serialized
    def run(self, hpe_t: np.ndarray, keypoints: np.ndarray, hpe_rate: float | None = None,
            duration: float | None = None, progress: bool | None = False, *,
            duplicate_times: str = "drop", max_bytes: int | None = None) -> RetargetResult:
        """Retarget a recorded stream, stepping the controller at the control rate.

        Readings arrive at their own times ``hpe_t``; with ``hpe_rate`` the stream is
        resampled to that rate first (the latest reading at or before each HPE tick), as a
        slower estimator would deliver it. Control steps run from the first reading for
        ``duration`` seconds (default: until the last reading). The pre-processing starts
        afresh (filters, calibration); the robot starts from its current configuration.

        The times are checked before anything runs: each must be finite and none may come
        before the previous one (the message names the first bad index); a time equal to
        the previous one is a repeated reading, dropped and counted
        (``duplicate_times="drop"``) or refused (``"refuse"``). A run whose logs would
        exceed ``max_bytes`` (default :data:`MAX_RUN_BYTES`) is refused before allocating.
        Bad readings are skipped and counted as in :meth:`update`; the counts by reason
        are ``settings["skipped_readings"]`` of the result.

        Raises:
            InvalidParameter: Bad times, rate, duration or option.
            RunTooLarge: The run would exceed ``max_bytes``.

        Example:
            >>> from qpretarget.synth import slow_trajectory, sample_hpe
            >>> hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=5.0)
            >>> result = Retargeter("shadow_hand").run(hpe_t, frames)
            >>> result.q.shape[0]
            101
        """
        hpe_t = as_float_array(hpe_t, "time stamps hpe_t")
        keypoints = check_sequence(keypoints)
        if hpe_t.shape != (keypoints.shape[0],):
            raise InvalidParameter(
                f"hpe_t has {hpe_t.shape} entries for {keypoints.shape[0]} frames.")
        if hpe_t.size == 0:
            raise InvalidParameter("The input holds no frames.")
        if duplicate_times not in DUPLICATE_TIMES:
            raise InvalidParameter(f"{{option}} must be one of {', '.join(DUPLICATE_TIMES)}, "
                                   f"got {duplicate_times!r}.", parameter="duplicate_times")
        kept = _kept_readings(hpe_t, refuse_duplicates=duplicate_times == "refuse")
        dropped = int(hpe_t.size - np.count_nonzero(kept))
        stream_t, stream = (hpe_t, keypoints) if dropped == 0 else (hpe_t[kept], keypoints[kept])
        if hpe_rate is not None and not (math.isfinite(hpe_rate) and hpe_rate > 0):
            raise InvalidParameter(f"{{option}} must be a positive rate [Hz], got {hpe_rate}.",
                                   parameter="hpe_rate")
        if duration is not None and not (math.isfinite(duration) and duration >= 0):
            raise InvalidParameter(f"{{option}} must be a finite number of seconds >= 0, got "
                                   f"{duration}.", parameter="duration")
        limit = float(MAX_RUN_BYTES if max_bytes is None else Number(
            0.0, low_open=True, unit="bytes")("max_bytes", max_bytes) or 0.0)
        t0 = float(stream_t[0])
        end = float(stream_t[-1] if duration is None else t0 + duration)
        # Enough steps that the last reading is delivered and stepped on at least once.
        # As floats first: times of 1e308 make the span itself overflow.
        step_count = _count(np.ceil((end - t0) * self.control_rate - 1e-9) + 1)
        tick_count = (_count(np.floor((float(stream_t[-1]) - t0 + 1e-9) * hpe_rate) + 1)
                      if hpe_rate is not None else 0)
        _check_run_size(step_count, tick_count, self.robot.nq, stream_t, self.control_rate,
                        hpe_rate, limit)
        # A recording starts afresh: no filter state, calibration or targets of an earlier
        # stream (the 1-euro filter would refuse its earlier time stamps). The
        # configuration stays where it is.
        self.preprocessor.reset()
        self.targets = None
        if hpe_rate is not None:
            ticks = np.arange(t0, stream_t[-1] + 1e-9, 1.0 / hpe_rate)
            chosen = np.searchsorted(stream_t, ticks + 1e-9, side="right") - 1
            delivered_t, delivered = ticks, stream[chosen]
        else:
            delivered_t, delivered = stream_t, stream
        steps = int(step_count)
        nq = self.robot.nq
        times = t0 + np.arange(steps) * self.dt
        q_log = np.empty((steps, nq))
        targets_log = np.full((steps, NUM_KEYPOINTS, 3), np.nan)
        desired_log = np.full((steps, NUM_KEYPOINTS, 3), np.nan)
        unfiltered_log = np.full((steps, NUM_KEYPOINTS, 3), np.nan)
        points_log = np.empty((steps, NUM_KEYPOINTS, 3))
        palm_log = np.empty((steps, 4, 3))  # position row, then the rotation's rows
        palm_target_log = np.full((steps, 4, 3), np.nan)
        step_time = np.zeros(steps)
        tracked = list(self.controller.tracked_points)
        next_reading = 0
        iterator = range(steps)
        if progress is None or progress:
            from tqdm import tqdm

            iterator = tqdm(iterator, desc="retarget", unit="step",
                            disable=None if progress is None else False)
        data = self._data
        # The frame the controller places the hand-frame targets in: fixed (point_frame
        # "world", the palm's home pose) or the palm as it is at each step (None).
        fixed_frame = (self.controller.target_frame(data)
                       if self.controller.point_frame == "world" else None)
        for k in iterator:
            while next_reading < len(delivered_t) and delivered_t[next_reading] <= times[k] + 1e-9:
                try:
                    self.update(delivered[next_reading], float(delivered_t[next_reading]))
                except BadReading as error:  # strict: say which reading it was
                    raise BadReading(error.reason, f"The reading at t = "
                                     f"{delivered_t[next_reading]:.6g} s (delivered reading "
                                     f"{next_reading}) is bad ({error.reason}): {error} "
                                     "Without strict (--strict) it would be skipped and "
                                     "counted.") from error
                next_reading += 1
            if self.targets is not None:
                started = time.perf_counter()
                self.q = self.controller.step(self.q, self.targets, self.dt)
                step_time[k] = time.perf_counter() - started
            q_log[k] = self.q
            self.robot.forward(data, self.q)
            points_log[k] = self.robot.keypoint_positions(data)
            position, rotation = self.robot.hand_pose(data)
            palm_log[k, 0], palm_log[k, 1:] = position, rotation
            if self.targets is not None:
                if self.targets.has_palm_pose:
                    palm_target_log[k, 0] = self.targets.palm_position
                    palm_target_log[k, 1:] = self.targets.palm_rotation
                origin, axes = (position, rotation) if fixed_frame is None else fixed_frame
                desired_log[k] = origin + self.targets.hand_points @ axes.T
                targets_log[k, tracked] = desired_log[k, tracked]
                if self.preprocessor.last_unfiltered is not None:
                    unfiltered_log[k] = origin + self.preprocessor.last_unfiltered @ axes.T
        site_names = ["" if site is None else
                      site.site or f"{site.body}+{np.round(site.offset, 5).tolist()}"
                      for site in self.robot.sites]
        stats = self.preprocessor.stats
        skipped = dict(stats.skipped)
        skipped["duplicate_time"] += dropped
        settings = dict(self.settings, hpe_rate=hpe_rate, duration=end - t0,
                        frames_read=int(keypoints.shape[0]),
                        # Readings fed to update(), and those of the stream the steps
                        # ended before (a duration, a slow control rate): frames read =
                        # used + skipped + not reached (before any --hpe-rate resampling).
                        readings_delivered=next_reading,
                        readings_not_reached=int(len(delivered_t) - next_reading),
                        readings_used=stats.used,
                        readings_skipped_non_finite=stats.skipped_non_finite,
                        skipped_readings=skipped,
                        readings_skipped=sum(skipped.values()),
                        readings_mirrored=stats.mirrored, hand_changes=stats.hand_changes,
                        recalibrations=stats.recalibrations,
                        coupled_joints=len(self.robot.joint_couplings),
                        controller_stats=self.controller.stats.as_dict())
        return RetargetResult(
            t=times, q=q_log, joint_names=np.asarray(self.robot.joint_names),
            targets=targets_log, desired=desired_log, robot_points=points_log,
            site_names=np.asarray(site_names), step_time=step_time, hpe_t=hpe_t,
            keypoints=keypoints, model=str(self.robot.name), model_xml=self.robot.to_xml(),
            model_assets=self.robot.xml_assets(), settings=settings,
            extra={"lower": self.robot.lower, "upper": self.robot.upper,
                   "desired_unfiltered": unfiltered_log, "palm_pose": palm_log,
                   "palm_target": palm_target_log,
                   # The joint-equality (mimic) residual at each step [rad or m].
                   "coupling_residual": self.robot.coupling_residual(q_log)})


def _kept_readings(hpe_t: np.ndarray, refuse_duplicates: bool) -> np.ndarray:
    """Which readings a run keeps (all but repeated time stamps), after checking that the
    times are finite and never go back; the first bad index is named."""
    finite = np.isfinite(hpe_t)
    if not finite.all():
        k = int(np.argmin(finite))
        raise InvalidParameter(
            f"hpe_t[{k}] = {hpe_t[k]}: every reading needs a finite time stamp [s]. Drop "
            "the readings without one, or give them their times.", parameter="hpe_t")
    steps = np.diff(hpe_t)
    if np.any(steps < 0):
        k = int(np.argmax(steps < 0)) + 1
        raise InvalidParameter(
            f"hpe_t[{k}] = {hpe_t[k]} comes before hpe_t[{k - 1}] = {hpe_t[k - 1]}: time "
            "stamps must not go back. Sort the readings by time.", parameter="hpe_t")
    repeated = np.concatenate([[False], steps == 0])
    if refuse_duplicates and repeated.any():
        k = int(np.argmax(repeated))
        raise InvalidParameter(
            f"hpe_t[{k}] = hpe_t[{k - 1}] = {hpe_t[k]}: a repeated time stamp. Drop the "
            "repeated reading, or pass duplicate_times='drop' to drop and count it.",
            parameter="hpe_t")
    return ~repeated


def _count(value: float) -> int | float:
    """A count as an int, or infinity when it overflowed."""
    return int(value) if math.isfinite(value) else math.inf


def _check_run_size(steps: int | float, ticks: int | float, nq: int, hpe_t: np.ndarray,
                    control_rate: float, hpe_rate: float | None, limit: float) -> None:
    """Refuse a run whose logs and resampled readings would take more than ``limit``
    bytes, before anything is allocated."""
    # Per step: q, four (21, 3) logs, two (4, 3) palm logs, the time and the step time.
    per_step = 8 * (nq + 4 * NUM_KEYPOINTS * 3 + 2 * 12 + 2)
    # Per HPE tick: its time, its reading's index and the reading itself.
    per_tick = 8 * (2 + NUM_KEYPOINTS * 3)
    # The summary's error samples (metrics.sample_indices) over the steps' span: a time
    # and two indices each.
    samples = (steps - 1) / control_rate * ERROR_SAMPLE_RATE + 1
    # As floats: at a control rate of 1e308 Hz the counts overflow a float (inf, refused).
    needed = float(steps) * per_step + float(ticks) * per_tick + samples * 24
    if needed <= limit:
        return
    span = float(hpe_t[-1]) - float(hpe_t[0])
    resampled = f" and {ticks:.3g} readings resampled at {hpe_rate:g} Hz" if ticks else ""
    raise RunTooLarge(
        f"This run would take {needed / 2**30:.3g} GiB, over the limit of "
        f"{limit / 2**30:.3g} GiB: {steps:.3g} control steps at {control_rate:g} Hz"
        f"{resampled} and {samples:.3g} error samples at {ERROR_SAMPLE_RATE:g} Hz over the "
        f"steps' {(steps - 1) / control_rate:.3g} s, for time stamps spanning {span:.6g} s "
        f"(from {hpe_t[0]:.6g} to "
        f"{hpe_t[-1]:.6g} s). Check the time stamps and the rates (--fps, --hpe-rate, "
        "--control-rate on the command line); for a run this long, raise the limit with "
        "run(max_bytes=...) or qpretarget.retarget.MAX_RUN_BYTES.")


def _map_setting(kmap: KeypointMap) -> dict[str, Any] | None:
    """A model's keypoint map as a configuration holds it: None for the keypoint-named
    sites (what load_model finds by itself), else the map in its JSON form."""
    if kmap.entries == KeypointMap.from_sites().entries and kmap.hand_frame is None:
        return None
    return keypoint_map_to_dict(kmap)


def _config_data(config: RetargeterConfig) -> dict[str, Any] | None:
    """The configuration as data, or None when it holds an object with no data form (a
    filter object, a coupling law of the caller's class)."""
    try:
        return config.to_dict()
    except InvalidParameter:
        return None
