"""One grasp-and-lift trial: a scene, a demonstration, a controller, physics, a verdict.

Success is judged from the physics state alone: the object's centre rises at least
:data:`LIFT_THRESHOLD` above its resting height and stays up *and held* for
:data:`HOLD_TIME` without a break, held meaning touched by at least two geoms of the hand
(two fingers, or a finger and the palm) or within the hand's reach of its palm. An object
that starts pressed into other geometry, is thrown out of the hand's reach or falls is a
failure, with its reason (:data:`FAILURE_REASONS`). A trial's record (:func:`save_trial`)
holds everything needed to judge or render it without this library: the MJCF simulated,
the full ``qpos`` per control cycle, the robot's joints, the actuators' setpoints, the
object's contacts with the hand and the human keypoints.

Example:
    >>> import numpy as np
    >>> t = np.arange(0, 5, 0.01)
    >>> z = np.where((t > 1) & (t < 3.5), 0.36, 0.30)  # up 6 cm for 2.5 s
    >>> verdict = judge_lift(t, np.column_stack([0 * t, 0 * t, z]), rest_height=0.30)
    >>> verdict["success"], round(verdict["time_held"], 2), round(verdict["max_lift"], 3)
    (True, 2.48, 0.06)
    >>> judge_lift(t, np.column_stack([0 * t, 0 * t, z]), rest_height=0.30,
    ...            held=t < 2.0)["failure_reason"]  # up, but out of the hand from 2 s
    'thrown'
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_files import write_with
from ..exceptions import InvalidParameter
from ..keypoints import FINGERS
from ..preprocess import Preprocessor
from ..results import zip_files
from ..retarget import Retargeter
from ..synth import HumanHand
from ..tasks.grasp_assist_task import DEFAULT_DEPTH, DEFAULT_RANGE
from .assist import GraspAssist, assist_mode
from .demonstrations import (
    GraspDemonstration,
    GraspPlan,
    _quat_to_matrix,
    grasp_demonstration,
    support_extent,
)
from .loop import LoopStats, Simulation, SimulationLoop
from .scene import Scene, TrialModel, static_surface_height

#: How far the object must rise above its resting height [m] (the issue's 5 cm).
LIFT_THRESHOLD = 0.05
#: How long it must stay up without a break [s].
HOLD_TIME = 2.0
#: An object pressed deeper than this into other geometry when the trial starts starts in
#: collision [m] (resting contacts penetrate MuJoCo's soft contacts by about a millimetre).
START_PENETRATION = 0.003
#: Why a trial failed (``failure_reason`` of ``results.json``), in the order judged:
#: ``started_in_collision``, the object pressed into other geometry at the start (it would
#: be launched); ``not_lifted``, never up by :data:`LIFT_THRESHOLD`; ``thrown``, up while
#: out of the hand (no hold, beyond its reach); ``dropped``, up and held, but for less than
#: :data:`HOLD_TIME`.
FAILURE_REASONS: tuple[str, ...] = ("started_in_collision", "not_lifted", "thrown", "dropped")


def judge_lift(t: np.ndarray, object_pos: np.ndarray, rest_height: float,
               threshold: float = LIFT_THRESHOLD, hold_time: float = HOLD_TIME, *,
               held: np.ndarray | None = None, start_penetration: float = 0.0
               ) -> dict[str, Any]:
    """Judge a lift from the object's positions over time and whether the hand held it.

    Args:
        t: Times [s] (T,).
        object_pos: The object's centre (T, 3) [m].
        rest_height: Its height at rest [m].
        threshold: Rise that counts as up [m].
        hold_time: Time up and held without a break that counts as a success [s].
        held: Per time, whether the hand held the object (:func:`held_by_hand`); None
            takes it as held throughout (the judge of the object's height alone).
        start_penetration: The object's deepest penetration into other geometry at the
            start [m]; beyond :data:`START_PENETRATION` the trial fails.

    Returns:
        ``success``, ``max_lift`` [m], ``time_held`` [s] (the longest time up and held)
        and ``failure_reason`` (one of :data:`FAILURE_REASONS`, None on a success).
    """
    t = np.asarray(t, dtype=float)
    lift = np.asarray(object_pos, dtype=float)[:, 2] - rest_height
    in_hand = (np.ones(t.size, dtype=bool) if held is None
               else np.asarray(held, dtype=bool).reshape(t.size))
    lifted = lift >= threshold
    up = lifted & in_hand
    longest, start = 0.0, None
    for k in range(t.size):
        if up[k] and start is None:
            start = t[k]
        if start is not None and (not up[k] or k == t.size - 1):
            end = t[k] if up[k] else t[k - 1]
            longest = max(longest, float(end - start))
            start = None
    success = bool(longest >= hold_time - 1e-9)
    reason = None
    if start_penetration > START_PENETRATION:
        success, reason = False, "started_in_collision"
    elif not success:
        reason = ("not_lifted" if not lifted.any() else
                  "thrown" if (lifted & ~in_hand).any() else "dropped")
    return {"success": success, "max_lift": float(np.max(lift)) if lift.size else 0.0,
            "time_held": longest, "failure_reason": reason}


def held_by_hand(record: Mapping[str, np.ndarray], reach: float) -> np.ndarray:
    """Per control cycle of a loop's record, whether the hand holds the object: at least
    two of its geoms touch it (two fingers, or a finger and the palm), or its centre is
    within ``reach`` [m] of the palm (the hand's span and the object's own radius).

    Example:
        >>> record = {"hand_geoms": np.array([0, 2, 1, 0]),
        ...           "palm_distance": np.array([0.5, 0.1, 0.1, 3.0])}
        >>> held_by_hand(record, reach=0.25).tolist()
        [False, True, True, False]
    """
    return (np.asarray(record["hand_geoms"]) >= 2) | (
        np.asarray(record["palm_distance"], dtype=float) <= reach)


def hand_reach(robot: Any, obj: Any) -> float:
    """How far from the palm body's origin the hand can hold an object [m]: its farthest
    fingertip at the initial configuration, plus the object's bounding radius."""
    points = robot.hand_frame_keypoints()[list(robot.tip_points)]
    size = np.asarray(obj.size, dtype=float)
    radius = {"box": float(np.linalg.norm(size[:3])), "sphere": float(size[0]),
              "cylinder": float(np.hypot(size[0], size[1])),
              "capsule": float(size[0] + size[1]),
              "ellipsoid": float(np.max(size[:3]))}.get(obj.shape, float(np.max(size)))
    return float(np.max(np.linalg.norm(points, axis=1))) + radius


def surface_below_hand(trial: TrialModel, robot: Any, margin: float = 0.03) -> float | None:
    """Height [m] of the surface where the hand's lower edge goes in a side grasp: a ray
    cast down beside the object, on the robot's side of it (a table, not a post under
    the object). None when nothing is there."""
    import mujoco

    model = trial.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    position = np.asarray(trial.obj.position, dtype=float)
    radial = np.array([position[0], position[1], 0.0])
    radial = radial / max(np.linalg.norm(radial), 1e-9)
    normal = np.cross([0.0, 0.0, 1.0], radial)
    reach = float(np.max(trial.obj.size[:2])) if trial.obj.shape == "box" else float(
        trial.obj.size[0])
    origin = position - normal * (reach + margin)
    geomid = np.zeros(1, dtype=np.int32)
    distance = mujoco.mj_ray(model, data, origin, np.array([0.0, 0.0, -1.0]), None, 1,
                             model.body(trial.obj.name).id, geomid)
    return None if distance < 0 else float(origin[2] - distance)


def scaled_rest_position(obj: Any, position: np.ndarray, scale: float) -> np.ndarray:
    """Where ``obj``'s centre goes [m] to keep resting on its support when its size is
    scaled by ``scale``: its reach below its centre (along the world's vertical, standing
    or lying) scales with it.

    Example:
        >>> from qpretarget.sim import Scene
        >>> can = Scene.load("shadow_ur10_table").objects["can"]  # 115 mm tall, upright
        >>> round(float(scaled_rest_position(can, can.position, 1.1)[2] - can.position[2]), 5)
        0.00575
    """
    below = support_extent(obj.shape, obj.size, _quat_to_matrix(obj.quat),
                           np.array([0.0, 0.0, 1.0]))
    moved = np.asarray(position, dtype=float).copy()
    moved[2] += (scale - 1.0) * below
    return moved


def surface_heights(trial: TrialModel) -> Any:
    """``surface(x, y)``: the height [m] of the trial's static surface at (x, y), None
    where there is none (:func:`~qpretarget.sim.scene.static_surface_height`), for the
    demonstration's top grasp to keep the arm off the table."""
    import mujoco

    model = trial.model
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)

    def surface(x: float, y: float) -> float | None:
        hit = static_surface_height(model, data, x, y)
        return None if hit is None else hit[0]

    return surface


