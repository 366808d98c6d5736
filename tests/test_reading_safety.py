"""Issue #24, the reading side: input flags honoured, every reader bounded in what it can
make the program allocate, limits checked before the work, one-line errors for bad input
files, counts that add up, and the file-fuzzing harness."""

from __future__ import annotations

import json
import os
import pickle
import struct
import tracemalloc
import zipfile
import zlib

import numpy as np
import pytest
from conftest import out_settings

from qpretarget import bounds
from qpretarget.apps.cli import main
from qpretarget.apps.fuzz_files import FORMATS, MUTATIONS, files_faults, fuzz_files
from qpretarget.config import QPConfig, RetargeterConfig
from qpretarget.exceptions import (
    InputTooLarge,
    InvalidInputFile,
    InvalidParameter,
    InvalidScene,
    NonFiniteInput,
    RunTooLarge,
)
from qpretarget.filters import OneEuroFilter
from qpretarget.io import read_keypoints
from qpretarget.retarget import Retargeter
from qpretarget.solvers import make_backend
from qpretarget.synth import sample_hpe, slow_trajectory

FRAMES = 13  # a short stream: 0.4 s at 30 Hz


@pytest.fixture(scope="module")
def stream():
    t, frames = sample_hpe(slow_trajectory(duration=0.4), rate=30.0, seed=0)
    return t[:FRAMES], frames[:FRAMES]


