"""Hands other than the built-in Shadow Hand, loaded from their own files (../shared): the
Menagerie Allegro hand with its shipped map, Menagerie scenes with their own objects."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from conftest import shared_file

from qpretarget import Retargeter
from qpretarget.io import read_keypoints
from qpretarget.metrics import summarize
from qpretarget.models import load_model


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
