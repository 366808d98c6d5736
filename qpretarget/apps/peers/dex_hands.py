"""Any hand against dex-retargeting's position retargeting, each with the hand's own config.

:mod:`qpretarget.apps.peers.dex_retargeting` compares on the Menagerie Shadow Hand with our
scaled palm-frame targets. This module compares on any hand dex-retargeting ships a
position config for (Allegro, LEAP, Inspire, Shadow in ``shared/peers``), the way
dex-retargeting runs it: its URDF on a floating base (six dummy joints at the root, the
config's ``add_dummy_free_joint``), the human points in its wrist/MANO frame, no scaling.
Our side loads the same URDF with the same map (:meth:`~qpretarget.models.KeypointMap.\
from_dex_retargeting`, ``load_model``), so both solve the same kinematics for the same
target links.

Decisions:

* **Identical input.** The reading goes once through our :class:`~qpretarget.preprocess.
  Preprocessor` (the one a :class:`~qpretarget.Retargeter` of the hand builds): on a floating
  hand without palm points that is dex-retargeting's wrist frame,
  ``(p - wrist) R OPERATOR_TO_MANO`` (:func:`~qpretarget.registration.wrist_frame_transform`)
  and no scaling. Those ``hand_points`` (N, 21, 3) are the input of both: dex gets
  ``hand_points[k][human_indices]`` as its ``ref_value`` (which it casts to float32), and our
  rows call ``Retargeter.update`` on the raw reading, which makes the same points again
  (checked every frame: ``input_max_diff_m``, 0.0 when identical).
* **Filtering.** None by default (``alpha`` 1.0), as the offline configs ship
  (``low_pass_alpha: 1``). With ``alpha`` < 1 the keypoints are filtered by our low-pass
  before the frame transform and both methods get the filtered points; dex's own output
  filter is always turned off (``low_pass_alpha`` set to 1 when a config has another), so
  nobody is filtered twice.
* **Steps per frame.** Our controller rows take ``steps_per_frame`` control steps per frame
  (default 1, ``dt`` = one frame period): one solve per frame, as dex's one ``retarget()``.
  The ``defaults`` row is a ``Retargeter`` at its defaults (controller, solver and its
  100 Hz control rate: 3 or 4 steps of 10 ms per 30 Hz frame), fed the same input.
* **Times.** Ours: ``Retargeter.update`` (the pre-processing of the raw reading) plus the
  frame's steps; dex: its ``retarget()`` only (its wrist-frame transform is not timed). The
  garbage collector is paused within a frame. Rows run in turn in blocks of 20 frames, the
  first frame of a block untimed, as in the stream benchmark.
* **Errors.** Per frame, each method's robot points by forward kinematics of its own q, in
  the frame it was given the targets in, against the targets: ours (MuJoCo) in the frame
  its controller anchors them in (the floating root body at home,
  :meth:`~qpretarget.models.RobotModel.home_frame_pose`), dex's (pinocchio) in its URDF's
  root link frame. ``tip_error_mm`` is over the tips the config names, ``targets_error_mm``
  over all its target links. The two frames agree for Allegro, LEAP and Inspire (dex's q
  mapped onto our model by joint name, its dummy joints onto our ``base_*``, gives its own
  link positions to 1e-13 mm: ``dex_fk_residual_mm``); the Shadow URDF's root link
  ``world`` holds the forearm through a fixed joint turned 90 deg about z, which MuJoCo
  fuses away, so our root frame is the forearm's, 90 deg from dex's
  (``root_frame_rotation_deg``): the same numbers are targets turned by 90 deg for the
  two, which a free base takes up (ours starts 90 deg off and turns).
* **Limits and couplings.** Violations are counted (strictly) against the URDF's limits (our
  model's, which are the URDF's; the floating base has none): every control step of ours,
  every output of dex. ``coupling_residual`` is :meth:`~qpretarget.models.RobotModel.\
coupling_residual` of each method's q: the URDF's mimic joints (Inspire), for dex too.
* **Start.** dex starts as it ships (``SeqRetargeting``: the middle of its joint ranges, the
  base at zero); ``peer_start="ours"`` starts it from our initial configuration instead.

Example:
    >>> hand_name("shared/peers/dex_retargeting_configs/offline_allegro_hand_right.yml")
    'allegro_hand_right'
"""

from __future__ import annotations

import gc
import time
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml  # type: ignore[import-untyped, unused-ignore]

from ...exceptions import InvalidParameter, PeerAssetsNotFound, PeerNotInstalled
from ...metrics import joint_limit_violations, joint_smoothness
from ...models import KeypointMap, RobotModel, load_model
from ...urdf import FLOATING_BASE_JOINTS
from ..bench import block_schedule, cpu_name, markdown_table, versions
from ..bench_stream import PEERS_INSTALL, _jsonable, preset_steps, shifted_geometric_mean
from ..shared import LANDMARKS, find_shared
from .dex_retargeting import PEER_PACKAGES, PIP_COMMAND, dex_retargeting_available

#: Where dex-retargeting's configs and URDFs are, relative to the shared folder.
CONFIGS_IN_SHARED = Path("peers", "dex_retargeting_configs")
URDFS_IN_SHARED = Path("peers", "dex_urdf", "robots", "hands")
#: The position configs of the shared folder, by hand.
DEX_HAND_CONFIGS: dict[str, str] = {
    hand: f"offline_{hand}_hand_right.yml" for hand in ("allegro", "leap", "inspire", "shadow")}
#: dex-retargeting's dummy free joints (``yourdfpy.DUMMY_JOINT_NAMES``), in order: the same
#: chain (x, y, z slides, then x, y, z hinges, each about the frame so far) as our
#: floating base's six joints (:data:`~qpretarget.urdf.FLOATING_BASE_JOINTS`).
DEX_DUMMY_JOINTS: tuple[str, ...] = tuple(
    [f"dummy_{a}_translation_joint" for a in "xyz"] + [f"dummy_{a}_rotation_joint" for a in "xyz"])