def _retarget(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(["retarget", *argv, "--quiet", "--model", "shadow_hand"])
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def _one_line_error(err: str, *words: str) -> None:
    """A CLI error as the house rules want it: one line, no traceback, naming ``words``."""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("qpretarget: error: "), err
    assert "Traceback" not in err
    for word in words:
        assert word in lines[0], (word, lines[0])


def _reduce_pickle(func, args, state=None) -> bytes:
    class Reduce:
        def __reduce__(self):
            return (func, args) if state is None else (func, args, state)

    return pickle.dumps(Reduce(), protocol=2)


# ---- item 2: input flags ---------------------------------------------------------------


def test_frames_marked_invalid_are_skipped_and_counted_by_the_cli(tmp_path, capsys, stream):
    t, frames = stream
    valid = np.ones(len(t), dtype=bool)
    valid[[2, 5, 6]] = False
    path = tmp_path / "flags.npz"
    np.savez(path, keypoints=frames, t=t, valid=valid)
    out = tmp_path / "o.npz"
    rc, printed, _ = _retarget(capsys, str(path), "-o", str(out))
    assert rc == 0
    settings = out_settings(out)
    assert settings["readings_used"] == len(t) - 3
    assert settings["skipped_readings"]["non_finite"] == 3
    assert f"readings used {len(t) - 3}, skipped 3" in printed


def test_every_frame_marked_invalid_is_a_clear_error(tmp_path, capsys, stream):
    t, frames = stream
    path = tmp_path / "none.npz"
    np.savez(path, keypoints=frames, t=t, valid=np.zeros(len(t), dtype=bool))
    rc, _, err = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"))
    assert rc == 2
    _one_line_error(err, f"non_finite {len(t)}")


@pytest.mark.parametrize("word", ["False", "false", "0", "no", " NO "])
def test_string_flags_false_read_as_false(tmp_path, stream, word):
    t, frames = stream
    path = tmp_path / "words.npz"
    np.savez(path, keypoints=frames, t=t, valid=np.array([word] * len(t)))
    assert read_keypoints(path).num_valid == 0
    np.savez(path, world_landmarks=frames, fps=30.0, detected=np.array([word] * len(t)))
    assert read_keypoints(path).num_valid == 0


def test_a_string_that_is_no_flag_is_refused_by_name(tmp_path, stream):
    t, frames = stream
    path = tmp_path / "maybe.npz"
    np.savez(path, keypoints=frames, t=t, valid=np.array(["yes"] * (len(t) - 1) + ["maybe"]))
    with pytest.raises(InvalidInputFile, match=r"valid\[12\] = .*maybe"):
        read_keypoints(path)
    from qpretarget.io import flags

    assert flags(np.array([1, 0, 1]), "valid").tolist() == [True, False, True]
    with pytest.raises(InvalidInputFile, match="valid"):
        flags(np.array([2, 0]), "valid")


def test_fps_beside_the_files_own_times_is_refused(tmp_path, capsys, stream):
    t, frames = stream
    path = tmp_path / "timed.npz"
    np.savez(path, keypoints=frames, t=t)
    rc, _, err = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"), "--fps", "1000")
    assert rc == 2
    _one_line_error(err, "--fps", "own frame times", "--hpe-rate")
    # A rate the times agree with says nothing new: accepted.
    assert read_keypoints(path, fps=30.0).fps == 30.0


# ---- item 4: bounded allocation --------------------------------------------------------


def test_the_unpickler_does_not_call_ndarray_with_a_shape(tmp_path):
    path = tmp_path / "alloc.pkl"
    for shape in ((2**31,), (FRAMES, 21, 3)):  # gigabytes; uninitialised keypoints
        path.write_bytes(_reduce_pickle(np.ndarray, (shape,)))
        with pytest.raises(InvalidInputFile, match=r"numpy\.ndarray\(\.\.\.\) called"):
            read_keypoints(path, fps=30.0)


def test_the_unpickler_rebuilds_arrays_from_their_data_only(tmp_path):
    reconstruct = np.ndarray.__reduce__(np.zeros(1))[0]
    path = tmp_path / "crafted.pkl"
    hostile = [
        _reduce_pickle(reconstruct, (np.ndarray, (2**30,), b"b")),
        _reduce_pickle(reconstruct, (np.ndarray, (0,), b"b"),
                       (1, (2**30, 21, 3), np.dtype("f8"), False, b"\x00" * 8)),
        _reduce_pickle(reconstruct, (np.ndarray, (0,), b"b"),
                       (1, (2**30,), np.dtype("O"), False, [1])),
        b"\x80\x04\x8e" + struct.pack("<Q", 2**40) + b"abcd.",  # BINBYTES8 of 1 TiB
    ]
    tracemalloc.start()
    try:
        for data in hostile:
            path.write_bytes(data)
            with pytest.raises(InvalidInputFile):
                read_keypoints(path, fps=30.0)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 50 * 2**20


def test_pickles_of_frames_still_load_in_every_protocol(tmp_path, stream):
    _, frames = stream
    path = tmp_path / "frames.pkl"
    for protocol in range(pickle.HIGHEST_PROTOCOL + 1):
        for content in (list(frames), frames, [None, *frames[1:].astype(">f4")],
                        [np.asfortranarray(f) for f in frames], [f.tolist() for f in frames]):
            path.write_bytes(pickle.dumps(content, protocol=protocol))
            seq = read_keypoints(path, fps=30.0)
            assert seq.keypoints.shape == (FRAMES, 21, 3)
            np.testing.assert_allclose(seq.keypoints[1:], frames[1:], atol=1e-6)


def test_pickled_references_to_one_frame_are_bounded_as_frames(tmp_path, monkeypatch):
    monkeypatch.setattr(bounds, "MAX_INPUT_BYTES", 2**20)
    frame = [[0.01, 0.02, 0.03]] * 21
    path = tmp_path / "many.pkl"
    path.write_bytes(pickle.dumps([frame] * 10_000, protocol=2))  # 20 KB, 5 MB as frames
    with pytest.raises(InputTooLarge, match="10000 frames"):
        read_keypoints(path, fps=30.0)


def _npy(header: str, payload: bytes) -> bytes:
    text = header.encode("latin1")
    text += b" " * (63 - (10 + len(text)) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(text)) + text + payload


def test_a_lying_npy_header_is_refused_before_allocating(tmp_path):
    path = tmp_path / "lying.npz"
    with zipfile.ZipFile(path, "w") as archive:
        archive.writestr("keypoints.npy", _npy(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (1000000000, 21, 3), }",
            b"\x00" * 1500))
        archive.writestr("fps.npy", _npy(
            "{'descr': '<f8', 'fortran_order': False, 'shape': (), }", struct.pack("<d", 30)))
    tracemalloc.start()
    try:
        with pytest.raises(InvalidInputFile, match="lying header"):
            read_keypoints(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 * 2**20


def _zip_bomb(path, zeros: int, stated: int) -> None:
    """A one-member .npz whose keypoints decompress to ``zeros`` bytes, its zip headers
    stating ``stated`` (and the CRC of that many)."""
    frames = zeros // (21 * 3 * 8)
    header = _npy(f"{{'descr': '<f8', 'fortran_order': False, 'shape': ({frames}, 21, 3), }}",
                  b"")
    squeeze = zlib.compressobj(9, zlib.DEFLATED, -15)
    body = squeeze.compress(header) + squeeze.compress(b"\x00" * zeros) + squeeze.flush()
    # The CRC of what the headers state, so that a lying size reads as a whole member.
    crc = zlib.crc32((header + b"\x00" * zeros)[:stated])
    name = b"keypoints.npy"
    local = struct.pack("<IHHHHHIIIHH", 0x04034B50, 20, 0, 8, 0, 0, crc, len(body), stated,
                        len(name), 0) + name
    central = struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 20, 20, 0, 8, 0, 0, crc,
                          len(body), stated, len(name), 0, 0, 0, 0, 0, 0) + name
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, 1, 1, len(central),
                      len(local) + len(body), 0)
    path.write_bytes(local + body + central + end)


