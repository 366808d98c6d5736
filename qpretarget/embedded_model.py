"""The model stored in a results or trial file, compiled from the file alone, with bounds.

A results file (``model_xml`` and ``model_assets`` of OUT.npz) or a simulation trial
carries its own MJCF and the files it names. Such a file may come from anywhere, so
:func:`compile_embedded_model` compiles it only from what it carries:

* the MJCF must be a ``<mujoco>`` document of at most :data:`MAX_MODEL_XML_CHARS`
  characters, without ``<include>`` or ``<model>`` elements (whose files would be read and
  parsed unchecked) and without a DTD (entities);
* every file it names (an attribute ``file``, ``fileright``, ... of a mesh, height field,
  texture, skin or flex; joined to the compiler's ``meshdir``, ``texturedir`` or
  ``assetdir``) must be a plain relative name (no absolute path, no ``..``, no drive or
  scheme) that is one of ``model_assets``: MuJoCo looks a name up in the assets before
  the disk, so a name found there is never read from the disk;
* the sizes MuJoCo would allocate for are bounded: textures (PNG headers and built-in
  sizes), height fields, and ``<size memory>``.

:func:`read_assets_zip` reads ``model_assets`` (a zip archive as a uint8 array) with the
number of members and their total size bounded, from the zip's headers and again while
reading, so that a header that lies cannot make it allocate more.

Example:
    >>> xml = '<mujoco><worldbody><geom size="0.1"/></worldbody></mujoco>'
    >>> compile_embedded_model(xml, {}, "out.npz").ngeom
    1
    >>> try:
    ...     compile_embedded_model('<mujoco><include file="/etc/x.xml"/></mujoco>', {},
    ...                            "out.npz")
    ... except InvalidInputFile as error:
    ...     print(str(error).split(";")[0])
    out.npz: its model_xml includes another file (<include file="/etc/x.xml">)
"""

from __future__ import annotations

import io
import re
import struct
import zipfile
from collections.abc import Mapping
from typing import Any
from xml.etree import ElementTree

import numpy as np

from .exceptions import InvalidInputFile

__all__ = [
    "MAX_ASSETS_BYTES",
    "MAX_ASSET_FILES",
    "MAX_MODEL_XML_CHARS",
    "MAX_TEXTURE_PIXELS",
    "check_embedded_model",
    "compile_embedded_model",
    "read_assets_zip",
]

#: The longest ``model_xml`` read [characters] (a Menagerie hand's is about 20 000).
MAX_MODEL_XML_CHARS = 16 * 2**20
#: The most files in ``model_assets``, and their largest total size [bytes].
MAX_ASSET_FILES, MAX_ASSETS_BYTES = 10_000, 512 * 2**20
#: The most pixels of one texture (a PNG's or a built-in one's), and of a height field.
MAX_TEXTURE_PIXELS = 64 * 2**20
#: The largest ``<size memory=...>`` of a model [bytes].
MAX_ARENA_BYTES = 2**30

#: The compiler attribute holding the folder of each element's files (``assetdir`` is
#: the fallback of both).
_FOLDER_OF = {"texture": "texturedir"}
_PLAIN_PART = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.+\-]*")
_MEMORY = re.compile(r"\s*(\d+(?:\.\d*)?)\s*([KMGT]?)\s*", re.IGNORECASE)


def _plain_name(name: str) -> bool:
    """A relative name of plain parts (no ``..``, ``.``, empty part, drive or scheme)."""
    parts = name.split("/")
    return bool(name) and all(_PLAIN_PART.fullmatch(part) and part != ".." for part in parts)


def read_assets_zip(archive: Any, label: str) -> dict[str, bytes]:
    """The files of a ``model_assets`` zip (a uint8 array or bytes), bounded.

    Raises:
        InvalidInputFile: Not a zip archive, too many or too large members (by the
            headers or by the bytes read), a member that is not a plain relative name.

    Example:
        >>> from qpretarget.results import RetargetResult
        >>> read_assets_zip(np.zeros(0, np.uint8), "out.npz")
        {}
    """
    data = np.asarray(archive, dtype=np.uint8).tobytes() if not isinstance(
        archive, bytes) else archive
    if not data:
        return {}
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as files:
            members = files.infolist()
            if len(members) > MAX_ASSET_FILES:
                raise InvalidInputFile(f"{label}: its model_assets holds {len(members)} files; "
                                       f"at most {MAX_ASSET_FILES} are read.")
            declared = sum(member.file_size for member in members)
            if declared > MAX_ASSETS_BYTES:
                raise InvalidInputFile(f"{label}: its model_assets unpacks to {declared} bytes; "
                                       f"at most {MAX_ASSETS_BYTES} are read.")
            assets: dict[str, bytes] = {}
            total = 0
            for member in members:
                if member.is_dir():
                    continue
                if not _plain_name(member.filename):
                    raise InvalidInputFile(f"{label}: its model_assets holds the file "
                                           f"{member.filename!r}, not a plain relative name.")
                with files.open(member) as stream:
                    # One byte past what the header declares: a longer member is a lie.
                    content = stream.read(member.file_size + 1)
                total += len(content)
                if len(content) > member.file_size or total > MAX_ASSETS_BYTES:
                    raise InvalidInputFile(f"{label}: its model_assets member "
                                           f"{member.filename!r} is larger than its header "
                                           "says.")
                assets[member.filename] = content
            return assets
    except (zipfile.BadZipFile, zipfile.LargeZipFile, NotImplementedError, EOFError,
            ValueError, OSError) as error:
        raise InvalidInputFile(f"{label}: its model_assets is not a readable zip archive "
                               f"({error}).") from None


