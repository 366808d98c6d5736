"""The qpretarget command as a user runs it."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from qpretarget.cli import main
from qpretarget.io import KeypointSequence, write_keypoints
from qpretarget.results import REQUIRED_KEYS
from qpretarget.synth import sample_hpe, slow_trajectory


def test_demo_writes_results_plot_and_summary(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--duration", "2"]) == 0
    printed = capsys.readouterr().out
    assert "fingertips" in printed and "step time" in printed
    for name in ("results.npz", "finger_errors.png", "summary.json"):
        assert (tmp_path / "demo" / name).stat().st_size > 0
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    assert summary["joint_limit_violations"] == 0
    assert np.isfinite(summary["all_joints_mm"])


@pytest.mark.parametrize("controller", ["clik-single", "clik-augmented", "clik-prioritized"])
def test_retarget_a_keypoint_file(tmp_path, capsys, controller):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    out = tmp_path / "out.npz"
    code = main(["retarget", str(source), "-o", str(out), "--controller", controller,
                 "--alpha", "0.3", "--hpe-rate", "5", "--control-rate", "200",
                 "--plot", str(tmp_path / "e.png"), "--json", str(tmp_path / "s.json"),
                 "--quiet"])
    assert code == 0
    with np.load(out) as data:
        assert set(REQUIRED_KEYS) <= set(data.files)
        settings = json.loads(str(data["settings"]))
    assert settings["controller"] == controller and settings["alpha"] == 0.3
    assert settings["control_rate"] == 200.0 and settings["hpe_rate"] == 5.0
    assert (tmp_path / "e.png").exists() and (tmp_path / "s.json").exists()


def test_retarget_pickled_frames_needs_fps(tmp_path, capsys):
    import pickle

    _, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    path = tmp_path / "frames.pkl"
    path.write_bytes(pickle.dumps(list(frames)))
    assert main(["retarget", str(path), "-o", str(tmp_path / "o.npz"), "--quiet"]) == 2
    assert "fps" in capsys.readouterr().err
    assert main(["retarget", str(path), "-o", str(tmp_path / "o.npz"), "--fps", "30",
                 "--quiet"]) == 0


def test_user_errors_exit_2_with_a_message(tmp_path, capsys):
    assert main(["retarget", str(tmp_path / "missing.npz"), "-o", "x.npz"]) == 2
    assert "qpretarget: error:" in capsys.readouterr().err
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    assert main(["retarget", str(source), "-o", "x.npz", "--model", "nope"]) == 2
    assert "shadow_ur10" in capsys.readouterr().err


def test_external_model_with_the_shipped_map(menagerie_shadow_path, tmp_path):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    assert main(["retarget", str(source), "-o", str(tmp_path / "o.npz"), "--model",
                 str(menagerie_shadow_path), "--keypoint-map", "shadow_hand_menagerie",
                 "--quiet"]) == 0


def test_listing_commands(capsys):
    assert main(["models"]) == 0
    assert "shadow_ur10" in capsys.readouterr().out
    assert main(["controllers"]) == 0
    assert "clik-prioritized" in capsys.readouterr().out


def test_module_entry_point_runs():
    completed = subprocess.run([sys.executable, "-m", "qpretarget", "--version"],
                               capture_output=True, text=True, check=True)
    assert completed.stdout.startswith("qpretarget ")


def test_retarget_with_the_one_euro_filter(tmp_path):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0, noise_std=0.002)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    out = tmp_path / "out.npz"
    assert main(["retarget", str(source), "-o", str(out), "--controller", "qp-weighted",
                 "--filter", "one-euro", "--hpe-rate", "5", "--beta", "7", "--quiet"]) == 0
    with np.load(out) as data:
        settings = json.loads(str(data["settings"]))
    assert settings["keypoint_filter"] == "OneEuroFilter"
    assert settings["filter_params"]["beta"] == 7.0
    # Set for 5 Hz: 0.3 of the cutoff that matches eq. 2's alpha 0.2 at that rate.
    assert settings["filter_params"]["min_cutoff"] == pytest.approx(0.3 * 0.2 / 0.8 / (
        2 * np.pi * 0.2))


def test_bench_options_count_before_and_after_the_subcommand(capsys):
    from qpretarget.cli import build_parser

    parser = build_parser()
    before = parser.parse_args(["bench", "--quick", "--frames", "7", "stream"])
    assert before.quick and before.frames == 7
    assert parser.parse_args(["bench", "--solver", "osqp", "step"]).solver == ["osqp"]
    assert parser.parse_args(["bench", "--quick", "step"]).quick
    # Stream-only options are refused by `bench step` instead of being ignored.
    assert main(["bench", "--frames", "5", "step"]) == 2
    assert "--frames" in capsys.readouterr().err


def test_one_euro_needs_an_alpha_below_one(tmp_path, capsys):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    assert main(["retarget", str(source), "-o", str(tmp_path / "o.npz"), "--filter",
                 "one-euro", "--alpha", "1", "--quiet"]) == 2
    assert "alpha" in capsys.readouterr().err


def test_one_euro_settings_need_the_one_euro_filter(tmp_path, capsys):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    source = write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))
    assert main(["retarget", str(source), "-o", str(tmp_path / "o.npz"), "--beta", "5",
                 "--quiet"]) == 2
    assert "--filter one-euro" in capsys.readouterr().err
