"""The Retargeter's public behaviour, value by value: which readings reach the filter and
when, what each option changes, and what the results file holds.

Every test here fails on a plausible wrong implementation (noted in its docstring).
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from qpretarget import Retargeter
from qpretarget.exceptions import InvalidParameter
from qpretarget.keypoints import TIP_POINTS
from qpretarget.metrics import summarize
from qpretarget.models import RobotModel
from qpretarget.preprocess import Preprocessor
from qpretarget.synth import HumanHand, fist, neutral, open_hand, sample_hpe, slow_trajectory

TIPS = list(TIP_POINTS)


class RecordingFilter:
    """A keypoint filter that passes each reading through and records it with its time."""

    def __init__(self) -> None:
        self.times: list[float | None] = []
        self.readings: list[np.ndarray] = []
        self.resets = 0

    def update(self, x: np.ndarray, t: float | None = None) -> np.ndarray:
        self.times.append(t)
        self.readings.append(np.array(x, dtype=float))
        return np.array(x, dtype=float)

    def reset(self) -> None:
        self.resets += 1
        self.times.clear()
        self.readings.clear()


class HoldFirst(RecordingFilter):
    """A filter that keeps answering its first reading."""

    def update(self, x: np.ndarray, t: float | None = None) -> np.ndarray:
        super().update(x, t)
        return self.readings[0].copy()


def numbered_frames(count: int) -> np.ndarray:
    """A still hand, frame k moved k mm along x: every frame tells which one it is."""
    base = HumanHand().keypoints(neutral())
    return base[None] + 1e-3 * np.arange(count)[:, None, None] * np.array([1.0, 0.0, 0.0])


def step_stream(before: float = 0.5, end: float = 2.0, rate: float = 5.0):
    """An open hand until ``before``, then a fist: (hpe_t, frames, open, fist)."""
    hpe_t = np.arange(0.0, end + 1e-9, 1.0 / rate)
    start, stop = HumanHand().keypoints(open_hand()), HumanHand().keypoints(fist())
    return hpe_t, np.array([start if t < before else stop for t in hpe_t]), start, stop


def place(points: np.ndarray, palm: np.ndarray) -> np.ndarray:
    """Hand-frame points (..., 21, 3) in the world with logged palm poses (..., 4, 3)."""
    return palm[..., :1, :] + points @ np.swapaxes(palm[..., 1:, :], -1, -2)


# --- which readings are delivered ----------------------------------------------------------


def test_every_reading_is_delivered_once_at_its_own_time(shadow_hand: RobotModel) -> None:
    frames = numbered_frames(11)
    hpe_t = np.linspace(0.0, 1.0, 11) ** 2        # irregular times
    recorder = RecordingFilter()
    Retargeter(shadow_hand, keypoint_filter=recorder).run(hpe_t, frames)
    np.testing.assert_array_equal(recorder.times, hpe_t)
    np.testing.assert_array_equal(np.array(recorder.readings), frames)


def test_hpe_rate_delivers_the_latest_reading_at_each_tick(shadow_hand: RobotModel) -> None:
    """30 Hz resampled to 2.5 Hz: frames 0, 12, 24, ... at t = 0, 0.4, 0.8, ... (not the
    first frame every time, nor the nearest or the next one)."""
    frames = numbered_frames(61)
    hpe_t = np.arange(61) / 30.0
    recorder = RecordingFilter()
    result = Retargeter(shadow_hand, keypoint_filter=recorder).run(hpe_t, frames, hpe_rate=2.5)
    np.testing.assert_allclose(recorder.times, [0.0, 0.4, 0.8, 1.2, 1.6, 2.0], atol=1e-12)
    np.testing.assert_array_equal(np.array(recorder.readings), frames[[0, 12, 24, 36, 48, 60]])
    assert result.settings["readings_delivered"] == 6
    assert result.settings["frames_read"] == 61
    # Irregular input: the latest reading at or before each tick, held when none is new.
    hpe_t = np.array([0.0, 0.05, 0.3, 0.41, 0.79, 1.0, 1.15])
    recorder = RecordingFilter()
    Retargeter(shadow_hand, keypoint_filter=recorder).run(hpe_t, frames[:7], hpe_rate=2.5)
    np.testing.assert_allclose(recorder.times, [0.0, 0.4, 0.8], atol=1e-12)
    np.testing.assert_array_equal(np.array(recorder.readings), frames[[0, 2, 4]])
    # A gap: ticks 0.4 and 0.8 repeat the reading of 0.2 s; the one of 1.0 s falls after
    # the last tick (0.8 s; the next, 1.2 s, is past the stream) and is never delivered.
    hpe_t = np.array([0.0, 0.1, 0.2, 1.0])
    recorder = RecordingFilter()
    Retargeter(shadow_hand, keypoint_filter=recorder).run(hpe_t, frames[:4], hpe_rate=2.5)
    np.testing.assert_array_equal(np.array(recorder.readings), frames[[0, 2, 2]])


def test_duration_ends_the_run_early_or_keeps_stepping_after_the_last_reading(
        shadow_hand: RobotModel) -> None:
    hpe_t, frames, _, _ = step_stream(before=1.95, end=2.0, rate=10.0)
    recorder = RecordingFilter()
    short = Retargeter(shadow_hand, keypoint_filter=recorder).run(hpe_t, frames, duration=0.5)
    assert len(short.t) == 51
    assert short.t[-1] == pytest.approx(0.5, abs=1e-12)
    np.testing.assert_allclose(recorder.times, hpe_t[:6])  # the readings up to 0.5 s
    assert short.settings["readings_used"] == 6 and short.settings["duration"] == 0.5
    # Longer than the stream: the controller goes on toward the last targets (the fist,
    # which arrived at 2.0 s); the targets hold.
    retargeter = Retargeter(shadow_hand, alpha=1.0)
    long = retargeter.run(hpe_t, frames, duration=3.0)
    assert len(long.t) == 301 and long.settings["readings_used"] == len(hpe_t)
    np.testing.assert_allclose(long.desired[200:], np.repeat(long.desired[200:201], 101, 0),
                               rtol=0, atol=1e-12)
    errors = np.linalg.norm(long.robot_points - long.desired, axis=-1)[:, TIPS].mean(axis=1)
    # Measured: 42 mm when the fist arrives, 0.7 mm one second later.
    assert errors[200] > 0.02 and errors[-1] < 0.05 * errors[200]


# --- stepping and forward kinematics --------------------------------------------------------


def test_step_dt_is_the_period_of_that_step(shadow_hand: RobotModel) -> None:
    """step(dt=0.03) of a 100 Hz retargeter is the step of a 33.3 Hz one, three times the
    100 Hz step (the first step is linear in dt)."""
    frame = HumanHand().keypoints(fist())
    fast = Retargeter(shadow_hand, controller="clik-single", control_rate=100.0)
    q0 = fast.q.copy()
    np.testing.assert_array_equal(fast.step(dt=0.03), q0)  # no reading yet: no motion
    fast.update(frame)
    q = fast.step(dt=0.03)
    np.testing.assert_array_equal(fast.q, q)
    slow = Retargeter(shadow_hand, controller="clik-single", control_rate=1.0 / 0.03)
    slow.update(frame)
    np.testing.assert_allclose(q, slow.step(), rtol=0, atol=1e-12)
    default = Retargeter(shadow_hand, controller="clik-single", control_rate=100.0)
    default.update(frame)
    one = default.step() - q0
    assert np.abs(one).max() > 1e-3
    np.testing.assert_allclose(q - q0, 3.0 * one, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name", ["shadow_hand", "shadow_ur10"])
def test_robot_points_are_the_site_positions(load_robot, name: str) -> None:
    robot = load_robot(name)
    retargeter = Retargeter(robot)
    rng = np.random.default_rng(0)
    q = robot.lower + rng.uniform(0.1, 0.9, robot.nq) * (robot.upper - robot.lower)
    data = mujoco.MjData(robot.model)
    data.qpos[:] = q
    mujoco.mj_kinematics(robot.model, data)
    ids = [mujoco.mj_name2id(robot.model, mujoco.mjtObj.mjOBJ_SITE, site.site)
           for site in robot.sites]
    assert min(ids) >= 0
    np.testing.assert_allclose(retargeter.robot_points(q), data.site_xpos[ids], atol=1e-12)
    np.testing.assert_array_equal(retargeter.q, robot.initial_q())  # q is not changed
    data.qpos[:] = robot.initial_q()
    mujoco.mj_kinematics(robot.model, data)
    np.testing.assert_allclose(retargeter.robot_points(), data.site_xpos[ids], atol=1e-12)


def test_robot_points_follow_the_configuration_after_a_run(shadow_hand: RobotModel) -> None:
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0), rate=10.0)
    retargeter = Retargeter(shadow_hand)
    result = retargeter.run(hpe_t, frames)
    np.testing.assert_allclose(retargeter.robot_points(), result.robot_points[-1], atol=1e-12)
    np.testing.assert_allclose(retargeter.robot_points(result.q[50]), result.robot_points[50],
                               atol=1e-12)


# --- options: pose_alpha, filters, hpe_to_world, track_palm --------------------------------


@pytest.mark.parametrize("alpha, pose_alpha, fraction", [
    (1.0, 0.25, 0.25),    # points unfiltered, pose filtered
    (0.5, 1.0, 0.5),      # points filtered (the pose follows the filtered palm), pose not
    (0.5, None, 0.25),    # default: the pose filtered again with alpha
])
def test_pose_alpha_filters_the_palm_pose_on_its_own(shadow_ur10: RobotModel, alpha: float,
                                                     pose_alpha: float | None,
                                                     fraction: float) -> None:
    start = HumanHand().keypoints(neutral())
    moved = start + [0.02, -0.01, 0.03]
    reference = Retargeter(shadow_ur10, alpha=1.0)
    reference.update(start)
    home = reference.targets.palm_position.copy()
    reference.update(moved)
    full = reference.targets.palm_position - home        # the unfiltered displacement
    assert np.linalg.norm(full) == pytest.approx(np.linalg.norm([0.02, -0.01, 0.03]))
    retargeter = Retargeter(shadow_ur10, alpha=alpha, pose_alpha=pose_alpha)
    retargeter.update(start)
    retargeter.update(moved)
    np.testing.assert_allclose(retargeter.targets.palm_position - home, fraction * full,
                               atol=1e-12)
    assert retargeter.settings["pose_alpha"] == (alpha if pose_alpha is None else pose_alpha)


def test_pose_alpha_turns_the_palm_by_its_fraction(shadow_ur10: RobotModel) -> None:
    start = HumanHand().keypoints(neutral())
    turn = Rotation.from_rotvec(np.radians(40.0) * np.array([0.0, 0.6, 0.8]))
    turned = start[0] + (start - start[0]) @ turn.as_matrix().T
    retargeter = Retargeter(shadow_ur10, alpha=1.0, pose_alpha=0.25)
    retargeter.update(start)
    home = retargeter.targets.palm_rotation.copy()
    retargeter.update(turned)
    # The points are not filtered: the hand-frame targets are those of the turned hand.
    np.testing.assert_allclose(retargeter.targets.hand_points,
                               retargeter.preprocessor.hand_points(turned), atol=1e-12)
    angle = Rotation.from_matrix(retargeter.targets.palm_rotation @ home.T).magnitude()
    assert np.degrees(angle) == pytest.approx(10.0, abs=1e-9)


def test_a_filter_object_is_used_reset_and_told_the_times(shadow_hand: RobotModel) -> None:
    start, stop = HumanHand().keypoints(open_hand()), HumanHand().keypoints(fist())
    holder = HoldFirst()
    retargeter = Retargeter(shadow_hand, keypoint_filter=holder)
    assert retargeter.preprocessor.keypoint_filter is holder
    assert retargeter.settings["keypoint_filter"] == "HoldFirst"
    retargeter.update(start, t=1.5)
    retargeter.update(stop, t=1.7)
    assert holder.times == [1.5, 1.7]
    # Its output, not the reading, makes the targets.
    np.testing.assert_allclose(retargeter.targets.hand_points,
                               retargeter.preprocessor.hand_points(start), atol=1e-12)
    resets = holder.resets
    retargeter.run(np.array([0.0, 0.2]), np.array([stop, start]))
    assert holder.resets == resets + 1 and holder.times == [0.0, 0.2]
    np.testing.assert_allclose(retargeter.targets.hand_points,
                               retargeter.preprocessor.hand_points(stop), atol=1e-12)
    with pytest.raises(InvalidParameter, match="by name"):
        Retargeter(shadow_hand, keypoint_filter=RecordingFilter(), filter_params={"beta": 1.0})


def test_hpe_to_world_fixes_the_calibration(shadow_ur10: RobotModel) -> None:
    """A given HPE frame is used as it is, on every reading and after a reset; without one
    the first reading is calibrated onto the palm's home pose."""
    robot = shadow_ur10
    rng = np.random.default_rng(4)
    hand_position, hand_rotation = rng.normal(size=3), Rotation.random(random_state=rng)
    # The robot's own keypoints, 0.9 times smaller, seen with the hand frame at that pose.
    human = hand_position + 0.9 * robot.hand_frame_keypoints() @ hand_rotation.as_matrix().T
    world_position, world_rotation = rng.normal(size=3), Rotation.random(random_state=rng)
    pre = Preprocessor(robot, alpha=1.0,
                       hpe_to_world=(world_position, world_rotation.as_matrix()))
    for _ in range(2):
        targets = pre.process(human)
        np.testing.assert_allclose(targets.palm_position,
                                   world_position + world_rotation.apply(hand_position),
                                   atol=1e-9)
        np.testing.assert_allclose(targets.palm_rotation,
                                   (world_rotation * hand_rotation).as_matrix(), atol=1e-9)
        np.testing.assert_allclose(targets.hand_points, robot.hand_frame_keypoints(),
                                   atol=1e-9)
        pre.reset()
    calibrated = Preprocessor(robot, alpha=1.0).process(human)
    home_position, home_rotation = robot.home_hand_pose()
    np.testing.assert_allclose(calibrated.palm_position, home_position, atol=1e-9)
    np.testing.assert_allclose(calibrated.palm_rotation, home_rotation, atol=1e-9)


