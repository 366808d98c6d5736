"""The paper's error metrics (Sec. IV, paper-notes item 8), limit violations, lag, timing.

Errors are Euclidean distances between each desired finger point (after scaling, placed in
the world with the robot's own palm pose) and the robot's point, sampled at 10 Hz:

* per finger: the *sum* over the finger's four points (Fig. 6-7 of the paper);
* all joints: the *mean* over the 20 finger points (thumb CMC to little tip) and samples;
* fingertips: the mean over the five tips and samples.

Example:
    >>> import numpy as np
    >>> desired = np.zeros((3, 21, 3)); robot = desired + [0.001, 0.0, 0.0]
    >>> errors = point_errors(desired, robot)
    >>> round(float(errors[0, 8]), 6)
    0.001
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from .exceptions import InvalidParameter
from .keypoints import DIP_POINTS, FINGER_CHAINS, FINGER_POINT_INDICES, PALM_INDICES, TIP_POINTS
from .results import RetargetResult

__all__ = [
    "ERROR_SAMPLE_RATE",
    "JointLimitViolations",
    "Summary",
    "VIOLATION_TOLERANCE",
    "estimate_lag",
    "format_summary",
    "joint_limit_violations",
    "joint_smoothness",
    "per_finger_errors",
    "point_errors",
    "sample_indices",
    "step_response_lag",
    "summarize",
]

#: The paper samples its errors at 10 Hz.
ERROR_SAMPLE_RATE = 10.0
#: Joint-limit violations smaller than this [rad] are rounding, not violations.
VIOLATION_TOLERANCE = 1e-9


def point_errors(desired: np.ndarray, robot_points: np.ndarray) -> np.ndarray:
    """Distances (K, 21) [m] between desired and robot points (NaN where nothing desired)."""
    return np.linalg.norm(np.asarray(robot_points) - np.asarray(desired), axis=-1)


def sample_indices(t: np.ndarray, rate: float = ERROR_SAMPLE_RATE) -> np.ndarray:
    """Indices of the steps nearest to a ``rate`` Hz grid from ``t[0]``."""
    t = np.asarray(t, dtype=float)
    if t.size == 0:
        return np.zeros(0, dtype=int)
    grid = np.arange(t[0], t[-1] + 1e-9, 1.0 / rate)
    return np.unique(np.clip(np.searchsorted(t, grid - 1e-9), 0, t.size - 1))


def per_finger_errors(errors: np.ndarray) -> dict[str, np.ndarray]:
    """Per finger, the sum of its points' errors at each sample (paper Fig. 6-7) [m].

    Points without a robot point (NaN errors) count for nothing; a finger none of whose
    points has one is left out.

    Example:
        >>> errors = np.full((1, 21), 0.001); errors[:, 17:] = np.nan  # no little finger
        >>> sorted(per_finger_errors(errors)), float(per_finger_errors(errors)["index"][0])
        (['index', 'middle', 'ring', 'thumb'], 0.004)
    """
    mapped = np.any(np.isfinite(errors), axis=0) if len(errors) else np.ones(21, dtype=bool)
    return {finger: np.nansum(errors[:, [i for i in chain if mapped[i]]], axis=1)
            for finger, chain in FINGER_CHAINS.items() if mapped[chain[-1]]}


@dataclass
class JointLimitViolations:
    """Joint-limit violations of a configuration sequence."""

    count: int
    """Number of (step, joint) entries outside the limits by more than the tolerance."""
    steps: int
    """Number of steps with at least one violation."""
    max_rad: float
    """Largest violation [rad]."""


def joint_limit_violations(q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                           tolerance: float = VIOLATION_TOLERANCE) -> JointLimitViolations:
    """Count how far and how often ``q`` (K, nq) leaves [lower, upper].

    Example:
        >>> import numpy as np
        >>> joint_limit_violations(np.array([[0.0, 2.0]]), np.zeros(2), np.ones(2)).count
        1
    """
    q = np.atleast_2d(q)
    excess = np.maximum(q - upper, lower - q)
    excess = np.where(np.isfinite(excess), excess, 0.0)
    outside = excess > tolerance
    return JointLimitViolations(int(outside.sum()), int(outside.any(axis=1).sum()),
                                float(max(excess.max(initial=0.0), 0.0)))


def joint_smoothness(q: np.ndarray, joints: Sequence[int] | np.ndarray | None = None) -> float:
    """Mean absolute second difference of a joint trajectory [rad per frame²].

    ``mean over frames k = 1..N-2 and the chosen joints of |q[k+1] - 2 q[k] + q[k-1]|``,
    for ``q`` sampled once per frame. It needs only the logged configurations (no times),
    so our controllers' ``q`` and a peer's are measured the same way on the same frames.
    Zero for joints moving at constant speed; jerky commands make it large.

    Args:
        q: Configurations, shape (N, nq).
        joints: Columns to measure (e.g. the finger joints); None for all.

    Returns:
        The mean, or NaN when there are fewer than 3 frames.

    Raises:
        InvalidParameter: ``q`` is not 2-D or holds NaN or infinity.

    Example:
        >>> import numpy as np
        >>> joint_smoothness(np.array([[0.0, 1.0], [1.0, 1.0], [4.0, 1.0]]))
        1.0
        >>> joint_smoothness(np.array([[0.0, 1.0], [1.0, 1.0], [4.0, 1.0]]), joints=[1])
        0.0
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2:
        raise InvalidParameter(f"q must be (N, nq), got shape {q.shape}.")
    if joints is not None:
        q = q[:, np.asarray(joints, dtype=int)]
    if not np.all(np.isfinite(q)):
        raise InvalidParameter("q holds NaN or infinity; smoothness needs finite values.")
    if q.shape[0] < 3 or q.shape[1] == 0:
        return float("nan")
    return float(np.abs(np.diff(q, n=2, axis=0)).mean())


