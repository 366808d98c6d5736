"""Tests of the paper evaluation: its metrics, its self-check, and the quick CLI run."""

from __future__ import annotations

import copy
import dataclasses
import json
import math

import numpy as np
import pytest
from conftest import shared_dir

from qpretarget import Retargeter
from qpretarget.apps.cli import main
from qpretarget.apps.evaluation import (
    MOVING_TIPS,
    ONE_EURO_REST_FRACTION,
    TIPS,
    EvalConfig,
    _synthetic_runs,
    check_results,
    evaluate_goals,
    format_table_one,
    one_euro_params,
    reference_points,
    run_errors,
    startup_steps,
    step_metrics,
)
from qpretarget.exceptions import InvalidParameter, UnknownFilter
from qpretarget.filters import OneEuroFilter
from qpretarget.models import load_model
from qpretarget.preprocess import Preprocessor
from qpretarget.results import RetargetResult
from qpretarget.synth import HumanHand, neutral, sample_hpe, slow_trajectory


def _result(t: np.ndarray, robot_points: np.ndarray) -> RetargetResult:
    """A run whose palm stays at the world origin, unrotated."""
    steps = len(t)
    palm = np.zeros((steps, 4, 3))
    palm[:, 1:] = np.eye(3)
    return RetargetResult(
        t=t, q=np.zeros((steps, 1)), joint_names=np.array(["j"]),
        targets=np.full((steps, 21, 3), np.nan), desired=robot_points.copy(),
        robot_points=robot_points, site_names=np.array([]), step_time=np.zeros(steps),
        hpe_t=t, keypoints=robot_points, extra={"palm_pose": palm})


def test_one_euro_rest_cutoff_is_the_stated_fraction_of_the_matched_one():
    for rate in (5.0, 2.5, 30.0):
        params = one_euro_params(rate, alpha=0.2)
        matched = params["min_cutoff"] / ONE_EURO_REST_FRACTION
        r = 2 * math.pi * matched / rate
        # At the matched cutoff the 1-euro smoothing factor is exactly eq. 2's alpha.
        assert r / (r + 1) == pytest.approx(0.2)
        OneEuroFilter(**params)  # valid settings


def test_step_metrics_measure_a_known_delay_and_spread():
    t = np.arange(0.0, 6.0, 0.01)
    step_at, delay = 3.0, 0.4
    stroke = np.array([0.0, 0.0, -0.05])
    reference = np.zeros((len(t), 21, 3))
    reference[t >= step_at] += stroke
    robot = np.zeros((len(t), 21, 3))
    robot[t >= step_at + delay] += stroke
    # Alternating +-1 mm on every fingertip while still: an RMS spread of 1 mm.
    wobble = np.where(np.arange(len(t)) % 2 == 0, 1e-3, -1e-3)
    still = t < step_at
    robot[still, :, 0] += wobble[still, None]
    metrics = step_metrics(_result(t, robot), reference, step_at, settle_from=1.0)
    assert metrics["lag_s"] == pytest.approx(delay, abs=0.011)
    assert metrics["jitter_mm"] == pytest.approx(1.0, rel=0.02)
    assert metrics["jitter_speed_mm_s"] == pytest.approx(200.0, rel=0.02)
    assert metrics["final_progress"] == pytest.approx(1.0)
    assert len(MOVING_TIPS) == 4 and len(TIPS) == 5


def test_step_metrics_give_nan_when_the_robot_never_gets_halfway():
    t = np.arange(0.0, 4.0, 0.01)
    reference = np.zeros((len(t), 21, 3))
    reference[t >= 2.0, :, 2] = -0.05
    robot = np.zeros((len(t), 21, 3))
    robot[t >= 2.0, :, 2] = -0.02  # 40 % of the way
    metrics = step_metrics(_result(t, robot), reference, 2.0, settle_from=1.0)
    assert math.isnan(metrics["lag_s"])
    assert metrics["final_progress"] == pytest.approx(0.4)