@pytest.mark.parametrize("track_palm", [True, False])
def test_the_arm_follows_the_palm_only_when_tracking(shadow_ur10: RobotModel,
                                                     track_palm: bool) -> None:
    robot = shadow_ur10
    hpe_t, frames = sample_hpe(slow_trajectory(duration=3.0, wrist_motion=True), rate=30.0)
    result = Retargeter(robot, controller="clik-single", track_palm=track_palm).run(hpe_t, frames)
    summary = summarize(result)
    arm = result.q[:, robot.arm_qpos] - robot.initial_q()[robot.arm_qpos]
    palm, target = result.extra["palm_pose"], result.extra["palm_target"]
    # The fingers are tracked in the hand frame either way. Measured: 3.60 mm.
    assert summary.fingertips_mm < 4.0
    if track_palm:
        # Measured: 0.51 mm and 0.46 deg; an arm that never moves scores 4.82 mm and
        # 5.38 deg, palm_gain 1 instead of 10 gives 2.72 mm.
        assert summary.palm_position_mm < 1.0 and summary.palm_rotation_deg < 1.0
        assert np.abs(arm).max() > 0.1                     # measured 0.21 rad
        travel = np.linalg.norm(target[:, 0] - target[0, 0], axis=1).max()
        moved = np.linalg.norm(palm[:, 0] - palm[0, 0], axis=1).max()
        assert travel > 5e-3 and abs(moved - travel) < 1e-3   # measured 9.2 mm of travel
    else:
        np.testing.assert_array_equal(arm, 0.0)
        assert np.all(np.isnan(target))
        np.testing.assert_array_equal(palm, np.repeat(palm[:1], len(palm), 0))
        assert np.isnan(summary.palm_position_mm)