def rate_matched_params(spec: TrialSpec) -> dict[str, Any]:
    """The retargeter's parameters of a trial: ``spec.controller_params``, with the
    keypoint low-pass factor matched to the HPE rate (:attr:`TrialSpec.filter_rate`).

    Example:
        >>> spec = TrialSpec("ball", hpe_rate=5.0)
        >>> round(rate_matched_params(spec)["alpha"], 3)  # 0.2 at 30 Hz, matched
        0.738
        >>> rate_matched_params(TrialSpec("ball", hpe_rate=5.0, filter_rate=None))
        {}
    """
    from ..config import RetargeterConfig
    from ..filters import alpha_for_rate

    params = dict(spec.controller_params)
    if spec.filter_rate is None or "alpha" in params or spec.hpe_rate == spec.filter_rate:
        return params
    params["alpha"] = alpha_for_rate(float(RetargeterConfig().alpha), spec.hpe_rate,
                                     spec.filter_rate)
    return params


def world_frame_retargeter(robot: Any, controller: str, **params: Any) -> Retargeter:
    """A :class:`~qpretarget.Retargeter` whose HPE frame is the world frame.

    Simulated demonstrations are given in the scene's world, so the readings are not
    calibrated against the first one (the default of a live camera): the human palm's
    pose maps onto the robot's palm as it is.
    """
    retargeter = Retargeter(robot, controller=controller, **params)
    config = retargeter.config
    retargeter.preprocessor = Preprocessor(
        retargeter.robot, alpha=config.alpha, pose_alpha=config.pose_alpha,
        keypoint_filter=config.keypoint_filter, filter_params=dict(config.filter_params),
        hpe_to_world=(np.zeros(3), np.eye(3)))
    return retargeter


