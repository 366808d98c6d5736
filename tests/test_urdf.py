"""qpretarget.urdf: real URDFs compile, and their MJCF text gives the same model anywhere.

A tiny URDF written here covers each thing real files need (meshes in a sibling folder,
two meshes with one base name, an inertia that needs balancing, a mimic joint, an
undecodable mesh, ``package://``); the four dex-urdf hands of ``../shared`` are compiled
where that folder exists.
"""

from __future__ import annotations

import re
import time
import warnings
from pathlib import Path
from xml.etree import ElementTree

import mujoco
import numpy as np
import pytest
from conftest import shared_file

from qpretarget.exceptions import ModelFileWarning, ModelNotFound
from qpretarget.urdf import (
    _URDF_COMPILER,
    FLOATING_BASE_JOINTS,
    CompiledModel,
    MimicJoint,
    _set_mimic_equalities,
    add_floating_base,
    compile_urdf,
    compile_urdf_string,
    mimic_joints,
    urdf_links,
)

#: A tetrahedron with its vertices scaled by ``{s}``: two files with one base name and
#: different sizes tell whether the compiled model mixed them up.
OBJ = "v 0 0 0\nv {s} 0 0\nv 0 {s} 0\nv 0 0 {s}\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"

#: Links base -> proximal (revolute j1) -> distal (j2, mimic of j1). The proximal inertia
#: breaks A + B >= C (1 + 1 < 5), which MuJoCo refuses without balanceinertia.
URDF = """<?xml version="1.0"?>
<robot name="finger">
  <link name="base">
    <inertial><mass value="0.2"/>
      <inertia ixx="1e-5" iyy="1e-5" izz="1e-5" ixy="0" ixz="0" iyz="0"/></inertial>
    <visual><geometry><mesh filename="{visual}"/></geometry></visual>
    <collision><geometry><mesh filename="{collision}"/></geometry></collision>
  </link>
  <link name="proximal">
    <inertial><mass value="0.02"/>
      <inertia ixx="1e-6" iyy="1e-6" izz="5e-6" ixy="0" ixz="0" iyz="0"/></inertial>
    <collision><geometry><box size="0.01 0.01 0.04"/></geometry></collision>
    {extra}
  </link>
  <link name="distal">
    <inertial><mass value="0.01"/>
      <inertia ixx="1e-7" iyy="1e-7" izz="1e-7" ixy="0" ixz="0" iyz="0"/></inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="proximal"/>
    <origin xyz="0.0123456789 0 0.05" rpy="0.1234567891 0.2 -0.3"/>
    <axis xyz="0 1 0"/><limit lower="-0.2617993878" upper="1.5707963268" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="proximal"/><child link="distal"/>
    <origin xyz="0 0 0.04"/>
    <axis xyz="0 1 0"/><limit lower="0" upper="1.2" effort="1" velocity="1"/>
    <mimic joint="j1" multiplier="0.75" offset="0.1"/>
  </joint>
</robot>
"""


def write_robot(tmp_path: Path, visual: str = "../meshes/visual/palm.obj",
                collision: str = "../meshes/collision/palm.obj", extra: str = "",
                folder: str = "robot") -> Path:
    """The tiny URDF in ``tmp_path/folder`` with its meshes in the sibling ``meshes``."""
    for sub, size in (("visual", 0.03), ("collision", 0.05)):
        (tmp_path / "meshes" / sub).mkdir(parents=True, exist_ok=True)
        (tmp_path / "meshes" / sub / "palm.obj").write_text(OBJ.format(s=size))
    path = tmp_path / folder / "finger.urdf"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(URDF.format(visual=visual, collision=collision, extra=extra))
    return path


def direct_compile(path: Path, drop_visuals: bool = False) -> mujoco.MjModel:
    """MuJoCo's own URDF import of ``path`` with our compiler settings and absolute mesh
    names: the reference the MJCF text must reproduce."""
    text = path.read_text()
    if drop_visuals:
        text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    settings = " ".join(f'{key}="{value}"' for key, value in _URDF_COMPILER.items())
    text = re.sub(r"(<robot[^>]*>)", rf"\1<mujoco><compiler {settings}/></mujoco>", text,
                  count=1)
    text = re.sub(r'filename="(?!/)([^"]*)"',
                  lambda m: f'filename="{(path.parent / m.group(1)).resolve()}"', text)
    return mujoco.MjModel.from_xml_string(text)


