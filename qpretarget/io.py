"""Reading and writing keypoint sequences: plain npz, MediaPipe landmark files, pickled lists.

Every reader returns a :class:`KeypointSequence` in metres and seconds. A frame that holds
any non-finite value (an undetected hand, a NaN from the estimator) is kept, marked False in
``valid``, and left for downstream to skip and count; only a file that cannot describe a
keypoint sequence at all raises. A pickle is unpickled with a loader that builds numpy
arrays, lists, tuples, dicts and numbers only, since unpickling anything else can run code;
``trust_pickle=True`` (``--trust-pickle``) lifts that for a file you trust.

Example:
    >>> import tempfile, pathlib
    >>> import numpy as np
    >>> seq = KeypointSequence(t=np.arange(3) / 30.0, keypoints=np.zeros((3, 21, 3)), fps=30.0)
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     path = write_keypoints(pathlib.Path(folder) / "hand.npz", seq)
    ...     read_keypoints(path).keypoints.shape
    (3, 21, 3)
"""

from __future__ import annotations

import io
import math
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .atomic_files import write_with
from .exceptions import (
    OPTION,
    InputFileNotFound,
    InvalidInputFile,
    InvalidKeypoints,
    InvalidParameter,
    UntrustedPickle,
)
from .keypoints import NUM_KEYPOINTS, as_float_array, check_sequence

__all__ = [
    "DUPLICATE_TIMES",
    "DuplicateTimes",
    "KeypointSequence",
    "SUPPORTED_SUFFIXES",
    "check_regular_file",
    "read_keypoints",
    "write_keypoints",
]

#: File name endings :func:`read_keypoints` understands.
SUPPORTED_SUFFIXES: tuple[str, ...] = (".npz", ".pkl", ".pickle")

_PLAIN_HELP = (
    "the plain format: 'keypoints' (T, 21, 3) in metres, with 't' (T,) in seconds or 'fps'"
)
_MEDIAPIPE_HELP = "the MediaPipe format: 'world_landmarks' (T, 21, 3), 'fps', 'detected' (T,)"

#: What a reader does with a frame whose time repeats the previous frame's: drop it (and
#: count it in :attr:`KeypointSequence.duplicates_dropped`), or refuse the file.
DuplicateTimes = Literal["drop", "refuse"]
DUPLICATE_TIMES: tuple[DuplicateTimes, ...] = ("drop", "refuse")

#: The only globals the safe unpickler builds: numpy's array and scalar reconstructors and
#: the bytes decoder of protocol 2. Lists, tuples, dicts, strings, numbers and None need no
#: global. (numpy < 2 wrote ``numpy.core``, numpy 2 writes ``numpy._core``.)
_SAFE_GLOBALS = frozenset({
    ("numpy", "ndarray"), ("numpy", "dtype"), ("_codecs", "encode"),
    *((f"numpy.{core}.multiarray", name) for core in ("core", "_core")
      for name in ("_reconstruct", "scalar")),
    *((f"numpy.{core}.numeric", "_frombuffer") for core in ("core", "_core")),
})


#: The package of the running numpy's core modules (numpy 2 renamed ``numpy.core``).
_NUMPY_CORE = ("numpy._core." if np.lib.NumpyVersion(np.__version__) >= "2.0.0"
               else "numpy.core.")


class _SafeUnpickler(pickle.Unpickler):
    """An unpickler that builds numpy arrays, lists, tuples, dicts and numbers only."""

    def find_class(self, module: str, name: str):
        if (module, name) not in _SAFE_GLOBALS:
            raise _NeedsTrust(f"{module}.{name}")
        # A pickle names the core modules of the numpy that wrote it; take them from the
        # running numpy's (numpy 2's shim for the old name warns, numpy 1 has no new name).
        for written in ("numpy.core.", "numpy._core."):
            if module.startswith(written):
                module = _NUMPY_CORE + module[len(written):]
                break
        return super().find_class(module, name)


class _NeedsTrust(pickle.UnpicklingError):
    """The pickle asks for a global the safe unpickler does not build."""