#: The peer's row name.
DEX_METHOD = "dex-position"
#: Our rows by default, and their solver.
DEFAULT_CONTROLLERS: tuple[str, ...] = ("qp-weighted",)
DEFAULT_SOLVER = "daqp"
#: Frames per block of a row, and untimed frames at the start of each block.
BLOCK_FRAMES = 20
BLOCK_COLD_FRAMES = 1
#: The issue's goals for our one-step row against dex.
GOAL_SPEEDUP = 10.0
GOAL_COUPLING = 1e-6
#: Where dex may start: as it ships, or at our initial configuration.
PEER_STARTS = ("dex", "ours")
#: The synthetic fallback stream (no real landmarks found).
SYNTHETIC_RATE, SYNTHETIC_DURATION, SYNTHETIC_NOISE = 30.0, 20.0, 0.001


def hand_name(config: str | Path) -> str:
    """A short label of a config's hand: its file name without ``offline_``/``teleop_``.

    Example:
        >>> hand_name("teleop_leap_hand_right.yml")
        'leap_hand_right'
    """
    stem = Path(config).stem
    for prefix in ("offline_", "teleop_"):
        if stem.startswith(prefix):
            return stem[len(prefix):]
    return stem


def _read_settings(path: Path) -> dict[str, Any]:
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return {}
    settings = data.get("retargeting") if isinstance(data, dict) else None
    return dict(settings) if isinstance(settings, dict) else {}


def configs_dir(shared: str | Path | None = None) -> Path | None:
    """The shared folder's ``peers/dex_retargeting_configs``, if it is there.

    Example:
        >>> configs_dir("/no/such/folder") is None
        True
    """
    root = find_shared(CONFIGS_IN_SHARED / DEX_HAND_CONFIGS["allegro"], shared)
    return root / CONFIGS_IN_SHARED if root is not None else None


def find_dex_config(model: str | Path | None, dex_config: str | Path | None = None,
                    search: str | Path | None = None) -> Path | None:
    """The dex-retargeting position config to compare a ``--model`` on, or None.

    In order: ``dex_config`` when given; ``model`` itself when it is a YAML file; for a
    URDF or MJCF file, the position config among the ``*.yml`` of ``search`` (default: the
    shared folder's ``peers/dex_retargeting_configs``) whose ``urdf_path`` has the model's
    file name (a URDF) or stem (an MJCF converted from it, ``allegro_hand_right.xml``).
    None for anything else (a built-in name, an MJCF of no config: the stream benchmark's
    own models).

    Raises:
        InvalidParameter: ``dex_config`` is not a file, or several position configs name
            the model's file.

    Example:
        >>> find_dex_config("shadow_hand") is None
        True
        >>> find_dex_config("hand.urdf", search="/no/such/folder") is None
        True
        >>> find_dex_config("offline_allegro_hand_right.yml").name
        'offline_allegro_hand_right.yml'
    """
    if dex_config is not None:
        path = Path(dex_config)
        if not path.is_file():
            raise InvalidParameter(f"No such dex-retargeting config: {str(path)!r}.",
                                   parameter="dex_config")
        return path
    if model is None:
        return None
    path = Path(model)
    suffix = path.suffix.lower()
    if suffix in (".yml", ".yaml"):
        return path
    if suffix not in (".urdf", ".xml"):
        return None
    folder = Path(search) if search is not None else configs_dir()
    if folder is None or not folder.is_dir():
        return None
    found = []
    for candidate in sorted(folder.glob("*.yml")):
        settings = _read_settings(candidate)
        urdf = Path(str(settings.get("urdf_path", "")))
        if str(settings.get("type", "")).lower() != "position":
            continue
        if (urdf.name == path.name) if suffix == ".urdf" else (urdf.stem == path.stem):
            found.append(candidate)
    if len(found) > 1:
        raise InvalidParameter(
            f"Several position configs name {path.name}: {', '.join(p.name for p in found)}; "
            "choose one with --dex-config.", parameter="dex_config")
    return found[0] if found else None


def config_urdf_dir(config: str | Path, urdf_dir: str | Path | None = None) -> Path:
    """The folder a config's relative ``urdf_path`` resolves against.

    ``urdf_dir`` when given; else the first of: the config's own folder, the
    ``dex_urdf/robots/hands`` beside a config kept in a ``peers/dex_retargeting_configs``
    folder, the shared folder's (:func:`~qpretarget.apps.shared.find_shared`) that holds
    the file. An absolute ``urdf_path`` needs none (the config's folder is returned).

    Raises:
        PeerAssetsNotFound: No such folder holds the URDF.

    Example:
        >>> import tempfile
        >>> scratch = tempfile.TemporaryDirectory()
        >>> folder = Path(scratch.name)
        >>> (folder / "hands" / "h").mkdir(parents=True)
        >>> _ = (folder / "hands" / "h" / "h.urdf").write_text("<robot name='h'/>")
        >>> _ = (folder / "c.yml").write_text("retargeting: {urdf_path: h/h.urdf}")
        >>> config_urdf_dir(folder / "c.yml", urdf_dir=folder / "hands").name
        'hands'
        >>> _ = (folder / "hands" / "c.yml").write_text("retargeting: {urdf_path: h/h.urdf}")
        >>> config_urdf_dir(folder / "hands" / "c.yml") == (folder / "hands").resolve()
        True
        >>> scratch.cleanup()
    """
    config = Path(config)
    if urdf_dir is not None:
        return Path(urdf_dir).resolve()
    relative = Path(str(_read_settings(config).get("urdf_path", "")))
    if not relative.parts:
        raise InvalidParameter(f"The dex-retargeting config {config} names no urdf_path.",
                               parameter="dex_config")
    if relative.is_absolute():
        return config.parent.resolve()
    shared = find_shared(URDFS_IN_SHARED / relative)
    candidates = [config.parent, config.parent.parent / "dex_urdf" / "robots" / "hands",
                  *([shared / URDFS_IN_SHARED] if shared is not None else [])]
    for candidate in candidates:
        if (candidate / relative).is_file():
            return candidate.resolve()
    raise PeerAssetsNotFound(
        f"The URDF {relative} of {config} is in none of {', '.join(map(str, candidates))}. "
        "Give its folder (urdf_dir=, --dex-urdf-dir) or set QPRETARGET_SHARED.")


