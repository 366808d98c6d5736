"""Left robot hands, and left or right human input on either: the robot's side comes from
its own keypoints, a human hand of the other side is mirrored onto it."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import shared_file

from qpretarget import Retargeter
from qpretarget.io import read_keypoints
from qpretarget.keypoints import MIRROR
from qpretarget.models import load_model


@pytest.fixture(scope="module")
def landmarks():
    sequence = read_keypoints(shared_file("data", "human_hand_video_landmarks.npz"))
    return sequence.t[:120], sequence.keypoints[:120]


def test_the_builtin_hands_are_right_hands() -> None:
    assert load_model("shadow_hand").side == "right" == load_model("shadow_ur10").side


@pytest.mark.parametrize("folder, map_name", [
    ("shadow_hand", "shadow_hand_menagerie_left.json"),
    ("wonik_allegro", "allegro_hand_menagerie.json")])
def test_a_left_model_is_seen_as_left_and_finds_its_shipped_map(folder, map_name) -> None:
    left = load_model(str(shared_file("models", folder, "left_hand.xml")))
    right = load_model(str(shared_file("models", folder, "right_hand.xml")))
    assert (left.side, right.side) == ("left", "right")
    assert left.keypoint_map.source.endswith(map_name)


def test_a_left_robot_follows_a_left_human_as_the_right_robot_a_right_human(
        landmarks) -> None:
    """Menagerie's left Shadow Hand is the right one mirrored: a mirrored stream on it
    gives the right hand's joint angles on the unmirrored stream."""
    t, right_human = landmarks
    left_human = right_human * MIRROR
    right_robot = load_model(str(shared_file("models", "shadow_hand", "right_hand.xml")))
    left_robot = load_model(str(shared_file("models", "shadow_hand", "left_hand.xml")))
    on_right = Retargeter(right_robot, hand="right").run(t, right_human)
    on_left = Retargeter(left_robot, hand="left").run(t, left_human)
    np.testing.assert_allclose(on_left.q, on_right.q, atol=1e-6)
    # A right human on the left robot is mirrored onto it: the same motion again.
    crossed = Retargeter(left_robot, hand="right").run(t, right_human)
    np.testing.assert_allclose(crossed.q, on_right.q, atol=1e-6)


def test_the_wrong_hand_for_a_left_robot_is_skipped_and_named(landmarks) -> None:
    t, right_human = landmarks
    left_robot = load_model(str(shared_file("models", "shadow_hand", "left_hand.xml")))
    retargeter = Retargeter(left_robot, hand="left")
    with pytest.warns(UserWarning, match="is a right hand"):
        retargeter.run(t, right_human)
    assert retargeter.preprocessor.stats.skipped["wrong_hand"] == len(t)
    auto = Retargeter(left_robot, hand="auto")
    auto.run(t, right_human)
    assert auto.preprocessor.stats.skipped["wrong_hand"] == 0