@dataclass
class KeypointSequence:
    """A sequence of 21-point hand frames with their times.

    Attributes:
        t: Frame times [s], shape (T,), finite and strictly increasing.
        keypoints: Keypoints [m], shape (T, 21, 3), MediaPipe order. Frames with NaN are
            allowed (undetected hands).
        source: Where the frames came from (a file path, or any label).
        fps: Nominal frame rate [Hz], or None when only ``t`` is known.
        valid: Per frame, True when every coordinate is finite, shape (T,). When given,
            it is combined (logical and) with finiteness, so a NaN frame is never valid.
        duplicates_dropped: Frames the reader dropped because their time repeated the
            previous frame's (``read_keypoints(duplicate_times="drop")``).

    Raises:
        InvalidKeypoints: Wrong shapes, bad times, a bad fps, or coordinates that look like
            millimetres.

    Example:
        >>> frames = np.zeros((2, 21, 3)); frames[1] = np.nan
        >>> seq = KeypointSequence(t=np.array([0.0, 0.1]), keypoints=frames)
        >>> seq.valid.tolist(), seq.num_valid, len(seq)
        ([True, False], 1, 2)
    """

    t: np.ndarray
    keypoints: np.ndarray
    source: str = ""
    fps: float | None = None
    valid: np.ndarray | None = None
    duplicates_dropped: int = 0

    def __post_init__(self) -> None:
        label = self.source or "keypoint sequence"
        try:
            self.keypoints = check_sequence(self.keypoints)
        except InvalidKeypoints as exc:
            raise InvalidKeypoints(f"{label}: {exc}") from exc
        self.t = _check_times(self.t, len(self.keypoints), label, InvalidKeypoints)
        if self.fps is not None:
            self.fps = _check_fps(self.fps, f"{label}: fps", InvalidKeypoints)
        finite = np.all(np.isfinite(self.keypoints), axis=(1, 2))
        if self.valid is None:
            self.valid = finite
        else:
            valid = np.asarray(self.valid)
            if valid.shape != finite.shape:
                raise InvalidKeypoints(
                    f"{label}: valid must have shape ({len(finite)},), one flag per frame, "
                    f"got {valid.shape}."
                )
            self.valid = valid.astype(bool) & finite

    def __len__(self) -> int:
        return len(self.t)

    @property
    def num_valid(self) -> int:
        """Number of frames usable downstream (``valid`` True).

        Example:
            >>> KeypointSequence(np.array([0.0]), np.zeros((1, 21, 3))).num_valid
            1
        """
        assert self.valid is not None  # set by __post_init__
        return int(np.count_nonzero(self.valid))


def _check_times(t: object, n: int, label: str, error: type[Exception]) -> np.ndarray:
    """Return t as float (n,), or raise ``error`` saying what is wrong with it."""
    try:
        times = as_float_array(t, "times 't'")
    except InvalidKeypoints as exc:
        raise error(f"{label}: {exc}") from None
    if times.ndim != 1:
        raise error(f"{label}: times 't' must be one-dimensional (T,), got shape {times.shape}.")
    if times.size != n:
        raise error(
            f"{label}: {times.size} times in 't' but {n} keypoint frames; their lengths must "
            "match (one time per frame)."
        )
    if n == 0:
        raise error(f"{label}: the sequence has no frames.")
    finite = np.isfinite(times)
    if not np.all(finite):
        k = int(np.argmin(finite))
        raise error(f"{label}: times 't' hold NaN or infinity, first t[{k}] = {times[k]}; every "
                    "frame needs a finite time [s].")
    steps = np.diff(times)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise error(
            f"{label}: times 't' must be strictly increasing, but t[{k + 1}] = {times[k + 1]} "
            f"follows t[{k}] = {times[k]}. Sort the frames by time and drop duplicates."
        )
    return times


