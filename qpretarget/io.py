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
import pickletools
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .atomic_files import write_with
from .bounds import ReadBudget, check_regular_file, read_bytes, read_npz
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


class _SafeUnpickler(pickle.Unpickler):
    """An unpickler that builds numpy arrays, lists, tuples, dicts and numbers only, and
    allocates no more than its budget for them.

    The globals it hands out are checking stand-ins, never numpy's own callables: a
    pickle can REDUCE any global it names, and ``numpy.ndarray(shape)`` or
    ``_reconstruct(ndarray, shape, ...)`` would allocate whatever ``shape`` says (34
    bytes asking for gigabytes, uninitialised). An array is rebuilt only from its data:
    ``_reconstruct`` of an empty array, whose state (BUILD) must then hold the data its
    shape says, of a numeric type; ``_frombuffer`` of a buffer the pickle holds.
    """

    def __init__(self, file, budget: ReadBudget | None = None) -> None:
        super().__init__(file)
        self._budget = ReadBudget("the pickle") if budget is None else budget

    def find_class(self, module: str, name: str):
        if (module, name) not in _SAFE_GLOBALS:
            raise _NeedsTrust(f"{module}.{name}")
        # A pickle names the core modules of the numpy that wrote it (numpy.core or
        # numpy._core): the stand-ins are the same for both.
        if name == "ndarray":
            return _ARRAY_CLASS
        if name == "dtype":
            return _checked_dtype
        if name == "_reconstruct":
            return self._reconstruct
        if name == "_frombuffer":
            return self._frombuffer
        if name == "scalar":
            return _scalar
        return super().find_class(module, name)  # _codecs.encode: as long as its text

    def _reconstruct(self, subtype: object, shape: object, dtype: object) -> np.ndarray:
        if subtype is not _ARRAY_CLASS or not _is_empty_shape(shape):
            raise _RefusedPickle("numpy's _reconstruct with a shape of its own: an array is "
                                 "rebuilt from its data only")
        return _BoundedArray.__new__(_BoundedArray, (0,), np.uint8)._with_budget(self._budget)

    def _frombuffer(self, buffer: object, dtype: object, shape: Any,
                    order: object) -> np.ndarray:
        if not isinstance(buffer, (bytes, bytearray, memoryview)):
            raise _RefusedPickle("numpy's _frombuffer of something that is not bytes")
        self._budget.take(len(buffer), "an array")
        array = np.frombuffer(buffer, dtype=_checked_dtype(dtype))
        return array.reshape(shape, order="F" if order == "F" else "C")


class _ArrayClass:
    """What the safe unpickler gives for ``numpy.ndarray``: an argument of
    ``_reconstruct``, never called (calling numpy's would allocate from a shape)."""

    def __call__(self, *args: object) -> None:
        raise _RefusedPickle("numpy.ndarray(...) called with a shape")


_ARRAY_CLASS = _ArrayClass()


class _BoundedArray(np.ndarray):
    """An array being unpickled: its state (shape, type, data) is checked before numpy
    sets it; the reader views it as a plain array afterwards."""

    _budget: ReadBudget

    def _with_budget(self, budget: ReadBudget) -> _BoundedArray:
        self._budget = budget
        return self

    def __setstate__(self, state: Any) -> None:
        if not (isinstance(state, tuple) and len(state) in (4, 5)):
            raise _RefusedPickle("an array state of an unknown form")
        shape: Any = state[-4]
        dtype, data = _checked_dtype(state[-3]), state[-1]
        if not isinstance(data, (bytes, bytearray)):
            raise _RefusedPickle("an array whose data is not bytes")
        count = math.prod(shape) if _is_shape(shape) else -1
        if count * dtype.itemsize != len(data):
            raise _RefusedPickle(f"an array of shape {shape!r} whose data holds {len(data)} "
                                 "bytes (a lying shape)")
        self._budget.take(len(data), "an array")
        checked: Any = (*state[:-3], dtype, *state[-2:])
        super().__setstate__(checked)


def _is_shape(shape: object) -> bool:
    return isinstance(shape, tuple) and all(type(n) is int and n >= 0 for n in shape)


def _is_empty_shape(shape: object) -> bool:
    return _is_shape(shape) and math.prod(shape) == 0  # type: ignore[call-overload]


def _checked_dtype(spec: object, align: object = False, copy: object = True) -> np.dtype:
    """A new numpy.dtype of a numeric type only: no objects (they would hold anything the
    unpickler built), no structured or sized types; always a copy, since the pickle's
    BUILD then sets its state (numpy's own shared dtype must never be the one changed)."""
    if isinstance(spec, np.dtype):
        spec = spec.str  # a dtype a BUILD may have changed: the plain one of its name
    try:
        dtype = np.dtype(spec, bool(align), True)  # type: ignore[call-overload]
    except (TypeError, ValueError) as error:
        raise _RefusedPickle(f"numpy.dtype({spec!r}) ({error})") from None
    if (dtype.kind not in "biufc" or dtype.hasobject or dtype.fields is not None
            or dtype.subdtype is not None):
        raise _RefusedPickle(f"an array of {dtype} values; only numbers are unpickled")
    return dtype


