"""Plots of a retargeting run, like the paper's Fig. 6-7 (per-finger error over time)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..atomic_files import write_with
from ..exceptions import InvalidParameter
from ..metrics import ERROR_SAMPLE_RATE, per_finger_errors, point_errors, sample_indices
from ..results import RetargetResult


def plot_finger_errors(result: RetargetResult, path: str | Path, title: str | None = None) -> Path:
    """Write a PNG of each finger's error (sum over its points, 10 Hz) over time [mm].

    Example:
        >>> # plot_finger_errors(RetargetResult.load("out.npz"), "errors.png")
    """
    valid = np.all(np.isfinite(result.desired[:, 1:]), axis=(1, 2))
    rows = np.nonzero(valid)[0][sample_indices(result.t[valid], ERROR_SAMPLE_RATE)]
    errors = point_errors(result.desired[rows], result.robot_points[rows])
    figure, axis = new_figure()
    for finger, values in per_finger_errors(errors).items():
        axis.plot(result.t[rows] - result.t[0], values * 1e3, label=finger)
    axis.set_xlabel("time [s]")
    axis.set_ylabel("finger error, sum over its points [mm]")
    axis.set_yscale("log")
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(loc="upper right")
    axis.set_title(title or f"{result.settings.get('controller', '')} on {result.model}")
    return save_figure(figure, path)


def new_figure(width: float = 8.0, height: float = 4.5):
    """A figure and its axes, made without pyplot (so no GUI backend is touched).

    Example:
        >>> figure, axis = new_figure()
        >>> axis.plot([0, 1], [1, 2])[0].get_xdata().tolist()
        [0, 1]
    """
    from matplotlib.figure import Figure

    figure = Figure(figsize=(width, height), dpi=110)
    return figure, figure.subplots()


#: The file formats the figures are written in, by the name's suffix.
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def plot_format(path: str | Path, flag: str | None = None) -> str:
    """The format (``png``, ``pdf``, ``svg``) a figure at ``path`` is written in.

    Raises:
        InvalidParameter: Another suffix, or none (named as ``flag`` when given).

    Example:
        >>> plot_format("errors.png"), plot_format("fig.SVG")
        ('png', 'svg')
    """
    suffix = Path(path).suffix.lower()
    if suffix not in PLOT_SUFFIXES:
        raise InvalidParameter(
            f"{flag + ' ' if flag else ''}{path}: a figure is written as "
            f"{', '.join(PLOT_SUFFIXES)}; give a name ending in one of them.")
    return suffix[1:]


def save_figure(figure, path: str | Path) -> Path:
    """Lay out ``figure`` and write it as a PNG at ``path`` (folders made as needed).

    Example:
        >>> import tempfile
        >>> save_figure(new_figure()[0], Path(tempfile.mkdtemp()) / "empty.png").suffix
        '.png'
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.tight_layout()
    # The format from the name, given outright: savefig cannot see it in a file object.
    return write_with(path, lambda stream: figure.savefig(stream, format=plot_format(path)))


def plot_point_errors_by_method(results: dict[str, RetargetResult], points: list[int],
                                path: str | Path, title: str) -> Path:
    """Write a PNG of the summed error of ``points`` over time, one line per method [mm].

    Like the paper's Fig. 8 (index tip and its two top joints) and Fig. 9 (index tip
    alone): each result's ``desired`` is the reference the error is taken against.

    Example:
        >>> # plot_point_errors_by_method({"qp-weighted": result}, [8], "fig9.png", "tip")
    """
    figure, axis = new_figure()
    for label, result in results.items():
        valid = np.all(np.isfinite(result.desired[:, points]), axis=(1, 2))
        rows = np.nonzero(valid)[0][sample_indices(result.t[valid], ERROR_SAMPLE_RATE)]
        errors = point_errors(result.desired[rows], result.robot_points[rows])[:, points]
        axis.plot(result.t[rows] - result.t[0], errors.sum(axis=1) * 1e3, label=label)
    axis.set_xlabel("time [s]")
    axis.set_ylabel("error, summed over the points [mm]")
    axis.set_yscale("log")
    axis.grid(True, which="both", alpha=0.3)
    axis.legend(loc="upper right")
    axis.set_title(title)
    return save_figure(figure, path)


def plot_step_responses(curves: dict[str, tuple[np.ndarray, np.ndarray]], step_time: float,
                        path: str | Path, title: str) -> Path:
    """Write a PNG of step responses: progress (0 before, 1 at the target) against time.

    Example:
        >>> import tempfile
        >>> t = np.linspace(0.0, 2.0, 21)
        >>> path = Path(tempfile.mkdtemp()) / "step.png"
        >>> plot_step_responses({"ideal": (t, (t >= 1).astype(float))}, 1.0, path,
        ...                     "a step").stat().st_size > 0
        True
    """
    figure, axis = new_figure()
    for label, (t, progress) in curves.items():
        axis.plot(t - step_time, progress, label=label)
    axis.axhline(0.5, color="grey", linestyle=":", linewidth=1)
    axis.axvline(0.0, color="grey", linestyle=":", linewidth=1)
    axis.set_xlabel("time since the step [s]")
    axis.set_ylabel("fingertip progress [-]")
    axis.grid(True, alpha=0.3)
    axis.legend(loc="lower right")
    axis.set_title(title)
    return save_figure(figure, path)
