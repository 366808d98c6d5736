"""The ``qpretarget`` command: demo, retarget, bench, models, controllers."""

from __future__ import annotations

import argparse
import json
import math
import re
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from .. import __version__
from ..atomic_files import deferred_signals, write_text_atomic
from ..exceptions import (
    InvalidInputFile,
    InvalidParameter,
    QPRetargetError,
    UnknownController,
)
from .outputs import check_output_folder, check_outputs, naming_the_flag
from .shared import DEX_URDF_SHADOW_HAND, LANDMARKS, MENAGERIE_HAND, shared_file

#: Python parameters set by a flag whose name is not ``--`` and the parameter's name.
PARAMETER_FLAGS = {"keypoint_filter": "--filter", "noise_std": "--noise"}


def _number(kind: type, lowest: float, inclusive: bool, unit: str) -> Callable[[str], float]:
    """An argparse type: a ``kind`` number above ``lowest`` (or equal, if ``inclusive``)."""

    def parse(text: str):
        value = kind(text)  # a ValueError makes argparse say "invalid ... value"
        if not (math.isfinite(value) and (value >= lowest if inclusive else value > lowest)):
            raise argparse.ArgumentTypeError(
                f"must be {'>=' if inclusive else '>'} {lowest:g}{unit}, got {text}")
        return value

    parse.__name__ = f"{'non-negative' if inclusive else 'positive'} {kind.__name__}"
    return parse


_positive_rate = _number(float, 0.0, False, " [Hz]")
_positive_seconds = _number(float, 0.0, False, " [s]")
_non_negative_metres = _number(float, 0.0, True, " [m]")
_positive_int = _number(int, 0, False, "")
_positive_float = _number(float, 0.0, False, "")


class _HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Every option's default in ``--help``: argparse's "(default: X)", unless the help
    text states the default itself (as it does where the value comes from elsewhere)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if ("default" in text or not action.option_strings or action.required
                or any(action.default is value for value in (None, False, argparse.SUPPRESS))):
            return text
        return text + " (default: %(default)s)"


def _add_run_options(parser: argparse.ArgumentParser, demo: bool = False,
                     many_models: bool = False) -> None:
    """The options of a retargeting run (``demo`` and ``retarget``).

    They default to None, "not given", so that a ``--config`` file's value stands unless
    the flag is given; the help states the value that applies when neither is.
    """
    from ..config import CLIK_PRESETS, QPConfig, RetargeterConfig
    from ..control import CONTROLLERS

    parser.add_argument("--config", default=None, metavar="FILE.json",
                        help="the run's configuration, a RetargeterConfig as JSON: "
                        "settings[\"config\"] of an OUT.npz, or a whole OUT.npz settings "
                        "(whose hpe_rate counts too), or RetargeterConfig.save's file; the "
                        "flags given override its values (default: none, the defaults "
                        "shown here)")
    parser.add_argument("--model", default=None, action="append" if many_models else "store",
                        help="built-in model name (shadow_hand, shadow_ur10), an MJCF path "
                        "(.xml) or a URDF path (.urdf) "
                        + ("(repeat it for several hands, one output subfolder each) "
                           if many_models else "")
                        + f"(default: {RetargeterConfig.model})")
    parser.add_argument("--keypoint-map", default=None,
                        help="keypoint map: a shipped map's name, a JSON file, or a "
                        "dex-retargeting YAML config (which loads its own URDF) (default: the "
                        "model's keypoint-named sites, or the shipped map that fits it)")
    parser.add_argument("--urdf-dir", default=None, metavar="DIR",
                        help="the folder a dex-retargeting config's urdf_path starts from, as "
                        "dex-retargeting's set_default_urdf_dir (default: the config's folder)")
    parser.add_argument("--controller", default=None,
                        help=f"one of {', '.join(sorted(CONTROLLERS))} (default: "
                        f"{RetargeterConfig.controller}; the paper's baseline is "
                        "clik-prioritized)")
    parser.add_argument("--alpha", type=float, default=None,
                        help="low-pass factor of eq. 2 in (0, 1]; 1 = no filtering "
                        f"(default: {RetargeterConfig.alpha:g})")
    parser.add_argument("--preset", choices=sorted(CLIK_PRESETS), default=None,
                        help="the CLIK baseline as the authors ran it (CLIKConfig.paper(): "
                        "20 Hz control, K = 2, damping W2 = 1e-5, feed-forward, as-coded "
                        "prioritization, toward-middle weighting, linear quaternion blend of "
                        "the palm pose); "
                        + ("the baseline row is the preset (and the run itself when "
                           "--controller is a clik-* one)" if demo else
                           "it selects clik-prioritized unless --controller names another "
                           "clik-* controller; --control-rate overrides its 20 Hz")
                        + " (default: none)")
    if demo:
        parser.add_argument("--hpe-rate", type=_positive_rate, default=None,
                            help="rate of the synthetic HPE stream [Hz] (default: 30)")
    else:
        parser.add_argument("--hpe-rate", type=_positive_rate, default=None,
                            help="resample the input to this HPE rate [Hz] (default: the "
                            "input's own rate, or the --config settings' hpe_rate)")
    parser.add_argument("--control-rate", type=_positive_rate, default=None,
                        help=f"control rate [Hz] (default: {RetargeterConfig.control_rate:g})")
    parser.add_argument("--solver", default=None,
                        help="QP solver of the qp-* and mink-ik controllers (default: "
                        f"{QPConfig.solver})")
    parser.add_argument("--iterations", type=_positive_int, default=None,
                        help="QP iterations per control step, qp-* and mink-ik (default: "
                        f"{QPConfig.iterations})")
    # The choices are the configurations' own (each setting's values are written once).
    parser.add_argument("--coupling", default=None,
                        choices=[c for c in QPConfig.choices("coupling") or () if c],
                        help="J1/J2 coupling from the model's fixed tendons, qp-* "
                        "controllers (default: none)")
    parser.add_argument("--point-frame", choices=QPConfig.choices("point_frame"), default=None,
                        help="qp-* and mink-ik: anchor the finger targets at the palm as it "
                        "is (hand) or, on a hand without an arm, at the palm's home pose, so "
                        f"the wrist helps the fingertips (world) (default: {QPConfig.point_frame})")
    parser.add_argument("--filter", choices=["lowpass", "one-euro"], default=None,
                        help="keypoint filter: the paper's low-pass (eq. 2, --alpha) or the "
                        "1-euro filter (less lag, set for the HPE rate by one_euro_params) "
                        f"(default: {RetargeterConfig.keypoint_filter})")
    parser.add_argument("--min-cutoff", type=float, default=None,
                        help="1-euro rest cutoff [Hz] (default: from the HPE rate and "
                        "--alpha, or the --config file's 1-euro settings)")
    parser.add_argument("--beta", type=float, default=None,
                        help="1-euro speed coefficient [Hz s/m] (default: one_euro_params's, "
                        "or the --config file's 1-euro settings)")
    parser.add_argument("--hand", choices=RetargeterConfig.choices("hand"), default=None,
                        help="the human hand the input shows: right (a mirror-image reading "
                        "is skipped as wrong_hand), left (every reading mirrored) or auto "
                        f"(judged per reading) (default: {RetargeterConfig.hand})")
    parser.add_argument("--strict", action="store_true", default=None,
                        help="stop with an error at the first bad reading instead of "
                        "skipping and counting it (default: skip and count)")


#: The run options that change a controller's configuration, by parameter name.
CONTROLLER_OPTIONS = ("solver", "iterations", "coupling", "point_frame")


def _read_config(path: str):
    """The RetargeterConfig of a ``--config`` file, and the hpe_rate of a whole settings."""
    from ..config import RetargeterConfig, read_json_file
    from ..settings import Number

    data = read_json_file(path, "--config", hint="; give a RetargeterConfig's JSON, or an "
                          "OUT.npz settings")
    hpe_rate = None
    if isinstance(data, dict) and "config" in data:  # a results file's whole settings
        if data["config"] is None:
            raise InvalidInputFile(
                f"--config {path}: these settings hold no configuration (the run used an "
                "object with no data form, such as a filter object).")
        try:
            hpe_rate = Number(0.0, low_open=True, unit="Hz", optional=True)(
                "hpe_rate", data.get("hpe_rate"))
        except InvalidParameter as error:
            raise InvalidParameter(f"--config {path}: {error.message_for('hpe_rate')}") from None
        data = data["config"]
    if not isinstance(data, dict):
        raise InvalidInputFile(
            f"--config {path} holds {type(data).__name__}, not a JSON object of settings; give "
            "a RetargeterConfig's JSON, or an OUT.npz's settings.")
    try:
        return RetargeterConfig.from_dict(data), hpe_rate
    except QPRetargetError as error:
        # The file's names, not flags: the values came from the file.
        raise InvalidParameter(f"--config {path}: {error}") from None