@dataclass
class HandStream:
    """The readings of one comparison, and the targets both methods get from them.

    Attributes:
        config: The dex-retargeting position config.
        urdf_dir: The folder its ``urdf_path`` resolves against.
        robot: Our model of the hand (its URDF, or ``model``, with the config's map).
        t: (N,) times of the readings that gave targets [s].
        keypoints: (N, 21, 3) those raw readings (what our rows' ``update`` gets).
        hand_points: (N, 21, 3) their targets in the wrist frame [m] (what both track).
        human_indices: The keypoints dex's ``ref_value`` takes, in its target-link order.
        alpha: Our keypoint filter (1: none).
        rate: Frame rate of the readings [Hz].
        source: What the readings are, in words.
        skipped: Readings the pre-processing skipped (left out of the stream).
        notes: What the report should say about the stream.
    """

    config: Path
    urdf_dir: Path
    robot: RobotModel
    t: np.ndarray
    keypoints: np.ndarray
    hand_points: np.ndarray
    human_indices: tuple[int, ...]
    alpha: float
    rate: float
    source: str
    skipped: int = 0
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def hand(self) -> str:
        """The hand's label (:func:`hand_name` of the config)."""
        return hand_name(self.config)


def _readings(frames: int | None, shared: str | Path | None,
              config: Path) -> tuple[np.ndarray, np.ndarray, str, list[str]]:
    """The real landmarks of the shared folder, else the synthetic stream."""
    from ...io import read_keypoints

    root = find_shared(LANDMARKS, shared)
    parents = config.resolve().parents
    if root is None and shared is None and len(parents) > 2 \
            and (parents[2] / LANDMARKS).is_file():
        root = parents[2]  # the shared folder the config is kept in (peers/..._configs)
    if root is not None:
        sequence = read_keypoints(root / LANDMARKS)
        rate = float(1.0 / np.median(np.diff(sequence.t))) if len(sequence.t) > 1 else 30.0
        source = f"real MediaPipe landmarks ({LANDMARKS}, {len(sequence.t)} frames at {rate:g} Hz)"
        return sequence.t[:frames], sequence.keypoints[:frames], source, []
    from ...synth import sample_hpe, slow_trajectory

    trajectory = slow_trajectory(duration=SYNTHETIC_DURATION, seed=0)
    t, keypoints = sample_hpe(trajectory, rate=SYNTHETIC_RATE, noise_std=SYNTHETIC_NOISE,
                              seed=0)
    return t[:frames], keypoints[:frames], (
        f"synthetic slow trajectory (qpretarget.synth, {SYNTHETIC_RATE:g} Hz, "
        f"{SYNTHETIC_NOISE * 1e3:g} mm noise)"), [
        "synthetic stream: the real landmarks of ../shared were not found (set "
        "QPRETARGET_SHARED to use them)"]


def record_hand_stream(config: str | Path, model: str | Path | None = None,
                       frames: int | None = None, alpha: float = 1.0,
                       urdf_dir: str | Path | None = None,
                       shared: str | Path | None = None) -> HandStream:
    """Load the hand of a position config and record the targets of the reading stream.

    Args:
        config: A dex-retargeting position config with ``add_dummy_free_joint: true``.
        model: Our model of the hand (a URDF or MJCF with the URDF's link and joint names);
            default: the config's URDF.
        frames: Use only the first ``frames`` readings.
        alpha: Our keypoint low-pass (1.0: no filter, as the offline configs ship).
        urdf_dir: The folder of the config's URDFs (see :func:`config_urdf_dir`).
        shared: The shared folder of the real landmarks (default: found); without one, a
            synthetic stream.

    Raises:
        InvalidParameter: Not a position config, no floating base, bad ``frames``, or no
            reading gave targets.
        InvalidKeypointMap: A malformed config.
        PeerAssetsNotFound: The URDF is not found.

    Example:
        >>> stream = record_hand_stream("offline_allegro_hand_right.yml")  # doctest: +SKIP
        >>> stream.robot.floating_base, stream.hand_points.shape[1:]  # doctest: +SKIP
        (True, (21, 3))
    """
    from ...dex_retargeting import read_dex_retargeting_config
    from ...retarget import Retargeter

    if frames is not None and int(frames) < 1:
        raise InvalidParameter(f"frames must be >= 1, got {frames}.")
    config = Path(config)
    if not config.is_file():
        raise InvalidParameter(f"No such dex-retargeting config: {str(config)!r}.",
                               parameter="dex_config")
    root = config_urdf_dir(config, urdf_dir)
    parsed = read_dex_retargeting_config(config, root)
    if parsed.kind != "position":
        raise InvalidParameter(
            f"{config.name} is a {parsed.kind} config; the comparison runs dex-retargeting's "
            "position retargeting: give a position config (offline_*.yml).")
    if not parsed.floating_base:
        raise InvalidParameter(
            f"{config.name} has no add_dummy_free_joint: true; the comparison runs the hand "
            "on its floating base in dex-retargeting's wrist frame, as the offline configs do.")
    kmap = KeypointMap.from_dex_retargeting(config, urdf_dir=root)
    notes: list[str] = []
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        robot = load_model(str(model) if model is not None else str(kmap.model), kmap)
    notes += [f"model warning: {str(w.message).splitlines()[0][:160]}" for w in caught]
    t, keypoints, source, stream_notes = _readings(frames, shared, config)
    preprocessor = Retargeter(robot, alpha=alpha).preprocessor
    kept, points = [], []
    for k in range(len(t)):
        targets = preprocessor.process(keypoints[k], float(t[k]))
        if targets is not None:
            kept.append(k)
            points.append(targets.hand_points.copy())
    if not points:
        raise InvalidParameter(f"{source}: no reading gave targets (skipped: "
                               f"{dict(preprocessor.stats.skipped)}).")
    rate = float(1.0 / np.median(np.diff(t))) if len(t) > 1 else SYNTHETIC_RATE
    return HandStream(config, root, robot, np.asarray(t)[kept], np.asarray(keypoints)[kept],
                      np.stack(points), tuple(index for _, index in parsed.target_links),
                      float(alpha), rate, source, preprocessor.stats.skipped_total,
                      notes + stream_notes)


