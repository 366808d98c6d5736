"""URDF robots in MuJoCo: compile a real URDF to a model and to a portable MJCF text.

Most robot hands ship as URDF (dex-urdf, vendors' ROS packages), and MuJoCo's own URDF
importer stops short of what such files need: mesh names relative to the URDF's folder or
``package://`` URIs, several meshes with one base name, inertias that break the triangle
inequality, visual meshes in formats it cannot decode (.glb, .dae), links kept as bodies.
:func:`compile_urdf` does all of it and returns a :class:`CompiledModel`: the
``mujoco.MjModel``, an MJCF text, and the files it names. The model is compiled *from that
text*, so ``mujoco.MjModel.from_xml_string(mjcf, assets=assets)`` gives the same model
anywhere, with plain MuJoCo (what a results file stores).

What the conversion does, in order:

* **Meshes.** A relative file name starts from the URDF's folder (or from the folder its
  ``<mujoco><compiler meshdir=...>`` names, itself relative to the URDF's folder), so
  sibling folders (``meshes/visual/x.obj``, ``../meshes/x.stl``) work. ``file://PATH`` is
  PATH. ``package://NAME/REST`` is REST in the first folder, from the URDF's folder upward,
  that is named NAME or holds a folder NAME, and has REST in it. Every file becomes an asset
  named by its base name; two different files with one base name (``visual/palm.obj``,
  ``collision/palm.obj``) get their folder's name in front (``collision_palm.obj``), then a
  number, since MuJoCo keys assets by that name (MuJoCo 3.2 given such files itself fails
  with "repeated name").
* **Undecodable meshes.** A ``<visual>`` or ``<collision>`` whose mesh is not one of
  :data:`DECODABLE_MESH_SUFFIXES` is left out, with one :class:`ModelFileWarning` naming
  the files; the other elements of the link (its collision geometry) stay.
* **Compiler settings** (in the URDF's ``<mujoco>`` element, which is added or updated):
  ``balanceinertia`` (real URDFs carry inertias MuJoCo refuses), ``discardvisual="false"``
  (visual geoms render), ``fusestatic="false"`` (every link stays a body, as keypoint maps
  name links), ``strippath="false"`` (names are ours), and ``boundmass="1e-6"``,
  ``boundinertia="1e-12"`` so that a moving link without ``<inertial>`` compiles (they
  change no link heavier than 1 mg).
* **Mimic joints.** ``<mimic joint=J multiplier=m offset=c>`` becomes a joint equality
  ``q = c + m q_J``: MuJoCo 4.2's importer makes it, 3.2's does not, and then it is added to
  the MJCF. Either way every mimic joint keeps its own qpos column and has one equality,
  with the URDF's numbers in full precision.
* **MJCF text.** MuJoCo's own (``mj_saveLastXML`` of the imported model), with body
  positions and orientations, inertias, joint axes, anchors and ranges written in full
  precision (MuJoCo writes six digits), so the kinematics are those of MuJoCo's import of
  the URDF to the last bit.
* **Floating base** (``floating_base=True``, or :func:`add_floating_base` on any MJCF text):
  six scalar joints at the front of qpos, see :data:`FLOATING_BASE_JOINTS`.

Example:
    >>> compiled = compile_urdf_string(
    ...     '<robot name="finger"><link name="palm"/>'
    ...     '<link name="tip"><inertial><mass value="0.01"/>'
    ...     '<inertia ixx="1e-6" iyy="1e-6" izz="1e-6" ixy="0" ixz="0" iyz="0"/></inertial></link>'
    ...     '<joint name="j1" type="revolute"><parent link="palm"/><child link="tip"/>'
    ...     '<axis xyz="0 1 0"/><limit lower="0" upper="1.5" effort="1" velocity="1"/></joint>'
    ...     '</robot>')
    >>> compiled.model.nq, compiled.root_body
    (1, 'palm')
    >>> mujoco.MjModel.from_xml_string(compiled.mjcf, compiled.assets).nq
    1
"""

