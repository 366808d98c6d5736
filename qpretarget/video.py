"""Hand keypoints from a video: MediaPipe Hands on every frame (the optional ``video`` extra).

:func:`track_video` runs MediaPipe Hands (the legacy ``solutions.hands`` of mediapipe
0.10.21, the last release whose wheel bundles the hand model) on each frame of a video file
decoded by imageio's ffmpeg plug-in, and returns a :class:`TrackedVideo`: world and image
landmarks, a detection flag per frame, the handedness in our convention, the frame rate and
the frame times. Its :meth:`TrackedVideo.save` writes the MediaPipe landmarks format that
:func:`qpretarget.io.read_keypoints` reads (``detected`` becomes the sequence's ``valid``),
and :func:`read_video` is what ``read_keypoints`` does with a video file, so ``qpretarget
retarget VIDEO.mp4`` works directly.

Handedness: MediaPipe labels a hand as it would look in a mirror (it assumes a selfie
image), so in an ordinary, not mirrored, video a right hand is labelled "Left".
:func:`handedness` turns its label into the hand the person used.

Example:
    >>> handedness("Left", mirrored=False), handedness("Left", mirrored=True)
    ('right', 'left')
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .exceptions import InvalidInputFile, InvalidParameter, VideoExtraNotInstalled
from .keypoints import NUM_KEYPOINTS

__all__ = [
    "TRACKER_SETTINGS",
    "VIDEO_INSTALL",
    "VIDEO_SUFFIXES",
    "HandTracker",
    "TrackedVideo",
    "handedness",
    "read_video",
    "track_video",
    "video_frames",
]

#: File name endings read as videos.
VIDEO_SUFFIXES: tuple[str, ...] = (".mp4", ".mov", ".avi", ".mkv", ".webm", ".m4v")
#: How to install the video extra.
VIDEO_INSTALL = 'pip install "qpretarget[video]"'
#: MediaPipe Hands settings: those the shared landmarks were made with (one hand, the full
#: model, detection and tracking confidence 0.8, video mode).
TRACKER_SETTINGS: dict[str, Any] = {"static_image_mode": False, "max_num_hands": 1,
                                    "model_complexity": 1, "conf": 0.8}


def handedness(label: str, mirrored: bool = False) -> str:
    """The hand the person used (``right``, ``left``; ``""`` for none) from MediaPipe's
    label, which assumes a mirrored (selfie) image.

    Example:
        >>> handedness("Right"), handedness("Right", mirrored=True), handedness("")
        ('left', 'right', '')
    """
    name = label.strip().lower()
    if name not in ("left", "right"):
        return ""
    if mirrored:
        return name
    return "right" if name == "left" else "left"


def _import_mediapipe():
    try:
        import mediapipe
    except ImportError as error:
        raise VideoExtraNotInstalled(
            f"reading a video needs MediaPipe, which cannot be imported ({error}): install "
            f"the video extra with `{VIDEO_INSTALL}`, or give landmarks made from the video "
            "(an .npz of 'world_landmarks', 'fps', 'detected').") from None
    return mediapipe


def video_frames(path: str | Path) -> tuple[float, int | None, Iterator[np.ndarray]]:
    """The frame rate [Hz], the number of frames (None when unknown) and an iterator over
    the RGB frames (H, W, 3) uint8 of a video file.

    Raises:
        InvalidInputFile: No such file, or ffmpeg cannot read it.

    Example:
        >>> video_frames("missing.mp4")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        qpretarget.exceptions.InputFileNotFound: No video at missing.mp4 ...
    """
    from .exceptions import InputFileNotFound

    path = Path(path)
    if not path.is_file():
        raise InputFileNotFound(f"No video at {path} (resolved to {path.resolve()}). Check "
                                "the path; relative paths start from the current directory.")
    import imageio.v3 as iio

    try:
        meta = iio.immeta(path, plugin="FFMPEG")
    except Exception as error:  # imageio raises OSError, RuntimeError, ... by plug-in
        raise InvalidInputFile(f"{path} cannot be read as a video ({error}).") from None
    fps = float(meta.get("fps") or 0.0)
    if not (math.isfinite(fps) and fps > 0.0):
        raise InvalidInputFile(f"{path}: the video states no frame rate.")
    duration = meta.get("duration")
    count = (round(float(duration) * fps) if isinstance(duration, int | float)
             and math.isfinite(duration) else None)
    return fps, count, iter(iio.imiter(path, plugin="FFMPEG"))


class HandTracker:
    """MediaPipe Hands on one RGB frame at a time (a video's, or a camera's).

    Example (needs the video extra)::

        with HandTracker() as tracker:
            world, image, label, score = tracker.process(rgb_frame)
    """

    def __init__(self, mirrored: bool = False, **settings: Any):
        mediapipe = _import_mediapipe()
        self.settings = dict(TRACKER_SETTINGS, **settings)
        unknown = set(self.settings) - set(TRACKER_SETTINGS)
        if unknown:
            raise InvalidParameter(f"HandTracker takes {', '.join(TRACKER_SETTINGS)}, not "
                                   f"{', '.join(sorted(unknown))}.")
        self.mirrored = mirrored
        self.version = str(mediapipe.__version__)
        conf = self.settings["conf"]
        self._hands = mediapipe.solutions.hands.Hands(
            static_image_mode=self.settings["static_image_mode"],
            max_num_hands=self.settings["max_num_hands"],
            model_complexity=self.settings["model_complexity"],
            min_detection_confidence=conf, min_tracking_confidence=conf)

    def process(self, rgb: np.ndarray) -> tuple[np.ndarray | None, np.ndarray | None, str,
                                                  float]:
        """World landmarks (21, 3) [m], image landmarks (21, 3) (normalised x, y, and z),
        our handedness and its score; (None, None, "", 0.0) when no hand is seen."""
        found = self._hands.process(np.ascontiguousarray(rgb))
        if not found.multi_hand_world_landmarks:
            return None, None, "", 0.0
        world = np.array([(p.x, p.y, p.z) for p in found.multi_hand_world_landmarks[0].landmark])
        image = np.array([(p.x, p.y, p.z) for p in found.multi_hand_landmarks[0].landmark])
        label, score = "", 0.0
        if found.multi_handedness:
            best = found.multi_handedness[0].classification[0]
            label, score = handedness(best.label, self.mirrored), float(best.score)
        return world, image, label, score

    def close(self) -> None:
        self._hands.close()

    def __enter__(self) -> HandTracker:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class TrackedVideo:
    """The hand landmarks of every frame of a video (NaN where no hand was detected).

    Example:
        >>> blank = np.full((2, 21, 3), np.nan)
        >>> tracked = TrackedVideo(blank, blank, np.array([False, False]),
        ...                        np.array(["", ""]), np.zeros(2), 30.0, np.arange(2) / 30)
        >>> tracked.detection_rate, tracked.hand, tracked.to_sequence().num_valid
        (0.0, '', 0)
    """

    world_landmarks: np.ndarray
    image_landmarks: np.ndarray
    detected: np.ndarray
    handedness: np.ndarray
    handedness_score: np.ndarray
    fps: float
    t: np.ndarray
    source: str = ""
    settings: dict[str, Any] = field(default_factory=dict)
    mediapipe_version: str = ""
    track_time: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def frames(self) -> int:
        """The number of frames tracked."""
        return len(self.detected)

    @property
    def detection_rate(self) -> float:
        """The fraction of frames with a hand."""
        return float(np.mean(self.detected)) if self.frames else 0.0

    @property
    def hand(self) -> str:
        """The hand seen most often (``right``, ``left``), ``""`` for none."""
        labels = [str(label) for label in self.handedness[self.detected]]
        return max(("right", "left"), key=labels.count) if labels else ""

    def save(self, path: str | Path) -> Path:
        """Write the MediaPipe landmarks format :func:`~qpretarget.io.read_keypoints`
        reads (``world_landmarks``, ``fps``, ``detected``), with ``valid`` (the detection
        flags), ``t``, ``image_landmarks``, ``handedness`` (ours), ``handedness_score``,
        ``settings`` and ``mediapipe_version``. Written whole or not at all."""
        from .atomic_files import write_with

        path = Path(path)
        if path.suffix != ".npz":
            raise InvalidParameter(f"{{option}} {path}: the keypoints file is an .npz archive; "
                                   "give a name ending in .npz.", parameter="output")
        arrays = {
            "world_landmarks": self.world_landmarks.astype(np.float32),
            "image_landmarks": self.image_landmarks.astype(np.float32),
            "fps": np.float32(self.fps), "t": self.t, "detected": self.detected,
            "valid": self.detected, "handedness": self.handedness.astype(str),
            "handedness_score": self.handedness_score.astype(np.float32),
            "settings": np.asarray(json.dumps(self.settings)),
            "mediapipe_version": np.asarray(self.mediapipe_version),
            "track_time": self.track_time}
        return write_with(path, lambda stream: np.savez_compressed(stream, **arrays))

    def to_sequence(self):
        """The :class:`~qpretarget.io.KeypointSequence` of the world landmarks."""
        from .io import KeypointSequence

        keypoints = self.world_landmarks.astype(np.float32).astype(float)
        keypoints[~self.detected] = np.nan
        return KeypointSequence(self.t, keypoints, source=self.source, fps=self.fps,
                                valid=self.detected)


def track_video(path: str | Path, mirrored: bool = False, progress: bool | None = None,
                max_frames: int | None = None, **settings: Any) -> TrackedVideo:
    """Run MediaPipe Hands on every frame of a video (the first ``max_frames`` frames).

    Frames without a hand are kept, NaN, with ``detected`` False. ``mirrored``: the video is
    a mirror (selfie) image, as MediaPipe assumes (default: an ordinary video).

    Raises:
        VideoExtraNotInstalled: MediaPipe is not installed (the message says how).
        InvalidInputFile: The file is not a readable video.

    Example (needs the video extra)::

        tracked = track_video("hand.mp4")
        print(tracked.detection_rate, tracked.hand)
    """
    _import_mediapipe()  # before decoding: the error a user without the extra needs first
    fps, count, frames = video_frames(path)
    if max_frames is not None:
        count = max_frames if count is None else min(count, max_frames)
    world, image, labels, scores, times = [], [], [], [], []
    seen, bar = 0, None
    if progress is not False:
        import sys

        from tqdm import tqdm

        if progress or sys.stderr.isatty():
            bar = tqdm(total=count, unit="frame", desc="track")
    with HandTracker(mirrored=mirrored, **settings) as tracker:
        for index, rgb in enumerate(frames):
            if max_frames is not None and index >= max_frames:
                break
            started = time.perf_counter()
            points, normalised, label, score = tracker.process(rgb)
            times.append(time.perf_counter() - started)
            blank = np.full((NUM_KEYPOINTS, 3), np.nan)
            world.append(blank if points is None else points)
            image.append(blank if normalised is None else normalised)
            labels.append(label)
            scores.append(score)
            seen += points is not None
            if bar is not None:
                bar.update(1)
                bar.set_postfix(detected=seen)
        version, used = tracker.version, dict(tracker.settings)
    if bar is not None:
        bar.close()
    if not world:
        raise InvalidInputFile(f"{path}: the video holds no frame.")
    detected = np.array([np.all(np.isfinite(points)) for points in world])
    return TrackedVideo(
        world_landmarks=np.array(world), image_landmarks=np.array(image), detected=detected,
        handedness=np.array(labels, dtype=str), handedness_score=np.array(scores),
        fps=fps, t=np.arange(len(world)) / fps, source=str(path),
        settings=dict(used, mirrored=mirrored), mediapipe_version=version,
        track_time=np.array(times))


def read_video(path: str | Path, fps: float | None = None, mirrored: bool = False):
    """The keypoint sequence of a video (what :func:`~qpretarget.io.read_keypoints` does
    with a video file): :func:`track_video`'s world landmarks, frames without a hand
    invalid.

    Raises:
        VideoExtraNotInstalled: MediaPipe is not installed (the message says how).
        InvalidParameter: ``fps`` disagrees with the video's frame rate.

    Example (needs the video extra)::

        sequence = read_video("hand.mp4")  # as read_keypoints("hand.mp4")
    """
    tracked = track_video(path, mirrored=mirrored, progress=False)
    if fps is not None and not math.isclose(fps, tracked.fps, rel_tol=1e-6):
        raise InvalidParameter(f"{{option}}={fps} disagrees with the video's {tracked.fps} "
                               "frames per second: leave it out.", parameter="fps")
    return tracked.to_sequence()