@dataclass
class MethodRun:
    """One method's run on a :class:`HandStream`.

    Attributes:
        method: ``"qp-weighted"`` (a controller's name) or ``"dex-position"``.
        solver: The QP solver, or ``"-"``.
        steps_per_frame: Our control steps of each frame (None for dex).
        frame_time_s: (N,) per frame [s]: ours update + steps, dex ``retarget()``; NaN when
            untimed.
        update_time_s: (N,) our ``Retargeter.update`` alone (NaN for dex and untimed frames).
        q: (N, nq) the configuration after each frame, in our joint order.
        q_all: (M, nq) every configuration output (ours: each step's; dex: each frame's).
        inputs: (N, n, 3) the targets the method was given each frame (ours: the
            Retargeter's ``hand_points``, 21 points; dex: its ``ref_value``).
        reached: (N, 21, 3) the robot's points by the method's own kinematics, in the frame
            it was given the targets in (dex: NaN but for its target links).
        stats: Counters (steps, solver iterations, failed solves; dex: FK residual).
        settings: What was run, in words and numbers.
    """

    method: str
    solver: str
    steps_per_frame: np.ndarray | None
    frame_time_s: np.ndarray
    update_time_s: np.ndarray
    q: np.ndarray
    q_all: np.ndarray
    inputs: np.ndarray
    reached: np.ndarray
    stats: dict[str, Any] = field(default_factory=dict)
    settings: dict[str, Any] = field(default_factory=dict)
    defaults: bool = False

    @property
    def label(self) -> str:
        """``controller/solver`` with the steps per frame, or the peer's name.

        Example:
            >>> nothing = np.zeros((2, 1))
            >>> run = MethodRun("qp-weighted", "daqp", np.ones(2), np.zeros(2), np.zeros(2),
            ...                 nothing, nothing, nothing, nothing)
            >>> run.label
            'qp-weighted/daqp, 1 step/frame'
        """
        if self.steps_per_frame is None:
            return self.method
        mean = float(np.mean(self.steps_per_frame)) if len(self.steps_per_frame) else 0.0
        steps = f"{mean:g} step/frame" if mean == 1 else f"{mean:.3g} steps/frame"
        return f"{self.method}/{self.solver}, {steps}" + (" (defaults)" if self.defaults else "")


def _paused(function: Callable[[], Any]) -> tuple[Any, float]:
    """Call ``function`` with the garbage collector paused; its result and wall time [s]."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        started = time.perf_counter()
        result = function()
        return result, time.perf_counter() - started
    finally:
        if enabled:
            gc.enable()


class _Ours:
    """A Retargeter of ours replayed frame by frame: update, then the frame's steps."""

    def __init__(self, stream: HandStream, controller: str | None, solver: str | None,
                 steps_per_frame: int | None):
        from ...control import CONTROLLERS, QPController
        from ...retarget import Retargeter

        params: dict[str, Any] = {}
        if controller is not None and issubclass(CONTROLLERS[controller], QPController):
            params["solver"] = solver or DEFAULT_SOLVER
        self.retargeter = (Retargeter(stream.robot, alpha=stream.alpha) if controller is None
                           else Retargeter(stream.robot, controller=controller,
                                           alpha=stream.alpha, **params))
        self.defaults = controller is None
        self.method = str(self.retargeter.settings["controller"])
        self.solver = str(getattr(self.retargeter.controller, "solver", None) or "-")
        count = len(stream)
        if steps_per_frame is None:
            rate = float(self.retargeter.control_rate)
            self.steps = preset_steps(count, stream.rate, rate)
            self.dt = 1.0 / rate
        else:
            self.steps = np.full(count, int(steps_per_frame))
            self.dt = 1.0 / (stream.rate * int(steps_per_frame))
        self.stream = stream
        self.retargeter.reset()
        nq = stream.robot.nq
        self.frame_time = np.full(count, np.nan)
        self.update_time = np.full(count, np.nan)
        self.q = np.zeros((count, nq))
        self.q_all: list[np.ndarray] = []
        self.inputs = np.full((count, 21, 3), np.nan)

    def frame(self, k: int, timed: bool) -> None:
        retargeter, stream = self.retargeter, self.stream
        steps = int(self.steps[k])

        def run() -> tuple[float, list[np.ndarray]]:
            started = time.perf_counter()
            retargeter.update(stream.keypoints[k], float(stream.t[k]))
            updated = time.perf_counter() - started
            return updated, [retargeter.step(self.dt) for _ in range(steps)]

        (updated, qs), elapsed = _paused(run)
        if timed:
            self.frame_time[k], self.update_time[k] = elapsed, updated
        self.q_all += [q.copy() for q in qs]
        self.q[k] = retargeter.q
        if retargeter.targets is not None:
            self.inputs[k] = retargeter.targets.hand_points

    def result(self) -> MethodRun:
        stats = self.retargeter.controller.stats
        q_all = np.array(self.q_all) if self.q_all else self.q.copy()
        settings = {
            "alpha": self.stream.alpha, "dt_s": self.dt,
            "control_rate_hz": (float(self.retargeter.control_rate) if self.defaults else
                                self.stream.rate * float(self.steps[0])),
            "point_frame": self.retargeter.controller.point_frame,
            "registration": self.retargeter.preprocessor.registration,
            "timed": "Retargeter.update + the frame's steps (GC paused)",
            "defaults": self.defaults,
        }
        return MethodRun(
            self.method, self.solver, self.steps, self.frame_time, self.update_time, self.q,
            q_all, self.inputs, self.retargeter.controller.reached_points(self.q),
            {"steps": int(stats.steps), "solver_iterations": int(stats.solver_iterations),
             "failed_solves": int(stats.failed_solves)}, settings, defaults=self.defaults)


