"""Robots described by their keypoint maps: fewer fingers, fewer points per finger.

The built-in Shadow Hand stands in for a robot with fewer fingers: its map with the little
finger (or the little and ring fingers) left out drives four (three) fingers, with the
fingers' joints, tasks, scaling, metrics and results files taken from the map alone.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from qpretarget import Retargeter
from qpretarget.control import CONTROLLERS, make_controller
from qpretarget.exceptions import InvalidKeypointMap, InvalidTaskDefinition
from qpretarget.io import KeypointSequence, write_keypoints
from qpretarget.keypoints import FINGER_CHAINS, KEYPOINT_INDEX
from qpretarget.metrics import summarize
from qpretarget.models import KeypointMap, load_model
from qpretarget.synth import sample_hpe, slow_trajectory
from qpretarget.tasks import DipTask, FingertipTask

CONTROLLER_NAMES = ["qp-weighted", "qp-hierarchy", "mink-ik", "clik-single", "clik-augmented",
                    "clik-prioritized"]


def map_without(*left_out: str) -> dict:
    """The built-in hand's map (its keypoint-named sites) without the keypoints named,
    or without every keypoint of the fingers named."""
    names = set()
    for item in left_out:
        names |= ({f"{item}_{part}" for part in ("cmc", "mcp", "pip", "ip", "dip", "tip")}
                  if item in FINGER_CHAINS else {item})
    entries = {name: spec for name, spec in KeypointMap.from_sites().entries.items()
               if name not in names}
    return {"keypoints": entries, "description": f"shadow_hand without {', '.join(left_out)}"}


@pytest.fixture(scope="module")
def four_fingers():
    return load_model("shadow_hand", map_without("little"))


@pytest.fixture(scope="module")
def three_fingers():
    return load_model("shadow_hand", map_without("little", "ring"))


def stream(duration: float = 2.0):
    return sample_hpe(slow_trajectory(duration=duration), rate=30.0)


def test_the_robots_fingers_and_points_come_from_its_map(four_fingers, three_fingers) -> None:
    assert four_fingers.fingers == ("thumb", "index", "middle", "ring")
    assert three_fingers.fingers == ("thumb", "index", "middle")
    assert four_fingers.tip_points == (4, 8, 12, 16)
    assert three_fingers.dip_points == (3, 7, 11)
    assert set(four_fingers.finger_qpos) == set(four_fingers.fingers)
    assert four_fingers.palm_points == (0, 5, 9, 13)
    points = three_fingers.hand_frame_keypoints()
    assert np.isnan(points[13:]).all() and np.isfinite(points[:13]).all()
    with pytest.raises(InvalidTaskDefinition, match="little_tip no robot point"):
        FingertipTask(four_fingers, "little")


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
@pytest.mark.parametrize("robot_fixture", ["four_fingers", "three_fingers"])
def test_every_controller_drives_the_fingers_the_map_has(name, robot_fixture,
                                                         request) -> None:
    robot = request.getfixturevalue(robot_fixture)
    controller = make_controller(name, robot)
    assert set(controller.tracked_points) <= {i for i in range(21) if robot.mapped[i]}
    assert set(robot.tip_points) <= set(controller.tracked_points)
    hpe_t, frames = stream()
    retargeter = Retargeter(robot, controller=controller)
    result = retargeter.run(hpe_t, frames)
    assert np.isfinite(result.q).all()
    assert np.all((result.q >= robot.lower - 1e-9) & (result.q <= robot.upper + 1e-9))
    # The fingers it has follow their targets as closely as on the full hand.
    assert retargeter.tracking_error() < 5e-3
    summary = summarize(result)
    assert set(summary.per_finger_mm) == set(robot.fingers)
    assert np.isfinite(summary.fingertips_mm) and np.isfinite(summary.all_joints_mm)


def test_nothing_drives_a_finger_the_map_leaves_out(four_fingers) -> None:
    hpe_t, frames = stream(1.0)
    partial = Retargeter(four_fingers, controller="qp-hierarchy").run(hpe_t, frames)
    index = list(four_fingers.finger_qpos["index"])
    little = list(load_model("shadow_hand").finger_qpos["little"])
    assert np.ptp(partial.q[:, index], axis=0).max() > 0.2  # the index closes
    assert np.ptp(partial.q[:, little], axis=0).max() < 0.05  # the little finger holds


def test_a_finger_without_a_dip_tracks_the_mapped_point_below_its_tip() -> None:
    """Where the map gives no DIP the second task drives the point nearest below the tip
    (a dex-retargeting config's PIP), so every point a map names is tracked; a finger
    with nothing mapped between base and tip gets its tip task alone."""
    robot = load_model("shadow_hand", map_without("index_dip"))
    assert robot.dip_points == (3, 11, 15, 19)
    assert robot.secondary_points == (3, 6, 11, 15, 19)
    for name in ("qp-weighted", "clik-prioritized", "clik-augmented"):
        controller = make_controller(name, robot)
        assert KEYPOINT_INDEX["index_dip"] not in controller.tracked_points
        assert KEYPOINT_INDEX["index_pip"] in controller.tracked_points
        assert KEYPOINT_INDEX["index_tip"] in controller.tracked_points
    assert DipTask(robot, "index").keypoint_name == "index_pip"
    bare = load_model("shadow_hand", map_without("index_dip", "index_pip"))
    assert bare.secondary_point("index") is None  # the MCP, the finger's base, is not taken
    for name in ("qp-weighted", "clik-prioritized", "clik-augmented"):
        tracked = make_controller(name, bare).tracked_points
        assert not {5, 6, 7} & set(tracked) and 8 in tracked
    with pytest.raises(InvalidTaskDefinition, match="index_dip"):
        DipTask(bare, "index")
    hpe_t, frames = stream(1.0)
    for hand in (robot, bare):
        result = Retargeter(hand, controller="clik-prioritized").run(hpe_t, frames)
        assert np.isfinite(result.q).all()


def test_a_finger_without_its_base_point_is_driven_but_not_scaled() -> None:
    robot = load_model("shadow_hand", map_without("middle_mcp", "middle_pip"))
    retargeter = Retargeter(robot)
    assert "middle" not in retargeter.preprocessor.scaler.fingers
    assert "index" in retargeter.preprocessor.scaler.fingers
    hpe_t, frames = stream(1.0)
    assert np.isfinite(retargeter.run(hpe_t, frames).q).all()


def test_scaling_joins_mapped_points_across_the_ones_left_out() -> None:
    robot = load_model("shadow_hand", map_without("ring_pip"))
    scaler = Retargeter(robot).preprocessor.scaler
    assert scaler.chains["ring"] == (13, 15, 16) and scaler.chains["index"] == (5, 6, 7, 8)
    reference = robot.hand_frame_keypoints()  # the pose the scaler measures the robot at
    mcp_to_dip = float(np.linalg.norm(reference[15] - reference[13]))
    assert scaler.link_lengths["ring"][0] == pytest.approx(mcp_to_dip)
    # A human hand of the robot's own shape, smaller: the mapped points land on the robot's.
    human = np.nan_to_num(reference) * 0.8
    scaled = scaler.scale(human)
    np.testing.assert_allclose(scaled[[13, 15, 16]], reference[[13, 15, 16]], atol=1e-12)


def test_registration_needs_three_palm_points_and_names_the_ones_to_add() -> None:
    robot = load_model("shadow_hand", map_without("index_mcp", "middle_mcp", "ring_mcp"))
    assert robot.palm_points == (0, 17)
    with pytest.raises(InvalidKeypointMap, match="Map index_mcp or middle_mcp or ring_mcp"):
        Retargeter(robot)


def test_palm_points_on_one_line_are_refused() -> None:
    kmap = map_without("index_mcp", "middle_mcp", "ring_mcp", "little_mcp")
    kmap["keypoints"]["index_mcp"] = {"body": "palm", "offset": [0.0, 0.0, 0.05]}
    kmap["keypoints"]["middle_mcp"] = {"body": "palm", "offset": [0.0, 0.0, 0.1]}
    robot = load_model("shadow_hand", kmap)
    with pytest.raises(InvalidKeypointMap, match="lie on one line"):
        Retargeter(robot)


def test_the_command_line_retargets_with_a_partial_map_and_writes_nan_for_the_rest(
        tmp_path) -> None:
    import json

    (tmp_path / "map.json").write_text(json.dumps(map_without("little")))
    hpe_t, frames = stream(1.0)
    write_keypoints(tmp_path / "in.npz", KeypointSequence(hpe_t, frames))
    completed = subprocess.run(
        [sys.executable, "-m", "qpretarget", "retarget", str(tmp_path / "in.npz"), "-o",
         str(tmp_path / "out.npz"), "--model", "shadow_hand", "--keypoint-map",
         str(tmp_path / "map.json"), "--quiet"], capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stderr
    with np.load(tmp_path / "out.npz") as out:
        robot_points = out["robot_points"]
        assert np.isnan(robot_points[:, 17:]).all() and np.isfinite(robot_points[:, :17]).all()
        assert np.isfinite(out["q"]).all()


def test_every_registered_controller_is_covered() -> None:
    assert set(CONTROLLER_NAMES) <= set(CONTROLLERS)


def test_a_map_without_dips_or_wrist_summarises_without_nan_in_words() -> None:
    """No DIP mapped: the summary says so instead of printing nan."""
    from qpretarget.metrics import format_summary

    dipless = load_model("shadow_hand", map_without(
        "thumb_ip", "index_dip", "middle_dip", "ring_dip", "little_dip"))
    hpe_t, frames = stream(2.0)
    summary = summarize(Retargeter(dipless).run(hpe_t, frames))
    assert np.isnan(summary.dips_mm)
    assert "DIPs none mapped" in format_summary(summary) and " nan " not in format_summary(summary)
    assert np.isfinite(summary.lag_s)
