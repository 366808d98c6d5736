"""Issue 10, the input side: bad readings skipped and counted (or raised when strict), time
stamps and run sizes checked up front, pickles not executed, a left hand told apart."""

from __future__ import annotations

import io
import json
import os
import pickle
import warnings

import numpy as np
import pytest
from conftest import shared_file

from qpretarget import Retargeter
from qpretarget.apps.cli import main
from qpretarget.config import RetargeterConfig
from qpretarget.exceptions import (
    BadReading,
    DegeneratePointSet,
    InvalidInputFile,
    InvalidKeypoints,
    InvalidParameter,
    RunTooLarge,
    SkippedReadingWarning,
    UntrustedPickle,
)
from qpretarget.io import KeypointSequence, read_keypoints, write_keypoints
from qpretarget.keypoints import MIRROR, PALM_INDICES, check_sequence
from qpretarget.preprocess import SKIP_REASONS, Preprocessor, arm_reach
from qpretarget.registration import (
    HANDEDNESS_INDICES,
    HANDEDNESS_MARGIN,
    handedness_score,
    umeyama,
)
from qpretarget.results import RetargetResult
from qpretarget.synth import HumanHand, fist, neutral, sample_hpe, slow_trajectory

LANDMARKS = ("data", "human_hand_video_landmarks.npz")


@pytest.fixture
def stream() -> tuple[np.ndarray, np.ndarray]:
    """A second of the slow synthetic trajectory at 30 Hz, without noise (a right hand)."""
    return sample_hpe(slow_trajectory(duration=1.0), rate=30.0)


def _bad_frames(good: np.ndarray) -> dict[str, np.ndarray]:
    collinear = good.copy()
    collinear[list(PALM_INDICES)] = good[0] + np.linspace(0, 0.08, 5)[:, None] * [1.0, 0, 0]
    return {"all zero": np.zeros((21, 3)), "one spot": np.tile(good[3], (21, 1)),
            "collinear palm": collinear}


# ---- a bad reading is skipped and counted, and never fed to a filter ---------------------


@pytest.mark.parametrize("kind", ["all zero", "one spot", "collinear palm"])
def test_degenerate_reading_is_skipped_counted_and_never_filtered(shadow_ur10, stream, kind):
    _, frames = stream
    bad = _bad_frames(frames[5])[kind]
    seen, unseen = Retargeter(shadow_ur10), Retargeter(shadow_ur10)
    for k in range(5):
        assert seen.update(frames[k], k / 30) and unseen.update(frames[k], k / 30)
    before = seen.targets
    assert seen.update(bad, 5 / 30) is False
    assert seen.targets is before
    assert seen.preprocessor.stats.skipped["degenerate"] == 1
    seen.update(frames[5], 6 / 30)
    unseen.update(frames[5], 6 / 30)
    # Bit for bit what a stream without the bad reading gives: no filter saw it.
    np.testing.assert_array_equal(seen.targets.hand_points, unseen.targets.hand_points)
    np.testing.assert_array_equal(seen.targets.palm_position, unseen.targets.palm_position)
    np.testing.assert_array_equal(seen.targets.palm_rotation, unseen.targets.palm_rotation)


@pytest.mark.parametrize("reason, corrupt", [
    ("non_finite", lambda f: np.where(np.arange(21)[:, None] == 7, np.nan, f)),
    ("implausible_scale", lambda f: f * 1e-200),
    ("implausible_scale", lambda f: f * 10.0),
    ("wrong_hand", lambda f: f * MIRROR),
])
def test_each_bad_reading_has_its_reason_and_leaves_the_filter_alone(shadow_hand, reason,
                                                                     corrupt):
    frame = HumanHand().keypoints(fist())
    pre = Preprocessor(shadow_hand)
    assert pre.process(frame, 0.0) is not None
    state = pre.keypoint_filter.value
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SkippedReadingWarning)
        assert pre.process(corrupt(frame), 0.1) is None
    assert pre.stats.skipped[reason] == 1 and pre.stats.skipped_total == 1
    np.testing.assert_array_equal(pre.keypoint_filter.value, state)