from __future__ import annotations

import itertools
import math
import os
import tempfile
import threading
import warnings
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple
from xml.etree import ElementTree

import mujoco

from .exceptions import ModelFileWarning, ModelNotFound

__all__ = [
    "DECODABLE_MESH_SUFFIXES",
    "FLOATING_BASE_JOINTS",
    "CompiledModel",
    "MimicJoint",
    "add_floating_base",
    "compile_urdf",
    "compile_urdf_string",
    "mimic_joints",
    "urdf_links",
]

#: Mesh formats MuJoCo decodes without plug-ins (file name endings, compared lower-case).
DECODABLE_MESH_SUFFIXES: tuple[str, ...] = (".obj", ".stl", ".msh")

#: The joints a floating base adds, in qpos order, all unlimited, on the root body: slides
#: along its x, y, z axes [m], then hinges about x, then the once-turned y, then the twice-
#: turned z [rad], i.e. the root's orientation is ``Rx(base_rx) Ry(base_ry) Rz(base_rz)``
#: about its own origin (intrinsic x-y-z: dex-retargeting's dummy free joint, in the same
#: order). For a URDF the root body's frame is the world frame at q = 0.
FLOATING_BASE_JOINTS: tuple[str, ...] = (
    "base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz")

#: Compiler settings for the URDF import (see the module docstring for why).
_URDF_COMPILER: dict[str, str] = {
    "balanceinertia": "true",
    "discardvisual": "false",
    "fusestatic": "false",
    "strippath": "false",
    "boundmass": "1e-6",
    "boundinertia": "1e-12",
}
#: The settings that act when the MJCF is compiled (the others act in the import). The
#: MJCF defaults of discardvisual, fusestatic and strippath are already the ones wanted.
_MJCF_COMPILER: dict[str, str] = {
    key: _URDF_COMPILER[key] for key in ("balanceinertia", "boundmass", "boundinertia")}
_FOLDER_SETTINGS = ("meshdir", "texturedir", "assetdir")
#: Held from a URDF's compilation to MuJoCo's saving of it (see _import).
_SAVE_LOCK = threading.Lock()


@dataclass(frozen=True, eq=False)
class CompiledModel:
    """A compiled MuJoCo model with the MJCF text it was compiled from and its files.

    ``mujoco.MjModel.from_xml_string(mjcf, assets=assets)`` compiles to ``model`` with
    plain MuJoCo, in any folder. Treat ``assets`` as read-only.

    Attributes:
        model: The compiled ``mujoco.MjModel``.
        mjcf: The MJCF text (no path of this machine in it).
        assets: The files the text names, ``{name: content}``.
        root_body: The body of the URDF's root link: the one body under the world (for a
            root link named ``world``, which MuJoCo merges into its world body, the link
            fixed to it). The floating base moves it.
        source: The URDF file, or None for a text.
        skipped_meshes: Mesh files left out because MuJoCo cannot decode them.

    Example:
        >>> compiled = compile_urdf_string('<robot name="box"><link name="base"/></robot>')
        >>> compiled.model.nbody, compiled.assets, compiled.skipped_meshes
        (2, {}, ())
    """

    model: mujoco.MjModel
    mjcf: str
    assets: dict[str, bytes] = field(default_factory=dict)
    root_body: str = ""
    source: Path | None = None
    skipped_meshes: tuple[str, ...] = ()


class MimicJoint(NamedTuple):
    """A URDF ``<mimic>``: ``q[joint] = offset + multiplier * q[leader]``.

    Example:
        >>> MimicJoint("j2", "j1", 0.5, 0.0)
        MimicJoint(joint='j2', leader='j1', multiplier=0.5, offset=0.0)
    """

    joint: str
    leader: str
    multiplier: float
    offset: float