def _check_fps(value: object, label: str, error: type[Exception],
               parameter: str | None = None) -> float:
    """Return value as a positive finite float, or raise ``error`` (about ``parameter``,
    when the value is an argument of that name)."""
    keywords = {} if parameter is None else {"parameter": parameter}
    array = np.asarray(value)
    if array.ndim != 0 or not np.issubdtype(array.dtype, np.number):
        raise error(f"{label} must be a single number of frames per second, got {value!r}.",
                    **keywords)
    rate = float(array)
    if not math.isfinite(rate) or rate <= 0:
        raise error(f"{label} must be a positive number of frames per second, got {rate}.",
                    **keywords)
    return rate


def _drop_repeated_times(t: np.ndarray, keypoints: np.ndarray, valid: np.ndarray | None,
                         policy: str, label: str):
    """The frames without a time equal to the previous frame's, and how many were dropped;
    with ``policy`` "refuse" a repeated time is an error naming the frame."""
    times = np.asarray(t, dtype=float)
    if times.ndim != 1 or times.size != len(keypoints) or times.size < 2:
        return t, keypoints, valid, 0  # _check_times says what is wrong
    repeated = np.concatenate([[False], np.diff(times) == 0])
    if not repeated.any():
        return t, keypoints, valid, 0
    if policy == "refuse":
        k = int(np.argmax(repeated))
        raise InvalidInputFile(
            f"{label}: t[{k}] = t[{k - 1}] = {times[k]}, a repeated time; drop the repeated "
            "frame, or read with duplicate_times='drop'.")
    keep = ~repeated
    return (times[keep], keypoints[keep], None if valid is None else np.asarray(valid)[keep],
            int(repeated.sum()))


def read_keypoints(path: str | Path, fps: float | None = None, *, trust_pickle: bool = False,
                   duplicate_times: DuplicateTimes = "drop") -> KeypointSequence:
    """Read a keypoint sequence from a file, recognising its format from its content.

    Formats:

    1. ``.npz`` with ``keypoints`` (T, 21, 3) [m] and either ``t`` (T,) [s] or ``fps``
       (a scalar; or the ``fps`` argument). An optional ``valid`` (T,) is honoured.
    2. ``.npz`` as written by MediaPipe tooling: ``world_landmarks`` (T, 21, 3) [m],
       ``fps``, ``detected`` (T,) bool. Frames with ``detected`` False become NaN (they are
       kept, not dropped) and the times are ``arange(T) / fps``.
    3. ``.pkl`` / ``.pickle``: a pickled list or tuple of (21, 3) arrays [m], None for a
       missing frame (it becomes NaN). Pickles carry no rate: ``fps`` is required.
       Unpickling can run code, so by default only numpy arrays, lists, tuples, dicts and
       numbers are built, and a pickle that needs anything else is refused
       (:class:`~qpretarget.exceptions.UntrustedPickle`).
    4. A video (``.mp4``, ... :data:`qpretarget.video.VIDEO_SUFFIXES`), with the ``video``
       extra: MediaPipe Hands on every frame (:func:`qpretarget.video.read_video`); frames
       without a hand are invalid.

    Time stamps must be finite and increasing (the message names the first bad frame); a
    frame whose time repeats the previous one's is dropped and counted
    (``duplicates_dropped``), or refused with ``duplicate_times="refuse"``. MediaPipe's
    ``handedness`` labels are not read: they assume a mirrored (selfie) image, so the shared
    video's right hand is labelled "Left"; the pipeline judges the hand from the geometry
    (``Retargeter(hand=...)``).

    Args:
        path: The file.
        fps: Frame rate [Hz] for files that store none. If the file stores one and this
            disagrees, that is an error rather than a silent choice.
        trust_pickle: Unpickle with the full unpickler, which can run the file's code: for
            a pickle you trust that holds more than arrays, lists and numbers.
        duplicate_times: ``"drop"`` (default) or ``"refuse"`` a repeated time stamp.

    Returns:
        The sequence; ``source`` is the path, ``valid`` marks frames with finite values.

    Raises:
        InputFileNotFound: There is no such file.
        InvalidInputFile: Unknown extension, unreadable file, missing keys (the message
            lists the keys the file has), bad times, or a bad stored fps.
        UntrustedPickle: A pickle needs more than the safe unpickler builds (and
            ``trust_pickle`` is False).
        InvalidKeypoints: Wrong keypoint shapes, or values that look like millimetres.
        InvalidParameter: ``fps`` is non-positive, missing for a pickle, or disagrees
            with the file's.

    Example:
        >>> import tempfile, pathlib, pickle
        >>> frames = [np.zeros((21, 3)), None, np.zeros((21, 3))]
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     path = pathlib.Path(folder) / "frames.pkl"
        ...     _ = path.write_bytes(pickle.dumps(frames))
        ...     seq = read_keypoints(path, fps=10.0)
        >>> seq.t.tolist(), seq.valid.tolist()
        ([0.0, 0.1, 0.2], [True, False, True])
    """
    path = Path(path)
    if fps is not None:
        fps = _check_fps(fps, OPTION, InvalidParameter, parameter="fps")
    if duplicate_times not in DUPLICATE_TIMES:
        raise InvalidParameter(f"{{option}} must be one of {', '.join(DUPLICATE_TIMES)}, got "
                               f"{duplicate_times!r}.", parameter="duplicate_times")
    if not path.exists():
        raise InputFileNotFound(
            f"No keypoint file at {path} (resolved to {path.resolve()}). Check the path; "
            "relative paths start from the current directory."
        )
    if not path.is_file():
        raise InvalidInputFile(f"{path} is a directory, not a keypoint file.")
    suffix = path.suffix.lower()
    if suffix == ".npz":
        return _read_npz(path, fps, duplicate_times)
    if suffix in (".pkl", ".pickle"):
        return _read_pickle(path, fps, trust_pickle)
    from .video import VIDEO_SUFFIXES

    if suffix in VIDEO_SUFFIXES:
        from .video import read_video  # MediaPipe on every frame: the video extra

        return read_video(path, fps=fps)
    raise InvalidInputFile(
        f"{path}: unknown extension {suffix or '(none)'!r}. qpretarget reads "
        f"{', '.join(SUPPORTED_SUFFIXES)}: an .npz in {_PLAIN_HELP}, or in {_MEDIAPIPE_HELP}; "
        f"or a pickled list of (21, 3) arrays with {OPTION}=...; or a video "
        "(.mp4, with the video extra: pip install \"qpretarget[video]\"). Convert the file to "
        "one of these.", parameter="fps"
    )


