"""The robustness harness: seeded bad input through every controller and solver, and a soak.

``qpretarget bench robust`` feeds a seeded stream of fuzzed HPE readings through the public
:class:`~qpretarget.retarget.Retargeter` API (``update(frame, t)``, then ``step()``, once per
reading) of every registered controller, with every installed QP solver for the controllers
that take one, and counts what a control loop would suffer: exceptions out of ``update`` and
``step`` by type (with one message each), non-finite joint commands, commands outside the
model's joint limits, readings the Retargeter skipped (``update`` returned False), warnings
by category, and the wall time of ``step`` (median, p99, max). It measures the library as it
is: it catches every exception and keeps stepping, as a loop that must not die would.

The clean stream is the library's synthetic slow trajectory with wrist motion (20 s, 30 Hz,
2 mm noise), played forwards and backwards in turn; each reading is then corrupted with the
probabilities of :data:`FUZZ_WEIGHTS` (one of :data:`FUZZ_VARIANTS` of the family, each as
likely): noise, holes (NaN or infinite points), permuted keypoints, scale changes about the
wrist, offsets, degenerate frames (all zeros, all at one point, collinear palm, all on one
line) and mirrored (left) hands. The same seed gives the same stream to every cell.

Time stamps go through :meth:`Retargeter.run` on short sequences of the same clean stream,
one case of :data:`TIME_CASES` at a time: an outcome (completed, or the exception's type)
with the readings used and steps produced, beside those of the same sequence with clean
stamps. A case that would make ``run`` allocate without bound runs under an address-space
bound of :data:`TIME_CASE_MEMORY_BOUND` bytes over the process's size, and every case under a
wall-time bound (:data:`TIME_CASE_SECONDS`), so that the harness reports the failure
instead of being killed by it.

``--soak STEPS`` runs one controller and solver for STEPS fuzzed readings and reports the
resident set size (``VmRSS`` of ``/proc/self/status``, else the peak ``ru_maxrss``) and the
step time percentiles every ``window`` steps, with the RSS growth and the drift of the p99
from the first window to the last: the issue's goals are a growth under
:data:`SOAK_RSS_GOAL_MB` and a drift under :data:`SOAK_DRIFT_GOAL`.

Report keys (:func:`bench_robust`): ``model``, ``frames`` (per cell), ``seed``,
``fuzz_weights``, ``time_cases``, ``timestamp_frames``, ``timestamp_trials``, ``cells``,
``by_kind`` (all cells), ``timestamps`` (all cells), ``totals``, ``cpu``, ``versions``,
``wall_s``. Each cell (:data:`CELL_KEYS`): ``controller``, ``solver`` (None for a controller
without one), ``frames``, ``error`` (None, or why the Retargeter could not be built),
``update_exceptions`` and ``step_exceptions`` (type name -> ``{"count", "example"}``),
``exceptions`` (their total), ``non_finite_outputs`` (steps that returned a q with NaN or
infinity), ``limit_violations`` (steps that returned a q outside [lower, upper] by more than
:data:`~qpretarget.metrics.VIOLATION_TOLERANCE`), ``limit_violation_max`` [rad or m],
``skipped`` (readings ``update`` reported as skipped), ``skipped_by_reason`` (the
Retargeter's own counters, ``preprocessor.stats.skipped``), ``warnings`` (category -> ``{"count",
"example"}``), ``step_us``, ``step_cpu_us`` (the step's thread CPU time: what the step
costs, without the time the machine gave to other processes) and ``update_us`` (``{"p50",
"p99", "max"}`` over the calls that returned), ``controller_stats``, ``by_kind`` (fuzz
variant -> ``{"frames", "update_raised", "skipped", "step_raised", "non_finite",
"limit_violations", "raised_by_type"}``),
``timestamps`` (case -> ``{"runs", "completed", "exceptions", "readings", "readings_used",
"skipped_readings", "steps", "clean_steps", "non_finite_q"}``), ``wall_s``.

Example:
    >>> report = bench_robust("shadow_hand", controllers=["clik-single"], frames=20,
    ...                       timestamp_trials=0)
    >>> cell = report["cells"][0]
    >>> cell["controller"], cell["solver"], cell["frames"], sorted(cell["step_us"])
    ('clik-single', None, 20, ['max', 'p50', 'p99'])
"""

from __future__ import annotations

import contextlib
import gc
import math
import time
import warnings
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..control import CONTROLLERS
from ..control.base import controller_parameters
from ..exceptions import InvalidParameter, QPRetargetError, SolverNotInstalled
from ..keypoints import NUM_KEYPOINTS, PALM_INDICES
from ..metrics import VIOLATION_TOLERANCE
from ..models import RobotModel, load_model
from ..retarget import Retargeter
from ..solvers import installed_solvers
from .bench import cpu_name, markdown_table, versions

#: The model of the harness by default: the library's own default.
DEFAULT_MODEL = "shadow_ur10"
#: Fuzzed readings per controller x solver by default (the issue's 10^5).
DEFAULT_FRAMES = 100_000
#: Readings per cell of ``--quick`` (for CI).
QUICK_FRAMES = 200
#: The controllers first in the report, in this order; any other registered one follows.
CONTROLLER_ORDER = ("qp-weighted", "qp-hierarchy", "mink-ik", "clik-single",
                    "clik-augmented", "clik-prioritized")
#: The rate of the fuzzed stream's time stamps [Hz] (a webcam HPE).
HPE_RATE = 30.0

#: Probability of each family of corruption of a reading (they sum to 1).
FUZZ_WEIGHTS: dict[str, float] = {
    "clean": 0.40, "noise": 0.15, "hole": 0.10, "permutation": 0.05, "scale": 0.10,
    "offset": 0.05, "degenerate": 0.10, "mirrored": 0.05,
}
#: The variants of each family, drawn with equal probability within it:
#:
#: * ``noise``: Gaussian noise on every coordinate, std log-uniform in 0.1-30 mm;
#: * ``hole:some-nan`` 1-20 points NaN, ``hole:all-nan`` every point NaN, ``hole:inf``
#:   one coordinate +-inf;
#: * ``permutation:swap`` two keypoints swapped, ``permutation:shuffle`` all shuffled;
#: * ``scale:*``: the hand scaled about its wrist by 1e-200 (``tiny``), 1e-3-0.3 (``small``,
#:   log-uniform), 1.5-5 (``large``) or 1e3 (``huge``);
#: * ``offset:near`` 0.1-1 m, ``offset:far`` 1e6 m, in a random direction;
#: * ``degenerate:zeros``, ``degenerate:one-point`` (all points at one random spot),
#:   ``degenerate:collinear-palm`` (the five palm points on the wrist-middle MCP line),
#:   ``degenerate:collinear`` (all 21 points on one line);
#: * ``mirrored``: reflected in the plane through the wrist normal to the index-little
#:   MCP direction: a left hand where the right one was.
FUZZ_VARIANTS: dict[str, tuple[str, ...]] = {
    "clean": ("clean",),
    "noise": ("noise",),
    "hole": ("hole:some-nan", "hole:all-nan", "hole:inf"),
    "permutation": ("permutation:swap", "permutation:shuffle"),
    "scale": ("scale:tiny", "scale:small", "scale:large", "scale:huge"),
    "offset": ("offset:near", "offset:far"),
    "degenerate": ("degenerate:zeros", "degenerate:one-point", "degenerate:collinear-palm",
                   "degenerate:collinear"),
    "mirrored": ("mirrored",),
}