def compile_urdf(path: str | Path, *, floating_base: bool = False) -> CompiledModel:
    """Compile a URDF file to a MuJoCo model and a portable MJCF text.

    Args:
        path: The URDF file. Relative mesh names start from its folder.
        floating_base: Add the six joints of :data:`FLOATING_BASE_JOINTS` to the root body.

    Raises:
        ModelNotFound: The file is missing or not a URDF, a mesh file is missing (the
            message names it and where it was looked for), or MuJoCo cannot compile it.

    Example:
        >>> import tempfile
        >>> scratch = tempfile.TemporaryDirectory()
        >>> folder = Path(scratch.name)
        >>> _ = (folder / "hand.urdf").write_text('<robot name="hand"><link name="palm"/>'
        ...                                        '</robot>')
        >>> compile_urdf(folder / "hand.urdf", floating_base=True).model.nq
        6
        >>> scratch.cleanup()
    """
    path = Path(path)
    label = str(path)
    if not path.is_file():
        raise ModelNotFound(label, (), (
            f"No such file: the URDF {label!r} (resolved to {path.resolve()}) does not exist. "
            "Check the path (relative paths start from the current directory)."))
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ModelNotFound(label, (), f"The URDF {label} cannot be read ({error}).") from None
    compiled, warning = _compile(text, path.resolve().parent, floating_base, label, path)
    if warning:
        warnings.warn(ModelFileWarning(warning), stacklevel=2)
    return compiled


def compile_urdf_string(text: str, folder: str | Path = ".", *, floating_base: bool = False,
                        label: str = "<inline URDF>") -> CompiledModel:
    """Compile a URDF text, whose relative mesh names start from ``folder``.

    Args:
        text: The URDF.
        folder: Where relative mesh names start (the URDF file's folder).
        floating_base: Add the six joints of :data:`FLOATING_BASE_JOINTS` to the root body.
        label: How messages name the URDF.

    Example:
        >>> compile_urdf_string('<robot name="r"><link name="base"/></robot>').root_body
        'base'
    """
    compiled, warning = _compile(text, Path(folder).resolve(), floating_base, label, None)
    if warning:
        warnings.warn(ModelFileWarning(warning), stacklevel=2)
    return compiled


def _compile(text: str, folder: Path, floating_base: bool, label: str,
             source: Path | None) -> tuple[CompiledModel, str]:
    """The compiled URDF and the warning to give about it ("" for none)."""
    robot = _parse_urdf(text, label)
    root_link = _root_link(robot, label)
    mimics = _mimic_joints(robot, label)
    meshdir = _set_compiler(robot, _URDF_COMPILER)
    assets, skipped = _prepare_meshes(robot, folder / meshdir if meshdir else folder, label)
    mjcf_root, imported = _import(ElementTree.tostring(robot, encoding="unicode"), assets,
                                  label)
    _refine_numbers(mjcf_root, imported)
    _set_mimic_equalities(mjcf_root, mimics)
    if floating_base:
        _add_floating_base(mjcf_root, label)
    mjcf = ElementTree.tostring(mjcf_root, encoding="unicode") + "\n"
    model = _compile_mjcf(mjcf, assets, label)
    _check_same(imported, model, floating_base, label)
    _check_mimics(model, mimics, label)
    return (CompiledModel(model, mjcf, assets, _root_body(model, root_link), source,
                          _skipped_files(skipped)), _skipped_warning(skipped, label))