# --- what the results file holds -------------------------------------------------------------


def test_desired_unfiltered_is_the_reference_without_the_filter(shadow_hand: RobotModel) -> None:
    """A step from an open hand to a fist with alpha 0.2: the unfiltered reference jumps to
    the fist at the first fist reading; the filtered targets cover 1 - 0.8^m of the way
    after m fist readings."""
    hpe_t, frames, start, stop = step_stream()
    alpha = 0.2
    retargeter = Retargeter(shadow_hand, controller="clik-single", alpha=alpha)
    result = retargeter.run(hpe_t, frames)
    pre = retargeter.preprocessor
    readings = np.searchsorted(hpe_t, result.t + 1e-9, side="right")  # delivered so far
    fists = np.maximum(readings - int(np.sum(hpe_t < 0.5)), 0)
    palm = result.extra["palm_pose"]
    unfiltered = np.array([pre.hand_points(frames[n - 1]) for n in readings])
    filtered = np.array([pre.hand_points(start + (1.0 - (1.0 - alpha) ** m) * (stop - start))
                         for m in fists])
    np.testing.assert_allclose(result.extra["desired_unfiltered"], place(unfiltered, palm),
                               atol=1e-9)
    np.testing.assert_allclose(result.desired, place(filtered, palm), atol=1e-9)
    first = int(np.argmax(fists == 1))
    gap = np.linalg.norm(result.extra["desired_unfiltered"][first] - result.desired[first],
                         axis=-1)[TIPS]
    assert gap.max() > 0.03     # the fist's tips are centimetres from the filtered ones


