"""The dex-retargeting peer adapter: frames, joint mapping, and measured runs on real data.

Tests marked ``needs_dex`` skip when dex-retargeting (with torch, six) does not import, and
those that read ``../shared`` skip when it is absent; the rest run everywhere.
"""

from __future__ import annotations

import functools
import sys

import numpy as np
import pytest
from conftest import shared_file

from qpretarget.apps.peers import (
    DEX_RETARGETING_METHODS,
    dex_retargeting_available,
    joint_smoothness,
    run_dex_retargeting,
)
from qpretarget.apps.peers import dex_retargeting as dex
from qpretarget.exceptions import InvalidParameter, PeerNotInstalled

DEX_MISSING = dex_retargeting_available()
needs_dex = pytest.mark.skipif(
    DEX_MISSING is not None,
    reason=f"dex-retargeting is not installed: {DEX_MISSING} (or `pip install -e .[peers]`)")

#: Frames of the real stream the measured tests use (of 621), to stay fast.
FRAMES = 100


# --- without dex-retargeting --------------------------------------------------------------

def test_joint_smoothness_is_the_mean_absolute_second_difference():
    q = np.array([[0.0, 0.0], [1.0, 0.1], [0.0, 0.2], [1.0, 0.3]])
    # Column 0 zig-zags (|second difference| 2 each), column 1 moves at constant speed (0).
    assert joint_smoothness(q) == pytest.approx(1.0)
    assert joint_smoothness(q, joints=[0]) == pytest.approx(2.0)
    assert joint_smoothness(q, joints=[1]) == pytest.approx(0.0, abs=1e-12)
    assert np.isnan(joint_smoothness(q[:2]))


def test_joint_smoothness_rejects_bad_input():
    with pytest.raises(InvalidParameter):
        joint_smoothness(np.zeros(5))
    with pytest.raises(InvalidParameter):
        joint_smoothness(np.array([[0.0], [np.nan], [0.0]]))


def test_map_joint_names_strips_our_prefix_and_drops_dummies():
    ours = ["rh_WRJ2", "rh_FFJ4", "rh_FFJ3"]
    mapping = dex.map_joint_names(["dummy_x_translation_joint", "FFJ3", "WRJ2"], ours)
    assert mapping == {"FFJ3": 2, "WRJ2": 0}


def test_available_names_pip_when_the_import_fails(monkeypatch):
    # None in sys.modules makes `import` raise ImportError, as if the package were absent.
    monkeypatch.setitem(sys.modules, "dex_retargeting.retargeting_config", None)
    reason = dex_retargeting_available()
    assert isinstance(reason, str) and "pip install" in reason
    assert "dex-retargeting==0.5.0" in reason and "\n" not in reason


def test_run_raises_peer_not_installed_with_the_pip_command(monkeypatch, load_robot):
    monkeypatch.setitem(sys.modules, "dex_retargeting.retargeting_config", None)
    robot = load_robot("shadow_hand")
    with pytest.raises(PeerNotInstalled, match="pip install"):
        run_dex_retargeting("position", robot, robot.hand_frame_keypoints()[None])


def test_run_rejects_bad_targets_and_methods(load_robot):
    robot = load_robot("shadow_hand")
    with pytest.raises(InvalidParameter):
        run_dex_retargeting("position", robot, np.zeros((3, 20, 3)))
    with pytest.raises(InvalidParameter):
        run_dex_retargeting("position", robot, np.full((1, 21, 3), np.nan))
    with pytest.raises(InvalidParameter, match="vector"):
        run_dex_retargeting("dexpilot", robot, robot.hand_frame_keypoints()[None])


# --- with dex-retargeting and ../shared ---------------------------------------------------

@functools.cache
def _stream(model_path: str, landmarks_path: str, alpha: float):
    from qpretarget.io import read_keypoints
    from qpretarget.models import load_model

    robot = load_model(model_path)
    keypoints = read_keypoints(landmarks_path).keypoints
    return robot, dex.record_hand_points(robot, keypoints, alpha)


@pytest.fixture
def dex_urdf():
    """The dex-urdf Shadow Hand of ``shared/peers`` (skips with the reason when absent)."""
    return shared_file("peers", "dex_urdf", "robots", "hands", "shadow_hand",
                       "shadow_hand_right.urdf")


@pytest.fixture
def stream(menagerie_shadow_path, landmarks_path, dex_urdf):
    """Our model and our targets (alpha 0.2) on the real landmarks, computed once.

    Every test that takes it builds a dex hand, so it also needs the dex-urdf files.
    """
    return _stream(str(menagerie_shadow_path), str(landmarks_path), 0.2)


@functools.cache
def _run(stream_key: tuple[str, str], method: str):
    robot, hand_points = _stream(*stream_key, 0.2)
    return run_dex_retargeting(method, robot, hand_points[:FRAMES], warmup=3)