def add_floating_base(mjcf_text: str) -> str:
    """The MJCF text with the six joints of :data:`FLOATING_BASE_JOINTS` on its root body.

    The root body is the one body at the top of ``<worldbody>`` (inside ``<frame>``
    elements too), and must have no joints of its own; the six joints are qpos 0-5, their
    axes those of the root body's frame (for a URDF, the world's). Keyframes get six zeros
    in front of ``qpos`` and ``qvel``. The rest of the text is kept (file names too:
    compile the result from the same folder or with the same assets).

    Raises:
        ModelNotFound: The text is not MJCF, has no or several root bodies, the root body
            has joints (a free joint too), or a joint already has one of the names.

    Example:
        >>> text = add_floating_base('<mujoco><worldbody><body name="palm">'
        ...                          '<geom size="0.01"/></body></worldbody></mujoco>')
        >>> model = mujoco.MjModel.from_xml_string(text)
        >>> model.nq, model.joint(5).name, bool(model.jnt_limited.any())
        (6, 'base_rz', False)
    """
    try:
        root = ElementTree.fromstring(mjcf_text)
    except ElementTree.ParseError as error:
        raise ModelNotFound("<MJCF text>", (), (
            f"The MJCF text is not valid XML ({error}); give the text of an MJCF file."
        )) from None
    if root.tag != "mujoco":
        raise ModelNotFound("<MJCF text>", (), (
            f"The text's root element is <{root.tag}>, not <mujoco>: give an MJCF text (for "
            "a URDF use compile_urdf(path, floating_base=True))."))
    _add_floating_base(root, "the MJCF text")
    return ElementTree.tostring(root, encoding="unicode") + "\n"


def mimic_joints(path: str | Path) -> list[MimicJoint]:
    """The ``<mimic>`` joints of a URDF file, in file order.

    Example:
        >>> import tempfile
        >>> scratch = tempfile.TemporaryDirectory()
        >>> file = Path(scratch.name) / "r.urdf"
        >>> _ = file.write_text('<robot name="r"><joint name="b" type="revolute">'
        ...                     '<mimic joint="a" multiplier="2"/></joint></robot>')
        >>> mimic_joints(file)
        [MimicJoint(joint='b', leader='a', multiplier=2.0, offset=0.0)]
        >>> scratch.cleanup()
    """
    return _mimic_joints(_parse_urdf(_read(path), str(path)), str(path))


def urdf_links(path: str | Path) -> dict[str, str | None]:
    """Every link of a URDF file, in file order, with its parent link (None for the root).

    Example:
        >>> import tempfile
        >>> scratch = tempfile.TemporaryDirectory()
        >>> file = Path(scratch.name) / "r.urdf"
        >>> _ = file.write_text('<robot name="r"><link name="tip"/><link name="palm"/>'
        ...                     '<joint name="j" type="fixed"><parent link="palm"/>'
        ...                     '<child link="tip"/></joint></robot>')
        >>> urdf_links(file)
        {'tip': 'palm', 'palm': None}
        >>> scratch.cleanup()
    """
    robot = _parse_urdf(_read(path), str(path))
    parents = {_attribute(joint, "child"): _attribute(joint, "parent")
               for joint in robot.findall("joint")}
    return {name: parents.get(name) for name in
            (link.get("name", "") for link in robot.findall("link"))}


def _attribute(joint: ElementTree.Element, tag: str) -> str | None:
    element = joint.find(tag)
    return element.get("link") if element is not None else None


# --- the URDF side -------------------------------------------------------------------------


def _read(path: str | Path) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ModelNotFound(str(path), (), (
            f"No such file: the URDF {str(path)!r} (resolved to {Path(path).resolve()}) does "
            "not exist.")) from None
    except (OSError, UnicodeDecodeError) as error:
        raise ModelNotFound(str(path), (), f"The URDF {path} cannot be read ({error}).") from None


def _parse_urdf(text: str, label: str) -> ElementTree.Element:
    """The ``<robot>`` element of a URDF text."""
    try:
        robot = ElementTree.fromstring(text)
    except ElementTree.ParseError as error:
        raise ModelNotFound(label, (), (
            f"The URDF {label} is not valid XML ({error}); fix the file where the error "
            "says.")) from None
    if robot.tag != "robot":
        raise ModelNotFound(label, (), (
            f"The URDF {label} has <{robot.tag}> at its root, not <robot>. Give a URDF file "
            "(an MJCF file ending in .xml loads with load_model directly)."))
    return robot