@dataclass
class TrialSpec:
    """Everything that makes a trial, so that a seed gives the same trial.

    Attributes:
        object: The scene's object grasped.
        controller: The registered controller's name.
        seed: Seed of every random draw (placement, size, hand, HPE noise).
        assist: Whether the grasp assist is on.
        assist_mode: Where it goes (:data:`~qpretarget.sim.assist.ASSIST_MODES`):
            ``"auto"`` in the controller's own QP for the QP controllers and on the
            command for the CLIK baseline, ``"qp"`` or ``"post"`` (a second QP on the
            command, as for the baseline) to choose.
        hpe_rate: HPE rate [Hz].
        noise_std: HPE coordinate noise [m].
        dropout: Fraction of HPE readings lost.
        control_rate: Control rate [Hz].
        timestep: Physics time step [s] (None: the scene's).
        position_jitter: Largest random shift of the object in x and y [m].
        scale_jitter: Largest relative change of the object's size.
        yaw_jitter: Largest random turn of a box about the vertical [rad].
        hand_length_jitter: Largest relative change of the human hand's length.
        assist_depth: The assist's press depth [m].
        assist_range: The assist's activation range [m].
        controller_params: Parameters of the controller.
        filter_rate: The HPE rate [Hz] the retargeter's keypoint low-pass factor
            (``alpha``, eq. 2, applied per reading) is meant for: at another ``hpe_rate``
            it is matched (:func:`~qpretarget.filters.alpha_for_rate`) so that it smooths
            over the same time, unless ``controller_params`` sets ``alpha``. None applies
            it per reading as configured (at 5 Hz, 0.2 lags 0.9 s instead of 0.15 s).
    """

    object: str
    controller: str = "qp-weighted"
    seed: int = 0
    assist: bool = False
    assist_mode: str = "auto"
    hpe_rate: float = 30.0
    noise_std: float = 0.002
    dropout: float = 0.05
    control_rate: float = 100.0
    timestep: float | None = None
    position_jitter: float = 0.02
    scale_jitter: float = 0.1
    yaw_jitter: float = 0.5
    hand_length_jitter: float = 0.05
    assist_depth: float = DEFAULT_DEPTH
    assist_range: float = DEFAULT_RANGE
    controller_params: dict[str, Any] = field(default_factory=dict)
    filter_rate: float | None = 30.0

    @property
    def name(self) -> str:
        """The trial's file name stem."""
        return (f"{self.controller}_{self.object}_{'assist' if self.assist else 'plain'}"
                f"_seed{self.seed}")


