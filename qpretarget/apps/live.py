"""Video in (the ``video`` extra): ``qpretarget track VIDEO -o keypoints.npz`` and
``qpretarget live`` (a camera, or a video file standing in for one, then MediaPipe, then the
retargeter, then MuJoCo's viewer where a display exists), with the latency of each stage.

The stand-in camera delivers frames as a camera does: the frame of the moment, by the wall
clock from the start at the video's frame rate. A frame the pipeline was too slow to take
is gone: it is counted as dropped, not queued. The loop is paced at the frame rate with
``loop_rate_limiters.RateLimiter``.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic_files import write_text_atomic
from ..exceptions import InvalidParameter, ViewerUnavailable
from ..video import VIDEO_INSTALL

#: The stages of the live loop, in order, as printed.
STAGES = ("capture", "mediapipe", "retarget", "viewer", "total")


def add_video_parsers(sub, add_run_options, formatter_class) -> None:
    """The ``track`` and ``live`` subcommands."""
    track = sub.add_parser(
        "track", formatter_class=formatter_class,
        help=f"hand landmarks of every frame of a video, by MediaPipe Hands (needs "
        f"`{VIDEO_INSTALL}`): the keypoints file `retarget` and `batch` read")
    track.add_argument("video", help="a video file (.mp4, .mov, .avi, .mkv, .webm)")
    track.add_argument("-o", "--output", required=True, metavar="KEYPOINTS.npz",
                       help="the keypoints file: world and image landmarks, detected, "
                       "handedness, fps, t")
    track.add_argument("--mirrored", action="store_true",
                       help="the video is a mirror (selfie) image, as MediaPipe assumes "
                       "(default: an ordinary video, whose right hand MediaPipe calls Left)")
    track.add_argument("--frames", type=int, default=None,
                       help="track the first FRAMES frames only (default: all)")
    track.add_argument("--quiet", action="store_true", help="no progress bar")
    track.set_defaults(func=run_track)

    live = sub.add_parser(
        "live", formatter_class=formatter_class,
        help=f"camera (or a video standing in for one), MediaPipe, retargeter and MuJoCo's "
        f"viewer where a display exists, live, with the latency of each stage (needs "
        f"`{VIDEO_INSTALL}`)")
    source = live.add_mutually_exclusive_group(required=True)
    source.add_argument("--camera", type=int, default=None, metavar="INDEX",
                        help="the camera (OpenCV's device index, e.g. 0) (default: none; "
                        "give it or --video)")
    source.add_argument("--video", default=None, metavar="FILE",
                        help="a video file standing in for a camera, paced at its frame rate "
                        "(default: none; give it or --camera)")
    add_run_options(live)
    live.add_argument("--mirrored", action="store_true",
                      help="the image is a mirror (selfie) image (default: not mirrored)")
    live.add_argument("--seconds", type=float, default=None,
                      help="stop after this long (default: the video's end; a camera runs "
                      "until Ctrl-C)")
    live.add_argument("--fps", type=float, default=30.0,
                      help="the camera's frame rate [Hz] (a video's own rate counts for "
                      "--video)")
    live.add_argument("--no-viewer", action="store_true",
                      help="no MuJoCo viewer even where a display exists")
    live.add_argument("--json", default=None, help="write the report as JSON (default: none)")
    live.set_defaults(func=run_live)


def run_track(args: argparse.Namespace) -> int:
    """``qpretarget track``."""
    from ..video import track_video

    if Path(args.output).suffix != ".npz":
        raise InvalidParameter(f"-o/--output {args.output}: the keypoints file is an .npz "
                               "archive; give a name ending in .npz.")
    started = time.perf_counter()
    tracked = track_video(args.video, mirrored=args.mirrored, max_frames=args.frames,
                          progress=None if not args.quiet else False)
    wall = time.perf_counter() - started
    path = tracked.save(args.output)
    missed = tracked.frames - int(tracked.detected.sum())
    per_frame = tracked.track_time * 1e3
    print(f"tracked {tracked.frames} frames of {args.video} ({tracked.fps:g} fps) with "
          f"MediaPipe {tracked.mediapipe_version} in {wall:.1f} s")
    print(f"  detection rate {tracked.detection_rate:.1%}: a hand in "
          f"{tracked.frames - missed} frames, none in {missed} (skipped by retarget, counted)")
    print(f"  hand: {tracked.hand or 'none'} (MediaPipe's label turned into the hand used: "
          f"{'mirrored' if args.mirrored else 'not mirrored'} video)")
    print(f"  MediaPipe per frame: median {np.median(per_frame):.1f} ms, p95 "
          f"{np.percentile(per_frame, 95):.1f} ms")
    print(f"wrote {path}")
    return 0


class VideoCamera:
    """A video file standing in for a camera: :meth:`read` returns the frame of the
    moment (by the wall clock from the first read, at the video's frame rate) and how many
    frames went by unread since the last call; :attr:`dropped` counts them all, those
    that went by at the end of the video included."""

    def __init__(self, path: str | Path):
        from ..video import video_frames

        self.fps, self.count, self._frames = video_frames(path)
        #: The first frame, for warming up what comes after the camera.
        self.first_frame: np.ndarray | None = next(self._frames, None)
        self._pending = self.first_frame
        self._next = 0  # index of the next frame to take
        self._start: float | None = None
        self.dropped = 0

    def _take(self) -> np.ndarray | None:
        frame, self._pending = self._pending, None
        return frame if frame is not None else next(self._frames, None)

    def read(self) -> tuple[np.ndarray | None, int, int]:
        """(frame or None at the end, its index, frames dropped before it)."""
        now = time.perf_counter()
        if self._start is None:
            self._start = now
        due = max(int((now - self._start) * self.fps), self._next)
        dropped = 0
        frame = None
        while self._next <= due:
            frame = self._take()
            if frame is None:
                self.dropped += dropped
                return None, self._next, dropped
            dropped += self._next < due
            self._next += 1
        self.dropped += dropped
        return frame, self._next - 1, dropped

    def close(self) -> None:
        self._frames = iter(())


class OpenCVCamera:
    """A camera through OpenCV (which MediaPipe installs): the latest frame, as RGB."""

    def __init__(self, index: int, fps: float):
        import cv2

        self._cv2 = cv2
        self._capture = cv2.VideoCapture(index)
        if not self._capture.isOpened():
            raise InvalidParameter(f"--camera {index}: no camera opens at that index; check "
                                   "it is plugged in and free, or give --video FILE instead.")
        self.fps = float(self._capture.get(cv2.CAP_PROP_FPS) or fps) or fps
        self.count = None
        # OpenCV hands over the frames its driver buffered: none is known to be dropped.
        self.dropped = 0
        self.first_frame = None
        self._index = 0

    def read(self) -> tuple[np.ndarray | None, int, int]:
        ok, frame = self._capture.read()
        if not ok:
            return None, self._index, 0
        self._index += 1
        return self._cv2.cvtColor(frame, self._cv2.COLOR_BGR2RGB), self._index - 1, 0

    def close(self) -> None:
        self._capture.release()


@dataclass
class LiveReport:
    """Per-stage latencies [s] of the frames processed, and the counts."""

    latencies: dict[str, list[float]] = field(default_factory=lambda: {s: [] for s in STAGES})
    frames: int = 0
    dropped: int = 0
    no_hand: int = 0
    skipped_readings: int = 0
    wall_s: float = 0.0
    fps: float = 0.0
    viewer: str = ""

    def rows(self) -> dict[str, dict[str, float]]:
        """Median, p95 and max per stage [ms] (stages that ran)."""
        return {stage: {"median_ms": float(np.median(values)) * 1e3,
                        "p95_ms": float(np.percentile(values, 95)) * 1e3,
                        "max_ms": float(np.max(values)) * 1e3}
                for stage, values in self.latencies.items() if values}

    def as_dict(self) -> dict:
        return {"frames": self.frames, "dropped": self.dropped, "no_hand": self.no_hand,
                "skipped_readings": self.skipped_readings, "wall_s": self.wall_s,
                "fps": self.fps, "viewer": self.viewer, "latency": self.rows()}


@dataclass
class LiveFrame:
    """One frame through the live loop: its index, the frames dropped before it, whether
    a hand was seen, and the latency of each stage [s]."""

    index: int
    dropped: int
    hand: bool
    latencies: dict[str, float]


def _viewer(robot, disabled: bool):
    """MuJoCo's viewer context and the function showing a configuration in it (None
    where there is no viewer), and what the report says of it."""
    import contextlib

    if disabled:
        return contextlib.nullcontext(None), None, "off (--no-viewer)"
    from .view import check_viewer, open_viewer

    try:
        check_viewer()
    except ViewerUnavailable as error:
        return contextlib.nullcontext(None), None, f"none ({str(error).split('(')[0].strip()})"
    import mujoco

    data = mujoco.MjData(robot.model)

    def show(viewer, q: np.ndarray) -> None:
        data.qpos[:] = q
        mujoco.mj_forward(robot.model, data)
        viewer.sync()

    return open_viewer(robot.model, data), show, "MuJoCo passive viewer"


def live_loop(camera, tracker, retargeter, show=None,
              seconds: float | None = None) -> Iterator[LiveFrame]:
    """Camera, then MediaPipe, then the retargeter (the control steps of one frame
    period), then ``show(q)`` when given; paced at the camera's frame rate."""
    from loop_rate_limiters import RateLimiter

    steps = max(1, round(retargeter.control_rate / camera.fps))
    rate = RateLimiter(frequency=camera.fps, warn=False)
    started = time.perf_counter()
    while seconds is None or time.perf_counter() - started < seconds:
        begin = time.perf_counter()
        frame, index, dropped = camera.read()
        if frame is None:
            return
        captured = time.perf_counter()
        world, _, _, _ = tracker.process(frame)
        tracked = time.perf_counter()
        if world is not None:
            retargeter.update(world, t=index / camera.fps)
        for _ in range(steps):
            q = retargeter.step()
        retargeted = time.perf_counter()
        latencies = {"capture": captured - begin, "mediapipe": tracked - captured,
                     "retarget": retargeted - tracked}
        if show is not None:
            show(q)
            latencies["viewer"] = time.perf_counter() - retargeted
        latencies["total"] = time.perf_counter() - begin
        yield LiveFrame(index, dropped, world is not None, latencies)
        rate.sleep()