def _root_link(robot: ElementTree.Element, label: str) -> str:
    links = [link.get("name", "") for link in robot.findall("link")]
    children = {child.get("link") for child in robot.findall("joint/child")}
    roots = [name for name in links if name not in children]
    if not roots:
        raise ModelNotFound(label, (), (
            f"The URDF {label} has no root link (every link is a joint's child, or there "
            "are no links). A URDF is a tree: give it one link no joint moves."))
    return roots[0]


def _mimic_joints(robot: ElementTree.Element, label: str) -> list[MimicJoint]:
    found = []
    for joint in robot.findall("joint"):
        mimic = joint.find("mimic")
        if mimic is None:
            continue
        name, leader = joint.get("name"), mimic.get("joint")
        try:
            multiplier = float(mimic.get("multiplier", "1"))
            offset = float(mimic.get("offset", "0"))
        except ValueError:
            multiplier = offset = math.nan
        if not name or not leader or not (math.isfinite(multiplier) and math.isfinite(offset)):
            raise ModelNotFound(label, (), (
                f"The URDF {label} has a <mimic> in joint {name!r} without a joint name or "
                "with a multiplier or offset that is not a number: give "
                '<mimic joint="LEADER" multiplier="M" offset="C"/>.'))
        found.append(MimicJoint(name, leader, multiplier, offset))
    return found


def _set_compiler(robot: ElementTree.Element, settings: Mapping[str, str]) -> str:
    """Put ``settings`` into the URDF's ``<mujoco><compiler>`` (made when missing); return
    the ``meshdir`` it named (taken out: our asset names carry no folder)."""
    extension = robot.find("mujoco")
    if extension is None:
        extension = ElementTree.Element("mujoco")
        robot.insert(0, extension)
    compiler = extension.find("compiler")
    if compiler is None:
        compiler = ElementTree.SubElement(extension, "compiler")
    meshdir = compiler.get("meshdir") or compiler.get("assetdir") or ""
    for key in _FOLDER_SETTINGS:
        compiler.attrib.pop(key, None)
    compiler.attrib.update(settings)
    return meshdir


def _mesh_parts(robot: ElementTree.Element) -> Iterator[
        tuple[ElementTree.Element, ElementTree.Element, list[ElementTree.Element]]]:
    """(link, its visual or collision element, the mesh elements in it), in file order."""
    for link in robot.findall("link"):
        for part in list(link):
            if part.tag in ("visual", "collision"):
                meshes = list(part.iter("mesh"))
                if meshes:
                    yield link, part, meshes


#: What was left out: per element, (its undecodable file names, its link, its tag).
_Skipped = list[tuple[list[str], str, str]]


def _prepare_meshes(robot: ElementTree.Element, folder: Path,
                    label: str) -> tuple[dict[str, bytes], _Skipped]:
    """Drop the elements of undecodable meshes, name every other file as an asset (in the
    URDF, in place) and read it; return the assets and what was left out."""
    skipped: _Skipped = []
    names: dict[Path, str] = {}
    assets: dict[str, bytes] = {}
    for link, part, meshes in list(_mesh_parts(robot)):
        filenames = [mesh.get("filename", "") for mesh in meshes]
        undecodable = [name for name in filenames
                       if name and Path(name).suffix.lower() not in DECODABLE_MESH_SUFFIXES]
        if undecodable:
            link.remove(part)
            skipped.append((undecodable, link.get("name", ""), part.tag))
            continue
        for mesh, filename in zip(meshes, filenames, strict=True):
            source = _resolve_mesh(filename, folder, label, link.get("name", ""))
            if source not in names:
                names[source] = _asset_name(source, assets)
                assets[names[source]] = _read_bytes(source, label)
            mesh.set("filename", names[source])
    return assets, skipped