class _Dex:
    """dex-retargeting's SeqRetargeting of the config, with the index map to our model."""

    def __init__(self, stream: HandStream, start: str):
        reason = dex_retargeting_available()
        if reason is not None:
            raise PeerNotInstalled("dex-retargeting", reason.split(";")[0], PIP_COMMAND)
        from dex_retargeting.retargeting_config import RetargetingConfig

        robot = stream.robot
        self.stream, self.start = stream, start
        settings = _read_settings(stream.config)
        alpha = settings.get("low_pass_alpha", 0.1)
        # Its output filter off (the offline configs ship it off): filtering is the input's.
        self.changes = {} if alpha == 1 else {"low_pass_alpha": 1.0}
        previous = RetargetingConfig._DEFAULT_URDF_DIR
        RetargetingConfig.set_default_urdf_dir(str(stream.urdf_dir))
        try:
            config = RetargetingConfig.load_from_file(stream.config, dict(self.changes))
            self.urdf_path = Path(config.urdf_path)
            self.retargeting = config.build()
        finally:
            # set_default_urdf_dir is global state of dex-retargeting; leave it as found.
            RetargetingConfig._DEFAULT_URDF_DIR = previous
        optimizer = self.retargeting.optimizer
        self.optimizer, self.pin = optimizer, optimizer.robot
        self.names = list(self.retargeting.joint_names)
        to_ours = dict(zip(DEX_DUMMY_JOINTS, FLOATING_BASE_JOINTS, strict=True))
        missing = [n for n in self.names if to_ours.get(n, n) not in robot.joint_names]
        if missing:
            raise InvalidParameter(
                f"dex-retargeting's joints {missing} are not in our model {robot.name}: the "
                "model must be the config's URDF (or an MJCF with its joint names).")
        self.cols = np.array([robot.joint_names.index(to_ours.get(n, n)) for n in self.names])
        self.human_indices = np.asarray(optimizer.target_link_human_indices, dtype=int)
        if tuple(self.human_indices.tolist()) != stream.human_indices:
            raise InvalidParameter("dex-retargeting reads other keypoints than our map of "
                                   f"{stream.config.name}: {self.human_indices.tolist()}.")
        if start == "ours":
            self.retargeting.set_qpos(robot.initial_q()[self.cols].astype(np.float32))
        self.fixed = np.zeros(len(optimizer.idx_pin2fixed), dtype=np.float32)
        count = len(stream)
        self.frame_time = np.full(count, np.nan)
        self.dex_q = np.zeros((count, self.pin.dof))
        self.inputs = np.zeros((count, len(self.human_indices), 3))

    def frame(self, k: int, timed: bool) -> None:
        ref = self.stream.hand_points[k][self.human_indices]
        self.inputs[k] = ref
        self.dex_q[k], elapsed = _paused(lambda: self.retargeting.retarget(ref, self.fixed))
        if timed:
            self.frame_time[k] = elapsed

    def our_q(self) -> np.ndarray:
        q = np.repeat(self.stream.robot.initial_q()[None], len(self.dex_q), axis=0)
        q[:, self.cols] = self.dex_q
        return q

    def own_points(self, dex_q: np.ndarray) -> np.ndarray:
        """(N, 21, 3) dex's target links by its own kinematics (pinocchio) at ``dex_q``, in
        its root frame: the frame it was given the targets in. NaN for the keypoints it
        has no link for."""
        points = np.full((len(dex_q), 21, 3), np.nan)
        links = self.optimizer.target_link_indices
        for k, q in enumerate(dex_q):
            self.pin.compute_forward_kinematics(q)
            points[k, self.human_indices] = [self.pin.get_link_pose(i)[:3, 3] for i in links]
        return points

    def root_frames(self) -> dict[str, float]:
        """How dex's root frame and ours (:meth:`~qpretarget.models.RobotModel.\
home_frame_pose`) place the same hand, the base at zero, the fingers at the last output:
        the largest distance of the target links, and the Kabsch rotation between them."""
        dex_q = self.dex_q[-1].copy()
        dex_q[[self.names.index(n) for n in DEX_DUMMY_JOINTS if n in self.names]] = 0.0
        rows = list(self.human_indices)
        own = self.own_points(dex_q[None])[0, rows]
        q = self.stream.robot.initial_q()
        q[self.cols] = dex_q
        ours = self.stream.robot.home_frame_keypoints(q)[rows]
        u, _, vt = np.linalg.svd((own - own.mean(0)).T @ (ours - ours.mean(0)))
        d = np.sign(np.linalg.det(u @ vt))
        rotation = u @ np.diag([1.0, 1.0, d]) @ vt
        axis = [rotation[2, 1] - rotation[1, 2], rotation[0, 2] - rotation[2, 0],
                rotation[1, 0] - rotation[0, 1]]
        angle = np.degrees(np.arctan2(np.linalg.norm(axis), np.trace(rotation) - 1.0))
        return {"root_frame_residual_mm": float(np.linalg.norm(own - ours, axis=1).max() * 1e3),
                "root_frame_rotation_deg": float(angle)}

    def result(self) -> MethodRun:
        robot = self.stream.robot
        q = self.our_q()
        # Its errors by its own kinematics in its own root frame, where it had the targets.
        # (Joint angles map onto our model by name; its base maps onto ours only when the
        # two root frames agree, which root_frames() measures.)
        reached = self.own_points(self.dex_q)
        mapped = robot.home_frame_keypoints(q)[:, self.human_indices]
        residual = float(np.linalg.norm(mapped - reached[:, self.human_indices], axis=-1).max())
        limits = self.pin.joint_limits
        urdf = [i for i, n in enumerate(self.names) if n not in DEX_DUMMY_JOINTS]
        ours_limits = np.stack([robot.lower, robot.upper], axis=1)[self.cols[urdf]]
        settings = {
            "config": str(self.stream.config), "urdf": str(self.urdf_path),
            "changed": dict(self.changes), "start": (
                "SeqRetargeting's own: the middle of the joint ranges" if self.start == "dex"
                else "robot.initial_q()"),
            "optimised_joints": list(self.optimizer.target_joint_names),
            "human_indices": self.human_indices.tolist(),
            "ref_value": "hand_points[k][human_indices] (wrist frame; dex casts to float32)",
            "timed": "retarget() only (GC paused)",
            "urdf_limits_max_diff_rad": float(np.abs(limits[urdf] - ours_limits).max())
            if urdf else 0.0,
            "bound_epsilon_rad": 1e-3,  # dex widens its bounds by this (set_joint_limit)
            "versions": versions(PEER_PACKAGES),
        }
        return MethodRun(DEX_METHOD, "-", None, self.frame_time,
                         np.full(len(q), np.nan), q, q, self.inputs, reached,
                         {"fk_residual_mm": residual * 1e3, **self.root_frames()}, settings)