def test_reference_points_interpolate_the_unfiltered_scaled_stream():
    robot = load_model("shadow_hand")
    preprocessor = Preprocessor(robot)
    hand = HumanHand()
    frames = np.stack([hand.keypoints(neutral()), hand.keypoints(neutral() * 0.5)])
    t = np.array([0.0, 1.0])
    control_t = np.array([0.0, 0.5, 1.0, 2.0])
    result = _result(control_t, np.zeros((4, 21, 3)))
    points = reference_points(result, preprocessor, t, frames)
    middle = preprocessor.hand_points(0.5 * (frames[0] + frames[1]))
    np.testing.assert_allclose(points[1], middle, atol=1e-12)
    np.testing.assert_allclose(points[3], preprocessor.hand_points(frames[1]), atol=1e-12)


def test_reference_points_interpolate_between_the_right_readings_and_hold_the_ends():
    """Three readings, unevenly spaced: a control step between two is the linear blend of
    those two (by its time), one after the last holds the last; a stream of one reading
    holds it throughout."""
    preprocessor = Preprocessor(load_model("shadow_hand"))
    hand = HumanHand()
    frames = np.stack([hand.keypoints(neutral()), hand.keypoints(neutral() * 0.5),
                       hand.keypoints(neutral() * 0.2)])
    t = np.array([0.0, 1.0, 3.0])
    control_t = np.array([0.0, 0.25, 1.0, 2.5, 3.0, 4.0])
    points = reference_points(_result(control_t, np.zeros((6, 21, 3))), preprocessor, t,
                              frames)
    expected = [frames[0], 0.75 * frames[0] + 0.25 * frames[1], frames[1],
                0.25 * frames[1] + 0.75 * frames[2], frames[2], frames[2]]
    for k, frame in enumerate(expected):
        np.testing.assert_allclose(points[k], preprocessor.hand_points(frame), atol=1e-12,
                                   err_msg=f"control step {k} at t = {control_t[k]}")
    single = reference_points(_result(control_t[:3], np.zeros((3, 21, 3))), preprocessor,
                              t[1:2], frames[1:2])
    np.testing.assert_allclose(single, np.repeat(preprocessor.hand_points(frames[1])[None], 3,
                                                 axis=0), atol=1e-12)


def test_table_one_keeps_seed_zeros_run_against_its_reference():
    """The run kept for the figures is seed 0's, its desired points the reference."""
    robot = load_model("shadow_hand")
    config = EvalConfig(model="shadow_hand", duration=0.5, seeds=2)
    keep: dict = {}
    runs = _synthetic_runs(robot, config, "slow", 5.0, 0.2, "clik-single", keep=keep)
    kept = keep["clik-single"]
    again = run_errors(dataclasses.replace(kept, desired=kept.desired), kept.desired)
    assert again["all_joints_mm"] == pytest.approx(runs[0]["all_joints_mm"], rel=1e-12)
    assert runs[0]["all_joints_mm"] != pytest.approx(runs[1]["all_joints_mm"], rel=1e-6)


def test_run_errors_are_against_the_reference_and_the_target_errors_against_the_targets():
    """The paper's errors are the distances to the unfiltered reference; the ``target_``
    ones to the filtered targets the controller was given (``desired``)."""
    t = np.arange(5) * 0.1
    points = np.tile(HumanHand().keypoints(neutral()), (5, 1, 1))
    result = _result(t, points)  # the robot exactly on its targets
    reference = points + [0.0, 0.002, 0.0]  # 2 mm off every point
    errors = run_errors(result, reference)
    assert errors["all_joints_mm"] == pytest.approx(2.0)
    assert errors["fingertips_mm"] == pytest.approx(2.0)
    assert errors["dips_mm"] == pytest.approx(2.0)
    assert errors["target_all_joints_mm"] == pytest.approx(0.0, abs=1e-9)
    assert errors["target_fingertips_mm"] == pytest.approx(0.0, abs=1e-9)
    assert run_errors(result, None)["all_joints_mm"] == pytest.approx(0.0, abs=1e-9)