def _preset_config(args: argparse.Namespace, controller: str | None):
    """The ``--preset``'s CLIK configuration for ``controller`` (None: clik-prioritized),
    with a given ``--control-rate`` over its own; its controller and configuration."""
    from ..config import CLIK_PRESETS, CLIKConfig, controller_config_class

    controller = controller or "clik-prioritized"
    if controller_config_class(controller) is not CLIKConfig:
        raise InvalidParameter(
            f"--preset {args.preset} is a preset of the CLIK baseline, and {controller} is "
            "not one: choose --controller clik-single, clik-augmented or clik-prioritized, "
            "or leave --controller out (clik-prioritized).")
    preset = CLIK_PRESETS[args.preset]()
    if args.control_rate is not None:
        preset = preset.replace(control_rate=args.control_rate)
    return controller, preset


def _is_clik(controller: str) -> bool:
    from ..config import CLIKConfig, controller_config_class

    try:
        return controller_config_class(controller) is CLIKConfig
    except UnknownController:
        return False


def _run_config(args: argparse.Namespace, hpe_t, preset: bool = True):
    """The run's RetargeterConfig: the ``--config`` file's (or the defaults), then the
    ``--preset`` (unless ``preset`` is False), with the flags given over them; and the HPE
    rate to resample to (None: the input's own)."""
    import numpy as np

    from ..config import RetargeterConfig

    base, file_hpe_rate = (_read_config(args.config) if args.config
                           else (RetargeterConfig(), None))
    if preset and getattr(args, "preset", None):
        controller, clik = _preset_config(
            args, args.controller or (base.controller if _is_clik(base.controller) else None))
        base = base.updated(controller=controller, controller_config=clik)
    controller = args.controller or base.controller
    params = {name: getattr(args, name) for name in CONTROLLER_OPTIONS
              if getattr(args, name) is not None}
    refused = _options_not_taken(controller, params)
    if refused is not None:
        raise refused
    keypoint_map = args.keypoint_map
    if getattr(args, "urdf_dir", None) is not None:
        if keypoint_map is None or Path(keypoint_map).suffix.lower() not in (".yml", ".yaml"):
            raise InvalidParameter("--urdf-dir is where a dex-retargeting config's urdf_path "
                                   "starts: give the config with --keypoint-map CONFIG.yml.")
        from ..config import keypoint_map_to_dict
        from ..models import KeypointMap

        # The map as data, its URDF resolved: the run's settings rebuild it anywhere.
        keypoint_map = keypoint_map_to_dict(KeypointMap.from_dex_retargeting(
            keypoint_map, urdf_dir=args.urdf_dir))
    changes = {key: value for key, value in (
        ("model", args.model), ("keypoint_map", keypoint_map),
        ("controller", args.controller), ("alpha", args.alpha),
        ("control_rate", args.control_rate), ("hand", args.hand),
        ("strict", args.strict)) if value is not None}
    hpe_rate = args.hpe_rate if args.hpe_rate is not None else file_hpe_rate
    keypoint_filter = args.filter or base.keypoint_filter
    if keypoint_filter != "one-euro" and (args.min_cutoff is not None or args.beta is not None):
        raise InvalidParameter("--min-cutoff and --beta set the 1-euro filter: add "
                               "--filter one-euro.")
    if keypoint_filter == "one-euro":
        if base.keypoint_filter == "one-euro" and base.filter_params:
            filter_params = dict(base.filter_params)
        else:
            from .evaluation import one_euro_params

            rate = hpe_rate or (1.0 / float(np.median(np.diff(hpe_t))) if len(hpe_t) > 1
                                else 30.0)
            filter_params = one_euro_params(rate, alpha=changes.get("alpha", base.alpha))
        for key, value in (("min_cutoff", args.min_cutoff), ("beta", args.beta)):
            if value is not None:
                filter_params[key] = value
        changes.update(keypoint_filter="one-euro", filter_params=filter_params)
    elif args.filter is not None:
        changes["keypoint_filter"] = args.filter
    return base.updated(params, **changes), hpe_rate


def format_skipped(settings: dict) -> str:
    """The line of a run's summary that counts the skipped readings by reason.

    Example:
        >>> format_skipped({"skipped_readings": {"non_finite": 3, "degenerate": 1,
        ...                                      "wrong_hand": 0}})
        '  skipped readings: 4 (non_finite 3, degenerate 1)'
    """
    counts = {k: v for k, v in settings.get("skipped_readings", {}).items() if v}
    if not counts:
        return "  skipped readings: none"
    return (f"  skipped readings: {sum(counts.values())} ("
            + ", ".join(f"{k} {v}" for k, v in counts.items()) + ")")


def _options_not_taken(controller: str, params: dict) -> InvalidParameter | None:
    """An error naming the flags ``controller`` takes no parameter for, if there are any.

    The controller's configuration class decides (as
    :func:`qpretarget.control.make_controller` does); None when it takes them all, or when
    the controller is unknown (the configuration says so).
    """
    from ..control import CONTROLLERS
    from ..control.base import controller_parameters

    try:
        accepted = controller_parameters(controller)
    except UnknownController:
        return None
    if accepted is None:
        return None
    refused = [name for name in params if name not in accepted]
    if not refused:
        return None
    flags = ", ".join(_flag(name) for name in refused)
    others = sorted(name for name in CONTROLLERS
                    if (takes := controller_parameters(name)) is None
                    or all(option in takes for option in refused))
    one = len(refused) == 1
    where = ""
    if others:
        where = f" ({'it is an option' if one else 'they are options'} of {', '.join(others)})"
    return InvalidParameter(f"{flags}: the {controller} controller takes no such setting"
                            f"{where}. Leave {'it' if one else 'them'} out, or choose another "
                            "--controller.")


def _flag(parameter: str) -> str:
    """The command-line flag of a Python parameter (``keypoint_map`` -> ``--keypoint-map``)."""
    return PARAMETER_FLAGS.get(parameter, "--" + parameter.replace("_", "-"))


def error_message(error: QPRetargetError, parser: argparse.ArgumentParser | None = None) -> str:
    """The message of ``error`` for a user of the command line: an argument it names is
    named by its flag (``--fps``, not ``fps``), when the command has that flag.

    Example:
        >>> error = InvalidParameter("{option} must be in (0, 1], got 2.", parameter="alpha")
        >>> error_message(error)
        '--alpha must be in (0, 1], got 2.'
    """
    if error.parameter is None:
        return str(error)
    flag = _flag(error.parameter)
    if flag not in _all_flags(parser or build_parser()):
        return str(error)
    return error.message_for(flag)


def _all_flags(parser: argparse.ArgumentParser) -> set[str]:
    """Every option string of the parser and of its subcommands."""
    flags: set[str] = set()
    stack = [parser]
    while stack:
        current = stack.pop()
        for action in current._actions:
            flags.update(action.option_strings)
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
    return flags


#: The columns of the demo's side-by-side table: heading, unit, Summary field, format.
COMPARISON_COLUMNS = (
    ("all joints", "mm", "all_joints_mm", "{:.2f}"),
    ("fingertips", "mm", "fingertips_mm", "{:.2f}"),
    ("DIPs", "mm", "dips_mm", "{:.2f}"),
    ("lag", "s", "lag_s", "{:.2f}"),
    ("step median", "us", "step_median_us", "{:.0f}"),
    ("step p99", "us", "step_p99_us", "{:.0f}"),
    ("violations", "", "joint_limit_violations", "{:d}"),
)


def format_comparison(summaries) -> str:
    """A table of :class:`~qpretarget.metrics.Summary` rows side by side, one per controller.

    Example:
        >>> from types import SimpleNamespace
        >>> row = SimpleNamespace(controller="qp-weighted", all_joints_mm=2.0,
        ...                       fingertips_mm=0.5, dips_mm=3.0, lag_s=0.3,
        ...                       step_median_us=90.0, step_p99_us=180.0,
        ...                       joint_limit_violations=0)
        >>> print(format_comparison([row]))
        controller          all joints  fingertips  DIPs   lag  step median  step p99  violations
                                  [mm]        [mm]  [mm]   [s]         [us]      [us]
        qp-weighted               2.00        0.50  3.00  0.30           90       180           0
    """
    first = max([18] + [len(summary.controller) + 1 for summary in summaries])
    head, units = f"{'controller':{first}s}", f"{'':{first}s}"
    rows = [f"{summary.controller:{first}s}" for summary in summaries]
    for name, unit, key, style in COMPARISON_COLUMNS:
        width = max(len(name), 4) + 2
        head += f"{name:>{width}s}"
        units += f"{f'[{unit}]' if unit else '':>{width}s}"
        rows = [row + f"{style.format(getattr(summary, key)):>{width}s}"
                for row, summary in zip(rows, summaries, strict=True)]
    lines = [head, units, *rows]
    return "\n".join(line.rstrip() for line in lines)