def _percentiles_us(samples: np.ndarray, which: Sequence[float]) -> list[float]:
    samples = np.asarray(samples, dtype=float)
    if not np.isfinite(samples).any():
        return [float("nan")] * len(which)
    return [float(v) * 1e6 for v in np.nanpercentile(samples, which)]


def method_row(stream: HandStream, run: MethodRun) -> dict[str, Any]:
    """One table row of a run: times [us], errors [mm], limits, couplings, input check.

    The keys the stream benchmark's rows have keep their meaning (``median_us``, ``p99_us``,
    ``tip_error_mm``, ``violations``, ``max_violation_rad``, ``smoothness``, ...); the rest
    are this comparison's (``update_median_us``, ``targets_error_mm``,
    ``coupling_residual``, ``input_max_diff_m``, ``speedup`` once compared).

    Example:
        >>> row = method_row(stream, run)  # doctest: +SKIP
        >>> row["controller"], row["input_max_diff_m"]  # doctest: +SKIP
        ('qp-weighted', 0.0)
    """
    robot = stream.robot
    median, p90, p99 = _percentiles_us(run.frame_time_s, [50, 90, 99])
    tips = [i for i in robot.tip_points if i in stream.human_indices] or list(robot.tip_points)
    error = np.linalg.norm(run.reached - stream.hand_points, axis=-1) * 1e3
    found = joint_limit_violations(run.q_all, robot.lower, robot.upper, tolerance=0.0)
    if run.steps_per_frame is None:
        given = stream.hand_points[:, list(stream.human_indices)]
    else:
        given = stream.hand_points
    steps = int(run.stats.get("steps", 0))
    update_median = _percentiles_us(run.update_time_s, [50])[0]
    row: dict[str, Any] = {
        "model": str(stream.config), "hand": stream.hand, "controller": run.method,
        "solver": run.solver, "label": run.label, "defaults": run.defaults,
        "steps_per_frame": (None if run.steps_per_frame is None
                            else float(np.mean(run.steps_per_frame))),
        "median_us": median, "p90_us": p90, "p99_us": p99,
        "sgm_us": shifted_geometric_mean(run.frame_time_s * 1e6),
        "update_median_us": update_median,
        # The frame's steps alone: frame time minus its update, per frame.
        "steps_median_us": (_percentiles_us(run.frame_time_s - run.update_time_s, [50])[0]
                            if run.steps_per_frame is not None else None),
        "iterations": run.stats["solver_iterations"] / steps if steps and
        run.stats.get("solver_iterations") else None,
        "failed_solves": run.stats.get("failed_solves"),
        "tip_error_mm": float(error[:, tips].mean()),
        "targets_error_mm": float(error[:, list(stream.human_indices)].mean()),
        "violations": found.count, "max_violation_rad": found.max_rad,
        "coupling_residual": float(np.max(robot.coupling_residual(run.q_all), initial=0.0)),
        "smoothness": joint_smoothness(run.q, robot.finger_joint_columns),
        "input_max_diff_m": float(np.max(np.abs(run.inputs - given))),
        "frames": len(run.q), "timed_frames": int(np.isfinite(run.frame_time_s).sum()),
        "peer": run.steps_per_frame is None, "settings": run.settings,
    }
    if run.steps_per_frame is None:
        row["dex_fk_residual_mm"] = run.stats["fk_residual_mm"]
        row["root_frame_residual_mm"] = run.stats["root_frame_residual_mm"]
        row["root_frame_rotation_deg"] = run.stats["root_frame_rotation_deg"]
    return row


@dataclass
class HandReport:
    """The comparison on one hand: rows (ours, then dex), notes, the runs themselves."""

    hand: str
    rows: list[dict[str, Any]]
    notes: list[str]
    stream: dict[str, Any]
    runs: list[MethodRun] = field(default_factory=list, repr=False)

    def as_dict(self) -> dict[str, Any]:
        """The JSON-ready report (non-finite numbers become None; the runs are left out).

        Example:
            >>> HandReport("h", [{"median_us": float("nan")}], [], {}).as_dict()["rows"]
            [{'median_us': None}]
        """
        return _jsonable({"hand": self.hand, "stream": self.stream, "rows": self.rows,
                          "notes": self.notes, "goals": goals(self.rows)})