@pytest.mark.parametrize(("stated", "why"), [
    ("honest", "over the bound of 1 MiB"), (1000, "lying header"),
    (0, "header cannot be read")])
def test_a_zip_bomb_is_refused_whatever_its_headers_say(tmp_path, monkeypatch, stated, why):
    monkeypatch.setattr(bounds, "MAX_INPUT_BYTES", 2**20)
    path = tmp_path / "bomb.npz"
    zeros = 8 * 2**20  # 8 MB from 8 KB, against a bound of 1 MB
    _zip_bomb(path, zeros, zeros + 128 if stated == "honest" else stated)
    assert path.stat().st_size < 20_000
    tracemalloc.start()
    try:
        with pytest.raises(InvalidInputFile, match=why):
            read_keypoints(path)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 2 * 2**20


def test_an_archive_of_too_many_members_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(bounds, "MAX_ARCHIVE_MEMBERS", 10)
    path = tmp_path / "many.npz"
    with zipfile.ZipFile(path, "w") as archive:
        for k in range(11):
            archive.writestr(f"m{k}.npy", b"")
    with pytest.raises(InputTooLarge, match="11 members"):
        read_keypoints(path)


def test_a_fifo_is_refused_before_it_is_opened(tmp_path):
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this system")
    fifo = tmp_path / "pipe.npz"
    os.mkfifo(fifo)
    with pytest.raises(InvalidInputFile, match="not a regular file"):
        read_keypoints(fifo)  # would wait for a writer forever if it opened it


def test_a_slow_control_rate_counts_the_summarys_samples(tmp_path, capsys, stream):
    t, frames = stream
    path = tmp_path / "k.npz"
    np.savez(path, keypoints=frames, t=t)
    rc, _, err = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"),
                           "--control-rate", "1e-8")  # 2 steps, 1e8 s apart
    assert rc == 2
    _one_line_error(err, "1e+09 error samples at 10 Hz", "--control-rate")
    with pytest.raises(RunTooLarge):
        Retargeter("shadow_hand", control_rate=1e-8).run(t, frames)
    with pytest.raises(RunTooLarge):  # steps beyond a float (found by the file fuzz)
        Retargeter("shadow_hand", control_rate=1e308).run(t, frames)


# ---- item 6: no unbounded values -------------------------------------------------------