def estimate_lag(t: np.ndarray, reference: np.ndarray, response: np.ndarray,
                 max_lag: float = 3.0) -> float:
    """Delay [s] that best aligns ``response`` with ``reference`` (both (K, ...) on ``t``).

    The lag is the shift (a multiple of the step) minimising the mean squared difference
    between the reference and the shifted response, a robust stand-in for the paper's
    "reaction time" on general motion. NaN entries are ignored.
    """
    t = np.asarray(t, dtype=float)
    ref = np.asarray(reference, dtype=float).reshape(len(t), -1)
    res = np.asarray(response, dtype=float).reshape(len(t), -1)
    if len(t) < 3:
        return float("nan")
    dt = float(np.median(np.diff(t)))
    best, best_cost = float("nan"), np.inf
    for shift in range(0, min(int(max_lag / dt), len(t) - 2) + 1):
        diff = res[shift:] - ref[: len(t) - shift]
        cost = np.nanmean(diff * diff) if np.isfinite(diff).any() else np.inf
        if cost < best_cost:
            best, best_cost = shift * dt, cost
    return best


def step_response_lag(t: np.ndarray, signal: np.ndarray, step_time: float,
                      before: float, after: float) -> float:
    """Time [s] from ``step_time`` until ``signal`` first covers half of ``before``→``after``."""
    t = np.asarray(t)
    signal = np.asarray(signal)
    half = 0.5 * (before + after)
    later = t >= step_time
    crossed = (signal - half) * np.sign(after - before) >= 0
    hits = np.nonzero(later & crossed)[0]
    return float(t[hits[0]] - step_time) if hits.size else float("nan")


