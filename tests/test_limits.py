"""Tests of qpretarget.limits: joint position boxes and finger-to-finger collisions.

The models (``robot``: built-in hand, hand-arm and the Menagerie hand; ``hand``: the two
hands) and ``random_q`` come from ``conftest.py``. That ``qpretarget.solve_ik`` takes each
limit as mink does is checked in ``tests/test_solve_api.py``; the controllers' ``collision``
flag in ``tests/test_qp.py``.
"""

from __future__ import annotations

import itertools

import mink
import mujoco
import numpy as np
import pytest
import qpsolvers
from conftest import random_q
from hypothesis import given, settings
from hypothesis import strategies as st

from qpretarget import exceptions, limits
from qpretarget.keypoints import FINGERS
from qpretarget.limits import (
    FingerCollisionLimit,
    JointPositionBoxLimit,
    finger_collision_pairs,
    finger_geoms,
    joint_position_box,
)
from qpretarget.models import RobotModel, load_model
from qpretarget.solvers import solve_ik
from qpretarget.tasks import FingertipTask, PostureTask

DT = 0.01

pytestmark = [
    pytest.mark.filterwarnings("ignore::qpsolvers.warnings.SparseConversionWarning"),
    pytest.mark.filterwarnings("ignore:The default value of raise_error"),
]

INSTALLED = sorted(qpsolvers.available_solvers)

#: Settings mink.solve_ik passes to each solver (qpsolvers' keywords), by solver: OSQP's
#: defaults (eps 1e-3) let joints end 1e-3 rad outside the box. An installed solver without
#: an entry fails the tests that use this table.
SOLVER_SETTINGS: dict[str, dict] = {"daqp": {}, "quadprog": {}, "proxqp": {},
                                    "osqp": {"eps_abs": 1e-9, "eps_rel": 0.0}}

#: The collision test needs an exact active-set solve at every step. ProxQP (dense)
#: reports some of these ill-conditioned steps as primal infeasible although DAQP solves
#: them with zero residual, and OSQP's tolerance lets pairs creep by its eps.
COLLISION_SOLVERS = ("daqp", "quadprog")


def settings_for(solver: str) -> dict:
    if solver not in SOLVER_SETTINGS:
        pytest.fail(f"{solver} is installed but has no SOLVER_SETTINGS entry: add one")
    return SOLVER_SETTINGS[solver]


# --- joint position box -------------------------------------------------------------


