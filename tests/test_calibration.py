"""The HPE frame's calibration on the first used reading, and taking it again when that
reading proves an outlier (issue 24, item 3: one glitched first reading spoiled a run)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from qpretarget import Retargeter
from qpretarget.exceptions import CalibrationWarning, SkippedReadingWarning
from qpretarget.preprocess import RECALIBRATE_AFTER, Preprocessor
from qpretarget.synth import sample_hpe, slow_trajectory

FAR = np.array([5.0, 0.0, 0.0])  # 5 m off: beyond twice the UR10's reach of 1.66 m


@pytest.fixture(scope="module")
def stream() -> tuple[np.ndarray, np.ndarray]:
    return sample_hpe(slow_trajectory(duration=2.0), rate=30.0, noise_std=0.002, seed=3)


def _run(robot, hpe_t: np.ndarray, frames: np.ndarray, **options):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        retargeter = Retargeter(robot, **options)
        result = retargeter.run(hpe_t, frames)
    return retargeter, result, [type(w.message) for w in caught]


def test_a_glitched_first_reading_is_outvoted_and_the_calibration_taken_again(
        shadow_ur10, stream) -> None:
    hpe_t, frames = stream
    glitched = frames.copy()
    glitched[0] += FAR
    retargeter, result, warned = _run(shadow_ur10, hpe_t, glitched)
    settings = result.settings
    # The glitch and the readings until the vote, no more, are lost.
    assert settings["recalibrations"] == 1
    assert settings["skipped_readings"]["out_of_reach"] == RECALIBRATE_AFTER - 1
    assert settings["readings_used"] == len(frames) - (RECALIBRATE_AFTER - 1)
    assert CalibrationWarning in warned
    # From the reading it was taken again on, the run is the one that started there.
    start = RECALIBRATE_AFTER
    _, clean, _ = _run(shadow_ur10, hpe_t[start:], frames[start:])
    late = result.t >= hpe_t[start] + 0.5
    clean_late = clean.t >= hpe_t[start] + 0.5
    np.testing.assert_allclose(result.extra["palm_target"][late][-10:],
                               clean.extra["palm_target"][clean_late][-10:], atol=1e-9)


def test_a_confirmed_calibration_is_kept_and_later_outliers_skipped(shadow_ur10, stream) -> None:
    hpe_t, frames = stream
    glitched = frames.copy()
    glitched[2:2 + 2 * RECALIBRATE_AFTER] += FAR  # agreeing outliers, after two good readings
    _, result, warned = _run(shadow_ur10, hpe_t, glitched)
    assert result.settings["recalibrations"] == 0
    assert result.settings["skipped_readings"]["out_of_reach"] == 2 * RECALIBRATE_AFTER
    assert CalibrationWarning not in warned and SkippedReadingWarning in warned


def test_outliers_that_disagree_with_each_other_take_no_calibration(shadow_ur10, stream) -> None:
    hpe_t, frames = stream
    glitched = frames.copy()
    glitched[0] += FAR
    for k in range(1, 1 + 2 * RECALIBRATE_AFTER):  # each 20 m from the one before
        glitched[k] += [0.0, 20.0 * (-1) ** k, 20.0 * k]
    retargeter, result, _ = _run(shadow_ur10, hpe_t, glitched)
    stats = retargeter.preprocessor.stats
    assert stats.skipped["out_of_reach"] >= 2 * RECALIBRATE_AFTER
    # Only the good readings after them, which agree, take the calibration again.
    assert stats.recalibrations == 1
    assert result.settings["readings_used"] == (
        len(frames) - 2 * RECALIBRATE_AFTER - (RECALIBRATE_AFTER - 1))


def test_a_calibration_given_by_the_caller_is_never_taken_again(shadow_ur10, stream) -> None:
    hpe_t, frames = stream
    calibrating = Preprocessor(shadow_ur10)
    calibrating.process(frames[0], hpe_t[0])
    given = Preprocessor(shadow_ur10, hpe_to_world=calibrating.hpe_to_world)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SkippedReadingWarning)
        used = [given.process(frame + FAR, t) is not None
                for frame, t in zip(frames, hpe_t, strict=True)]
    assert not any(used)
    assert given.stats.skipped["out_of_reach"] == len(frames)
    assert given.stats.recalibrations == 0
    # The same readings with the calibration taken on the first: taken again on the third.
    own = Preprocessor(shadow_ur10)
    own.process(frames[0], hpe_t[0])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for frame, t in zip(frames[1:], hpe_t[1:], strict=True):
            own.process(frame + FAR, t)
    assert own.stats.recalibrations == 1