@dataclass
class Summary:
    """The numbers a retargeting run is judged by (errors in mm, times in µs)."""

    controller: str
    model: str
    steps: int
    duration_s: float
    all_joints_mm: float
    fingertips_mm: float
    dips_mm: float
    per_finger_mm: dict[str, float]
    final_all_joints_mm: float
    final_fingertips_mm: float
    joint_limit_violations: int
    max_violation_rad: float
    clamped_steps: int
    failed_solves: int | None
    """Failed QP solves (held), or None for a controller that solves no QP."""
    projected_solves: int | None
    """QP solutions projected back onto the box bounds, or None (no QP)."""
    lag_s: float
    palm_position_mm: float
    palm_rotation_deg: float
    step_median_us: float
    step_p99_us: float
    readings_used: int
    readings_skipped: int
    coupling_residual_rad: float = 0.0
    """The largest residual of the model's coupled joints (joint equalities, URDF mimic
    joints) over the run [rad or m]; 0 for a model without them."""
    recalibrations: int = 0
    """Times the HPE frame's calibration was taken again (its first reading an outlier)."""
    coupled_joints: int = 0
    """The model's coupled joints (joint equalities, URDF mimic joints)."""
    readings_not_reached: int = 0
    """Readings of the stream after the run's last step (a ``duration`` or a control rate
    that ends the run first): neither used nor skipped."""

    def as_dict(self) -> dict:
        """The summary as a plain dict (for JSON)."""
        return asdict(self)