def test_the_unfiltered_targets_survive_a_reused_reading_buffer(shadow_hand: RobotModel) -> None:
    """A live loop writes each reading into one buffer; the unfiltered targets, made when
    first asked for, are those of the reading as it was when it was processed."""
    hand = HumanHand()
    first, second = hand.keypoints(open_hand()), hand.keypoints(fist())
    pre = Preprocessor(shadow_hand, alpha=0.2)
    buffer = first.copy()
    pre.process(buffer, 0.0)
    buffer[...] = second     # the next reading arrives before anybody asked
    np.testing.assert_allclose(pre.last_unfiltered, pre.hand_points(first), atol=1e-12)
    pre.process(buffer, 0.1)
    np.testing.assert_allclose(pre.last_unfiltered, pre.hand_points(second), atol=1e-12)
    pre.reset()
    assert pre.last_unfiltered is None


@pytest.mark.parametrize("alpha, lag", [(1.0, 0.1), (0.5, 0.3), (0.2, 0.7)])
def test_summary_lag_is_the_delay_behind_the_unfiltered_reference(
        shadow_hand: RobotModel, alpha: float, lag: float) -> None:
    """The step above at 5 Hz: the lag grows as alpha falls. Measured (on the 10 Hz sample
    grid): 0.1 s (the controller alone), 0.3 s, 0.7 s; a lag measured against the filtered
    targets would be 0.1 s for every alpha."""
    hpe_t, frames, _, _ = step_stream(end=3.0)
    result = Retargeter(shadow_hand, controller="clik-single", alpha=alpha).run(hpe_t, frames)
    assert summarize(result).lag_s == pytest.approx(lag, abs=0.01)


