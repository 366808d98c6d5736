"""The pre-processing chain and the Retargeter end to end, and the results-file contract."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qpretarget import Retargeter, RetargetResult
from qpretarget.exceptions import InvalidKeypoints, InvalidParameter, UnknownController
from qpretarget.keypoints import FINGER_CHAINS, PALM_INDICES
from qpretarget.metrics import summarize
from qpretarget.models import load_model
from qpretarget.preprocess import Preprocessor
from qpretarget.results import REQUIRED_KEYS
from qpretarget.synth import HumanHand, fist, sample_hpe, slow_trajectory

CLIK = ["clik-single", "clik-augmented", "clik-prioritized"]


@pytest.fixture(scope="module")
def hand():
    return load_model("shadow_hand")


def test_robot_points_seen_from_any_similarity_give_the_robot_targets(hand):
    """Umeyama removes a camera's rotation, translation and scale; scaling is then exact."""
    robot_points = hand.hand_frame_keypoints()
    rotation = Rotation.from_rotvec([0.3, -1.2, 0.7]).as_matrix()
    seen = 1.3 * robot_points @ rotation.T + [0.4, -0.2, 1.1]
    targets = Preprocessor(hand, alpha=1.0).process(seen)
    np.testing.assert_allclose(targets.hand_points, robot_points, atol=1e-9)


def test_scaled_targets_keep_robot_link_lengths(hand):
    human = HumanHand().keypoints(fist())
    targets = Preprocessor(hand, alpha=1.0).process(human).hand_points
    robot = hand.hand_frame_keypoints()
    for chain in FINGER_CHAINS.values():
        chain = list(chain)
        np.testing.assert_allclose(np.linalg.norm(np.diff(targets[chain], axis=0), axis=1),
                                   np.linalg.norm(np.diff(robot[chain], axis=0), axis=1),
                                   atol=1e-12)
        np.testing.assert_allclose(targets[chain[0]], robot[chain[0]], atol=1e-12)


def test_palm_pose_is_calibrated_on_the_first_reading_then_follows(hand):
    pre = Preprocessor(hand, alpha=1.0)
    human = HumanHand().keypoints(fist())
    first = pre.process(human)
    np.testing.assert_allclose(first.palm_position, pre.home_palm_pose[0], atol=1e-9)
    np.testing.assert_allclose(first.palm_rotation, pre.home_palm_pose[1], atol=1e-9)
    moved = pre.process(human + [0.0, 0.05, 0.0])
    assert abs(np.linalg.norm(moved.palm_position - first.palm_position) - 0.05) < 1e-9


def test_low_pass_filter_is_applied_per_reading(hand):
    pre = Preprocessor(hand, alpha=0.2)
    human = HumanHand().keypoints(fist())
    pre.process(human)
    shifted = pre.process(human + [0.0, 0.1, 0.0])
    # Palm points move rigidly, so the filtered palm moves by alpha * 0.1 m, and the
    # pose filter applies alpha once more.
    assert abs(np.linalg.norm(shifted.palm_position - pre.home_palm_pose[0]) - 0.2 * 0.2 * 0.1) \
        < 1e-9


def test_non_finite_frames_are_skipped_counted_and_last_targets_kept(hand):
    retargeter = Retargeter(hand, controller="clik-single")
    human = HumanHand().keypoints(fist())
    assert retargeter.update(human)
    kept = retargeter.targets.hand_points.copy()
    broken = human.copy()
    broken[7, 1] = np.nan
    assert not retargeter.update(broken)
    assert retargeter.preprocessor.stats.skipped_non_finite == 1
    np.testing.assert_array_equal(retargeter.targets.hand_points, kept)
    assert np.all(np.isfinite(retargeter.step()))


def test_millimetre_frames_are_refused(hand):
    retargeter = Retargeter(hand)
    with pytest.raises(InvalidKeypoints, match="millimetres"):
        retargeter.update(HumanHand().keypoints(fist()) * 1000.0)


def test_collinear_palm_is_a_clear_error(hand):
    from qpretarget.exceptions import DegeneratePointSet

    frame = HumanHand().keypoints(fist())
    frame[list(PALM_INDICES)] = np.linspace(0, 0.08, 5)[:, None] * [1.0, 0.0, 0.0]
    with pytest.raises(DegeneratePointSet):
        Preprocessor(hand).process(frame)


def test_unknown_controller_lists_the_known_ones(hand):
    with pytest.raises(UnknownController, match="clik-prioritized"):
        Retargeter(hand, controller="clik-magic")


def test_bad_rates_are_refused(hand):
    with pytest.raises(InvalidParameter):
        Retargeter(hand, control_rate=0.0)
    with pytest.raises(InvalidParameter):
        Retargeter(hand, alpha=0.0)


@pytest.mark.parametrize("controller", CLIK)
def test_run_on_a_noisy_stream_with_dropouts(hand, controller):
    trajectory = slow_trajectory(duration=4.0)
    hpe_t, frames = sample_hpe(trajectory, rate=5.0, noise_std=0.002, dropout=0.2, seed=3)
    result = Retargeter(hand, controller=controller).run(hpe_t, frames)
    assert result.q.shape == (401, hand.nq)
    assert np.all(np.isfinite(result.q))
    assert np.all(result.q >= hand.lower - 1e-12) and np.all(result.q <= hand.upper + 1e-12)
    summary = summarize(result)
    assert summary.readings_skipped == int(np.sum(~np.isfinite(frames).all(axis=(1, 2))))
    assert summary.readings_skipped > 0
    assert summary.joint_limit_violations == 0
    assert summary.fingertips_mm < 20.0


