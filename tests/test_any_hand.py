"""Hands other than the built-in Shadow Hand, loaded from their own files (../shared): the
Menagerie Allegro hand with its shipped map, Menagerie scenes with their own objects."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from conftest import shared_file

from qpretarget import Retargeter
from qpretarget.io import read_keypoints
from qpretarget.keypoints import KEYPOINT_NAMES
from qpretarget.metrics import summarize
from qpretarget.models import KeypointMap, load_model


@pytest.fixture(scope="module")
def landmarks():
    sequence = read_keypoints(shared_file("data", "human_hand_video_landmarks.npz"))
    return sequence.t[:300], sequence.keypoints[:300]


@pytest.mark.parametrize("controller", ["qp-weighted", "qp-hierarchy", "clik-prioritized"])
def test_the_menagerie_allegro_hand_retargets_with_its_shipped_map(controller,
                                                                   landmarks) -> None:
    robot = load_model(str(shared_file("models", "wonik_allegro", "right_hand.xml")))
    assert robot.keypoint_map.source.endswith("allegro_hand_menagerie.json")
    assert robot.fingers == ("thumb", "index", "middle", "ring") and robot.nq == 16
    result = Retargeter(robot, controller=controller).run(*landmarks)
    summary = summarize(result)
    assert summary.joint_limit_violations == 0
    # Four fingers of another size than the human's: the index, middle and ring tips
    # follow to a few millimetres (the thumb, whose base sits elsewhere, less well).
    assert summary.per_finger_mm["index"] < 25.0 and summary.fingertips_mm < 15.0


@pytest.mark.parametrize("folder", ["wonik_allegro", "shadow_hand"])
def test_a_menagerie_scene_loads_as_its_robot(folder) -> None:
    """A scene's object on a free joint is not part of the robot the map names."""
    scene = shared_file("models", folder, "scene_right.xml")
    robot = load_model(str(scene))
    hand = load_model(str(shared_file("models", folder, "right_hand.xml")))
    assert robot.nq == hand.nq and robot.joint_names == hand.joint_names
    compiled = mujoco.MjModel.from_xml_string(robot.to_xml(), assets=robot.xml_assets())
    assert compiled.nq == robot.nq
    assert np.array_equal(compiled.jnt_range, robot.model.jnt_range)


DEX_HANDS = {"allegro": 16, "leap": 16, "inspire": 12, "shadow": 24}


def dex_config(hand: str, kind: str = "offline"):
    return shared_file("peers", "dex_retargeting_configs", f"{kind}_{hand}_hand_right.yml")


def dex_urdf_dir():
    return shared_file("peers", "dex_urdf", "robots", "hands")


@pytest.mark.parametrize("hand", sorted(DEX_HANDS))
def test_a_dex_retargeting_config_runs_as_it_ships_on_a_floating_base(hand, landmarks,
                                                                       tmp_path,
                                                                       monkeypatch) -> None:
    """No palm points in the config: the reading in its wrist frame, the hand's six base
    joints solved with its fingers, as dex-retargeting's position retargeting runs it."""
    monkeypatch.chdir(tmp_path)  # MuJoCo's mesh warnings go to a log file in the cwd
    kmap = KeypointMap.from_dex_retargeting(dex_config(hand), urdf_dir=dex_urdf_dir())
    robot = load_model("shadow_ur10", kmap)  # the config's own URDF, not the built-in
    assert robot.floating_base and robot.nq == DEX_HANDS[hand] + 6
    assert robot.name.endswith(f"{hand}_hand_right.urdf")
    retargeter = Retargeter(robot)
    assert retargeter.preprocessor.registration == "wrist-frame"
    assert retargeter.controller.point_frame == "world"
    result = retargeter.run(*landmarks)
    summary = summarize(result)
    assert summary.joint_limit_violations == 0 and summary.coupling_residual_rad < 1e-6
    # The underactuated Inspire hand (6 motors for 12 joints) cannot meet every tip.
    assert summary.fingertips_mm < (15.0 if hand == "inspire" else 2.0)
    # Every point the config names is tracked: the tips, and the PIPs (thumb: MCP) that
    # all but the Inspire's name beside them; no wrist is mapped, and the lag is measured.
    named = set(kmap.entries)
    tracked = {KEYPOINT_NAMES[i] for i in retargeter.controller.tracked_points}
    assert tracked == named
    assert np.isfinite(summary.lag_s)
    # OUT.npz's model_xml + model_assets compile with plain MuJoCo to the model that ran.
    compiled = mujoco.MjModel.from_xml_string(robot.to_xml(), assets=robot.xml_assets())
    data = mujoco.MjData(compiled)
    data.qpos[:] = result.q[-1]
    mujoco.mj_kinematics(compiled, data)
    robot.forward(reference := mujoco.MjData(robot.model), result.q[-1])
    np.testing.assert_allclose(data.xpos, reference.xpos, atol=1e-9)


