"""dex-retargeting's YAML configs, read as data: which robot links follow which keypoints.

Users of dex-retargeting already have a config per robot hand (``type: position`` /
``vector`` / ``DexPilot``, ``urdf_path``, the target links and the MediaPipe keypoint
index of each). :func:`read_dex_retargeting_config` reads one into a
:class:`DexRetargetingConfig` without importing dex-retargeting, and
:func:`keypoint_map_data` turns it into the JSON form of our keypoint map (see
:class:`qpretarget.models.KeypointMap`), with only the keypoints the config names, so the
same URDF and config drive our controllers.

The fields and defaults are dex-retargeting 0.5's (``RetargetingConfig``): a position
config pairs ``target_link_names`` with ``target_link_human_indices``; a vector config
pairs ``target_origin_link_names`` (row 0 of the indices) with ``target_task_link_names``
(row 1); a DexPilot config has ``wrist_link_name`` and ``finger_tip_link_names`` (thumb
first), whose vectors run between every two fingertips and from the wrist to each tip,
with human indices 4 x the link's place in ``[wrist, tips...]`` unless given.

Example:
    >>> import tempfile
    >>> scratch = tempfile.TemporaryDirectory()
    >>> folder = Path(scratch.name)
    >>> _ = (folder / "hand.urdf").write_text(
    ...     '<robot name="hand"><link name="palm"/><link name="tip"/>'
    ...     '<joint name="j" type="revolute"><parent link="palm"/><child link="tip"/>'
    ...     '<limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>')
    >>> _ = (folder / "hand.yml").write_text(
    ...     "retargeting:\\n  type: vector\\n  urdf_path: hand.urdf\\n"
    ...     "  target_origin_link_names: [palm]\\n  target_task_link_names: [tip]\\n"
    ...     "  target_link_human_indices: [[0], [8]]\\n")
    >>> config = read_dex_retargeting_config(folder / "hand.yml")
    >>> config.kind, config.origin_links, config.target_links
    ('vector', (('palm', 0),), (('tip', 8),))
    >>> data = keypoint_map_data(config)
    >>> data["hand_frame"], sorted(data["keypoints"])
    ('palm', ['index_tip', 'wrist'])
    >>> scratch.cleanup()
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml  # type: ignore[import-untyped, unused-ignore]

from .bounds import ReadBudget, read_bytes
from .exceptions import InputFileNotFound, InvalidInputFile, InvalidKeypointMap
from .keypoints import KEYPOINT_NAMES, NUM_KEYPOINTS
from .urdf import urdf_links

__all__ = [
    "KINDS",
    "DexRetargetingConfig",
    "keypoint_map_data",
    "read_dex_retargeting_config",
]

Kind = Literal["position", "vector", "dexpilot"]

#: The config types dex-retargeting knows (its ``type``, compared lower-case).
KINDS: tuple[Kind, ...] = ("position", "vector", "dexpilot")

#: dex-retargeting 0.5's defaults of the settings kept here.
_DEFAULTS: dict[str, Any] = {
    "add_dummy_free_joint": False,
    "low_pass_alpha": 0.1,
    "scaling_factor": 1.0,
    "ignore_mimic_joint": False,
}


@dataclass(frozen=True)
class DexRetargetingConfig:
    """One dex-retargeting config, checked, with its URDF found.

    Attributes:
        kind: ``"position"``, ``"vector"`` or ``"dexpilot"``.
        path: The YAML file.
        urdf_path: The robot's URDF, resolved.
        target_links: (link, human keypoint index) of each target: the position targets,
            or the task (end) link of each vector.
        origin_links: (link, index) of each vector's origin, aligned with ``target_links``
            (empty for a position config).
        joint_names: ``target_joint_names``: the joints dex-retargeting optimizes (the
            actuated ones), or None for all of them.
        floating_base: ``add_dummy_free_joint``: the hand floats (six joints at its root).
        low_pass_alpha: Its low-pass filter's alpha (1: no filter; outside [0, 1]: none).
        scaling_factor: Robot-to-human size ratio of the vectors (vector and DexPilot).
        ignore_mimic_joint: Whether dex-retargeting treats URDF mimic joints as free.
        wrist_link: DexPilot's ``wrist_link_name`` (None for the other kinds).
        settings: The whole ``retargeting`` mapping as read (other solver settings).

    Example:
        >>> config = DexRetargetingConfig("position", Path("c.yml"), Path("h.urdf"),
        ...                               (("tip", 8),))
        >>> config.floating_base, config.low_pass_alpha
        (False, 0.1)
    """

    kind: Kind
    path: Path
    urdf_path: Path
    target_links: tuple[tuple[str, int], ...]
    origin_links: tuple[tuple[str, int], ...] = ()
    joint_names: tuple[str, ...] | None = None
    floating_base: bool = False
    low_pass_alpha: float = 0.1
    scaling_factor: float = 1.0
    ignore_mimic_joint: bool = False
    wrist_link: str | None = None
    settings: Mapping[str, Any] = field(default_factory=dict, compare=False, hash=False,
                                        repr=False)


def read_dex_retargeting_config(path: str | Path,
                                urdf_dir: str | Path | None = None) -> DexRetargetingConfig:
    """Read a dex-retargeting YAML config and find its URDF.

    Args:
        path: The YAML file (with a top-level ``retargeting`` mapping).
        urdf_dir: The folder a relative ``urdf_path`` starts from (dex-retargeting's
            ``RetargetingConfig.set_default_urdf_dir``); by default the config's folder.

    Raises:
        InvalidKeypointMap: The file is missing or malformed, its ``type`` is unknown, its
            links and indices do not pair up, or the URDF is not where it says; the message
            says what to fix.

    Example:
        >>> import tempfile
        >>> scratch = tempfile.TemporaryDirectory()
        >>> folder = Path(scratch.name)
        >>> _ = (folder / "r.urdf").write_text('<robot name="r"><link name="palm"/></robot>')
        >>> _ = (folder / "r.yml").write_text(
        ...     "retargeting: {type: position, urdf_path: r.urdf, add_dummy_free_joint: true,"
        ...     " target_link_names: [palm], target_link_human_indices: [0]}")
        >>> config = read_dex_retargeting_config(folder / "r.yml")
        >>> config.target_links, config.floating_base, config.urdf_path.name
        ((('palm', 0),), True, 'r.urdf')
        >>> scratch.cleanup()
    """
    path = Path(path)
    settings = _load(path)
    label = str(path)
    kind = _kind(settings, label)
    urdf_path = _urdf_path(settings, path, urdf_dir, label)
    targets, origins, wrist = _PAIRS[kind](settings, label)
    values = {key: settings.get(key, default) for key, default in _DEFAULTS.items()}
    for key in ("add_dummy_free_joint", "ignore_mimic_joint"):
        if not isinstance(values[key], bool):
            raise _error(label, f"{key} must be true or false, got {values[key]!r}")
    for key in ("low_pass_alpha", "scaling_factor"):
        if isinstance(values[key], bool) or not isinstance(values[key], (int, float)):
            raise _error(label, f"{key} must be a number, got {values[key]!r}")
    return DexRetargetingConfig(
        kind, path, urdf_path, targets, origins, _joint_names(settings, label),
        values["add_dummy_free_joint"], float(values["low_pass_alpha"]),
        float(values["scaling_factor"]), values["ignore_mimic_joint"], wrist, settings)


def keypoint_map_data(config: DexRetargetingConfig) -> dict[str, Any]:
    """Our keypoint map's JSON form for a config: each keypoint it names on its link.

    Every (link, index) pair of the config (targets, origins, DexPilot's wrist) puts
    keypoint ``index`` at the origin of ``link`` (offset zero, as dex-retargeting takes a
    link's frame origin). The hand frame is the lowest link that all these links hang from
    and that is no target (the palm, where the fingers branch; a vector config's origin):
    the URDF's root link for most hands, but the palm of a Shadow Hand hanging from a
    forearm and a ``world`` link.

    Raises:
        InvalidKeypointMap: A link is not in the URDF, or one keypoint is given two links.

    Example:
        >>> import tempfile
        >>> scratch = tempfile.TemporaryDirectory()
        >>> folder = Path(scratch.name)
        >>> _ = (folder / "r.urdf").write_text(
        ...     '<robot name="r"><link name="palm"/><link name="tip"/><joint name="j" '
        ...     'type="continuous"><parent link="palm"/><child link="tip"/></joint></robot>')
        >>> _ = (folder / "r.yml").write_text(
        ...     "retargeting: {type: position, urdf_path: r.urdf,"
        ...     " target_link_names: [tip], target_link_human_indices: [8]}")
        >>> data = keypoint_map_data(read_dex_retargeting_config(folder / "r.yml"))
        >>> data["hand_frame"], data["keypoints"]
        ('palm', {'index_tip': {'body': 'tip', 'offset': [0.0, 0.0, 0.0]}})
        >>> scratch.cleanup()
    """
    label = str(config.path)
    links = urdf_links(config.urdf_path)
    chosen: dict[int, str] = {}
    for link, index in (*config.origin_links, *config.target_links):
        if link not in links:
            raise InvalidKeypointMap(
                f"The config {label} names the link {link!r}, which the URDF "
                f"{config.urdf_path} does not have; fix the link name.", missing=link,
                available=links)
        if chosen.setdefault(index, link) != link:
            raise InvalidKeypointMap(
                f"The config {label} puts keypoint {index} ({KEYPOINT_NAMES[index]}) on two "
                f"links, {chosen[index]!r} and {link!r}; a keypoint needs one robot point.")
    keypoints = {KEYPOINT_NAMES[index]: {"body": chosen[index], "offset": [0.0, 0.0, 0.0]}
                 for index in sorted(chosen)}
    return {
        "hand_frame": _hand_frame(chosen.values(), {link for link, _ in config.target_links},
                                  links),
        "keypoints": keypoints,
        "description": (
            f"From dex-retargeting's {config.kind} config {config.path.name} for "
            f"{config.urdf_path.name}: {len(keypoints)} keypoints "
            f"({', '.join(keypoints)}) at the origins of the links it names."),
        "source": label,
    }


# --- reading -------------------------------------------------------------------------------


def _error(label: str, what: str) -> InvalidKeypointMap:
    return InvalidKeypointMap(
        f"The dex-retargeting config {label} is malformed: {what}. Fix it (the fields are "
        "those of dex-retargeting's RetargetingConfig).")


def _load(path: Path) -> dict[str, Any]:
    """The ``retargeting`` mapping of a YAML file."""
    try:
        # A regular file within the input bound (a FIFO would hang the read).
        data = yaml.safe_load(read_bytes(path, ReadBudget(path)).decode("utf-8"))
    except InputFileNotFound:
        raise InvalidKeypointMap(
            f"No such file: the dex-retargeting config {str(path)!r} (resolved to "
            f"{path.resolve()}) does not exist.") from None
    except InvalidInputFile as error:
        raise _error(str(path), str(error).rstrip(".")) from None
    except (UnicodeDecodeError, yaml.YAMLError, RecursionError) as error:
        raise _error(str(path), f"it is not readable YAML ({error})") from None
    if not isinstance(data, Mapping) or not isinstance(data.get("retargeting"), Mapping):
        raise _error(str(path), "it needs a top-level 'retargeting:' mapping")
    return dict(data["retargeting"])


def _kind(settings: Mapping[str, Any], label: str) -> Kind:
    kind = settings.get("type")
    for known in KINDS:
        if isinstance(kind, str) and kind.lower() == known:
            return known
    raise InvalidKeypointMap(
        f"The dex-retargeting config {label} has type {kind!r}; give one of "
        f"{', '.join(KINDS)} (DexPilot as 'DexPilot' or 'dexpilot').")


def _urdf_path(settings: Mapping[str, Any], path: Path, urdf_dir: str | Path | None,
               label: str) -> Path:
    name = settings.get("urdf_path")
    if not isinstance(name, str) or not name:
        raise _error(label, "urdf_path (the robot's URDF file) is missing")
    urdf = Path(name)
    if not urdf.is_absolute():
        urdf = Path(urdf_dir if urdf_dir is not None else path.resolve().parent) / urdf
    if not urdf.is_file():
        hint = ("check urdf_dir" if urdf_dir is not None else
                "pass urdf_dir=the folder its urdf_path starts from (dex-retargeting's "
                "RetargetingConfig.set_default_urdf_dir; for dex-urdf, robots/hands)")
        raise InvalidKeypointMap(
            f"The URDF of the dex-retargeting config {label} ({name!r}) is not at "
            f"{urdf.resolve()}: {hint}.")
    return urdf.resolve()


def _names(settings: Mapping[str, Any], key: str, label: str) -> list[str]:
    value = settings.get(key)
    if (not isinstance(value, Sequence) or isinstance(value, str) or not value
            or not all(isinstance(name, str) and name for name in value)):
        raise _error(label, f"{key} must be a non-empty list of link names, got {value!r}")
    return list(value)


def _indices(value: Any, shape: tuple[int, ...], key: str, label: str) -> list[list[int]]:
    """``value`` as rows of keypoint indices of ``shape`` (one row for a flat list)."""
    rows = value if (isinstance(value, list) and value and isinstance(value[0], list)) \
        else [value]
    if (not all(isinstance(row, list) for row in rows)
            or (len(rows), *{len(row) for row in rows}) != shape
            or not all(isinstance(i, int) and not isinstance(i, bool)
                       and 0 <= i < NUM_KEYPOINTS for row in rows for i in row)):
        want = " x ".join(map(str, shape))
        raise _error(label, (
            f"{key} must be {want} MediaPipe keypoint indices (0-{NUM_KEYPOINTS - 1}), one "
            f"per link, got {value!r}"))
    return rows


def _position_pairs(settings: Mapping[str, Any], label: str) -> tuple[
        tuple[tuple[str, int], ...], tuple[tuple[str, int], ...], None]:
    links = _names(settings, "target_link_names", label)
    (row,) = _indices(settings.get("target_link_human_indices"), (1, len(links)),
                      "target_link_human_indices", label)
    return tuple(zip(links, row, strict=True)), (), None


def _vector_pairs(settings: Mapping[str, Any], label: str) -> tuple[
        tuple[tuple[str, int], ...], tuple[tuple[str, int], ...], None]:
    origins = _names(settings, "target_origin_link_names", label)
    tasks = _names(settings, "target_task_link_names", label)
    if len(origins) != len(tasks):
        raise _error(label, (
            f"target_origin_link_names has {len(origins)} links and target_task_link_names "
            f"{len(tasks)}; each vector needs one of each"))
    rows = _indices(settings.get("target_link_human_indices"), (2, len(tasks)),
                    "target_link_human_indices", label)
    return (tuple(zip(tasks, rows[1], strict=True)), tuple(zip(origins, rows[0], strict=True)),
            None)


def _dexpilot_pairs(settings: Mapping[str, Any], label: str) -> tuple[
        tuple[tuple[str, int], ...], tuple[tuple[str, int], ...], str]:
    tips = _names(settings, "finger_tip_link_names", label)
    wrist = settings.get("wrist_link_name")
    if not isinstance(wrist, str) or not wrist:
        raise _error(label, "wrist_link_name (the link at the human wrist) is missing")
    if not 2 <= len(tips) <= 5:
        raise _error(label, f"finger_tip_link_names must name 2 to 5 tips, got {len(tips)}")
    # dex-retargeting's DexPilotOptimizer.generate_link_indices, over [wrist, *tips].
    pairs = [(j, i) for i in range(1, len(tips)) for j in range(i + 1, len(tips) + 1)]
    pairs += [(0, i) for i in range(1, len(tips) + 1)]
    given = settings.get("target_link_human_indices")
    rows = ([[4 * o for o, _ in pairs], [4 * t for _, t in pairs]] if given is None else
            _indices(given, (2, len(pairs)), "target_link_human_indices", label))
    links = [wrist, *tips]
    return (tuple((links[t], rows[1][k]) for k, (_, t) in enumerate(pairs)),
            tuple((links[o], rows[0][k]) for k, (o, _) in enumerate(pairs)), wrist)


_PAIRS = {"position": _position_pairs, "vector": _vector_pairs, "dexpilot": _dexpilot_pairs}


def _joint_names(settings: Mapping[str, Any], label: str) -> tuple[str, ...] | None:
    value = settings.get("target_joint_names")
    if value is None:
        return None
    if (not isinstance(value, Sequence) or isinstance(value, str)
            or not all(isinstance(name, str) for name in value)):
        raise _error(label, f"target_joint_names must be a list of joint names or null, "
                            f"got {value!r}")
    return tuple(value)


def _hand_frame(names: Iterable[str], targets: set[str], links: Mapping[str, str | None]) -> str:
    """The lowest link that every one of ``names`` is or hangs from, above the targets."""
    def chain(name: str) -> list[str]:
        found = [name]
        while (parent := links.get(found[-1])) is not None and parent not in found:
            found.append(parent)
        return found[::-1]  # root first

    chains = [chain(name) for name in dict.fromkeys(names)]
    common = chains[0]
    for other in chains[1:]:
        length = next((i for i, (a, b) in enumerate(zip(common, other, strict=False))
                       if a != b),
                      min(len(common), len(other)))
        common = common[:length]
    while len(common) > 1 and common[-1] in targets:
        common = common[:-1]
    return common[-1] if common else chains[0][0]

