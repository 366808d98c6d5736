"""qpretarget.dex_retargeting: dex-retargeting's YAML configs read as data, and the
keypoint maps made from them.

Every YAML of ``../shared/peers/dex_retargeting_configs`` is read (and its map checked
against the compiled URDF) where that folder exists; configs written here cover each kind
and each malformed case.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import mujoco
import pytest
from conftest import NO_SHARED, shared_dir

from qpretarget.dex_retargeting import (
    DexRetargetingConfig,
    keypoint_map_data,
    read_dex_retargeting_config,
)
from qpretarget.exceptions import InvalidKeypointMap
from qpretarget.keypoints import KEYPOINT_INDEX, KEYPOINT_NAMES
from qpretarget.urdf import compile_urdf

_ROOT = shared_dir()
_SHARED = _ROOT.resolve() if _ROOT is not None else None  # absolute: tests change folder
_CONFIG_DIR = _SHARED / "peers" / "dex_retargeting_configs" if _SHARED else None
#: Every config of the shared folder, or one parameter that skips with the reason.
SHARED_CONFIGS = (
    [pytest.param(path, id=path.stem) for path in sorted(_CONFIG_DIR.glob("*.yml"))]
    if _CONFIG_DIR is not None and _CONFIG_DIR.is_dir() else
    [pytest.param(None, marks=pytest.mark.skip(reason=NO_SHARED), id="no-shared")])


def urdf_dir() -> Path:
    assert _SHARED is not None
    return _SHARED / "peers" / "dex_urdf" / "robots" / "hands"


#: A hand with a palm and two fingers: links palm -> {thumb_base -> thumb_tip,
#: index_base -> index_tip}, the palm under a forearm under "world" (as dex-urdf's Shadow).
URDF = """<robot name="two_fingers">
  <link name="world"/><link name="forearm"/><link name="palm"/>
  <link name="thumb_base"/><link name="thumb_tip"/><link name="index_base"/>
  <link name="index_tip"/>
  <joint name="fix" type="fixed"><parent link="world"/><child link="forearm"/></joint>
  <joint name="wrist" type="revolute"><parent link="forearm"/><child link="palm"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="t1" type="revolute"><parent link="palm"/><child link="thumb_base"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="t2" type="revolute"><parent link="thumb_base"/><child link="thumb_tip"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="i1" type="revolute"><parent link="palm"/><child link="index_base"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="i2" type="revolute"><parent link="index_base"/><child link="index_tip"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


def write_config(folder: Path, body: str, urdf_in: str = ".") -> Path:
    """``hand.urdf`` in ``folder/urdf_in`` and a config ``hand.yml`` in ``folder``."""
    (folder / urdf_in).mkdir(parents=True, exist_ok=True)
    (folder / urdf_in / "hand.urdf").write_text(URDF)
    path = folder / "hand.yml"
    path.write_text("retargeting:\n" + "".join(f"  {line}\n" for line in body.splitlines()))
    return path


POSITION = """type: position
urdf_path: hand.urdf
target_joint_names: [t1, t2, i1, i2]
target_link_names: [thumb_tip, index_tip, index_base]
target_link_human_indices: [4, 8, 6]
add_dummy_free_joint: True
low_pass_alpha: 1"""

VECTOR = """type: vector
urdf_path: hand.urdf
target_origin_link_names: [palm, palm]
target_task_link_names: [thumb_tip, index_tip]
scaling_factor: 1.3
target_link_human_indices: [[0, 0], [4, 8]]
low_pass_alpha: 0.2
ignore_mimic_joint: true"""

DEXPILOT = """type: DexPilot
urdf_path: hand.urdf
wrist_link_name: palm
finger_tip_link_names: [thumb_tip, index_tip]
scaling_factor: 1.1"""


# --- the configs of ../shared --------------------------------------------------------------