def compare_hand(stream: HandStream, controllers: Sequence[str] | None = None,
                 solvers: Sequence[str] | None = None, steps_per_frame: int = 1,
                 defaults: bool = True, peer: bool = True, peer_start: str = "dex",
                 block: int = BLOCK_FRAMES) -> HandReport:
    """Run our controllers and dex-retargeting's position retargeting on one hand's stream.

    Args:
        stream: The recorded stream (:func:`record_hand_stream`).
        controllers: Our controllers (default :data:`DEFAULT_CONTROLLERS`), each with each
            of ``solvers`` when it solves a QP (default ``daqp``).
        solvers: The QP solvers of the controller rows.
        steps_per_frame: Control steps per frame of the controller rows (``dt`` = the frame
            period over this).
        defaults: Also a row of a ``Retargeter`` at its defaults (its control rate's steps).
        peer: Also dex-retargeting (when it imports; else a note with the install hint).
        peer_start: ``"dex"`` (its own start) or ``"ours"`` (our initial configuration).
        block: Frames per block of a row (rows run in turn, block by block).

    Returns:
        The report; ``speedup`` of a row = dex's median frame time over the row's.

    Raises:
        InvalidParameter: ``steps_per_frame`` or ``block`` below 1, an unknown
            ``peer_start``.
        UnknownController: A controller is not registered.

    Example:
        >>> report = compare_hand(record_hand_stream(config, frames=60))  # doctest: +SKIP
        >>> [row["controller"] for row in report.rows]  # doctest: +SKIP
        ['qp-weighted', 'qp-weighted', 'dex-position']
    """
    from ...control import CONTROLLERS, QPController
    from ...exceptions import UnknownController

    if int(steps_per_frame) < 1 or int(block) < 1:
        raise InvalidParameter(f"steps_per_frame and block must be >= 1, got "
                               f"{steps_per_frame} and {block}.")
    if peer_start not in PEER_STARTS:
        raise InvalidParameter(f"peer_start must be one of {', '.join(PEER_STARTS)}, got "
                               f"{peer_start!r}.", parameter="peer_start")
    notes = list(stream.notes)
    runners: list[_Ours | _Dex] = []
    for name in controllers or DEFAULT_CONTROLLERS:
        if name not in CONTROLLERS:
            raise UnknownController(name, CONTROLLERS)
        chosen = (list(dict.fromkeys(solvers or [DEFAULT_SOLVER]))
                  if issubclass(CONTROLLERS[name], QPController) else [None])
        runners += [_Ours(stream, name, solver, int(steps_per_frame)) for solver in chosen]
    if defaults:
        runners.append(_Ours(stream, None, None, None))
    if peer:
        reason = dex_retargeting_available()
        if reason is None:
            runners.append(_Dex(stream, peer_start))
        else:
            notes.append(f"peer skipped: {reason} (or `{PEERS_INSTALL}`)")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # failed solves are counted, not printed
        for index, frames in block_schedule(list(range(len(runners))), len(stream),
                                            int(block)):
            for k in frames:
                runners[index].frame(k, timed=k - frames.start >= BLOCK_COLD_FRAMES)
    runs = [runner.result() for runner in runners]
    rows = [method_row(stream, run) for run in runs]
    dex = next((row for row in rows if row["controller"] == DEX_METHOD), None)
    for row in rows:
        row["speedup"] = dex["median_us"] / row["median_us"] if dex else None
        row["p99_speedup"] = dex["p99_us"] / row["p99_us"] if dex else None
    if dex is not None:
        notes.append("dex-position timed by retarget() alone; ours by Retargeter.update (the "
                     "pre-processing of the raw reading) plus the frame's steps")
    info = {"config": str(stream.config), "urdf": str(stream.robot.name),
            "source": stream.source, "frames": len(stream), "rate_hz": stream.rate,
            "skipped_frames": stream.skipped, "alpha": stream.alpha,
            "filter": "none" if stream.alpha == 1.0 else f"our low-pass, alpha {stream.alpha:g},"
            " on the keypoints, for both",
            "input": "the Preprocessor's wrist-frame hand_points (wrist_frame_transform, no "
            "scaling): Retargeter.update for ours, hand_points[k][human_indices] for dex",
            "human_indices": list(stream.human_indices), "nq": stream.robot.nq,
            "couplings": len(stream.robot.joint_couplings), "peer_start": peer_start,
            "block_frames": int(block), "cold_frames_per_block": BLOCK_COLD_FRAMES}
    return HandReport(stream.hand, rows, notes, info, runs)


