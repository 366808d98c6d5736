"""The paper's experiments, reproduced on our models: ``qpretarget eval paper``.

What is run, per experiment (every run is a :class:`~qpretarget.retarget.Retargeter` on a
synthetic HPE stream made by :mod:`qpretarget.synth`, or on real landmarks):

- **Table I**: the mean error over all finger points for the low-pass factor
  ``alpha`` in {0.1, 0.2, 0.3, 0.4} x the {slow, fast} trajectories x an HPE at {5, 2.5} Hz,
  each the mean over ``seeds`` runs (noise, timing jitter and trajectory differ per seed),
  for the paper's ``clik-prioritized`` and our QP controllers.
- **Table II**: all-joint, fingertip and DIP errors of every method on the slow trajectory
  (alpha 0.2, 5 Hz), including ``qp-weighted`` with the DIP tasks left out (tip-only control)
  so that ``qp-hierarchy`` can be compared with it.
- **Lag and jitter** per filter and HPE rate: an open hand that is still (jitter: the
  spread of the robot's fingertips about a line fitted through time, caused by the HPE
  noise alone), then
  flexes four fingers in one step (lag: the time from the step to the robot's fingertips
  covering half of it). The paper's low-pass filter at every alpha, beside the 1-euro filter.
- **Real landmarks**: Table I and II's runs on a recorded video's landmarks.

Every table has the CLIK baseline twice: with our defaults (``clik-prioritized``: the
paper's text with its errata fixed, 100 Hz, K = 20) and as the authors ran it
(``clik-prioritized:paper``: :meth:`~qpretarget.config.CLIKConfig.paper`, their released
code's settings, paper-notes items 11-16, at its 20 Hz). Table II has all three CLIK modes
in both forms, each with its start-up: the control steps from the first reading until the
fingertip error against the given targets has fallen by a tenth (the paper: "approximately
10 iterations" at the straight start pose, paper-notes item 9).

Errors are the paper's metric (Sec. IV, paper-notes item 8): Euclidean distances between
the desired and the robot's finger points, sampled at 10 Hz, in mm. "Desired" is measured
two ways, and both are reported: against the *true* motion (the synthetic hand's keypoints
at the control step's time, scaled to the robot without any filter: the number a user
cares about, and the only one under which a filter's lag costs anything), and against the
*filtered targets* the controller was given (how well the controller tracks). On real
landmarks there is no truth; the reference is the scaled, unfiltered landmarks of the
full-rate recording, interpolated at each control step. Tables report the former.

Example:
    >>> config = EvalConfig.quick()
    >>> config.seeds, config.duration
    (1, 4.0)
"""

from __future__ import annotations

import dataclasses
import json
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypedDict

import numpy as np

from ..atomic_files import write_text_atomic
from ..config import CLIK_PRESETS, CLIKConfig, RetargeterConfig
from ..exceptions import InputFileNotFound, InvalidParameter
from ..keypoints import FINGER_CHAINS, FINGER_POINT_INDICES, FINGERS, TIP_POINTS
from ..metrics import summarize
from ..models import RobotModel, load_model
from ..preprocess import Preprocessor
from ..results import RetargetResult
from ..retarget import Retargeter
from ..synth import (
    Trajectory,
    fast_trajectory,
    sample_hpe,
    slow_trajectory,
    step_trajectory,
)

#: The paper's Table I (paper-notes item 10): mean error over all joints [mm], by
#: (trajectory, HPE rate [Hz]) and alpha. Their data, their hand model, their simulator.
PAPER_TABLE_I: dict[tuple[str, float], dict[float, float]] = {
    ("slow", 5.0): {0.1: 20.02, 0.2: 17.54, 0.3: 18.90, 0.4: 22.17},
    ("fast", 5.0): {0.1: 22.88, 0.2: 21.79, 0.3: 20.14, 0.4: 21.78},
    ("slow", 2.5): {0.1: 18.34, 0.2: 17.20, 0.3: 16.62, 0.4: 17.21},
    ("fast", 2.5): {0.1: 23.69, 0.2: 23.32, 0.3: 19.60, 0.4: 19.53},
}
#: The paper's Table II (slow trajectory): all joints [mm] and fingertips (unit unknown,
#: paper-notes item 8: compare the ranking only).
PAPER_TABLE_II: dict[str, tuple[float, float]] = {
    "clik-single": (21.20, 0.3987),
    "clik-augmented": (15.54, 0.4513),
    "clik-prioritized": (19.38, 0.3699),
}
#: The paper's reaction time at alpha 0.2 and a 5 Hz HPE [s] (Sec. IV).
PAPER_LAG_S = 1.3
#: The paper's control iterations at the start before the error falls (Sec. IV-A).
PAPER_STARTUP_ITERATIONS = 10
#: The fall of the fingertip error that ends the start-up (see :func:`startup_steps`) [-].
STARTUP_FALL = 0.1

#: The suffix of a method label run with the CLIK preset of that name (``:paper``).
PRESET_SEPARATOR = ":"
#: The preset the evaluation runs beside our CLIK defaults.
PAPER_PRESET = "paper"
#: The CLIK baselines the QP controllers are judged against: ours, and the authors'.
BASELINES = ("clik-prioritized", f"clik-prioritized{PRESET_SEPARATOR}{PAPER_PRESET}")

#: Methods by label: (registered controller, its parameters, or its whole configuration).
#: ``clik-*:paper`` is the CLIK mode with :meth:`~qpretarget.config.CLIKConfig.paper` (its
#: own 20 Hz loop).
METHODS: dict[str, tuple[str, dict[str, Any] | CLIKConfig]] = {
    "clik-single": ("clik-single", {}),
    "clik-augmented": ("clik-augmented", {}),
    "clik-prioritized": ("clik-prioritized", {}),
    **{f"{mode}{PRESET_SEPARATOR}{name}": (mode, preset())
       for name, preset in CLIK_PRESETS.items()
       for mode in ("clik-single", "clik-augmented", "clik-prioritized")},
    "qp-weighted": ("qp-weighted", {}),
    "qp-hierarchy": ("qp-hierarchy", {}),
    "qp-tips-only": ("qp-weighted", {"dip_cost": 0.0}),
}


def paper_table_ii(method: str) -> tuple[float, float] | None:
    """The paper's Table II numbers of a method label (a preset's row: its CLIK mode's).

    Example:
        >>> paper_table_ii("clik-augmented:paper"), paper_table_ii("qp-weighted")
        ((15.54, 0.4513), None)
    """
    return PAPER_TABLE_II.get(method.partition("+")[0].partition(PRESET_SEPARATOR)[0])


def is_prioritized_baseline(method: str) -> bool:
    """True for a ``clik-prioritized`` row, with or without a preset (the paper's Table I).

    Example:
        >>> [is_prioritized_baseline(m) for m in ("clik-prioritized:paper", "qp-weighted")]
        [True, False]
    """
    return method.partition(PRESET_SEPARATOR)[0] == "clik-prioritized"

#: Time the step experiment runs on after its still phase [s]; the step falls in its first
#: HPE period, so a lag is at most this.
STEP_WINDOW_S = 4.0

TIPS = list(TIP_POINTS)
MOVING_TIPS = list(TIP_POINTS[1:])  # the step moves all but the thumb