def test_the_synthetic_runs_measure_against_the_true_motion_not_the_filtered_targets():
    """Table I's errors (a heavy filter, alpha 0.1, at 5 Hz) include the filter's lag
    behind the true motion: against the filtered targets the same run is far closer."""
    robot = load_model("shadow_ur10")
    config = EvalConfig(duration=2.0, seeds=1)
    [run] = _synthetic_runs(robot, config, "slow", 5.0, 0.1, "clik-prioritized")
    # Measured: 41.4 mm against the truth, 7.6 mm against the targets (2 s, so the
    # start-up from the home pose weighs in both).
    assert run["all_joints_mm"] > 3.0 * run["target_all_joints_mm"]
    assert run["all_joints_mm"] - run["target_all_joints_mm"] > 20.0


def test_a_retargeter_runs_with_the_one_euro_filter_and_checks_its_arguments():
    motion = slow_trajectory(duration=1.0, wrist_motion=True)
    hpe_t, frames = sample_hpe(motion, rate=10.0, noise_std=0.002)
    retargeter = Retargeter("shadow_hand", controller="qp-weighted",
                            keypoint_filter="one-euro", filter_params=one_euro_params(10.0))
    result = retargeter.run(hpe_t, frames)
    assert np.all(np.isfinite(result.q))
    assert result.settings["keypoint_filter"] == "OneEuroFilter"
    with pytest.raises(InvalidParameter, match="takes only alpha"):
        Retargeter("shadow_hand", keypoint_filter="lowpass", filter_params={"beta": 1.0})
    with pytest.raises(InvalidParameter, match="filter_params"):
        Retargeter("shadow_hand", keypoint_filter="one-euro", filter_params={"alpha": 0.2})
    with pytest.raises(UnknownFilter, match="one-euro"):
        Retargeter("shadow_hand", keypoint_filter="kalman")


def _tiny_results() -> dict:
    row = {"all_joints_mm": 2.0, "fingertips_mm": 1.0, "dips_mm": 1.5,
           "target_all_joints_mm": 1.0, "target_fingertips_mm": 0.5, "target_dips_mm": 0.7,
           "step_median_us": 100.0, "all_joints_std_mm": 0.0,
           "per_finger_mm": dict.fromkeys(("thumb", "index", "middle", "ring", "little"), 8.0),
           "violations": 0, "max_violation_rad": 0.0, "clamped_steps": 0,
           "failed_solves": 0, "seeds": [{"all_joints_mm": 2.0, "fingertips_mm": 1.0,
                                          "dips_mm": 1.5}]}
    table1 = []
    for method, tips in (("clik-prioritized", 2.0), ("qp-weighted", 1.0)):
        table1.append({"trajectory": "slow", "hpe_rate": 5.0, "alpha": 0.2, "method": method,
                       **copy.deepcopy(row), "fingertips_mm": tips})
    table2 = [{"method": m, **copy.deepcopy(row)} for m in ("qp-hierarchy", "qp-tips-only")]
    table2[0]["dips_mm"] = 1.0
    lag = [{"filter": "lowpass alpha 0.2", "hpe_rate": 5.0, "method": "qp-hierarchy",
            "lag_s": 0.6, "jitter_mm": 1.0, "jitter_speed_mm_s": 5.0, "final_progress": 1.0,
            "lag_runs_s": [0.6]},
           {"filter": "one-euro", "hpe_rate": 5.0, "method": "qp-hierarchy",
            "lag_s": 0.1, "jitter_mm": 0.9, "jitter_speed_mm_s": 5.0, "final_progress": 1.0,
            "lag_runs_s": [0.1]}]
    return {"table_i": table1, "table_ii": table2, "lag": lag, "real": None,
            "settings": {"step_window_s": 4.0}}