def _demo(args: argparse.Namespace) -> int:
    from ..config import CLIKConfig
    from ..io import KeypointSequence, write_keypoints
    from ..metrics import format_summary
    from ..synth import sample_hpe, slow_trajectory
    from .plots import plot_finger_errors

    started = time.perf_counter()
    out = check_output_folder(args.out, "--out")
    trajectory = slow_trajectory(duration=args.duration, wrist_motion=True, seed=args.seed)
    rate = args.hpe_rate or 30.0
    hpe_t, frames = sample_hpe(trajectory, rate=rate, noise_std=args.noise, seed=args.seed)
    # The stream retargeted, as an input file: `qpretarget retarget` and the README's
    # example read it.
    input_path = write_keypoints(out / "input.npz", KeypointSequence(hpe_t, frames))
    args.hpe_rate = None  # the stream is sampled at that rate already
    preset = args.preset is not None
    # --preset sets the baseline: the run itself only when that is a CLIK run.
    config, _ = _run_config(args, hpe_t, preset=False)
    if preset and isinstance(config.controller_config, CLIKConfig):
        config, _ = _run_config(args, hpe_t)
    # The baseline beside a QP controller, or the default QP controller beside a CLIK one.
    if isinstance(config.controller_config, CLIKConfig):
        other = config.updated(controller="qp-weighted")
    elif preset:
        controller, clik = _preset_config(args, None)
        other = config.updated(controller=controller, controller_config=clik)
    else:
        other = config.updated(controller="clik-prioritized")
    from .. import batch  # the retarget command's run (looked up here, so tests can stub it)

    result, summary, wall = batch.run_timed(config, hpe_t, frames, None, progress=None)
    _, other_summary, other_wall = batch.run_timed(other, hpe_t, frames, None, progress=None)
    result.settings.update(demo_trajectory="slow", demo_hpe_rate=rate, demo_noise=args.noise,
                           demo_seed=args.seed)
    results_path = result.save(out / "results.npz")
    plot_path = plot_finger_errors(
        result, out / "finger_errors.png",
        title=f"slow trajectory, {config.controller}, HPE {rate:g} Hz")
    write_text_atomic(out / "summary.json", json.dumps(
        dict(summary.as_dict(), comparison=other_summary.as_dict()), indent=2) + "\n")
    print(f"qpretarget {__version__} demo: synthetic slow trajectory ({args.duration:g} s, "
          f"HPE {rate:g} Hz, noise {args.noise * 1e3:g} mm) on {config.model}")
    print(format_summary(summary) + _kernel_note())
    print(format_skipped(result.settings))
    if preset:
        for run_config, run_summary in ((config, summary), (other, other_summary)):
            if isinstance(run_config.controller_config, CLIKConfig):
                run_summary.controller = f"{run_summary.controller}:{args.preset}"
    rows = ([other_summary, summary] if other.controller == "clik-prioritized"
            else [summary, other_summary])
    print(f"\nside by side on the same stream (the paper's baseline first; {other.controller}"
          + (f" with --preset {args.preset}" if preset and other.controller.startswith("clik")
             else " with its defaults") + "):")
    print(format_comparison(rows))
    print(f"  wall time {wall:.1f} s ({config.controller}), {other_wall:.1f} s "
          f"({other.controller})")
    print(f"wrote {results_path}, {plot_path} and {out / 'summary.json'} (of "
          f"{config.controller}), and the input stream {input_path} (`qpretarget retarget "
          f"{input_path} -o OUT.npz` retargets it again)")
    print(_demo_video(result, out))
    print(f"demo done in {time.perf_counter() - started:.1f} s of wall time")
    return 0


def _retarget(args: argparse.Namespace) -> int:
    from ..batch import retarget_sequence
    from ..io import read_keypoints
    from ..metrics import format_summary
    from .plots import plot_finger_errors

    output = Path(args.output)
    if output.suffix != ".npz":
        # Before the run: numpy would write OUT.npz under another name than the one given.
        raise InvalidParameter(
            f"-o/--output {args.output}: the results file is an .npz archive; give a name "
            f"ending in .npz, in lower case (e.g. {output.with_suffix('.npz')}): numpy adds "
            ".npz to any other name.")
    _check_run_outputs(args)
    sequence = read_keypoints(args.input, fps=args.fps, trust_pickle=args.trust_pickle)
    config, hpe_rate = _run_config(args, sequence.t)
    # The run of one input of `qpretarget batch` too (qpretarget.batch); the results file
    # is written whole or not at all.
    with naming_the_flag("-o/--output"):
        result, summary, wall = retarget_sequence(sequence, output, config, hpe_rate,
                                                  source=str(args.input),
                                                  progress=None if not args.quiet else False)
    path = output
    # The other outputs before any line is printed: a closed pipe (`| head`) stops the
    # printing, not the writing.
    if args.plot:
        with naming_the_flag("--plot"):
            plot_finger_errors(result, args.plot)
    if args.json:
        with naming_the_flag("--json"):
            write_text_atomic(args.json, json.dumps(
                dict(summary.as_dict(), skipped_readings=result.settings["skipped_readings"]),
                indent=2) + "\n")
    print(format_summary(summary) + _kernel_note())
    print(format_skipped(result.settings))
    print(f"  wall time {wall:.1f} s for {len(sequence.t)} frames")
    print(f"wrote {path}")
    for written in (args.plot, args.json):
        if written:
            print(f"wrote {written}")
    _refuse_mostly_failed(summary, result.settings, config)
    return 0


def _check_run_outputs(args: argparse.Namespace) -> None:
    """``retarget``'s outputs, before the run: each writable, none an input, no two one."""
    from .outputs import check_outputs
    from .plots import plot_format

    if args.plot:
        plot_format(args.plot, "--plot")
    check_outputs({"-o/--output": args.output, "--json": args.json, "--plot": args.plot},
                  inputs={"INPUT": args.input, "--config": args.config,
                          "--keypoint-map": args.keypoint_map})


def _refuse_mostly_failed(summary, settings: dict, config) -> None:
    """Exit non-zero (after the outputs are written) when most QP solves of the run failed:
    the robot then held still at each, and rc 0 would pass a frozen run for a result."""
    steps = int(settings.get("controller_stats", {}).get("steps", 0))
    solves = steps * int(getattr(config.controller_config, "iterations", 1) or 1)
    failed = summary.failed_solves or 0
    if solves and failed > solves / 2:
        raise InvalidParameter(
            f"{failed} of {solves} QP solves failed, so the robot held still at most steps "
            "and the results written are not a retargeting. Check --solver and the "
            "solver_options of --config, or try another --controller.")


def _bench_step(args: argparse.Namespace) -> int:
    from .bench import bench_step, format_rows, versions, write_json
    from .bench_defaults import DEFAULT_ITERATIONS

    stream_only = [flag for flag, given in (
        ("--controller", args.controller), ("--frames", args.frames is not None),
        ("--iterations", args.iterations != DEFAULT_ITERATIONS), ("--no-peers", args.no_peers),
        ("--out", args.out), ("--point-frame", args.point_frame != "hand"),
        ("--preset", getattr(args, "preset", None) is not None),
        ("--dex-config", getattr(args, "dex_config", None)),
        ("--dex-urdf-dir", getattr(args, "dex_urdf_dir", None))) if given]
    if stream_only:
        raise InvalidParameter(f"{', '.join(stream_only)}: options of `qpretarget bench "
                               "stream`, not of `bench step`.")
    check_outputs({"--json": args.json})
    models = [args.model] if isinstance(args.model, str) else args.model
    models = models or _default_bench_models()
    steps, warmup = (300, 50) if args.quick else (args.steps, args.warmup)
    print(f"qpretarget bench step: {steps} measured steps after {warmup} warm-up steps, "
          "one QP iteration per step; ratio = median (p99) over mink.solve_ik's in the "
          "same run")
    print("versions: " + ", ".join(f"{k} {v}" for k, v in versions().items()))
    rows = bench_step(models, solvers=args.solver or None, steps=steps, warmup=warmup)
    print(format_rows(rows))
    if args.json:
        print(f"wrote {write_json(rows, args.json)}")
    return 0