def names(model: mujoco.MjModel, kind: mujoco.mjtObj, count: int) -> list[str]:
    return [mujoco.mj_id2name(model, kind, i) for i in range(count)]


def assert_same_kinematics(a: mujoco.MjModel, b: mujoco.MjModel, seed: int = 0) -> None:
    """Same joints, ranges and bodies, and bit-equal body poses at a few configurations."""
    assert a.nq == b.nq and a.nbody == b.nbody and a.neq == b.neq
    assert names(a, mujoco.mjtObj.mjOBJ_JOINT, a.njnt) == names(b, mujoco.mjtObj.mjOBJ_JOINT,
                                                                  b.njnt)
    assert names(a, mujoco.mjtObj.mjOBJ_BODY, a.nbody) == names(b, mujoco.mjtObj.mjOBJ_BODY,
                                                                  b.nbody)
    np.testing.assert_array_equal(a.jnt_limited, b.jnt_limited)
    np.testing.assert_array_equal(a.jnt_range, b.jnt_range)
    np.testing.assert_array_equal(a.eq_data, b.eq_data)
    data_a, data_b = mujoco.MjData(a), mujoco.MjData(b)
    rng = np.random.default_rng(seed)
    for _ in range(4):
        data_a.qpos[:] = data_b.qpos[:] = rng.uniform(-1.0, 1.0, a.nq)
        mujoco.mj_kinematics(a, data_a)
        mujoco.mj_kinematics(b, data_b)
        np.testing.assert_array_equal(data_a.xpos, data_b.xpos)
        np.testing.assert_array_equal(data_a.xquat, data_b.xquat)


# --- the tiny URDF -------------------------------------------------------------------------


def test_the_tiny_urdf_compiles_and_its_mjcf_gives_the_same_model_with_plain_mujoco(tmp_path):
    path = write_robot(tmp_path)
    compiled = compile_urdf(path)
    assert isinstance(compiled, CompiledModel)
    assert compiled.source == path and compiled.root_body == "base"
    assert names(compiled.model, mujoco.mjtObj.mjOBJ_JOINT, 2) == ["j1", "j2"]
    again = mujoco.MjModel.from_xml_string(compiled.mjcf, compiled.assets)
    assert_same_kinematics(again, compiled.model)
    # ... and the same as MuJoCo's own import of the file, to the last bit (not six digits).
    assert_same_kinematics(direct_compile(path), compiled.model)
    np.testing.assert_array_equal(compiled.model.jnt_range[0], [-0.2617993878, 1.5707963268])
    assert str(tmp_path) not in compiled.mjcf, "no path of this machine in the text"


def test_the_text_compiles_in_another_folder(tmp_path, monkeypatch):
    compiled = compile_urdf(write_robot(tmp_path / "a"))
    elsewhere = tmp_path / "b"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert mujoco.MjModel.from_xml_string(compiled.mjcf, dict(compiled.assets)).nq == 2


def test_two_meshes_with_one_base_name_stay_two_files(tmp_path):
    compiled = compile_urdf(write_robot(tmp_path))
    assert sorted(compiled.assets) == ["collision_palm.obj", "palm.obj"]
    model = compiled.model
    sizes = sorted(float(np.ptp(model.mesh_vert[model.mesh_vertadr[i]:
                                                model.mesh_vertadr[i] + model.mesh_vertnum[i]]))
                   for i in range(model.nmesh))
    # MuJoCo moves each mesh to its principal frame; the sizes keep their ratio, 3 : 5.
    np.testing.assert_allclose(sizes[0] / sizes[1], 0.03 / 0.05)