def test_strict_raises_a_bad_reading_with_its_reason(shadow_hand):
    frame = HumanHand().keypoints(neutral())
    for strict in (Retargeter(shadow_hand, strict=True),
                   Retargeter(shadow_hand, config=RetargeterConfig(strict=True))):
        assert strict.config.strict and strict.settings["strict"]
        with pytest.raises(BadReading, match="coincide") as error:
            strict.update(np.zeros((21, 3)))
        assert error.value.reason == "degenerate"
        assert isinstance(error.value.__cause__, DegeneratePointSet)
        with pytest.raises(BadReading) as error:
            strict.update(frame * MIRROR)
        assert error.value.reason == "wrong_hand"
    assert Retargeter(shadow_hand).update(np.zeros((21, 3))) is False


def test_strict_run_names_the_reading(shadow_hand, stream):
    hpe_t, frames = stream
    frames = frames.copy()
    frames[10] = 0.0
    with pytest.raises(BadReading, match=r"t = 0.333333 s \(delivered reading 10\).*--strict"):
        Retargeter(shadow_hand, strict=True).run(hpe_t, frames)


def test_run_reports_skips_by_reason_in_the_results_file(shadow_hand, stream, tmp_path):
    hpe_t, frames = stream
    frames = frames.copy()
    frames[4] = 0.0
    frames[8, 3] = np.nan
    frames[12] = frames[12] * 1e-200
    with pytest.warns(SkippedReadingWarning, match="spans"):
        result = Retargeter(shadow_hand).run(hpe_t, frames)
    assert result.q.shape[0] == 101  # the whole run, not cut at the bad reading
    skipped = result.settings["skipped_readings"]
    assert set(skipped) == set(SKIP_REASONS)
    assert (skipped["degenerate"], skipped["non_finite"], skipped["implausible_scale"]) == (1, 1, 1)
    assert result.settings["readings_skipped"] == 3
    assert result.settings["readings_used"] == len(frames) - 3
    assert result.settings["readings_skipped_non_finite"] == 1  # the existing key stays
    loaded = RetargetResult.load(result.save(tmp_path / "out.npz"))
    assert loaded.settings["skipped_readings"] == skipped


def test_a_warned_reason_warns_once_per_stream(shadow_hand):
    frame = HumanHand().keypoints(neutral())
    pre = Preprocessor(shadow_hand)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for k in range(3):
            pre.process(frame * MIRROR, float(k))
        pre.process(np.zeros((21, 3)), 4.0)  # degenerate: counted, not warned
    assert [type(w.message) for w in caught] == [SkippedReadingWarning]
    assert "--hand left" in str(caught[0].message)
    assert pre.stats.skipped["wrong_hand"] == 3


def test_caller_mistakes_are_our_errors_in_every_mode(shadow_hand):
    frame = HumanHand().keypoints(neutral())
    text = frame.astype(object)
    text[3, 1] = "x"
    retargeter = Retargeter(shadow_hand)
    with pytest.raises(InvalidKeypoints, match="not a real number"):
        retargeter.update(text)
    with pytest.raises(InvalidKeypoints, match="complex"):
        retargeter.update(frame + 1e-3j)
    with pytest.raises(InvalidKeypoints, match=r"\(21, 3\)"):
        retargeter.update(frame[:20])
    with pytest.raises(InvalidKeypoints, match="text"):
        retargeter.update(frame.astype(str))
    # An object array of numbers and a float32 array are fine.
    assert retargeter.update(frame.astype(object)) and retargeter.update(frame.astype(np.float32))


def test_a_tiny_hand_has_a_fit_not_a_division_by_zero():
    palm = HumanHand().keypoints(neutral())[list(PALM_INDICES)]
    assert umeyama(palm * 1e-200, palm).scale == pytest.approx(1e200, rel=1e-9)
    fit = umeyama(palm, palm * 1.3 + 0.1)
    assert fit.scale == pytest.approx(1.3, rel=1e-12)  # ordinary sizes: unchanged
    with pytest.raises(DegeneratePointSet, match="not a finite number"):
        umeyama(palm * 1e-310, palm)