def _bench_robust(args: argparse.Namespace) -> int:
    from .bench import write_json
    from .bench_defaults import DEFAULT_ITERATIONS
    from .bench_robust import (
        DEFAULT_FRAMES,
        DEFAULT_MODEL,
        QUICK_FRAMES,
        bench_robust,
        bench_soak,
        faults,
        format_report,
        format_soak,
        plan_cells,
    )

    stream_only = [flag for flag, given in (
        ("--iterations", args.iterations != DEFAULT_ITERATIONS), ("--no-peers", args.no_peers),
        ("--out", args.out), ("--point-frame", args.point_frame != "hand"),
        ("--dex-config", getattr(args, "dex_config", None)),
        ("--dex-urdf-dir", getattr(args, "dex_urdf_dir", None))) if given]
    if stream_only:
        raise InvalidParameter(f"{', '.join(stream_only)}: options of `qpretarget bench "
                               "stream`, not of `bench robust`.")
    check_outputs({"--json": args.json})
    if args.interrupts is not None:
        return _bench_interrupts(args)
    model = args.model or DEFAULT_MODEL
    started = time.perf_counter()
    if args.files is not None:
        return _bench_files(args)
    if args.soak is not None:
        fuzz_only = [flag for flag, given in (("--frames", args.frames is not None),
                                              ("--quick", args.quick)) if given]
        if fuzz_only:
            raise InvalidParameter(f"{', '.join(fuzz_only)}: options of the fuzz run; a "
                                   "--soak run takes --soak STEPS and --window.")
        cells = plan_cells(args.controller or ["qp-weighted"], args.solver or ["daqp"])
        print(f"qpretarget bench robust --soak {args.soak}: model {model}, fuzzed readings "
              f"(seed {args.seed}), update then step each; RSS and step times every "
              f"{args.window} steps")
        reports = []
        for controller, solver in cells:
            print(f"\n{controller} / {solver or '-'}:")
            report = bench_soak(model, controller, solver, steps=args.soak,
                                window=args.window, seed=args.seed, progress=None)
            print(format_soak(report), end="")
            reports.append(report)
        found = [f"{r['controller']}/{r['solver'] or '-'}: {fault}" for r in reports
                 for fault in faults(r)]
        if args.json:
            print(f"wrote {write_json({'soak': reports}, args.json)}")
    else:
        frames = args.frames if args.frames is not None else (
            QUICK_FRAMES if args.quick else DEFAULT_FRAMES)
        trials = 1 if args.quick else None
        print(f"qpretarget bench robust: model {model}, {frames} fuzzed readings per "
              f"controller x solver (seed {args.seed}), update(frame) then step() each")
        report = bench_robust(model, controllers=args.controller, solvers=args.solver,
                              frames=frames, seed=args.seed, progress=None,
                              **({"timestamp_frames": 10, "timestamp_trials": trials}
                                 if trials else {}))
        print("fuzz mix: " + ", ".join(f"{name} {weight * 100:g} %" for name, weight
                                       in report["fuzz_weights"].items()))
        print("versions: " + ", ".join(f"{k} {v}" for k, v in report["versions"].items()))
        print()
        print(format_report(report), end="")
        found = faults(report)
        if args.json:
            print(f"wrote {write_json(report, args.json)}")
    print(f"wall time {time.perf_counter() - started:.1f} s")
    if args.check and found:
        print("--check: " + "; ".join(found), file=sys.stderr)
        return 1
    return 0


def _bench_interrupts(args: argparse.Namespace) -> int:
    """``bench robust --interrupts N``: exit 1 on any fault, whatever ``--check`` says."""
    from .bench import write_json
    from .fuzz_interrupts import format_interrupts, interrupt_faults, interrupt_runs

    print(f"qpretarget bench robust --interrupts {args.interrupts}: `qpretarget retarget` "
          f"over an existing OUT.npz and --json, sent SIGINT or SIGTERM at random moments "
          f"(seed {args.seed})", flush=True)
    report = interrupt_runs(args.interrupts, seed=args.seed, progress=not args.quiet_runs)
    print(format_interrupts(report), end="")
    print(f"wall time {report['wall_s']:.1f} s")
    if args.json:
        print(f"wrote {write_json(report, args.json)}")
    return 1 if interrupt_faults(report) else 0


def _bench_files(args: argparse.Namespace) -> int:
    """``bench robust --files N``: the file fuzzing of :mod:`qpretarget.apps.fuzz_files`."""
    from .bench import write_json
    from .fuzz_files import files_faults, format_files_report, fuzz_files

    others = [flag for flag, given in (
        ("--soak", args.soak is not None), ("--frames", args.frames is not None),
        ("--controller", args.controller), ("--solver", args.solver)) if given]
    if others:
        raise InvalidParameter(f"{', '.join(others)}: options of the reading fuzz and soak "
                               "runs; a --files run takes --files N, --seed and --json.")
    print(f"qpretarget bench robust --files {args.files}: seeded broken input files (seed "
          f"{args.seed}) through `qpretarget retarget`, in this process")
    report = fuzz_files(args.files, seed=args.seed, progress=None)
    print(format_files_report(report))
    if args.json:
        print(f"wrote {write_json(report, args.json)}")
    found = files_faults(report)
    print(f"wall time {report['wall_s']:.1f} s")
    if found:
        print("--files: " + "; ".join(found), file=sys.stderr)
        return 1
    return 0


def _eval_paper(args: argparse.Namespace) -> int:
    from .evaluation import (
        EvalConfig,
        format_lag_table,
        format_preset_comparison,
        format_table_one,
        format_table_two,
        run_paper_evaluation,
    )

    check_output_folder(args.out, "--out")
    overrides = {"model": args.model}
    if args.seeds is not None:
        overrides["seeds"] = args.seeds
    if args.landmarks != "none":
        landmarks = args.landmarks or shared_file(LANDMARKS)
        overrides["landmarks"] = str(landmarks) if landmarks else None
    config = EvalConfig.quick(**overrides) if args.quick else EvalConfig(**overrides)
    no_landmarks = ("none (--landmarks none)" if args.landmarks == "none"
                    else "none (not in the shared folder, $QPRETARGET_SHARED or ../shared; "
                    "pass --landmarks FILE)")
    print(f"qpretarget eval paper{' --quick' if args.quick else ''}: model {config.model}, "
          f"{config.seeds} seed(s), {config.duration:g} s trajectories, real landmarks: "
          f"{config.landmarks or no_landmarks}")
    results = run_paper_evaluation(config, args.out, progress=None if not args.quiet else False)
    print("\nTable I, mean error over all finger points [mm] (true motion):")
    print(format_table_one(results["table_i"]))
    print("\nTable II, slow trajectory:")
    print(format_table_two(results["table_ii"]))
    print("\nLag and jitter:")
    print(format_lag_table(results["lag"]))
    print("\nThe CLIK baseline as the authors ran it (clik-prioritized:paper, --preset paper) "
          "and ours, against the paper:")
    print(format_preset_comparison(results["preset"]))
    if results["real"]:
        print(f"\nReal landmarks ({results['real']['file']}), all finger points [mm]:")
        print(format_table_one(results["real"]["table_i"], paper=False))
        print(format_table_two(results["real"]["table_ii"], paper=False))
    print("\nGoals:")
    for goal in results["goals"]:
        print(f"  {'met' if goal['met'] else 'NOT met'}: {goal['goal']}. {goal['evidence']}")
    print(f"self-check: {'; '.join(results['problems']) or 'ok'}")
    print(f"wall time {results['timing']['total_s']:.0f} s; wrote {Path(args.out) / 'report.md'}"
          f" and {Path(args.out) / 'results.json'}")
    return 1 if results["problems"] else 0


def _bench_stream(args: argparse.Namespace) -> int:
    from .bench import write_json
    from .bench_stream import (
        QUICK_FRAMES,
        bench_stream,
        format_report,
        record_stream,
        write_outputs,
    )

    started = time.perf_counter()
    check_outputs({"--json": args.json})
    if args.out:
        check_output_folder(args.out, "--out")
    # --frames wins over --quick; 0 is a bad value, not "unset".
    frames = args.frames if args.frames is not None else (QUICK_FRAMES if args.quick else None)
    configs = _dex_hand_configs(args)
    if configs:
        return _bench_dex_hands(args, configs, frames, started)
    stream = record_stream(args.model, frames=frames)
    report = bench_stream(stream, controllers=args.controller, solvers=args.solver,
                          iterations=args.iterations, peers=not args.no_peers,
                          point_frame=args.point_frame, preset=args.preset)
    if args.no_peers:
        report.notes.append("peers skipped: --no-peers")
    report.wall_s = time.perf_counter() - started
    text = format_report(report)
    print(text, end="")
    if args.json:
        print(f"wrote {write_json(report.as_dict(), args.json)}")
    if args.out:
        written = write_outputs(report, args.out)
        print("wrote " + ", ".join(str(path) for path in written))
    print(f"wall time {time.perf_counter() - started:.1f} s (recording the stream, "
          f"{len(report.rows)} rows, peers and writing)")
    return 0


