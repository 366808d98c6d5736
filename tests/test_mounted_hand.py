"""A hand without an arm in physics: on a six-dof mount driven by position actuators
(qpretarget.sim.mount), grasping with the same demonstrations and assist; the planner's palm
frame found from any hand's keypoint map (qpretarget.sim.demonstrations.planner_frame)."""

from __future__ import annotations

import dataclasses
import json

import mujoco
import numpy as np
import pytest
from conftest import shared_file

from qpretarget.exceptions import InvalidParameter
from qpretarget.models import load_model
from qpretarget.sim import GraspPlan, Scene, Simulation
from qpretarget.sim.demonstrations import planner_frame
from qpretarget.sim.mount import MOUNT_HOME, MOUNT_JOINTS, home_rotation, mounted_hand_scene
from qpretarget.sim.trial import TrialSpec, run_grasp_trial


@pytest.fixture(scope="module")
def mounted(tmp_path_factory):
    """The built-in Shadow Hand on the mount, before the shipped table."""
    hand = load_model("shadow_hand")
    path = mounted_hand_scene(hand, tmp_path_factory.mktemp("mounted"))
    return Scene(path, keypoint_map=hand.keypoint_map)


def test_the_mount_is_six_actuated_joints_in_front_of_the_hands_own(mounted) -> None:
    robot = mounted.robot_model()
    # The hand starts where it starts unmounted (its keyframe moved past the mount's joints).
    np.testing.assert_array_equal(robot.initial_q()[6:], load_model("shadow_hand").initial_q())
    assert tuple(robot.joint_names[:6]) == MOUNT_JOINTS
    assert robot.has_arm and not robot.floating_base
    assert sorted(mounted.objects) == ["ball", "can", "wood_block"]
    trial = mounted.trial_model("ball")
    model = trial.model
    # Each mount joint has a position servo; no weld, no mocap body.
    assert set(trial.actuator_joint[:6]) == set(range(6))
    assert model.neq == 0 and model.nmocap == 0
    # At zero mount joints the palm is at the home point, palm down, fingers along +x.
    position, rotation = robot.home_hand_pose()
    # (to 1e-6: the model's MJCF text holds its own poses to 8 or 9 digits)
    np.testing.assert_allclose(position, MOUNT_HOME, atol=1e-6)
    np.testing.assert_allclose(rotation, home_rotation(robot), atol=1e-6)
    # The hand and the mount are gravity-compensated.
    hand_bodies = [b for b in range(model.nbody) if model.body_rootid[b] == model.body(
        "mount").id]
    assert all(model.body_gravcomp[b] == 1.0 for b in hand_bodies)
    # The trial model compiles with plain MuJoCo from its own MJCF (no meshes here).
    assert mujoco.MjModel.from_xml_string(trial.xml).nu == model.nu


def test_the_mount_moves_the_palm_by_forces_and_holds_it(mounted) -> None:
    trial = mounted.trial_model("ball")
    simulation = Simulation(trial)
    robot = mounted.robot_model()
    q = robot.initial_q()
    simulation.reset(q)
    data = simulation.data
    palm = trial.model.body(robot.hand_body).id
    start = data.xpos[palm].copy()
    target = q.copy()
    target[:3] += [0.05, -0.03, 0.04]  # 5 cm forward, 3 cm right, 4 cm up
    simulation.command(target)
    simulation.step(5)  # 10 ms: the servo has only begun
    early = data.xpos[palm] - start
    assert 0.0 < np.linalg.norm(early) < 0.02
    simulation.step(500)  # 1 s
    np.testing.assert_allclose(data.xpos[palm] - start, [0.05, -0.03, 0.04], atol=2e-3)


def test_the_built_in_hand_on_the_mount_grasps_and_lifts_the_ball(mounted) -> None:
    result = run_grasp_trial(mounted, TrialSpec("ball", "qp-weighted", seed=0, assist=True),
                             GraspPlan())
    assert result.success, result.failure_reason
    # The palm went down to the ball and up again through the mount's slides.
    z = result.record["q"][:, 2]
    assert z.min() < -0.05 and z[-200:].max() > z.min() + 0.05