def run_live(args: argparse.Namespace) -> int:
    """``qpretarget live``."""
    from ..retarget import Retargeter
    from ..video import HandTracker
    from .cli import _run_config

    camera = (VideoCamera(args.video) if args.video is not None
              else OpenCVCamera(args.camera, args.fps))
    config, _ = _run_config(args, np.arange(3) / camera.fps)
    report = LiveReport(fps=camera.fps)
    retargeter = Retargeter(config=config)
    context, show, report.viewer = _viewer(retargeter.robot, args.no_viewer)
    where = f"video {args.video}" if args.video is not None else f"camera {args.camera}"
    print(f"qpretarget live: {where} at {camera.fps:g} fps -> MediaPipe -> "
          f"{config.controller} on {config.model} ({retargeter.control_rate:g} Hz) -> "
          f"viewer: {report.viewer}")
    started = time.perf_counter()
    try:
        with HandTracker(mirrored=args.mirrored) as tracker, context as viewer:
            if camera.first_frame is not None:
                # MediaPipe builds its graph on the first frame (about a second): not live.
                tracker.process(camera.first_frame.copy())
            display = None if show is None else (lambda q: show(viewer, q))
            for frame in live_loop(camera, tracker, retargeter, display, args.seconds):
                report.frames += 1
                report.no_hand += not frame.hand
                for stage, value in frame.latencies.items():
                    report.latencies[stage].append(value)
    except KeyboardInterrupt:
        pass
    finally:
        camera.close()
    report.dropped = camera.dropped
    report.wall_s = time.perf_counter() - started
    report.skipped_readings = int(retargeter.preprocessor.stats.skipped_total)
    print(format_live(report))
    if args.json:
        write_text_atomic(args.json, json.dumps(report.as_dict(), indent=2) + "\n")
    return 0