def _add_stream_options(parser: argparse.ArgumentParser, subcommand: bool = False) -> None:
    """The stream benchmark's options, on ``bench`` and again on ``bench stream``.

    On the subcommand they default to nothing (``SUPPRESS``), so that an option given
    before the word ``stream`` is not overwritten by the subcommand's default.
    """
    from .bench_defaults import DEFAULT_ITERATIONS, QUICK_FRAMES

    def default(value):
        return argparse.SUPPRESS if subcommand else value

    parser.add_argument("--model", default=default(None),
                        help="built-in model name or MJCF path (default: the real Shadow Hand "
                        "of $QPRETARGET_SHARED or ../shared, else shadow_hand on a synthetic "
                        "stream); with an arm (shadow_ur10) the palm targets drive it. A "
                        "dex-retargeting position config (.yml), or a URDF/MJCF whose config "
                        "is found (--dex-config, or the config in ../shared/peers/"
                        "dex_retargeting_configs naming its file), runs the per-hand "
                        "comparison with dex-retargeting instead")
    parser.add_argument("--solver", action="append", default=default(None),
                        help="QP solver (repeatable; default: the installed ones of daqp, "
                        "osqp, proxqp, quadprog)")
    parser.add_argument("--controller", action="append", default=default(None),
                        help="controller (repeatable; default: every registered one)")
    parser.add_argument("--iterations", type=int,
                        default=default(_DefaultIterations(DEFAULT_ITERATIONS)),
                        help="control steps per HPE frame (dt = 1 / (rate * iterations)) "
                        f"(default: {DEFAULT_ITERATIONS}; 1 in the per-hand comparison)")
    parser.add_argument("--frames", type=int, default=default(None),
                        help="use only the first N frames of the stream (default: all)")
    parser.add_argument("--quick", action="store_true", default=default(False),
                        help=f"the first {QUICK_FRAMES} frames (for CI)")
    parser.add_argument("--no-peers", action="store_true", default=default(False),
                        help="do not run the peers")
    parser.add_argument("--point-frame", choices=["hand", "world"], default=default("hand"),
                        help="the QP controllers' point frame (world: on a hand without an "
                        "arm, the wrist helps the fingertips) (default: hand)")
    parser.add_argument("--preset", choices=["paper"], default=default(None),
                        help="run the CLIK rows with this preset (CLIKConfig.paper(): the "
                        "authors' settings) at its own control rate (default: none)")
    parser.add_argument("--json", default=default(None),
                        help="write the report as JSON (default: none)")
    parser.add_argument("--out", default=default(None),
                        help="folder for bench.md, bench.json and bench.png (the per-hand "
                        "comparison: bench.md and bench.json) (default: none)")
    parser.add_argument("--dex-config", action="append", default=default(None),
                        metavar="FILE.yml",
                        help="compare on this dex-retargeting position config's hand "
                        "(repeatable: one hand after the other; with --model, one config "
                        "for that model) (default: none)")
    parser.add_argument("--dex-urdf-dir", default=default(None), metavar="DIR",
                        help="the folder the configs' urdf_path is relative to (default: the "
                        "config's folder, else the dex_urdf/robots/hands beside it or in "
                        "the shared folder)")


class _DefaultIterations(int):
    """The default of ``--iterations``, told apart from the same number given: the
    per-hand comparison takes one step per frame unless ``--iterations`` is given."""


def _dex_hand_configs(args: argparse.Namespace) -> list[Path]:
    """The dex-retargeting configs of a per-hand comparison (none: the stream benchmark)."""
    from .peers.dex_hands import find_dex_config

    given = list(getattr(args, "dex_config", None) or [])
    if len(given) > 1:
        if args.model is not None:
            raise InvalidParameter("--model goes with one --dex-config; give one, or leave "
                                   "--model out to compare on each config's own URDF.")
        return [p for p in (find_dex_config(None, config) for config in given) if p]
    found = find_dex_config(args.model, given[0] if given else None)
    return [found] if found is not None else []


def _bench_dex_hands(args: argparse.Namespace, configs: list[Path], frames: int | None,
                     started: float) -> int:
    """``qpretarget bench --model CONFIG.yml``: ours and dex-retargeting on each hand."""
    from .bench import write_json
    from .peers.dex_hands import bench_dex_hands, document, format_hand_report, summary_table

    refused = [flag for flag, given in (("--point-frame", args.point_frame != "hand"),
                                        ("--preset", args.preset is not None)) if given]
    if refused:
        raise InvalidParameter(f"{', '.join(refused)}: options of the stream benchmark, not "
                               "of the per-hand comparison (a floating hand's targets are "
                               "in its wrist frame).")
    model = args.model if args.model and Path(args.model).suffix.lower() in (
        ".urdf", ".xml") else None
    steps = 1 if isinstance(args.iterations, _DefaultIterations) else args.iterations
    print(f"qpretarget bench (per hand, against dex-retargeting's position retargeting): "
          f"{len(configs)} hand(s), {steps} control step(s) per frame for "
          f"{', '.join(args.controller or ['qp-weighted'])}, and a Retargeter at its "
          "defaults; same input (the wrist-frame targets), no filter")
    reports = bench_dex_hands(configs, model, frames, urdf_dir=args.dex_urdf_dir,
                              controllers=args.controller, solvers=args.solver,
                              steps_per_frame=steps, peer=not args.no_peers)
    parts = [format_hand_report(report) for report in reports]
    parts.append("summary (ours: the first controller row):\n\n" + summary_table(reports) + "\n")
    text = "\n".join(parts)
    print(text, end="")
    if args.no_peers:
        print("note: peer skipped: --no-peers")
    wall = time.perf_counter() - started
    if args.json:
        print(f"wrote {write_json(document(reports, wall), args.json)}")
    if args.out:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        write_text_atomic(out / "bench.md", text)
        written = [out / "bench.md", write_json(document(reports, wall), out / "bench.json")]
        print("wrote " + ", ".join(str(path) for path in written))
    print(f"wall time {time.perf_counter() - started:.1f} s")
    return 0


def _default_bench_models() -> list[str]:
    """The built-in hand-arm, and the real Shadow Hand when the shared folder is there: its
    dex-urdf URDF (the file PlaCo and dex-retargeting load, so `bench step` times PlaCo
    beside us on it), else the Menagerie MJCF, else the built-in hand."""
    hand = shared_file(DEX_URDF_SHADOW_HAND) or shared_file(MENAGERIE_HAND)
    return [str(hand) if hand else "shadow_hand", "shadow_ur10"]


#: The demo's video of the robot: about this long [s], at this rate [Hz] and size [px]; a
#: longer run is shown faster (20 s at 5x speed, 60 frames, about 3 s of rendering).
DEMO_VIDEO_SECONDS, DEMO_VIDEO_FPS, DEMO_VIDEO_SIZE = 4.0, 15.0, (320, 240)

_positive_factor = _number(float, 0.0, False, "")


def _demo_video(result, out: Path) -> str:
    """Write the demo's video of the robot into ``out``; the line that says so (or why
    there is none: the demo goes on without it)."""
    from ..exceptions import RenderingUnavailable
    from .render import render_result

    duration = float(result.t[-1] - result.t[0]) if len(result.t) else 0.0
    speed = max(1.0, duration / DEMO_VIDEO_SECONDS)
    try:
        report = render_result(result, out / "robot.mp4", width=DEMO_VIDEO_SIZE[0],
                               height=DEMO_VIDEO_SIZE[1], fps=DEMO_VIDEO_FPS, speed=speed)
    except RenderingUnavailable as error:
        return f"no video of the robot: {error}"
    return (f"wrote {report.video}: the robot, and the human hand beside it, at {speed:g}x "
            f"speed ({report.frames} frames at {DEMO_VIDEO_FPS:g} fps, a "
            f"{report.frames / DEMO_VIDEO_FPS:.1f} s video, rendered in {report.wall_s:.1f} s "
            f"of wall time; `qpretarget view {out / 'results.npz'}` replays the run in "
            "MuJoCo's viewer)")


def _render(args: argparse.Namespace) -> int:
    from .render import render_file

    if args.output is None and args.frames is None:
        raise InvalidParameter("Nothing to write: give -o video.mp4, or --frames DIR for PNG "
                               "frames.")
    _check_render_outputs(args)
    report = render_file(args.input, args.output, frames_dir=args.frames, width=args.width,
                         height=args.height, fps=args.fps, camera=args.camera,
                         speed=args.speed, keypoints=not args.no_keypoints,
                         progress=None if not args.quiet else False)
    written = [str(report.video)] if report.video is not None else []
    if report.frame_paths:
        written.append(f"{len(report.frame_paths)} PNG frames into {args.frames}")
    print(f"wrote {' and '.join(written)}: {report.frames} frames of {args.width}x"
          f"{args.height}, {report.render_s_per_frame * 1e3:.0f} ms of rendering per frame, "
          f"{report.wall_s:.1f} s in all")
    return 0