def _read_bytes(source: Path, label: str) -> bytes:
    try:
        return source.read_bytes()
    except OSError as error:
        raise ModelNotFound(label, (), (
            f"The mesh {source} of the URDF {label} cannot be read "
            f"({error.strerror or error}); check its permissions.")) from None


def _resolve_mesh(filename: str, folder: Path, label: str, link: str) -> Path:
    """The file a URDF mesh name stands for (see the module docstring for the rule)."""
    if not filename:
        raise ModelNotFound(label, (), (
            f"Link {link!r} of the URDF {label} has a <mesh> without a filename; give "
            'filename="meshes/NAME.obj".'))
    if filename.startswith("package://"):
        package, _, rest = filename[len("package://"):].partition("/")
        candidates = [base / rest for base in _package_folders(package, folder)]
    else:
        path = Path(filename[len("file://"):] if filename.startswith("file://") else filename)
        candidates = [path if path.is_absolute() else folder / path]
    for candidate in candidates:
        if candidate.is_file():
            return candidate.resolve()
    where = ", ".join(str(c) for c in candidates) or (
        f"no folder named {package!r} or holding one, from {folder} upward")
    raise ModelNotFound(label, (), (
        f"Link {link!r} of the URDF {label} names the mesh {filename!r}, which is not there "
        f"(looked for: {where}). Put the file there, or fix the name: relative names start "
        "from the URDF's folder, package://NAME/... from the first folder above it named NAME "
        "or holding a folder NAME."))


def _package_folders(package: str, folder: Path) -> list[Path]:
    """Candidate roots of ``package://package/...``: from ``folder`` upward, each folder
    named ``package`` and each ``package`` subfolder."""
    found = []
    for base in (folder, *folder.parents):
        if base.name == package:
            found.append(base)
        if (base / package).is_dir():
            found.append(base / package)
    return found


def _asset_name(source: Path, taken: Mapping[str, bytes]) -> str:
    """A unique asset name for ``source``: its base name, else with its folder's name in
    front, else numbered (compared case-insensitively, for case-insensitive file systems)."""
    used = {name.lower() for name in taken}
    candidates = itertools.chain(
        (source.name, f"{source.parent.name}_{source.name}"),
        (f"{source.parent.name}_{source.stem}_{n}{source.suffix}" for n in itertools.count(2)))
    return next(name for name in candidates if name.lower() not in used)


def _skipped_files(skipped: _Skipped) -> tuple[str, ...]:
    return tuple(dict.fromkeys(name for names, _, _ in skipped for name in names))


def _skipped_warning(skipped: _Skipped, label: str) -> str:
    if not skipped:
        return ""
    files = ", ".join(_skipped_files(skipped))
    collision = sorted({link for _, link, tag in skipped if tag == "collision"})
    lost = (f" The collision geometry of link(s) {', '.join(collision)} is lost too."
            if collision else " Collision geometry is kept.")
    return (
        f"The URDF {label} uses meshes MuJoCo cannot decode ({files}); the {len(skipped)} "
        f"<visual>/<collision> element(s) holding them were left out.{lost} To keep them, "
        f"convert the files to one of {', '.join(DECODABLE_MESH_SUFFIXES)} and rename them in "
        "the URDF.")


# --- the MJCF side -------------------------------------------------------------------------


def _import(urdf: str, assets: dict[str, bytes],
            label: str) -> tuple[ElementTree.Element, mujoco.MjModel]:
    """MuJoCo's import of the URDF: the model and the MJCF element tree MuJoCo saves of it.

    ``mj_saveLastXML`` (in every MuJoCo >= 3.2; ``MjSpec.to_xml`` of a URDF needs a newer
    one) saves the last model MuJoCo parsed, so the two calls hold a lock.
    """
    with _SAVE_LOCK:
        try:
            model = mujoco.MjModel.from_xml_string(urdf, assets)
        except ValueError as error:
            raise _compile_error(label, error) from None
        handle, name = tempfile.mkstemp(suffix=".xml")
        os.close(handle)
        try:
            mujoco.mj_saveLastXML(name, model)
            mjcf = Path(name).read_text(encoding="utf-8")
        finally:
            os.unlink(name)
    root = ElementTree.fromstring(mjcf)
    compiler = root.find("compiler")
    if compiler is None:
        compiler = ElementTree.Element("compiler")
        root.insert(0, compiler)
    for key in _FOLDER_SETTINGS:
        compiler.attrib.pop(key, None)
    compiler.attrib.update(_MJCF_COMPILER)
    return root, model