def test_iterations_beyond_the_maximum_are_refused_with_the_range(tmp_path, capsys, stream):
    t, frames = stream
    path = tmp_path / "k.npz"
    np.savez(path, keypoints=frames, t=t)
    rc, _, err = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"),
                           "--iterations", "99999999999999999999")
    assert rc == 2
    _one_line_error(err, "--iterations", "[1, 1000]")
    config = tmp_path / "c.json"
    config.write_text(json.dumps({"controller_config": {"iterations": 1000000000}}))
    rc, _, err = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"), "--config",
                           str(config))
    assert rc == 2
    _one_line_error(err, "--config", "iterations", "[1, 1000]")
    assert QPConfig(iterations=1000).iterations == 1000


@pytest.mark.parametrize("limit", [float("nan"), float("inf"), -1.0, 0.0, "many"])
def test_run_refuses_a_max_bytes_that_is_no_bound(stream, limit):
    t, frames = stream
    with pytest.raises(InvalidParameter, match="max_bytes"):
        Retargeter("shadow_hand").run(t, frames, max_bytes=limit)


@pytest.mark.parametrize(("solver", "options", "why"), [
    ("daqp", {"no_such_option": 3}, "unexpected keyword"),
    ("daqp", {"iter_limit": 0}, "trial solve"),
    ("proxqp", {"bogus": 1}, "it reads eps_abs"),
    ("quadprog", {"bogus": 1}, "takes no settings"),
])
def test_solver_options_the_back_end_cannot_solve_with_are_refused_at_construction(
        solver, options, why):
    pytest.importorskip({"daqp": "daqp", "proxqp": "proxsuite", "quadprog": "quadprog"}[solver])
    with pytest.raises(InvalidParameter, match=why) as error:
        Retargeter("shadow_hand", solver=solver, solver_options=options)
    assert error.value.parameter == "solver_options"
    assert make_backend(solver, eps_abs=1e-7).options["eps_abs"] == 1e-7 if solver == (
        "proxqp") else True


def test_the_cli_exits_2_when_most_solves_fail(tmp_path, capsys, stream, monkeypatch):
    from qpretarget.solvers.backend import QPResult
    from qpretarget.solvers.daqp_backend import DaqpBackend

    t, frames = stream
    path = tmp_path / "k.npz"
    np.savez(path, keypoints=frames, t=t)
    monkeypatch.setattr(DaqpBackend, "solve", lambda self, *args, **kwargs: QPResult(
        None, False, status="failed on purpose"))
    out = tmp_path / "o.npz"
    rc, _, err = _retarget(capsys, str(path), "-o", str(out), "--controller", "qp-weighted")
    assert rc == 2
    _one_line_error(err, "QP solves failed", "--solver")
    assert out.exists()  # the results are written, and said not to be a retargeting


# ---- item 7: the filter and the reading's conversions ------------------------------------


def test_a_reading_without_a_time_after_one_far_ahead_is_skipped(stream):
    _, frames = stream
    retargeter = Retargeter("shadow_hand", keypoint_filter="one-euro")
    assert retargeter.update(frames[0], 1e12)
    assert not retargeter.update(frames[1])  # the clock's time is before 1e12
    assert retargeter.preprocessor.stats.skipped["bad_time"] == 1


def test_a_time_as_a_one_element_array_is_taken(stream):
    _, frames = stream
    retargeter = Retargeter("shadow_hand", keypoint_filter="one-euro")
    assert retargeter.update(frames[0], np.array([0.1]))
    assert retargeter.update(frames[1], np.array(0.2))
    assert OneEuroFilter().update([1.0], np.array([0.5])).tolist() == [1.0]
    with pytest.raises(InvalidParameter, match="one real number"):
        retargeter.update(frames[2], np.array([0.3, 0.4]))


def test_a_masked_reading_is_skipped_as_non_finite(stream):
    _, frames = stream
    retargeter = Retargeter("shadow_hand", keypoint_filter="one-euro")
    mask = np.zeros((21, 3), dtype=bool)
    mask[8] = True
    assert not retargeter.update(np.ma.masked_array(frames[0], mask=mask), 0.1)
    assert retargeter.preprocessor.stats.skipped["non_finite"] == 1
    assert retargeter.update(np.ma.masked_array(frames[0], mask=False), 0.2)
    with pytest.raises(NonFiniteInput):
        OneEuroFilter().update(np.ma.masked_array([1.0, 2.0], mask=[False, True]), 0.0)


