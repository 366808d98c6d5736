"""The CLIK baseline as the authors ran it: ``CLIKConfig.paper()`` and ``--preset paper``.

The preset's settings are those of the authors' released code (``paper-notes.md`` items
11-16); each must survive every way a configuration travels (dict, JSON, a saved file, an
OUT.npz ``settings`` fed back through ``--config``) and reach the run: the Retargeter's
20 Hz loop and palm-pose blend, the controller's variants, the CLI, the demo, the stream
benchmark and the evaluation.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from conftest import out_q, out_settings

from qpretarget import Retargeter
from qpretarget.apps.bench_stream import bench_stream, format_stream_rows, preset_steps
from qpretarget.apps.bench_stream import synthetic_stream as bench_synthetic_stream
from qpretarget.apps.cli import main
from qpretarget.apps.evaluation import METHODS, make_retargeter, paper_table_ii
from qpretarget.config import CLIK_PRESETS, CLIKConfig, RetargeterConfig
from qpretarget.control import make_controller
from qpretarget.control.pseudo_inverse import TowardMiddleWeighting
from qpretarget.exceptions import InvalidParameter
from qpretarget.filters import LinearQuaternionPoseFilter, PoseLowPassFilter
from qpretarget.io import KeypointSequence, write_keypoints
from qpretarget.models import load_model
from qpretarget.synth import sample_hpe, slow_trajectory


@pytest.fixture
def keypoint_file(tmp_path):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0, wrist_motion=True), rate=5.0,
                               noise_std=0.002)
    return write_keypoints(tmp_path / "input.npz", KeypointSequence(hpe_t, frames))


def test_the_preset_holds_the_authors_settings():
    preset = CLIKConfig.paper()
    assert CLIK_PRESETS["paper"]() == preset
    assert preset.control_rate == 20.0                  # item 11: sampling time 0.05 s
    assert preset.gain == 2.0                           # item 12: K = 2 I
    assert preset.damping ** 2 == pytest.approx(1e-5, rel=1e-12)   # W2 = 1e-5 I = lambda^2 I
    assert preset.damping_mode == "constant"
    assert preset.feed_forward is True                  # item 13
    assert preset.prioritization == "as-coded"          # item 14
    assert preset.weighting_rule == "toward-middle"     # item 15
    assert preset.first_weighting == "growing"          # their zero initial velocity
    assert preset.joint_limit_weighting is True
    assert preset.pose_blend == "linear"                # item 16
    # Our defaults are still the paper's text with its errata fixed.
    default = CLIKConfig()
    assert (default.prioritization, default.weighting_rule, default.feed_forward,
            default.damping_mode, default.control_rate, default.pose_blend) == (
        "textbook", "gradient-growth", False, "constant", None, "slerp")


def test_the_preset_round_trips_through_dict_json_and_file(tmp_path):
    preset = CLIKConfig.paper()
    data = preset.to_dict()
    assert data["prioritization"] == "as-coded" and data["control_rate"] == 20.0
    assert CLIKConfig.from_dict(data) == preset
    assert CLIKConfig.from_json(preset.to_json()) == preset
    assert json.loads(preset.to_json())["damping"] == math.sqrt(1e-5)   # repr-exact
    assert CLIKConfig.load(preset.save(tmp_path / "paper.json")) == preset
    config = RetargeterConfig(controller="clik-prioritized", controller_config=preset)
    assert RetargeterConfig.from_json(config.to_json()) == config
    assert RetargeterConfig.from_dict(config.to_dict()).controller_config == preset
    # A changed field is checked again, and travels too.
    changed = preset.replace(control_rate=None, pose_blend="slerp")
    assert CLIKConfig.from_json(changed.to_json()) == changed
    with pytest.raises(InvalidParameter):
        preset.replace(prioritization="textbok")


def test_a_retargeter_with_the_preset_runs_the_authors_loop(keypoint_file):
    from qpretarget.io import read_keypoints

    sequence = read_keypoints(keypoint_file)
    config = RetargeterConfig(controller="clik-prioritized", controller_config=CLIKConfig.paper())
    retargeter = Retargeter(config=config)
    assert retargeter.control_rate == 20.0 and retargeter.dt == 0.05
    assert type(retargeter.preprocessor.pose_filter) is LinearQuaternionPoseFilter
    assert type(retargeter.controller.weighting) is TowardMiddleWeighting
    assert retargeter.controller.feed_forward
    result = retargeter.run(sequence.t, sequence.keypoints)
    np.testing.assert_allclose(np.diff(result.t), 0.05)
    assert result.settings["control_rate"] == 20.0
    assert result.settings["config"]["controller_config"] == CLIKConfig.paper().to_dict()
    # Without the preset: the Retargeter's own rate and the slerp filter.
    plain = Retargeter(controller="clik-prioritized")
    assert plain.control_rate == 100.0
    assert type(plain.preprocessor.pose_filter) is PoseLowPassFilter


def test_retarget_preset_and_its_settings_fed_back_reproduce_q(tmp_path, keypoint_file):
    first = tmp_path / "first.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(first), "--quiet",
                 "--preset", "paper"]) == 0
    settings = out_settings(first)
    assert settings["controller"] == "clik-prioritized" and settings["control_rate"] == 20.0
    assert settings["config"]["controller_config"] == CLIKConfig.paper().to_dict()
    saved = tmp_path / "run.json"
    saved.write_text(json.dumps(settings))             # the whole settings, as the README
    again = tmp_path / "again.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(again), "--quiet",
                 "--config", str(saved)]) == 0
    assert out_settings(again)["config"] == settings["config"]
    assert np.array_equal(out_q(again), out_q(first))
    # Our default baseline over the same span steps at 100 Hz: five steps to each of 20 Hz.
    plain = tmp_path / "plain.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(plain), "--quiet",
                 "--controller", "clik-prioritized"]) == 0
    assert len(out_q(plain)) - 1 == 5 * (len(out_q(first)) - 1)


def test_retarget_preset_with_other_flags(tmp_path, keypoint_file, capsys):
    out = tmp_path / "single.npz"
    assert main(["retarget", str(keypoint_file), "-o", str(out), "--quiet", "--preset", "paper",
                 "--controller", "clik-single", "--control-rate", "50"]) == 0
    config = out_settings(out)["config"]
    assert config["controller"] == "clik-single"
    assert config["controller_config"] == CLIKConfig.paper().replace(control_rate=50.0).to_dict()
    assert out_settings(out)["control_rate"] == 50.0
    capsys.readouterr()
    code = main(["retarget", str(keypoint_file), "-o", str(out), "--quiet", "--preset", "paper",
                 "--controller", "qp-weighted"])
    assert code == 2
    assert "--preset paper is a preset of the CLIK baseline" in capsys.readouterr().err


def test_demo_prints_the_preset_as_the_baseline_row(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path / "demo"), "--duration", "2",
                 "--preset", "paper"]) == 0
    printed = capsys.readouterr().out
    table = printed.split("side by side")[1].splitlines()
    rows = [line.split()[0] for line in table[1:] if line.startswith(("clik", "qp"))]
    assert rows == ["clik-prioritized:paper", "qp-weighted"]
    assert "with --preset paper" in printed


def test_bench_stream_runs_the_clik_rows_with_the_preset_at_its_rate():
    stream = bench_synthetic_stream(frames=9)           # 30 Hz
    report = bench_stream(stream, controllers=["clik-prioritized"], solvers=["daqp"],
                          iterations=2, peers=False, preset="paper")
    row = next(r for r in report.rows if r["controller"] == "clik-prioritized")
    assert row["preset"] == "paper"
    # 20 Hz on a 30 Hz stream: steps 1, 1, 0 per frame; 6 in 9 frames.
    assert preset_steps(9, 30.0, 20.0).tolist() == [1, 1, 0] * 3
    assert row["steps"] == 6 and row["steps_per_frame"] == pytest.approx(6 / 9)
    assert "| clik-prioritized:paper | - |" in format_stream_rows(report.rows)
    baseline = next(r for r in report.rows if r["controller"] == "mink-ik")
    assert baseline["preset"] is None and baseline["steps"] == 18
    with pytest.raises(InvalidParameter, match="Unknown preset"):
        bench_stream(stream, controllers=["clik-single"], peers=False, preset="theirs")


def test_the_evaluation_runs_every_clik_mode_with_the_preset():
    robot = load_model("shadow_hand")
    for mode in ("clik-single", "clik-augmented", "clik-prioritized"):
        label = f"{mode}:paper"
        assert METHODS[label] == (mode, CLIKConfig.paper())
        assert paper_table_ii(label) == paper_table_ii(mode) is not None
        retargeter = make_retargeter(robot, label, 0.3, 100.0)
        assert retargeter.controller.name == mode
        assert retargeter.controller.config == CLIKConfig.paper()
        assert retargeter.control_rate == 20.0 and retargeter.config.alpha == 0.3
        assert type(retargeter.preprocessor.pose_filter) is LinearQuaternionPoseFilter
    with_filter = make_retargeter(robot, "clik-prioritized:paper+one-euro", 0.2, 100.0,
                                  hpe_rate=5.0)
    assert type(with_filter.preprocessor.keypoint_filter).__name__ == "OneEuroFilter"
    assert with_filter.control_rate == 20.0


def test_the_preset_controller_is_built_from_its_config_alone():
    robot = load_model("shadow_hand")
    controller = make_controller("clik-prioritized", robot, CLIKConfig.paper())
    assert controller.gain == 2.0 and controller.damping == math.sqrt(1e-5)
    assert controller.config == CLIKConfig.paper()
