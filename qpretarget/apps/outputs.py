"""The command's outputs, checked before any work is done for them.

A run that cannot write its result should say so at once, not after minutes of work: each
file a command will write is checked first (:func:`check_outputs`: its folder exists and
takes a new file, it is not a folder or a device, no two outputs are one file and no
output is one of the inputs), and an error names the flag the user gave it with.

Example:
    >>> import tempfile
    >>> from pathlib import Path
    >>> folder = Path(tempfile.mkdtemp())
    >>> check_outputs({"-o/--output": folder / "out.npz", "--json": folder / "out.json"},
    ...               inputs={"INPUT": folder / "in.npz"})
    >>> try:
    ...     check_outputs({"-o/--output": folder / "a.npz", "--json": folder / "a.npz"})
    ... except InvalidParameter as error:
    ...     print(error)
    -o/--output and --json name one file, ...a.npz; give each output its own name.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping
from pathlib import Path

from ..atomic_files import check_writable
from ..exceptions import InvalidParameter, OutputNotWritable

__all__ = ["check_output_folder", "check_outputs", "naming_the_flag", "same_file"]


def same_file(a: str | Path, b: str | Path) -> bool:
    """True when ``a`` and ``b`` are one file: the same existing file (through links or
    other spellings), or, for names not there yet, the same absolute path.

    Example:
        >>> same_file("x/../out.npz", "out.npz"), same_file("a.npz", "b.npz")
        (True, False)
    """
    with contextlib.suppress(OSError):
        return os.path.samefile(a, b)
    return os.path.realpath(a) == os.path.realpath(b)


def check_outputs(outputs: Mapping[str, str | Path | None],
                  inputs: Mapping[str, str | Path | None] | None = None) -> None:
    """Check the files a command will write, by the flag that names each (None: not
    given): each can be written (:func:`~qpretarget.atomic_files.check_writable`), no two
    are one file, and none is one of ``inputs`` (by flag or argument name).

    Raises:
        InvalidParameter: The first problem, naming the flag(s).
    """
    given = [(flag, Path(path)) for flag, path in outputs.items() if path is not None]
    read = [(name, Path(path)) for name, path in (inputs or {}).items() if path is not None]
    for i, (flag, path) in enumerate(given):
        for name, source in read:
            if same_file(path, source):
                raise InvalidParameter(f"{flag} {path} is the input {name}: an output never "
                                       "replaces an input; give the output another name.")
        for other, other_path in given[i + 1:]:
            if same_file(path, other_path):
                raise InvalidParameter(f"{flag} and {other} name one file, {path}; give each "
                                       "output its own name.")
        with naming_the_flag(flag):
            check_writable(path)


def check_output_folder(path: str | Path, flag: str) -> Path:
    """Make the output folder ``path`` (with its parents) unless it exists, and check that
    it takes new files; returns it.

    Raises:
        InvalidParameter: ``path`` is a file, or cannot be made or written in.

    Example:
        >>> import tempfile
        >>> check_output_folder(Path(tempfile.mkdtemp()) / "new" / "out", "--out").name
        'out'
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise InvalidParameter(f"{flag} {folder} is a file, not a folder; give a folder (it "
                               "is made when missing).")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise InvalidParameter(f"{flag} {folder}: the folder cannot be made "
                               f"({error.strerror or error}).") from None
    with naming_the_flag(flag):
        check_writable(folder / ".qpretarget-probe")
    return folder


@contextlib.contextmanager
def naming_the_flag(flag: str) -> Iterator[None]:
    """Turn an :class:`~qpretarget.exceptions.OutputNotWritable` (and any other error of
    the operating system) raised in the block into an InvalidParameter naming ``flag``.

    Example:
        >>> try:
        ...     with naming_the_flag("--json"):
        ...         raise OutputNotWritable("x.json was not written (No space left on device).")
        ... except InvalidParameter as error:
        ...     print(error)
        --json: x.json was not written (No space left on device).
    """
    try:
        yield
    except OSError as error:
        text = str(error) if isinstance(error, OutputNotWritable) else (
            f"{error.strerror or error}")
        raise InvalidParameter(f"{flag}: {text}") from None