@dataclass
class TrialResult:
    """A trial's verdict, its record and the loop's timing."""

    spec: TrialSpec
    success: bool
    max_lift: float
    time_held: float
    contact_count: int
    rest_height: float
    record: dict[str, Any]
    stats: LoopStats
    trial: TrialModel
    demonstration: GraspDemonstration | None  # None for a recorded stream
    joint_names: list[str]
    #: Where the assist went: ``"qp"`` (the controller's QP), ``"post"`` (on its command),
    #: or None without it.
    assist_mode: str | None = None
    #: Why it failed (:data:`FAILURE_REASONS`), None on a success.
    failure_reason: str | None = None

    def assist_fingers(self) -> dict[str, dict[str, float | int]] | None:
        """What the assist did per finger (None without it): ``pressed_steps``,
        ``press_mm_max`` and ``press_mm_mean`` (how far inside the object the press asked
        the fingertip to go, while pressed), ``force_n_mean`` and ``force_n_max`` (the
        normal force the finger pressed the object with, while pressed)."""
        if not self.spec.assist:
            return None
        return _assist_fingers(self.record, FINGERS)

    def summary(self) -> dict[str, Any]:
        """The per-trial entry of ``results.json``."""
        return {"controller": self.spec.controller, "object": self.spec.object,
                "shape": self.trial.obj.shape,
                "seed": self.spec.seed, "assist": self.spec.assist,
                "hpe_rate": self.spec.hpe_rate, "success": self.success,
                "failure_reason": self.failure_reason,
                "max_lift": self.max_lift, "time_held": self.time_held,
                "contact_count": self.contact_count,
                "assist_steps": int(np.count_nonzero(self.record["assist_active"].any(axis=1))),
                "assist_mode": self.assist_mode,
                "assist_fingers": self.assist_fingers(),
                "controller_p99_us": self.stats.as_dict()["controller_p99_us"],
                "wall_time": self.stats.wall_time}


def _assist_fingers(record: Mapping[str, Any], fingers: Sequence[str]
                    ) -> dict[str, dict[str, float | int]]:
    """Per finger: the control steps it was pressed, how far inside the object its press
    asked the fingertip to go (largest and mean while pressed) [mm], and the normal force
    it pressed the object with while pressed (mean and largest) [N]."""
    summary: dict[str, dict[str, float | int]] = {}
    for column, finger in enumerate(fingers):
        pressed = np.asarray(record["assist_active"])[:, column]
        depth = np.asarray(record["press_depth"])[pressed, column] * 1e3
        force = np.asarray(record["finger_force"])[pressed, column]
        summary[finger] = {
            "pressed_steps": int(np.count_nonzero(pressed)),
            "press_mm_max": round(float(depth.max()), 3) if depth.size else 0.0,
            "press_mm_mean": round(float(depth.mean()), 3) if depth.size else 0.0,
            "force_n_mean": round(float(force.mean()), 3) if force.size else 0.0,
            "force_n_max": round(float(force.max()), 3) if force.size else 0.0}
    return summary