def _png_pixels(content: bytes) -> int | None:
    """Width x height of a PNG from its header (None: not a PNG)."""
    if len(content) >= 24 and content[:8] == b"\x89PNG\r\n\x1a\n" and content[12:16] == b"IHDR":
        width, height = struct.unpack(">II", content[16:24])
        return width * height
    return None


def _arena_bytes(text: str) -> float:
    match = _MEMORY.fullmatch(text)
    if match is None:
        return 0.0  # MuJoCo refuses it itself
    scale = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}[match.group(2).upper()]
    return float(match.group(1)) * scale


def _product(element: ElementTree.Element, *names: str) -> float:
    value = 1.0
    for name in names:
        try:
            value *= max(float(element.get(name, "0")), 0.0)
        except ValueError:
            return 0.0  # not a number: MuJoCo refuses it itself
    return value


def check_embedded_model(xml: Any, assets: Mapping[str, bytes], label: str) -> str:
    """Check a file's ``model_xml`` against its ``assets`` (see the module docstring);
    returns the text.

    Raises:
        InvalidInputFile: What is refused, and why.

    Example:
        >>> try:
        ...     check_embedded_model('<mujoco><asset><mesh file="../m.obj"/></asset></mujoco>',
        ...                          {}, "trial.npz")
        ... except InvalidInputFile as error:
        ...     print(str(error)[:60])
        trial.npz: its model_xml names the file '../m.obj' (<mesh fi
    """
    text = str(xml)
    if len(text) > MAX_MODEL_XML_CHARS:
        raise InvalidInputFile(f"{label}: its model_xml has {len(text)} characters; at most "
                               f"{MAX_MODEL_XML_CHARS} are read.")
    if "<!DOCTYPE" in text.upper() or "<!ENTITY" in text.upper():
        raise InvalidInputFile(f"{label}: its model_xml has a DTD (<!DOCTYPE or <!ENTITY>), "
                               "which MJCF never needs.")
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as error:
        raise InvalidInputFile(f"{label}: its model_xml is not well-formed XML ({error}).") \
            from None
    if root.tag != "mujoco":
        raise InvalidInputFile(f"{label}: its model_xml is a <{root.tag}> document, not MJCF "
                               "(<mujoco>).")
    folders = {"meshdir": "", "texturedir": "", "assetdir": ""}
    for compiler in root.iter("compiler"):
        for name in folders:
            value = compiler.get(name)
            if value is None:
                continue
            value = value.rstrip("/")
            if value and not _plain_name(value):
                raise InvalidInputFile(f"{label}: its model_xml sets {name}={value!r}, not a "
                                       "plain relative folder name.")
            folders[name] = value
    for element in root.iter():
        tag = element.tag
        if tag in ("include", "model") and element.get("file") is not None:
            raise InvalidInputFile(
                f"{label}: its model_xml includes another file (<{tag} file="
                f"\"{element.get('file')}\">); a results or trial file's model is compiled "
                "from its own model_xml and model_assets only.")
        for attribute, value in element.attrib.items():
            if not attribute.startswith("file"):
                continue
            folder = folders[_FOLDER_OF.get(tag, "meshdir")] or folders["assetdir"]
            name = f"{folder}/{value}" if folder else value
            if not _plain_name(value) or name not in assets:
                raise InvalidInputFile(
                    f"{label}: its model_xml names the file {value!r} (<{tag} {attribute}>), "
                    "which is not one of its model_assets; a results or trial file's model "
                    "is compiled from its own model_xml and model_assets only.")
            pixels = _png_pixels(assets[name]) if tag == "texture" else None
            if pixels is not None and pixels > MAX_TEXTURE_PIXELS:
                raise InvalidInputFile(f"{label}: the texture {value!r} has {pixels} pixels; "
                                       f"at most {MAX_TEXTURE_PIXELS} are read.")
        bounded = {"texture": ("width", "height"), "hfield": ("nrow", "ncol")}.get(tag)
        if bounded and _product(element, *bounded) > MAX_TEXTURE_PIXELS:
            raise InvalidInputFile(f"{label}: its model_xml has a <{tag}> of "
                                   f"{' x '.join(element.get(n, '') for n in bounded)}; at "
                                   f"most {MAX_TEXTURE_PIXELS} cells are made.")
        if tag == "size" and _arena_bytes(element.get("memory", "")) > MAX_ARENA_BYTES:
            raise InvalidInputFile(f"{label}: its model_xml asks for <size memory="
                                   f"\"{element.get('memory')}\">; at most {MAX_ARENA_BYTES} "
                                   "bytes are given.")
    return text


def compile_embedded_model(xml: Any, assets: Mapping[str, bytes], label: str):
    """The ``mujoco.MjModel`` of a file's ``model_xml`` and ``assets``, from them alone
    (:func:`check_embedded_model` first).

    Raises:
        InvalidInputFile: The model is refused, or MuJoCo cannot compile it.
    """
    import mujoco

    text = check_embedded_model(xml, assets, label)
    try:
        return mujoco.MjModel.from_xml_string(text, assets=dict(assets))
    except ValueError as error:
        reason = " ".join(str(error).split())  # MuJoCo's message spans lines
        raise InvalidInputFile(f"{label}: its model_xml does not compile: {reason}") from None
