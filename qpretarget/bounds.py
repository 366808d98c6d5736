"""Bounds on what reading a file can make the program allocate or open: one checker for
every reader.

A file is data from outside, and its own words about its size (an ``.npy`` header's shape,
a zip member's stated size, a pickle's constructor arguments) can lie. Each reader
therefore takes a :class:`ReadBudget`: before it allocates for what a file describes it
asks the budget for the bytes (``budget.take(nbytes, what)``), and the budget refuses,
with :class:`~qpretarget.exceptions.InputTooLarge`, anything past
:data:`MAX_INPUT_BYTES` over the whole file. Decompression is bounded while it runs, not
only by the headers: :func:`read_npz` reads no more than the budget allows from any member.
Only regular files are opened (:func:`check_regular_file`): a FIFO or a device would hang
or never end.

The limits are module constants, so a user with a legitimately larger file can raise them
(``qpretarget.bounds.MAX_INPUT_BYTES = 2**30``).

Example:
    >>> budget = ReadBudget("hand.npz", limit=1000)
    >>> budget.take(600, "'keypoints'")
    >>> try:
    ...     budget.take(600, "'t'")
    ... except InputTooLarge as error:
    ...     print(str(error)[:53])
    hand.npz: 't' would take the bytes read past 1.17 KiB
"""

from __future__ import annotations

import json
import math
import os
import stat
import zipfile
import zlib
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from .exceptions import InputFileNotFound, InputTooLarge, InvalidInputFile

__all__ = ["MAX_ARCHIVE_MEMBERS", "MAX_INPUT_BYTES", "MAX_JSON_DEPTH", "ReadBudget",
           "check_regular_file", "load_json", "read_bytes", "read_npz"]

#: The most a reader may allocate for one file's content [bytes]: 128 MiB, which holds
#: 266 000 frames of float64 keypoints (2.5 h at 30 Hz). Raise it for a longer recording.
MAX_INPUT_BYTES = 2**27

#: The most members an ``.npz`` archive may list (a keypoint file has at most six).
MAX_ARCHIVE_MEMBERS = 1000

#: The deepest nesting of lists and objects a JSON input may have (a configuration nests
#: four levels; Python's parser itself fails near 1000).
MAX_JSON_DEPTH = 100

#: The numpy element kinds a reader builds: booleans, integers, floats, complex and
#: strings. Objects (pickles) are never built from an .npz, and void/structured types
#: carry nothing a keypoint file needs.
_ARRAY_KINDS = "biufcSU"


class ReadBudget:
    """The bytes a reader may still allocate for one file; refuses past its limit.

    Args:
        source: How messages name the file (its path).
        limit: The bound [bytes] (default :data:`MAX_INPUT_BYTES`, read at construction).

    Example:
        >>> budget = ReadBudget("frames.pkl", limit=100)
        >>> budget.take(40, "frame 0"); budget.used
        40
    """

    def __init__(self, source: str | Path, limit: int | None = None) -> None:
        self.source = str(source)
        self.limit = int(MAX_INPUT_BYTES if limit is None else limit)
        self.used = 0

    def take(self, nbytes: float, what: str) -> None:
        """Count ``nbytes`` more, or raise :class:`InputTooLarge` naming ``what``.

        ``nbytes`` may be a float (a product of stated sizes that overflowed an int).
        """
        if not (nbytes >= 0 and math.isfinite(nbytes)) or self.used + nbytes > self.limit:
            raise InputTooLarge(
                f"{self.source}: {what} would take the bytes read past "
                f"{_size(self.used + nbytes) if math.isfinite(nbytes) else 'any bound'}, "
                f"over the bound of {_size(self.limit)} for one input file. A file whose "
                "headers claim more than it holds is damaged; for a real recording this "
                "large, raise qpretarget.bounds.MAX_INPUT_BYTES.")
        self.used += int(nbytes)


def _size(nbytes: float) -> str:
    for unit, scale in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if nbytes >= scale:
            return f"{nbytes / scale:.3g} {unit}"
    return f"{nbytes:.0f} B"