#: The time-stamp cases of :meth:`Retargeter.run`, by name, with what each does to the
#: stamps of a clean sequence (one position drawn per trial, never the first).
TIME_CASES: dict[str, str] = {
    "clean": "the clean stamps (the reference)",
    "nan": "one stamp NaN",
    "inf": "one stamp +inf",
    "backwards": "one stamp 0.5 s before the one before it",
    "duplicates": "three stamps equal to the one before each",
    "shuffled": "the stamps in a random order",
    "reversed": "the stamps in decreasing order",
    "nan_duration": "clean stamps, duration=NaN",
    "resampled_nan": "one stamp NaN, resampled with hpe_rate=30",
    "long_span": "stamps 1e6 s apart (a tiny --fps): a run of ~1e9 steps",
}
#: Sequences of this many readings by default in the time-stamp cases (1 s at 30 Hz).
TIMESTAMP_FRAMES = 30
#: Trials of each time-stamp case per cell by default (1 with ``--quick``).
TIMESTAMP_TRIALS = 3
#: Address space a time-stamp case may take beyond the process's size [bytes].
TIME_CASE_MEMORY_BOUND = 2 * 1024**3
#: Wall time a time-stamp case may take [s] before the harness stops it.
TIME_CASE_SECONDS = 60.0

#: Steps per soak window by default (the issue's 50,000).
SOAK_WINDOW = 50_000
#: The issue's soak goals: RSS growth [MB] and relative p99 drift below these.
SOAK_RSS_GOAL_MB = 5.0
SOAK_DRIFT_GOAL = 0.20

#: The keys of every cell of the report.
CELL_KEYS = ("controller", "solver", "frames", "error", "update_exceptions",
             "step_exceptions", "exceptions", "non_finite_outputs", "limit_violations",
             "limit_violation_max", "skipped", "skipped_by_reason", "warnings", "step_us",
             "step_cpu_us", "update_us", "controller_stats", "by_kind", "timestamps",
             "wall_s")
#: The keys of a soak report.
SOAK_KEYS = ("model", "controller", "solver", "steps", "window", "seed", "error",
             "windows", "rss_source", "rss_start_mb", "rss_growth_mb",
             "rss_anon_growth_mb", "p99_drift", "cpu_p99_drift",
             "exceptions", "non_finite_outputs", "limit_violations", "goals", "cpu",
             "versions", "wall_s")
#: Characters of an exception's or warning's message kept as its example.
EXAMPLE_CHARS = 240


# ---- the fuzzed stream ---------------------------------------------------------------------