@needs_dex
def test_palm_frames_coincide_at_random_configurations(stream):
    robot, _ = stream
    # Measured 0.100 mm (21 points x 20 random configurations, identity transform).
    residual = dex.frame_residual_mm(robot, samples=20)
    assert residual < 0.15


@needs_dex
def test_dex_targets_are_our_targets_in_its_frame(stream):
    # dex's own error on its own target links equals our error on the same keypoints:
    # the transform into the URDF root and the joint mapping lose nothing.
    robot, hand_points = stream
    hand = dex._DexHand("position", robot, None, None)
    links = [hand.pin.get_link_index(n) for n in hand.retargeting.optimizer.body_names]
    for points in hand_points[:10]:
        ref = hand.ref_value(points)
        dex_q = hand.retargeting.retarget(ref, hand.fixed_qpos)
        hand.pin.compute_forward_kinematics(dex_q)
        dex_err = [np.linalg.norm(hand.pin.get_link_pose(i)[:3, 3] - r) for i, r in
                   zip(links, ref, strict=True)]
        ours = robot.hand_frame_keypoints(hand.to_our_q(dex_q))[hand.human_indices]
        our_err = np.linalg.norm(ours - points[hand.human_indices], axis=1)
        np.testing.assert_allclose(our_err, dex_err, atol=0.5e-3)


@needs_dex
@pytest.mark.parametrize("method", DEX_RETARGETING_METHODS)
def test_run_on_real_landmarks(stream, menagerie_shadow_path, landmarks_path, method):
    robot, _ = stream
    run = _run((str(menagerie_shadow_path), str(landmarks_path)), method)
    assert run.method == f"dex-{method}"
    assert run.q.shape == (FRAMES, robot.nq) and np.all(np.isfinite(run.q))
    # Wrist joints are held at our initial configuration (palm-frame targets).
    np.testing.assert_array_equal(run.q[:, robot.arm_qpos], robot.initial_q()[robot.arm_qpos]
                                  [None].repeat(FRAMES, 0))
    assert np.all(np.isnan(run.frame_time_s[:3])) and np.all(run.frame_time_s[3:] > 0)
    assert np.all(np.isfinite(run.tip_error_mm)) and np.all(np.isfinite(run.points_error_mm))
    # Measured on these 100 frames: mean tip error 5.4 mm (position), 3.7 mm (vector).
    assert run.tip_error_mm.mean() < 10.0
    assert run.points_error_mm.mean() < 10.0
    # dex widens its bounds by 1e-3 rad (set_joint_limit's epsilon): excesses stay within.
    assert run.max_violation_rad <= 1e-3 + 1e-6
    assert run.max_urdf_violation_rad <= 1e-3 + 1e-6
    assert 0.0 < run.smoothness < 0.05
    assert run.settings["changed"]["scaling_factor"] == 1.0
    assert run.settings["changed"]["add_dummy_free_joint"] is False
    assert run.settings["dex_joints_not_in_our_model"] == []


@needs_dex
def test_main_prints_a_table(stream, menagerie_shadow_path, landmarks_path, capsys):
    assert dex.main([str(menagerie_shadow_path), str(landmarks_path), "--frames", "10",
                     "--method", "position"]) == 0
    out = capsys.readouterr().out
    assert "dex-position" in out and "frame residual" in out


@needs_dex
def test_the_stream_benchmark_runs_the_peers_beside_our_controllers(menagerie_shadow_path,
                                                                   landmarks_path, dex_urdf):
    from qpretarget.apps import bench_stream as bs

    stream = bs.record_stream(str(menagerie_shadow_path), frames=40,
                              shared=landmarks_path.parents[1])
    report = bs.bench_stream(stream, controllers=["qp-weighted"], solvers=["daqp"],
                             iterations=5)
    rows = {row["controller"]: row for row in report.rows}
    assert {"dex-position", "dex-vector", "qp-weighted", "mink-ik"} <= set(rows)
    for name in ("dex-position", "dex-vector"):
        assert np.isfinite(rows[name]["median_us"]) and rows[name]["ratio"] > 0
        # Measured on the real stream: the peers' tips sit millimetres off, ours below one
        # (40 frames: 5 steps a frame, so that our start from the home pose is over).
        assert rows["qp-weighted"]["tip_error_mm"] < rows[name]["tip_error_mm"]
    assert rows["qp-weighted"]["violations"] == 0
    assert any(note.startswith("dex-position: qp-weighted/daqp is") for note in report.notes)


# --- any hand against dex-retargeting's position retargeting, each with its own config ---

from qpretarget.apps.peers import dex_hands  # noqa: E402

#: Frames of the real stream the per-hand tests use (of 621).
HAND_FRAMES = 60


def _hand_config(hand: str):
    return shared_file("peers", "dex_retargeting_configs", dex_hands.DEX_HAND_CONFIGS[hand])


@functools.cache
def _hand_stream(config: str):
    return dex_hands.record_hand_stream(config, frames=HAND_FRAMES)


@functools.cache
def _hand_report(config: str):
    return dex_hands.compare_hand(_hand_stream(config))