def test_hpe_rate_resamples_the_stream(hand):
    trajectory = slow_trajectory(duration=2.0)
    hpe_t, frames = sample_hpe(trajectory, rate=30.0)
    result = Retargeter(hand, controller="clik-single").run(hpe_t, frames, hpe_rate=2.5)
    expected = int(np.floor((hpe_t[-1] - hpe_t[0]) / 0.4 + 1e-9)) + 1  # t = 0, 0.4, ...
    assert result.settings["readings_delivered"] == expected
    assert result.settings["frames_read"] == len(hpe_t)


def test_targets_are_nan_where_the_controller_tracks_nothing(hand):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=10.0)
    single = Retargeter(hand, controller="clik-single").run(hpe_t, frames)
    tracked = np.isfinite(single.targets[-1]).all(axis=1)
    assert list(np.nonzero(tracked)[0]) == [4, 8, 12, 16, 20]
    both = Retargeter(hand, controller="clik-prioritized").run(hpe_t, frames)
    assert list(np.nonzero(np.isfinite(both.targets[-1]).all(axis=1))[0]) == [
        3, 4, 7, 8, 11, 12, 15, 16, 19, 20]


def test_results_file_keeps_the_contract(hand, tmp_path):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=10.0)
    result = Retargeter(hand, controller="clik-augmented").run(hpe_t, frames)
    path = result.save(tmp_path / "out.npz")
    with np.load(path, allow_pickle=False) as data:
        assert set(REQUIRED_KEYS) <= set(data.files)
        k = data["t"].shape[0]
        assert data["q"].shape == (k, hand.nq)
        assert data["targets"].shape == data["robot_points"].shape == (k, 21, 3)
        assert data["step_time"].shape == (k,)
        assert data["joint_names"].shape == (hand.nq,) and data["site_names"].shape == (21,)
        assert str(data["model_xml"]).lstrip().startswith("<mujoco")
    loaded = RetargetResult.load(path)
    np.testing.assert_array_equal(loaded.q, result.q)
    assert loaded.settings["controller"] == "clik-augmented"


def test_robot_points_in_the_file_are_forward_kinematics_of_q(hand, tmp_path):
    """The file can be checked without the library: compile model_xml, run FK of q."""
    import mujoco

    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=10.0)
    result = Retargeter(hand, controller="clik-single").run(hpe_t, frames)
    xml = tmp_path / "model.xml"
    xml.write_text(result.model_xml)
    model = mujoco.MjModel.from_xml_path(str(xml))
    data = mujoco.MjData(model)
    data.qpos[:] = result.q[-1]
    mujoco.mj_kinematics(model, data)
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "index_tip")
    np.testing.assert_allclose(data.site_xpos[site], result.robot_points[-1, 8], atol=1e-12)


def test_arm_follows_the_palm(tmp_path):
    trajectory = slow_trajectory(duration=3.0, wrist_motion=True)
    hpe_t, frames = sample_hpe(trajectory, rate=30.0)
    summary = summarize(Retargeter("shadow_ur10", controller="clik-single").run(hpe_t, frames))
    assert summary.palm_position_mm < 5.0
    assert summary.palm_rotation_deg < 2.0


def test_menagerie_shadow_hand_retargets_a_few_frames(menagerie_shadow_path):
    robot = load_model(menagerie_shadow_path)
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=10.0)
    for controller in CLIK:
        result = Retargeter(robot, controller=controller).run(hpe_t, frames)
        assert np.all(np.isfinite(result.q))
        assert summarize(result).joint_limit_violations == 0


def test_real_landmarks_with_every_clik_controller(landmarks_path):
    from qpretarget.io import read_keypoints

    sequence = read_keypoints(landmarks_path)
    for controller in CLIK:
        result = Retargeter("shadow_hand", controller=controller).run(
            sequence.t[:90], sequence.keypoints[:90])
        summary = summarize(result)
        assert summary.joint_limit_violations == 0
        assert np.isfinite(summary.fingertips_mm) and summary.fingertips_mm < 15.0


@pytest.mark.parametrize("frame", ["hand", "world"])
def test_desired_points_sit_in_the_frame_the_controller_anchors_its_targets_in(hand, frame):
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=10.0, seed=2)
    retargeter = Retargeter(hand, controller="qp-weighted", point_frame=frame)
    result = retargeter.run(hpe_t, frames)
    position, rotation = hand.home_hand_pose()
    palm = result.extra["palm_pose"]
    last = retargeter.targets.hand_points
    anchor_position, anchor_rotation = ((position, rotation) if frame == "world"
                                        else (palm[-1, 0], palm[-1, 1:]))
    np.testing.assert_allclose(result.desired[-1], anchor_position + last @ anchor_rotation.T,
                               atol=1e-12)
    wrist = np.abs(result.q[:, hand.arm_qpos] - hand.initial_q()[hand.arm_qpos]).max()
    assert (wrist > 1e-6) == (frame == "world")
    # The file's errors are the distances the controller minimises, in that frame.
    reached = retargeter.controller.reached_points(result.q[-1])
    np.testing.assert_allclose(np.linalg.norm(result.robot_points[-1] - result.desired[-1],
                                              axis=1),
                               np.linalg.norm(reached - last, axis=1), atol=1e-9)