def run_grasp_trial(scene: Scene, spec: TrialSpec, plan: GraspPlan | None = None,
                    keypoints: tuple[np.ndarray, np.ndarray] | None = None,
                    object_pose: tuple[np.ndarray, np.ndarray] | None = None) -> TrialResult:
    """Run one grasp-and-lift trial.

    Args:
        scene: The scene (:class:`~qpretarget.sim.Scene`).
        spec: What to run (:class:`TrialSpec`).
        plan: The demonstration's timing and geometry.
        keypoints: A recorded stream ``(t, keypoints)`` in the scene's world frame to use
            instead of a synthetic demonstration (with ``object_pose``).
        object_pose: The object's position and (w, x, y, z) orientation for a recorded
            stream (default: where the scene puts it).
    """
    rng = np.random.default_rng(spec.seed)
    obj = scene.objects.get(spec.object)
    if obj is None:
        raise InvalidParameter(f"The scene {scene.name} has no object {spec.object!r}; it has "
                               f"{', '.join(sorted(scene.objects))}.", parameter="object")
    if keypoints is None:
        shift = rng.uniform(-spec.position_jitter, spec.position_jitter, 2)
        scale = float(rng.uniform(1 - spec.scale_jitter, 1 + spec.scale_jitter))
        yaw = float(rng.uniform(-spec.yaw_jitter, spec.yaw_jitter)) if obj.shape == "box" else 0.0
        position = scaled_rest_position(obj, obj.position + np.array([shift[0], shift[1], 0.0]),
                                        scale)
        trial = scene.trial_model(spec.object, position=[float(v) for v in position], yaw=yaw,
                                  scale=scale)
    else:
        pose_position = obj.position if object_pose is None else object_pose[0]
        pose_quat = None if object_pose is None else object_pose[1]
        trial = scene.trial_model(spec.object, position=[float(v) for v in pose_position],
                                  quat=None if pose_quat is None else
                                  [float(v) for v in pose_quat])
    robot = scene.robot_model()
    retargeter = world_frame_retargeter(robot, spec.controller,
                                        **rate_matched_params(spec))
    if keypoints is None:
        hand = HumanHand(0.19 * float(rng.uniform(1 - spec.hand_length_jitter,
                                                  1 + spec.hand_length_jitter)))
        demonstration = grasp_demonstration(robot, trial.obj, trial.obj.position,
                                            trial.obj.quat, plan, hand,
                                            seed=int(rng.integers(2**31)),
                                            support_height=surface_below_hand(trial, robot),
                                            surface=surface_heights(trial))
        hpe_t, frames = demonstration.hpe(rate=spec.hpe_rate, noise_std=spec.noise_std,
                                          dropout=spec.dropout,
                                          seed=int(rng.integers(2**31)))
    else:
        hpe_t, frames = (np.asarray(keypoints[0], dtype=float),
                         np.asarray(keypoints[1], dtype=float))
        demonstration = None
    simulation = Simulation(trial, timestep=spec.timestep)
    assist, mode = None, None
    if spec.assist:
        assist = GraspAssist(robot, trial.model, trial.obj.geom, depth=spec.assist_depth,
                             activation_range=spec.assist_range)
        mode = assist_mode(spec.assist_mode, retargeter.controller)
        if mode == "qp":
            assist.attach(retargeter.controller)
    loop = SimulationLoop(simulation, retargeter, spec.control_rate, assist=assist)
    stats, record = loop.run(hpe_t, frames)
    t = record["t"]
    # Resting height: where the object settled before the hand came near (the first
    # half second, or the first tenth of a recorded stream).
    settle = t <= (demonstration.phases["hold"][1] if demonstration else 0.1 * t[-1])
    rest = float(np.median(record["object_pos"][settle, 2])) if settle.any() else float(
        trial.obj.position[2])
    verdict = judge_lift(t, record["object_pos"], rest,
                         held=held_by_hand(record, hand_reach(robot, trial.obj)),
                         start_penetration=float(record["start_penetration"]))
    if demonstration is not None:
        at = int(np.searchsorted(t, demonstration.phases["lift"][1]))
    else:
        at = int(np.argmax(record["object_pos"][:, 2]))
    contact_count = int(record["contacts"][min(at, t.size - 1)])
    return TrialResult(spec, verdict["success"], verdict["max_lift"], verdict["time_held"],
                       contact_count, rest, record, stats, trial, demonstration,
                       list(robot.joint_names), mode, verdict["failure_reason"])