def _check_render_outputs(args: argparse.Namespace) -> None:
    """``render``'s outputs and image size, before the file is read."""
    from .outputs import check_output_folder, check_outputs
    from .render import VIDEO_SUFFIXES, check_image_size

    check_image_size(args.width, args.height)
    if args.output is not None and Path(args.output).suffix.lower() not in VIDEO_SUFFIXES:
        raise InvalidParameter(f"-o/--output {args.output}: a video is written as "
                               f"{', '.join(VIDEO_SUFFIXES)} (H.264); or give --frames DIR "
                               "for PNG frames.")
    check_outputs({"-o/--output": args.output}, inputs={"INPUT": args.input})
    if args.frames is not None:
        check_output_folder(args.frames, "--frames")


def _view(args: argparse.Namespace) -> int:
    from .view import view_file

    replay = view_file(args.input, speed=args.speed, loop=args.loop,
                       keypoints=not args.no_keypoints, camera=args.camera)
    print(f"replayed {args.input}: {replay.ticks} frames shown in {replay.wall_s:.1f} s")
    return 0


def _add_playback_options(parser: argparse.ArgumentParser) -> None:
    """The options ``render`` and ``view`` share: the file, the camera, the speed."""
    parser.add_argument("input", help="a results file (qpretarget retarget -o OUT.npz) or a "
                        "simulation trial (qpretarget sim grasp: DIR/trials/*.npz)")
    parser.add_argument("--camera", default="auto",
                        help="auto (fixed, framing the whole motion and the human hand), "
                        "track (follows the hand), AZIMUTH,ELEVATION in degrees (framed "
                        "from there), or the name of a camera of the model")
    parser.add_argument("--speed", type=_positive_factor, default=1.0,
                        help="seconds of motion per second of playback")
    parser.add_argument("--no-keypoints", action="store_true",
                        help="draw neither the human hand beside the robot nor the targets "
                        "on it")


def _models(args: argparse.Namespace) -> int:
    from ..models import BUILTIN_MAPS, BUILTIN_MODELS, assets_dir, load_model

    for name in BUILTIN_MODELS:
        robot = load_model(name)
        print(f"{name:14s} {robot.nq:3d} joints  hand frame {robot.hand_body!r}  "
              f"{assets_dir() / BUILTIN_MODELS[name]}")
    for name in BUILTIN_MAPS:
        print(f"map {name}")
    return 0


def _controllers(args: argparse.Namespace) -> int:
    from ..control import CONTROLLERS

    for name, cls in sorted(CONTROLLERS.items()):
        doc = (cls.__doc__ or "").strip().splitlines()
        print(f"{name:18s} {_plain_text(doc[0]) if doc else ''}")
    return 0


def _plain_text(rst: str) -> str:
    """A docstring line for a terminal: the reStructuredText markup of literals and roles
    dropped (``mink.solve_ik`` and :class:`~qpretarget.config.QPConfig` read as
    mink.solve_ik and QPConfig).

    Example:
        >>> _plain_text("Plain ``mink.solve_ik``, see :class:`~qpretarget.config.QPConfig`.")
        'Plain mink.solve_ik, see QPConfig.'
    """
    text = re.sub(r":[a-z]+:`~[\w.]*?\.?(\w+)`", r"\1", rst)
    text = re.sub(r":[a-z]+:`([^`]+)`", r"\1", text)
    return text.replace("``", "")


def _sim_grasp(args: argparse.Namespace) -> int:
    from .grasp_experiment import DEFAULT_CONTROLLERS, MOUNTED_KP_SCALE, run_grasp_experiment

    started = time.perf_counter()
    check_output_folder(args.out, "--out")
    if args.video is not None:
        from .render import VIDEO_SUFFIXES

        if Path(args.video).suffix.lower() not in VIDEO_SUFFIXES:
            raise InvalidParameter(f"--video {args.video}: a video is written as "
                                   f"{', '.join(VIDEO_SUFFIXES)} (H.264).")
        check_outputs({"--video": args.video})
    results = run_grasp_experiment(
        args.out, trials=args.trials,
        controllers=tuple(args.controller) if args.controller else DEFAULT_CONTROLLERS,
        scene=args.scene,
        assist=args.assist, hpe_rate=args.hpe_rate, seed=args.seed, quick=args.quick,
        progress=not args.quiet, generate=args.objects,
        filter_rate=None if args.filter_per_reading else 30.0, model=args.model,
        keypoint_map=args.keypoint_map,
        kp_scale=MOUNTED_KP_SCALE if args.kp_scale is None else args.kp_scale)
    out = Path(args.out)
    print((out / "report.md").read_text(encoding="utf-8"))
    generated = (f", the generated scene {out / 'scene.xml'}" if args.objects is not None
                 else "")
    print(f"wrote {out / 'results.json'}, {out / 'report.md'}{generated} and "
          f"{len(results['trials'])} trial files in {out / 'trials'} "
          f"({time.perf_counter() - started:.1f} s)")
    if args.video:
        try:
            from .render import render_trial
        except ImportError as error:
            print(f"qpretarget: --video is unavailable: the renderer cannot be imported "
                  f"({error}); render a trial later with `qpretarget render FILE -o "
                  "video.mp4`.", file=sys.stderr)
            return 1
        entries = results["trials"]
        chosen = next((e for e in entries if e["success"]), entries[0])
        render_trial(out / chosen["file"], args.video)
        print(f"wrote {args.video} ({chosen['file']}, "
              f"{'a success' if chosen['success'] else 'a failure'})")
    return 0


def _sim_objects(args: argparse.Namespace) -> int:
    from ..atomic_files import write_text_atomic
    from ..sim.objects import generate_objects, generated_scene_xml

    if Path(args.out).suffix.lower() != ".xml":
        raise InvalidParameter(f"--out {args.out}: a scene file ends in .xml.")
    check_outputs({"--out": args.out}, {"--scene": args.scene})
    objects = generate_objects(args.objects, seed=args.seed, base=args.scene)
    write_text_atomic(Path(args.out), generated_scene_xml(objects, args.scene))
    for obj in objects:
        print(f"{obj.name:14s} {obj.material:15s} {obj.mass * 1000:5.0f} g  "
              f"{' x '.join(f'{e * 1000:3.0f}' for e in obj.extents)} mm  {obj.pose:8s} "
              f"at ({obj.position[0]:.3f}, {obj.position[1]:.3f}) m")
    print(f"wrote {args.out} ({len(objects)} objects; run it with "
          f"`qpretarget sim grasp --scene {args.out} --out DIR`)")
    return 0