def test_a_hand_on_a_floating_base_is_refused(tmp_path) -> None:
    kmap = dataclasses.replace(load_model("shadow_hand").keypoint_map, floating_base=True)
    floating = load_model("shadow_hand", kmap)
    with pytest.raises(InvalidParameter, match="floating base"):
        mounted_hand_scene(floating, tmp_path)


def test_the_planners_palm_frame_is_the_built_in_palm_frame_and_found_on_other_hands(
) -> None:
    origin, axes = planner_frame(load_model("shadow_ur10"))
    assert origin.tolist() == [0.0, 0.0, 0.0] and axes.tolist() == np.eye(3).tolist()
    path = shared_file("models", "wonik_allegro", "right_hand.xml")
    allegro = load_model(str(path))
    origin, axes = planner_frame(allegro)
    # The Allegro's palm faces +x of its palm frame, its fingers along z, the index finger
    # toward +y: the planner's x (thumb side) is its y, its y (back of the hand) its -x.
    np.testing.assert_allclose(axes, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=0)
    np.testing.assert_allclose(origin, allegro.hand_frame_keypoints()[0])


def test_the_allegro_on_the_mount_grasps_from_the_cli(tmp_path) -> None:
    from qpretarget.apps.cli import main

    model = shared_file("models", "wonik_allegro", "right_hand.xml")
    out = tmp_path / "run"
    assert main(["sim", "grasp", "--model", str(model), "--quick", "--controller",
                 "qp-weighted", "--assist", "on", "--out", str(out), "--quiet"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["settings"]["model"] == str(model)
    assert results["settings"]["kp_scale"] == 2.0
    assert (out / "right_hand_mounted_table.xml").is_file()
    entries = {entry["object"]: entry for entry in results["trials"]}
    assert entries["ball"]["success"]
    # The four-finger hand's assist fills the four fingers' columns, the little finger's
    # stays empty.
    fingers = entries["ball"]["assist_fingers"]
    assert fingers["little"]["pressed_steps"] == 0
    assert fingers["thumb"]["pressed_steps"] > 0
    assert "Hand `" in (out / "report.md").read_text()
    # A trial file holds its meshes: its model compiles with plain MuJoCo from it alone.
    import io
    import zipfile

    with np.load(out / entries["ball"]["file"]) as trial:
        with zipfile.ZipFile(io.BytesIO(trial["model_assets"].tobytes())) as archive:
            assets = {name: archive.read(name) for name in archive.namelist()}
        model = mujoco.MjModel.from_xml_string(str(trial["model_xml"]), assets=assets)
        assert model.nmesh > 0 and model.nq == trial["qpos"].shape[1]


def test_a_generated_set_that_holds_its_robot_inline_gives_only_its_table_and_objects(
        tmp_path) -> None:
    from qpretarget.sim.objects import generate_objects, generated_scene_xml

    made = generate_objects(3, seed=1, base="shadow_ur10_table")
    (tmp_path / "scene.xml").write_text(generated_scene_xml(made, "shadow_ur10_table"))
    hand = load_model("shadow_hand")
    scene = Scene(mounted_hand_scene(hand, tmp_path, like=tmp_path / "scene.xml"),
                  keypoint_map=hand.keypoint_map)
    assert sorted(scene.objects) == sorted(obj.name for obj in made)
    assert scene.robot_model().nq == 6 + hand.nq  # the mount and the hand, no arm
    assert scene.model.body("table").id > 0


def test_the_assist_finds_a_fingertip_whose_tip_link_has_no_geometry(tmp_path) -> None:
    # The LEAP URDF's thumb tip is a fixed link of its own without collision geometry:
    # the finger's last body with some is where the assist measures from.
    from qpretarget.tasks import GraspAssistTask

    path = shared_file("peers", "dex_urdf", "robots", "hands", "leap_hand",
                       "leap_hand_right.urdf")
    hand = load_model(str(path))
    scene = Scene(mounted_hand_scene(hand, tmp_path), keypoint_map=hand.keypoint_map)
    robot, trial = scene.robot_model(), scene.trial_model("ball")
    task = GraspAssistTask(robot, trial.model, trial.obj.geom)
    assert len(task.tip_geoms) == len(robot.fingers)
    for body, geom in zip(task.tip_bodies, task.tip_geoms, strict=True):
        assert trial.model.geom_bodyid[geom] == body