def test_box_limit_matches_mink_configuration_limit(robot: RobotModel) -> None:
    ours = JointPositionBoxLimit(robot)
    theirs = mink.ConfigurationLimit(robot.model, gain=1.0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        configuration = mink.Configuration(robot.model, random_q(robot, rng, margin=0.0))
        a = ours.compute_qp_inequalities(configuration, DT)
        b = theirs.compute_qp_inequalities(configuration, DT)
        np.testing.assert_array_equal(a.G, b.G)
        np.testing.assert_allclose(a.h, b.h, rtol=0.0, atol=1e-15)
        # The box form holds the same numbers: h = [ub; -lb] on the limited dofs.
        lb, ub = ours.bounds(configuration)
        n = len(theirs.indices)
        np.testing.assert_allclose(ub[theirs.indices], b.h[:n], atol=1e-15)
        np.testing.assert_allclose(-lb[theirs.indices], b.h[n:], atol=1e-15)


def test_box_limit_with_velocities_is_the_intersection(robot: RobotModel) -> None:
    names = [robot.joint_names[i] for i in robot.finger_qpos["index"]]
    velocities = {name: 2.0 + i for i, name in enumerate(names)}
    ours = JointPositionBoxLimit(robot, velocities=velocities)
    position = mink.ConfigurationLimit(robot.model, gain=1.0)
    velocity = mink.VelocityLimit(robot.model, velocities)
    configuration = mink.Configuration(robot.model,
                                       random_q(robot, np.random.default_rng(1), margin=0.0))
    lb, ub = ours.bounds(configuration, DT)
    # Intersect mink's two limits by hand, per dof.
    expected_lb = np.full(robot.model.nv, -np.inf)
    expected_ub = np.full(robot.model.nv, np.inf)
    for limit in (position, velocity):
        constraint = limit.compute_qp_inequalities(configuration, DT)
        for row, bound in zip(constraint.G, constraint.h, strict=True):
            dof = int(np.flatnonzero(row)[0])
            if row[dof] > 0:
                expected_ub[dof] = min(expected_ub[dof], bound)
            else:
                expected_lb[dof] = max(expected_lb[dof], -bound)
    np.testing.assert_allclose(lb, expected_lb, atol=1e-15)
    np.testing.assert_allclose(ub, expected_ub, atol=1e-15)
    with pytest.raises(exceptions.UnknownJoint):
        JointPositionBoxLimit(robot, velocities={"nope": 1.0})


@settings(max_examples=100, deadline=None)
@given(q=st.floats(-3.0, 3.0), v_max=st.floats(0.1, 50.0), gain=st.floats(0.1, 1.0))
def test_box_bounds_never_cross(q: float, v_max: float, gain: float) -> None:
    lb, ub = joint_position_box([q], [-1.0], [1.0], dt=DT, max_velocity=[v_max], gain=gain)
    assert lb[0] <= ub[0]
    assert -v_max * DT - 1e-12 <= lb[0] and ub[0] <= v_max * DT + 1e-12
    if -1.0 <= q <= 1.0:
        assert lb[0] <= 0.0 <= ub[0]
        assert q + ub[0] <= 1.0 + 1e-12 and q + lb[0] >= -1.0 - 1e-12


@pytest.mark.parametrize("api", ["mink.solve_ik", "qpretarget.solve_ik"])
@pytest.mark.parametrize("solver", INSTALLED)
def test_box_limit_keeps_solve_ik_within_limits(hand: RobotModel, solver: str,
                                                api: str) -> None:
    """Far out of reach, the joints run to their limits and stay there: within 1e-6 (the
    approximate solvers' tolerance), with some joint of the finger on a limit to 1e-6, so
    that the limit is what stopped it."""
    configuration = mink.Configuration(hand.model, hand.initial_q())
    task = FingertipTask(hand, "index", frame="hand")
    task.set_target([0.0, -0.3, 0.3])
    limit = JointPositionBoxLimit(hand)
    for _ in range(30):
        if api == "mink.solve_ik":
            velocity = mink.solve_ik(configuration, [task], DT, solver, limits=[limit],
                                     **settings_for(solver))
        else:
            velocity = solve_ik(configuration, [task], DT, solver, limits=[limit])
        configuration.integrate_inplace(velocity, DT)
        q = configuration.q
        assert np.all(q >= hand.lower - 1e-6) and np.all(q <= hand.upper + 1e-6)
    on_a_limit = np.minimum(q - hand.lower, hand.upper - q) <= 1e-6
    assert on_a_limit[hand.finger_qpos["index"]].any()


def test_reexports_are_minks() -> None:
    assert limits.VelocityLimit is mink.VelocityLimit
    assert limits.ConfigurationLimit is mink.ConfigurationLimit
    assert issubclass(JointPositionBoxLimit, mink.Limit)
    assert issubclass(FingerCollisionLimit, mink.CollisionAvoidanceLimit)


# --- finger collisions --------------------------------------------------------------


def _finger_of_geoms(robot: RobotModel) -> dict[int, str]:
    return {geom: finger for finger in FINGERS for geom in finger_geoms(robot, finger)}


def test_collision_pairs_join_different_fingers_only(robot: RobotModel) -> None:
    model = robot.model
    owner = _finger_of_geoms(robot)
    pairs = finger_collision_pairs(robot)
    seen = set()
    for group_a, group_b in pairs:
        fingers_a = {owner[g] for g in group_a}
        fingers_b = {owner[g] for g in group_b}
        assert len(fingers_a) == len(fingers_b) == 1 and fingers_a != fingers_b
        seen.add(frozenset(fingers_a | fingers_b))
        for geom in group_a + group_b:
            assert model.geom_contype[geom] or model.geom_conaffinity[geom]
            assert model.geom_bodyid[geom] != robot.hand_body_id
    assert seen == {frozenset(p) for p in itertools.combinations(FINGERS, 2)}
    limit = FingerCollisionLimit(robot)
    for geom_a, geom_b in limit.geom_id_pairs:
        assert owner[geom_a] != owner[geom_b]
    # mink's own filters (weld, parent-child, contype/conaffinity) drop no finger pair.
    expected = sum(len(a) * len(b) for a, b in pairs)
    assert len(limit.geom_id_pairs) == expected


def test_collision_limit_without_collidable_geoms_raises() -> None:
    robot = load_model("shadow_hand")  # A fresh copy: its arrays are changed below.
    fingers = [g for finger in FINGERS for g in finger_geoms(robot, finger)]
    robot.model.geom_contype[fingers] = 2
    robot.model.geom_conaffinity[fingers] = 4  # Bits that never match: no contact.
    with pytest.raises(exceptions.NoCollisionPairs, match="contype"):
        FingerCollisionLimit(robot)
    with pytest.raises(exceptions.InvalidParameter):
        FingerCollisionLimit(load_model("shadow_hand"), minimum_distance_from_collisions=0.02)
    with pytest.raises(exceptions.UnknownFinger):
        finger_collision_pairs(load_model("shadow_hand"), fingers=["index", "pointer"])


def test_step_bound_is_minks_bound_times_dt(hand: RobotModel) -> None:
    rng = np.random.default_rng(4)
    configuration = mink.Configuration(hand.model, random_q(hand, rng, margin=0.1))
    ours = FingerCollisionLimit(hand, collision_detection_distance=0.02)
    theirs = FingerCollisionLimit(hand, collision_detection_distance=0.02, step_bound=False)
    reference = mink.CollisionAvoidanceLimit(
        hand.model, finger_collision_pairs(hand), gain=0.85,
        minimum_distance_from_collisions=0.002, collision_detection_distance=0.02)
    a = ours.compute_qp_inequalities(configuration, DT)
    b = theirs.compute_qp_inequalities(configuration, DT)
    c = reference.compute_qp_inequalities(configuration, DT)
    np.testing.assert_array_equal(b.G, c.G)
    np.testing.assert_array_equal(b.h, c.h)
    active = np.isfinite(b.h)
    above = b.h[active] > 0.0
    assert active.sum() == len(a.h) > 0
    np.testing.assert_allclose(a.G, b.G[active])
    np.testing.assert_allclose(a.h[above], b.h[active][above] * DT, rtol=1e-12)


def _min_distance(robot: RobotModel, data: mujoco.MjData, finger_a: str,
                  finger_b: str) -> float:
    fromto = np.zeros(6)
    return min(mujoco.mj_geomDistance(robot.model, data, a, b, 0.05, fromto)
               for a in finger_geoms(robot, finger_a) for b in finger_geoms(robot, finger_b))


def _drive_index_to_middle(robot: RobotModel, solver: str,
                           collision: FingerCollisionLimit | None) -> list[float]:
    """Index tip target at the middle tip; return the index-middle distance per step."""
    model = robot.model
    configuration = mink.Configuration(model, robot.initial_q())
    index = FingertipTask(robot, "index", gain=0.5)
    middle = FingertipTask(robot, "middle", gain=0.5)
    middle.set_target_from_configuration(configuration)
    index.set_target(middle.position(configuration))
    posture = PostureTask(model, cost=1e-3)
    posture.set_target(robot.initial_q())
    active = [mink.ConfigurationLimit(model)] + ([collision] if collision else [])
    distances = []
    for _ in range(300):
        velocity = mink.solve_ik(configuration, [index, middle, posture], DT, solver,
                                 limits=active)
        configuration.integrate_inplace(velocity, DT)
        distances.append(_min_distance(robot, configuration.data, "index", "middle"))
    return distances


@pytest.mark.parametrize("solver", COLLISION_SOLVERS)
def test_fingertips_driven_together_keep_the_margin(hand: RobotModel, solver: str) -> None:
    if solver not in INSTALLED:
        pytest.skip(f"QP solver {solver} is not installed: pip install qpsolvers[{solver}]")
    margin = 0.002
    collision = FingerCollisionLimit(hand, minimum_distance_from_collisions=margin,
                                     collision_detection_distance=0.01)
    with_limit = _drive_index_to_middle(hand, solver, collision)
    assert min(with_limit) >= margin - 2.5e-4, f"closest {min(with_limit) * 1e3:.3f} mm"
    # Back at the margin after the transient (mesh distances settle within 0.05 mm).
    assert with_limit[-1] >= margin - 5e-5
    without = _drive_index_to_middle(hand, solver, None)
    assert min(without) < 0.0, "the test must drive the fingers into each other"
