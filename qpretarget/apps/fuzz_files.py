"""File-level fuzzing: seeded broken and hostile input files through ``qpretarget retarget``.

``qpretarget bench robust --files N`` writes N files into a scratch folder, each made from a
valid input of one of the formats the command reads (a plain ``.npz``, a MediaPipe
``.npz``, a pickled list of frames, a ``--config`` JSON, a ``--keypoint-map`` JSON) by one
of :data:`MUTATIONS`: truncations, bit flips, overwritten bytes, lying ``.npy`` headers
(a shape far larger than the data), zip bombs (members that decompress to far more than
the file, with honest or lying zip headers), archives of thousands of members, crafted
pickles (``numpy.ndarray(shape)``, ``_reconstruct`` with a shape, states whose shape lies,
object arrays, stated lengths of terabytes, self-referencing lists, code-running globals)
and JSON nested deep or holding values of the wrong type. Each goes through the command's
own entry point in this process (:func:`qpretarget.apps.cli.main`: reading, the
configuration, the run on a small budget, the outputs), and is counted as refused (the
command's one-line error, rc 2), accepted and run (rc 0), or a traceback (any other
exception out of ``main``: a defect), with the peak resident memory of the process
(``ru_maxrss``) and the largest input.

Report keys (:func:`fuzz_files`): ``files``, ``seed``, ``refused``, ``accepted``,
``tracebacks`` (type -> ``{"count", "example"}``), ``by_mutation`` (mutation ->
``{"files", "refused", "accepted", "tracebacks"}``), ``by_format`` (the same by base
format), ``bases_refused`` (the valid inputs the mutations start from that the command
refused: none, or the counts mean nothing), ``examples`` (mutation -> outcome -> the
command's last line, for the first such file), ``largest_input_bytes``, ``peak_rss_mb``,
``slowest_s`` (with its file's mutation), ``wall_s``.

Example:
    >>> report = fuzz_files(12, seed=1)
    >>> report["refused"] + report["accepted"] + sum(
    ...     t["count"] for t in report["tracebacks"].values()) == 12
    True
"""

from __future__ import annotations

import contextlib
import io
import json
import pickle
import random
import resource
import struct
import sys
import tempfile
import time
import warnings
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic_files import write_bytes_atomic

__all__ = ["FORMATS", "MUTATIONS", "PEAK_RSS_GOAL_MB", "fuzz_files", "format_files_report"]

#: The base inputs, by the name of their format.
FORMATS = ("npz", "mediapipe_npz", "npz_compressed", "pickle", "config_json", "map_json")

#: The run budget of each accepted file [bytes] (``qpretarget.retarget.MAX_RUN_BYTES``
#: while the harness runs): a run any larger is refused, as the command refuses one
#: over its own bound.
RUN_BUDGET_BYTES = 64 * 2**20

#: The goal on the peak resident memory of the process [MB] for inputs under 1 MB.
PEAK_RSS_GOAL_MB = 1024.0

#: Frames of the base inputs (a fraction of a second at 30 Hz: each run is short).
BASE_FRAMES = 8


def _base_inputs(seed: int) -> dict[str, tuple[bytes, str]]:
    """Each format's valid file, as (content, file name ending)."""
    from ..synth import sample_hpe, slow_trajectory

    t, frames = sample_hpe(slow_trajectory(duration=BASE_FRAMES / 30.0), rate=30.0,
                           seed=seed)
    frames, t = frames[:BASE_FRAMES], t[:BASE_FRAMES]

    def npz(compressed: bool = False, **arrays: Any) -> bytes:
        stream = io.BytesIO()
        (np.savez_compressed if compressed else np.savez)(stream, **arrays)
        return stream.getvalue()

    valid = np.ones(len(t), dtype=bool)
    valid[1] = False
    config = {"controller": "qp-weighted", "control_rate": 50.0, "alpha": 0.5,
              "controller_config": {"iterations": 1, "solver": "daqp", "solver_options": {}},
              "model": "shadow_hand"}
    keypoint_map = {"keypoints": {"wrist": {"site": "wrist"},
                                  "index_mcp": {"site": "index_mcp"},
                                  "little_mcp": {"site": "little_mcp"},
                                  "index_tip": {"site": "index_tip"},
                                  "thumb_tip": {"body": "thdistal", "offset": [0, 0, 0.02]}}}
    return {
        "npz": (npz(keypoints=frames, t=t, valid=valid), ".npz"),
        "mediapipe_npz": (npz(world_landmarks=frames, fps=np.float64(30.0),
                              detected=valid), ".npz"),
        "npz_compressed": (npz(True, keypoints=frames, fps=np.float64(30.0)), ".npz"),
        "pickle": (pickle.dumps([None, *frames[1:]], protocol=2), ".pkl"),
        "config_json": (json.dumps(config).encode(), ".json"),
        "map_json": (json.dumps(keypoint_map).encode(), ".json"),
    }