@pytest.mark.parametrize("path", SHARED_CONFIGS)
def test_each_shared_config_reads_and_its_map_names_bodies_of_the_compiled_urdf(
        path, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its MUJOCO_LOG.TXT (Shadow's .obj) here
    config = read_dex_retargeting_config(path, urdf_dir())
    assert config.kind == ("position" if path.name.startswith("offline") else "vector")
    assert config.urdf_path.is_file() and config.urdf_path.suffix == ".urdf"
    assert config.floating_base is (config.kind == "position")  # offline: dummy free joint
    assert config.low_pass_alpha == (1.0 if config.kind == "position" else 0.2)
    if config.kind == "vector":
        assert len(config.origin_links) == len(config.target_links)
        assert {index for _, index in config.origin_links} == {0}
        assert config.scaling_factor > 1.0
    else:
        assert config.origin_links == ()
    data = keypoint_map_data(config)
    assert set(data["keypoints"]) <= set(KEYPOINT_NAMES)
    assert list(data["keypoints"]) == sorted(data["keypoints"], key=KEYPOINT_INDEX.get)
    for link, index in (*config.origin_links, *config.target_links):
        assert data["keypoints"][KEYPOINT_NAMES[index]] == {"body": link,
                                                            "offset": [0.0, 0.0, 0.0]}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # Inspire's .glb visual meshes
        model = compile_urdf(config.urdf_path, floating_base=config.floating_base).model
    for name in [data["hand_frame"], *(spec["body"] for spec in data["keypoints"].values())]:
        assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name) > 0, name
    joints = {mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, i) for i in range(model.njnt)}
    assert set(config.joint_names or ()) <= joints


@pytest.mark.parametrize("name, hand_frame, keypoints", [
    ("teleop_allegro_hand_right.yml", "base_link",
     {"wrist": "wrist", "thumb_tip": "link_15.0_tip", "index_tip": "link_3.0_tip",
      "middle_tip": "link_7.0_tip", "ring_tip": "link_11.0_tip"}),
    ("offline_inspire_hand_right.yml", "hand_base_link",
     {"thumb_tip": "thumb_tip", "index_tip": "index_tip", "middle_tip": "middle_tip",
      "ring_tip": "ring_tip", "little_tip": "pinky_tip"}),
    # dex-urdf's Shadow hangs from a "world" link and a forearm: the palm is the frame.
    ("teleop_shadow_hand_right.yml", "palm", None),
])
def test_known_configs_give_the_expected_maps(name, hand_frame, keypoints):
    if _CONFIG_DIR is None:
        pytest.skip(NO_SHARED)
    data = keypoint_map_data(read_dex_retargeting_config(_CONFIG_DIR / name, urdf_dir()))
    assert data["hand_frame"] == hand_frame
    if keypoints is not None:
        assert {k: v["body"] for k, v in data["keypoints"].items()} == keypoints
    assert name in data["description"] and data["source"].endswith(name)


def test_a_shared_config_without_urdf_dir_says_to_pass_it():
    if _CONFIG_DIR is None:
        pytest.skip(NO_SHARED)
    with pytest.raises(InvalidKeypointMap, match="pass urdf_dir="):
        read_dex_retargeting_config(_CONFIG_DIR / "teleop_leap_hand_right.yml")


# --- configs written here ------------------------------------------------------------------


def test_a_position_config(tmp_path):
    config = read_dex_retargeting_config(write_config(tmp_path, POSITION))
    assert config == DexRetargetingConfig(
        "position", tmp_path / "hand.yml", (tmp_path / "hand.urdf").resolve(),
        (("thumb_tip", 4), ("index_tip", 8), ("index_base", 6)), (), ("t1", "t2", "i1", "i2"),
        True, 1.0, 1.0, False, None)
    assert config.settings["type"] == "position"
    data = keypoint_map_data(config)
    assert data["hand_frame"] == "palm"
    assert {k: v["body"] for k, v in data["keypoints"].items()} == {
        "thumb_tip": "thumb_tip", "index_pip": "index_base", "index_tip": "index_tip"}


def test_a_vector_config_maps_the_wrist_to_the_origin_link(tmp_path):
    config = read_dex_retargeting_config(write_config(tmp_path, VECTOR))
    assert config.kind == "vector"
    assert config.origin_links == (("palm", 0), ("palm", 0))
    assert config.target_links == (("thumb_tip", 4), ("index_tip", 8))
    assert (config.scaling_factor, config.low_pass_alpha, config.floating_base,
            config.ignore_mimic_joint, config.joint_names) == (1.3, 0.2, False, True, None)
    data = keypoint_map_data(config)
    assert data["keypoints"]["wrist"]["body"] == "palm" and data["hand_frame"] == "palm"
    assert list(data["keypoints"]) == ["wrist", "thumb_tip", "index_tip"]


