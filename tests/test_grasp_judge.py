"""The grasp judge cannot be fooled (issue 23, item 3): an object counts as lifted only
while the hand holds it; one that starts in collision, is thrown or falls fails, with its
reason."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from qpretarget.sim import Scene
from qpretarget.sim.loop import Simulation, SimulationLoop
from qpretarget.sim.trial import (
    FAILURE_REASONS,
    HOLD_TIME,
    LIFT_THRESHOLD,
    START_PENETRATION,
    hand_reach,
    held_by_hand,
    judge_lift,
    world_frame_retargeter,
)

T = np.arange(0.0, 5.0, 0.01)
REST = 0.30


def positions(lift: np.ndarray) -> np.ndarray:
    return np.column_stack([0.0 * T, 0.0 * T, REST + lift])


def test_a_lift_held_for_the_hold_time_succeeds() -> None:
    lift = np.where((T > 1.0) & (T < 1.0 + HOLD_TIME + 0.2), 0.06, 0.0)
    verdict = judge_lift(T, positions(lift), REST, held=np.ones(T.size, dtype=bool))
    assert verdict["success"] and verdict["failure_reason"] is None


def test_an_object_that_falls_after_one_second_is_dropped() -> None:
    lift = np.where((T > 1.0) & (T < 2.0), 0.06, 0.0)   # up and held for 1 s, then down
    held = (T > 0.8) & (T < 2.0)
    verdict = judge_lift(T, positions(lift), REST, held=held)
    assert not verdict["success"] and verdict["failure_reason"] == "dropped"
    assert verdict["time_held"] == pytest.approx(1.0, abs=0.03)


def test_a_launched_object_is_thrown_not_lifted() -> None:
    """The old judge's false success: 9 m up, no contact, judged on height alone."""
    lift = np.where(T > 1.0, 9.3, 0.0)
    verdict = judge_lift(T, positions(lift), REST, held=np.zeros(T.size, dtype=bool))
    assert not verdict["success"] and verdict["failure_reason"] == "thrown"
    assert judge_lift(T, positions(lift), REST)["success"]  # height alone: fooled


def test_an_object_up_only_while_held_for_part_of_the_window_is_not_a_success() -> None:
    lift = np.where(T > 1.0, 0.06, 0.0)
    held = (T > 1.0) & ((T < 2.0) | (T > 2.05))  # a break in the hold
    verdict = judge_lift(T, positions(lift), REST, held=held)
    assert verdict["success"] == (verdict["time_held"] >= HOLD_TIME)
    assert verdict["time_held"] == pytest.approx(5.0 - 2.06, abs=0.02)


def test_an_object_that_never_rises_is_not_lifted_and_collision_comes_first() -> None:
    still = judge_lift(T, positions(0.0 * T), REST)
    assert still["failure_reason"] == "not_lifted"
    up = np.where(T > 1.0, 0.06, 0.0)
    pressed = judge_lift(T, positions(up), REST, start_penetration=2 * START_PENETRATION)
    assert not pressed["success"] and pressed["failure_reason"] == "started_in_collision"
    assert set(FAILURE_REASONS) == {"started_in_collision", "not_lifted", "thrown",
                                    "dropped"}


def test_held_means_two_hand_geoms_or_within_reach() -> None:
    record = {"hand_geoms": np.array([0, 1, 2, 3, 0]),
              "palm_distance": np.array([0.9, 0.9, 0.9, 0.9, 0.1])}
    assert held_by_hand(record, reach=0.3).tolist() == [False, False, True, True, True]


@pytest.fixture(scope="module")
def table_scene() -> Scene:
    return Scene.load("shadow_ur10_table")


def _still_hand_run(scene: Scene, trial):
    """One second of a human hand held where the robot's hand is: the robot stays."""
    robot = scene.robot_model()
    retargeter = world_frame_retargeter(robot, "qp-weighted")
    data = mujoco.MjData(robot.model)
    robot.forward(data, robot.initial_q())
    frame = robot.keypoint_positions(data)
    hpe_t = np.arange(0.0, 1.0, 1.0 / 30.0)
    loop = SimulationLoop(Simulation(trial), retargeter, control_rate=100.0)
    return loop.run(hpe_t, np.repeat(frame[None], hpe_t.size, axis=0))[1], robot


def test_an_object_that_starts_inside_the_table_fails_as_started_in_collision(
        table_scene) -> None:
    obj = table_scene.objects["wood_block"]
    resting = table_scene.trial_model("wood_block")
    record, robot = _still_hand_run(table_scene, resting)
    assert record["start_penetration"] < START_PENETRATION  # as shipped: at rest
    sunk = table_scene.trial_model("wood_block", position=obj.position - [0.0, 0.0, 0.02])
    record, robot = _still_hand_run(table_scene, sunk)
    assert record["start_penetration"] > START_PENETRATION
    held = held_by_hand(record, hand_reach(robot, sunk.obj))
    verdict = judge_lift(record["t"], record["object_pos"], float(obj.position[2]),
                         held=held, start_penetration=float(record["start_penetration"]))
    assert not verdict["success"] and verdict["failure_reason"] == "started_in_collision"
    # Nothing of the hand touched it: the robot stayed at home, away from the table.
    assert record["hand_geoms"].max() == 0 and LIFT_THRESHOLD > 0


def test_a_grown_ball_rests_on_its_post_instead_of_starting_inside_it(table_scene) -> None:
    """The stricter judge found it: a ball scaled up and raised to keep resting on its
    post lifted the post with it, so it started 3 mm inside (seed 4 of the experiment)."""
    obj = table_scene.objects["ball"]
    for scale in (0.9, 1.0, 1.1):
        position = obj.position + [0.01, -0.01, (scale - 1.0) * obj.half_height]
        trial = table_scene.trial_model("ball", position=position, scale=scale)
        model = trial.model
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        ball = model.geom("ball_geom").id
        depth = max([-c.dist for c in data.contact[:data.ncon] if ball in (c.geom1, c.geom2)],
                    default=0.0)
        assert depth < 1e-6, (scale, depth)
        post = model.geom("ball_post")
        top = data.geom_xpos[post.id][2] + post.size[1]
        assert data.geom_xpos[ball][2] - model.geom_size[ball][0] == pytest.approx(top, abs=1e-6)