def trial_arrays(result: TrialResult) -> dict[str, Any]:
    """The arrays of a trial file (see :func:`save_trial`)."""
    record = result.record
    return {
        "t": record["t"], "q": record["q"], "joint_names": np.asarray(result.joint_names),
        "ctrl": record["ctrl"], "object_pos": record["object_pos"],
        "object_quat": record["object_quat"], "object_joint": np.asarray(result.trial.obj.joint),
        "model_xml": np.asarray(result.trial.xml),
        "model_assets": zip_files(result.trial.assets), "keypoints": record["keypoints"],
        "qpos": record["qpos"], "command": record["command"], "contacts": record["contacts"],
        "assist_active": record["assist_active"], "hand_geoms": record["hand_geoms"],
        "palm_contact": record["palm_contact"], "palm_distance": record["palm_distance"],
        "press_depth": record["press_depth"], "finger_force": record["finger_force"],
        "start_penetration": np.asarray(float(record["start_penetration"])),
        "failure_reason": np.asarray(result.failure_reason or ""),
        "controller": np.asarray(result.spec.controller),
        "object": np.asarray(result.spec.object), "seed": np.asarray(result.spec.seed),
        "success": np.asarray(result.success), "max_lift": np.asarray(result.max_lift),
        "time_held": np.asarray(result.time_held),
        "contact_count": np.asarray(result.contact_count),
        "assist": np.asarray(result.spec.assist), "rest_height": np.asarray(result.rest_height),
        "settings": np.asarray(json.dumps(_settings(result))),
    }


def _settings(result: TrialResult) -> dict[str, Any]:
    spec = result.spec
    settings: dict[str, Any] = {key: value for key, value in spec.__dict__.items()
                                if isinstance(value, (int, float, str, bool, type(None)))}
    settings["controller_params"] = {k: v for k, v in spec.controller_params.items()
                                     if isinstance(v, (int, float, str, bool))}
    settings["trial"] = result.trial.settings
    settings["physics_timestep"] = float(result.trial.model.opt.timestep)
    if result.demonstration is not None:
        settings["phases"] = result.demonstration.phases
        settings["contact_closure"] = {
            k: (None if not np.all(np.isfinite(v)) else np.asarray(v).tolist())
            for k, v in result.demonstration.contact.items()}
    return settings


def save_trial(result: TrialResult, path: str | Path) -> Path:
    """Write a trial file (``.npz``): the record, the verdict and the model simulated.

    Keys: ``t`` (T,), ``q`` (T, nq robot) in the order of ``joint_names``, ``ctrl``
    (T, nu), ``object_pos`` (T, 3), ``object_quat`` (T, 4, w x y z), ``object_joint``,
    ``model_xml`` (compiles with ``mujoco.MjModel.from_xml_string``, given the files of
    ``model_assets``, a zip archive as in OUT.npz, empty for a scene of primitives),
    ``keypoints``
    (T, 21, 3, the latest human reading in the world, NaN where none), ``qpos`` (T, nq of
    the scene), ``command`` (the robot joint command after the assist), ``contacts``,
    ``assist_active`` (T, 5), ``press_depth`` (T, 5) [m] and ``finger_force`` (T, 5) [N]
    (per finger: how far inside the object the assist's press asks the fingertip to go, and
    the normal force it presses the object with; zeros without the assist), the scalars
    ``controller``, ``object``, ``seed``, ``success``, ``max_lift``, ``time_held``,
    ``contact_count``, ``assist``, ``rest_height``, and ``settings`` (JSON).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = trial_arrays(result)
    return write_with(path, lambda stream: np.savez_compressed(stream, **arrays))


def load_trial(path: str | Path) -> Mapping[str, Any]:
    """Read a trial file into a dict of arrays (scalars as Python values)."""
    with np.load(path, allow_pickle=False) as data:
        return {key: (data[key].item() if data[key].ndim == 0 else data[key])
                for key in data.files}