def test_the_unbalanced_inertia_needs_balancing_and_gets_it(tmp_path):
    path = write_robot(tmp_path)
    text = path.read_text()
    plain = re.sub(r'filename="([^"]*)"',
                   lambda m: f'filename="{(path.parent / m.group(1)).resolve()}"', text)
    with pytest.raises(ValueError, match="balanceinertia"):
        mujoco.MjModel.from_xml_string(plain)
    inertia = compile_urdf(path).model.body_inertia[2]  # proximal
    assert min(inertia[0] + inertia[1] - inertia[2], inertia[1] + inertia[2] - inertia[0],
               inertia[0] + inertia[2] - inertia[1]) >= 0.0


def test_visual_geoms_are_kept_and_every_link_is_a_body(tmp_path):
    model = compile_urdf(write_robot(tmp_path)).model
    assert names(model, mujoco.mjtObj.mjOBJ_BODY, model.nbody) == [
        "world", "base", "proximal", "distal"]
    visual = [i for i in range(model.ngeom)
              if model.geom_contype[i] == 0 and model.geom_conaffinity[i] == 0]
    assert len(visual) == 1 and model.geom_type[visual[0]] == mujoco.mjtGeom.mjGEOM_MESH


def test_the_mimic_joint_is_one_joint_equality_and_keeps_its_own_column(tmp_path):
    path = write_robot(tmp_path)
    model = compile_urdf(path).model
    assert mimic_joints(path) == [MimicJoint("j2", "j1", 0.75, 0.1)]
    assert model.nq == 2 and model.neq == 1
    assert model.eq_type[0] == mujoco.mjtEq.mjEQ_JOINT
    assert (model.eq_obj1id[0], model.eq_obj2id[0]) == (1, 0)  # j2 = 0.1 + 0.75 j1
    np.testing.assert_array_equal(model.eq_data[0, :5], [0.1, 0.75, 0.0, 0.0, 0.0])


def test_a_missing_mimic_equality_is_added_to_the_mjcf(tmp_path):
    """Where MuJoCo's importer leaves mimic joints out, the equality is written."""
    compiled = compile_urdf(write_robot(tmp_path))
    root = ElementTree.fromstring(compiled.mjcf)
    root.remove(root.find("equality"))
    assert mujoco.MjModel.from_xml_string(ElementTree.tostring(root, encoding="unicode"),
                                          compiled.assets).neq == 0
    _set_mimic_equalities(root, [MimicJoint("j2", "j1", 0.75, 0.1)])
    model = mujoco.MjModel.from_xml_string(ElementTree.tostring(root, encoding="unicode"),
                                           compiled.assets)
    assert model.neq == 1
    np.testing.assert_array_equal(model.eq_data[0, :2], [0.1, 0.75])


def test_a_floating_base_adds_six_scalar_joints_at_the_front(tmp_path):
    path = write_robot(tmp_path)
    fixed, floating = compile_urdf(path).model, compile_urdf(path, floating_base=True).model
    assert floating.nq == fixed.nq + 6 and floating.nv == floating.nq
    assert names(floating, mujoco.mjtObj.mjOBJ_JOINT, floating.njnt) == [
        *FLOATING_BASE_JOINTS, "j1", "j2"]
    assert list(floating.jnt_type[:6]) == [mujoco.mjtJoint.mjJNT_SLIDE] * 3 + [
        mujoco.mjtJoint.mjJNT_HINGE] * 3
    assert not floating.jnt_limited[:6].any()
    assert set(floating.jnt_bodyid[:6]) == {1}  # on the root body, "base"
    again = mujoco.MjModel.from_xml_string(compile_urdf(path, floating_base=True).mjcf,
                                           compile_urdf(path).assets)
    assert_same_kinematics(again, floating)
    data = mujoco.MjData(floating)
    data.qpos[:6] = [0.1, -0.2, 0.3, 0.0, 0.0, np.pi / 2]
    mujoco.mj_kinematics(floating, data)
    np.testing.assert_allclose(data.xpos[1], [0.1, -0.2, 0.3], atol=1e-15)
    # Base at zero: the fingers are where the fixed model has them.
    data_fixed = mujoco.MjData(fixed)
    data.qpos[:] = 0.0
    data.qpos[6:] = data_fixed.qpos[:] = [0.4, 0.4]
    mujoco.mj_kinematics(floating, data)
    mujoco.mj_kinematics(fixed, data_fixed)
    np.testing.assert_allclose(data.xpos, data_fixed.xpos, atol=1e-15)