# ---- item 8: input files with one-line errors --------------------------------------------


def _config_error(tmp_path, capsys, stream, config: str, *words: str) -> None:
    t, frames = stream
    path = tmp_path / "k.npz"
    np.savez(path, keypoints=frames, t=t)
    rc, _, err = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"), "--config",
                           config)
    assert rc == 2
    _one_line_error(err, "--config", *words)


def test_an_unreadable_config_is_a_one_line_error(tmp_path, capsys, stream):
    _config_error(tmp_path, capsys, stream, str(tmp_path), "is a folder")
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "fifo.json")
        _config_error(tmp_path, capsys, stream, str(tmp_path / "fifo.json"),
                      "not a regular file")
    (tmp_path / "bytes.json").write_bytes(b"\xff\xfe{")
    _config_error(tmp_path, capsys, stream, str(tmp_path / "bytes.json"), "is not JSON")


def test_a_config_hpe_rate_that_is_no_number_is_refused(tmp_path, capsys, stream):
    path = tmp_path / "fast.json"
    path.write_text(json.dumps({"config": {}, "hpe_rate": "fast"}))
    _config_error(tmp_path, capsys, stream, str(path), "hpe_rate", "'fast'")


def test_json_nested_deep_is_refused(tmp_path, capsys, stream):
    path = tmp_path / "deep.json"
    path.write_text("[" * 100_000 + "]" * 100_000)
    _config_error(tmp_path, capsys, stream, str(path), "deeper than 100 levels")
    path.write_text('{"a":' * 500 + "1" + "}" * 500)  # parses, and still too deep
    _config_error(tmp_path, capsys, stream, str(path), "deeper than 100 levels")


@pytest.mark.parametrize(("content", "words"), [
    ("{not json", ("is not JSON",)),
    ('{"keypoints": [["wrist", "wrist"]]}', ("'keypoints' must be an object",)),
    ('{"keypoints": {"wrist": {"site": "wrist"}, "index_tip": {"body": "ffdistal", '
     '"offset": "0 0 0.02"}}}', ("three finite numbers", "'0 0 0.02'")),
    ('{"keypoints": {"wrist": {"site": "wrist"}, "index_tip": {"site": 3}}}',
     ("site must be a site's name",)),
    ('{"keypoints": {"wrist": {"site": "wrist"}, "99": {"site": "index_tip"}}}',
     ("unknown keypoint '99'",)),
])
def test_a_broken_keypoint_map_is_a_one_line_error(tmp_path, capsys, stream, content, words):
    t, frames = stream
    path = tmp_path / "k.npz"
    np.savez(path, keypoints=frames, t=t)
    kmap = tmp_path / "map.json"
    kmap.write_text(content)
    rc, _, err = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"),
                           "--keypoint-map", str(kmap))
    assert rc == 2
    _one_line_error(err, *words)


def test_a_scene_holding_nan_is_refused_naming_the_number(tmp_path):
    from qpretarget.sim.scene import Scene

    path = tmp_path / "scene.xml"
    path.write_text('<mujoco><worldbody><body name="ball" pos="nan 0 0.3"><freejoint '
                    'name="ball_joint"/><geom name="ball_geom" type="sphere" size="0.03"/>'
                    "</body></worldbody></mujoco>")
    with pytest.raises(InvalidScene, match=r"body_pos\[1\] of body 'ball'"):
        Scene(path)


def test_a_recursive_list_pickle_is_a_one_line_error(tmp_path, capsys):
    recursive: list = []
    recursive.append(recursive)
    path = tmp_path / "loop.pkl"
    path.write_bytes(pickle.dumps(recursive))
    rc, _, err = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"), "--fps", "30")
    assert rc == 2
    _one_line_error(err, "frame 0 has shape")


# ---- item 9: counts that add up --------------------------------------------------------


