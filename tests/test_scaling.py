"""Tests of the per-finger scaling to robot link lengths (eq. 8-9)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from qpretarget.exceptions import InvalidKeypoints, InvalidParameter, NonFiniteInput
from qpretarget.keypoints import FINGER_CHAINS, FINGERS
from qpretarget.scaling import FingerScaler


def robot_hand() -> np.ndarray:
    """A straight, Shadow-sized hand in its hand frame (z along the fingers) [m].

    Every finger has links of its own lengths (the Shadow Hand's four fingers have the
    same ones): a scaler that gave one finger another's lengths would pass on equal ones.
    """
    points = np.zeros((21, 3))
    lengths = {"thumb": (0.038, 0.032, 0.0275), "index": (0.045, 0.025, 0.026),
               "middle": (0.049, 0.028, 0.027), "ring": (0.046, 0.026, 0.0245),
               "little": (0.039, 0.021, 0.022)}
    bases = {"thumb": [0.034, -0.009, 0.029], "index": [0.033, 0.0, 0.095],
             "middle": [0.011, 0.0, 0.099], "ring": [-0.011, 0.0, 0.095],
             "little": [-0.033, 0.0, 0.08607]}
    for finger, chain in FINGER_CHAINS.items():
        direction = np.array([0.6, 0.0, 0.8]) if finger == "thumb" else np.array([0, 0, 1.0])
        points[chain[0]] = bases[finger]
        for j, length in enumerate(lengths[finger], start=1):
            points[chain[j]] = points[chain[j - 1]] + length * direction
    return points


def human_hand(seed: int, scale: float = 0.05) -> np.ndarray:
    """A random human hand: the robot hand shrunk, bent at random and with noise [m]."""
    rng = np.random.default_rng(seed)
    return 0.85 * robot_hand() + rng.normal(scale=scale * 0.3, size=(21, 3))


@pytest.fixture
def scaler() -> FingerScaler:
    return FingerScaler.from_robot_points(robot_hand())


def _segments(points: np.ndarray, chain: tuple[int, ...]) -> np.ndarray:
    return np.diff(points[list(chain)], axis=0)


@pytest.mark.parametrize("seed", range(10))
def test_segment_lengths_equal_robot_links(scaler: FingerScaler, seed: int) -> None:
    scaled = scaler.scale(human_hand(seed))
    robot = robot_hand()
    for chain in FINGER_CHAINS.values():
        np.testing.assert_allclose(
            np.linalg.norm(_segments(scaled, chain), axis=-1),
            np.linalg.norm(_segments(robot, chain), axis=-1), rtol=0, atol=1e-12)


@pytest.mark.parametrize("seed", range(10))
def test_segment_directions_equal_human_directions(scaler: FingerScaler, seed: int) -> None:
    human = human_hand(seed)
    scaled = scaler.scale(human)
    for chain in FINGER_CHAINS.values():
        ours, theirs = _segments(scaled, chain), _segments(human, chain)
        np.testing.assert_allclose(
            ours / np.linalg.norm(ours, axis=-1, keepdims=True),
            theirs / np.linalg.norm(theirs, axis=-1, keepdims=True), rtol=0, atol=1e-12)


def test_anchors_land_on_robot_anchors_and_wrist_passes(scaler: FingerScaler) -> None:
    human = human_hand(3)
    scaled = scaler.scale(human)
    robot = robot_hand()
    for chain in FINGER_CHAINS.values():
        np.testing.assert_array_equal(scaled[chain[0]], robot[chain[0]])
    np.testing.assert_array_equal(scaled[0], human[0])
    assert scaled is not human


def test_robot_points_are_a_fixed_point(scaler: FingerScaler) -> None:
    robot = robot_hand()
    np.testing.assert_allclose(scaler.scale(robot), robot, rtol=0, atol=1e-12)


def test_points_follow_the_scaled_chain_not_the_human_one(scaler: FingerScaler) -> None:
    # Eq. 8 builds each point from the previously *scaled* point: check by hand on one
    # finger, with human segments that are not parallel.
    human = human_hand(7)
    scaled = scaler.scale(human)
    chain = FINGER_CHAINS["index"]
    lengths = scaler.link_lengths["index"]
    point = robot_hand()[chain[0]]
    for j in range(1, len(chain)):
        v = human[chain[j]] - human[chain[j - 1]]
        point = point + v / np.linalg.norm(v) * lengths[j - 1]
        np.testing.assert_allclose(scaled[chain[j]], point, atol=1e-15)


def test_zero_length_segment_takes_the_reference_direction(scaler: FingerScaler) -> None:
    human = human_hand(1)
    human[7] = human[6]  # index PIP and DIP coincide (an occluded joint)
    human[[17, 18, 19, 20]] = human[17]  # a whole little finger collapsed to one point
    scaled = scaler.scale(human)
    assert np.all(np.isfinite(scaled))
    reference = scaler.reference_directions
    step = scaled[7] - scaled[6]
    np.testing.assert_allclose(step, reference["index"][1] * scaler.link_lengths["index"][1],
                               atol=1e-15)
    np.testing.assert_allclose(scaled[[17, 18, 19, 20]], robot_hand()[[17, 18, 19, 20]],
                               atol=1e-12)
    assert np.isinf(scaler.scale_factors(human)["index"][1])


def test_default_reference_direction_points_away_from_the_wrist() -> None:
    anchor = np.array([0.0, 0.0, 0.1])
    scaler = FingerScaler({"middle": anchor}, {"middle": (0.04, 0.03, 0.02)})
    human = np.zeros((21, 3))  # every segment has zero length
    scaled = scaler.scale(human)
    np.testing.assert_allclose(scaled[[9, 10, 11, 12], 2], [0.1, 0.14, 0.17, 0.19], atol=1e-15)
    # Fingers not configured pass through unchanged.
    np.testing.assert_array_equal(scaled[[5, 6, 7, 8]], human[[5, 6, 7, 8]])


def test_constructor_from_arrays_and_dicts_agree() -> None:
    robot = robot_hand()
    reference = FingerScaler.from_robot_points(robot)
    explicit = FingerScaler(robot, reference.link_lengths, reference.reference_directions)
    human = human_hand(4)
    np.testing.assert_array_equal(explicit.scale(human), reference.scale(human))
    assert explicit.fingers == FINGERS


def test_scale_factors_are_robot_over_human_lengths(scaler: FingerScaler) -> None:
    human = human_hand(2)
    factors = scaler.scale_factors(human)
    for finger, chain in FINGER_CHAINS.items():
        np.testing.assert_allclose(
            factors[finger] * np.linalg.norm(_segments(human, chain), axis=-1),
            scaler.link_lengths[finger], rtol=1e-14)


def test_invalid_configuration_raises() -> None:
    robot = robot_hand()
    with pytest.raises(InvalidParameter, match="thumb, index"):
        FingerScaler(robot, {"pinky": (0.1, 0.1, 0.1)})
    with pytest.raises(InvalidParameter, match="3 finite link lengths"):
        FingerScaler(robot, {"index": (0.1, 0.1)})
    with pytest.raises(InvalidParameter, match="> 0"):
        FingerScaler(robot, {"index": (0.1, 0.0, 0.1)})
    with pytest.raises(InvalidParameter, match="anchor"):
        FingerScaler({"thumb": [0, 0, 0.1]}, {"index": (0.1, 0.1, 0.1)})
    with pytest.raises(InvalidParameter, match="reference_directions"):
        FingerScaler({"index": [0.0, 0.0, 0.0]}, {"index": (0.1, 0.1, 0.1)})
    collapsed = robot.copy()
    collapsed[6] = collapsed[5]
    with pytest.raises(InvalidParameter, match="index.*coincide"):
        FingerScaler.from_robot_points(collapsed)


def test_bad_human_input_raises(scaler: FingerScaler) -> None:
    human = human_hand(0)
    human[4, 2] = np.nan
    with pytest.raises(NonFiniteInput):
        scaler.scale(human)
    with pytest.raises(InvalidKeypoints, match="21, 3"):
        scaler.scale(np.zeros((20, 3)))


coordinate = st.floats(-0.15, 0.15, allow_nan=False, width=64)


@settings(max_examples=200, deadline=None)
@given(human=arrays(float, (21, 3), elements=coordinate))
def test_property_random_hands(human: np.ndarray) -> None:
    scaler = FingerScaler.from_robot_points(robot_hand())
    scaled = scaler.scale(human)
    assert np.all(np.isfinite(scaled))
    np.testing.assert_array_equal(scaled[0], human[0])
    for finger, chain in FINGER_CHAINS.items():
        ours = _segments(scaled, chain)
        np.testing.assert_allclose(np.linalg.norm(ours, axis=-1), scaler.link_lengths[finger],
                                   rtol=0, atol=1e-12)
        theirs = _segments(human, chain)
        norms = np.linalg.norm(theirs, axis=-1)
        usable = norms > 1e-6
        np.testing.assert_allclose(
            ours[usable] / np.linalg.norm(ours[usable], axis=-1, keepdims=True),
            theirs[usable] / norms[usable, None], rtol=0, atol=1e-9)


# --- kills of surviving mutants (tools/mutate.py) --------------------------------------------


def test_more_invalid_configurations_raise() -> None:
    robot = robot_hand()
    good = (0.045, 0.025, 0.026)
    with pytest.raises(InvalidParameter, match="pinky"):     # one unknown among known ones
        FingerScaler(robot, {"index": good, "pinky": good})
    # No fingers at all is a scaler that scales nothing (a robot without finger bases).
    human = robot * 0.8
    np.testing.assert_array_equal(FingerScaler(robot, {}).scale(human), human)
    for bad in (0.0, -1e-9, float("nan"), float("inf")):
        with pytest.raises(InvalidParameter, match="min_segment_length"):
            FingerScaler(robot, {"index": good}, min_segment_length=bad)
    with pytest.raises(InvalidParameter, match="anchor must be 3 finite"):
        FingerScaler({"index": [0.0, 0.1]}, {"index": good})
    with pytest.raises(InvalidParameter, match="anchor must be 3 finite"):
        FingerScaler({"index": [0.0, np.nan, 0.1]}, {"index": good})
    with pytest.raises(InvalidParameter, match="finite link lengths"):
        FingerScaler(robot, {"index": (0.1, np.inf, 0.1)})
    with pytest.raises(InvalidParameter, match="reference directions are zero"):
        FingerScaler(robot, {"index": good}, {"index": [[0.0, 0.0, 1.0], [0.0, 0.0, 0.0],
                                                        [0.0, 0.0, 1.0]]})
    with pytest.raises(InvalidParameter, match="Unknown finger 'pinky'"):
        FingerScaler.from_robot_points(robot, fingers=("index", "pinky"))


def test_properties_report_the_robot_hand(scaler: FingerScaler) -> None:
    robot = robot_hand()
    assert scaler.fingers == FINGERS
    for finger, chain in FINGER_CHAINS.items():
        np.testing.assert_array_equal(scaler.anchors[finger], robot[chain[0]])
        segments = _segments(robot, chain)
        np.testing.assert_allclose(scaler.link_lengths[finger],
                                   np.linalg.norm(segments, axis=-1), rtol=1e-15)
        np.testing.assert_allclose(scaler.reference_directions[finger],
                                   segments / np.linalg.norm(segments, axis=-1, keepdims=True),
                                   atol=1e-15)
    scaler.anchors["index"][0] = 5.0      # copies: the scaler is not changed
    np.testing.assert_array_equal(scaler.anchors["index"], robot[FINGER_CHAINS["index"][0]])


def test_given_reference_directions_are_normalised_and_used() -> None:
    # One direction for all segments (broadcast), or one per segment, each of its own length.
    shared = FingerScaler({"index": [0.0, 0.0, 0.1]}, {"index": (0.04, 0.03, 0.02)},
                          {"index": [3.0, 0.0, 4.0]})
    np.testing.assert_allclose(shared.reference_directions["index"],
                               np.tile([0.6, 0.0, 0.8], (3, 1)), atol=1e-15)
    scaled = shared.scale(np.zeros((21, 3)))                  # no usable human direction
    np.testing.assert_allclose(scaled[8], [0.0, 0.0, 0.1] + 0.09 * np.array([0.6, 0.0, 0.8]),
                               atol=1e-15)
    each = FingerScaler({"index": [0.0, 0.0, 0.1]}, {"index": (0.04, 0.03, 0.02)},
                        {"index": [[3.0, 0.0, 4.0], [0.0, 0.0, 2.0], [0.5, 0.0, 0.0]]})
    np.testing.assert_allclose(each.reference_directions["index"],
                               [[0.6, 0.0, 0.8], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]], atol=1e-15)
    scaled = each.scale(np.zeros((21, 3)))
    np.testing.assert_allclose(scaled[[6, 7, 8]], [[0.024, 0.0, 0.132], [0.024, 0.0, 0.162],
                                                   [0.044, 0.0, 0.162]], atol=1e-15)