def _resolve_fps(stored: object | None, given: float | None, path: Path) -> float | None:
    """The frame rate from the file and the argument; an error when they disagree."""
    if stored is None:
        return given
    rate = _check_fps(stored, f"{path}: the stored 'fps'", InvalidInputFile)
    if given is not None and not math.isclose(rate, given, rel_tol=1e-6):
        raise InvalidParameter(
            f"{OPTION}={given} disagrees with the fps={rate} stored in {path}. Leave "
            f"{OPTION} out to use the file's rate, or fix the file.", parameter="fps"
        )
    return rate


def _with_source(function, path: Path, *args):
    """Call a check, prefixing the path to the message of any InvalidKeypoints it raises."""
    try:
        return function(*args)
    except InvalidKeypoints as exc:
        raise InvalidKeypoints(f"{path}: {exc}") from exc


def _read_npz(path: Path, fps: float | None,
              duplicate_times: DuplicateTimes = "drop") -> KeypointSequence:
    try:
        with np.load(path, allow_pickle=False) as data:
            keys = list(data.files)
            arrays = {
                k: data[k]
                for k in ("keypoints", "t", "fps", "valid", "world_landmarks", "detected")
                if k in keys
            }
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise InvalidInputFile(
            f"{path} cannot be read as an .npz archive ({exc}). Save it with numpy.savez, "
            "without object arrays."
        ) from exc
    if {"robot_points", "settings", "hpe_t"} <= set(keys):
        raise InvalidInputFile(
            f"{path} is a results file (of `qpretarget retarget -o` or the demo), not an "
            "input: pass the keypoint file it was made from (the demo writes its stream as "
            "input.npz beside results.npz); the readings it holds are its 'keypoints' at "
            "its 'hpe_t' (qpretarget.results.RetargetResult.load).")
    if "keypoints" in arrays:
        keypoints = _with_source(check_sequence, path, arrays["keypoints"])
        rate = _resolve_fps(arrays.get("fps"), fps, path)
        if "t" in arrays:
            t = arrays["t"]
        elif rate is not None:
            t = np.arange(len(keypoints)) / rate
        else:
            raise InvalidInputFile(
                f"{path} has 'keypoints' but neither 't' nor 'fps' (keys in the file: "
                f"{', '.join(keys)}). Save the frame times as 't', or give the frame rate "
                f"with {OPTION}=...", parameter="fps"
            )
        valid = arrays.get("valid")
        if valid is not None and np.shape(valid) != (len(keypoints),):
            raise InvalidInputFile(
                f"{path}: 'valid' must have shape ({len(keypoints)},), got {np.shape(valid)}."
            )
    elif "world_landmarks" in arrays:
        keypoints = _with_source(check_sequence, path, arrays["world_landmarks"]).copy()
        rate = _resolve_fps(arrays.get("fps"), fps, path)
        if rate is None:
            raise InvalidInputFile(
                f"{path} has MediaPipe 'world_landmarks' but no 'fps' (keys in the file: "
                f"{', '.join(keys)}). Give the frame rate with {OPTION}=...",
                parameter="fps"
            )
        valid = None
        if "detected" in arrays:
            detected = arrays["detected"]
            if detected.shape != (len(keypoints),):
                raise InvalidInputFile(
                    f"{path}: 'detected' must have shape ({len(keypoints)},), one flag per "
                    f"frame, got {detected.shape}."
                )
            # MediaPipe leaves stale or zero landmarks in undetected frames: blank them so
            # nothing downstream can mistake them for a hand.
            keypoints[~detected.astype(bool)] = np.nan
        t = np.arange(len(keypoints)) / rate
    else:
        raise InvalidInputFile(
            f"{path} has neither 'keypoints' ({_PLAIN_HELP}) nor 'world_landmarks' "
            f"({_MEDIAPIPE_HELP}). Keys in the file: {', '.join(keys) or '(none)'}."
        )
    t, keypoints, valid, dropped = _drop_repeated_times(t, keypoints, valid, duplicate_times,
                                                        str(path))
    t = _check_times(t, len(keypoints), str(path), InvalidInputFile)
    return KeypointSequence(t, keypoints, source=str(path), fps=rate, valid=valid,
                            duplicates_dropped=dropped)