def check_regular_file(path: str | Path, what: str = "") -> Path:
    """``path`` as a Path, after checking it names an existing regular file.

    A FIFO, socket or device is refused before it is opened: reading one would wait for a
    writer that never comes, or never end.

    Args:
        path: The file.
        what: How messages name it, e.g. ``"--config"`` (default: the path alone).

    Raises:
        InputFileNotFound: There is no such file.
        InvalidInputFile: It is a folder, a FIFO, a socket or a device.

    Example:
        >>> import tempfile
        >>> check_regular_file(tempfile.mkdtemp())
        Traceback (most recent call last):
        ...
        qpretarget.exceptions.InvalidInputFile: ... is a folder, not a file.
    """
    file = Path(path)
    label = f"{what} {path}" if what else str(path)
    try:
        mode = os.stat(file).st_mode
    except FileNotFoundError:
        raise InputFileNotFound(
            f"{label}: no such file (resolved to {file.resolve()}). Check the path; relative "
            "paths start from the current directory.") from None
    except OSError as error:
        raise InvalidInputFile(f"{label} cannot be read ({error.strerror}).") from None
    if stat.S_ISDIR(mode):
        raise InvalidInputFile(f"{label} is a folder, not a file.")
    if not stat.S_ISREG(mode):
        kind = ("a FIFO (a named pipe)" if stat.S_ISFIFO(mode) else
                "a socket" if stat.S_ISSOCK(mode) else "a device")
        raise InvalidInputFile(
            f"{label} is {kind}, not a regular file: it is refused before it is opened; save "
            "the data to a file and give that.")
    return file


def read_bytes(path: str | Path, budget: ReadBudget, what: str = "") -> bytes:
    """The content of a regular file, refused when it is larger than the budget allows.

    Raises:
        InputFileNotFound, InvalidInputFile: As :func:`check_regular_file`, or the file
            cannot be read.
        InputTooLarge: The file holds more than the budget.

    Example:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "a.txt"
        >>> _ = path.write_bytes(b"abc")
        >>> read_bytes(path, ReadBudget(path))
        b'abc'
    """
    file = check_regular_file(path, what)
    label = f"{what} {path}" if what else str(path)
    try:
        with open(file, "rb") as stream:
            size = os.fstat(stream.fileno()).st_size
            budget.take(size, "the file")
            # One byte past the size tells a file that grew since fstat from one that fit.
            data = stream.read(size + 1)
    except OSError as error:
        raise InvalidInputFile(f"{label} cannot be read ({error.strerror or error}).") from None
    if len(data) > size:
        raise InvalidInputFile(f"{label} grew while it was read; read it when it is whole.")
    return data


def load_json(text: bytes | str, label: str, hint: str = "") -> object:
    """Parse JSON text, refusing nesting deeper than :data:`MAX_JSON_DEPTH`.

    Args:
        text: The JSON (bytes are UTF-8).
        label: How messages name it, e.g. ``"--config run.json"``.
        hint: What to give instead, appended to the "not JSON" message.

    Raises:
        InvalidInputFile: The text is not JSON (the message says where), or nests too deep.

    Example:
        >>> load_json('{"alpha": [0.3]}', "run.json")
        {'alpha': [0.3]}
    """
    try:
        if isinstance(text, bytes):
            text = text.decode("utf-8")
        data = json.loads(text)
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise InvalidInputFile(f"{label} is not JSON ({error}){hint}.") from None
    except RecursionError:
        data = None
        depth = math.inf
    else:
        depth = _depth(data)
    if depth > MAX_JSON_DEPTH:
        raise InvalidInputFile(
            f"{label} nests its lists and objects deeper than {MAX_JSON_DEPTH} levels "
            "(qpretarget.bounds.MAX_JSON_DEPTH); no setting file nests that deep, so the "
            "file is damaged or not a settings file.")
    return data


def _depth(data: object) -> int:
    """The nesting depth of JSON data, without recursion (the data may be deep)."""
    deepest, stack = 0, [(data, 1)]
    while stack:
        item, level = stack.pop()
        if isinstance(item, (list, dict)):
            deepest = max(deepest, level)
            if level > MAX_JSON_DEPTH:
                return level
            stack.extend((value, level + 1)
                         for value in (item.values() if isinstance(item, dict) else item))
    return deepest


