"""Video in: ``qpretarget track`` against the shared landmarks, ``retarget VIDEO.mp4``, the
live mode on a video standing in for a camera, and the error without the video extra."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np
from conftest import import_or_skip, out_settings, shared_file

from qpretarget.apps.cli import main
from qpretarget.apps.live import VideoCamera
from qpretarget.video import handedness

INSTALL = 'pip install "qpretarget[video]" (CI: the numpy-1.26 stage)'


def _clip(tmp_path: Path, frames: int = 30, source: Path | None = None) -> Path:
    """A short .mp4: the first ``frames`` frames of ``source``, or grey frames."""
    import imageio.v3 as iio

    if source is None:
        images = np.full((frames, 64, 64, 3), 128, dtype=np.uint8)
    else:
        images = np.stack([frame for _, frame in zip(range(frames), iio.imiter(
            source, plugin="FFMPEG"), strict=False)])
    path = tmp_path / "clip.mp4"
    iio.imwrite(path, images, plugin="FFMPEG", fps=30, codec="libx264", quality=10,
                macro_block_size=1)
    return path


def test_mediapipe_labels_are_turned_into_the_hand_used():
    # MediaPipe assumes a mirror image: in an ordinary video, "Left" is the right hand.
    assert [handedness(label) for label in ("Left", "Right", "", "None")] == [
        "right", "left", "", ""]
    assert [handedness(label, mirrored=True) for label in ("Left", "Right")] == [
        "left", "right"]


def test_a_video_without_the_extra_says_how_to_install_it(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # as if not installed
    video = tmp_path / "hand.mp4"
    video.write_bytes(b"\0" * 16)
    assert main(["retarget", str(video), "-o", str(tmp_path / "out.npz")]) == 2
    error = capsys.readouterr().err
    assert 'install the video extra with `pip install "qpretarget[video]"`' in error
    assert "Traceback" not in error and len(error.strip().splitlines()) == 1
    assert main(["track", str(video), "-o", str(tmp_path / "kp.npz")]) == 2
    assert 'pip install "qpretarget[video]"' in capsys.readouterr().err


def test_the_stand_in_camera_drops_the_frames_it_was_too_slow_for(tmp_path):
    camera = VideoCamera(_clip(tmp_path, frames=30))
    assert camera.fps == 30.0
    frame, index, dropped = camera.read()
    assert frame is not None and (index, dropped) == (0, 0)
    time.sleep(0.2)  # six frame periods at least: a camera would have moved on
    frame, index, dropped = camera.read()
    assert frame is not None and dropped >= 5 and index == dropped + 1
    assert camera.dropped == dropped
    time.sleep(2.0)  # past the end: the frames left went by unread
    frame, last, _ = camera.read()
    assert frame is None and last == 30
    assert camera.dropped == 30 - 2  # every frame but the two read


def test_track_matches_the_shared_landmarks(tmp_path, capsys):
    import_or_skip("mediapipe", INSTALL)
    video = shared_file("data", "human_hand_video.mp4")
    reference = np.load(shared_file("data", "human_hand_video_landmarks.npz"))
    frames = 90
    out = tmp_path / "kp.npz"
    assert main(["track", str(video), "-o", str(out), "--frames", str(frames), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "detection rate 100.0%" in printed and "hand: right" in printed
    with np.load(out) as tracked:
        assert tracked["world_landmarks"].shape == (frames, 21, 3)
        assert tracked["detected"].all() and tracked["valid"].all()
        assert set(tracked["handedness"]) == {"right"}
        assert float(tracked["fps"]) == 30.0
        np.testing.assert_allclose(tracked["t"], np.arange(frames) / 30.0)
        both = tracked["detected"] & reference["detected"][:frames]
        distance = np.linalg.norm(tracked["world_landmarks"][both]
                                  - reference["world_landmarks"][:frames][both], axis=-1)
        image = np.linalg.norm(tracked["image_landmarks"][both, :, :2]
                               - reference["image_landmarks"][:frames][both, :, :2], axis=-1)
    # The same MediaPipe release and settings: sub-millimetre (measured 0.2 mm median,
    # 0.7 mm p95 on these frames); XNNPACK's arithmetic is not bit-stable across machines.
    assert np.median(distance) < 1e-3 and np.percentile(distance, 95) < 3e-3
    assert np.median(image) < 2e-3  # of the image width: about 2.5 pixels


def test_retarget_and_live_take_a_video(tmp_path, capsys):
    import_or_skip("mediapipe", INSTALL)
    clip = _clip(tmp_path, frames=20, source=shared_file("data", "human_hand_video.mp4"))
    out = tmp_path / "out.npz"
    assert main(["retarget", str(clip), "-o", str(out), "--model", "shadow_hand",
                 "--quiet"]) == 0
    settings = out_settings(out)
    assert settings["input"] == str(clip)
    assert settings["readings_used"] == 20
    capsys.readouterr()
    report_path = tmp_path / "live.json"
    assert main(["live", "--video", str(clip), "--model", "shadow_hand", "--no-viewer",
                 "--json", str(report_path)]) == 0
    printed = capsys.readouterr().out
    assert "viewer: off (--no-viewer)" in printed
    report = json.loads(report_path.read_text())
    assert report["frames"] + report["dropped"] == 20
    assert report["frames"] - report["no_hand"] >= 1
    assert set(report["latency"]) == {"capture", "mediapipe", "retarget", "total"}
    for stage in ("capture", "mediapipe", "retarget"):
        assert 0 < report["latency"][stage]["median_ms"] <= report["latency"]["total"]["max_ms"]
    for stage in ("capture", "mediapipe", "retarget", "total"):
        assert stage in printed