def format_live(report: LiveReport) -> str:
    """The live mode's report: the counts, then the latency of each stage.

    Example:
        >>> report = LiveReport(frames=2, fps=30.0, wall_s=0.1)
        >>> report.latencies["capture"] = [0.001, 0.003]
        >>> print(format_live(report))  # doctest: +NORMALIZE_WHITESPACE
        frames processed 2 in 0.1 s (20.0/s of 30 fps), dropped 0, without a hand 0,
          readings skipped by the retargeter 0
          stage        median    p95     max [ms]
          capture         2.0    2.9     3.0
    """
    seen = report.frames + report.dropped
    lines = [f"frames processed {report.frames} in {report.wall_s:.1f} s "
             f"({report.frames / max(report.wall_s, 1e-9):.1f}/s of {report.fps:g} fps), "
             f"dropped {report.dropped}"
             + (f" ({report.dropped / seen:.1%})" if report.dropped else "")
             + f", without a hand {report.no_hand},",
             f"  readings skipped by the retargeter {report.skipped_readings}",
             f"  {'stage':10s} {'median':>8s} {'p95':>6s} {'max':>7s} [ms]"]
    for stage, row in report.rows().items():
        lines.append(f"  {stage:10s} {row['median_ms']:8.1f} {row['p95_ms']:6.1f} "
                     f"{row['max_ms']:7.1f}")
    return "\n".join(lines)
