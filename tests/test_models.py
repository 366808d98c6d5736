"""Built-in and external models, keypoint maps and their error messages."""

from __future__ import annotations

import json

import mujoco
import numpy as np
import pytest

from qpretarget.exceptions import InvalidKeypointMap, ModelFileNotFound, ModelNotFound
from qpretarget.keypoints import FINGER_CHAINS, KEYPOINT_NAMES
from qpretarget.models import KeypointMap, load_model

TWO_LINK_FINGER = """
<mujoco>
  <worldbody>
    <body name="palm">
      <joint name="wrist" type="hinge" axis="1 0 0" range="-1 1"/>
      <geom type="box" size="0.04 0.01 0.05"/>
      <body name="proximal" pos="0 0 0.05">
        <joint name="j1" type="hinge" axis="1 0 0" range="0 1.5"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.04" size="0.008"/>
        <body name="distal" pos="0 0 0.04">
          <joint name="j2" type="hinge" axis="1 0 0" range="0 1.5"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.03" size="0.008"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


@pytest.mark.parametrize("name, nq, arm", [("shadow_hand", 24, 2), ("shadow_ur10", 30, 8)])
def test_builtin_models_load_with_their_site_maps(name, nq, arm):
    robot = load_model(name)
    assert robot.nq == nq
    assert robot.hand_body == "palm"
    assert len(robot.arm_qpos) == arm
    assert [site.site for site in robot.sites] == list(KEYPOINT_NAMES)
    sizes = {finger: len(joints) for finger, joints in robot.finger_qpos.items()}
    assert sizes == {"thumb": 5, "index": 4, "middle": 4, "ring": 4, "little": 5}
    q = robot.initial_q()
    assert np.all(q > robot.lower) and np.all(q < robot.upper)


def test_unknown_model_names_the_builtins():
    with pytest.raises(ModelNotFound, match="shadow_hand"):
        load_model("no_such_hand")


def test_model_that_does_not_compile_is_a_clear_error(tmp_path):
    path = tmp_path / "broken.xml"
    path.write_text("<mujoco><worldbody><body><geom type='nonsense'/></body></worldbody></mujoco>")
    with pytest.raises(ModelNotFound, match="could not compile"):
        load_model(path)


def _finger_map(overrides=None):
    """A complete map for TWO_LINK_FINGER: every finger chain on the same two links."""
    entries = {}
    for name in KEYPOINT_NAMES:
        entries[name] = {"body": "palm", "offset": [0, 0, 0]}
    for chain in FINGER_CHAINS.values():
        entries[KEYPOINT_NAMES[chain[1]]] = {"body": "proximal", "offset": [0, 0, 0]}
        entries[KEYPOINT_NAMES[chain[2]]] = {"body": "distal", "offset": [0, 0, 0]}
        entries[KEYPOINT_NAMES[chain[3]]] = {"body": "distal", "offset": [0, 0, 0.03]}
    entries.update(overrides or {})
    return {"hand_frame": "palm", "keypoints": entries}


def test_external_model_with_a_body_offset_map(tmp_path):
    path = tmp_path / "finger.xml"
    path.write_text(TWO_LINK_FINGER)
    robot = load_model(path, keypoint_map=_finger_map())
    assert [robot.joint_names[i] for i in robot.finger_qpos["index"]] == ["j1", "j2"]
    assert [robot.joint_names[i] for i in robot.arm_qpos] == ["wrist"]
    tip = robot.hand_frame_keypoints(np.zeros(3))[8]
    np.testing.assert_allclose(tip, [0, 0, 0.12], atol=1e-12)


def test_missing_body_is_named_with_what_exists(tmp_path):
    path = tmp_path / "finger.xml"
    path.write_text(TWO_LINK_FINGER)
    bad = _finger_map({"index_tip": {"body": "fingertip", "offset": [0, 0, 0]}})
    with pytest.raises(InvalidKeypointMap) as error:
        load_model(path, keypoint_map=bad)
    message = str(error.value)
    assert "'fingertip'" in message and "distal" in message and "proximal" in message


def test_missing_site_is_named_with_what_exists(tmp_path):
    path = tmp_path / "finger.xml"
    path.write_text(TWO_LINK_FINGER.replace(
        '<geom type="capsule" fromto="0 0 0 0 0 0.03" size="0.008"/>',
        '<geom type="capsule" fromto="0 0 0 0 0 0.03" size="0.008"/>'
        '<site name="real_tip" pos="0 0 0.03"/>'))
    bad = _finger_map({"index_tip": {"site": "tip_site"}})
    with pytest.raises(InvalidKeypointMap, match=r"'tip_site'.*real_tip"):
        load_model(path, keypoint_map=bad)


def test_a_map_may_leave_keypoints_out_but_must_map_a_fingertip():
    data = _finger_map()
    del data["keypoints"]["little_tip"]
    assert "little_tip" not in KeypointMap.from_dict(data).mapped
    no_tips = {"keypoints": {name: spec for name, spec in _finger_map()["keypoints"].items()
                             if not name.endswith("_tip")}}
    with pytest.raises(InvalidKeypointMap, match="maps no fingertip"):
        KeypointMap.from_dict(no_tips)


def test_map_with_unknown_keypoint_lists_valid_ones():
    data = _finger_map({"pinky_tip": {"body": "distal"}})
    with pytest.raises(InvalidKeypointMap, match="Valid keypoints"):
        KeypointMap.from_dict(data)


def test_map_from_json_file_and_by_index(tmp_path):
    data = _finger_map()
    data["keypoints"] = {str(i): data["keypoints"][n] for i, n in enumerate(KEYPOINT_NAMES)}
    path = tmp_path / "map.json"
    path.write_text(json.dumps(data))
    assert KeypointMap.load(path).entries["index_tip"]["offset"] == [0, 0, 0.03]


def test_model_without_sites_or_map_asks_for_a_map(tmp_path):
    path = tmp_path / "finger.xml"
    path.write_text(TWO_LINK_FINGER)
    with pytest.raises(InvalidKeypointMap, match="keypoint_map="):
        load_model(path)


def test_menagerie_shadow_hand_map(menagerie_shadow_path):
    robot = load_model(menagerie_shadow_path)
    assert robot.hand_body == "rh_palm"
    points = robot.hand_frame_keypoints(robot.straight_q())
    lengths = {f: np.linalg.norm(np.diff(points[list(c)], axis=0), axis=1)
               for f, c in FINGER_CHAINS.items()}
    np.testing.assert_allclose(lengths["index"], [0.045, 0.025, 0.026], atol=1e-9)
    np.testing.assert_allclose(lengths["thumb"], [0.038, 0.032, 0.0275], atol=1e-9)


def test_to_xml_round_trips(tmp_path):
    import mujoco

    robot = load_model("shadow_hand")
    path = tmp_path / "saved.xml"
    path.write_text(robot.to_xml())
    assert mujoco.MjModel.from_xml_path(str(path)).nq == robot.nq


def test_to_xml_survives_another_model_loaded_since():
    """MuJoCo keeps only the last XML it loaded; a results file of an earlier model must
    still get that model's MJCF."""
    hand = load_model("shadow_hand")
    arm = load_model("shadow_ur10")
    hand_xml, arm_xml = hand.to_xml(), arm.to_xml()
    assert mujoco.MjModel.from_xml_string(hand_xml).nq == hand.nq
    assert mujoco.MjModel.from_xml_string(arm_xml).nq == arm.nq