def test_palm_target_is_the_palm_pose_of_the_latest_reading(shadow_ur10: RobotModel,
                                                            shadow_hand: RobotModel,
                                                            tmp_path) -> None:
    hpe_t, frames = sample_hpe(slow_trajectory(duration=1.0, wrist_motion=True), rate=10.0,
                               noise_std=0.001, seed=1)
    retargeter = Retargeter(shadow_ur10, controller="clik-single")
    result = retargeter.run(hpe_t, frames)
    target = result.extra["palm_target"]
    pre = Preprocessor(shadow_ur10, alpha=0.2)
    poses = [pre.process(frame) for frame in frames]
    readings = np.searchsorted(hpe_t, result.t + 1e-9, side="right")
    for k, n in enumerate(readings):
        np.testing.assert_allclose(target[k, 0], poses[n - 1].palm_position, atol=1e-12)
        np.testing.assert_allclose(target[k, 1:], poses[n - 1].palm_rotation, atol=1e-12)
    home_position, home_rotation = shadow_ur10.home_hand_pose()
    np.testing.assert_allclose(target[0, 0], home_position, atol=1e-12)  # calibrated
    np.testing.assert_allclose(target[0, 1:], home_rotation, atol=1e-12)
    np.testing.assert_array_equal(target[-1, 0], retargeter.targets.palm_position)
    assert np.linalg.norm(target[-1, 0] - target[0, 0]) > 1e-3   # the wrist did move
    with np.load(result.save(tmp_path / "out.npz"), allow_pickle=False) as data:
        np.testing.assert_array_equal(data["palm_target"], target)
    # No palm pose without an arm (unless asked for): NaN in the file.
    hand_only = Retargeter(shadow_hand, controller="clik-single").run(hpe_t, frames)
    assert np.all(np.isnan(hand_only.extra["palm_target"]))