@dataclass
class EvalConfig:
    """What ``qpretarget eval paper`` runs; :meth:`quick` is the CI-sized version.

    Attributes:
        model: Built-in model name or MJCF path (the paper's hand is on a UR10 arm).
        duration: Length of the slow and fast trajectories [s] (the paper's: about 20 s).
        seeds: Runs per configuration (the paper averages 2).
        noise_std: HPE coordinate noise [m].
        timing_jitter: HPE timing jitter as a fraction of the HPE period (the paper's HPE
            has "an altering frequency").
        control_rate: Control steps per second [Hz].
        alphas: Low-pass factors of Table I and of the lag experiment.
        trajectories: Synthetic trajectories of Table I.
        hpe_rates: HPE rates of Table I and of the lag experiment [Hz].
        table1_methods: Methods of Table I (labels of :data:`METHODS`, or one of them with
            ``+one-euro``: see :func:`make_retargeter`).
        table2_methods: Methods of Table II.
        lag_methods: Methods of the lag experiment.
        lag_seeds: Step experiments per filter and HPE rate (the step falls at a different
            phase of the HPE clock in each).
        still_duration: Still hand before the step [s] (jitter is measured there).
        landmarks: A landmarks file for the real-data tables, or None to leave them out.
        real_rates: HPE rates of the real-data Table I [Hz]; None is the recording's own.
    """

    model: str = "shadow_ur10"
    duration: float = 20.0
    seeds: int = 3
    noise_std: float = 0.003
    timing_jitter: float = 0.1
    control_rate: float = 100.0
    alphas: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4)
    trajectories: tuple[str, ...] = ("slow", "fast")
    hpe_rates: tuple[float, ...] = (5.0, 2.5)
    table1_methods: tuple[str, ...] = ("clik-prioritized", "clik-prioritized:paper",
                                       "qp-weighted", "qp-hierarchy", "qp-hierarchy+one-euro")
    table2_methods: tuple[str, ...] = tuple(METHODS)
    lag_methods: tuple[str, ...] = ("clik-prioritized", "clik-prioritized:paper",
                                    "qp-hierarchy")
    lag_seeds: int = 4
    still_duration: float = 8.0
    landmarks: str | None = None
    real_rates: tuple[float | None, ...] = (None, 5.0, 2.5)

    def __post_init__(self) -> None:
        # Checked here, before minutes of synthetic runs, not when the real tables start.
        for name in ("seeds", "lag_seeds"):
            if int(getattr(self, name)) < 1:
                raise InvalidParameter(f"{name} must be at least 1, got {getattr(self, name)}.")
        for name in ("duration", "still_duration", "control_rate"):
            if not getattr(self, name) > 0:
                raise InvalidParameter(f"{name} must be positive, got {getattr(self, name)}.")
        if not (self.alphas and self.hpe_rates and self.trajectories):
            raise InvalidParameter("alphas, hpe_rates and trajectories must not be empty.")
        if self.landmarks is not None and not Path(self.landmarks).is_file():
            raise InputFileNotFound(f"No landmarks file at {self.landmarks}; pass an existing "
                                    "file, or leave the real-data tables out (landmarks=None, "
                                    "--landmarks none).")

    @classmethod
    def quick(cls, **overrides: Any) -> EvalConfig:
        """A small configuration for CI: every table, one seed, short trajectories.

        Example:
            >>> EvalConfig.quick(model="shadow_hand").model
            'shadow_hand'
        """
        values: dict[str, Any] = dict(duration=4.0, seeds=1, lag_seeds=1, still_duration=4.0,
                                      real_rates=(5.0,))
        values.update(overrides)
        return cls(**values)


# --------------------------------------------------------------------------------------
# One run and its errors
# --------------------------------------------------------------------------------------


def reference_points(result: RetargetResult, preprocessor: Preprocessor, t: np.ndarray,
                     keypoints: np.ndarray) -> np.ndarray:
    """The unfiltered scaled targets of a keypoint stream, placed on the robot's palm.

    ``keypoints`` (K, 21, 3) sampled at ``t`` (K,) are linearly interpolated at each control
    step of ``result``, scaled to the robot by ``preprocessor`` without filtering, and put
    in the world at the robot's palm pose of that step (as the Retargeter logs its
    ``desired`` points, so that the palm's own error does not enter the finger errors).
    Non-finite frames of the stream are left out of the interpolation.

    Returns:
        (steps, 21, 3) world points [m].
    """
    good = np.all(np.isfinite(keypoints), axis=(1, 2))
    t, keypoints = np.asarray(t)[good], np.asarray(keypoints)[good]
    k = np.clip(np.searchsorted(t, result.t, side="right") - 1, 0, max(len(t) - 2, 0))
    if len(t) > 1:
        w = np.clip((result.t - t[k]) / (t[k + 1] - t[k]), 0.0, 1.0)[:, None, None]
        frames = (1.0 - w) * keypoints[k] + w * keypoints[k + 1]
    else:
        frames = np.repeat(keypoints[:1], len(result.t), axis=0)
    palm = result.extra["palm_pose"]
    hand = np.stack([preprocessor.hand_points(frame) for frame in frames])
    return palm[:, :1] + np.einsum("kpj,kij->kpi", hand, palm[:, 1:])


def run_errors(result: RetargetResult, reference: np.ndarray | None) -> dict[str, Any]:
    """The paper's errors of a run [mm], against ``reference`` and the filtered targets.

    Keys: ``all_joints_mm``, ``fingertips_mm``, ``dips_mm``, ``per_finger_mm`` (against the
    reference, or the targets when it is None), the same with a ``target_`` prefix against
    the filtered targets, ``violations``, ``max_violation_rad``, ``clamped_steps``,
    ``failed_solves``, ``step_median_us``.
    """
    against_targets = summarize(result)
    against = (summarize(dataclasses.replace(result, desired=reference))
               if reference is not None else against_targets)
    return {
        "all_joints_mm": against.all_joints_mm,
        "fingertips_mm": against.fingertips_mm,
        "dips_mm": against.dips_mm,
        "per_finger_mm": against.per_finger_mm,
        "target_all_joints_mm": against_targets.all_joints_mm,
        "target_fingertips_mm": against_targets.fingertips_mm,
        "target_dips_mm": against_targets.dips_mm,
        "violations": against_targets.joint_limit_violations,
        "max_violation_rad": against_targets.max_violation_rad,
        "clamped_steps": against_targets.clamped_steps,
        "failed_solves": against_targets.failed_solves,
        "step_median_us": against_targets.step_median_us,
    }


def make_retargeter(robot: RobotModel, method: str, alpha: float, control_rate: float,
                    keypoint_filter: str | None = None,
                    filter_params: dict[str, Any] | None = None,
                    hpe_rate: float | None = None) -> Retargeter:
    """A Retargeter running one of :data:`METHODS` with the given filter.

    A method label may end in ``+one-euro`` (``qp-hierarchy+one-euro``): the method with
    the 1-euro filter in place of eq. 2, set by :func:`one_euro_params` for ``hpe_rate``
    and ``alpha`` (``alpha`` then sets how smooth it is at rest).

    Example:
        >>> robot = load_model("shadow_hand")
        >>> make_retargeter(robot, "qp-tips-only", 0.2, 100.0).controller.config.dip_cost
        0.0
        >>> retargeter = make_retargeter(robot, "qp-weighted+one-euro", 0.2, 100.0, hpe_rate=5.0)
        >>> type(retargeter.preprocessor.keypoint_filter).__name__
        'OneEuroFilter'
        >>> make_retargeter(robot, "clik-prioritized:paper", 0.2, 100.0).control_rate
        20.0
    """
    base, _, with_filter = method.partition("+")
    if base not in METHODS:
        raise InvalidParameter(f"Unknown method {method!r}: choose one of {sorted(METHODS)}, "
                               "optionally with '+one-euro'.")
    if with_filter:
        if with_filter != "one-euro" or hpe_rate is None:
            raise InvalidParameter(f"{method!r}: only '+one-euro' is known, and it needs "
                                   "hpe_rate.")
        keypoint_filter, filter_params = "one-euro", one_euro_params(hpe_rate, alpha)
    controller, params = METHODS[base]
    if isinstance(params, CLIKConfig):
        # A whole configuration (a preset): its own control rate, when it has one, counts.
        return Retargeter(robot, alpha=alpha, control_rate=control_rate,
                          keypoint_filter=keypoint_filter, filter_params=filter_params,
                          config=RetargeterConfig(controller=controller,
                                                  controller_config=params))
    return Retargeter(robot, controller=controller, alpha=alpha, control_rate=control_rate,
                      keypoint_filter=keypoint_filter, filter_params=filter_params, **params)