def _scalar(dtype: object, data: object) -> Any:
    dtype = _checked_dtype(dtype)
    if not isinstance(data, bytes) or len(data) != dtype.itemsize:
        raise _RefusedPickle("a numpy scalar whose data does not fit its type")
    return np.frombuffer(data, dtype=dtype)[0]


class _RefusedPickle(pickle.UnpicklingError):
    """The pickle asks the safe unpickler for something it does not build that way."""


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
        valid: Per frame, True when every coordinate is finite, shape (T,). When given
            (booleans, 0/1, or the strings true/false, 1/0, yes/no), it is combined
            (logical and) with finiteness, so a NaN frame is never valid, and a frame
            marked invalid is blanked to NaN: whatever runs on ``keypoints`` (a
            Retargeter's ``run``) skips it and counts it as ``non_finite``.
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
        >>> marked = KeypointSequence(t=np.array([0.0, 0.1]), keypoints=np.zeros((2, 21, 3)),
        ...                           valid=np.array(["yes", "no"]))
        >>> bool(np.isnan(marked.keypoints[1]).all()), marked.num_valid
        (True, 1)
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
            valid = flags(self.valid, f"{label}: valid", InvalidKeypoints)
            if valid.shape != finite.shape:
                raise InvalidKeypoints(
                    f"{label}: valid must have shape ({len(finite)},), one flag per frame, "
                    f"got {valid.shape}."
                )
            if not valid.all():
                self.keypoints = self.keypoints.copy()
                self.keypoints[~valid] = np.nan
            self.valid = valid & finite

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


#: The strings a file may spell a flag with (any case, around spaces).
_TRUE_WORDS = ("true", "1", "yes", "t", "y")
_FALSE_WORDS = ("false", "0", "no", "f", "n")


def flags(values: object, label: str, error: type[Exception] = InvalidInputFile) -> np.ndarray:
    """Per-frame flags as a bool array: booleans, the integers 0 and 1, or the strings
    true/false, 1/0, yes/no (any case); anything else raises ``error`` naming the first
    value that is not a flag (a string such as "False" never becomes True).

    Example:
        >>> flags(np.array(["True", "false", "0", "YES"]), "valid").tolist()
        [True, False, False, True]
        >>> flags([1, 0], "detected").tolist()
        [True, False]
    """
    array = np.asarray(values)
    if array.dtype.kind == "b":
        return array.astype(bool)
    if array.dtype.kind in "iuf":
        bad = ~np.isin(array, (0, 1))
    elif array.dtype.kind in "SU":
        words = np.char.lower(np.char.strip(array.astype(str)))
        truth = np.isin(words, _TRUE_WORDS)
        bad = ~(truth | np.isin(words, _FALSE_WORDS))
        if not bad.any():
            return truth
    else:
        raise error(f"{label} must hold flags (true/false or 1/0), got {array.dtype} values.")
    if bad.any():
        k = tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), array.shape))
        index = f"[{', '.join(map(str, k))}]" if k else ""
        raise error(f"{label} must hold flags (true/false, 1/0 or yes/no), but "
                    f"{label.split(': ')[-1]}{index} = {array[k].item()!r}.")
    return array.astype(bool)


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
    _check_resolution(times, label, error)
    steps = np.diff(times)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0))
        raise error(
            f"{label}: times 't' must be strictly increasing, but t[{k + 1}] = {times[k + 1]} "
            f"follows t[{k}] = {times[k]}. Sort the frames by time and drop duplicates."
        )
    return times


def _check_resolution(times: np.ndarray, label: str, error: type[Exception]) -> None:
    """Refuse times so large that float64 cannot tell their frames apart: at t = 1e15 s
    it resolves 0.125 s, so 30 Hz frames share time stamps and would be dropped as
    repeats (or run on a grid that cannot hold them)."""
    if times.size < 2:
        return
    relative = times - times[0]  # the spacing judged from the first frame on
    steps = np.diff(relative)
    typical = float(np.median(steps[steps > 0])) if np.any(steps > 0) else 0.0
    resolution = float(np.spacing(np.max(np.abs(times))))
    if resolution > 1e-2 * typical:  # the rounding of a stamp under 1 % of the spacing
        raise error(
            f"{label}: times 't' reach {np.max(np.abs(times)):.6g} s, where a float64 time "
            f"resolves only {resolution:.3g} s, too coarse for frames {typical:.3g} s apart "
            "(their stamps lost their precision, and frames would share them). Save the "
            "times from the start of the recording (t - t[0]) instead.")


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
    times = np.asarray(t, dtype=float) if np.asarray(t).dtype.kind in "iuf" else None
    if times is None or times.ndim != 1 or times.size != len(keypoints) or times.size < 2:
        return t, keypoints, valid, 0  # _check_times says what is wrong
    if np.all(np.isfinite(times)):
        _check_resolution(times, label, InvalidInputFile)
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
    if path.is_dir():
        raise InvalidInputFile(f"{path} is a directory, not a keypoint file.")
    check_regular_file(path)  # a FIFO or a device would never end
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
    keys, arrays = read_npz(
        path, ("keypoints", "t", "fps", "valid", "world_landmarks", "detected"),
        ReadBudget(path))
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
            if fps is not None and arrays.get("fps") is None:
                _refuse_fps_beside_times(t, fps, path)
        elif rate is not None:
            t = np.arange(len(keypoints)) / rate
        else:
            raise InvalidInputFile(
                f"{path} has 'keypoints' but neither 't' nor 'fps' (keys in the file: "
                f"{', '.join(keys)}). Save the frame times as 't', or give the frame rate "
                f"with {OPTION}=...", parameter="fps"
            )
        valid = arrays.get("valid")
        if valid is not None:
            if np.shape(valid) != (len(keypoints),):
                raise InvalidInputFile(f"{path}: 'valid' must have shape ({len(keypoints)},), "
                                       f"one flag per frame, got {np.shape(valid)}.")
            valid = flags(valid, f"{path}: valid")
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
            keypoints[~flags(detected, f"{path}: detected")] = np.nan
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