def _sim_loop(args: argparse.Namespace) -> int:
    from .grasp_experiment import measure_loop

    check_outputs({"--json": args.json})
    rows = []
    mode = ("as fast as possible" if args.fast else "paced, spinning" if args.spin
            else "paced")
    for physics in args.physics_rate:
        for control in args.control_rate:
            stats = measure_loop(args.scene, physics_rate=physics, control_rate=control,
                                 duration=args.duration, controller=args.controller,
                                 realtime=not args.fast, assist=args.assist == "on",
                                 spin=args.spin)
            rows.append(stats.as_dict())
            row = rows[-1]
            print(f"physics {physics:6.0f} Hz  control {control:5.0f} Hz  "
                  f"controller p50 {row['controller_p50_us']:7.0f} us  "
                  f"p99 {row['controller_p99_us']:7.0f} us  cycle p99 "
                  f"{row['cycle_p99_us']:7.0f} us  misses/1e4 {row['misses_per_10k']:7.1f}  "
                  f"RTF {row['real_time_factor']:5.2f}  ({row['cycles']} cycles, "
                  f"{mode})", flush=True)
    if args.json:
        write_text_atomic(args.json, json.dumps(rows, indent=2) + "\n")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``qpretarget`` command."""
    parser = argparse.ArgumentParser(
        prog="qpretarget",
        description="Retarget human hand keypoints to a robot hand on an arm.")
    parser.add_argument("--version", action="version", version=f"qpretarget {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", formatter_class=_HelpFormatter,
                          help="retarget a built-in synthetic trajectory with a QP controller "
                          "and the paper's baseline, side by side, plot it and film it")
    _add_run_options(demo, demo=True)
    demo.add_argument("--out", default="qpretarget-demo", help="output folder")
    demo.add_argument("--duration", type=_positive_seconds, default=20.0,
                      help="trajectory length [s]")
    demo.add_argument("--noise", type=_non_negative_metres, default=0.002,
                      help="HPE noise std [m]")
    demo.add_argument("--seed", type=int, default=0,
                      help="random seed of the trajectory and of the noise")
    demo.set_defaults(func=_demo)

    retarget = sub.add_parser("retarget", formatter_class=_HelpFormatter,
                              help="retarget a keypoint file")
    retarget.add_argument("input", help=".npz (keypoints + t or fps), MediaPipe landmarks "
                          ".npz, or a pickled list of (21, 3) arrays (needs --fps)")
    retarget.add_argument("-o", "--output", required=True, help="results file OUT.npz")
    _add_run_options(retarget)
    retarget.add_argument("--fps", type=_positive_rate, default=None,
                          help="frame rate of the input when the file does not carry it "
                          "(default: the file's own)")
    retarget.add_argument("--plot", default=None,
                          help="also write the error plot (PNG) (default: none)")
    retarget.add_argument("--json", default=None,
                          help="also write the summary (JSON) (default: none)")
    retarget.add_argument("--quiet", action="store_true", help="no progress bar")
    retarget.add_argument("--trust-pickle", action="store_true",
                          help="load a .pkl input with the full unpickler, which runs any "
                          "code the file holds: only for a file you trust (default: build "
                          "numpy arrays, lists, dicts and numbers only, refuse the rest)")
    retarget.set_defaults(func=_retarget)

    from .batch import add_batch_parser, add_bench_batch_parser

    add_batch_parser(sub, _add_run_options, _HelpFormatter)
    from .live import add_video_parsers

    add_video_parsers(sub, _add_run_options, _HelpFormatter)

    bench = sub.add_parser(
        "bench", help="benchmarks (median and tails, ratios to mink); without a subcommand: "
        "the stream benchmark")
    _add_stream_options(bench)
    bench.set_defaults(func=_bench_stream)
    bench_sub = bench.add_subparsers(dest="bench_command", required=False)
    stream = bench_sub.add_parser(
        "stream", help="every controller x solver on one recorded target stream, with peers "
        "(the default of `qpretarget bench`)")
    _add_stream_options(stream, subcommand=True)
    stream.set_defaults(func=_bench_stream)
    step = bench_sub.add_parser("step", help="time one control step per model, controller "
                                "and solver against mink.solve_ik")
    # The options `bench` has too default to nothing here, so that one given before the
    # word `step` counts (see _add_stream_options).
    step.add_argument("--model", action="append", default=argparse.SUPPRESS,
                      help="model name, MJCF or URDF path (repeatable; default: the real "
                      "Shadow Hand from $QPRETARGET_SHARED or ../shared when present, its "
                      "dex-urdf URDF (with a PlaCo row when placo is installed) else the "
                      "Menagerie MJCF, and shadow_ur10)")
    step.add_argument("--solver", action="append", default=argparse.SUPPRESS,
                      help="solver (repeatable; default: every installed one)")
    step.add_argument("--steps", type=int, default=2000, help="measured steps per row")
    step.add_argument("--warmup", type=int, default=200, help="unmeasured steps first")
    step.add_argument("--quick", action="store_true", default=argparse.SUPPRESS,
                      help="300 steps (for CI)")
    step.add_argument("--json", default=argparse.SUPPRESS,
                      help="write the rows as JSON (default: none)")
    step.set_defaults(func=_bench_step)
    # The numbers of bench_robust's DEFAULT_FRAMES, QUICK_FRAMES and SOAK_WINDOW, written
    # out so that building the parser loads no benchmark code (a test checks they agree).
    robust_frames, robust_quick_frames, robust_window = 100_000, 200, 50_000
    robust = bench_sub.add_parser(
        "robust", help="seeded bad readings and time stamps through every controller x "
        "solver (exceptions by type, non-finite q, limit violations, step times), or a "
        "soak (RSS and p99 per window)")
    # As for `step`: the options `bench` has too default to nothing here.
    robust.add_argument("--model", default=argparse.SUPPRESS,
                        help="built-in model name or MJCF path (default: shadow_ur10)")
    robust.add_argument("--controller", action="append", default=argparse.SUPPRESS,
                        help="controller (repeatable; default: every registered one; "
                        "qp-weighted with --soak)")
    robust.add_argument("--solver", action="append", default=argparse.SUPPRESS,
                        help="QP solver of the controllers that take one (repeatable; "
                        "default: every installed one; daqp with --soak)")
    robust.add_argument("--frames", type=_positive_int, default=argparse.SUPPRESS,
                        help=f"fuzzed readings per controller x solver (default: "
                        f"{robust_frames})")
    robust.add_argument("--quick", action="store_true", default=argparse.SUPPRESS,
                        help=f"{robust_quick_frames} readings per cell and one trial of each "
                        "time-stamp case (for CI)")
    robust.add_argument("--seed", type=int, default=0,
                        help="seed of the clean stream and of the fuzz")
    robust.add_argument("--soak", type=_positive_int, default=None, metavar="STEPS",
                        help="instead: soak each controller x solver for STEPS steps, "
                        "reporting RSS and step times every --window steps (default: no "
                        "soak)")
    robust.add_argument("--window", type=_positive_int, default=robust_window,
                        help="steps per soak window")
    robust.add_argument("--files", type=_positive_int, default=None, metavar="N",
                        help="instead: N seeded broken and hostile input files (truncated, "
                        "bit-flipped, lying headers, zip bombs, crafted pickles, deep JSON) "
                        "through `qpretarget retarget`, counting refusals, runs and "
                        "tracebacks, with the peak memory; exit 1 on any traceback "
                        "(default: no file fuzzing)")
    robust.add_argument("--check", action="store_true",
                        help="exit 1 when a cell is not built or has an exception out of "
                        "update/step, a non-finite output or a limit violation, or a "
                        "time-stamp case raises an error that is not qpretarget's own")
    robust.add_argument("--json", default=argparse.SUPPRESS,
                        help="write the report as JSON (default: none)")
    robust.add_argument("--interrupts", type=_positive_int, default=None, metavar="N",
                        help="instead: run `qpretarget retarget` N times over existing "
                        "outputs, each sent SIGINT or SIGTERM at a random moment (--seed), "
                        "and check that each output is the old one or a complete new one, "
                        "with no traceback and no file left behind; exit 1 on any fault "
                        "(default: no interrupts)")
    robust.add_argument("--quiet-runs", action="store_true",
                        help="with --interrupts: no line per run on stderr")
    robust.set_defaults(func=_bench_robust)
    add_bench_batch_parser(bench_sub)

    evaluate = sub.add_parser("eval", help="evaluations: the paper's experiments")
    eval_sub = evaluate.add_subparsers(dest="eval_command", required=True)
    paper = eval_sub.add_parser("paper", help="reproduce the paper's Tables I-II, Fig. 6-9 "
                                "and its lag, on synthetic and real data")
    paper.add_argument("--out", required=True, help="output folder (report.md, results.json, "
                       "figures)")
    paper.add_argument("--model", default="shadow_ur10", help="model name or MJCF path")
    paper.add_argument("--seeds", type=int, default=None, help="runs per configuration "
                       "(default 3; 1 with --quick)")
    paper.add_argument("--landmarks", default=None, help="real landmarks file (default: the "
                       "one in $QPRETARGET_SHARED or ../shared when present; 'none' to leave the "
                       "real tables out)")
    paper.add_argument("--quick", action="store_true", help="short trajectories, one seed "
                       "(for CI): the same tables, smaller")
    paper.add_argument("--quiet", action="store_true", help="no progress bar")
    paper.set_defaults(func=_eval_paper)

    render = sub.add_parser("render", help="render a results file or a simulation trial "
                            "offscreen: a video, or PNG frames, of the robot with the human "
                            "hand beside it")
    _add_playback_options(render)
    render.add_argument("-o", "--output", default=None,
                        help="the video, .mp4 (H.264) (default: none; give it or --frames)")
    render.add_argument("--frames", default=None, metavar="DIR",
                        help="write PNG frames into DIR, instead of the video or beside "
                        "it (default: none)")
    render.add_argument("--fps", type=_positive_rate, default=30.0,
                        help="frames per second of video [Hz]")
    render.add_argument("--width", type=_positive_int, default=320, help="image width [px]")
    render.add_argument("--height", type=_positive_int, default=240,
                        help="image height [px]")
    render.add_argument("--quiet", action="store_true", help="no progress bar")
    render.set_defaults(func=_render)

    view = sub.add_parser("view", help="replay a results file or a simulation trial in "
                          "MuJoCo's viewer, in real time (needs a display)")
    _add_playback_options(view)
    view.add_argument("--loop", action="store_true",
                      help="start over at the end, until the window is closed")
    view.set_defaults(func=_view)

    sim = sub.add_parser("sim", help="the retargeted robot in MuJoCo physics: the "
                         "grasp-and-lift experiment, the real-time loop")
    sim_sub = sim.add_subparsers(dest="sim_command", required=True)
    grasp = sim_sub.add_parser("grasp", help="the paper's grasp-and-lift experiment: "
                               "trials per controller and object, with and without the "
                               "grasp assist; results.json, report.md, trials/*.npz")
    grasp.add_argument("--out", required=True, metavar="DIR", help="output folder")
    grasp.add_argument("--trials", type=_positive_int, default=20,
                       help="trials per controller, object and assist setting")
    grasp.add_argument("--controller", action="append", default=None, metavar="C",
                       help="a controller (repeat for several; default: clik-prioritized, "
                       "qp-weighted, qp-hierarchy)")
    grasp.add_argument("--scene", default="shadow_ur10_table", metavar="FILE.xml",
                       help="a shipped scene's name or an MJCF scene file")
    grasp.add_argument("--assist", choices=("on", "off", "both"), default="both",
                       help="the grasp assist: on, off, or both (two tables)")
    grasp.add_argument("--hpe-rate", type=_positive_rate, default=30.0,
                       help="HPE rate of the demonstrations [Hz]")
    grasp.add_argument("--seed", type=int, default=0,
                       help="seed of the first trial (and of the --objects set)")
    grasp.add_argument("--objects", type=_positive_int, default=None, metavar="N",
                       help="grasp a generated set of N objects (boxes, cylinders, spheres, "
                            "capsules, ellipsoids; seeded by --seed) on the --scene's table "
                            "instead of its own objects; written as DIR/scene.xml "
                            "(default: the scene's objects)")
    grasp.add_argument("--model", default=None, metavar="M",
                       help="another hand (a built-in name, an MJCF or URDF file) in place "
                            "of the scene's robot, on a six-dof actuated mount before the "
                            "scene's table and objects, written as "
                            "DIR/<hand>_mounted_table.xml (default: the scene's own robot)")
    grasp.add_argument("--keypoint-map", default=None, metavar="MAP",
                       help="with --model: its keypoint map (a shipped map's name, a JSON "
                            "file or a dex-retargeting config) (default: found as for "
                            "retarget --model)")
    grasp.add_argument("--kp-scale", type=_positive_float, default=None, metavar="F",
                       help="with --model: the factor on its finger servos' stiffness "
                            "(default: 2, as the shipped scene doubles its hand's)")
    grasp.add_argument("--quick", action="store_true",
                       help="one trial per controller, object and assist setting (CI)")
    grasp.add_argument("--filter-per-reading", action="store_true",
                       help="apply the keypoint low-pass factor per reading whatever the "
                            "--hpe-rate (as before; default: matched to smooth over the "
                            "same time as at 30 Hz)")
    grasp.add_argument("--video", default=None, metavar="FILE.mp4",
                       help="also render the first successful trial (else the first; "
                            "default: no video)")
    grasp.add_argument("--quiet", action="store_true", help="no line per trial")
    grasp.set_defaults(func=_sim_grasp)
    objects = sim_sub.add_parser("objects", help="write a generated object set as a scene "
                                 "file of your own (for sim grasp --scene FILE.xml)")
    objects.add_argument("--objects", type=_positive_int, required=True, metavar="N",
                         help="how many objects")
    objects.add_argument("--seed", type=int, default=0, help="seed of the set")
    objects.add_argument("--scene", default="shadow_ur10_table", metavar="FILE.xml",
                         help="the scene whose robot and table the set is for")
    objects.add_argument("--out", "-o", required=True, metavar="FILE.xml",
                         help="the scene file to write")
    objects.set_defaults(func=_sim_objects)
    loop = sim_sub.add_parser("loop", help="time the simulation loop: controller p50/p99, "
                              "deadline misses per 1e4 cycles, real-time factor")
    loop.add_argument("--scene", default="shadow_ur10_table", metavar="FILE.xml",
                      help="a shipped scene's name or an MJCF scene file")
    loop.add_argument("--physics-rate", type=_positive_rate, nargs="+",
                      default=[500.0, 1000.0], metavar="HZ", help="physics rates [Hz]")
    loop.add_argument("--control-rate", type=_positive_rate, nargs="+",
                      default=[100.0, 500.0], metavar="HZ", help="control rates [Hz]")
    loop.add_argument("--duration", type=_positive_rate, default=10.0,
                      help="simulated seconds per setting [s]")
    loop.add_argument("--controller", default="qp-weighted", help="the controller")
    loop.add_argument("--assist", choices=("on", "off"), default="off",
                      help="with the grasp assist")
    loop.add_argument("--fast", action="store_true",
                      help="run as fast as possible instead of paced in real time")
    loop.add_argument("--spin", action="store_true",
                      help="paced: spin on the clock between cycles instead of sleeping "
                           "(takes a core, keeps it warm: fewer deadline misses)")
    loop.add_argument("--json", default=None, metavar="FILE",
                      help="write the rows as JSON (default: none)")
    loop.set_defaults(func=_sim_loop)

    models = sub.add_parser("models", help="list the built-in models and keypoint maps")
    models.set_defaults(func=_models)
    controllers = sub.add_parser("controllers", help="list the controllers")
    controllers.set_defaults(func=_controllers)
    # Every parser shows every default in its --help.
    stack = [parser]
    while stack:
        current = stack.pop()
        current.formatter_class = _HelpFormatter
        for action in current._actions:
            if isinstance(action, argparse._SubParsersAction):
                stack.extend(action.choices.values())
    return parser


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised where the program is, so that the files being written are
    removed on the way out, as on a Ctrl-C."""