def test_the_config_of_a_urdf_is_found_by_its_file_name(tmp_path):
    config = _hand_config("allegro")
    urdf = shared_file("peers", "dex_urdf", "robots", "hands", "allegro_hand",
                       "allegro_hand_right.urdf")
    # The position config (offline_*), not the vector one (teleop_*) that names it too.
    assert dex_hands.find_dex_config(str(urdf), search=config.parent) == config
    assert dex_hands.find_dex_config(tmp_path / "allegro_hand_right.xml",
                                     search=config.parent) == config
    assert dex_hands.find_dex_config(str(config)) == config
    assert dex_hands.find_dex_config("shadow_hand") is None
    assert dex_hands.find_dex_config(tmp_path / "right_hand.xml", search=config.parent) is None
    assert dex_hands.find_dex_config("shadow_hand", dex_config=config) == config
    with pytest.raises(InvalidParameter, match="No such"):
        dex_hands.find_dex_config(None, dex_config=tmp_path / "missing.yml")


def test_the_hand_stream_is_the_readings_in_dex_retargetings_wrist_frame(tmp_path,
                                                                        monkeypatch):
    from qpretarget.registration import wrist_frame_transform

    monkeypatch.chdir(tmp_path)  # MuJoCo's mesh warnings go to a log file in the cwd
    stream = _hand_stream(str(_hand_config("allegro")))
    assert stream.robot.floating_base and stream.alpha == 1.0 and len(stream) == HAND_FRAMES
    assert stream.human_indices == (4, 8, 12, 16, 2, 6, 10, 14)
    # No filter, no scaling: each frame's targets are the reading in the wrist frame.
    for keypoints, points in zip(stream.keypoints[:5], stream.hand_points[:5], strict=True):
        np.testing.assert_allclose(points, wrist_frame_transform(keypoints).apply(keypoints),
                                   atol=1e-12)


def test_without_dex_the_hand_comparison_runs_ours_and_says_how_to_install(tmp_path,
                                                                          monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "dex_retargeting.retargeting_config", None)
    stream = _hand_stream(str(_hand_config("allegro")))
    report = dex_hands.compare_hand(stream, defaults=False)
    assert [row["controller"] for row in report.rows] == ["qp-weighted"]
    assert report.rows[0]["speedup"] is None and dex_hands.goals(report.rows) == []
    assert any("peer skipped" in note and "pip install" in note for note in report.notes)


@needs_dex
@pytest.mark.parametrize("hand", ["allegro", "inspire"])
def test_ours_and_dex_see_identical_targets_on_the_same_hand(hand, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    config = str(_hand_config(hand))
    stream, report = _hand_stream(config), _hand_report(config)
    ours, defaults, peer = report.runs
    assert [run.method for run in report.runs] == ["qp-weighted", "qp-weighted",
                                                    "dex-position"]
    assert ours.steps_per_frame.tolist() == [1] * HAND_FRAMES and defaults.defaults
    # Identical input: our Retargeter's targets each frame are the recorded ones, and dex's
    # ref_value is exactly their rows of its target links.
    assert np.array_equal(ours.inputs, stream.hand_points)
    assert np.array_equal(defaults.inputs, stream.hand_points)
    assert np.array_equal(peer.inputs, stream.hand_points[:, list(stream.human_indices)])
    assert all(row["input_max_diff_m"] == 0.0 for row in report.rows)
    # Both measured in the same frame: dex's own kinematics of its links are ours, its root
    # frame is our home frame (not so on the Shadow URDF, whose root link is turned 90 deg).
    dex_row = report.rows[2]
    assert dex_row["dex_fk_residual_mm"] < 1e-6 and dex_row["root_frame_rotation_deg"] < 1e-3
    assert peer.settings["urdf_limits_max_diff_rad"] < 1e-9
    for row in report.rows:
        for key in ("median_us", "p99_us", "tip_error_mm", "targets_error_mm",
                    "max_violation_rad", "coupling_residual", "smoothness", "speedup"):
            assert np.isfinite(row[key]), (row["label"], key)
        assert row["median_us"] > 0 and row["timed_frames"] == HAND_FRAMES - 3
    for row in report.rows[:2]:
        assert row["violations"] == 0 and row["coupling_residual"] < 1e-6
        assert np.isfinite(row["update_median_us"]) and row["update_median_us"] > 0
    # dex widens its bounds by 1e-3 rad; the Inspire's mimic joints (multipliers above 1)
    # carry that further (measured 1.3e-3 rad). Its mimic law holds (its adaptor).
    assert dex_row["max_violation_rad"] <= 2e-3 and dex_row["coupling_residual"] < 1e-6
    assert dex_row["speedup"] == 1.0
    assert len(dex_hands.goals(report.rows)) == 4
    if hand == "inspire":
        assert len(stream.robot.joint_couplings) == 6
    text = dex_hands.format_hand_report(report)
    assert "dex-position" in text and "goal " in text