def read_npz(path: str | Path, names: Iterable[str], budget: ReadBudget,
             ) -> tuple[list[str], dict[str, np.ndarray]]:
    """The member names of an ``.npz`` archive and the arrays ``names`` of those it has.

    Unlike ``numpy.load`` it allocates nothing a header states before the budget allows
    it: the number of members and each member's stated size are checked against the
    bounds, each ``.npy`` header's shape and type against the member's size and the
    budget, and the data is read in no larger amount than the header says (so a member
    that decompresses to more than its headers claim cannot grow past them). Object
    arrays are refused, as ``numpy.load(allow_pickle=False)`` does.

    Raises:
        InvalidInputFile: Not a zip archive, a damaged member, a lying header, an object
            or structured array.
        InputTooLarge: Too many members, or arrays larger than the budget.

    Example:
        >>> import tempfile, pathlib
        >>> path = pathlib.Path(tempfile.mkdtemp()) / "a.npz"
        >>> np.savez(path, t=np.arange(3.0), other=np.zeros(2))
        >>> keys, arrays = read_npz(path, ["t", "fps"], ReadBudget(path))
        >>> keys, arrays["t"].tolist()
        (['t', 'other'], [0.0, 1.0, 2.0])
    """
    file = check_regular_file(path)
    wanted = set(names)
    try:
        with open(file, "rb") as stream:
            # The count the archive's end record states, before zipfile builds an entry for
            # each (a 100 MB file can list millions).
            end = getattr(zipfile, "_EndRecData", lambda _: None)(stream)
        listed = end[4] if end else 0
        if end and end[5] > MAX_ARCHIVE_MEMBERS * 1024:  # the central directory's size
            raise InputTooLarge(
                f"{path}: its zip directory takes {_size(end[5])}, more than "
                f"{MAX_ARCHIVE_MEMBERS} members (qpretarget.bounds.MAX_ARCHIVE_MEMBERS) need.")
        with zipfile.ZipFile(file) as archive:
            infos = archive.infolist()
            listed = max(listed, len(infos))
            if listed > MAX_ARCHIVE_MEMBERS:
                raise InputTooLarge(
                    f"{path} lists {listed} members, over the bound of "
                    f"{MAX_ARCHIVE_MEMBERS} (qpretarget.bounds.MAX_ARCHIVE_MEMBERS); a "
                    "keypoint file has a few.")
            keys = [info.filename[:-4] if info.filename.endswith(".npy") else info.filename
                    for info in infos]
            arrays = {}
            for info, key in zip(infos, keys, strict=True):
                if key in wanted and key not in arrays:
                    budget.take(info.file_size, f"member '{key}' (as its zip header states)")
                    with archive.open(info) as member:
                        arrays[key] = _read_npy(member, info.file_size, f"{path}: '{key}'")
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, EOFError, ValueError,
            NotImplementedError, RuntimeError, zlib.error) as error:
        # RuntimeError: an encrypted member; NotImplementedError: an unknown compression;
        # zlib.error: a damaged deflate stream.
        raise InvalidInputFile(
            f"{path} cannot be read as an .npz archive ({type(error).__name__}: {error}). "
            "Save it with numpy.savez, without object arrays.") from None
    return keys, arrays


def _read_npy(member, stated_size: int, label: str) -> np.ndarray:
    """One ``.npy`` member, its data no larger than its header says and its zip header
    states (the budget has taken the latter)."""
    try:
        version = np.lib.format.read_magic(member)
        reader = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                  else np.lib.format.read_array_header_2_0)
        shape, fortran, dtype = reader(member)
    except (zipfile.BadZipFile, zlib.error, OSError, EOFError):
        raise  # the archive's own damage, reported as such by read_npz
    except Exception as error:  # numpy parses the header text: any error means damage
        raise InvalidInputFile(f"{label}: its .npy header cannot be read "
                               f"({type(error).__name__}: {error}).") from None
    if dtype.hasobject or dtype.kind not in _ARRAY_KINDS or dtype.itemsize == 0:
        raise InvalidInputFile(
            f"{label} holds {dtype} values; a keypoint file holds numbers, flags and "
            "strings only.")
    count = math.prod(shape)
    nbytes = count * dtype.itemsize
    if nbytes > stated_size:
        raise InvalidInputFile(
            f"{label}: its header says {shape} {dtype} values ({_size(nbytes)}) but the "
            f"member holds {_size(stated_size)}: the file is damaged (a lying header).")
    buffer = np.empty(nbytes, dtype=np.uint8)
    view, filled = buffer.data, 0
    while filled < nbytes:
        chunk = member.read(min(nbytes - filled, 1 << 20))
        if not chunk:
            raise InvalidInputFile(
                f"{label}: the data ends after {_size(filled)} of the {_size(nbytes)} its "
                "header says: the file is truncated.")
        view[filled:filled + len(chunk)] = chunk
        filled += len(chunk)
    return buffer.view(dtype).reshape(shape, order="F" if fortran else "C")