def _read_pickle(path: Path, fps: float | None, trust_pickle: bool = False) -> KeypointSequence:
    if fps is None:
        raise InvalidParameter(
            f"{path} is a pickled list of frames, which stores no frame rate: pass it as "
            f"{OPTION}=... (the rate of the recording in Hz).", parameter="fps"
        )
    try:
        with path.open("rb") as stream:
            data = stream.read()
        frames = (pickle.loads(data) if trust_pickle
                  else _SafeUnpickler(io.BytesIO(data)).load())
    except _NeedsTrust as exc:
        raise UntrustedPickle(
            f"{path} asks the unpickler for {exc}, and loading it could run code from the "
            "file. qpretarget unpickles only numpy arrays, lists, tuples, dicts and numbers "
            "unless told to trust the file: if you trust it, set {option} (Python: "
            "read_keypoints(..., trust_pickle=True)); else convert it to an .npz.",
            parameter="trust_pickle") from None
    except Exception as exc:  # unpickling can raise nearly anything; report it as ours
        raise InvalidInputFile(
            f"{path} cannot be unpickled ({type(exc).__name__}: {exc})."
        ) from exc
    if isinstance(frames, np.ndarray) and frames.ndim == 3:
        frames = list(frames)
    if not isinstance(frames, (list, tuple)):
        raise InvalidInputFile(
            f"{path} holds a {type(frames).__name__}; expected a list or tuple of (21, 3) "
            "arrays in metres, with None for a missing frame."
        )
    if not frames:
        raise InvalidInputFile(f"{path} holds an empty list: there are no frames.")
    keypoints = np.full((len(frames), NUM_KEYPOINTS, 3), np.nan)
    for i, frame in enumerate(frames):
        if frame is None:
            continue
        try:
            array = as_float_array(frame, f"values of frame {i}")
        except InvalidKeypoints as exc:
            raise InvalidKeypoints(f"{path}: frame {i} is not numeric ({exc}).") from exc
        if array.shape != (NUM_KEYPOINTS, 3):
            raise InvalidKeypoints(
                f"{path}: frame {i} has shape {array.shape}; every frame must be (21, 3) in "
                "MediaPipe order, or None for a missing frame."
            )
        keypoints[i] = array
    keypoints = _with_source(check_sequence, path, keypoints)
    t = np.arange(len(keypoints)) / fps
    return KeypointSequence(t, keypoints, source=str(path), fps=fps)


