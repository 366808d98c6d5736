"""Every example runs headless; the viewer example paces itself, and without a display it
says so, runs headless and leaves no file behind."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from qpretarget.io import KeypointSequence, write_keypoints
from qpretarget.synth import sample_hpe, slow_trajectory

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


def _env(**changes: str | None) -> dict[str, str]:
    # The checkout first on the path, as `python -m pytest` has it for the tests themselves.
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    for name, value in changes.items():
        if value is None:
            env.pop(name, None)
        else:
            env[name] = value
    return env


def _run(script: str, *args: str, cwd: Path | None = None, **env: str | None):
    return subprocess.run([sys.executable, str(EXAMPLES / script), *args], capture_output=True,
                          text=True, timeout=300, env=_env(**env), cwd=cwd)


@pytest.mark.parametrize("script, extra", [
    ("hand_shadow_keypoints.py", []),
    ("arm_hand_ur10_shadow.py", ["--duration", "2"]),
    ("compare_solvers.py", ["--duration", "1"]),
    ("plain_mink_pipeline.py", ["--frames", "30"]),
    ("extend_controller.py", []),
])
def test_example_runs_headless(script, extra):
    completed = _run(script, "--headless", *extra)
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip()


@pytest.fixture
def short_input(tmp_path_factory) -> Path:
    """A 1.5 s keypoint file at 30 Hz, outside the folder the example runs in."""
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.5), rate=30.0, noise_std=0.001)
    return write_keypoints(tmp_path_factory.mktemp("input") / "keypoints.npz",
                           KeypointSequence(hpe_t, frames))


def test_viewer_example_without_a_display_runs_headless_and_leaves_no_file(tmp_path,
                                                                            short_input):
    completed = _run("hand_shadow_keypoints.py", str(short_input), cwd=tmp_path,
                     DISPLAY=None, WAYLAND_DISPLAY=None)
    assert completed.returncode == 0, completed.stderr
    assert "no viewer, running headless: No display" in completed.stdout
    assert "Traceback" not in completed.stderr
    assert list(tmp_path.iterdir()) == []  # no MUJOCO_LOG.TXT, nothing else


def test_viewer_example_paces_itself_in_real_time(tmp_path, short_input):
    paced = _run("hand_shadow_keypoints.py", str(short_input), "--headless", "--realtime",
                 cwd=tmp_path)
    fast = _run("hand_shadow_keypoints.py", str(short_input), "--headless", cwd=tmp_path)
    assert paced.returncode == fast.returncode == 0, paced.stderr + fast.stderr

    def wall_and_motion(stdout: str) -> tuple[float, float]:
        found = re.search(r"([\d.]+) s of wall time for ([\d.]+) s of motion", stdout)
        assert found, stdout
        return float(found.group(1)), float(found.group(2))

    wall, motion = wall_and_motion(paced.stdout)
    assert motion == pytest.approx(1.5, abs=0.05)
    assert motion - 0.05 <= wall <= motion + 1.0  # one frame per frame period
    assert wall_and_motion(fast.stdout)[0] < wall