def test_goals_are_judged_from_the_numbers():
    results = _tiny_results()
    assert [goal["met"] for goal in evaluate_goals(results)] == [True, True, True]
    results["table_i"][1]["fingertips_mm"] = 3.0  # the QP controller now loses
    results["lag"][1]["jitter_mm"] = 1.1  # and the better filter is noisier
    assert [goal["met"] for goal in evaluate_goals(results)] == [False, True, False]


def test_goals_are_judged_against_the_preset_too():
    results = _tiny_results()
    preset = copy.deepcopy(results["table_i"][0])
    preset["method"] = "clik-prioritized:paper"
    results["table_i"].append(preset)
    goals = evaluate_goals(results)
    assert [goal["met"] for goal in goals] == [True, True, True, True]
    assert "clik-prioritized:paper" in goals[1]["goal"]
    preset["fingertips_mm"] = 0.9                 # the preset now beats qp-weighted (1.0)
    goals = evaluate_goals(results)
    assert [goal["met"] for goal in goals] == [True, False, True, True]
    assert "worse: synthetic qp-weighted slow 5 Hz alpha 0.2: 1.00 vs 0.90 mm" in \
        goals[1]["evidence"]


def test_startup_counts_the_steps_until_the_tip_error_falls_a_tenth():
    t = np.arange(8) * 0.05
    robot_points = np.zeros((8, 21, 3))
    targets = np.full((8, 21, 3), np.nan)
    targets[2:, TIPS] = 0.0                          # targets from the third step on
    targets[2:, TIPS, 0] = np.array([10.0, 10.0, 9.5, 9.2, 8.9, 5.0])[:, None] * 1e-3
    result = _result(t, robot_points)
    result.targets = targets
    assert startup_steps(result) == 4               # 8.9 mm is the first <= 9 mm
    assert startup_steps(result, fall=0.5) == 5
    result.targets[:] = np.nan
    assert startup_steps(result) == 0
    flat = _result(t, robot_points)
    flat.targets = np.zeros((8, 21, 3))
    flat.targets[:, TIPS, 1] = 1e-3                 # never falls: every step counted
    assert startup_steps(flat) == 8

def test_the_self_check_finds_inconsistent_numbers():
    results = _tiny_results()
    assert check_results(results) == []
    results["table_i"][0]["all_joints_mm"] = 2.5  # no longer the mean of its seeds
    results["table_ii"][0]["violations"] = 3
    results["lag"][0]["lag_s"] = float("nan")
    problems = " | ".join(check_results(results))
    assert "mean of the seeds" in problems and "per-finger sums" in problems
    assert "violations" in problems and "is nan" in problems


def test_table_one_puts_the_paper_beside_the_clik_row():
    text = format_table_one(_tiny_results()["table_i"])
    assert "| slow | 5 Hz | paper (their data) | 17.54 |" in text
    assert "| slow | 5 Hz | qp-weighted | 2.00 |" in text


def test_quick_config_keeps_every_table():
    quick, full = EvalConfig.quick(), EvalConfig()
    assert quick.alphas == full.alphas and quick.hpe_rates == full.hpe_rates
    assert quick.trajectories == full.trajectories and quick.seeds == 1