def write_keypoints(path: str | Path, seq: KeypointSequence) -> Path:
    """Write a sequence in the plain npz format that :func:`read_keypoints` reads back.

    The archive holds ``keypoints`` (T, 21, 3) [m], ``t`` (T,) [s], ``valid`` (T,) and,
    when known, ``fps`` [Hz]. NaN frames are written as they are.

    Args:
        path: Target file; it must end in ``.npz`` and its folder must exist.
        seq: The sequence.

    Returns:
        The path written.

    Raises:
        InvalidParameter: The name does not end in .npz, or its folder does not exist.

    Example:
        >>> import tempfile, pathlib
        >>> seq = KeypointSequence(np.array([0.0, 0.5]), np.zeros((2, 21, 3)))
        >>> with tempfile.TemporaryDirectory() as folder:
        ...     back = read_keypoints(write_keypoints(pathlib.Path(folder) / "k.npz", seq))
        >>> back.t.tolist(), back.fps
        ([0.0, 0.5], None)
    """
    path = Path(path)
    if path.suffix != ".npz":
        # numpy would silently append .npz; make the caller choose the real name.
        raise InvalidParameter(f"Keypoint files are written as .npz (in lower case); {path} "
                               "ends otherwise.")
    if not path.parent.is_dir():
        raise InvalidParameter(f"The folder {path.parent} does not exist; create it first.")
    # Any: numpy's stub types savez(**arrays) against its keyword ``allow_pickle: bool``
    # as well, so a dict of arrays is rejected.
    arrays: dict[str, Any] = {
        "keypoints": seq.keypoints, "t": seq.t, "valid": np.asarray(seq.valid, dtype=bool)}
    if seq.fps is not None:
        arrays["fps"] = np.float64(seq.fps)
    return write_with(path, lambda stream: np.savez(stream, **arrays))


def check_regular_file(path: str | Path, what: str = "file") -> Path:
    """``path`` as a Path, when it is a regular file (links followed); checked without
    opening it, so that a FIFO or a device cannot block or feed the reader forever.

    Args:
        path: The file to read.
        what: What the file is, for the message (``"results file"``).

    Raises:
        InputFileNotFound: Nothing is there.
        InvalidInputFile: A folder, a FIFO, a device or a socket is there.

    Example:
        >>> import os, tempfile
        >>> fifo = os.path.join(tempfile.mkdtemp(), "pipe")
        >>> os.mkfifo(fifo)
        >>> try:
        ...     check_regular_file(fifo, "results file")
        ... except InvalidInputFile as error:
        ...     print(str(error).split(":")[1].strip())
        it is a FIFO (a named pipe), not a regular file; give a results file.
    """
    import stat

    path = Path(path)
    try:
        mode = path.stat().st_mode
    except FileNotFoundError:
        raise InputFileNotFound(f"No such {what}: {path} (resolved to {path.absolute()}).") \
            from None
    except OSError as error:
        raise InvalidInputFile(f"{path}: it cannot be read ({error.strerror or error}).") \
            from None
    if not stat.S_ISREG(mode):
        kind = ("a folder" if stat.S_ISDIR(mode) else "a FIFO (a named pipe)"
                if stat.S_ISFIFO(mode) else "a socket" if stat.S_ISSOCK(mode) else "a device")
        raise InvalidInputFile(f"{path}: it is {kind}, not a regular file; give a {what}.")
    return path