# --- arguments named as the caller knows them, and the tracking error -----------------------


def test_rate_errors_name_their_argument(shadow_hand: RobotModel) -> None:
    """The command line turns these into --control-rate / --hpe-rate."""
    with pytest.raises(InvalidParameter) as error:
        Retargeter(shadow_hand, control_rate=0.0)
    assert error.value.parameter == "control_rate"
    assert error.value.message_for("--control-rate").startswith("--control-rate must be")
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.5), rate=10.0)
    for rate in (0.0, -5.0, np.inf):
        with pytest.raises(InvalidParameter) as error:
            Retargeter(shadow_hand).run(hpe_t, frames, hpe_rate=rate)
        assert error.value.parameter == "hpe_rate"


def test_run_stores_the_files_model_xml_names(menagerie: RobotModel) -> None:
    """A mesh model's results file compiles from any folder: run() fills model_assets."""
    hpe_t, frames = sample_hpe(slow_trajectory(duration=0.2), rate=10.0)
    result = Retargeter(menagerie, controller="clik-single").run(hpe_t, frames)
    assert result.model_assets and result.model_assets == menagerie.xml_assets()
    assert result.compile_model().nmesh > 0


def test_tracking_error_is_the_fingertips_distance_to_their_targets(
        shadow_hand: RobotModel) -> None:
    retargeter = Retargeter(shadow_hand, alpha=1.0)
    assert np.isnan(retargeter.tracking_error())
    retargeter.update(HumanHand().keypoints(fist()))
    reached = retargeter.controller.reached_points(retargeter.q)
    expected = np.linalg.norm(reached[TIPS] - retargeter.targets.hand_points[TIPS], axis=-1)
    assert retargeter.tracking_error() == pytest.approx(expected.mean(), rel=1e-12)
    dips = [3, 7, 11, 15, 19]
    expected = np.linalg.norm(reached[dips] - retargeter.targets.hand_points[dips], axis=-1)
    assert retargeter.tracking_error(dips) == pytest.approx(expected.mean(), rel=1e-12)
    start = retargeter.tracking_error()
    for _ in range(30):
        retargeter.step()
    # Measured: 118 mm from the initial pose to the fist, 0.086 mm after 30 steps.
    assert start > 0.05 and retargeter.tracking_error() < 0.01 * start