def _compile_error(label: str, error: Exception) -> ModelNotFound:
    reason = " ".join(line.strip() for line in str(error).splitlines() if line.strip())
    return ModelNotFound(label, (), (
        f"MuJoCo could not compile the URDF {label}: {reason}. Fix the URDF (a joint, link "
        "or mesh the message names), or convert it to MJCF and load that."))


def _exact(values: Iterable[float]) -> str:
    return " ".join(repr(float(v)) for v in values)


def _refine(element: ElementTree.Element, attribute: str, values: Iterable[float]) -> None:
    """Write ``values`` in full precision where the element's six-digit ones round them."""
    written = element.get(attribute)
    if written is None:
        return
    try:
        numbers = [float(v) for v in written.split()]
        exact = [float(v) for v in values]
    except (TypeError, ValueError):
        return
    # Six significant digits round by 5e-6 at most; anything else (a value the compiler
    # changed, such as a balanced inertia) is kept as written.
    if len(numbers) == len(exact) and all(abs(a - b) <= 1e-5 * abs(b) + 1e-300
                                          for a, b in zip(numbers, exact, strict=True)):
        element.set(attribute, _exact(exact))


def _refine_numbers(root: ElementTree.Element, model: mujoco.MjModel) -> None:
    """Body poses and inertias, joint axes, anchors and ranges in full precision (from the
    imported model), where MuJoCo's text rounds them to six digits."""
    for element in root.iter("body"):
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, element.get("name") or "")
        if body < 0:
            continue
        _refine(element, "pos", model.body_pos[body])
        _refine(element, "quat", model.body_quat[body])
        inertial = element.find("inertial")
        if inertial is not None:
            for attribute, values in (
                    ("pos", model.body_ipos[body]), ("quat", model.body_iquat[body]),
                    ("mass", [model.body_mass[body]]),
                    ("diaginertia", model.body_inertia[body])):
                _refine(inertial, attribute, values)
    for element in root.iter("joint"):
        joint = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, element.get("name") or "")
        if joint >= 0 and element.get("joint1") is None:
            for attribute, values in (("axis", model.jnt_axis[joint]),
                                      ("pos", model.jnt_pos[joint]),
                                      ("range", model.jnt_range[joint])):
                _refine(element, attribute, values)


def _set_mimic_equalities(root: ElementTree.Element, mimics: list[MimicJoint]) -> None:
    """One joint equality per mimic joint with the URDF's numbers, added when missing."""
    if not mimics:
        return
    equality = root.find("equality")
    if equality is None:
        equality = ElementTree.SubElement(root, "equality")
    existing = {element.get("joint1"): element for element in equality.findall("joint")}
    for mimic in mimics:
        element = existing.get(mimic.joint)
        if element is None:
            element = ElementTree.SubElement(equality, "joint", joint1=mimic.joint)
        element.set("joint2", mimic.leader)
        element.set("polycoef", f"{mimic.offset!r} {mimic.multiplier!r} 0 0 0")


def _check_same(imported: mujoco.MjModel, model: mujoco.MjModel, floating_base: bool,
                label: str) -> None:
    """The MJCF's model has the imported one's bodies and joints (a check on the text)."""
    def joints(m: mujoco.MjModel) -> list[str]:
        return [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(m.njnt)]

    expected = [*FLOATING_BASE_JOINTS, *joints(imported)] if floating_base else joints(imported)
    if model.nbody != imported.nbody or joints(model) != expected:
        raise ModelNotFound(label, (), (
            f"The MJCF written for the URDF {label} compiles to other bodies or joints than "
            "the URDF; please report this with the file."))