def summarize(result: RetargetResult, rate: float = ERROR_SAMPLE_RATE) -> Summary:
    """Summarise a run: the paper's errors at ``rate`` Hz, violations, lag and step times.

    Only steps that had targets count toward the errors, and only the keypoints the robot
    has a point for (a robot whose map leaves some out reports NaN for them).
    ``final_*`` are the means over the last 10 % of the samples (the converged error on a
    still hand).
    """
    mapped = (np.any(np.isfinite(result.robot_points), axis=(0, 2)) if len(result.t)
              else np.ones(21, dtype=bool))
    finger_points = [i for i in FINGER_POINT_INDICES if mapped[i]]
    valid = np.all(np.isfinite(result.desired[:, finger_points]), axis=(1, 2))
    idx = sample_indices(result.t[valid], rate) if valid.any() else np.zeros(0, dtype=int)
    rows = np.nonzero(valid)[0][idx]
    errors = point_errors(result.desired[rows], result.robot_points[rows])
    fingers = per_finger_errors(errors)
    tips = [i for i in TIP_POINTS if mapped[i]]
    dips = [i for i in DIP_POINTS if mapped[i]]
    tail = errors[-max(1, len(errors) // 10):] if len(errors) else errors

    def mean_mm(values: np.ndarray) -> float:
        return float(np.mean(values) * 1e3) if values.size else float("nan")

    lower = result.extra.get("lower")
    upper = result.extra.get("upper")
    if lower is None or upper is None:
        violations = JointLimitViolations(0, 0, 0.0)
    else:
        violations = joint_limit_violations(result.q, lower, upper)
    unfiltered = result.extra.get("desired_unfiltered")
    lag = float("nan")
    if unfiltered is not None and len(rows) > 3:
        # The fingers' motion, relative to the palm (its first mapped point; a map that
        # names none, a dex-retargeting config, has its targets in the wrist's frame).
        anchor = next((i for i in PALM_INDICES if mapped[i]), None)
        reference, reached = unfiltered[rows], result.robot_points[rows]
        if anchor is not None:
            reference = reference - reference[:, anchor, None]
            reached = reached - reached[:, anchor, None]
        lag = estimate_lag(result.t[rows], reference[:, tips], reached[:, tips])
    palm_position_mm = palm_rotation_deg = float("nan")
    palm, palm_target = result.extra.get("palm_pose"), result.extra.get("palm_target")
    if palm is not None and palm_target is not None and len(rows):
        tracked = np.all(np.isfinite(palm_target[rows]), axis=(1, 2))
        if tracked.any():
            actual, wanted = palm[rows][tracked], palm_target[rows][tracked]
            palm_position_mm = mean_mm(np.linalg.norm(actual[:, 0] - wanted[:, 0], axis=-1))
            relative = np.einsum("kji,kjl->kil", wanted[:, 1:], actual[:, 1:])
            cosine = np.clip((np.trace(relative, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
            palm_rotation_deg = float(np.degrees(np.mean(np.arccos(cosine))))
    stepped = result.step_time[result.step_time > 0]
    stats = result.settings.get("controller_stats", {})
    return Summary(
        controller=str(result.settings.get("controller", "")), model=str(result.model),
        steps=int(len(result.t)), duration_s=float(result.t[-1] - result.t[0]) if len(
            result.t) else 0.0,
        all_joints_mm=mean_mm(errors[:, finger_points]),
        fingertips_mm=mean_mm(errors[:, tips]), dips_mm=mean_mm(errors[:, dips]),
        per_finger_mm={f: mean_mm(v) for f, v in fingers.items()},
        final_all_joints_mm=mean_mm(tail[:, finger_points]),
        final_fingertips_mm=mean_mm(tail[:, tips]),
        joint_limit_violations=violations.count, max_violation_rad=violations.max_rad,
        clamped_steps=int(stats.get("clamped_steps", 0)),
        failed_solves=(int(stats["failed_solves"]) if "failed_solves" in stats else None),
        projected_solves=(int(stats["projected_solves"]) if "projected_solves" in stats
                          else None), lag_s=lag,
        palm_position_mm=palm_position_mm, palm_rotation_deg=palm_rotation_deg,
        step_median_us=float(np.median(stepped) * 1e6) if stepped.size else float("nan"),
        step_p99_us=float(np.percentile(stepped, 99) * 1e6) if stepped.size else float("nan"),
        readings_used=int(result.settings.get("readings_used", 0)),
        # All reasons (settings["skipped_readings"] has them one by one); older results
        # counted only non-finite readings.
        readings_skipped=int(result.settings.get(
            "readings_skipped", result.settings.get("readings_skipped_non_finite", 0))),
        coupling_residual_rad=float(np.max(result.extra["coupling_residual"], initial=0.0))
        if "coupling_residual" in result.extra else 0.0,
        recalibrations=int(result.settings.get("recalibrations", 0)),
        coupled_joints=int(result.settings.get("coupled_joints", 0)),
        readings_not_reached=int(result.settings.get("readings_not_reached", 0)),
    )


def format_summary(summary: Summary) -> str:
    """A short human-readable table of a :class:`Summary`."""
    lines = [
        f"controller {summary.controller} on {summary.model}: {summary.steps} steps, "
        f"{summary.duration_s:.1f} s, readings used {summary.readings_used}, "
        f"skipped {summary.readings_skipped}"
        + (f", calibration taken again {summary.recalibrations}x (its reading an outlier)"
           if summary.recalibrations else "")
        + (f", not reached {summary.readings_not_reached} (after the last step)"
           if summary.readings_not_reached else ""),
        f"  error (mean, 10 Hz)   all joints {summary.all_joints_mm:7.2f} mm   "
        f"fingertips {summary.fingertips_mm:7.2f} mm   DIPs "
        + (f"{summary.dips_mm:7.2f} mm" if np.isfinite(summary.dips_mm) else "none mapped"),
        f"  converged (last 10%)  all joints {summary.final_all_joints_mm:7.2f} mm   "
        f"fingertips {summary.final_fingertips_mm:7.2f} mm",
        "  per finger (sum of its points) " + "  ".join(
            f"{f} {v:.1f}" for f, v in summary.per_finger_mm.items()) + " mm",
        f"  joint-limit violations {summary.joint_limit_violations} "
        f"(max {summary.max_violation_rad:.2e} rad), clamped steps {summary.clamped_steps}"
        + (f", failed solves {summary.failed_solves} (held), projected solves "
           f"{summary.projected_solves}" if summary.failed_solves is not None else ""),
    ]
    if summary.coupled_joints or summary.coupling_residual_rad:
        lines.append(f"  coupled joints {summary.coupled_joints}      largest residual "
                     f"{summary.coupling_residual_rad:.2e}")
    if np.isfinite(summary.palm_position_mm):
        lines.append(f"  palm (arm) error       position {summary.palm_position_mm:7.2f} mm   "
                     f"orientation {summary.palm_rotation_deg:.2f} deg")
    lines += [
        f"  lag {summary.lag_s:.2f} s   step time median {summary.step_median_us:.0f} us, "
        f"p99 {summary.step_p99_us:.0f} us",
    ]
    return "\n".join(lines)