# --- the MJCF written into results files (model_xml) ---------------------------------------

#: A finger whose ranges are in degrees (none of them a six-digit number of radians) and
#: whose palm is a mesh in a subfolder, as the Menagerie hand's are.
MESH_FINGER = TWO_LINK_FINGER.replace(
    "<mujoco>", '<mujoco>\n  <compiler angle="degree" meshdir="meshes"/>\n'
    '  <asset><mesh name="palm_mesh" file="palm.obj" scale="0.01 0.01 0.01"/></asset>'
).replace('range="-1 1"', 'range="-33.3 47.7"').replace(
    'range="0 1.5"', 'range="0.1 86.3"').replace(
    '<geom type="box" size="0.04 0.01 0.05"/>',
    '<geom type="box" size="0.04 0.01 0.05"/><geom type="mesh" mesh="palm_mesh" mass="0.01"/>')
TETRAHEDRON_OBJ = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"


def _compile_as_a_checker_does(xml: str, assets: dict[str, bytes] | None = None):
    """What someone without this library does with a results file's MJCF."""
    return mujoco.MjModel.from_xml_string(xml, assets=assets or {})


@pytest.mark.parametrize("name", ["shadow_hand", "shadow_ur10"])
def test_model_xml_compiles_to_the_exact_joint_ranges(name):
    """The saved MJCF must give the very limits the run used, not six-digit roundings
    (up to 4.7e-6 rad off, which made a checker count steps at a limit as violations)."""
    robot = load_model(name)
    compiled = _compile_as_a_checker_does(robot.to_xml(), robot.xml_assets())
    worst = float(np.abs(compiled.jnt_range - robot.model.jnt_range).max())
    print(f"{name}: largest |jnt_range(model_xml) - jnt_range| = {worst:.3g}")
    np.testing.assert_array_equal(compiled.jnt_range, robot.model.jnt_range)
    np.testing.assert_array_equal(compiled.jnt_limited, robot.model.jnt_limited)
    assert robot.xml_assets() == {}, "the built-in models use no files"