def _check_mimics(model: mujoco.MjModel, mimics: list[MimicJoint], label: str) -> None:
    coupled = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, int(model.eq_obj1id[i]))
               for i in range(model.neq)
               if int(model.eq_type[i]) == int(mujoco.mjtEq.mjEQ_JOINT)}
    missing = [mimic.joint for mimic in mimics if mimic.joint not in coupled]
    if missing:
        raise ModelNotFound(label, (), (
            f"The mimic joint(s) {', '.join(missing)} of the URDF {label} got no joint "
            "equality in MuJoCo; check that each <mimic joint=...> names an existing joint."))


def _root_body(model: mujoco.MjModel, root_link: str) -> str:
    """The one body under the world (a root link named ``world`` is MuJoCo's world body,
    so its child is the root), else the root link's name."""
    tops = [i for i in range(1, model.nbody) if int(model.body_parentid[i]) == 0]
    if len(tops) == 1:
        return str(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, tops[0]))
    return root_link


def _top_bodies(element: ElementTree.Element) -> list[ElementTree.Element]:
    """The bodies directly in ``element``, looking through ``<frame>`` elements."""
    found = []
    for child in element:
        if child.tag == "body":
            found.append(child)
        elif child.tag == "frame":
            found += _top_bodies(child)
    return found


def _add_floating_base(root: ElementTree.Element, label: str) -> None:
    worldbody = root.find("worldbody")
    bodies = _top_bodies(worldbody) if worldbody is not None else []
    if len(bodies) != 1:
        names = ", ".join(repr(b.get("name", "<unnamed>")) for b in bodies) or "none"
        raise ModelNotFound(label, (), (
            f"A floating base needs one root body at the top of <worldbody>; {label} has "
            f"{len(bodies)} ({names}). Put the other bodies inside the hand's root body or "
            "take them out (an <include>d body is not seen: inline it)."))
    body = bodies[0]
    taken = {element.get("name") for element in root.iter("joint")}
    clash = [name for name in FLOATING_BASE_JOINTS if name in taken]
    if clash:
        raise ModelNotFound(label, (), (
            f"{label} already has joint(s) named {', '.join(clash)}; rename them to add a "
            "floating base."))
    own = [child for child in body if child.tag in ("joint", "freejoint")]
    if own:
        # MuJoCo allows six dofs per body, and a free joint would be a second base.
        raise ModelNotFound(label, (), (
            f"The root body {body.get('name')!r} of {label} has joints of its own "
            f"({', '.join(j.get('name') or '<unnamed>' for j in own)}); a floating base adds "
            "six to it, and MuJoCo allows six per body. Remove a free joint (the floating "
            "base replaces it), or move the joints into a child body."))
    for index, name in enumerate(FLOATING_BASE_JOINTS):
        # ref/stiffness/pos explicit: a default class of the model must not move the base.
        body.insert(index, ElementTree.Element("joint", {
            "name": name, "type": "slide" if index < 3 else "hinge",
            "axis": " ".join("1" if i == index % 3 else "0" for i in range(3)),
            "pos": "0 0 0", "limited": "false", "ref": "0", "stiffness": "0"}))
    for key in root.iter("key"):
        for attribute in ("qpos", "qvel"):
            if key.get(attribute):
                key.set(attribute, "0 0 0 0 0 0 " + key.get(attribute, ""))


def _compile_mjcf(mjcf: str, assets: dict[str, bytes], label: str) -> mujoco.MjModel:
    try:
        return mujoco.MjModel.from_xml_string(mjcf, assets)
    except ValueError as error:
        raise _compile_error(label, error) from None