def goals(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The issue's goals, for our first one-step row against dex: met or not, and why.

    At least :data:`GOAL_SPEEDUP` times faster per frame (median), a lower fingertip error,
    no limit violation, a coupling residual under :data:`GOAL_COUPLING`. Empty without dex.

    Example:
        >>> rows = [{"controller": "qp-weighted", "solver": "daqp", "steps_per_frame": 1.0,
        ...          "defaults": False, "speedup": 12.0, "tip_error_mm": 1.0,
        ...          "violations": 0, "coupling_residual": 0.0},
        ...         {"controller": "dex-position", "tip_error_mm": 5.0, "violations": 3}]
        >>> [goal["met"] for goal in goals(rows)]
        [True, True, True, True]
    """
    dex = next((row for row in rows if row.get("controller") == DEX_METHOD), None)
    ours = next((row for row in rows if row.get("controller") not in (None, DEX_METHOD)
                 and not row.get("defaults") and row.get("steps_per_frame") == 1.0), None)
    if dex is None or ours is None:
        return []
    name = f"{ours['controller']}/{ours['solver']}"
    return [
        {"goal": f">= {GOAL_SPEEDUP:g}x faster per frame", "met": ours["speedup"] >= GOAL_SPEEDUP,
         "evidence": f"{name}: {ours['speedup']:.1f}x (median)"},
        {"goal": "lower fingertip error", "met": ours["tip_error_mm"] < dex["tip_error_mm"],
         "evidence": f"{ours['tip_error_mm']:.2f} vs {dex['tip_error_mm']:.2f} mm"},
        {"goal": "0 limit violations", "met": ours["violations"] == 0,
         "evidence": f"{ours['violations']} (dex {dex['violations']})"},
        {"goal": f"coupling residual < {GOAL_COUPLING:g}",
         "met": ours["coupling_residual"] < GOAL_COUPLING,
         "evidence": f"{ours['coupling_residual']:.1e}"},
    ]


def _cell(value: Any, spec: str) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return format(value, spec)


HAND_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("method", "label", ""), ("frame median us", "median_us", ".0f"),
    ("frame p99 us", "p99_us", ".0f"), ("update median us", "update_median_us", ".0f"),
    ("steps median us", "steps_median_us", ".0f"),
    ("speed-up", "speedup", ".1f"), ("iter/step", "iterations", ".1f"),
    ("tip mm", "tip_error_mm", ".2f"), ("targets mm", "targets_error_mm", ".2f"),
    ("violations", "violations", "d"), ("max excess rad", "max_violation_rad", ".1e"),
    ("coupling residual", "coupling_residual", ".1e"), ("smoothness rad", "smoothness", ".2e"),
    ("input diff m", "input_max_diff_m", ".1e"),
)


def format_hand_report(report: HandReport) -> str:
    """A hand's header line, its markdown table, its goals and notes.

    Example:
        >>> report = HandReport("h", [{"label": "x", "median_us": 1.0}], ["a note"],
        ...                     {"frames": 1, "source": "s", "nq": 3, "couplings": 0})
        >>> format_hand_report(report).splitlines()[2]
        '| method | frame median us | frame p99 us | update median us | steps median us \
| speed-up | iter/step | tip mm | targets mm | violations | max excess rad | coupling residual \
| smoothness rad | input diff m |'
    """
    info = report.stream
    lines = [f"{report.hand}: {info['frames']} frames of {info['source']}, nq {info['nq']} "
             f"(6 floating-base joints), {info['couplings']} joint couplings", "",
             markdown_table([title for title, _, _ in HAND_COLUMNS],
                            [[_cell(row.get(key), spec) for _, key, spec in HAND_COLUMNS]
                             for row in report.rows]), ""]
    lines += [f"goal {'met' if goal['met'] else 'NOT met'}: {goal['goal']} ({goal['evidence']})"
              for goal in goals(report.rows)]
    lines += [f"note: {note}" for note in report.notes]
    return "\n".join(lines).rstrip() + "\n"


SUMMARY_COLUMNS = ("hand", "ours median/p99 us", "dex median/p99 us", "speed-up",
                   "ours tip mm", "dex tip mm", "ours viol", "dex viol (max rad)",
                   "ours coupling", "dex coupling", "goals met")


def summary_table(reports: Sequence[HandReport]) -> str:
    """One line per hand: our first one-step row against dex (empty cells without dex).

    Example:
        >>> summary_table([]).splitlines()[0].startswith("| hand |")
        True
    """
    lines = []
    for report in reports:
        dex = next((r for r in report.rows if r["controller"] == DEX_METHOD), {})
        ours = next((r for r in report.rows if r["controller"] != DEX_METHOD
                     and not r.get("defaults")), {})
        met = goals(report.rows)
        lines.append([
            report.hand,
            f"{_cell(ours.get('median_us'), '.0f')} / {_cell(ours.get('p99_us'), '.0f')}",
            f"{_cell(dex.get('median_us'), '.0f')} / {_cell(dex.get('p99_us'), '.0f')}",
            _cell(ours.get("speedup"), ".1f"), _cell(ours.get("tip_error_mm"), ".2f"),
            _cell(dex.get("tip_error_mm"), ".2f"), _cell(ours.get("violations"), "d"),
            f"{_cell(dex.get('violations'), 'd')} ({_cell(dex.get('max_violation_rad'), '.1e')})",
            _cell(ours.get("coupling_residual"), ".1e"),
            _cell(dex.get("coupling_residual"), ".1e"),
            f"{sum(g['met'] for g in met)}/{len(met)}" if met else "-"])
    return markdown_table(SUMMARY_COLUMNS, lines)


def bench_dex_hands(configs: Sequence[str | Path], model: str | Path | None = None,
                    frames: int | None = None, alpha: float = 1.0,
                    urdf_dir: str | Path | None = None, **options: Any) -> list[HandReport]:
    """:func:`compare_hand` on each config's hand in turn (``model``: one config only).

    ``options`` go to :func:`compare_hand` (``controllers``, ``solvers``,
    ``steps_per_frame``, ``defaults``, ``peer``, ``peer_start``, ``block``).

    Example:
        >>> configs = ["offline_inspire_hand_right.yml"]
        >>> reports = bench_dex_hands(configs, frames=60)  # doctest: +SKIP
        >>> reports[0].hand  # doctest: +SKIP
        'inspire_hand_right'
    """
    if model is not None and len(configs) != 1:
        raise InvalidParameter("A model goes with one dex-retargeting config; give one "
                               f"config, not {len(configs)}.", parameter="model")
    return [compare_hand(record_hand_stream(config, model, frames, alpha, urdf_dir), **options)
            for config in configs]


def document(reports: Sequence[HandReport], wall_s: float = 0.0) -> dict[str, Any]:
    """The JSON document of a run over hands: each hand's report, the machine, versions.

    Example:
        >>> document([])["benchmark"]
        'dex-hands'
    """
    return {"benchmark": "dex-hands", "cpu": cpu_name(),
            "versions": versions(["dex_retargeting", *PEER_PACKAGES]), "wall_s": wall_s,
            "hands": [report.as_dict() for report in reports]}