def synthetic_trajectory(name: str, duration: float, seed: int) -> Trajectory:
    """The slow or fast trajectory of a seed, with a wrist path for the arm to follow.

    Example:
        >>> synthetic_trajectory("fast", duration=2.0, seed=1).keypoints.shape[1:]
        (21, 3)
    """
    makers = {"slow": slow_trajectory, "fast": fast_trajectory}
    return makers[name](duration=duration, wrist_motion=True, seed=seed)


def hpe_stream(trajectory: Trajectory, rate: float, config: EvalConfig,
               seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The trajectory as an HPE at ``rate`` Hz delivers it, with noise and timing jitter.

    Example:
        >>> motion = synthetic_trajectory("slow", duration=2.0, seed=0)
        >>> hpe_t, frames = hpe_stream(motion, 5.0, EvalConfig.quick(), seed=0)
        >>> len(hpe_t), frames.shape[1:]
        (11, (21, 3))
    """
    return sample_hpe(trajectory, rate=rate, noise_std=config.noise_std,
                      jitter=config.timing_jitter / rate, seed=seed)


# --------------------------------------------------------------------------------------
# Tables I and II
# --------------------------------------------------------------------------------------


def _mean_over(runs: list[dict[str, Any]], key: str) -> float:
    return float(np.mean([run[key] for run in runs]))


def _aggregate(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Means over seeds of the run errors, with the per-seed values and their spread."""
    keys = ("all_joints_mm", "fingertips_mm", "dips_mm", "target_all_joints_mm",
            "target_fingertips_mm", "target_dips_mm", "step_median_us")
    row: dict[str, Any] = {key: _mean_over(runs, key) for key in keys}
    row["all_joints_std_mm"] = float(np.std([run["all_joints_mm"] for run in runs]))
    row["per_finger_mm"] = {f: float(np.mean([run["per_finger_mm"][f] for run in runs]))
                            for f in FINGERS}
    row["violations"] = int(sum(run["violations"] for run in runs))
    row["max_violation_rad"] = float(max(run["max_violation_rad"] for run in runs))
    row["clamped_steps"] = int(sum(run["clamped_steps"] for run in runs))
    failed = [run["failed_solves"] for run in runs]
    row["failed_solves"] = None if any(f is None for f in failed) else int(sum(failed))
    row["seeds"] = [{key: run[key] for key in ("all_joints_mm", "fingertips_mm", "dips_mm")}
                    for run in runs]
    return row


def _synthetic_runs(robot: RobotModel, config: EvalConfig, trajectory: str, rate: float,
                    alpha: float, method: str, keep: dict[str, RetargetResult] | None = None,
                    ) -> list[dict[str, Any]]:
    runs = []
    for seed in range(config.seeds):
        motion = synthetic_trajectory(trajectory, config.duration, seed)
        hpe_t, frames = hpe_stream(motion, rate, config, seed)
        retargeter = make_retargeter(robot, method, alpha, config.control_rate,
                                     hpe_rate=rate)
        result = retargeter.run(hpe_t, frames)
        reference = reference_points(result, retargeter.preprocessor, motion.t, motion.keypoints)
        runs.append(run_errors(result, reference))
        if keep is not None and seed == 0:
            keep[method] = dataclasses.replace(result, desired=reference)
    return runs


def table_one(robot: RobotModel, config: EvalConfig,
              tick: Callable[[str], None] = lambda _: None,
              keep: dict[str, dict[str, RetargetResult]] | None = None) -> list[dict[str, Any]]:
    """Table I: one row per trajectory, HPE rate, alpha and method (means over seeds).

    ``keep``, when given, gets seed 0's results at alpha 0.2 and the first HPE rate, by
    trajectory and method, each with the true motion as its ``desired`` points.
    """
    rows = []
    for trajectory in config.trajectories:
        for rate in config.hpe_rates:
            for alpha in config.alphas:
                kept = (keep.setdefault(trajectory, {}) if keep is not None
                        and rate == config.hpe_rates[0] and alpha == 0.2 else None)
                for method in config.table1_methods:
                    tick(f"table I {trajectory} {rate:g} Hz alpha {alpha:g} {method}")
                    runs = _synthetic_runs(robot, config, trajectory, rate, alpha, method,
                                           kept)
                    paper = PAPER_TABLE_I.get((trajectory, rate), {}).get(alpha)
                    rows.append({"trajectory": trajectory, "hpe_rate": rate, "alpha": alpha,
                                 "method": method, **_aggregate(runs),
                                 "paper_all_joints_mm": (paper if is_prioritized_baseline(
                                     method) else None)})
    return rows


def table_two(robot: RobotModel, config: EvalConfig, keep: dict[str, RetargetResult],
              trajectory: str = "slow", rate: float = 5.0, alpha: float = 0.2,
              tick: Callable[[str], None] = lambda _: None,
              table1: list[dict[str, Any]] | None = None,
              table1_results: dict[str, RetargetResult] | None = None,
              ) -> list[dict[str, Any]]:
    """Table II: every method on the slow trajectory; ``keep`` gets seed 0's results.

    A method that Table I ran in the same configuration is not run again: its row of
    ``table1`` (and its kept result of ``table1_results``) is reused, the runs being
    deterministic.
    """
    rows = []
    for method in config.table2_methods:
        done = _row(table1 or [], trajectory=trajectory, hpe_rate=rate, alpha=alpha,
                    method=method)
        if done is not None and table1_results and method in table1_results:
            keep[method] = table1_results[method]
            aggregate = {k: v for k, v in done.items()
                         if k not in ("trajectory", "hpe_rate", "alpha", "method",
                                      "paper_all_joints_mm")}
        else:
            tick(f"table II {method}")
            aggregate = _aggregate(_synthetic_runs(robot, config, trajectory, rate, alpha,
                                                   method, keep))
        paper = paper_table_ii(method)
        steps = startup_steps(keep[method])
        control_rate = round(1.0 / float(np.median(np.diff(keep[method].t))), 6)
        rows.append({"trajectory": trajectory, "hpe_rate": rate, "alpha": alpha,
                     "method": method, **aggregate,
                     "startup_steps": steps, "startup_s": steps / control_rate,
                     "control_rate": control_rate,
                     "paper_all_joints_mm": paper[0] if paper else None,
                     "paper_fingertips": paper[1] if paper else None})
    return rows


def startup_steps(result: RetargetResult, fall: float = STARTUP_FALL) -> int:
    """Control steps from the first one with targets until the error starts to fall.

    The mean fingertip error against the targets the controller was given (``targets``),
    from the first step that has them; the start-up ends at the first step whose error is
    ``fall`` below the first step's (a tenth by default). The paper's "approximately 10
    iterations at the beginning of the trajectory tracking until the error value
    decreases" (paper-notes item 9) is this count for its controller. A run whose error
    never falls that far gives its number of steps.

    Example:
        >>> import numpy as np
        >>> t = np.arange(6) * 0.05
        >>> points = np.zeros((6, 21, 3)); targets = np.full((6, 21, 3), np.nan)
        >>> targets[1:, list(TIP_POINTS)] = 0.0
        >>> targets[1:, list(TIP_POINTS), 0] = [[1.0], [1.0], [0.95], [0.85], [0.5]]
        >>> result = RetargetResult(t=t, q=np.zeros((6, 1)), joint_names=np.array(["j"]),
        ...     targets=targets, desired=targets, robot_points=points,
        ...     site_names=np.array([]), step_time=np.zeros(6), hpe_t=t, keypoints=points)
        >>> startup_steps(result)
        3
    """
    wanted = result.targets[:, TIPS]
    given = np.all(np.isfinite(wanted), axis=(1, 2))
    if not given.any():
        return 0
    first = int(np.argmax(given))
    error = np.linalg.norm(result.robot_points[first:, TIPS] - wanted[first:], axis=-1).mean(
        axis=1)
    fallen = np.nonzero(error <= (1.0 - fall) * error[0])[0]
    return int(fallen[0]) if fallen.size else int(len(error))


# --------------------------------------------------------------------------------------
# Lag and jitter
# --------------------------------------------------------------------------------------


def one_euro_params(rate: float, alpha: float = 0.2) -> dict[str, float]:
    """1-euro settings for an HPE at ``rate`` Hz, set against eq. 2 with ``alpha``.

    At rest the 1-euro filter is a first-order filter with factor
    :math:`a = r / (r + 1)`, :math:`r = 2 \\pi f_{min} T`, :math:`T = 1/\\mathrm{rate}`;
    :math:`a = \\alpha` would make it exactly as smooth as the paper's filter when the hand
    is still, at :math:`f_\\alpha = \\alpha / ((1 - \\alpha)\\, 2 \\pi T)`. HPE noise also
    raises its cutoff (by :math:`\\beta |\\dot x|`), so the rest cutoff is set lower,
    :data:`ONE_EURO_REST_FRACTION` of :math:`f_\\alpha`, and ``beta`` opens it when the hand
    moves. The three constants were picked by a small sweep on this module's step
    experiment (rest fraction 0.3 or 0.5, beta 5 or 10, speed cutoff 0.5 or 1 Hz) as the
    lowest lag whose jitter stays below eq. 2's at alpha 0.2, at both 5 and 2.5 Hz.

    Example:
        >>> round(one_euro_params(5.0)["min_cutoff"], 4)
        0.0597
    """
    if not (math.isfinite(rate) and rate > 0.0):
        raise InvalidParameter(f"The HPE rate must be a positive number of Hz, got {rate}.")
    if not 0.0 < alpha < 1.0:
        raise InvalidParameter(
            "The 1-euro settings follow eq. 2's alpha, so {option} must be in (0, 1) here (1 "
            f"means no filtering, which no rest cutoff matches), got {alpha}.",
            parameter="alpha")
    period = 1.0 / rate
    matched = alpha / ((1.0 - alpha) * 2.0 * math.pi * period)
    return {"min_cutoff": ONE_EURO_REST_FRACTION * matched, "beta": ONE_EURO_BETA,
            "d_cutoff": ONE_EURO_D_CUTOFF}


#: Rest cutoff of the 1-euro filter as a fraction of the one matching eq. 2 [-], its speed
#: coefficient [Hz s/m] and the cutoff of its speed estimate [Hz] (see one_euro_params).
ONE_EURO_REST_FRACTION = 0.3
ONE_EURO_BETA = 5.0
ONE_EURO_D_CUTOFF = 1.0


def _hand_frame(points: np.ndarray, palm: np.ndarray) -> np.ndarray:
    """World points (K, P, 3) in the palm frame of each step (palm (K, 4, 3))."""
    return np.einsum("kpi,kij->kpj", points - palm[:, :1], palm[:, 1:])


class StepMetrics(TypedDict):
    """What :func:`step_metrics` measures of one still-then-step run."""

    lag_s: float
    jitter_mm: float
    jitter_speed_mm_s: float
    final_progress: float
    progress: np.ndarray  # the mean fingertip progress at each step of the run


def step_metrics(result: RetargetResult, reference: np.ndarray, step_time: float,
                 settle_from: float) -> StepMetrics:
    """Lag [s] and jitter [mm] of a still-then-step run.

    The fingertips of the four moving fingers, in the palm frame: their progress is the
    projection of their displacement since the step onto the reference's displacement,
    over its length; the lag is the time from the step until the mean progress reaches
    one half. The jitter is the root mean square distance of every fingertip from a
    straight line fitted through its positions over time while the hand is still (from
    ``settle_from`` to the step; the line takes out slow convergence), caused by
    the HPE noise through the filter and the controller; ``jitter_speed_mm_s`` is the root
    mean square fingertip speed over the same window, a second view of the same noise
    that needs a shorter window to settle.
    """
    palm = result.extra["palm_pose"]
    robot_tips = _hand_frame(result.robot_points[:, MOVING_TIPS], palm)
    wanted = _hand_frame(reference[:, MOVING_TIPS], palm)
    before = (result.t >= settle_from) & (result.t < step_time)
    start = robot_tips[before].mean(axis=0)
    stroke = wanted[-1] - wanted[before].mean(axis=0)
    progress = np.einsum("kpi,pi->kp", robot_tips - start, stroke) / np.einsum(
        "pi,pi->p", stroke, stroke)
    mean_progress = progress.mean(axis=1)
    after = np.nonzero((result.t >= step_time) & (mean_progress >= 0.5))[0]
    lag = float(result.t[after[0]] - step_time) if after.size else float("nan")
    all_tips = _hand_frame(result.robot_points[:, TIPS], palm)[before]
    # A straight line through time is taken out first: a slow creep toward the targets
    # while the hand is still is convergence, not jitter.
    t_still = result.t[before] - result.t[before].mean()
    basis = np.stack([np.ones_like(t_still), t_still], axis=1)
    flat = all_tips.reshape(len(t_still), -1)
    trend = basis @ np.linalg.lstsq(basis, flat, rcond=None)[0]
    spread = (flat - trend).reshape(all_tips.shape)
    jitter = float(np.sqrt(np.mean(np.sum(spread * spread, axis=-1))) * 1e3)
    speed = np.linalg.norm(np.diff(all_tips, axis=0), axis=-1) / np.diff(result.t[before])[:, None]
    return {"lag_s": lag, "jitter_mm": jitter, "jitter_speed_mm_s": float(
        np.sqrt(np.mean(speed * speed)) * 1e3), "final_progress": float(mean_progress[-1]),
            "progress": mean_progress}


def lag_table(robot: RobotModel, config: EvalConfig,
              tick: Callable[[str], None] = lambda _: None,
              curves: dict[tuple[str, float, str], tuple[np.ndarray, np.ndarray, float]]
              | None = None) -> list[dict[str, Any]]:
    """Lag and jitter per filter (eq. 2 at every alpha, the 1-euro filter), rate and method.

    ``curves``, when given, gets the first run's mean fingertip progress of every row, by
    ``(filter, hpe_rate, method)``, as ``(t, progress, step_time)``.
    """
    filters: list[tuple[str, float, str | None, dict[str, float] | None]] = [
        (f"lowpass alpha {alpha:g}", alpha, None, None) for alpha in config.alphas]
    rows = []
    duration = config.still_duration + STEP_WINDOW_S
    for rate in config.hpe_rates:
        one_euro = one_euro_params(rate)
        for label, alpha, name, params in filters + [("one-euro", 0.2, "one-euro", one_euro)]:
            for method in config.lag_methods:
                tick(f"lag {rate:g} Hz {label} {method}")
                runs: list[StepMetrics] = []
                for seed in range(config.lag_seeds):
                    # The step falls at another phase of the HPE clock in each run.
                    step_at = config.still_duration + (seed + 0.5) / (config.lag_seeds * rate)
                    motion = step_trajectory(duration=duration, rate=100.0, step_time=step_at,
                                             wrist_motion=False, seed=seed)
                    hpe_t, frames = sample_hpe(motion, rate=rate, noise_std=config.noise_std,
                                               seed=seed)
                    retargeter = make_retargeter(robot, method, alpha, config.control_rate,
                                                 keypoint_filter=name, filter_params=params)
                    result = retargeter.run(hpe_t, frames)
                    reference = reference_points(result, retargeter.preprocessor, motion.t,
                                                 motion.keypoints)
                    runs.append(step_metrics(result, reference, step_at,
                                             settle_from=min(1.0, step_at / 2)))
                    if curves is not None and seed == 0:
                        curves[(label, rate, method)] = (result.t, runs[-1]["progress"],
                                                         step_at)
                rows.append({
                    "filter": label, "filter_name": name or "lowpass", "alpha": alpha,
                    "filter_params": params or {"alpha": alpha}, "hpe_rate": rate,
                    "method": method,
                    "lag_s": float(np.nanmedian([run["lag_s"] for run in runs])),
                    "lag_runs_s": [run["lag_s"] for run in runs],
                    "jitter_mm": float(np.mean([run["jitter_mm"] for run in runs])),
                    "jitter_speed_mm_s": float(np.mean([run["jitter_speed_mm_s"]
                                                        for run in runs])),
                    "final_progress": float(np.mean([run["final_progress"] for run in runs])),
                })
    return rows


# --------------------------------------------------------------------------------------
# Real landmarks
# --------------------------------------------------------------------------------------


def real_tables(robot: RobotModel, config: EvalConfig,
                tick: Callable[[str], None] = lambda _: None) -> dict[str, Any]:
    """Tables I and II on the landmarks file of ``config``: errors against the recording.

    Table I: alpha x HPE rate (the recording's own rate, and resampled to slower ones) x
    the Table I methods. Table II: every Table II method at alpha 0.2 and the first HPE
    rate of the Table I grid.
    """
    from ..io import read_keypoints

    landmarks = config.landmarks
    if landmarks is None:
        raise InvalidParameter("real_tables needs a landmarks file (config.landmarks).",
                               parameter="landmarks")
    sequence = read_keypoints(landmarks)
    native = float(1.0 / np.median(np.diff(sequence.t)))

    def run(method: str, alpha: float, rate: float | None) -> dict[str, Any]:
        retargeter = make_retargeter(robot, method, alpha, config.control_rate,
                                     hpe_rate=rate or native)
        result = retargeter.run(sequence.t, sequence.keypoints, hpe_rate=rate)
        reference = reference_points(result, retargeter.preprocessor, sequence.t,
                                     sequence.keypoints)
        return run_errors(result, reference)

    table1 = []
    for rate in config.real_rates:
        for alpha in config.alphas:
            for method in config.table1_methods:
                tick(f"real {rate or native:g} Hz alpha {alpha:g} {method}")
                table1.append({"hpe_rate": rate or native, "alpha": alpha, "method": method,
                               **_aggregate([run(method, alpha, rate)])})
    rate = config.real_rates[0]
    table2 = []
    for method in config.table2_methods:
        # Table I's row when it ran the same configuration (the runs are deterministic).
        done = _row(table1, hpe_rate=rate or native, alpha=0.2, method=method)
        if done is None:
            tick(f"real table II {method}")
            done = {"hpe_rate": rate or native, "alpha": 0.2, "method": method,
                    **_aggregate([run(method, 0.2, rate)])}
        table2.append(done)
    return {"file": Path(landmarks).name, "frames": int(len(sequence.t)),
            "native_rate": native, "table_i": table1, "table_ii": table2}


# --------------------------------------------------------------------------------------
# The whole evaluation, its goals, its report
# --------------------------------------------------------------------------------------


def _row(rows: Iterable[dict[str, Any]], **match: Any) -> dict[str, Any] | None:
    for row in rows:
        if all(row.get(key) == value for key, value in match.items()):
            return row
    return None


def evaluate_goals(results: dict[str, Any]) -> list[dict[str, Any]]:
    """The issue's goals, each with its verdict (``met``: True/False/None) and evidence."""
    goals = []
    tables = [("synthetic", results["table_i"])]
    if results.get("real"):
        tables.append(("real", results["real"]["table_i"]))
    for baseline in BASELINES:
        if baseline != BASELINES[0] and not any(r["method"] == baseline
                                                for r in results["table_i"]):
            continue  # the preset's goal only where its rows were run
        goals.append(_beats_baseline(tables, baseline))
    table2 = results["table_ii"]
    hierarchy, tips_only = _row(table2, method="qp-hierarchy"), _row(table2, method="qp-tips-only")
    if hierarchy and tips_only:
        # "Keeps the fingertip error": within 5 % or 0.05 mm of tip-only control.
        kept = hierarchy["fingertips_mm"] <= max(1.05 * tips_only["fingertips_mm"],
                                                 tips_only["fingertips_mm"] + 0.05)
        lowered = hierarchy["dips_mm"] < tips_only["dips_mm"]
        goals.append({
            "goal": "qp-hierarchy keeps the fingertip error of tip-only control (within 5 % "
                    "or 0.05 mm) while lowering the DIP error (Table II)",
            "met": bool(kept and lowered),
            "evidence": (f"fingertips {hierarchy['fingertips_mm']:.3f} vs "
                         f"{tips_only['fingertips_mm']:.3f} mm, DIPs "
                         f"{hierarchy['dips_mm']:.3f} vs {tips_only['dips_mm']:.3f} mm"),
        })
    lag = results["lag"]
    verdicts, evidence = [], []
    for rate in sorted({r["hpe_rate"] for r in lag}, reverse=True):
        for method in sorted({r["method"] for r in lag}):
            paper = _row(lag, filter="lowpass alpha 0.2", hpe_rate=rate, method=method)
            better = _row(lag, filter="one-euro", hpe_rate=rate, method=method)
            if not paper or not better:
                continue
            ok = (better["lag_s"] < paper["lag_s"] / 3.0
                  and better["jitter_mm"] <= paper["jitter_mm"])
            verdicts.append(ok)
            evidence.append(f"{rate:g} Hz {method}: lag {better['lag_s']:.2f} vs "
                            f"{paper['lag_s']:.2f} s, jitter {better['jitter_mm']:.2f} vs "
                            f"{paper['jitter_mm']:.2f} mm")
    goals.append({
        "goal": "the 1-euro filter's lag under a third of the paper's low-pass filter "
                "(alpha 0.2) at equal or lower jitter",
        "met": bool(verdicts) and all(verdicts), "evidence": "; ".join(evidence)})
    return goals


def _beats_baseline(tables: list[tuple[str, list[dict[str, Any]]]],
                    baseline: str) -> dict[str, Any]:
    """The goal "QP controllers beat ``baseline`` on fingertip error in every Table I cell",
    with the all-joint cells counted beside it in the evidence."""
    losses: list[str] = []
    counts: list[str] = []
    all_joint_counts: list[str] = []
    violations = 0
    qp_methods: list[str] = []
    for name, table in tables:
        cells = sorted({(r.get("trajectory", "real"), r["hpe_rate"], r["alpha"])
                        for r in table})
        methods = [m for m in ("qp-weighted", "qp-hierarchy")
                   if any(r["method"] == m for r in table)]
        qp_methods += methods
        lost_before, compared, all_better = len(losses), 0, 0
        for trajectory, rate, alpha in cells:
            where = {"hpe_rate": rate, "alpha": alpha}
            if name == "synthetic":
                where["trajectory"] = trajectory
            paper = _row(table, method=baseline, **where)
            for method in methods:
                ours = _row(table, method=method, **where)
                if paper is None or ours is None:
                    continue
                compared += 1
                violations += ours["violations"]
                all_better += ours["all_joints_mm"] < paper["all_joints_mm"]
                if not ours["fingertips_mm"] < paper["fingertips_mm"]:
                    losses.append(f"{name} {method} {trajectory} {rate:g} Hz alpha {alpha:g}: "
                                  f"{ours['fingertips_mm']:.2f} vs "
                                  f"{paper['fingertips_mm']:.2f} mm")
        counts.append(f"{name}: {compared - (len(losses) - lost_before)} of {compared} "
                      "cells better")
        all_joint_counts.append(f"{name} {all_better} of {compared}")
    what = (baseline if baseline == BASELINES[0]
            else f"{baseline} (the authors' settings, CLIKConfig.paper())")
    return {
        "goal": f"QP controllers beat {what} on fingertip error at every alpha and "
                "HPE rate (Table I, and its real-landmark version), with zero joint-limit "
                "violations",
        "met": bool(qp_methods) and not losses and violations == 0,
        "evidence": ("; ".join(counts) + f"; QP violations {violations}"
                     + f"; over all joints: {', '.join(all_joint_counts)} cells better"
                     + ("; worse: " + "; ".join(losses) if losses else "")),
    }


def check_results(results: dict[str, Any]) -> list[str]:
    """What is wrong with ``results`` (an empty list when nothing is): the report's self-check.

    Every reported number must be finite; a mean over seeds must be the mean of the seeds
    listed; the all-joint error must equal the per-finger sums over the 20 finger points;
    QP controllers must report zero violations; every lag must lie between 0 and the time
    left after the step.
    """
    problems = []

    def finite(value: Any, where: str) -> None:
        if isinstance(value, dict):
            for key, item in value.items():
                finite(item, f"{where}.{key}")
        elif isinstance(value, list):
            for i, item in enumerate(value):
                finite(item, f"{where}[{i}]")
        elif isinstance(value, float) and not math.isfinite(value):
            problems.append(f"{where} is {value}")

    tables = [("table_i", results["table_i"]), ("table_ii", results["table_ii"])]
    if results.get("real"):
        tables += [("real.table_i", results["real"]["table_i"]),
                   ("real.table_ii", results["real"]["table_ii"])]
    for name, rows in tables:
        for i, row in enumerate(rows):
            where = f"{name}[{i}] ({row['method']})"
            finite({k: v for k, v in row.items() if not k.startswith("paper")}, where)
            seeds = [seed["all_joints_mm"] for seed in row["seeds"]]
            if not math.isclose(np.mean(seeds), row["all_joints_mm"], rel_tol=1e-9):
                problems.append(f"{where}: mean of the seeds {np.mean(seeds)} != "
                                f"{row['all_joints_mm']}")
            from_fingers = sum(row["per_finger_mm"].values()) / len(FINGER_POINT_INDICES)
            if not math.isclose(from_fingers, row["all_joints_mm"], rel_tol=1e-6):
                problems.append(f"{where}: per-finger sums give {from_fingers} mm over all "
                                f"joints, the row says {row['all_joints_mm']}")
            if row["method"].startswith("qp-") and row["violations"]:
                problems.append(f"{where}: {row['violations']} joint-limit violations")
    for i, row in enumerate(results["lag"]):
        finite({k: v for k, v in row.items() if k != "lag_runs_s"}, f"lag[{i}]")
        if not 0.0 <= row["lag_s"] <= results["settings"]["step_window_s"]:
            problems.append(f"lag[{i}] ({row['filter']}): lag {row['lag_s']} s outside "
                            f"[0, {results['settings']['step_window_s']}]")
    return problems


def run_paper_evaluation(config: EvalConfig, out: str | Path,
                         progress: bool | None = None) -> dict[str, Any]:
    """Run every experiment of ``config``; write ``out/report.md``, ``results.json``, figures.

    Returns the results written to ``results.json``.

    Example:
        >>> # run_paper_evaluation(EvalConfig.quick(), "eval-out")["goals"][0]["met"]
    """
    from .bench import cpu_name, versions
    from .plots import plot_finger_errors, plot_point_errors_by_method, plot_step_responses

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    robot = load_model(config.model)
    started = time.perf_counter()
    bar = None
    if progress is None or progress:
        from tqdm import tqdm

        bar = tqdm(desc="eval paper", unit="config", disable=None if progress is None else False)

    def tick(label: str) -> None:
        if bar is not None:
            bar.set_postfix_str(label, refresh=False)
            bar.update()

    timing: dict[str, float] = {}
    clock = time.perf_counter()
    kept: dict[str, dict[str, RetargetResult]] = {}
    table1 = table_one(robot, config, tick, keep=kept)
    timing["table_i_s"] = time.perf_counter() - clock
    clock = time.perf_counter()
    table2_results: dict[str, RetargetResult] = {}
    table2 = table_two(robot, config, table2_results, rate=config.hpe_rates[0], tick=tick,
                       table1=table1, table1_results=kept.get("slow"))
    timing["table_ii_s"] = time.perf_counter() - clock
    clock = time.perf_counter()
    curves: dict[tuple[str, float, str], tuple[np.ndarray, np.ndarray, float]] = {}
    lag = lag_table(robot, config, tick, curves)
    timing["lag_s"] = time.perf_counter() - clock
    real = None
    if config.landmarks:
        clock = time.perf_counter()
        real = real_tables(robot, config, tick)
        timing["real_s"] = time.perf_counter() - clock
    if bar is not None:
        bar.close()
    timing["total_s"] = time.perf_counter() - started

    figures = {}
    for trajectory, by_method in kept.items():
        for method, result in by_method.items():
            # A preset's ':' is no character for a file name on every system.
            name = f"fig6-7_{trajectory}_{method.replace(PRESET_SEPARATOR, '-')}.png"
            figures[f"{trajectory} {method}"] = plot_finger_errors(
                result, out / name, title=f"{trajectory} trajectory, {method}, alpha 0.2, "
                f"{config.hpe_rates[0]:g} Hz HPE: error per finger against the true motion").name
    index = FINGER_CHAINS["index"]
    figures["fig8"] = plot_point_errors_by_method(
        table2_results, list(index[-3:]), out / "fig8_index_tip_and_top_joints.png",
        "slow trajectory: index tip, DIP and PIP (summed) against the true motion").name
    figures["fig9"] = plot_point_errors_by_method(
        table2_results, [index[-1]], out / "fig9_index_tip.png",
        "slow trajectory: index fingertip against the true motion").name
    method = config.lag_methods[-1]
    rate = config.hpe_rates[0]
    shown = {label: (t, progress_curve) for (label, r, m), (t, progress_curve, _) in
             curves.items() if r == rate and m == method
             and label in ("lowpass alpha 0.2", "one-euro")}
    step_at = next(s for (label, r, m), (_, _, s) in curves.items() if r == rate and m == method)
    figures["lag"] = plot_step_responses(
        shown, step_at, out / "lag_step_response.png",
        f"step response, {method}, {rate:g} Hz HPE (first run)").name
    method_curves = {m: (t, progress_curve) for (label, r, m), (t, progress_curve, _) in
                     curves.items() if r == rate and label == "lowpass alpha 0.2"}
    if method_curves:
        figures["lag_methods"] = plot_step_responses(
            method_curves, step_at, out / "lag_step_response_methods.png",
            f"step response per method, eq. 2 alpha 0.2, {rate:g} Hz HPE (first run; "
            f"the paper: about {PAPER_LAG_S:g} s)").name

    settings = dataclasses.asdict(config)
    settings["step_window_s"] = STEP_WINDOW_S
    results: dict[str, Any] = {
        "settings": settings,
        "model": robot.name,
        "versions": versions(), "cpu": cpu_name(),
        "table_i": table1, "table_ii": table2, "lag": lag, "real": real,
        "paper": {"table_i": [{"trajectory": t, "hpe_rate": r, "alpha": a, "all_joints_mm": v}
                              for (t, r), by_alpha in PAPER_TABLE_I.items()
                              for a, v in by_alpha.items()],
                  "table_ii": [{"method": m, "all_joints_mm": v[0], "fingertips": v[1]}
                               for m, v in PAPER_TABLE_II.items()],
                  "lag_s": PAPER_LAG_S, "startup_iterations": PAPER_STARTUP_ITERATIONS},
        "figures": figures, "timing": timing,
    }
    results["preset"] = preset_comparison(results)
    results["goals"] = evaluate_goals(results)
    results["problems"] = check_results(results)
    write_text_atomic(out / "results.json",
                      json.dumps(results, indent=2, default=_json_default) + "\n")
    write_text_atomic(out / "report.md", format_report(results))
    return results


def _best_alphas_of_preset(rows: list[dict[str, Any]]) -> str:
    preset = BASELINES[1]
    if not any(row["method"] == preset for row in rows):
        return ""
    found = best_alphas(rows, preset)
    return (f"Best alpha of `{preset}`: "
            + ", ".join(f"{label} {alpha:g}" for label, alpha in found.items()
                        if not label.endswith("(paper)")) + ".")


def _lag_methods_figure(figures: dict[str, str]) -> str:
    name = figures.get("lag_methods")
    return f"\n![step response per method]({name})\n" if name else ""


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON: {type(value).__name__}")


def _number(value: float | None, digits: int = 2) -> str:
    return "–" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def format_table_one(rows: list[dict[str, Any]], paper: bool = True,
                     key: str = "all_joints_mm") -> str:
    """Table I as markdown: a line per (trajectory, HPE rate, method), a column per alpha.

    With ``paper``, the paper's own row follows ours where it has one.

    Example:
        >>> rows = [{"trajectory": "slow", "hpe_rate": 5.0, "alpha": 0.2, "method": "m",
        ...          "all_joints_mm": 5.0}]
        >>> print(format_table_one(rows).splitlines()[-1])
        | slow | 5 Hz | paper (their data) | 17.54 |
    """
    alphas = sorted({row["alpha"] for row in rows})
    header = "| trajectory | HPE | method | " + " | ".join(f"α={a:g}" for a in alphas) + " |"
    lines = [header, "|" + "---|" * (3 + len(alphas))]
    groups = sorted({(row.get("trajectory", "real"), row["hpe_rate"]) for row in rows},
                    key=lambda g: (g[0], -g[1]))
    methods = list(dict.fromkeys(row["method"] for row in rows))
    for trajectory, rate in groups:
        for method in methods + (["paper (their data)"] if paper else []):
            if method == "paper (their data)":
                values = PAPER_TABLE_I.get((trajectory, rate))
                if not values:
                    continue
                cells = [_number(values.get(a)) for a in alphas]
            else:
                found = [_row(rows, hpe_rate=rate, alpha=a, method=method,
                              **({"trajectory": trajectory} if trajectory != "real" else {}))
                         for a in alphas]
                cells = [_number(r[key]) if r else "–" for r in found]
            lines.append(f"| {trajectory} | {rate:g} Hz | {method} | " + " | ".join(cells)
                         + " |")
    return "\n".join(lines)


def format_table_two(rows: list[dict[str, Any]], paper: bool = True) -> str:
    """Table II as markdown: all-joint, fingertip and DIP errors per method."""
    startup = any("startup_steps" in row for row in rows)
    header = ("| method | all joints mm | fingertips mm | DIPs mm | vs targets: all / tips / "
              "DIPs mm | violations | clamped steps | failed solves |"
              + (" start-up steps (s) |" if startup else "")
              + (" paper: all mm / tips (unit?) |" if paper else ""))
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for row in rows:
        theirs = paper_table_ii(row["method"]) if paper else None
        lines.append(
            f"| {row['method']} | {_number(row['all_joints_mm'])} | "
            f"{_number(row['fingertips_mm'])} | {_number(row['dips_mm'])} | "
            f"{_number(row['target_all_joints_mm'])} / {_number(row['target_fingertips_mm'])} / "
            f"{_number(row['target_dips_mm'])} | {row['violations']} | {row['clamped_steps']} | "
            f"{'–' if row['failed_solves'] is None else row['failed_solves']} |"
            + (f" {row['startup_steps']} ({row['startup_s']:.2f}) |" if startup
               and "startup_steps" in row else " – |" if startup else "")
            + ((f" {theirs[0]:.2f} / {theirs[1]:.4f} |" if theirs else " – |") if paper else ""))
    return "\n".join(lines)


def preset_comparison(results: dict[str, Any]) -> dict[str, Any]:
    """How close each CLIK baseline (ours, the preset) comes to the paper's numbers.

    Per baseline of :data:`BASELINES` that was run: over the synthetic Table I cells the
    paper has, the range of its errors beside the paper's and the mean and largest
    absolute difference [mm]; its lag at alpha 0.2 and the first HPE rate beside the
    paper's 1.3 s; its Table II start-up beside the paper's 10 iterations.

    Example:
        >>> preset_comparison({"table_i": [], "table_ii": [], "lag": []})
        {}
    """
    found: dict[str, Any] = {}
    for baseline in BASELINES:
        cells = [(row["all_joints_mm"], PAPER_TABLE_I[(row["trajectory"], row["hpe_rate"])]
                  [row["alpha"]]) for row in results["table_i"]
                 if row["method"] == baseline
                 and row["alpha"] in PAPER_TABLE_I.get((row["trajectory"], row["hpe_rate"]), {})]
        if not cells:
            continue
        ours, theirs = np.array(cells).T
        rates = sorted({row["hpe_rate"] for row in results["lag"]}, reverse=True)
        lag = (_row(results["lag"], filter="lowpass alpha 0.2", hpe_rate=rates[0],
                    method=baseline) if rates else None)
        table2 = _row(results["table_ii"], method=baseline)
        found[baseline] = {
            "table_i_cells": len(cells),
            "table_i_range_mm": [float(ours.min()), float(ours.max())],
            "paper_range_mm": [float(theirs.min()), float(theirs.max())],
            "mean_abs_difference_mm": float(np.mean(np.abs(ours - theirs))),
            "max_abs_difference_mm": float(np.max(np.abs(ours - theirs))),
            "mean_difference_mm": float(np.mean(ours - theirs)),
            "lag_s": lag["lag_s"] if lag else None,
            "lag_hpe_rate": rates[0] if rates else None,
            "paper_lag_s": PAPER_LAG_S,
            "startup_steps": table2.get("startup_steps") if table2 else None,
            "startup_s": table2.get("startup_s") if table2 else None,
            "control_rate": table2.get("control_rate") if table2 else None,
            "paper_startup_iterations": PAPER_STARTUP_ITERATIONS,
        }
    return found


def format_preset_comparison(found: dict[str, Any]) -> str:
    """:func:`preset_comparison` as markdown lines, one per baseline.

    Example:
        >>> format_preset_comparison({})
        ''
    """
    lines = []
    for baseline, item in found.items():
        low, high = item["table_i_range_mm"]
        paper_low, paper_high = item["paper_range_mm"]
        lag = ("–" if item["lag_s"] is None else
               f"{item['lag_s']:.2f} s at {item['lag_hpe_rate']:g} Hz (paper: about "
               f"{item['paper_lag_s']:g} s)")
        startup = ("–" if item["startup_steps"] is None else
                   f"{item['startup_steps']} control steps = {item['startup_s']:.2f} s at "
                   f"{item['control_rate']:g} Hz (paper: about "
                   f"{item['paper_startup_iterations']} iterations)")
        lines.append(
            f"- `{baseline}`: Table I {low:.2f}-{high:.2f} mm over {item['table_i_cells']} "
            f"cells against the paper's {paper_low:.2f}-{paper_high:.2f} mm (mean "
            f"difference {item['mean_difference_mm']:+.2f} mm, mean absolute "
            f"{item['mean_abs_difference_mm']:.2f}, largest {item['max_abs_difference_mm']:.2f}); "
            f"lag {lag}; start-up {startup}.")
    return "\n".join(lines)


def format_lag_table(rows: list[dict[str, Any]]) -> str:
    """Lag and jitter per filter, HPE rate and method, as markdown.

    Example:
        >>> print(format_lag_table([{"hpe_rate": 5.0, "filter": "one-euro", "method": "m",
        ...     "lag_s": 0.1, "jitter_mm": 2.0, "jitter_speed_mm_s": 9.0,
        ...     "final_progress": 1.0}]).splitlines()[-1])
        | 5 Hz | one-euro | m | 0.10 | 2.00 | 9.0 | 1.00 |
    """
    header = ("| HPE | filter | method | lag s (median) | jitter mm (RMS) | jitter speed mm/s "
              "(RMS) | final progress |")
    lines = [header, "|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['hpe_rate']:g} Hz | {row['filter']} | {row['method']} | "
                     f"{_number(row['lag_s'])} | {_number(row['jitter_mm'])} | "
                     f"{_number(row['jitter_speed_mm_s'], 1)} | "
                     f"{_number(row['final_progress'])} |")
    return "\n".join(lines)


def best_alphas(rows: list[dict[str, Any]], method: str = "clik-prioritized",
                key: str = "all_joints_mm") -> dict[str, float]:
    """The alpha of lowest ``key`` per (trajectory, HPE rate), ours and the paper's.

    Example:
        >>> rows = [{"trajectory": "slow", "hpe_rate": 5.0, "alpha": a, "method": "m",
        ...          "all_joints_mm": e} for a, e in ((0.1, 3.0), (0.2, 2.0), (0.3, 2.5))]
        >>> best_alphas(rows, "m")
        {'slow 5 Hz': 0.2, 'slow 5 Hz (paper)': 0.2}
    """
    found: dict[str, float] = {}
    for trajectory, rate in sorted({(r["trajectory"], r["hpe_rate"]) for r in rows
                                    if r["method"] == method}, key=lambda g: (g[0], -g[1])):
        mine = [r for r in rows if r["method"] == method and r["trajectory"] == trajectory
                and r["hpe_rate"] == rate]
        label = f"{trajectory} {rate:g} Hz"
        found[label] = min(mine, key=lambda r: r[key])["alpha"]
        theirs = PAPER_TABLE_I.get((trajectory, rate))
        if theirs:
            found[f"{label} (paper)"] = min(theirs, key=theirs.__getitem__)
    return found


def filter_comparison(rows: list[dict[str, Any]], method: str = "qp-hierarchy",
                      key: str = "all_joints_mm") -> str:
    """How often ``method+one-euro`` beats ``method`` on ``key``, over the Table I cells.

    Example:
        >>> rows = [{"trajectory": "slow", "hpe_rate": 5.0, "alpha": 0.2, "method": m,
        ...          "all_joints_mm": e} for m, e in (("a", 2.0), ("a+one-euro", 1.5))]
        >>> filter_comparison(rows, "a")
        'a+one-euro is lower than a in 1 of 1 cells (by 0.50 mm on average)'
    """
    pairs = []
    for row in rows:
        if row["method"] == f"{method}+one-euro":
            plain = _row(rows, trajectory=row.get("trajectory"), hpe_rate=row["hpe_rate"],
                         alpha=row["alpha"], method=method)
            if plain is not None:
                pairs.append((plain[key], row[key]))
    if not pairs:
        return f"no {method}+one-euro rows"
    lower = sum(better < plain for plain, better in pairs)
    gain = float(np.mean([plain - better for plain, better in pairs]))
    return (f"{method}+one-euro is lower than {method} in {lower} of {len(pairs)} cells "
            f"(by {gain:.2f} mm on average)")


def format_report(results: dict[str, Any]) -> str:
    """``report.md``: settings, the tables with the paper's numbers beside ours, figures."""
    settings = results["settings"]
    goals = "\n".join(
        f"- **{'met' if goal['met'] else 'NOT met'}**: {goal['goal']}. {goal['evidence']}."
        for goal in results["goals"])
    problems = ("\n".join(f"- {p}" for p in results["problems"]) if results["problems"]
                else "none: every number is finite, seed means and per-finger sums agree, "
                     "QP rows have no violations, lags lie inside the step window.")
    figures = results["figures"]
    finger_figures = "\n".join(f"![{label}]({name})" for label, name in figures.items()
                               if name.startswith("fig6-7"))
    text = f"""# qpretarget: the paper's experiments, reproduced

Model `{results['model']}`, {settings['seeds']} seed(s) per configuration, trajectories of
{settings['duration']:g} s, HPE noise {settings['noise_std'] * 1e3:g} mm per coordinate and
timing jitter {settings['timing_jitter']:g} of the HPE period, control at
{settings['control_rate']:g} Hz. CPU: {results['cpu']}. Versions:
{", ".join(f"{k} {v}" for k, v in results['versions'].items())}.
Wall time {results['timing']['total_s']:.0f} s.

Errors are the paper's metric (Sec. IV): mean Euclidean distance between desired and robot
finger points, sampled at 10 Hz, in mm. *Desired* is the true synthetic motion scaled to
the robot without filtering (so filter lag counts); "vs targets" is against the filtered
targets the controller was given.

**What can and cannot be compared with the paper.** Their numbers come from their own two
recorded human trajectories, their HPE, the Shadow Hand in CoppeliaSim and their CLIK gains;
ours from synthetic trajectories with a known truth on our own MuJoCo model. Absolute values
are therefore not comparable; the *shape* is: how the error moves with alpha and the HPE
rate, and the ranking of the methods. Their Table II fingertip column cannot be millimetres
(paper-notes item 8), so only its ranking is compared.

## Goals
{goals}

## The baseline as the authors ran it
`clik-prioritized:paper` (and `clik-single:paper`, `clik-augmented:paper` in Table II) is
the CLIK baseline with `CLIKConfig.paper()`, the settings of the authors' released code
(paper-notes items 11-16): control at 20 Hz, K = 2, constant damping W2 = 1e-5 I, the
feed-forward velocity of consecutive filtered readings, as-coded prioritization,
toward-middle joint-limit weighting, the linear quaternion blend of the palm pose.
`clik-prioritized` is our default baseline (the paper's text with its errata fixed,
100 Hz, K = 20, damping 0.01). How close each comes to the paper's numbers:

{format_preset_comparison(results.get('preset', {}))}

## Self-check
{problems}

## Table I: mean error over all finger points [mm]
{format_table_one(results['table_i'])}

Best alpha of `clik-prioritized` over all joints, ours and (paper) theirs:
{", ".join(f"{label} {alpha:g}" for label, alpha in best_alphas(results['table_i']).items())}.
{_best_alphas_of_preset(results['table_i'])}
The 1-euro filter in place of eq. 2 (its rest cutoff set by the column's alpha):
{filter_comparison(results['table_i'])}.

Fingertips only [mm]:

{format_table_one(results['table_i'], paper=False, key='fingertips_mm')}

## Table II: methods on the slow trajectory (alpha 0.2, {settings['hpe_rates'][0]:g} Hz)
{format_table_two(results['table_ii'])}

`qp-tips-only` is `qp-weighted` with the DIP tasks left out: the tip-only control that
`qp-hierarchy` is compared with.

## Figures like the paper's Fig. 6-9
{finger_figures}

![Fig. 8]({figures['fig8']})

![Fig. 9]({figures['fig9']})

Table II's start-up: control steps from the first reading until the fingertip error
against the given targets has fallen by {STARTUP_FALL:g} of its first value (the paper:
about {PAPER_STARTUP_ITERATIONS} iterations "until the error value decreases").

## Lag and jitter
An open hand held still for {settings['still_duration']:g} s (jitter: RMS distance of the
fingertips from a straight line fitted through time from 1 s on, from the HPE noise alone),
then four fingers flex in one step (lag: from the step to the moving fingertips covering
half of it, median over {settings['lag_seeds']} run(s) with the step at another phase of
the HPE clock). The paper reports about {PAPER_LAG_S:g} s at alpha 0.2 and 5 Hz on its
own data. The 1-euro filter's settings per rate come from `one_euro_params`.

{format_lag_table(results['lag'])}

![step response]({figures['lag']})
{_lag_methods_figure(figures)}
"""
    real = results.get("real")
    if real:
        text += f"""
## Real landmarks: `{real['file']}` ({real['frames']} frames at {real['native_rate']:.0f} Hz)
No ground truth: errors are against the scaled, unfiltered landmarks of the full-rate
recording, interpolated at each control step.

Mean error over all finger points [mm]:

{format_table_one(real['table_i'], paper=False)}

Fingertips [mm]:

{format_table_one(real['table_i'], paper=False, key='fingertips_mm')}

Methods at alpha 0.2, {real['table_ii'][0]['hpe_rate']:g} Hz:

{format_table_two(real['table_ii'], paper=False)}
"""
    return text