def test_the_base_rotations_compose_about_x_then_y_then_z():
    text = add_floating_base("<mujoco><worldbody><body name='b'><geom size='0.1'/></body>"
                             "</worldbody></mujoco>")
    model = mujoco.MjModel.from_xml_string(text)
    data = mujoco.MjData(model)
    angles = np.array([0.3, -0.5, 0.7])
    data.qpos[3:] = angles
    mujoco.mj_kinematics(model, data)

    (cx, cy, cz), (sx, sy, sz) = np.cos(angles), np.sin(angles)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    expected = rx @ ry @ rz  # intrinsic: about x, then the turned y, then the turned z
    np.testing.assert_allclose(data.xmat[1].reshape(3, 3), expected, atol=1e-12)


def test_add_floating_base_pads_keyframes_and_refuses_what_it_cannot_do():
    text = add_floating_base(
        "<mujoco><worldbody><body name='b'><geom size='0.1'/><body name='c'>"
        "<joint name='h' range='-1 1'/><geom size='0.1'/></body></body></worldbody>"
        "<keyframe><key name='home' qpos='0.5'/></keyframe></mujoco>")
    model = mujoco.MjModel.from_xml_string(text)
    np.testing.assert_array_equal(model.key_qpos[0], [0, 0, 0, 0, 0, 0, 0.5])
    two_roots = ("<mujoco><worldbody><body name='a'/><body name='b'/></worldbody></mujoco>")
    with pytest.raises(ModelNotFound, match="one root body.*'a', 'b'"):
        add_floating_base(two_roots)
    with pytest.raises(ModelNotFound, match="already has joint.*base_x"):
        add_floating_base("<mujoco><worldbody><body><joint name='base_x'/><geom size='1'/>"
                          "</body></worldbody></mujoco>")
    for joint in ("<freejoint/>", "<joint name='wrist'/>"):
        with pytest.raises(ModelNotFound, match="joints of its own"):
            add_floating_base(f"<mujoco><worldbody><body>{joint}<geom size='1'/></body>"
                              "</worldbody></mujoco>")
    with pytest.raises(ModelNotFound, match="not <mujoco>"):
        add_floating_base("<robot name='r'/>")


def test_a_missing_mesh_names_the_file_and_where_it_was_looked_for(tmp_path):
    path = write_robot(tmp_path, collision="../meshes/collision/gone.stl")
    with pytest.raises(ModelNotFound) as caught:
        compile_urdf(path)
    message = str(caught.value)
    assert "../meshes/collision/gone.stl" in message and "'base'" in message
    assert str(path.parent / "../meshes/collision/gone.stl") in message


def test_a_missing_urdf_and_a_file_that_is_no_urdf_say_so(tmp_path):
    with pytest.raises(ModelNotFound, match="No such file"):
        compile_urdf(tmp_path / "none.urdf")
    (tmp_path / "model.urdf").write_text("<mujoco/>")
    with pytest.raises(ModelNotFound, match="not <robot>"):
        compile_urdf(tmp_path / "model.urdf")
    (tmp_path / "broken.urdf").write_text("<robot name='r'><link name='a'>")
    with pytest.raises(ModelNotFound, match="not valid XML"):
        compile_urdf(tmp_path / "broken.urdf")


def test_package_uris_resolve_upward(tmp_path):
    # tmp/my_hand/urdf/finger.urdf naming package://my_hand/meshes/...; meshes in tmp/my_hand.
    package = tmp_path / "my_hand"
    path = write_robot(package, visual="package://my_hand/meshes/visual/palm.obj",
                       collision="package://my_hand/meshes/collision/palm.obj", folder="urdf")
    assert compile_urdf(path).model.nmesh == 2
    path.write_text(path.read_text().replace("package://my_hand/meshes/visual",
                                             "package://other_pkg/meshes/visual"))
    with pytest.raises(ModelNotFound, match="no folder named 'other_pkg'"):
        compile_urdf(path)