def test_the_inspire_hands_mimic_joints_are_kept_under_every_controller(landmarks, tmp_path,
                                                                        monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    kmap = KeypointMap.from_dex_retargeting(dex_config("inspire"), urdf_dir=dex_urdf_dir())
    robot = load_model("shadow_ur10", kmap)
    assert len(robot.joint_couplings) == 6
    for controller in ("qp-hierarchy", "clik-prioritized"):
        result = Retargeter(robot, controller=controller).run(*landmarks)
        assert robot.coupling_residual(result.q).max() < 1e-6


def test_a_vector_config_loads_as_a_map_of_its_task_links() -> None:
    kmap = KeypointMap.from_dex_retargeting(dex_config("allegro", "teleop"),
                                            urdf_dir=dex_urdf_dir())
    assert {"thumb_tip", "index_tip", "middle_tip", "ring_tip"} <= set(kmap.mapped)


def test_the_command_line_takes_a_dex_retargeting_config_as_the_keypoint_map(
        tmp_path) -> None:
    import subprocess
    import sys

    from qpretarget.io import KeypointSequence, write_keypoints

    sequence = read_keypoints(shared_file("data", "human_hand_video_landmarks.npz"))
    write_keypoints(tmp_path / "in.npz", KeypointSequence(sequence.t[:60],
                                                          sequence.keypoints[:60]))
    # The config as it ships, its urdf_path relative to the folder of dex-urdf's hands.
    completed = subprocess.run(
        [sys.executable, "-m", "qpretarget", "retarget", str(tmp_path / "in.npz"), "-o",
         str(tmp_path / "out.npz"), "--keypoint-map", str(dex_config("allegro")),
         "--urdf-dir", str(dex_urdf_dir()), "--quiet"],
        capture_output=True, text=True, timeout=300, cwd=tmp_path)
    assert completed.returncode == 0, completed.stderr
    with np.load(tmp_path / "out.npz") as out:
        assert out["q"].shape[1] == 22
        compiled = mujoco.MjModel.from_xml_string(
            str(out["model_xml"]), assets=_assets(out["model_assets"]))
        assert compiled.nq == 22


def _assets(archive_bytes) -> dict:
    import io
    import zipfile

    archive = zipfile.ZipFile(io.BytesIO(archive_bytes.tobytes()))
    return {name: archive.read(name) for name in archive.namelist()}


#: The dex-urdf right hands with a shipped map (qpretarget/maps/*_hand_dex_urdf.json): their
#: driven fingers, joints, and bounds on the mean fingertip error of the first 300 frames
#: with qp-weighted, over all tips and over the tips of the fingers but the thumb [mm]
#: (measured 5.5 / 0.4, 3.6 / 1.1 and 10.4 / 10.5: each Inspire finger moves with one
#: joint (its intermediate joint follows the proximal one) and cannot spread; the thumbs of
#: Allegro and LEAP cannot follow the human's as closely as their fingers).
DEX_URDF_MAPS = {
    "allegro": (("thumb", "index", "middle", "ring"), 16, 8.0, 2.5),
    "leap": (("thumb", "index", "middle", "ring"), 16, 6.0, 2.5),
    "inspire": (("thumb", "index", "middle", "ring", "little"), 12, 14.0, 14.0),
}


def dex_urdf(hand: str):
    return dex_urdf_dir() / f"{hand}_hand" / f"{hand}_hand_right.urdf"


@pytest.mark.parametrize("hand", sorted(DEX_URDF_MAPS))
def test_a_dex_urdf_hand_picks_its_shipped_map_and_retargets_the_real_landmarks(
        hand, landmarks, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo's mesh warnings go to a log file in the cwd
    fingers, nq, tips_mm, finger_tips_mm = DEX_URDF_MAPS[hand]
    robot = load_model(str(dex_urdf(hand)))
    assert robot.keypoint_map.source.endswith(f"{hand}_hand_dex_urdf.json")
    assert not robot.floating_base and robot.side == "right"
    assert robot.fingers == fingers and robot.nq == nq
    assert robot.palm_points == (0, 5, 9, 13, 17)[:len(fingers)]
    # A hand at its initial configuration: the MCPs in a row across the palm, the wrist
    # below them and every tip farther from the wrist than its MCP.
    points = robot.hand_frame_keypoints()
    wrist, mcps = points[0], points[[5, 9, 13, 17][:len(fingers) - 1]]
    across = mcps[-1] - mcps[0]
    assert np.linalg.norm(np.cross(across, mcps[1] - mcps[0])) < 0.1 * np.dot(across, across)
    assert np.linalg.norm(np.cross(across, wrist - mcps[0])) > 0.5 * np.dot(across, across)
    for finger in fingers:
        chain = robot.finger_points(finger)
        assert np.linalg.norm(points[chain[-1]] - wrist) > np.linalg.norm(
            points[chain[0]] - wrist) + 0.02
    result = Retargeter(robot, controller="qp-weighted").run(*landmarks)
    summary = summarize(result)
    assert summary.joint_limit_violations == 0 and summary.failed_solves == 0
    assert summary.coupling_residual_rad < 1e-6
    assert summary.fingertips_mm < tips_mm
    tips = [robot.finger_points(finger)[-1] for finger in fingers[1:]]
    rows = np.all(np.isfinite(result.desired[:, tips]), axis=(1, 2))
    errors = np.linalg.norm(result.desired[rows][:, tips] - result.robot_points[rows][:, tips],
                            axis=2)
    assert 1000.0 * errors.mean() < finger_tips_mm


def test_the_dex_urdf_maps_name_bodies_of_their_own_hand_only() -> None:
    """So that each hand's map is picked automatically: no other hand file of ../shared
    (the dex-urdf URDFs, the Menagerie MJCFs) has all the bodies a map names."""
    from xml.etree import ElementTree

    from qpretarget.urdf import urdf_links

    hands = {path: set(urdf_links(path)) for path in dex_urdf_dir().glob("*/*.urdf")}
    for path in shared_file("models").glob("*/*_hand.xml"):
        hands[path] = {body.get("name") for body in ElementTree.parse(path).iter("body")}
    for hand in DEX_URDF_MAPS:
        kmap = KeypointMap.load(f"{hand}_hand_dex_urdf")
        bodies = {spec["body"] for spec in kmap.entries.values()} | {kmap.hand_frame}
        assert [path for path, names in hands.items() if bodies <= names] == [dex_urdf(hand)]