def test_a_fixed_target_can_skip_its_check_and_gives_the_same_fit():
    palm = HumanHand().keypoints(neutral())[list(PALM_INDICES)]
    target = palm * 1.2 + 0.05
    checked = umeyama(palm, target)
    unchecked = umeyama(palm, target, check_target=False)
    assert unchecked.scale == checked.scale
    np.testing.assert_array_equal(unchecked.rotation, checked.rotation)
    line = np.linspace(0, 0.1, 5)[:, None] * [1.0, 0.0, 0.0]
    with pytest.raises(DegeneratePointSet, match="target points are collinear"):
        umeyama(palm, line)
    assert umeyama(palm, line, check_target=False).scale > 0.0  # not checked: fitted
    with pytest.raises(DegeneratePointSet, match="source"):
        umeyama(line, palm, check_target=False)  # the reading is always checked


def test_one_out_of_scale_frame_does_not_refuse_a_recording(stream):
    _, frames = stream
    frames = frames.copy()
    frames[3] *= 1000.0
    assert check_sequence(frames).shape == frames.shape
    with pytest.raises(InvalidKeypoints, match="millimetres"):
        check_sequence(frames * 1000.0)


# ---- palm targets beyond the arm's reach -----------------------------------------------


def test_a_palm_target_out_of_reach_is_skipped_and_warned(shadow_ur10, stream):
    _, frames = stream
    base, reach = arm_reach(shadow_ur10)
    assert 1.0 < reach < 3.0
    retargeter = Retargeter(shadow_ur10)
    for k in range(5):
        retargeter.update(frames[k], k / 30)
    palm = retargeter.targets.palm_position.copy()
    with pytest.warns(SkippedReadingWarning, match="reach"):
        assert not retargeter.update(frames[5] + [1e6, 0.0, 0.0], 5 / 30)
    assert retargeter.preprocessor.stats.skipped["out_of_reach"] == 1
    np.testing.assert_array_equal(retargeter.targets.palm_position, palm)
    assert retargeter.update(frames[5] + [0.5, 0.0, 0.0], 6 / 30)  # far, but an arm's move


def test_reach_is_not_checked_without_an_arm_or_without_palm_tracking(shadow_hand, shadow_ur10):
    assert arm_reach(shadow_hand) is None
    assert Retargeter(shadow_hand).preprocessor.reach is None
    assert Retargeter(shadow_ur10, track_palm=False).preprocessor.reach is None
    assert Retargeter(shadow_ur10).preprocessor.reach is not None


# ---- time stamps, rates and the run's size ---------------------------------------------


def test_update_skips_times_that_do_not_increase(shadow_hand):
    frame = HumanHand().keypoints(neutral())
    retargeter = Retargeter(shadow_hand, keypoint_filter="one-euro",
                            filter_params={"min_cutoff": 1.0, "beta": 1.0})
    assert retargeter.update(frame, 1.0)
    assert not retargeter.update(frame, 1.0)
    assert not retargeter.update(frame, 0.5)
    assert not retargeter.update(frame, float("nan"))
    assert retargeter.update(frame, 1.1)
    skipped = retargeter.preprocessor.stats.skipped
    assert (skipped["duplicate_time"], skipped["bad_time"]) == (1, 2)


@pytest.mark.parametrize("edit, message", [
    (lambda t: np.where(np.arange(t.size) == 5, np.nan, t), r"hpe_t\[5\] = nan"),
    (lambda t: np.where(np.arange(t.size) == t.size - 1, np.inf, t), r"hpe_t\[30\] = inf"),
    (lambda t: np.concatenate([t[:10], t[10:] - 0.5]), r"hpe_t\[10\] = .* comes before hpe_t\[9\]"),
    (lambda t: t[::-1], r"hpe_t\[1\] = .* comes before hpe_t\[0\]"),
])
def test_run_refuses_bad_times_naming_the_reading(shadow_hand, stream, edit, message):
    hpe_t, frames = stream
    with pytest.raises(InvalidParameter, match=message):
        Retargeter(shadow_hand).run(edit(hpe_t), frames)


