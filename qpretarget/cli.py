"""The ``qpretarget`` command: demo, retarget, bench, models, controllers."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .exceptions import InvalidParameter, QPRetargetError


def _add_run_options(parser: argparse.ArgumentParser, model_default: str) -> None:
    from .control import CONTROLLERS

    parser.add_argument("--model", default=model_default,
                        help="built-in model name (shadow_hand, shadow_ur10) or an MJCF path")
    parser.add_argument("--keypoint-map", default=None,
                        help="keypoint map: a shipped map's name or a JSON file")
    parser.add_argument("--controller", default="clik-prioritized",
                        help=f"one of {', '.join(sorted(CONTROLLERS))}")
    parser.add_argument("--alpha", type=float, default=0.2,
                        help="low-pass factor of eq. 2 in (0, 1]; 1 = no filtering")
    parser.add_argument("--hpe-rate", type=float, default=None,
                        help="resample the input to this HPE rate [Hz]")
    parser.add_argument("--control-rate", type=float, default=100.0, help="control rate [Hz]")
    parser.add_argument("--solver", default=None,
                        help="QP solver of the qp-* and mink-ik controllers (default daqp)")
    parser.add_argument("--iterations", type=int, default=None,
                        help="QP iterations per control step (qp-* and mink-ik; default 1)")
    parser.add_argument("--coupling", choices=["hard", "soft"], default=None,
                        help="J1/J2 coupling from the model's fixed tendons (qp-* controllers)")
    parser.add_argument("--point-frame", choices=["hand", "world"], default=None,
                        help="qp-* and mink-ik: anchor the finger targets at the palm as it "
                        "is (hand, the default) or, on a hand without an arm, at the palm's "
                        "home pose, so the wrist helps the fingertips (world)")
    parser.add_argument("--filter", choices=["lowpass", "one-euro"], default="lowpass",
                        help="keypoint filter: the paper's low-pass (eq. 2, --alpha) or the "
                        "1-euro filter (less lag, set for the HPE rate by one_euro_params)")
    parser.add_argument("--min-cutoff", type=float, default=None,
                        help="1-euro rest cutoff [Hz] (default: from the HPE rate)")
    parser.add_argument("--beta", type=float, default=None,
                        help="1-euro speed coefficient [Hz s/m]")


def _run(args: argparse.Namespace, hpe_t, keypoints, progress: bool | None):
    import numpy as np

    from .metrics import summarize
    from .retarget import Retargeter

    params = {key: value for key, value in (("solver", args.solver),
                                            ("iterations", args.iterations),
                                            ("coupling", args.coupling),
                                            ("point_frame", args.point_frame))
              if value is not None}
    filter_params = None
    if args.filter != "one-euro" and (args.min_cutoff is not None or args.beta is not None):
        raise InvalidParameter("--min-cutoff and --beta set the 1-euro filter: add "
                               "--filter one-euro.")
    if args.filter == "one-euro":
        from .evaluation import one_euro_params

        rate = args.hpe_rate or (1.0 / float(np.median(np.diff(hpe_t))) if len(hpe_t) > 1
                                 else 30.0)
        filter_params = one_euro_params(rate, alpha=args.alpha)
        for key, value in (("min_cutoff", args.min_cutoff), ("beta", args.beta)):
            if value is not None:
                filter_params[key] = value
    retargeter = Retargeter(args.model, controller=args.controller, alpha=args.alpha,
                            control_rate=args.control_rate, keypoint_map=args.keypoint_map,
                            keypoint_filter=args.filter, filter_params=filter_params,
                            **params)
    started = time.perf_counter()
    result = retargeter.run(hpe_t, keypoints, hpe_rate=args.hpe_rate, progress=progress)
    wall = time.perf_counter() - started
    return result, summarize(result), wall


def _demo(args: argparse.Namespace) -> int:
    from .metrics import format_summary
    from .plots import plot_finger_errors
    from .synth import sample_hpe, slow_trajectory

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    trajectory = slow_trajectory(duration=args.duration, wrist_motion=True, seed=args.seed)
    rate = args.hpe_rate or 30.0
    hpe_t, frames = sample_hpe(trajectory, rate=rate, noise_std=args.noise, seed=args.seed)
    args.hpe_rate = None
    result, summary, wall = _run(args, hpe_t, frames, progress=None)
    result.settings.update(demo_trajectory="slow", demo_hpe_rate=rate, demo_noise=args.noise,
                           demo_seed=args.seed)
    results_path = result.save(out / "results.npz")
    plot_path = plot_finger_errors(result, out / "finger_errors.png",
                                   title=f"slow trajectory, {args.controller}, HPE {rate:g} Hz")
    (out / "summary.json").write_text(json.dumps(summary.as_dict(), indent=2) + "\n")
    print(f"qpretarget {__version__} demo: synthetic slow trajectory ({args.duration:g} s, "
          f"HPE {rate:g} Hz, noise {args.noise * 1e3:g} mm) on {args.model}")
    print(format_summary(summary))
    print(f"  wall time {wall:.1f} s")
    print(f"wrote {results_path}, {plot_path} and {out / 'summary.json'}")
    return 0


def _retarget(args: argparse.Namespace) -> int:
    from .io import read_keypoints
    from .metrics import format_summary
    from .plots import plot_finger_errors

    sequence = read_keypoints(args.input, fps=args.fps)
    result, summary, wall = _run(args, sequence.t, sequence.keypoints,
                                 progress=None if not args.quiet else False)
    result.settings.update(input=str(args.input))
    path = result.save(args.output)
    print(format_summary(summary))
    print(f"  wall time {wall:.1f} s for {len(sequence.t)} frames")
    print(f"wrote {path}")
    if args.plot:
        print(f"wrote {plot_finger_errors(result, args.plot)}")
    if args.json:
        Path(args.json).write_text(json.dumps(summary.as_dict(), indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def _bench_step(args: argparse.Namespace) -> int:
    from .bench import bench_step, format_rows, versions, write_json
    from .bench_stream import DEFAULT_ITERATIONS

    stream_only = [flag for flag, given in (
        ("--controller", args.controller), ("--frames", args.frames is not None),
        ("--iterations", args.iterations != DEFAULT_ITERATIONS), ("--no-peers", args.no_peers),
        ("--out", args.out), ("--point-frame", args.point_frame != "hand")) if given]
    if stream_only:
        raise InvalidParameter(f"{', '.join(stream_only)}: options of `qpretarget bench "
                               "stream`, not of `bench step`.")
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


def _eval_paper(args: argparse.Namespace) -> int:
    from .evaluation import (
        EvalConfig,
        format_lag_table,
        format_table_one,
        format_table_two,
        run_paper_evaluation,
    )

    overrides = {"model": args.model}
    if args.seeds is not None:
        overrides["seeds"] = args.seeds
    if args.landmarks != "none":
        landmarks = args.landmarks or _shared_file("data/human_hand_video_landmarks.npz")
        overrides["landmarks"] = str(landmarks) if landmarks else None
    config = EvalConfig.quick(**overrides) if args.quick else EvalConfig(**overrides)
    no_landmarks = ("none (--landmarks none)" if args.landmarks == "none"
                    else "none (not found in ../shared; pass --landmarks FILE)")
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


def _shared_file(relative: str) -> Path | None:
    """A file of the shared folder (see :func:`qpretarget.bench.find_shared`), if there."""
    from .bench import find_shared

    shared = find_shared()
    return shared / relative if shared and (shared / relative).is_file() else None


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
    # --frames wins over --quick; 0 is a bad value, not "unset".
    frames = args.frames if args.frames is not None else (QUICK_FRAMES if args.quick else None)
    stream = record_stream(args.model, frames=frames)
    report = bench_stream(stream, controllers=args.controller, solvers=args.solver,
                          iterations=args.iterations, peers=not args.no_peers,
                          point_frame=args.point_frame)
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
    from .bench_stream import DEFAULT_ITERATIONS, QUICK_FRAMES

    def default(value):
        return argparse.SUPPRESS if subcommand else value

    parser.add_argument("--model", default=default(None),
                        help="built-in model name or MJCF path (default: the real Shadow Hand "
                        "of ../shared, else shadow_hand on a synthetic stream); with an arm "
                        "(shadow_ur10) the palm targets drive it")
    parser.add_argument("--solver", action="append", default=default(None),
                        help="QP solver (repeatable; default: the installed ones of daqp, "
                        "osqp, proxqp, quadprog)")
    parser.add_argument("--controller", action="append", default=default(None),
                        help="controller (repeatable; default: every registered one)")
    parser.add_argument("--iterations", type=int, default=default(DEFAULT_ITERATIONS),
                        help="control steps per HPE frame (dt = 1 / (rate * iterations))")
    parser.add_argument("--frames", type=int, default=default(None),
                        help="use only the first N frames of the stream")
    parser.add_argument("--quick", action="store_true", default=default(False),
                        help=f"the first {QUICK_FRAMES} frames (for CI)")
    parser.add_argument("--no-peers", action="store_true", default=default(False),
                        help="do not run the peers")
    parser.add_argument("--point-frame", choices=["hand", "world"], default=default("hand"),
                        help="the QP controllers' point frame (world: on a hand without an "
                        "arm, the wrist helps the fingertips)")
    parser.add_argument("--json", default=default(None), help="write the report as JSON")
    parser.add_argument("--out", default=default(None),
                        help="folder for bench.md, bench.json and bench.png")


def _default_bench_models() -> list[str]:
    """The built-in hand-arm, and the real Shadow Hand when ../shared is beside us."""
    from .bench import find_shared

    shared = find_shared()
    hand = str(shared / "models/shadow_hand/right_hand.xml") if shared else "shadow_hand"
    return [hand, "shadow_ur10"]


def _models(args: argparse.Namespace) -> int:
    from .models import BUILTIN_MAPS, BUILTIN_MODELS, assets_dir, load_model

    for name in BUILTIN_MODELS:
        robot = load_model(name)
        print(f"{name:14s} {robot.nq:3d} joints  hand frame {robot.hand_body!r}  "
              f"{assets_dir() / BUILTIN_MODELS[name]}")
    for name in BUILTIN_MAPS:
        print(f"map {name}")
    return 0


def _controllers(args: argparse.Namespace) -> int:
    from .control import CONTROLLERS

    for name, cls in sorted(CONTROLLERS.items()):
        doc = (cls.__doc__ or "").strip().splitlines()
        print(f"{name:18s} {doc[0] if doc else ''}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of the ``qpretarget`` command."""
    parser = argparse.ArgumentParser(
        prog="qpretarget",
        description="Retarget human hand keypoints to a robot hand on an arm.")
    parser.add_argument("--version", action="version", version=f"qpretarget {__version__}")
    sub = parser.add_subparsers(dest="command", required=True)

    demo = sub.add_parser("demo", help="retarget a built-in synthetic trajectory and plot it")
    _add_run_options(demo, model_default="shadow_ur10")
    demo.add_argument("--out", default="qpretarget-demo", help="output folder")
    demo.add_argument("--duration", type=float, default=20.0, help="trajectory length [s]")
    demo.add_argument("--noise", type=float, default=0.002, help="HPE noise std [m]")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)

    retarget = sub.add_parser("retarget", help="retarget a keypoint file")
    retarget.add_argument("input", help=".npz (keypoints + t or fps), MediaPipe landmarks "
                          ".npz, or a pickled list of (21, 3) arrays (needs --fps)")
    retarget.add_argument("-o", "--output", required=True, help="results file OUT.npz")
    _add_run_options(retarget, model_default="shadow_hand")
    retarget.add_argument("--fps", type=float, default=None,
                          help="frame rate of the input when the file does not carry it")
    retarget.add_argument("--plot", default=None, help="also write the error plot (PNG)")
    retarget.add_argument("--json", default=None, help="also write the summary (JSON)")
    retarget.add_argument("--quiet", action="store_true", help="no progress bar")
    retarget.set_defaults(func=_retarget)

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
                      help="model name or MJCF path (repeatable; default: the real Shadow "
                      "Hand from ../shared when present, and shadow_ur10)")
    step.add_argument("--solver", action="append", default=argparse.SUPPRESS,
                      help="solver (repeatable; default: every installed one)")
    step.add_argument("--steps", type=int, default=2000, help="measured steps per row")
    step.add_argument("--warmup", type=int, default=200, help="unmeasured steps first")
    step.add_argument("--quick", action="store_true", default=argparse.SUPPRESS,
                      help="300 steps (for CI)")
    step.add_argument("--json", default=argparse.SUPPRESS, help="write the rows as JSON")
    step.set_defaults(func=_bench_step)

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
                       "one in ../shared when present; 'none' to leave the real tables out)")
    paper.add_argument("--quick", action="store_true", help="short trajectories, one seed "
                       "(for CI): the same tables, smaller")
    paper.add_argument("--quiet", action="store_true", help="no progress bar")
    paper.set_defaults(func=_eval_paper)

    models = sub.add_parser("models", help="list the built-in models and keypoint maps")
    models.set_defaults(func=_models)
    controllers = sub.add_parser("controllers", help="list the controllers")
    controllers.set_defaults(func=_controllers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``qpretarget`` command."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except QPRetargetError as error:
        print(f"qpretarget: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