# --- mutations: each takes (content, format, rng) and returns the new content -----------


def _truncate(data: bytes, fmt: str, rng: random.Random) -> bytes:
    return data[:rng.randrange(len(data))]


def _bit_flips(data: bytes, fmt: str, rng: random.Random) -> bytes:
    out = bytearray(data)
    for _ in range(rng.choice((1, 2, 4, 16))):
        k = rng.randrange(len(out))
        out[k] ^= 1 << rng.randrange(8)
    return bytes(out)


def _overwrite(data: bytes, fmt: str, rng: random.Random) -> bytes:
    out = bytearray(data)
    start = rng.randrange(len(out))
    size = rng.choice((1, 4, 8, 64))
    fill = rng.choice((b"\x00", b"\xff", bytes([rng.randrange(256)])))
    out[start:start + size] = fill * len(out[start:start + size])
    return bytes(out)


def _npy(array_header: str, payload: bytes) -> bytes:
    """An ``.npy`` member with the given header dictionary text and data."""
    header = array_header.encode("latin1")
    header += b" " * (63 - (10 + len(header)) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header + payload


def _zip(members: dict[str, bytes], compressed: bool = False) -> bytes:
    stream = io.BytesIO()
    method = zipfile.ZIP_DEFLATED if compressed else zipfile.ZIP_STORED
    with zipfile.ZipFile(stream, "w", method) as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    return stream.getvalue()


_HUGE_SHAPES = ("(1000000000, 21, 3)", "(4611686018427387904, 21, 3)", "(8, 21, 3000000)",
                "(-1, 21, 3)", "(8, 21, 3, 0, 99999999999)")


def _lying_npy_header(data: bytes, fmt: str, rng: random.Random) -> bytes:
    shape = rng.choice(_HUGE_SHAPES)
    dtype = rng.choice(("<f8", "<f8", "|O", "<V16", "<U100000000"))
    members = {"keypoints.npy": _npy(f"{{'descr': '{dtype}', 'fortran_order': False, "
                                     f"'shape': {shape}, }}", b"\x00" * 64),
               "fps.npy": _npy("{'descr': '<f8', 'fortran_order': False, 'shape': (), }",
                               struct.pack("<d", 30.0))}
    return _zip(members, compressed=rng.random() < 0.5)


def _zip_bomb_member(uncompressed: int) -> bytes:
    """A deflated stream of ``uncompressed`` zero bytes (about a thousandth as many)."""
    key = uncompressed
    if key not in _BOMBS:
        compressor = zlib.compressobj(9, zlib.DEFLATED, -15)
        chunk = b"\x00" * (1 << 20)
        parts = [compressor.compress(chunk) for _ in range(uncompressed >> 20)]
        parts.append(compressor.flush())
        _BOMBS[key] = b"".join(parts)
    return _BOMBS[key]


_BOMBS: dict[int, bytes] = {}


def _zip_bomb(data: bytes, fmt: str, rng: random.Random) -> bytes:
    """An .npz whose keypoints decompress to far more than the file (hundreds of MB from
    under 1 MB), its zip headers honest or lying about the size."""
    uncompressed = rng.choice((64, 256, 768)) << 20
    frames = uncompressed // (21 * 3 * 8)
    header = _npy(f"{{'descr': '<f8', 'fortran_order': False, 'shape': ({frames}, 21, 3), }}",
                  b"")
    deflated = zlib.compressobj(9, zlib.DEFLATED, -15)
    body = deflated.compress(header) + deflated.flush(zlib.Z_SYNC_FLUSH)
    body += _zip_bomb_member(uncompressed)
    stated = rng.choice((len(header) + uncompressed, 1000, 2**40, 0))
    crc = _zeros_crc(header, uncompressed) if rng.random() < 0.5 else rng.randrange(2**32)
    return _raw_zip("keypoints.npy", body, stated, crc=crc)


def _zeros_crc(header: bytes, zeros: int) -> int:
    """The CRC-32 of ``header`` then ``zeros`` zero bytes (cached)."""
    key = (header, zeros)
    if key not in _CRCS:
        crc, chunk = zlib.crc32(header), b"\x00" * (1 << 20)
        for _ in range(zeros >> 20):
            crc = zlib.crc32(chunk, crc)
        _CRCS[key] = crc
    return _CRCS[key]


_CRCS: dict[tuple[bytes, int], int] = {}


def _raw_zip(name: str, deflated: bytes, stated_size: int, crc: int) -> bytes:
    """A one-member zip archive with a deflated member and the sizes its headers state."""
    encoded = name.encode()
    zip64 = stated_size >= 0xFFFFFFFF or len(deflated) >= 0xFFFFFFFF
    extra = (struct.pack("<HHQQ", 1, 16, stated_size, len(deflated)) if zip64 else b"")
    size_field = 0xFFFFFFFF if zip64 else stated_size
    compressed_field = 0xFFFFFFFF if zip64 else len(deflated)
    local = struct.pack("<IHHHHHIIIHH", 0x04034B50, 45, 0, 8, 0, 0, crc, compressed_field,
                        size_field, len(encoded), len(extra)) + encoded + extra
    central = struct.pack("<IHHHHHHIIIHHHHHII", 0x02014B50, 45, 45, 0, 8, 0, 0, crc,
                          compressed_field, size_field, len(encoded), len(extra), 0, 0, 0,
                          0, 0) + encoded + extra
    offset = len(local) + len(deflated)
    end = struct.pack("<IHHHHIIH", 0x06054B50, 0, 0, 1, 1, len(central), offset, 0)
    return local + deflated + central + end


def _many_members(data: bytes, fmt: str, rng: random.Random) -> bytes:
    members = {f"m{k}.npy": b"" for k in range(rng.choice((1500, 5000)))}
    return _zip(members)


def _crafted_pickle(data: bytes, fmt: str, rng: random.Random) -> bytes:
    return rng.choice(_PICKLES)


class _Reduce:
    """An object that pickles as ``func(*args)`` (then ``state`` set by BUILD): how a
    hostile pickle is written without writing its opcodes by hand."""

    def __init__(self, func: Any, args: tuple, state: Any = None) -> None:
        self.func, self.args, self.state = func, args, state

    def __reduce__(self) -> tuple:
        return (self.func, self.args) if self.state is None else (
            self.func, self.args, self.state)


def _hostile_pickles() -> tuple[bytes, ...]:
    import os

    reconstruct = np.ndarray.__reduce__(np.zeros(1))[0]  # numpy's _reconstruct
    recursive: list[Any] = []
    recursive.append(recursive)
    row = [0.01, 0.02, 0.03]
    frame = [row] * 21
    return (
        # numpy.ndarray(shape) through REDUCE: 2**31 doubles from 30 bytes, and a small
        # one whose uninitialised memory would become keypoints.
        pickle.dumps(_Reduce(np.ndarray, ((2**31,),)), protocol=2),
        pickle.dumps(_Reduce(np.ndarray, ((BASE_FRAMES, 21, 3),)), protocol=2),
        # _reconstruct with a shape of its own.
        pickle.dumps(_Reduce(reconstruct, (np.ndarray, (2**30,), b"b")), protocol=2),
        # An empty array, then a state whose shape lies about its data; an object array.
        pickle.dumps(_Reduce(reconstruct, (np.ndarray, (0,), b"b"),
                             (1, (2**30, 21, 3), np.dtype("f8"), False, b"\x00" * 8)), 2),
        pickle.dumps(_Reduce(reconstruct, (np.ndarray, (0,), b"b"),
                             (1, (2**30,), np.dtype("O"), False, [1])), protocol=2),
        # Stated lengths of a terabyte (BINBYTES8, BINUNICODE8) holding a few bytes.
        b"\x80\x04\x8e" + struct.pack("<Q", 2**40) + b"abcd.",
        b"\x80\x04\x8d" + struct.pack("<Q", 2**45) + b"ab.",
        # A list holding itself; lists nested 100 000 deep.
        pickle.dumps(recursive, protocol=2),
        b"\x80\x02" + b"]" * 100_000 + b"a" * 99_999 + b".",
        # Code through REDUCE (harmless if it ran: the command `true`).
        pickle.dumps(_Reduce(os.system, ("true",)), protocol=2),
        # 300 000 references to one valid frame: 600 KB that are 150 MB as frames.
        pickle.dumps([frame] * 300_000, protocol=2),
        # Not a list of frames.
        pickle.dumps({"frames": [1, 2]}), pickle.dumps("frames"), pickle.dumps(3.5),
    )


_PICKLES = _hostile_pickles()


def _deep_json(data: bytes, fmt: str, rng: random.Random) -> bytes:
    depth = rng.choice((200, 10_000, 100_000))
    opening, closing = rng.choice((("[", "]"), ('{"a":', "}")))
    return (opening * depth + "1" + closing * depth).encode()


_JSON_VALUES: tuple[Any, ...] = (None, True, 0, -1, 1e308, 1e-320, 10**30, "fast", "", "nan",
                                 [], [1, 2, 3], {}, {"a": {"b": []}}, "0 0 0.02", -0.0)


def _json_types(data: bytes, fmt: str, rng: random.Random) -> bytes:
    """The valid JSON with one value (at any depth) replaced by one of the wrong type."""
    document = json.loads(data)
    places: list[tuple[Any, Any]] = []
    stack = [document]
    while stack:
        item = stack.pop()
        keys = item.keys() if isinstance(item, dict) else range(len(item))
        for key in keys:
            places.append((item, key))
            if isinstance(item[key], (dict, list)):
                stack.append(item[key])
    container, key = rng.choice(places)
    container[key] = rng.choice(_JSON_VALUES)
    text = json.dumps(document)
    if rng.random() < 0.2:
        text = text.replace("50.0", rng.choice(("NaN", "Infinity", "1e999", "-1")))
    return text.encode()


def _npz_values(data: bytes, fmt: str, rng: random.Random) -> bytes:
    """A well-formed archive holding wrong values: string flags, times out of order or
    huge, a wrong shape, a dtype of text, NaN frames."""
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        arrays = {name[:-4]: np.load(io.BytesIO(archive.read(name)))
                  for name in archive.namelist()}
    key = rng.choice(sorted(arrays))
    n = len(arrays.get("keypoints", arrays.get("world_landmarks", ())))
    arrays[key] = rng.choice((
        np.array(["False"] * n), np.array(["yes", "no", "maybe"] * 3)[:n], np.arange(n) * 2,
        np.full(n, np.nan), np.arange(n)[::-1].astype(float), np.arange(n) + 1e15,
        np.zeros((n, 21)), np.array("text"), np.float64(1e-300), np.float64(-30.0),
        np.zeros(0), np.full((n, 21, 3), 1e300), np.arange(n, dtype=np.int8)))
    if rng.random() < 0.3:
        arrays["t"] = np.arange(n) / 30.0 + rng.choice((0.0, 1e9, 1e15))
    stream = io.BytesIO()
    np.savez(stream, **arrays)
    return stream.getvalue()


#: Mutation name -> (function, the formats it applies to).
MUTATIONS: dict[str, tuple[Callable[[bytes, str, random.Random], bytes], tuple[str, ...]]] = {
    "truncate": (_truncate, FORMATS),
    "bit_flips": (_bit_flips, FORMATS),
    "overwrite": (_overwrite, FORMATS),
    "npz_values": (_npz_values, ("npz", "mediapipe_npz", "npz_compressed")),
    "lying_npy_header": (_lying_npy_header, ("npz", "mediapipe_npz", "npz_compressed")),
    "zip_bomb": (_zip_bomb, ("npz", "npz_compressed")),
    "many_members": (_many_members, ("npz",)),
    "crafted_pickle": (_crafted_pickle, ("pickle",)),
    "deep_json": (_deep_json, ("config_json", "map_json")),
    "json_types": (_json_types, ("config_json", "map_json")),
}


def _command(fmt: str, path: Path, folder: Path, good_npz: Path) -> list[str]:
    """The ``qpretarget retarget`` command line that reads ``path`` as ``fmt``."""
    out = str(folder / "out.npz")
    common = ["-o", out, "--quiet", "--model", "shadow_hand"]
    if fmt == "pickle":
        return ["retarget", str(path), "--fps", "30", *common]
    if fmt == "config_json":
        return ["retarget", str(good_npz), "--config", str(path), "-o", out, "--quiet"]
    if fmt == "map_json":
        return ["retarget", str(good_npz), "--keypoint-map", str(path), *common]
    return ["retarget", str(path), *common]


def _peak_rss_mb() -> float:
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024.0


def fuzz_files(files: int, seed: int = 0, folder: str | Path | None = None,
               progress: bool | None = False) -> dict[str, Any]:
    """Generate ``files`` seeded broken files and run each through ``qpretarget retarget``.

    Args:
        files: How many files.
        seed: Seed of the choices and of the base inputs.
        folder: Where the files are written (one at a time, each over the last); default a
            temporary folder, removed after.
        progress: A progress bar (None: when the output is a terminal).

    Returns:
        The report (see the module docstring).
    """
    from .. import retarget
    from .cli import main

    started = time.perf_counter()
    rng = random.Random(seed)
    bases = _base_inputs(seed)
    plan = [(name, fmt) for name, (_, formats) in MUTATIONS.items() for fmt in formats]
    report: dict[str, Any] = {
        "files": files, "seed": seed, "refused": 0, "accepted": 0, "tracebacks": {},
        "by_mutation": {}, "by_format": {}, "examples": {}, "bases_refused": [],
        "largest_input_bytes": 0, "peak_rss_mb": 0.0,
        "slowest_s": {"seconds": 0.0, "mutation": None, "format": None}}
    with contextlib.ExitStack() as stack:
        work = Path(folder) if folder is not None else Path(
            stack.enter_context(tempfile.TemporaryDirectory(prefix="qpretarget-fuzz-")))
        work.mkdir(parents=True, exist_ok=True)
        good_npz = work / "good.npz"
        write_bytes_atomic(good_npz, bases["npz"][0])
        stack.enter_context(warnings.catch_warnings())
        warnings.simplefilter("ignore")
        budget = retarget.MAX_RUN_BYTES
        retarget.MAX_RUN_BYTES = RUN_BUDGET_BYTES
        stack.callback(setattr, retarget, "MAX_RUN_BYTES", budget)
        # Each base input as it is must run: else the counts below say nothing.
        for fmt, (content, suffix) in bases.items():
            path = work / f"input{suffix}"
            write_bytes_atomic(path, content)
            scratch: dict[str, Any] = {"refused": 0, "accepted": 0, "tracebacks": {}}
            if _run_one(main, _command(fmt, path, work, good_npz), scratch) != "accepted":
                report["bases_refused"].append(
                    f"{fmt}: {scratch.get('_last_message') or scratch['tracebacks']}")
        iterator: Any = range(files)
        if progress is None or progress:
            from tqdm import tqdm

            iterator = tqdm(iterator, desc="fuzz files", unit="file",
                            disable=None if progress is None else False)
        for _ in iterator:
            mutation, fmt = rng.choice(plan)
            content, suffix = bases[fmt]
            data = MUTATIONS[mutation][0](content, fmt, rng)
            path = work / f"input{suffix}"
            write_bytes_atomic(path, data)
            report["largest_input_bytes"] = max(report["largest_input_bytes"], len(data))
            outcome = _run_one(main, _command(fmt, path, work, good_npz), report)
            for table, key in (("by_mutation", mutation), ("by_format", fmt)):
                row = report[table].setdefault(
                    key, {"files": 0, "refused": 0, "accepted": 0, "tracebacks": 0})
                row["files"] += 1
                row[outcome] += 1
            message = report.pop("_last_message", "")
            if outcome != "tracebacks":
                report["examples"].setdefault(mutation, {}).setdefault(outcome, message)
            seconds = report.pop("_last_seconds")
            if seconds > report["slowest_s"]["seconds"]:
                report["slowest_s"] = {"seconds": seconds, "mutation": mutation, "format": fmt}
    report["peak_rss_mb"] = _peak_rss_mb()
    report["wall_s"] = time.perf_counter() - started
    return report


def _run_one(main: Callable[[list[str]], int], argv: list[str], report: dict[str, Any]) -> str:
    """Run one command, count its outcome in ``report`` and return it."""
    sink = io.StringIO()
    began = time.perf_counter()
    try:
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            rc = main(argv)
        outcome = "accepted" if rc == 0 else "refused"
    except Exception as error:  # anything out of main is a traceback for the user
        outcome = "tracebacks"
        entry = report["tracebacks"].setdefault(
            type(error).__name__, {"count": 0, "example": f"{argv}: {error}"[:400]})
        entry["count"] += 1
    report["_last_seconds"] = time.perf_counter() - began
    if outcome != "tracebacks":
        report[outcome] += 1
        lines = sink.getvalue().strip().splitlines()
        report["_last_message"] = lines[-1][:300] if lines else ""
    return outcome


def format_files_report(report: dict[str, Any]) -> str:
    """The report as text: counts by mutation, tracebacks with an example each, memory.

    Example:
        >>> print(format_files_report({"files": 1, "seed": 0, "refused": 1, "accepted": 0,
        ...     "tracebacks": {}, "by_mutation": {"truncate": {"files": 1, "refused": 1,
        ...     "accepted": 0, "tracebacks": 0}}, "by_format": {}, "largest_input_bytes": 10,
        ...     "peak_rss_mb": 200.0, "wall_s": 1.0,
        ...     "slowest_s": {"seconds": 0.1, "mutation": "truncate", "format": "npz"}}))
        ... # doctest: +NORMALIZE_WHITESPACE
        mutation            files  refused  accepted  tracebacks
        truncate                1        1         0           0
        total                   1        1         0           0
        largest input 10 B; peak RSS 200 MB (goal < 1024 MB); slowest file 0.10 s (truncate, npz)
    """
    lines = [f"{'mutation':18s}{'files':>7s}{'refused':>9s}{'accepted':>10s}{'tracebacks':>12s}"]
    tracebacks = sum(entry["count"] for entry in report["tracebacks"].values())
    for name, row in sorted(report["by_mutation"].items()):
        lines.append(f"{name:18s}{row['files']:7d}{row['refused']:9d}{row['accepted']:10d}"
                     f"{row['tracebacks']:12d}")
    lines.append(f"{'total':18s}{report['files']:7d}{report['refused']:9d}"
                 f"{report['accepted']:10d}{tracebacks:12d}")
    for name, entry in report["tracebacks"].items():
        lines.append(f"traceback {name} x{entry['count']}: {entry['example']}")
    size = report["largest_input_bytes"]
    shown = f"{size / 2**20:.2f} MB" if size >= 2**20 else (
        f"{size / 2**10:.0f} KB" if size >= 2**10 else f"{size} B")
    slowest = report["slowest_s"]
    lines.append(f"largest input {shown}; peak RSS {report['peak_rss_mb']:.0f} MB (goal < "
                 f"{PEAK_RSS_GOAL_MB:.0f} MB); slowest file {slowest['seconds']:.2f} s "
                 f"({slowest['mutation']}, {slowest['format']})")
    return "\n".join(lines)


def files_faults(report: dict[str, Any]) -> list[str]:
    """What fails the run: any traceback, or a peak memory over the goal for inputs under
    1 MB.

    Example:
        >>> files_faults({"tracebacks": {}, "peak_rss_mb": 10.0, "largest_input_bytes": 5})
        []
    """
    faults = [f"{entry['count']} {name} traceback(s)"
              for name, entry in report["tracebacks"].items()]
    faults += [f"a valid base input is refused ({why})" for why in report.get("bases_refused", ())]
    if report["largest_input_bytes"] < 2**20 and report["peak_rss_mb"] >= PEAK_RSS_GOAL_MB:
        faults.append(f"peak RSS {report['peak_rss_mb']:.0f} MB >= {PEAK_RSS_GOAL_MB:.0f} MB")
    return faults