def test_a_dexpilot_config_gets_dex_retargetings_pairs_and_indices(tmp_path):
    config = read_dex_retargeting_config(write_config(tmp_path, DEXPILOT))
    assert config.kind == "dexpilot" and config.wrist_link == "palm"
    # Two tips: the tip-to-tip vector (index -> thumb), then wrist -> each tip.
    assert config.origin_links == (("index_tip", 8), ("palm", 0), ("palm", 0))
    assert config.target_links == (("thumb_tip", 4), ("thumb_tip", 4), ("index_tip", 8))
    assert sorted(keypoint_map_data(config)["keypoints"]) == ["index_tip", "thumb_tip",
                                                              "wrist"]


def test_urdf_dir_and_absolute_urdf_paths(tmp_path):
    path = write_config(tmp_path, POSITION, urdf_in="robots")
    with pytest.raises(InvalidKeypointMap, match="pass urdf_dir"):
        read_dex_retargeting_config(path)
    assert read_dex_retargeting_config(path, tmp_path / "robots").urdf_path == (
        tmp_path / "robots" / "hand.urdf").resolve()
    absolute = POSITION.replace("urdf_path: hand.urdf",
                                f"urdf_path: {tmp_path / 'robots' / 'hand.urdf'}")
    path.write_text("retargeting:\n" + "".join(f"  {line}\n" for line in absolute.splitlines()))
    assert read_dex_retargeting_config(path).urdf_path.parent.name == "robots"


@pytest.mark.parametrize("body, match", [
    (POSITION.replace("type: position", "type: mano"), "type 'mano'; give one of"),
    (POSITION.replace("type: position\n", ""), "type None"),
    (POSITION.replace("[4, 8, 6]", "[4, 8]"), "1 x 3 MediaPipe keypoint indices"),
    (POSITION.replace("[4, 8, 6]", "[4, 8, 21]"), "indices \\(0-20\\)"),
    (POSITION.replace("[4, 8, 6]", "[4, 8, true]"), "keypoint indices"),
    (POSITION.replace("target_link_names: [thumb_tip, index_tip, index_base]\n", ""),
     "target_link_names must be a non-empty list"),
    (POSITION.replace("urdf_path: hand.urdf\n", ""), "urdf_path"),
    (POSITION.replace("add_dummy_free_joint: True", "add_dummy_free_joint: 2"),
     "add_dummy_free_joint must be true or false"),
    (POSITION.replace("low_pass_alpha: 1", "low_pass_alpha: fast"), "low_pass_alpha must be"),
    (POSITION.replace("[t1, t2, i1, i2]", "t1"), "target_joint_names must be a list"),
    (VECTOR.replace("[[0, 0], [4, 8]]", "[4, 8]"), "2 x 2 MediaPipe"),
    (VECTOR.replace("[palm, palm]", "[palm]"), "1 links and target_task_link_names 2"),
    (DEXPILOT.replace("wrist_link_name: palm\n", ""), "wrist_link_name"),
    (DEXPILOT.replace("[thumb_tip, index_tip]", "[thumb_tip]"), "2 to 5 tips"),
])
def test_malformed_configs_say_what_to_fix(tmp_path, body, match):
    with pytest.raises(InvalidKeypointMap, match=match):
        read_dex_retargeting_config(write_config(tmp_path, body))


def test_files_that_are_no_config(tmp_path):
    with pytest.raises(InvalidKeypointMap, match="No such file"):
        read_dex_retargeting_config(tmp_path / "none.yml")
    (tmp_path / "list.yml").write_text("- 1\n- 2\n")
    with pytest.raises(InvalidKeypointMap, match="top-level 'retargeting:'"):
        read_dex_retargeting_config(tmp_path / "list.yml")
    (tmp_path / "bad.yml").write_text("retargeting: [unclosed\n")
    with pytest.raises(InvalidKeypointMap, match="not readable YAML"):
        read_dex_retargeting_config(tmp_path / "bad.yml")


def test_maps_refuse_unknown_links_and_a_keypoint_on_two_links(tmp_path):
    config = read_dex_retargeting_config(write_config(
        tmp_path, POSITION.replace("index_base]", "little_tip]")))
    with pytest.raises(InvalidKeypointMap, match="'little_tip'.*The model has: forearm") as caught:
        keypoint_map_data(config)
    assert caught.value.missing == "little_tip"
    config = read_dex_retargeting_config(write_config(
        tmp_path, VECTOR.replace("[[0, 0], [4, 8]]", "[[0, 0], [4, 4]]")))
    with pytest.raises(InvalidKeypointMap, match="keypoint 4 \\(thumb_tip\\) on two links"):
        keypoint_map_data(config)