def test_run_drops_and_counts_repeated_times_or_refuses_them(shadow_hand, stream):
    hpe_t, frames = stream
    repeated = hpe_t.copy()
    repeated[7] = repeated[6]
    result = Retargeter(shadow_hand).run(repeated, frames)
    assert result.settings["skipped_readings"]["duplicate_time"] == 1
    assert result.settings["readings_delivered"] == len(frames) - 1
    assert result.hpe_t.size == len(frames)  # the input as given stays in the file
    with pytest.raises(InvalidParameter, match=r"hpe_t\[7\] = hpe_t\[6\]"):
        Retargeter(shadow_hand).run(repeated, frames, duplicate_times="refuse")
    with pytest.raises(InvalidParameter, match="duplicate_times"):
        Retargeter(shadow_hand).run(hpe_t, frames, duplicate_times="keep")


@pytest.mark.parametrize("duration", [float("nan"), float("inf"), -1.0])
def test_run_refuses_a_bad_duration(shadow_hand, stream, duration):
    with pytest.raises(InvalidParameter, match="duration"):
        Retargeter(shadow_hand).run(*stream, duration=duration)


def test_a_run_over_the_memory_bound_is_refused_before_allocating(shadow_hand, stream,
                                                                   monkeypatch):
    import tracemalloc

    from qpretarget import retarget

    _, frames = stream
    # The small bounds first: without the check, this fails here instead of allocating.
    with pytest.raises(RunTooLarge):
        Retargeter(shadow_hand).run(*stream, max_bytes=100_000)
    monkeypatch.setattr(retarget, "MAX_RUN_BYTES", 100_000)
    with pytest.raises(RunTooLarge):
        Retargeter(shadow_hand).run(*stream)
    assert Retargeter(shadow_hand).run(*stream, max_bytes=10**9).q.shape[0] == 101
    monkeypatch.undo()
    tracemalloc.start()
    with pytest.raises(RunTooLarge, match=r"GiB, over the limit of 2 GiB.*--fps"):
        Retargeter(shadow_hand).run(np.arange(len(frames)) / 1e-6, frames)  # a tiny fps
    with pytest.raises(RunTooLarge, match="readings resampled"):
        Retargeter(shadow_hand).run(*stream, hpe_rate=1e12)
    with pytest.raises(RunTooLarge):
        Retargeter(shadow_hand).run(np.array([-1e308, *stream[0][1:-1], 1e308]), frames)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 50e6  # nothing of the 6,500 GiB was allocated


@pytest.mark.parametrize("rate", [float("nan"), float("inf"), 0.0])
def test_a_bad_control_rate_is_refused_by_the_constructor(shadow_hand, rate):
    with pytest.raises(InvalidParameter, match="control_rate"):
        Retargeter(shadow_hand, control_rate=rate)


# ---- pickled input ---------------------------------------------------------------------