def test_an_undecodable_mesh_is_left_out_with_one_warning_and_the_collision_kept(tmp_path):
    extra = ("<visual><geometry><mesh filename='../meshes/visual/proximal.glb'/></geometry>"
             "</visual><visual><geometry><mesh filename='../meshes/visual/proximal.dae'/>"
             "</geometry></visual>")
    path = write_robot(tmp_path, extra=extra)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        compiled = compile_urdf(path)
    ours = [w for w in caught if issubclass(w.category, ModelFileWarning)]
    assert len(ours) == 1 and ours[0].filename == __file__  # points at the caller
    assert "proximal.glb" in str(ours[0].message) and "proximal.dae" in str(ours[0].message)
    assert compiled.skipped_meshes == ("../meshes/visual/proximal.glb",
                                       "../meshes/visual/proximal.dae")
    proximal = mujoco.mj_name2id(compiled.model, mujoco.mjtObj.mjOBJ_BODY, "proximal")
    assert compiled.model.body_geomnum[proximal] == 1  # the box collision geom


def test_a_moving_link_without_inertia_compiles(tmp_path):
    path = write_robot(tmp_path)
    text, count = re.subn(r'(<link name="distal">)\s*<inertial>.*?</inertial>', r"\1",
                          path.read_text(), flags=re.S)
    assert count == 1
    path.write_text(text)
    assert compile_urdf(path).model.nq == 2


def test_a_root_link_named_world_is_the_world_and_its_child_the_root_body():
    compiled = compile_urdf_string('<robot name="r"><link name="world"/><link name="hand"/>'
                                   '<joint name="fix" type="fixed"><parent link="world"/>'
                                   '<child link="hand"/></joint></robot>',
                                   floating_base=True)
    assert compiled.root_body == "hand" and compiled.model.nq == 6


def test_urdf_links_lists_parents(tmp_path):
    assert urdf_links(write_robot(tmp_path)) == {
        "base": None, "proximal": "base", "distal": "proximal"}


# --- the dex-urdf hands of ../shared ------------------------------------------------------

#: (hand, nq, joint equalities): Inspire's six mimic joints; Shadow as dex-urdf ships it
#: (24 joints, its J1/J2 not coupled).
DEX_HANDS = [("allegro_hand", 16, 0), ("leap_hand", 16, 0), ("inspire_hand", 12, 6),
             ("shadow_hand", 24, 0)]


@pytest.mark.parametrize("hand, nq, neq", DEX_HANDS)
def test_each_dex_urdf_hand_compiles_quickly_and_round_trips(hand, nq, neq, tmp_path,
                                                            monkeypatch):
    path = shared_file("peers", "dex_urdf", "robots", "hands", hand,
                       f"{hand}_right.urdf").resolve()
    monkeypatch.chdir(tmp_path)  # MuJoCo writes its MUJOCO_LOG.TXT (Shadow's .obj) here
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        start = time.perf_counter()
        compiled = compile_urdf(path)
        elapsed = time.perf_counter() - start
    # About 0.1-0.3 s each when warm here (0.7 s for LEAP's first, cold, load); the bound
    # leaves room for a loaded machine.
    assert elapsed < 5.0, f"{hand} took {elapsed:.2f} s"
    model = compiled.model
    assert (model.nq, model.neq) == (nq, neq)
    assert all(int(t) == mujoco.mjtEq.mjEQ_JOINT for t in model.eq_type)
    ours = [w for w in caught if issubclass(w.category, ModelFileWarning)]
    assert len(ours) == (1 if hand == "inspire_hand" else 0)
    assert all(name.endswith(".glb") for name in compiled.skipped_meshes)
    assert_same_kinematics(mujoco.MjModel.from_xml_string(compiled.mjcf, compiled.assets),
                           model)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert_same_kinematics(direct_compile(path, drop_visuals=hand == "inspire_hand"),
                               model)
        floating = compile_urdf(path, floating_base=True).model
    assert floating.nq == nq + 6 and floating.neq == neq
