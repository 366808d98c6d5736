"""The README's examples run as written: the library's ten lines, and the --config round
trip of the command line."""

from __future__ import annotations

import contextlib
import io
import re
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np

from qpretarget.io import KeypointSequence, write_keypoints
from qpretarget.synth import sample_hpe, slow_trajectory

REPO_ROOT = Path(__file__).resolve().parents[1]


def readme_blocks(language: str) -> list[str]:
    text = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    return re.findall(rf"```{language}\n(.*?)```", text, flags=re.S)


def test_readme_python_example_runs_and_prints_the_fingertip_error(tmp_path, monkeypatch):
    blocks = readme_blocks("python")
    assert blocks, "the README lost its library example"
    example = blocks[0]
    assert len(example.strip().splitlines()) <= 10
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0)
    monkeypatch.chdir(tmp_path)
    # The file the demo writes (tests/test_cli.py checks that it does), here shorter.
    (tmp_path / "qpretarget-demo").mkdir()
    write_keypoints("qpretarget-demo/input.npz", KeypointSequence(hpe_t, frames))
    namespace: dict = {}
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(example, "README.md", "exec"), namespace)
    assert namespace["q"].shape == (30,)                  # shadow_ur10, the default
    assert np.all(np.isfinite(namespace["q"]))
    match = re.fullmatch(r"fingertip error (\d+\.\d+) mm\n", printed.getvalue())
    assert match, printed.getvalue()
    # qp-weighted on a slow hand, 3 steps a reading: well under a millimetre (measured
    # 0.06 mm); the paper's baseline scores 0.70 mm here.
    assert float(match.group(1)) < 0.5


def test_readme_config_round_trip_gives_the_same_q(tmp_path):
    """The README's three commands: a run, its settings to run.json, the run again."""
    block = next(block for block in readme_blocks("bash") if "--config run.json" in block)
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0)
    write_keypoints(tmp_path / "in.npz", KeypointSequence(hpe_t, frames))
    for line in block.strip().splitlines():
        words = shlex.split(line.split("   #")[0])
        if words[0] == "qpretarget":
            words = [sys.executable, "-m", "qpretarget", *words[1:], "--quiet"]
        elif words[0] == "python":
            words[0] = sys.executable
        completed = subprocess.run(words, cwd=tmp_path, capture_output=True, text=True,
                                   timeout=300)
        assert completed.returncode == 0, completed.stderr
    with np.load(tmp_path / "first.npz") as first, np.load(tmp_path / "again.npz") as again:
        assert np.array_equal(first["q"], again["q"])
        assert str(first["settings"]).count("quadprog") == 1


def test_readme_mink_user_example_runs_and_matches_mink():
    """The second Python block: qpretarget.solve_ik and solve_hierarchy as a mink user
    calls them. Its velocity is mink.solve_ik's (measured 1e-13 relative) and the
    hierarchy's differs from it (the posture no longer trades against the tip)."""
    import mink

    blocks = [block for block in readme_blocks("python") if "solve_hierarchy" in block]
    assert blocks, "the README lost its mink-user example"
    namespace: dict = {}
    printed = io.StringIO()
    with contextlib.redirect_stdout(printed):
        exec(compile(blocks[0], "README.md", "exec"), namespace)
    reference = mink.solve_ik(namespace["configuration"],
                              [namespace["tip"], namespace["posture"]], 0.01, "daqp")
    velocity = namespace["velocity"]
    assert np.abs(velocity - reference).max() <= 1e-9 * np.abs(reference).max()
    match = re.fullmatch(r"mink.solve_ik's velocity to (\S+) rad/s; with strict levels a "
                         r"joint moves (\d+\.\d) rad/s otherwise\n", printed.getvalue())
    assert match, printed.getvalue()
    assert float(match.group(1)) <= 1e-9 * np.abs(reference).max()
    difference = float(match.group(2))
    assert difference == float(f"{np.abs(velocity - namespace['levels']).max():.1f}")
    # The figure the README quotes beside the example is the one it prints.
    readme = (REPO_ROOT / "README.md").read_text(encoding="utf-8")
    assert f"a joint moves {difference:.1f} rad/s" in readme.replace("\n", " ")
    assert difference > 0.0


def test_readme_extension_example_adds_its_task_and_limits_to_the_controller():
    """The block of your own tasks and limits: they reach the controller's live lists, at
    the level it names, and a step runs with them."""
    blocks = [block for block in readme_blocks("python") if "extra_tasks" in block]
    assert blocks, "the README lost its example of extra tasks"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    controller = namespace["retargeter"].controller
    assert controller.user_tasks() == [namespace["wrist"]]
    assert controller.levels[namespace["wrist"]] == 1
    assert namespace["speed"] in controller.limits and len(controller.user_limits()) == 2
    q = namespace["retargeter"].step()
    assert np.all(np.isfinite(q))