class _Marker:
    """A pickle that makes a folder when loaded: what an attacker's file would do."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.makedirs, (self.path,))


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_plain_pickles_load_without_trust(tmp_path, protocol):
    frames = [HumanHand().keypoints(neutral()), None, HumanHand().keypoints(fist())]
    path = tmp_path / "frames.pkl"
    path.write_bytes(pickle.dumps(frames, protocol=protocol))
    seq = read_keypoints(path, fps=30.0)
    assert seq.valid.tolist() == [True, False, True]
    np.testing.assert_array_equal(seq.keypoints[2], frames[2])
    path.write_bytes(pickle.dumps(np.stack([frames[0]] * 2), protocol=protocol))
    assert len(read_keypoints(path, fps=np.float64(30.0))) == 2


@pytest.mark.parametrize("module", ["numpy.core", "numpy._core"])
@pytest.mark.parametrize("name", ["multiarray._reconstruct", "multiarray.scalar",
                                  "numeric._frombuffer"])
def test_pickles_of_numpy_1_and_2_load_on_either(module, name):
    """numpy 1 names its core modules numpy.core, numpy 2 numpy._core (numpy 1.26 has only
    part of it, no numpy._core.numeric): the safe unpickler finds each global a plain
    pickle of either names in the running numpy (protocol 5 names numeric._frombuffer)."""
    from qpretarget.io import _SafeUnpickler

    submodule, attribute = name.split(".")
    found = _SafeUnpickler(io.BytesIO(b"")).find_class(f"{module}.{submodule}", attribute)
    assert callable(found)


def test_a_pickle_that_runs_code_is_refused_unless_trusted(tmp_path):
    marker = tmp_path / "marker"
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps([_Marker(marker)]))
    with pytest.raises(UntrustedPickle,
                       match=r"unpickler for os\.makedirs.*trust_pickle") as error:
        read_keypoints(path, fps=30.0)
    assert error.value.message_for("--trust-pickle").count("--trust-pickle") == 1
    assert not marker.exists()
    trusted = read_keypoints(path, fps=30.0, trust_pickle=True)  # it runs, giving None
    assert marker.exists() and trusted.num_valid == 0


def test_cli_refuses_an_untrusted_pickle_and_names_the_flag(tmp_path, capsys):
    marker = tmp_path / "marker"
    _, frames = sample_hpe(slow_trajectory(duration=0.5), rate=30.0)
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps((list(frames), _Marker(marker))))
    out = tmp_path / "o.npz"
    assert main(["retarget", str(path), "-o", str(out), "--fps", "30", "--quiet"]) == 2
    assert "--trust-pickle" in capsys.readouterr().err
    assert not marker.exists() and not out.exists()


# ---- handedness ------------------------------------------------------------------------


def test_handedness_score_changes_sign_in_a_mirror(shadow_hand):
    reference = shadow_hand.hand_frame_keypoints()[list(HANDEDNESS_INDICES)]
    frame = HumanHand().keypoints(neutral())[list(HANDEDNESS_INDICES)]
    score = handedness_score(frame, reference)
    assert score > HANDEDNESS_MARGIN
    assert handedness_score(frame * MIRROR, reference) == pytest.approx(-score, rel=1e-9)


def test_hand_options_on_a_mirrored_stream(shadow_hand, stream):
    hpe_t, frames = stream
    right = Retargeter(shadow_hand).run(hpe_t, frames)
    with pytest.warns(SkippedReadingWarning, match="left hand"):
        refused = Retargeter(shadow_hand).run(hpe_t, frames * MIRROR)
    assert refused.settings["skipped_readings"]["wrong_hand"] == len(frames)
    assert refused.settings["readings_used"] == 0
    for hand in ("left", "auto"):
        mirrored = Retargeter(shadow_hand, hand=hand).run(hpe_t, frames * MIRROR)
        assert mirrored.settings["readings_mirrored"] == len(frames)
        assert mirrored.settings["hand"] == hand
        # Mirrored back exactly (a sign flip): the same run as the right hand's.
        np.testing.assert_array_equal(mirrored.desired, right.desired)
    auto = Retargeter(shadow_hand, hand="auto").run(hpe_t, frames)
    assert auto.settings["readings_mirrored"] == 0
    np.testing.assert_array_equal(auto.desired, right.desired)
    with pytest.warns(SkippedReadingWarning, match="right hand"):
        wrong = Retargeter(shadow_hand, hand="left").run(hpe_t, frames)
    assert wrong.settings["skipped_readings"]["wrong_hand"] == len(frames)


def test_auto_follows_a_change_of_hand_and_restarts_the_filters(shadow_hand):
    frame = HumanHand().keypoints(fist())
    pre = Preprocessor(shadow_hand, hand="auto")
    for k in range(3):
        pre.process(frame, float(k))
    assert pre.process(frame * MIRROR, 3.0) is not None
    assert (pre.stats.mirrored, pre.stats.hand_changes) == (1, 1)
    # The mirrored reading back to a right hand is the reading itself, unfiltered.
    np.testing.assert_allclose(pre.keypoint_filter.value, frame, atol=1e-15)
    with pytest.raises(InvalidParameter, match="hand"):
        Preprocessor(shadow_hand, hand="both")


def test_hand_is_a_configuration_setting():
    config = RetargeterConfig(hand="auto")
    assert RetargeterConfig.from_dict(config.to_dict()).hand == "auto"
    assert RetargeterConfig().hand == "right" and RetargeterConfig().strict is False
    with pytest.raises(InvalidParameter, match="hand"):
        RetargeterConfig(hand="both")


def test_the_shared_video_is_a_right_hand(shadow_hand):
    """MediaPipe labels this right hand "Left"; the geometry says right, on every frame."""
    path = shared_file(*LANDMARKS)
    with np.load(path) as data:
        labels = str(data["handedness"]) if "handedness" in data.files else ""
    seq = read_keypoints(path)
    reference = shadow_hand.hand_frame_keypoints()[list(HANDEDNESS_INDICES)]
    frames = seq.keypoints[seq.valid]
    scores = np.array([handedness_score(f[list(HANDEDNESS_INDICES)], reference)
                       for f in frames])
    assert "Left" in labels
    assert scores.min() > HANDEDNESS_MARGIN
    assert np.array([handedness_score(f[list(HANDEDNESS_INDICES)] * MIRROR, reference)
                     for f in frames]).max() < -HANDEDNESS_MARGIN
    result = Retargeter(shadow_hand).run(seq.t, seq.keypoints)
    assert result.settings["skipped_readings"]["wrong_hand"] == 0


# ---- the command line ------------------------------------------------------------------


def _write(tmp_path, frames, name="input.npz"):
    return write_keypoints(tmp_path / name, KeypointSequence(np.arange(len(frames)) / 30.0,
                                                             frames))


def test_cli_keeps_running_over_a_bad_frame_and_counts_it(tmp_path, capsys):
    _, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0)
    frames[10] = 0.0
    source, out = _write(tmp_path, frames), tmp_path / "out.npz"
    summary = tmp_path / "s.json"
    assert main(["retarget", str(source), "-o", str(out), "--model", "shadow_hand",
                 "--json", str(summary), "--quiet"]) == 0
    assert "skipped readings: 1 (degenerate 1)" in capsys.readouterr().out
    with np.load(out) as data:
        settings = json.loads(str(data["settings"]))
    assert settings["skipped_readings"]["degenerate"] == 1
    assert json.loads(summary.read_text())["skipped_readings"]["degenerate"] == 1
    assert main(["retarget", str(source), "-o", str(out), "--model", "shadow_hand",
                 "--strict", "--quiet"]) == 2
    assert "(degenerate)" in capsys.readouterr().err


def test_cli_hand_flag_and_a_run_with_no_reading_used(tmp_path, capsys):
    _, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0)
    source, out = _write(tmp_path, frames * MIRROR), tmp_path / "out.npz"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", SkippedReadingWarning)
        assert main(["retarget", str(source), "-o", str(out), "--model", "shadow_hand",
                     "--quiet"]) == 2
    assert "pass --hand left" in capsys.readouterr().err and not out.exists()
    assert main(["retarget", str(source), "-o", str(out), "--model", "shadow_hand",
                 "--hand", "left", "--quiet"]) == 0
    with np.load(out) as data:
        settings = json.loads(str(data["settings"]))
    assert settings["hand"] == "left" and settings["config"]["hand"] == "left"
    assert settings["readings_mirrored"] == len(frames)


def test_cli_counts_the_frames_the_reader_dropped(tmp_path, capsys):
    _, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0)
    t = np.arange(len(frames)) / 30.0
    t[5] = t[4]
    source, out = tmp_path / "dup.npz", tmp_path / "out.npz"
    np.savez(source, keypoints=frames, t=t)
    assert main(["retarget", str(source), "-o", str(out), "--model", "shadow_hand",
                 "--quiet"]) == 0
    assert "duplicate_time 1" in capsys.readouterr().out
    with np.load(out) as data:
        settings = json.loads(str(data["settings"]))
    assert settings["skipped_readings"]["duplicate_time"] == 1
    assert settings["frames_read"] == len(frames)


def test_cli_refuses_a_tiny_fps_with_the_reason(tmp_path, capsys):
    _, frames = sample_hpe(slow_trajectory(duration=1.0), rate=30.0)
    source = tmp_path / "k.npz"
    np.savez(source, keypoints=frames)
    assert main(["retarget", str(source), "-o", str(tmp_path / "o.npz"), "--fps", "1e-6",
                 "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "over the limit of 2 GiB" in err and "--fps" in err


def test_reader_refuses_a_non_finite_time_naming_the_frame(tmp_path):
    frames = np.stack([HumanHand().keypoints(neutral())] * 3)
    np.savez(tmp_path / "k.npz", keypoints=frames, t=np.array([0.0, np.inf, 0.2]))
    with pytest.raises(InvalidInputFile, match=r"t\[1\] = inf"):
        read_keypoints(tmp_path / "k.npz")