def test_model_xml_of_a_mesh_model_loads_anywhere_with_its_assets(tmp_path, monkeypatch):
    """A mesh model's MJCF compiles away from its folder with the asset files stored
    beside it, keeps the exact ranges, and names no path of this machine."""
    folder = tmp_path / "robot"
    (folder / "meshes").mkdir(parents=True)
    (folder / "meshes" / "palm.obj").write_text(TETRAHEDRON_OBJ)
    (folder / "finger.xml").write_text(MESH_FINGER)
    robot = load_model(folder / "finger.xml", keypoint_map=_finger_map())
    xml, assets = robot.to_xml(), robot.xml_assets()
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    compiled = _compile_as_a_checker_does(xml, assets)
    np.testing.assert_array_equal(compiled.jnt_range, robot.model.jnt_range)
    assert compiled.nmesh == 1
    np.testing.assert_array_equal(compiled.mesh_vert, robot.model.mesh_vert)
    assert assets == {"palm.obj": TETRAHEDRON_OBJ.encode()}
    assert str(tmp_path) not in xml and "meshdir" not in xml


def test_model_xml_of_the_menagerie_hand_loads_anywhere(menagerie_shadow_path, tmp_path,
                                                        monkeypatch):
    robot = load_model(menagerie_shadow_path)
    xml, assets = robot.to_xml(), robot.xml_assets()
    monkeypatch.chdir(tmp_path)
    compiled = _compile_as_a_checker_does(xml, assets)
    np.testing.assert_array_equal(compiled.jnt_range, robot.model.jnt_range)
    assert compiled.nmesh == robot.model.nmesh > 0
    assert str(menagerie_shadow_path.resolve().parent) not in xml


def test_a_missing_model_file_is_called_missing():
    with pytest.raises(ModelFileNotFound) as error:
        load_model("/no/such/model.xml")
    message = str(error.value)
    print(message)
    assert "/no/such/model.xml" in message and "no such file" in message.lower()
    assert "Unknown model" not in message
    assert isinstance(error.value, FileNotFoundError) and isinstance(error.value, ModelNotFound)


def test_a_broken_model_file_shows_mujocos_message_as_text(tmp_path):
    path = tmp_path / "broken.xml"
    path.write_text("<mujoco><worldbody><body></worldbody></mujoco>")
    with pytest.raises(ModelNotFound) as error:
        load_model(path)
    message = str(error.value)
    print(message)
    assert "\\n" not in message and "XML_ERROR_MISMATCHED_ELEMENT" in message
    assert "Unknown model" not in message and str(path) in message
