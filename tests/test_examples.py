"""Every example runs headless."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "examples"


@pytest.mark.parametrize("script, extra", [
    ("hand_shadow_keypoints.py", []),
    ("arm_hand_ur10_shadow.py", ["--duration", "2"]),
    ("compare_solvers.py", ["--duration", "1"]),
    ("plain_mink_pipeline.py", ["--frames", "30"]),
])
def test_example_runs_headless(script, extra):
    # The checkout first on the path, as `python -m pytest` has it for the tests themselves.
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(ROOT), *filter(None, [os.environ.get("PYTHONPATH")])]))
    completed = subprocess.run([sys.executable, str(EXAMPLES / script), "--headless", *extra],
                               capture_output=True, text=True, timeout=300, env=env)
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip()