def clean_stream(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The clean readings the fuzz starts from: (times (N,) [s], keypoints (N, 21, 3) [m]).

    The synthetic slow trajectory with wrist motion, 20 s sampled at :data:`HPE_RATE` with
    2 mm noise (as ``qpretarget demo``).

    Example:
        >>> hpe_t, frames = clean_stream()
        >>> frames.shape, bool(np.isfinite(frames).all())
        ((601, 21, 3), True)
    """
    from ..synth import sample_hpe, slow_trajectory

    trajectory = slow_trajectory(duration=20.0, wrist_motion=True, seed=seed)
    return sample_hpe(trajectory, rate=HPE_RATE, noise_std=0.002, seed=seed)


def _unit(vector: np.ndarray) -> np.ndarray:
    return vector / np.linalg.norm(vector)


def corrupt(frame: np.ndarray, variant: str, rng: np.random.Generator) -> np.ndarray:
    """A copy of the reading ``frame`` (21, 3) [m] corrupted as ``variant`` says.

    See :data:`FUZZ_VARIANTS` for the variants.

    Example:
        >>> frame = clean_stream()[1][0]
        >>> rng = np.random.default_rng(0)
        >>> bool(np.all(corrupt(frame, "degenerate:zeros", rng) == 0.0))
        True
        >>> bool(np.isnan(corrupt(frame, "hole:all-nan", rng)).all())
        True
    """
    out = np.array(frame, dtype=float)
    wrist = out[0].copy()
    if variant == "clean":
        return out
    if variant == "noise":
        return out + rng.normal(0.0, 10.0 ** rng.uniform(-4.0, math.log10(0.03)), out.shape)
    if variant == "hole:some-nan":
        out[rng.choice(NUM_KEYPOINTS, size=int(rng.integers(1, 21)), replace=False)] = np.nan
        return out
    if variant == "hole:all-nan":
        return np.full_like(out, np.nan)
    if variant == "hole:inf":
        out[rng.integers(NUM_KEYPOINTS), rng.integers(3)] = rng.choice([np.inf, -np.inf])
        return out
    if variant == "permutation:swap":
        i, j = rng.choice(NUM_KEYPOINTS, size=2, replace=False)
        out[[i, j]] = out[[j, i]]
        return out
    if variant == "permutation:shuffle":
        return out[rng.permutation(NUM_KEYPOINTS)]
    if variant.startswith("scale:"):
        factor = {"scale:tiny": lambda: 1e-200,
                  "scale:small": lambda: 10.0 ** rng.uniform(-3.0, math.log10(0.3)),
                  "scale:large": lambda: 10.0 ** rng.uniform(math.log10(1.5), math.log10(5.0)),
                  "scale:huge": lambda: 1e3}[variant]()
        return wrist + factor * (out - wrist)
    if variant in ("offset:near", "offset:far"):
        distance = rng.uniform(0.1, 1.0) if variant == "offset:near" else 1e6
        return out + distance * _unit(rng.normal(size=3))
    if variant == "degenerate:zeros":
        return np.zeros_like(out)
    if variant == "degenerate:one-point":
        return np.broadcast_to(wrist + rng.normal(0.0, 0.1, 3), out.shape).copy()
    if variant == "degenerate:collinear-palm":
        axis = out[9] - wrist
        for index, along in zip(PALM_INDICES, (0.0, 0.9, 1.0, 1.1, 1.2), strict=True):
            out[index] = wrist + along * axis
        return out
    if variant == "degenerate:collinear":
        along = np.linalg.norm(out - wrist, axis=1)
        return wrist + along[:, None] * _unit(out[12] - wrist)
    if variant == "mirrored":
        normal = _unit(out[5] - out[17])
        return out - 2.0 * ((out - wrist) @ normal)[:, None] * normal
    raise InvalidParameter(f"Unknown fuzz variant {variant!r}; the variants are "
                           f"{', '.join(v for group in FUZZ_VARIANTS.values() for v in group)}.")


class FrameFuzzer:
    """A seeded, endless stream of fuzzed HPE readings around a clean stream.

    Reading k is clean reading ``ping_pong(k)`` of ``base`` (forwards, then backwards, so
    the clean motion never jumps), corrupted by a variant drawn as :data:`FUZZ_WEIGHTS`
    and :data:`FUZZ_VARIANTS` say. The same seed gives the same readings.

    Args:
        base: Clean readings (N, 21, 3) [m] (default: :func:`clean_stream`).
        seed: Seed of every draw.
        weights: Probability of each family (default :data:`FUZZ_WEIGHTS`); families left
            out are never drawn.

    Example:
        >>> first = [variant for variant, _ in FrameFuzzer(seed=1).readings(5)]
        >>> first == [variant for variant, _ in FrameFuzzer(seed=1).readings(5)]
        True
    """

    #: Variants drawn at a time (drawing one by one would cost more than the fuzz itself).
    CHUNK = 4096

    def __init__(self, base: np.ndarray | None = None, seed: int = 0,
                 weights: Mapping[str, float] = FUZZ_WEIGHTS):
        self.base = clean_stream(seed)[1] if base is None else np.asarray(base, dtype=float)
        unknown = sorted(set(weights) - set(FUZZ_VARIANTS))
        if unknown:
            raise InvalidParameter(f"Unknown fuzz families {unknown}; the families are "
                                   f"{', '.join(FUZZ_VARIANTS)}.")
        total = float(sum(weights.values()))
        if not total > 0:
            raise InvalidParameter("The fuzz weights must sum to more than 0.")
        self.families = list(weights)
        self.probabilities = np.array([weights[name] for name in self.families]) / total
        self.seed = seed

    def readings(self, count: int) -> Iterator[tuple[str, np.ndarray]]:
        """The first ``count`` readings: (variant, frame (21, 3) [m]) each."""
        rng = np.random.default_rng(self.seed)
        period = max(2 * len(self.base) - 2, 1)
        k = 0
        while k < count:
            chosen = rng.choice(len(self.families), size=min(self.CHUNK, count - k),
                                p=self.probabilities)
            for family_index in chosen:
                variants = FUZZ_VARIANTS[self.families[family_index]]
                variant = variants[int(rng.integers(len(variants)))]
                phase = k % period
                index = phase if phase < len(self.base) else period - phase
                yield variant, corrupt(self.base[index], variant, rng)
                k += 1


# ---- counting --------------------------------------------------------------------------


def _example(message: object) -> str:
    text = " ".join(str(message).split())
    return text if len(text) <= EXAMPLE_CHARS else text[:EXAMPLE_CHARS - 3] + "..."


def _timed_step(retargeter: Any) -> tuple[np.ndarray, float, float]:
    """``retargeter.step()`` with its wall and CPU (this thread's) seconds."""
    began, began_cpu = time.perf_counter(), time.thread_time()
    q = retargeter.step()
    return q, time.perf_counter() - began, time.thread_time() - began_cpu


def _tally(counts: dict[str, dict[str, Any]], name: str, message: object) -> None:
    """Count one ``name`` in ``counts``, keeping the first message as its example."""
    entry = counts.get(name)
    if entry is None:
        counts[name] = {"count": 1, "example": _example(message)}
    else:
        entry["count"] += 1


def _count_raise(cell: dict[str, Any], kind: dict[str, Any], stage: str,
                 error: Exception) -> None:
    """Count an exception out of ``stage`` ("update" or "step"): in the cell, by type with
    its first message, and in the reading kind's tallies."""
    _tally(cell[f"{stage}_exceptions"], type(error).__name__, error)
    kind[f"{stage}_raised"] += 1
    where = f"{type(error).__name__} ({stage})"
    kind["raised_by_type"][where] = kind["raised_by_type"].get(where, 0) + 1


@contextlib.contextmanager
def counting_warnings(counts: dict[str, dict[str, Any]]) -> Iterator[None]:
    """Count every warning issued inside, by category name, instead of printing it.

    The warnings filters and ``warnings.showwarning`` are as they were afterwards.

    Example:
        >>> counts = {}
        >>> with counting_warnings(counts):
        ...     warnings.warn("twice", UserWarning)
        ...     warnings.warn("twice", UserWarning)
        >>> counts
        {'UserWarning': {'count': 2, 'example': 'twice'}}
    """
    with warnings.catch_warnings():
        warnings.simplefilter("always")

        def show(message, category, filename, lineno, file=None, line=None):
            _tally(counts, category.__name__, message)

        warnings.showwarning = show
        yield


def _percentiles_us(samples: np.ndarray) -> dict[str, float | None]:
    if samples.size == 0:
        return {"p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(samples, [50, 99])
    return {"p50": float(p50) * 1e6, "p99": float(p99) * 1e6,
            "max": float(samples.max()) * 1e6}


def _skip_counters(retargeter: Retargeter) -> dict[str, int]:
    """The Retargeter's own skip counters: ``preprocessor.stats.skipped`` (reason -> count)
    where the pre-processor has that mapping, else its integer ``skipped*`` fields."""
    stats = getattr(getattr(retargeter, "preprocessor", None), "stats", None)
    by_reason = getattr(stats, "skipped", None)
    if isinstance(by_reason, Mapping):
        return {str(key): int(count) for key, count in by_reason.items()}
    found: dict[str, int] = {}
    for name in dir(stats) if stats is not None else ():
        value = getattr(stats, name)
        if (name.startswith("skipped") and isinstance(value, (int, np.integer))
                and not isinstance(value, bool)):
            found[name] = int(value)
    return found


class _QChecker:
    """Checks of each returned q: non-finite entries, and excursions past the limits."""

    def __init__(self, robot: RobotModel):
        self.lower, self.upper = robot.lower, robot.upper

    def __call__(self, q: Any) -> tuple[bool, float]:
        """(q has a non-finite entry, its largest excursion past a limit; 0 within)."""
        q = np.asarray(q, dtype=float)
        finite = bool(np.isfinite(q).all())
        with np.errstate(invalid="ignore"):
            excess = np.maximum(q - self.upper, self.lower - q)
        excess = excess[np.isfinite(excess)]
        return not finite, float(max(excess.max(initial=0.0), 0.0))


def _retargeter_kwargs(controller: str, solver: str | None) -> dict[str, Any]:
    return {"controller": controller, **({"solver": solver} if solver is not None else {})}


def takes_solver(controller: str) -> bool:
    """Whether the registered ``controller`` takes a QP solver.

    Example:
        >>> takes_solver("qp-weighted"), takes_solver("clik-single")
        (True, False)
    """
    accepted = controller_parameters(controller)
    return accepted is not None and "solver" in accepted


def plan_cells(controllers: Sequence[str] | None = None,
               solvers: Sequence[str] | None = None) -> list[tuple[str, str | None]]:
    """The (controller, solver) pairs to run: every QP controller with every solver, the
    others once with None.

    Args:
        controllers: Registered names (default: every registered controller,
            :data:`CONTROLLER_ORDER` first).
        solvers: QP solvers (default: every installed one).

    Raises:
        UnknownController: For a name that is not registered.
        SolverNotInstalled: For a solver qpsolvers does not find.

    Example:
        >>> plan_cells(["clik-single", "qp-weighted"], ["daqp"])
        [('clik-single', None), ('qp-weighted', 'daqp')]
    """
    from ..exceptions import UnknownController

    if controllers is None:
        controllers = [name for name in CONTROLLER_ORDER if name in CONTROLLERS]
        controllers += sorted(set(CONTROLLERS) - set(controllers))
    for name in controllers:
        if name not in CONTROLLERS:
            raise UnknownController(name, CONTROLLERS)
    available = installed_solvers()
    for solver in solvers or ():
        if solver not in available:
            raise SolverNotInstalled(solver, available)
    chosen = list(solvers) if solvers else available
    cells: list[tuple[str, str | None]] = []
    for name in controllers:
        cells += [(name, solver) for solver in chosen] if takes_solver(name) else [(name, None)]
    return cells


# ---- the frame fuzz ----------------------------------------------------------------------


def _new_kind_counts() -> dict[str, Any]:
    return {"frames": 0, "update_raised": 0, "skipped": 0, "step_raised": 0,
            "non_finite": 0, "limit_violations": 0, "raised_by_type": {}}


def _merge_kind_counts(total: dict[str, Any], counts: Mapping[str, Any]) -> None:
    for key, value in counts.items():
        if key == "raised_by_type":
            for name, count in value.items():
                total[key][name] = total[key].get(name, 0) + count
        else:
            total[key] += value


def fuzz_cell(robot: RobotModel, controller: str, solver: str | None, frames: int,
              seed: int = 0, base: np.ndarray | None = None, timestamp_frames: int =
              TIMESTAMP_FRAMES, timestamp_trials: int = TIMESTAMP_TRIALS,
              progress: bool | None = False) -> dict[str, Any]:
    """Run ``frames`` fuzzed readings through one controller and solver; one report cell.

    Each reading: ``retargeter.update(frame, t)`` with ``t = k / HPE_RATE``, then
    ``retargeter.step()``; an exception out of either is counted and the loop goes on with
    the same Retargeter. Then the time-stamp cases (:func:`timestamp_cases`). The keys are
    :data:`CELL_KEYS` (see the module's docstring).

    Example:
        >>> cell = fuzz_cell(load_model("shadow_hand"), "clik-single", None, 10,
        ...                  timestamp_trials=0)
        >>> cell["frames"], sum(kind["frames"] for kind in cell["by_kind"].values())
        (10, 10)
    """
    started = time.perf_counter()
    base = clean_stream(seed)[1] if base is None else base
    cell: dict[str, Any] = {
        "controller": controller, "solver": solver, "frames": 0, "error": None,
        "update_exceptions": {}, "step_exceptions": {}, "exceptions": 0,
        "non_finite_outputs": 0, "limit_violations": 0, "limit_violation_max": 0.0,
        "skipped": 0, "skipped_by_reason": {}, "warnings": {},
        "step_us": _percentiles_us(np.zeros(0)), "step_cpu_us": _percentiles_us(np.zeros(0)),
        "update_us": _percentiles_us(np.zeros(0)), "controller_stats": {}, "by_kind": {},
        "timestamps": {}, "wall_s": 0.0}
    with counting_warnings(cell["warnings"]):
        try:
            retargeter = Retargeter(robot, **_retargeter_kwargs(controller, solver))
        except Exception as error:  # a cell that cannot be built is reported, not raised
            cell["error"] = f"{type(error).__name__}: {_example(error)}"
            cell["wall_s"] = time.perf_counter() - started
            return cell
        check = _QChecker(robot)
        step_times = np.empty(frames)
        step_cpu_times = np.empty(frames)
        update_times = np.empty(frames)
        stepped = updated = 0
        readings = FrameFuzzer(base, seed).readings(frames)
        if progress is None or progress:
            from tqdm import tqdm

            readings = tqdm(readings, total=frames, unit="frame", leave=False,
                            desc=f"{controller}/{solver or '-'}",
                            disable=None if progress is None else False)
        for k, (variant, frame) in enumerate(readings):
            kind = cell["by_kind"].setdefault(variant, _new_kind_counts())
            kind["frames"] += 1
            try:
                began = time.perf_counter()
                used = retargeter.update(frame, k / HPE_RATE)
                update_times[updated] = time.perf_counter() - began
                updated += 1
                if used is False:
                    cell["skipped"] += 1
                    kind["skipped"] += 1
            except Exception as error:
                _count_raise(cell, kind, "update", error)
            try:
                q, step_times[stepped], step_cpu_times[stepped] = _timed_step(retargeter)
                stepped += 1
            except Exception as error:
                _count_raise(cell, kind, "step", error)
                continue
            non_finite, excursion = check(q)
            if non_finite:
                cell["non_finite_outputs"] += 1
                kind["non_finite"] += 1
            if excursion > VIOLATION_TOLERANCE:
                cell["limit_violations"] += 1
                kind["limit_violations"] += 1
                cell["limit_violation_max"] = max(cell["limit_violation_max"], excursion)
        cell["frames"] = frames
        cell["step_us"] = _percentiles_us(step_times[:stepped])
        cell["step_cpu_us"] = _percentiles_us(step_cpu_times[:stepped])
        cell["update_us"] = _percentiles_us(update_times[:updated])
        cell["skipped_by_reason"] = _skip_counters(retargeter)
        cell["controller_stats"] = dict(retargeter.controller.stats.as_dict())
        if timestamp_trials > 0:
            cell["timestamps"] = timestamp_cases(retargeter, base, timestamp_frames,
                                                 timestamp_trials, seed)
    cell["exceptions"] = sum(entry["count"] for table in ("update_exceptions",
                                                          "step_exceptions")
                             for entry in cell[table].values())
    cell["by_kind"] = dict(sorted(cell["by_kind"].items()))
    cell["wall_s"] = time.perf_counter() - started
    return cell


# ---- time stamps ---------------------------------------------------------------------------


@contextlib.contextmanager
def bounded(seconds: float | None = TIME_CASE_SECONDS,
            address_space: int | None = TIME_CASE_MEMORY_BOUND) -> Iterator[bool]:
    """Run the block under a wall-time bound and an address-space bound, where the
    platform has them; yield whether the address-space bound is in force.

    Past ``seconds`` the block gets a ``TimeoutError`` whose message says the harness
    stopped it (SIGALRM, on the main thread of a Unix process only); an allocation beyond
    the process's size plus ``address_space`` bytes fails with ``MemoryError``
    (``RLIMIT_AS``, on Linux only) instead of the process being killed. Both bounds are
    lifted on the way out.

    Example:
        >>> with bounded(5.0) as memory_bound:
        ...     isinstance(memory_bound, bool)
        True
    """
    import threading

    restore: list[Any] = []
    memory_bound = False
    try:
        if address_space is not None:
            try:
                import resource

                size = _status_kib("VmSize")
                if size is not None:
                    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
                    limit = size * 1024 + address_space
                    if hard == resource.RLIM_INFINITY or limit < hard:
                        resource.setrlimit(resource.RLIMIT_AS, (limit, hard))
                        restore.append(lambda: resource.setrlimit(resource.RLIMIT_AS,
                                                                  (soft, hard)))
                        memory_bound = True
            except (ImportError, OSError, ValueError):
                pass
        if seconds is not None and threading.current_thread() is threading.main_thread():
            import signal

            if hasattr(signal, "setitimer"):
                def stop(signum, frame):
                    raise TimeoutError(f"stopped by the robustness harness after "
                                       f"{seconds:g} s")

                previous = signal.signal(signal.SIGALRM, stop)
                signal.setitimer(signal.ITIMER_REAL, seconds)

                def lift():
                    signal.setitimer(signal.ITIMER_REAL, 0.0)
                    signal.signal(signal.SIGALRM, previous)

                restore.append(lift)
        yield memory_bound
    finally:
        for undo in reversed(restore):
            undo()


def _new_time_outcome() -> dict[str, Any]:
    return {"runs": 0, "completed": 0, "exceptions": {}, "readings": 0, "readings_used": 0,
            "skipped_readings": {}, "steps": 0, "clean_steps": 0, "non_finite_q": 0}


def timestamp_case(name: str, base_t: np.ndarray, rng: np.random.Generator,
                   ) -> tuple[np.ndarray, dict[str, Any]]:
    """The stamps of case ``name`` (see :data:`TIME_CASES`) made from clean stamps
    ``base_t``, and the extra arguments of :meth:`Retargeter.run`.

    Example:
        >>> stamps, extra = timestamp_case("nan", np.arange(5) / 30.0,
        ...                                np.random.default_rng(0))
        >>> int(np.isnan(stamps).sum()), extra
        (1, {})
    """
    t = np.array(base_t, dtype=float)
    n = len(t)
    extra: dict[str, Any] = {}
    position = int(rng.integers(1, n)) if n > 1 else 0
    if name == "clean":
        pass
    elif name in ("nan", "resampled_nan"):
        t[position] = np.nan
        if name == "resampled_nan":
            extra["hpe_rate"] = HPE_RATE
    elif name == "inf":
        t[position] = np.inf
    elif name == "backwards":
        t[position] = t[position - 1] - 0.5
    elif name == "duplicates":
        # Positions at least two apart (k sorted draws from n - k, plus 0, 1, 2, ...), so
        # that each repeats a stamp of its own.
        count = max(min(3, (n - 1) // 2), 0)
        chosen = np.sort(rng.choice(np.arange(1, n - count + 1), size=count, replace=False))
        chosen = chosen + np.arange(count)
        t[chosen] = t[chosen - 1]
    elif name == "shuffled":
        t = rng.permutation(t)
    elif name == "reversed":
        t = t[::-1].copy()
    elif name == "nan_duration":
        extra["duration"] = float("nan")
    elif name == "long_span":
        t = t[0] + np.arange(n) * 1e6
    else:
        raise InvalidParameter(f"Unknown time-stamp case {name!r}; the cases are "
                               f"{', '.join(TIME_CASES)}.")
    return t, extra


def timestamp_cases(retargeter: Retargeter, base: np.ndarray, frames: int = TIMESTAMP_FRAMES,
                    trials: int = TIMESTAMP_TRIALS, seed: int = 0,
                    cases: Sequence[str] = tuple(TIME_CASES)) -> dict[str, dict[str, Any]]:
    """Run each time-stamp case ``trials`` times through ``retargeter.run``; count outcomes.

    Each trial takes ``frames`` clean readings of ``base`` (from a drawn start), resets the
    Retargeter and runs it with the case's stamps, bounded (:func:`bounded`). Per case:
    ``runs``, ``completed``, ``exceptions`` (type -> ``{"count", "example", "own"}``, own:
    one of the library's errors), and over the completed runs ``readings`` (given),
    ``readings_used`` (``settings["readings_used"]``), ``skipped_readings`` (reason ->
    count, from ``settings["skipped_readings"]`` where the run reports it), ``steps``
    (rows of ``q``),
    ``clean_steps`` (steps of the same readings with clean stamps) and ``non_finite_q``
    (rows of ``q`` with NaN or infinity). ``long_span`` is not run where no address-space
    bound can be set (``not_run`` says why).

    Example:
        >>> retargeter = Retargeter("shadow_hand", controller="clik-single")
        >>> out = timestamp_cases(retargeter, clean_stream()[1], frames=5, trials=1,
        ...                       cases=["clean"])
        >>> out["clean"]["completed"], out["clean"]["readings_used"]
        (1, 5)
    """
    rng = np.random.default_rng([seed, 7])
    frames = max(2, min(frames, len(base)))
    results: dict[str, dict[str, Any]] = {}
    for name in cases:
        entry = results[name] = _new_time_outcome()
        for _ in range(trials):
            start = int(rng.integers(0, len(base) - frames + 1))
            keypoints = base[start:start + frames]
            clean_t = np.arange(frames) / HPE_RATE
            stamps, extra = timestamp_case(name, clean_t, rng)
            retargeter.reset()
            result = None
            with bounded(address_space=TIME_CASE_MEMORY_BOUND) as memory_bound:
                if name == "long_span" and not memory_bound:
                    entry["not_run"] = ("no address-space bound on this platform; the run "
                                        "would allocate without one")
                    break
                entry["runs"] += 1
                try:
                    result = retargeter.run(stamps, keypoints, progress=False, **extra)
                except Exception as error:
                    _tally(entry["exceptions"], type(error).__name__, error)
                    entry["exceptions"][type(error).__name__]["own"] = isinstance(
                        error, QPRetargetError)
            if result is None:
                continue
            entry["completed"] += 1
            entry["readings"] += frames
            entry["readings_used"] += int(result.settings.get("readings_used", 0))
            for reason, count in dict(result.settings.get("skipped_readings") or {}).items():
                entry["skipped_readings"][reason] = (entry["skipped_readings"].get(reason, 0)
                                                     + int(count))
            entry["steps"] += int(len(result.t))
            entry["clean_steps"] += int(math.ceil((clean_t[-1] - clean_t[0])
                                                  * retargeter.control_rate - 1e-9)) + 1
            q = np.asarray(result.q)
            entry["non_finite_q"] += int(np.count_nonzero(~np.isfinite(q).all(axis=-1)))
    return results


# ---- the whole run ---------------------------------------------------------------------------


def _model(model: str | RobotModel) -> RobotModel:
    return model if isinstance(model, RobotModel) else load_model(model)


def bench_robust(model: str | RobotModel = DEFAULT_MODEL,
                 controllers: Sequence[str] | None = None,
                 solvers: Sequence[str] | None = None, frames: int = DEFAULT_FRAMES,
                 seed: int = 0, timestamp_frames: int = TIMESTAMP_FRAMES,
                 timestamp_trials: int = TIMESTAMP_TRIALS,
                 progress: bool | None = False) -> dict[str, Any]:
    """The robustness report: every controller x solver of :func:`plan_cells` through
    :func:`fuzz_cell` on the same seeded stream.

    Args:
        model: A built-in model name, an MJCF path or a :class:`RobotModel`.
        controllers: Registered controller names (default: all).
        solvers: QP solvers for the controllers that take one (default: all installed).
        frames: Fuzzed readings per cell.
        seed: Seed of the clean stream and of the fuzz.
        timestamp_frames: Readings per time-stamp trial.
        timestamp_trials: Trials of each time-stamp case per cell (0: none).
        progress: A progress bar per cell (None: on a terminal only).

    Returns:
        The report (keys in the module's docstring); ``totals`` sums the cells:
        ``cells``, ``frames``, ``exceptions``, ``non_finite_outputs``,
        ``limit_violations``, ``skipped``, ``cells_not_built``,
        ``timestamp_exceptions`` and ``timestamp_foreign_exceptions`` (those that are not
        the library's own errors).

    Example:
        >>> report = bench_robust("shadow_hand", ["clik-single"], frames=10,
        ...                       timestamp_trials=0)
        >>> report["totals"]["cells"], report["totals"]["frames"]
        (1, 10)
    """
    if frames < 1:
        raise InvalidParameter("{option} must be at least 1, got " f"{frames}.",
                               parameter="frames")
    started = time.perf_counter()
    robot = _model(model)
    cells_planned = plan_cells(controllers, solvers)
    base = clean_stream(seed)[1]
    cells = [fuzz_cell(robot, controller, solver, frames, seed, base, timestamp_frames,
                       timestamp_trials, progress) for controller, solver in cells_planned]
    by_kind: dict[str, dict[str, Any]] = {}
    timestamps: dict[str, dict[str, Any]] = {}
    for cell in cells:
        for variant, counts in cell["by_kind"].items():
            _merge_kind_counts(by_kind.setdefault(variant, _new_kind_counts()), counts)
        for case, outcome in cell["timestamps"].items():
            total = timestamps.setdefault(case, _new_time_outcome())
            for key, value in outcome.items():
                if key == "skipped_readings":
                    for reason, count in value.items():
                        total[key][reason] = total[key].get(reason, 0) + count
                elif key == "exceptions":
                    for name, entry in value.items():
                        merged = total["exceptions"].setdefault(
                            name, {"count": 0, "example": entry["example"],
                                   "own": entry["own"]})
                        merged["count"] += entry["count"]
                elif key == "not_run":
                    total["not_run"] = value
                else:
                    total[key] += value
    stamp_errors = [entry for outcome in timestamps.values()
                    for entry in outcome["exceptions"].values()]
    totals = {
        "cells": len(cells), "frames": sum(cell["frames"] for cell in cells),
        "exceptions": sum(cell["exceptions"] for cell in cells),
        "non_finite_outputs": sum(cell["non_finite_outputs"] for cell in cells),
        "limit_violations": sum(cell["limit_violations"] for cell in cells),
        "skipped": sum(cell["skipped"] for cell in cells),
        "cells_not_built": sum(cell["error"] is not None for cell in cells),
        "timestamp_exceptions": sum(entry["count"] for entry in stamp_errors),
        "timestamp_foreign_exceptions": sum(entry["count"] for entry in stamp_errors
                                            if not entry["own"]),
    }
    return {
        "model": str(model if not isinstance(model, RobotModel) else model.name),
        "frames": frames, "seed": seed, "fuzz_weights": dict(FUZZ_WEIGHTS),
        "time_cases": dict(TIME_CASES), "timestamp_frames": timestamp_frames,
        "timestamp_trials": timestamp_trials, "cells": cells,
        "by_kind": dict(sorted(by_kind.items())), "timestamps": timestamps,
        "totals": totals, "cpu": cpu_name(), "versions": versions(),
        "wall_s": time.perf_counter() - started}


def faults(report: Mapping[str, Any]) -> list[str]:
    """What a robustness or soak report holds that the issue's goals do not allow: cells
    not built, exceptions out of ``update``/``step``, non-finite outputs, limit
    violations, and time-stamp exceptions that are not the library's own errors.

    Example:
        >>> faults({"totals": {"exceptions": 2, "non_finite_outputs": 0,
        ...                    "limit_violations": 0}})
        ['2 exceptions out of update/step']
    """
    totals = report.get("totals", report)
    found = []
    for key, words in (("cells_not_built", "cells not built"),
                       ("exceptions", "exceptions out of update/step"),
                       ("non_finite_outputs", "non-finite outputs"),
                       ("limit_violations", "limit violations"),
                       ("timestamp_foreign_exceptions",
                        "time-stamp exceptions that are not qpretarget's own errors")):
        if totals.get(key):
            found.append(f"{totals[key]} {words}")
    if report.get("error"):
        found.append(f"not built: {report['error']}")
    return found


# ---- the soak ----------------------------------------------------------------------------


def _status_kib(field: str) -> int | None:
    """A ``kB`` field of ``/proc/self/status`` (``VmRSS``, ``VmSize``), or None."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(field + ":"):
                return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return None


def rss_mb() -> tuple[float, str]:
    """The resident set size [MB] and where it came from: ``VmRSS`` of
    ``/proc/self/status``, else ``ru_maxrss`` (the peak, which can only grow).

    Example:
        >>> size, source = rss_mb()
        >>> size > 0 and source in ("VmRSS", "ru_maxrss (peak)")
        True
    """
    kib = _status_kib("VmRSS")
    if kib is not None:
        return kib / 1024.0, "VmRSS"
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    # Linux reports kilobytes, macOS bytes.
    return (peak / 1024.0**2 if sys.platform == "darwin" else peak / 1024.0), \
        "ru_maxrss (peak)"


def bench_soak(model: str | RobotModel = DEFAULT_MODEL, controller: str = "qp-weighted",
               solver: str | None = "daqp", steps: int = 1_000_000,
               window: int = SOAK_WINDOW, seed: int = 0,
               progress: bool | None = False) -> dict[str, Any]:
    """Soak one controller and solver: ``steps`` fuzzed readings, one step each.

    Every ``window`` steps (and at the end) a window row: ``steps`` (so far), ``rss_mb``
    and ``rss_anon_mb`` (after a garbage collection), ``p50_us``/``p99_us``/``max_us`` of
    the window's steps, ``cpu_p50_us``/``cpu_p99_us`` of their thread CPU time, and its
    ``exceptions``, ``non_finite_outputs`` and ``limit_violations``.

    ``rss_growth_mb`` is the last window's RSS less the first's (the first window holds
    the warm-up: caches, lazy allocations); ``rss_anon_growth_mb`` the same of ``RssAnon``
    (None where ``/proc`` has no such field): the anonymous memory, where a leak grows,
    which the kernel of a busy machine does not take back the way it takes file-backed
    pages (shared libraries) back. ``p99_drift`` is the last window's p99 over the
    first's, less 1 (None with one window), and ``cpu_p99_drift`` the same of the CPU
    time: on a machine busy with other work the wall time's tail measures the machine,
    the CPU time's the library. ``goals`` says whether each is below the issue's bound.
    The keys are :data:`SOAK_KEYS`.

    Example:
        >>> soak = bench_soak("shadow_hand", "clik-single", None, steps=30, window=10)
        >>> [row["steps"] for row in soak["windows"]], soak["goals"]["rss_growth_under_5_mb"]
        ([10, 20, 30], True)
    """
    if steps < 1 or window < 1:
        raise InvalidParameter(f"A soak takes at least 1 step and a window of at least 1 "
                               f"step, got steps={steps}, window={window}.")
    started = time.perf_counter()
    robot = _model(model)
    if solver is not None and not takes_solver(controller):
        raise InvalidParameter(f"The {controller} controller takes no solver; leave it out.",
                               parameter="solver")
    report: dict[str, Any] = {
        "model": str(model if not isinstance(model, RobotModel) else model.name),
        "controller": controller, "solver": solver, "steps": steps, "window": window,
        "seed": seed, "error": None, "windows": [], "rss_source": rss_mb()[1],
        "rss_start_mb": None, "rss_growth_mb": None, "rss_anon_growth_mb": None,
        "p99_drift": None,
        "cpu_p99_drift": None, "exceptions": {},
        "non_finite_outputs": 0, "limit_violations": 0, "warnings": {}, "goals": {},
        "cpu": cpu_name(), "versions": versions(), "wall_s": 0.0}
    with counting_warnings(report["warnings"]):
        try:
            retargeter = Retargeter(robot, **_retargeter_kwargs(controller, solver))
        except Exception as error:
            report["error"] = f"{type(error).__name__}: {_example(error)}"
            report["wall_s"] = time.perf_counter() - started
            return report
        check = _QChecker(robot)
        gc.collect()
        report["rss_start_mb"] = rss_mb()[0]
        times = np.empty(window)
        cpu_times = np.empty(window)
        count = exceptions = non_finite = violations = 0
        readings = FrameFuzzer(clean_stream(seed)[1], seed).readings(steps)
        if progress is None or progress:
            from tqdm import tqdm

            readings = tqdm(readings, total=steps, unit="step", desc="soak",
                            disable=None if progress is None else False)
        for k, (_, frame) in enumerate(readings):
            try:
                retargeter.update(frame, k / HPE_RATE)
            except Exception as error:
                _tally(report["exceptions"], type(error).__name__, error)
                exceptions += 1
            try:
                q, times[count], cpu_times[count] = _timed_step(retargeter)
                count += 1
                bad, excursion = check(q)
                non_finite += bad
                violations += excursion > VIOLATION_TOLERANCE
            except Exception as error:
                _tally(report["exceptions"], type(error).__name__, error)
                exceptions += 1
            if (k + 1) % window == 0 or k + 1 == steps:
                gc.collect()
                timing = _percentiles_us(times[:count])
                cpu = _percentiles_us(cpu_times[:count])
                anon = _status_kib("RssAnon")
                report["windows"].append({
                    "steps": k + 1, "rss_mb": rss_mb()[0],
                    "rss_anon_mb": None if anon is None else anon / 1024.0,
                    "p50_us": timing["p50"],
                    "p99_us": timing["p99"], "max_us": timing["max"],
                    "cpu_p50_us": cpu["p50"], "cpu_p99_us": cpu["p99"],
                    "exceptions": exceptions, "non_finite_outputs": non_finite,
                    "limit_violations": violations})
                report["non_finite_outputs"] += non_finite
                report["limit_violations"] += violations
                count = exceptions = non_finite = violations = 0
    windows = report["windows"]
    report["rss_growth_mb"] = windows[-1]["rss_mb"] - windows[0]["rss_mb"]
    if windows[0]["rss_anon_mb"] is not None:
        report["rss_anon_growth_mb"] = windows[-1]["rss_anon_mb"] - windows[0]["rss_anon_mb"]
    for key, column in (("p99_drift", "p99_us"), ("cpu_p99_drift", "cpu_p99_us")):
        if len(windows) > 1 and windows[0][column] and windows[-1][column] is not None:
            report[key] = windows[-1][column] / windows[0][column] - 1.0
    report["goals"] = {
        "rss_growth_under_5_mb": report["rss_growth_mb"] < SOAK_RSS_GOAL_MB,
        "p99_drift_under_20_percent": (None if report["p99_drift"] is None
                                       else abs(report["p99_drift"]) < SOAK_DRIFT_GOAL),
        "cpu_p99_drift_under_20_percent": (
            None if report["cpu_p99_drift"] is None
            else abs(report["cpu_p99_drift"]) < SOAK_DRIFT_GOAL)}
    report["totals"] = {
        "exceptions": sum(entry["count"] for entry in report["exceptions"].values()),
        "non_finite_outputs": report["non_finite_outputs"],
        "limit_violations": report["limit_violations"]}
    report["wall_s"] = time.perf_counter() - started
    return report


# ---- printing ----------------------------------------------------------------------------


def _by_type(counts: Mapping[str, Mapping[str, Any]], where: str) -> list[str]:
    return [f"{name} {entry['count']} ({where})" for name, entry in
            sorted(counts.items(), key=lambda item: -item[1]["count"])]


def _us(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}"


def format_report(report: Mapping[str, Any]) -> str:
    """The robustness report as markdown: the cells, the messages, the fuzz variants and
    the time-stamp cases, each a table (:func:`~qpretarget.apps.bench.markdown_table`).

    Example:
        >>> text = format_report(bench_robust("shadow_hand", ["clik-single"], frames=5,
        ...                                   timestamp_trials=0))
        >>> text.splitlines()[0].startswith("| controller | solver | frames |")
        True
    """
    header = ["controller", "solver", "frames", "update raised", "step raised",
              "exceptions by type", "non-finite q", "limit violations", "skipped",
              "step p50 us", "step p99 us", "step max us", "step cpu p99 us", "notes"]
    lines = []
    examples: dict[tuple[str, str], dict[str, Any]] = {}
    for cell in report["cells"]:
        notes = []
        if cell["error"]:
            notes.append(f"not built: {cell['error']}")
        if cell["limit_violations"]:
            notes.append(f"worst {cell['limit_violation_max']:.3g} past a limit")
        stats = cell["controller_stats"]
        for key in ("failed_solves", "projected_solves", "clamped_steps", "skipped_steps"):
            if stats.get(key):
                notes.append(f"{stats[key]} {key.replace('_', ' ')}")
        for name, entry in cell["warnings"].items():
            notes.append(f"{entry['count']} {name}")
        update_raised = sum(e["count"] for e in cell["update_exceptions"].values())
        step_raised = sum(e["count"] for e in cell["step_exceptions"].values())
        lines.append([cell["controller"], cell["solver"] or "-", str(cell["frames"]),
                      str(update_raised), str(step_raised),
                      ", ".join(_by_type(cell["update_exceptions"], "update")
                                + _by_type(cell["step_exceptions"], "step")) or "-",
                      str(cell["non_finite_outputs"]), str(cell["limit_violations"]),
                      str(cell["skipped"]), _us(cell["step_us"]["p50"]),
                      _us(cell["step_us"]["p99"]), _us(cell["step_us"]["max"]),
                      _us(cell["step_cpu_us"]["p99"]), "; ".join(notes)])
        for where in ("update", "step"):
            for name, entry in cell[f"{where}_exceptions"].items():
                seen = examples.setdefault((where, name), {"cells": [], "count": 0,
                                                           "example": entry["example"]})
                seen["cells"].append(f"{cell['controller']}/{cell['solver'] or '-'}")
                seen["count"] += entry["count"]
    parts = [markdown_table(header, lines)]
    if examples:
        cells_run = len(report["cells"])
        parts.append("One message per exception type (the first cell's; each cell's is in "
                     "the JSON):\n\n" + markdown_table(
                         ["from", "exception", "cells", "count", "example"],
                         [[where, name, f"{len(seen['cells'])} of {cells_run}"
                           + ("" if len(seen["cells"]) in (cells_run, 0)
                              else f" ({', '.join(seen['cells'])})"),
                           str(seen["count"]), seen["example"].replace("|", "\\|")]
                          for (where, name), seen in examples.items()]))
    reasons = sorted({reason for cell in report["cells"]
                      for reason in cell["skipped_by_reason"]})
    if reasons:
        parts.append("Skipped readings by reason, the Retargeter's own counters:\n\n"
                     + markdown_table(["controller", "solver", "skipped", *reasons], [
                         [cell["controller"], cell["solver"] or "-", str(cell["skipped"]),
                          *(str(cell["skipped_by_reason"].get(reason, "-"))
                            for reason in reasons)] for cell in report["cells"]]))
    kinds = [[variant, str(c["frames"]), str(c["update_raised"]), str(c["skipped"]),
              str(c["step_raised"]), str(c["non_finite"]), str(c["limit_violations"]),
              ", ".join(f"{name} {count}" for name, count in c["raised_by_type"].items())
              or "-"]
             for variant, c in report["by_kind"].items()]
    parts.append("By fuzz variant, all cells (update raised / skipped, then the step "
                 "after it):\n\n" + markdown_table(
                     ["variant", "frames", "update raised", "skipped", "step raised",
                      "non-finite q", "limit violations", "raised by type"], kinds))
    if report["timestamps"]:
        rows = []
        for case, outcome in report["timestamps"].items():
            raised = ", ".join(
                f"{name} {entry['count']}{'' if entry['own'] else ' (not ours)'}"
                for name, entry in outcome["exceptions"].items()) or "-"
            skipped = ", ".join(f"{reason} {count}" for reason, count
                                in outcome.get("skipped_readings", {}).items() if count)
            rows.append([case, report["time_cases"].get(case, ""), str(outcome["runs"]),
                         str(outcome["completed"]), raised,
                         f"{outcome['readings_used']} of {outcome['readings']}",
                         skipped or "-",
                         f"{outcome['steps']} of {outcome['clean_steps']}",
                         str(outcome["non_finite_q"]), outcome.get("not_run", "")])
        parts.append(
            f"Time stamps through Retargeter.run, {report['timestamp_frames']}-reading "
            f"sequences, {report['timestamp_trials']} trial(s) per case and cell, all cells "
            "(readings used and steps: of the completed runs, beside the readings given and "
            "the steps of the same readings with clean stamps):\n\n" + markdown_table(
                ["case", "stamps", "runs", "completed", "raised", "readings used",
                 "skipped (run's counts)", "steps", "non-finite q rows", "not run"], rows)
            + "".join(f"\n- {case}, {name}: {entry['example']}"
                      for case, outcome in report["timestamps"].items()
                      for name, entry in outcome["exceptions"].items()))
    totals = report["totals"]
    parts.append(
        f"Totals over {totals['cells']} cells, {totals['frames']} readings: "
        f"{totals['exceptions']} exceptions out of update/step, "
        f"{totals['non_finite_outputs']} non-finite outputs, {totals['limit_violations']} "
        f"limit violations, {totals['skipped']} readings skipped, "
        f"{totals['cells_not_built']} cells not built; time stamps: "
        f"{totals['timestamp_exceptions']} exceptions "
        f"({totals['timestamp_foreign_exceptions']} not qpretarget's own).")
    return "\n\n".join(parts) + "\n"


def format_soak(report: Mapping[str, Any]) -> str:
    """A soak report as markdown: one row per window, then the summary.

    Example:
        >>> text = format_soak(bench_soak("shadow_hand", "clik-single", None, steps=20,
        ...                               window=10))
        >>> text.splitlines()[0].split(" | ")[:3]
        ['| steps', 'RSS MB', 'RssAnon MB']
    """
    if report["error"]:
        return f"not built: {report['error']}\n"
    rows = [[str(row["steps"]), f"{row['rss_mb']:.1f}",
             "-" if row["rss_anon_mb"] is None else f"{row['rss_anon_mb']:.1f}",
             _us(row["p50_us"]),
             _us(row["p99_us"]), _us(row["max_us"]), _us(row["cpu_p50_us"]),
             _us(row["cpu_p99_us"]), str(row["exceptions"]),
             str(row["non_finite_outputs"]), str(row["limit_violations"])]
            for row in report["windows"]]
    drift, cpu_drift = report["p99_drift"], report["cpu_p99_drift"]
    anon = report["rss_anon_growth_mb"]
    anon_text = "n/a" if anon is None else f"{anon:+.2f} MB"
    goals = report["goals"]

    def met(value):
        return "n/a" if value is None else ("met" if value else "NOT met")

    summary = (
        f"RSS {report['rss_start_mb']:.1f} MB before the first step ({report['rss_source']}); "
        f"growth from the first window to the last {report['rss_growth_mb']:+.2f} MB "
        f"(goal < {SOAK_RSS_GOAL_MB:g} MB: {met(goals['rss_growth_under_5_mb'])}), of "
        f"RssAnon {anon_text}; p99 drift "
        f"{'n/a' if drift is None else f'{drift * 100:+.1f} %'} (goal < "
        f"{SOAK_DRIFT_GOAL * 100:g} %: {met(goals['p99_drift_under_20_percent'])}), of the "
        f"CPU time {'n/a' if cpu_drift is None else f'{cpu_drift * 100:+.1f} %'} "
        f"({met(goals['cpu_p99_drift_under_20_percent'])}); "
        f"{report['totals']['exceptions']} exceptions, {report['non_finite_outputs']} "
        f"non-finite outputs, {report['limit_violations']} limit violations.")
    examples = "".join(f"\n- {name} x {entry['count']}: {entry['example']}"
                       for name, entry in report["exceptions"].items())
    return markdown_table(["steps", "RSS MB", "RssAnon MB", "step p50 us", "step p99 us",
                           "step max us", "cpu p50 us", "cpu p99 us", "exceptions", "non-finite q",
                           "limit violations"], rows) \
        + "\n\n" + summary + examples + "\n"
