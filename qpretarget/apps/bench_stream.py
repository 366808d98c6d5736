"""The stream benchmark: every controller × QP solver on one recorded target stream, peers beside.

``qpretarget bench`` records one stream of :class:`~qpretarget.targets.Targets` once: the
real MediaPipe landmarks of ``shared/data`` through :class:`~qpretarget.preprocess.Preprocessor`
(alpha 0.2) on the real Shadow Hand of ``shared/models`` when that folder is there, else a
synthetic stream (:func:`~qpretarget.synth.slow_trajectory` sampled at 30 Hz with 1 mm noise)
on the built-in ``shadow_hand``. Every row then replays the same stream from the same initial
configuration: per HPE frame, ``iterations`` control steps (``dt = 1 / (rate · iterations)``)
toward that frame's targets.

What is measured, per row:

* frame time: the sum of the wall times of a frame's control steps (each step timed alone,
  the garbage collector paused), so ``median_us``, ``p90_us``, ``p99_us`` and
  ``sgm_us`` are *per frame*; ``step_median_us`` and ``step_p99_us`` are per step;
* ``sgm_us``: the shifted geometric mean of the frame times,
  ``exp(mean(log(t + s))) − s`` with the shift ``s`` = :data:`SGM_SHIFT_US` (10 µs), the
  aggregate qpbenchmark uses for times: it weighs every frame alike and a shift keeps the
  shortest frames from dominating the logarithms;
* ``ratio`` / ``p99_ratio``: the row's median (p99) frame time over the baseline's, the
  baseline being ``mink-ik`` with ``daqp`` (else the first installed solver) measured in the
  same run;
* errors after each frame's steps, of the keypoints in the frame the row's controller
  anchors its targets in (``Controller.reached_points``: the palm, or for ``point_frame``
  "world" the palm's home pose) against the frame's ``hand_points``, averaged over the
  frames: ``tip_error_mm`` (the five
  tips), ``points_error_mm`` (tips and DIPs), ``all_joints_error_mm`` (the 20 finger points
  1..20);
* ``success_rate``: control steps without a failed solve over all steps (1 for CLIK, which
  solves no QP); ``iterations``: solver iterations per step (None when nothing reports
  them: CLIK, and ``mink.solve_ik``, through which qpsolvers does not return them);
* ``violations``: entries of every step's q strictly outside ``robot.lower/upper``, and
  ``max_violation_rad`` their largest excess; ``smoothness``:
  :func:`~qpretarget.metrics.joint_smoothness` of the per-frame q over the finger joints
  [rad] (the wrist and arm joints are left out: the peers do not move them).

The rows run in turn in blocks of :data:`BLOCK_FRAMES` frames (as ``bench step`` does), so
slow drifts of the machine hit every row alike; the first :data:`BLOCK_COLD_FRAMES` frame of
each block is not timed, as it measures the switch between rows (cold caches). Times are
those of whatever the machine is doing: read the ratios more than the microseconds.

Peers (dex-retargeting, from ``qpretarget.apps.peers`` when installed) run after our rows on the
same ``hand_points``, timed by their own loop, and are converted to the same columns. That
compares on the Menagerie Shadow Hand; on any hand dex-retargeting has a position config for
(``qpretarget bench --model CONFIG.yml``, or a URDF whose config is found),
:mod:`qpretarget.apps.peers.dex_hands` runs the per-hand comparison instead.

With ``preset`` (``qpretarget bench stream --preset paper``) the CLIK rows run the preset's
configuration (:data:`~qpretarget.config.CLIK_PRESETS`, e.g.
:meth:`~qpretarget.config.CLIKConfig.paper`) at its own control rate against the stream's
clock: a frame gets the steps of the preset's loop that fall in it (at 20 Hz on a 30 Hz
stream: one, one, none, ...), each over ``dt = 1 / control_rate``. A frame without a step
is not timed; ``steps_per_frame`` is then the mean. Their rows carry ``preset`` and show as
``clik-prioritized:paper``.

Example:
    >>> stream = synthetic_stream(frames=12)
    >>> report = bench_stream(stream, controllers=["mink-ik", "clik-single"],
    ...                       solvers=["daqp"], iterations=2, peers=False)
    >>> [(row["controller"], row["solver"]) for row in report.rows]
    [('mink-ik', 'daqp'), ('clik-single', '-')]
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_files import write_text_atomic
from ..config import CLIK_PRESETS
from ..control import CONTROLLERS, QPController, make_controller
from ..control.base import Controller
from ..control.clik import CLIKController
from ..exceptions import InvalidParameter, PeerAssetsNotFound, SolverNotInstalled, UnknownController
from ..keypoints import FINGER_POINT_INDICES
from ..metrics import joint_limit_violations, joint_smoothness
from ..models import RobotModel, load_model
from ..preprocess import Preprocessor
from ..solvers import installed_solvers
from ..targets import Targets
from .bench import (
    BENCH_SOLVERS,
    TEN_POINTS,
    TIPS,
    block_schedule,
    cpu_name,
    markdown_table,
    timed_step,
    versions,
    write_json,
)
from .bench_defaults import DEFAULT_ITERATIONS
from .bench_defaults import QUICK_FRAMES as QUICK_FRAMES  # re-exported (bench_stream API)
from .shared import LANDMARKS, MENAGERIE_HAND, find_shared

#: Shift of the shifted geometric mean of the frame times [µs].
SGM_SHIFT_US = 10.0
#: Frames per block of one row before the next row runs (5 steps a frame: 100 steps).
BLOCK_FRAMES = 20
#: Untimed frames at the start of each block (they measure the switch between rows).
BLOCK_COLD_FRAMES = 1
#: Low-pass factor of the pre-processing (the paper's eq. 2).
DEFAULT_ALPHA = 0.2
#: The baseline controller; its solver is ``daqp`` when installed.
BASELINE_CONTROLLER = "mink-ik"
#: Rate and length of the synthetic fallback stream.
SYNTHETIC_RATE = 30.0
SYNTHETIC_DURATION = 20.0
SYNTHETIC_NOISE = 0.001
#: The row's solver for controllers that solve no QP.
NO_SOLVER = "-"
#: How to install the peers: qpretarget is installed from a checkout (it is not on PyPI),
#: so the extra is the checkout's.
PEERS_INSTALL = 'pip install ".[peers]" from the checkout of qpretarget'
FINGER_POINTS = list(FINGER_POINT_INDICES)


@dataclass
class RecordedStream:
    """One target stream, recorded once and replayed by every row.

    Attributes:
        model: The model's label in the rows (a built-in name or the MJCF path).
        robot: The robot model.
        targets: One :class:`Targets` per frame (palm pose only when the robot has an arm).
        hand_points: Their hand-frame points, (N, 21, 3) [m].
        rate: HPE frame rate [Hz].
        source: What the stream is, in words.
        synthetic: True for the synthetic fallback.
        skipped: Frames the pre-processing skipped, for any reason (non-finite, degenerate,
            implausible scale, wrong hand, out of reach).
        notes: What the report should say about the stream (e.g. why it is synthetic).
    """

    model: str
    robot: RobotModel
    targets: list[Targets]
    hand_points: np.ndarray
    rate: float
    source: str
    synthetic: bool
    skipped: int = 0
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.targets)

    @property
    def is_menagerie_hand(self) -> bool:
        """True when the robot is the Menagerie Shadow Hand (the peers' model)."""
        return Path(str(self.robot.keypoint_map.source)).stem == "shadow_hand_menagerie"


@dataclass
class StreamReport:
    """The result of :func:`bench_stream`: rows, notes, and what was run where."""

    rows: list[dict[str, Any]]
    notes: list[str]
    stream: dict[str, Any]
    cpu: str
    versions: dict[str, str]
    baseline: str
    iterations: int
    wall_s: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        """The report as a JSON-ready dict (non-finite numbers become None).

        Example:
            >>> report = StreamReport([{"ratio": float("nan")}], [], {}, "cpu", {}, "b", 5)
            >>> report.as_dict()["rows"]
            [{'ratio': None}]
        """
        document = {"benchmark": "stream", "baseline": self.baseline,
                    "iterations": self.iterations, "stream": self.stream, "cpu": self.cpu,
                    "versions": self.versions, "notes": self.notes, "wall_s": self.wall_s,
                    "rows": self.rows, **self.extra}
        return _jsonable(document)


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {key: _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(item) for item in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def _record(robot: RobotModel, model: str, frames: np.ndarray, rate: float, source: str,
            synthetic: bool, alpha: float) -> RecordedStream:
    preprocessor = Preprocessor(robot, alpha=alpha)
    targets = []
    for frame in frames:
        processed = preprocessor.process(frame)
        if processed is None:
            continue  # a skipped reading: the stream holds the readings that gave targets
        if not robot.has_arm:
            # A fixed hand cannot move its palm: leave the palm pose out, as Retargeter does.
            processed = Targets(processed.hand_points)
        targets.append(processed)
    if not targets:
        raise InvalidParameter(f"{source}: no frame gave targets (skipped: "
                               f"{preprocessor.stats.skipped}).")
    hand_points = np.stack([t.hand_points for t in targets])
    return RecordedStream(model, robot, targets, hand_points, rate, source, synthetic,
                          preprocessor.stats.skipped_total)


def _check_frames(frames: int | None) -> None:
    if frames is not None and int(frames) < 1:
        raise InvalidParameter(f"frames must be >= 1, got {frames}.")


def synthetic_stream(model: str = "shadow_hand", frames: int | None = None,
                     alpha: float = DEFAULT_ALPHA, seed: int = 0) -> RecordedStream:
    """The synthetic fallback: the slow trajectory sampled at 30 Hz with 1 mm noise.

    Args:
        model: Built-in model name or MJCF path.
        frames: Keep only the first ``frames`` frames (default: all, 20 s = 601 frames).
        alpha: Low-pass factor of the pre-processing.
        seed: Seed of the trajectory and the noise.

    Example:
        >>> stream = synthetic_stream(frames=5)
        >>> len(stream), stream.hand_points.shape, stream.synthetic
        (5, (5, 21, 3), True)
    """
    from ..synth import sample_hpe, slow_trajectory

    _check_frames(frames)
    robot = load_model(model)
    trajectory = slow_trajectory(duration=SYNTHETIC_DURATION, wrist_motion=robot.has_arm,
                                 seed=seed)
    _, keypoints = sample_hpe(trajectory, rate=SYNTHETIC_RATE, noise_std=SYNTHETIC_NOISE,
                              seed=seed)
    keypoints = keypoints[:frames]
    source = (f"synthetic slow trajectory (qpretarget.synth, {SYNTHETIC_RATE:g} Hz, "
              f"{SYNTHETIC_NOISE * 1e3:g} mm noise)")
    return _record(robot, model, keypoints, SYNTHETIC_RATE, source, True, alpha)


def record_stream(model: str | None = None, frames: int | None = None,
                  alpha: float = DEFAULT_ALPHA,
                  shared: Path | None = None) -> RecordedStream:
    """Record the benchmark's stream: real landmarks when ``shared`` is there, else synthetic.

    Args:
        model: Built-in model name or MJCF path (default: the Menagerie Shadow Hand of
            ``shared``, or ``shadow_hand`` without it). With an arm (``shadow_ur10``) the
            palm targets are kept, so the arm is driven.
        frames: Keep only the first ``frames`` HPE readings.
        alpha: Low-pass factor of the pre-processing.
        shared: The shared folder (default: :func:`~qpretarget.apps.shared.find_shared`).

    Example:
        >>> stream = record_stream("shadow_hand", frames=4)
        >>> len(stream), stream.robot.name
        (4, 'shadow_hand')
    """
    from ..io import read_keypoints

    _check_frames(frames)
    shared = shared or find_shared()
    if shared is None or not (shared / LANDMARKS).is_file():
        stream = synthetic_stream(model or "shadow_hand", frames, alpha)
        stream.notes.append("synthetic stream: the real landmarks and Shadow Hand of "
                            "../shared were not found (set QPRETARGET_SHARED to use them)")
        return stream
    model = model or str(shared / MENAGERIE_HAND)
    sequence = read_keypoints(shared / LANDMARKS)
    rate = float(1.0 / np.median(np.diff(sequence.t))) if len(sequence.t) > 1 else 30.0
    source = f"real MediaPipe landmarks ({LANDMARKS}, {len(sequence.t)} frames at {rate:g} Hz)"
    return _record(load_model(model), model, sequence.keypoints[:frames], rate, source,
                   False, alpha)


def shifted_geometric_mean(samples: np.ndarray, shift: float = SGM_SHIFT_US) -> float:
    """``exp(mean(log(x + shift))) − shift`` over the finite samples (NaN if none).

    Example:
        >>> round(shifted_geometric_mean(np.array([10.0, 30.0, np.nan])), 6)
        18.284271
    """
    samples = np.asarray(samples, dtype=float)
    samples = samples[np.isfinite(samples)]
    if samples.size == 0:
        return float("nan")
    return float(np.exp(np.mean(np.log(samples + shift))) - shift)


def _percentiles_us(samples: np.ndarray, which: Sequence[float]) -> list[float]:
    samples = np.asarray(samples, dtype=float)
    if not np.isfinite(samples).any():
        return [float("nan")] * len(which)
    return [float(v) * 1e6 for v in np.nanpercentile(samples, which)]


def point_error_columns(robot: RobotModel, q_frames: np.ndarray,
                        hand_points: np.ndarray,
                        reached: np.ndarray | None = None) -> dict[str, float]:
    """Mean errors [mm] of ``q_frames`` (N, nq) against ``hand_points`` (N, 21, 3), palm frame.

    ``reached`` (N, 21, 3), when given, replaces the palm-frame keypoints of ``q_frames``
    (e.g. a controller's ``reached_points``, in the frame its targets are anchored in).

    Keys ``tip_error_mm`` (5 tips), ``points_error_mm`` (tips and DIPs) and
    ``all_joints_error_mm`` (the 20 finger points 1..20), each a mean over the points and
    the frames.

    Example:
        >>> robot = load_model("shadow_hand")
        >>> q = robot.initial_q()[None]
        >>> point_error_columns(robot, q, robot.hand_frame_keypoints(q[0])[None])
        {'tip_error_mm': 0.0, 'points_error_mm': 0.0, 'all_joints_error_mm': 0.0}
    """
    if reached is None:
        reached = robot.hand_frame_keypoints(q_frames)
    error = np.linalg.norm(reached - hand_points, axis=-1) * 1e3
    return {"tip_error_mm": float(error[:, TIPS].mean()),
            "points_error_mm": float(error[:, TEN_POINTS].mean()),
            "all_joints_error_mm": float(error[:, FINGER_POINTS].mean())}


def _limit_columns(robot: RobotModel, q: np.ndarray) -> dict[str, Any]:
    found = joint_limit_violations(q.reshape(-1, robot.nq), robot.lower, robot.upper,
                                   tolerance=0.0)
    return {"violations": found.count, "max_violation_rad": found.max_rad}


def _resolve(controllers: Sequence[str] | None,
             solvers: Sequence[str] | None) -> tuple[list[tuple[str, str]], tuple[str, str],
                                                      list[str]]:
    """The (controller, solver) rows, the baseline row and notes; checks the names."""
    notes = []
    controllers = list(controllers or CONTROLLERS)
    for name in controllers:
        if name not in CONTROLLERS:
            raise UnknownController(name, CONTROLLERS)
    installed = installed_solvers()
    if solvers:
        for solver in solvers:
            if solver not in installed:
                raise SolverNotInstalled(solver, installed)
        solvers = list(dict.fromkeys(solvers))
    else:
        solvers = [s for s in BENCH_SOLVERS if s in installed]
        missing = [s for s in BENCH_SOLVERS if s not in installed]
        if missing:
            notes.append(f"solvers not installed, left out: {', '.join(missing)}")
    if not solvers:
        raise SolverNotInstalled(BENCH_SOLVERS[0], installed)
    baseline = (BASELINE_CONTROLLER, "daqp" if "daqp" in installed else installed[0])
    rows = []
    for name in controllers:
        if issubclass(CONTROLLERS[name], QPController):
            rows += [(name, solver) for solver in solvers]
        else:
            rows.append((name, NO_SOLVER))  # CLIK: no QP, so no solver
    if baseline not in rows:
        rows.insert(0, baseline)
        notes.append(f"baseline {baseline[0]}/{baseline[1]} added: the ratios need it")
    return rows, baseline, notes


@dataclass
class _Run:
    """The state and the logs of one row while the stream is replayed."""

    controller: Controller
    q: np.ndarray
    frame_time: np.ndarray
    step_time: np.ndarray
    q_frames: np.ndarray
    q_steps: np.ndarray
    failed_steps: int = 0
    #: Control steps of each frame (None: ``iterations`` each) and their period [s].
    steps: np.ndarray | None = None
    dt: float = 0.0
    preset: str | None = None


def preset_steps(frames: int, stream_rate: float, control_rate: float) -> np.ndarray:
    """Control steps per frame of a loop at ``control_rate`` on a stream at ``stream_rate``.

    Step ``j`` runs at ``j / control_rate``; frame ``k`` gets the steps in
    ``[k / stream_rate, (k + 1) / stream_rate)``.

    Example:
        >>> preset_steps(6, 30.0, 20.0).tolist()
        [1, 1, 0, 1, 1, 0]
        >>> preset_steps(2, 5.0, 20.0).tolist()
        [4, 4]
    """
    edges = np.ceil(np.arange(frames + 1) * control_rate / stream_rate - 1e-9)
    return np.diff(edges).astype(int)


def bench_stream(stream: RecordedStream, controllers: Sequence[str] | None = None,
                 solvers: Sequence[str] | None = None,
                 iterations: int = DEFAULT_ITERATIONS, block: int = BLOCK_FRAMES,
                 peers: bool = True, point_frame: str = "hand",
                 preset: str | None = None) -> StreamReport:
    """Replay ``stream`` with every controller × solver; return one row each, and the peers.

    Args:
        stream: The recorded stream (:func:`record_stream`).
        controllers: Registered controller names (default: all). CLIK controllers get one
            row with solver ``"-"``; the others one row per solver.
        solvers: QP solvers (default: those of :data:`~qpretarget.apps.bench.BENCH_SOLVERS`
            that are installed).
        iterations: Control steps per HPE frame.
        block: Frames per block of one row (rows run in turn, block by block).
        peers: Also run the peers (dex-retargeting) when they are available.
        point_frame: The QP controllers' ``point_frame`` (``"world"``: the wrist helps the
            fingertips on a hand without an arm; the CLIK rows and the peers hold it).
        preset: A CLIK preset's name (``"paper"``) for the CLIK rows, run at the preset's
            control rate (see the module docstring); None: their defaults.

    Returns:
        The report; see the module docstring for the row keys.

    Raises:
        UnknownController: A controller name is not registered (the message lists them).
        SolverNotInstalled: A solver is not installed (the message lists those that are).
        InvalidParameter: ``iterations`` or ``block`` below 1, or an unknown ``preset``.

    Example:
        >>> report = bench_stream(synthetic_stream(frames=6), controllers=["qp-weighted"],
        ...                       solvers=["quadprog"], iterations=1, peers=False)
        >>> report.baseline, [row["ratio"] for row in report.rows][0]
        ('mink-ik/daqp', 1.0)
    """
    if int(iterations) < 1 or int(block) < 1:
        raise InvalidParameter(
            f"iterations and block must be >= 1, got {iterations} and {block}.")
    iterations, block = int(iterations), int(block)
    if preset is not None and preset not in CLIK_PRESETS:
        raise InvalidParameter(f"Unknown preset {preset!r}: choose one of "
                               f"{', '.join(sorted(CLIK_PRESETS))}.", parameter="preset")
    started_run = time.perf_counter()
    keys, baseline, notes = _resolve(controllers, solvers)
    notes = list(stream.notes) + notes
    robot, count, dt = stream.robot, len(stream), 1.0 / (stream.rate * iterations)
    runs: dict[tuple[str, str], _Run] = {}
    for name, solver in keys:
        params = {} if solver == NO_SOLVER else {"solver": solver, "point_frame": point_frame}
        config = (CLIK_PRESETS[preset]()
                  if preset is not None and issubclass(CONTROLLERS[name], CLIKController)
                  else None)
        with_preset = config is not None
        controller = make_controller(name, robot, config, **params)
        q0 = robot.initial_q()
        controller.reset(q0)
        steps = None
        run_dt = dt
        if config is not None and config.control_rate is not None:
            steps = preset_steps(count, stream.rate, config.control_rate)
            run_dt = 1.0 / config.control_rate
        width = iterations if steps is None else max(int(steps.max()), 1)
        runs[(name, solver)] = _Run(controller, q0, np.full(count, np.nan),
                                    np.full((count, width), np.nan),
                                    np.zeros((count, robot.nq)),
                                    np.full((count, width, robot.nq), np.nan), steps=steps,
                                    dt=run_dt,
                                    preset=preset if with_preset else None)
    with warnings.catch_warnings():
        # Failed solves are counted per step below; their warnings would flood the table.
        # qpsolvers' "Converted matrix" warning (mink-ik with OSQP) is part of the baseline.
        warnings.simplefilter("ignore")
        for key, frames in block_schedule(list(runs), count, block):
            run = runs[key]
            stats = run.controller.stats
            for k in frames:
                targets = stream.targets[k]
                taken = iterations if run.steps is None else int(run.steps[k])
                for i in range(taken):
                    failed_before = stats.failed_solves
                    run.q, run.step_time[k, i] = timed_step(run.controller, run.q, targets,
                                                            run.dt)
                    run.failed_steps += stats.failed_solves != failed_before
                    run.q_steps[k, i] = run.q
                run.q_frames[k] = run.q
                if k - frames.start < BLOCK_COLD_FRAMES:
                    # The first frame of a block pays for the switch from the other rows.
                    run.step_time[k] = np.nan
                elif taken:
                    # (A preset's frame without a step of its loop stays untimed.)
                    run.frame_time[k] = run.step_time[k, :taken].sum()
    cpu, found_versions = cpu_name(), versions(["dex_retargeting"])
    rows = [_row(stream, name, solver, run, iterations, cpu, found_versions)
            for (name, solver), run in runs.items()]
    base = rows[keys.index(baseline)]
    if peers:
        rows += _peer_rows(stream, notes, cpu, found_versions)
    for row in rows:
        row["ratio"] = row["median_us"] / base["median_us"]
        row["p99_ratio"] = row["p99_us"] / base["p99_us"]
    notes += peer_comparison(rows)
    stream_info = {"model": stream.model, "source": stream.source, "frames": count,
                   "rate_hz": stream.rate, "synthetic": stream.synthetic,
                   "skipped_frames": stream.skipped, "dt_s": dt,
                   "palm_targets": robot.has_arm, "point_frame": point_frame,
                   "preset": preset}
    return StreamReport(rows, notes, stream_info, cpu, found_versions,
                        f"{baseline[0]}/{baseline[1]}", iterations,
                        time.perf_counter() - started_run)


def _row(stream: RecordedStream, name: str, solver: str, run: _Run, iterations: int,
         cpu: str, found_versions: dict[str, str]) -> dict[str, Any]:
    stats = run.controller.stats
    steps = max(int(stats.steps), 1)
    median, p90, p99 = _percentiles_us(run.frame_time, [50, 90, 99])
    step_median, step_p99 = _percentiles_us(run.step_time, [50, 99])
    timed = int(np.isfinite(run.frame_time).sum())
    return {
        "model": stream.model, "controller": name, "solver": solver,
        "median_us": median, "p90_us": p90, "p99_us": p99,
        "sgm_us": shifted_geometric_mean(run.frame_time * 1e6),
        "step_median_us": step_median, "step_p99_us": step_p99,
        # None when nothing reports iterations: CLIK, and mink.solve_ik (qpsolvers does not).
        "iterations": stats.solver_iterations / steps if stats.solver_iterations else None,
        "success_rate": (steps - run.failed_steps) / steps,
        **point_error_columns(stream.robot, run.q_frames, stream.hand_points,
                              run.controller.reached_points(run.q_frames)),
        "point_frame": run.controller.point_frame,
        **_limit_columns(stream.robot, run.q_steps),
        "smoothness": joint_smoothness(run.q_frames, stream.robot.finger_joint_columns),
        "failed_solves": int(stats.failed_solves),
        "projected_solves": int(stats.projected_solves),
        "clamped_steps": int(stats.clamped_steps),
        "steps": int(stats.steps),
        "steps_per_frame": (iterations if run.steps is None
                            else float(run.steps.mean()) if len(run.steps) else 0.0),
        "preset": run.preset,
        "frames": len(stream), "timed_frames": timed,
        "cpu": cpu, "versions": found_versions,
    }


def load_peer_api() -> tuple[Any | None, str | None]:
    """The peers' module (``qpretarget.apps.peers.dex_retargeting``), or None and why not.

    Example:
        >>> api, reason = load_peer_api()
        >>> (api is None) == (reason is not None)
        True
    """
    from .peers import dex_retargeting as api

    reason = api.dex_retargeting_available()
    if reason is not None:
        return None, f"peers skipped: {reason} (or `{PEERS_INSTALL}`)"
    return api, None


def peer_row(stream: RecordedStream, run: Any, cpu: str = "",
             found_versions: dict[str, str] | None = None) -> dict[str, Any]:
    """One table row from a peer's run (a ``PeerRun``), in the columns of our rows.

    Timing comes from the peer's ``frame_time_s`` (NaN for its untimed warm-up frames); the
    errors, violations and smoothness come from its ``q`` on our model by the same code as
    our rows', and ``urdf_violations`` from the peer (against its own URDF's limits). A
    peer solves one optimisation per frame: no step columns, success rate or solver
    iterations (None).

    Example:
        >>> from types import SimpleNamespace
        >>> stream = synthetic_stream(frames=3)
        >>> q = np.repeat(stream.robot.initial_q()[None], 3, axis=0)
        >>> run = SimpleNamespace(method="dex-vector", frame_time_s=np.array([np.nan, 1e-3,
        ...     2e-3]), q=q, tip_error_mm=np.ones(3), points_error_mm=np.ones(3),
        ...     violations=0, max_violation_rad=0.0, urdf_violations=0, smoothness=0.0,
        ...     settings={})
        >>> row = peer_row(stream, run)
        >>> row["controller"], row["solver"], round(row["median_us"])
        ('dex-vector', '-', 1500)
    """
    q = np.asarray(run.q, dtype=float)
    frame_time = np.asarray(run.frame_time_s, dtype=float)
    median, p90, p99 = _percentiles_us(frame_time, [50, 90, 99])
    return {
        "model": stream.model, "controller": run.method, "solver": NO_SOLVER,
        "median_us": median, "p90_us": p90, "p99_us": p99,
        "sgm_us": shifted_geometric_mean(frame_time * 1e6),
        "step_median_us": None, "step_p99_us": None, "iterations": None,
        "success_rate": None,
        **point_error_columns(stream.robot, q, stream.hand_points),
        **_limit_columns(stream.robot, q),
        "smoothness": joint_smoothness(q, stream.robot.finger_joint_columns),
        "urdf_violations": int(run.urdf_violations),
        "settings": dict(run.settings),
        "frames": len(q), "timed_frames": int(np.isfinite(frame_time).sum()),
        "peer": True, "cpu": cpu, "versions": found_versions or {},
    }


def _peer_rows(stream: RecordedStream, notes: list[str], cpu: str,
               found_versions: dict[str, str]) -> list[dict[str, Any]]:
    if not stream.is_menagerie_hand:
        notes.append("peers skipped: they need the Menagerie Shadow Hand of ../shared "
                     f"({MENAGERIE_HAND}); then install them with {PEERS_INSTALL}")
        return []
    api, reason = load_peer_api()
    if api is None:
        notes.append(reason or "peers skipped")
        return []
    rows: list[dict[str, Any]] = []
    for method in api.DEX_RETARGETING_METHODS:
        try:
            run = api.run_dex_retargeting(method, stream.robot, stream.hand_points)
        except PeerAssetsNotFound as error:
            # The measured rows stay: only the peer is left out.
            notes.append(f"peers skipped: {error}")
            return rows
        rows.append(peer_row(stream, run, cpu, found_versions))
    notes.append("peers timed by their own loop after our rows (not interleaved); errors, "
                 "violations and smoothness from their q on our model, as for our rows")
    return rows


def peer_comparison(rows: Sequence[dict[str, Any]]) -> list[str]:
    """Per peer row: our fastest row at a lower fingertip error, and how many times faster.

    Example:
        >>> peer_comparison([
        ...     {"controller": "dex-position", "solver": "-", "median_us": 1000.0,
        ...      "tip_error_mm": 5.0, "violations": 9},
        ...     {"controller": "qp-weighted", "solver": "daqp", "median_us": 50.0,
        ...      "tip_error_mm": 1.0, "violations": 0}])
        ['dex-position: qp-weighted/daqp is 20.0x faster per frame (median) at a lower \
fingertip error, 1.00 vs 5.00 mm, and 0 vs 9 limit violations']
    """
    notes = []
    ours = [row for row in rows if not str(row["controller"]).startswith("dex-")]
    for peer in (row for row in rows if str(row["controller"]).startswith("dex-")):
        better = [row for row in ours if row["tip_error_mm"] < peer["tip_error_mm"]]
        if not better:
            notes.append(f"{peer['controller']}: none of our rows has a lower fingertip error")
            continue
        fastest = min(better, key=lambda row: row["median_us"])
        notes.append(
            f"{peer['controller']}: {fastest['controller']}/{fastest['solver']} is "
            f"{peer['median_us'] / fastest['median_us']:.1f}x faster per frame (median) at a "
            f"lower fingertip error, {fastest['tip_error_mm']:.2f} vs "
            f"{peer['tip_error_mm']:.2f} mm, and {fastest['violations']} vs "
            f"{peer['violations']} limit violations")
    return notes


def _cell(value: Any, spec: str) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return format(value, spec)


STREAM_COLUMNS: tuple[tuple[str, str, str], ...] = (
    ("controller", "controller", ""), ("solver", "solver", ""),
    ("frame median us", "median_us", ".0f"), ("frame p90 us", "p90_us", ".0f"),
    ("frame p99 us", "p99_us", ".0f"), ("frame sgm us", "sgm_us", ".0f"),
    ("step median us", "step_median_us", ".0f"), ("step p99 us", "step_p99_us", ".0f"),
    ("ratio", "ratio", ".3f"), ("p99 ratio", "p99_ratio", ".3f"),
    ("iter/step", "iterations", ".1f"), ("success", "success_rate", ".3f"),
    ("tip mm", "tip_error_mm", ".2f"), ("all joints mm", "all_joints_error_mm", ".2f"),
    ("10-pt mm", "points_error_mm", ".2f"), ("violations", "violations", "d"),
    ("max excess rad", "max_violation_rad", ".1e"), ("smoothness rad", "smoothness", ".2e"),
)


def format_stream_rows(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as a markdown table, one line per row (``-`` where a column does not apply).

    Example:
        >>> report = bench_stream(synthetic_stream(frames=4), controllers=["mink-ik"],
        ...                       solvers=["daqp"], iterations=1, peers=False)
        >>> len(format_stream_rows(report.rows).splitlines())
        3
    """
    def cell(row: dict[str, Any], key: str, spec: str) -> str:
        if key == "controller" and row.get("preset"):
            return f"{row['controller']}:{row['preset']}"
        return _cell(row.get(key), spec)

    return markdown_table([title for title, _, _ in STREAM_COLUMNS],
                          [[cell(row, key, spec) for _, key, spec in STREAM_COLUMNS]
                           for row in rows])


def format_header(report: StreamReport) -> list[str]:
    """The lines above the table: what was run, on which CPU, with which versions.

    Example:
        >>> report = StreamReport([], [], {"model": "m", "source": "s", "frames": 3,
        ...     "rate_hz": 30.0, "dt_s": 0.01}, "cpu", {"numpy": "2"}, "mink-ik/daqp", 5)
        >>> format_header(report)[1]
        'cpu: cpu'
    """
    info = report.stream
    model = info["model"]
    model = Path(model).stem + f" ({model})" if model.endswith(".xml") else model
    return [
        f"qpretarget bench: {info['frames']} frames of {info['source']} on {model}, "
        f"{report.iterations} control steps per frame (dt {info['dt_s'] * 1e3:.2f} ms); "
        "times per frame = sum of its steps' [us]; ratio = median (p99) frame time over "
        f"{report.baseline}'s in the same run; errors after each frame, in the "
        + ("palm's home frame for the QP rows (point frame world: the wrist helps the tips), "
           "the palm frame for the others" if info.get("point_frame") == "world"
           else "palm frame"),
        *([f"CLIK rows: --preset {info['preset']}, at the preset's own control rate "
           "against the stream's clock (a frame without a step of its loop is not timed)"]
          if info.get("preset") else []),
        f"cpu: {report.cpu}",
        "versions: " + ", ".join(f"{k} {v}" for k, v in report.versions.items()),
    ]


def format_report(report: StreamReport) -> str:
    """Header lines, the table and the notes, as markdown text (``bench.md``).

    Example:
        >>> report = bench_stream(synthetic_stream(frames=4), controllers=["mink-ik"],
        ...                       solvers=["daqp"], iterations=1, peers=False)
        >>> "| mink-ik | daqp |" in format_report(report)
        True
    """
    lines = format_header(report) + ["", format_stream_rows(report.rows), ""]
    lines += [f"note: {note}" for note in report.notes]
    return "\n".join(lines).rstrip() + "\n"


def plot_stream_rows(rows: Sequence[dict[str, Any]], path: str | Path,
                     title: str | None = None) -> Path:
    """Write a PNG: median frame time against fingertip error (both log), a marker a row.

    Marker shape by controller, colour by solver, both named in the legend (rows of the
    same controller often share an error, so labels on the points would overlap).

    Example:
        >>> # plot_stream_rows(report.rows, "bench.png")
    """
    from matplotlib import rcParams
    from matplotlib.lines import Line2D
    from matplotlib.ticker import ScalarFormatter

    from .plots import new_figure, save_figure

    markers = "osD^vP*Xph<>"
    controllers = list(dict.fromkeys(row["controller"] for row in rows))
    solvers = list(dict.fromkeys(row["solver"] for row in rows))
    colours = rcParams["axes.prop_cycle"].by_key()["color"]
    figure, axis = new_figure(10.0, 5.5)
    for row in rows:
        x, y = row["median_us"], row["tip_error_mm"]
        if not (np.isfinite(x) and np.isfinite(y)):
            continue
        marker = markers[controllers.index(row["controller"]) % len(markers)]
        colour = colours[solvers.index(row["solver"]) % len(colours)]
        axis.scatter(x, y, marker=marker, color=colour, s=60, zorder=3, alpha=0.85)
    handles = [Line2D([], [], marker=markers[i % len(markers)], linestyle="", color="black",
                      label=name) for i, name in enumerate(controllers)]
    handles += [Line2D([], [], marker="s", linestyle="", color=colours[i % len(colours)],
                       label=f"solver {name}") for i, name in enumerate(solvers)]
    axis.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    axis.set_xscale("log")
    axis.set_yscale("log")
    for formatter in (axis.yaxis.set_major_formatter, axis.yaxis.set_minor_formatter):
        formatter(ScalarFormatter())
    axis.set_xlabel("median frame time [us] (log)")
    axis.set_ylabel("fingertip error [mm] (log)")
    axis.grid(True, which="both", alpha=0.3)
    axis.set_title(title or "controllers and solvers on one recorded stream")
    return save_figure(figure, path)


def write_outputs(report: StreamReport, out: str | Path) -> list[Path]:
    """Write ``bench.md``, ``bench.json`` and ``bench.png`` into the folder ``out``.

    Example:
        >>> import tempfile
        >>> report = bench_stream(synthetic_stream(frames=4), controllers=["mink-ik"],
        ...                       solvers=["daqp"], iterations=1, peers=False)
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     [path.name for path in write_outputs(report, folder)]
        ['bench.md', 'bench.json', 'bench.png']
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    markdown = out / "bench.md"
    write_text_atomic(markdown, format_report(report))
    return [markdown, write_json(report.as_dict(), out / "bench.json"),
            plot_stream_rows(report.rows, out / "bench.png",
                             title=f"{report.stream['frames']} frames, {report.iterations} "
                             f"steps per frame, {report.cpu}")]