def test_readings_after_the_last_step_are_counted_as_not_reached(tmp_path, capsys, stream):
    t, frames = stream
    result = Retargeter("shadow_hand").run(t, frames, duration=0.1)
    settings = result.settings
    assert settings["readings_not_reached"] > 0
    assert settings["readings_delivered"] == settings["readings_used"] + settings[
        "readings_skipped"]
    assert settings["frames_read"] == (settings["readings_used"] + settings["readings_skipped"]
                                       + settings["readings_not_reached"])
    path = tmp_path / "k.npz"
    np.savez(path, keypoints=frames, t=t)
    rc, printed, _ = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"),
                               "--control-rate", "1e-12")
    assert rc == 0
    assert f"readings used 1, skipped 0, not reached {FRAMES - 1}" in printed


def test_duplicates_the_reader_dropped_are_in_the_summary(tmp_path, capsys, stream):
    t, frames = stream
    times = np.concatenate([t[:3], t[2:3], t[2:3], t[3:]])
    keypoints = np.concatenate([frames[:3], frames[2:3], frames[2:3], frames[3:]])
    path = tmp_path / "dups.npz"
    np.savez(path, keypoints=keypoints, t=times)
    summary = tmp_path / "summary.json"
    rc, printed, _ = _retarget(capsys, str(path), "-o", str(tmp_path / "o.npz"), "--json",
                               str(summary))
    assert rc == 0
    assert f"readings used {FRAMES}, skipped 2" in printed
    data = json.loads(summary.read_text())
    assert data["readings_skipped"] == 2 == data["skipped_readings"]["duplicate_time"]


def test_time_stamps_too_coarse_for_their_spacing_are_refused(tmp_path, stream):
    t, frames = stream
    path = tmp_path / "far.npz"
    np.savez(path, keypoints=frames, t=t + 1e15)
    with pytest.raises(InvalidInputFile, match=r"resolves only 0\.125 s.*t - t\[0\]"):
        read_keypoints(path)
    np.savez(path, keypoints=frames, t=t + 1.7e9)  # Unix time: resolved to 0.24 us
    seq = read_keypoints(path)
    assert len(seq) == FRAMES and seq.duplicates_dropped == 0


# ---- the file-fuzzing harness ----------------------------------------------------------


def test_the_file_fuzz_has_a_mutation_for_every_format():
    covered = {fmt for _, formats in MUTATIONS.values() for fmt in formats}
    assert covered == set(FORMATS)


def test_a_quick_file_fuzz_has_no_traceback(tmp_path):
    report = fuzz_files(60, seed=0, folder=tmp_path)
    assert report["bases_refused"] == []
    assert files_faults(report) == []
    assert report["refused"] + report["accepted"] == 60
    assert report["accepted"] > 0 or report["refused"] == 60


def test_the_cli_runs_the_file_fuzz_and_exits_1_on_a_traceback(capsys, monkeypatch):
    assert main(["bench", "robust", "--files", "8", "--seed", "1"]) == 0
    assert "tracebacks" in capsys.readouterr().out
    monkeypatch.setattr("qpretarget.io._read_npz", lambda *args: 1 / 0)
    assert main(["bench", "robust", "--files", "8", "--seed", "1"]) == 1
    assert "ZeroDivisionError" in capsys.readouterr().err


def test_the_run_budget_is_restored_after_a_fuzz(tmp_path):
    from qpretarget import retarget

    before = retarget.MAX_RUN_BYTES
    fuzz_files(2, seed=0, folder=tmp_path)
    assert retarget.MAX_RUN_BYTES == before
    assert RetargeterConfig().controller  # the module is left usable


def test_a_dex_retargeting_config_that_is_a_fifo_is_refused(tmp_path):
    if not hasattr(os, "mkfifo"):
        pytest.skip("no FIFOs on this system")
    from qpretarget.exceptions import InvalidKeypointMap
    from qpretarget.models import KeypointMap

    fifo = tmp_path / "config.yml"
    os.mkfifo(fifo)
    with pytest.raises(InvalidKeypointMap, match="not a regular file"):
        KeypointMap.from_dex_retargeting(fifo)  # opening it would wait for a writer