def _refuse_fps_beside_times(t: np.ndarray, fps: float, path: Path) -> None:
    """A frame rate given for a file that has its own times: refused unless the times are
    spaced at that rate, since the run takes the file's times and would ignore it."""
    times = np.asarray(t, dtype=float) if np.asarray(t).dtype.kind in "iuf" else None
    if times is not None and times.ndim == 1 and times.size > 1:
        spacing = float(np.median(np.diff(times - times[0])))
        if math.isfinite(spacing) and math.isclose(spacing * fps, 1.0, rel_tol=1e-3):
            return
    raise InvalidParameter(
        f"{OPTION}={fps:g}: {path} has its own frame times 't', which the run follows, so "
        f"{OPTION} would be ignored. Leave {OPTION} out (to resample the stream to a rate, "
        "use --hpe-rate; Python: run(hpe_rate=...)).", parameter="fps")


def _frame(frame: object, i: int, path: Path) -> np.ndarray:
    """One pickled frame as a float (21, 3) array, its shape checked before converting (a
    nested or self-referencing list would make the conversion walk it all)."""
    shape = getattr(frame, "shape", None)
    if isinstance(frame, (list, tuple)):
        rows = [len(row) if isinstance(row, (list, tuple, np.ndarray)) else -1
                for row in frame[:NUM_KEYPOINTS + 1]]
        shape = (len(frame), *(rows[:1] if len(set(rows)) == 1 and rows[0] >= 0 else ["?"]))
    if shape != (NUM_KEYPOINTS, 3):
        raise InvalidKeypoints(
            f"{path}: frame {i} has shape {shape or type(frame).__name__}; every frame must be "
            "(21, 3) in MediaPipe order, or None for a missing frame.")
    try:
        return as_float_array(frame, f"values of frame {i}")
    except InvalidKeypoints as exc:
        raise InvalidKeypoints(f"{path}: frame {i} is not numeric ({exc}).") from exc
    except (TypeError, ValueError) as exc:  # a row of lists, strings or None
        raise InvalidKeypoints(f"{path}: frame {i} is not (21, 3) numbers ({exc}).") from None


def _read_pickle(path: Path, fps: float | None, trust_pickle: bool = False) -> KeypointSequence:
    if fps is None:
        raise InvalidParameter(
            f"{path} is a pickled list of frames, which stores no frame rate: pass it as "
            f"{OPTION}=... (the rate of the recording in Hz).", parameter="fps"
        )
    budget = ReadBudget(path)
    data = read_bytes(path, budget)
    try:
        if trust_pickle:
            frames = pickle.loads(data)
        else:
            # Every opcode's stated length checked against the data first: the unpickler
            # allocates what a BINBYTES8 states before reading it.
            for _ in pickletools.genops(data):
                pass
            frames = _SafeUnpickler(io.BytesIO(data), budget).load()
    except _NeedsTrust as exc:
        raise UntrustedPickle(
            f"{path} asks the unpickler for {exc}, and loading it could run code from the "
            "file. qpretarget unpickles only numpy arrays, lists, tuples, dicts and numbers "
            "unless told to trust the file: if you trust it, set {option} (Python: "
            "read_keypoints(..., trust_pickle=True)); else convert it to an .npz.",
            parameter="trust_pickle") from None
    except _RefusedPickle as exc:
        raise InvalidInputFile(
            f"{path} asks the unpickler for {exc}, which it does not build; a pickled list "
            "of numpy arrays as pickle.dump writes it loads. Convert the file to an .npz."
        ) from None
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
    budget.take(len(frames) * NUM_KEYPOINTS * 3 * 8, f"{len(frames)} frames")
    keypoints = np.full((len(frames), NUM_KEYPOINTS, 3), np.nan)
    for i, frame in enumerate(frames):
        if frame is not None:
            keypoints[i] = _frame(frame, i, path)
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