def _terminate(signum: int, frame: object) -> None:
    raise Terminated


def _kernel_note() -> str:
    """A line after a run's summary when its steps ran in pure Python (the command's process
    does not print the library's import-time note: it would precede every error line)."""
    from ..solvers.kernel import kernel_status

    status = kernel_status()
    return "" if status == "compiled" else f"\n  steps in {status}"


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qpretarget`` command.

    A Ctrl-C (SIGINT) or a SIGTERM ends it with one line and code 130 or 143; whatever
    was being written is removed, and the file it would have replaced is unchanged. A
    closed standard output (``qpretarget ... | head -2``) ends it quietly.
    """
    handlers: dict[int, Any] = {}
    unraisable_hook = sys.unraisablehook
    try:
        # Held back while the handlers change, so that a signal coming meanwhile is
        # handled inside this try, by the new handlers.
        with deferred_signals():
            handlers = _handle_interrupts()
        parser = build_parser()
        args = parser.parse_args(argv)
        try:
            code = int(args.func(args))
        except QPRetargetError as error:
            print(f"qpretarget: error: {error_message(error, parser)}", file=sys.stderr)
            code = 2
        sys.stdout.flush()  # a closed pipe says so here, inside the try
        return code
    except KeyboardInterrupt as interrupt:
        terminated = isinstance(interrupt, Terminated)
        print(f"qpretarget: {'terminated' if terminated else 'interrupted'}; no file was "
              "left half written.", file=sys.stderr)
        return 143 if terminated else 130
    except BrokenPipeError:
        # As Python's documentation of SIGPIPE advises: the rest of the output goes
        # nowhere, so that the interpreter's last flush does not fail again.
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    finally:
        for number, handler in handlers.items():
            signal.signal(number, handler)
        sys.unraisablehook = unraisable_hook


def _handle_interrupts() -> dict[int, Any]:
    """SIGINT as KeyboardInterrupt and SIGTERM as :class:`Terminated` while the command
    runs (main thread only); the handlers they had before, to put back."""
    import threading

    if threading.current_thread() is not threading.main_thread():
        return {}
    sys.unraisablehook = _interrupt_in_a_finaliser
    return {signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler),
            signal.SIGTERM: signal.signal(signal.SIGTERM, _terminate)}


def _interrupt_in_a_finaliser(unraisable: Any) -> None:
    """The command's hook for exceptions Python cannot raise (a ``__del__``, a weakref
    callback): a signal's interrupt that lands in one would be printed ("Exception ignored
    ... KeyboardInterrupt") and lost, the command running on; it is sent again instead,
    to end the command where it is, as any other interrupt. Anything else is Python's to
    report.

    Example:
        >>> import types
        >>> sent = []
        >>> signal_module = signal.raise_signal
        >>> signal.raise_signal = sent.append
        >>> _interrupt_in_a_finaliser(types.SimpleNamespace(exc_value=Terminated()))
        >>> signal.raise_signal = signal_module
        >>> sent == [signal.SIGTERM]
        True
    """
    if isinstance(unraisable.exc_value, KeyboardInterrupt):
        signal.raise_signal(signal.SIGTERM if isinstance(unraisable.exc_value, Terminated)
                            else signal.SIGINT)
        return
    sys.__unraisablehook__(unraisable)


if __name__ == "__main__":
    sys.exit(main())