@pytest.mark.long
def test_eval_paper_quick_writes_a_consistent_report(tmp_path, capsys):
    """The CI run of ``qpretarget eval paper --quick`` (real tables when ../shared is there)."""
    out = tmp_path / "eval"
    root = shared_dir()
    landmarks = root / "data" / "human_hand_video_landmarks.npz" if root else None
    has_real = landmarks is not None and landmarks.is_file()
    code = main(["eval", "paper", "--quick", "--out", str(out), "--quiet",
                 "--landmarks", str(landmarks) if has_real else "none"])
    printed = capsys.readouterr().out
    assert code == 0, printed
    results = json.loads((out / "results.json").read_text())
    assert results["problems"] == []
    report = (out / "report.md").read_text()
    for name in results["figures"].values():
        assert (out / name).stat().st_size > 0
        assert f"]({name})" in report
    # Every Table I cell of the report is the number of results.json.
    assert format_table_one(results["table_i"]) in report
    assert len(results["table_i"]) == 4 * 2 * 2 * 5
    assert {row["method"] for row in results["table_ii"]} >= {
        "clik-single", "qp-hierarchy", "qp-tips-only", "clik-single:paper",
        "clik-augmented:paper", "clik-prioritized:paper"}
    # The preset's rows are beside ours everywhere, with the paper's numbers.
    preset = [row for row in results["table_i"] if row["method"] == "clik-prioritized:paper"]
    assert len(preset) == 16 and all(row["paper_all_joints_mm"] for row in preset)
    assert {row["method"] for row in results["lag"]} >= {"clik-prioritized:paper"}
    assert "slow clik-prioritized:paper" in results["figures"]
    assert set(results["preset"]) == {"clik-prioritized", "clik-prioritized:paper"}
    assert results["preset"]["clik-prioritized:paper"]["control_rate"] == pytest.approx(20.0)
    assert any("clik-prioritized:paper (the authors' settings" in goal["goal"]
               for goal in results["goals"])
    assert "## The baseline as the authors ran it" in report
    if has_real:
        assert results["real"]["frames"] > 100
        assert "## Real landmarks" in report
    else:
        assert results["real"] is None
    # The verdicts follow from the numbers written beside them.
    assert evaluate_goals(results) == results["goals"]
    assert all(f"**{'met' if goal['met'] else 'NOT met'}**: {goal['goal']}" in report
               for goal in results["goals"])
    assert "self-check: ok" in printed


def test_a_slow_creep_while_still_is_not_jitter():
    t = np.arange(0.0, 4.0, 0.01)
    robot = np.zeros((len(t), 21, 3))
    robot[:, :, 1] = 0.002 * t[:, None]  # 2 mm/s of steady convergence, no noise
    reference = np.zeros((len(t), 21, 3))
    reference[t >= 3.0, :, 2] = -0.05
    metrics = step_metrics(_result(t, robot), reference, 3.0, settle_from=1.0)
    assert metrics["jitter_mm"] < 1e-9


def test_config_and_method_mistakes_are_refused_before_any_run(tmp_path):
    from qpretarget.apps.evaluation import make_retargeter
    from qpretarget.exceptions import InputFileNotFound

    with pytest.raises(InvalidParameter, match="seeds"):
        EvalConfig(seeds=0)
    with pytest.raises(InputFileNotFound, match="--landmarks none"):
        EvalConfig.quick(landmarks=str(tmp_path / "missing.npz"))
    robot = load_model("shadow_hand")
    with pytest.raises(InvalidParameter, match="Unknown method"):
        make_retargeter(robot, "qp-magic", 0.2, 100.0)
    with pytest.raises(InvalidParameter, match="needs hpe_rate"):
        make_retargeter(robot, "qp-weighted+one-euro", 0.2, 100.0)
    with pytest.raises(InvalidParameter, match=r"\(0, 1\)"):
        one_euro_params(5.0, alpha=1.0)


def test_a_retargeter_runs_two_recordings_one_after_the_other():
    motion = slow_trajectory(duration=1.0)
    hpe_t, frames = sample_hpe(motion, rate=10.0, noise_std=0.002)
    retargeter = Retargeter("shadow_hand", controller="qp-weighted",
                            keypoint_filter="one-euro", filter_params=one_euro_params(10.0))
    first = retargeter.run(hpe_t, frames)
    retargeter.reset()
    second = retargeter.run(hpe_t, frames)  # the same time stamps again: a fresh filter
    np.testing.assert_allclose(second.q, first.q, atol=1e-12)
