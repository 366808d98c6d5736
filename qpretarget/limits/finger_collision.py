"""Finger-to-finger collision avoidance on top of mink's CollisionAvoidanceLimit."""

from __future__ import annotations

import itertools
from collections.abc import Sequence

import mujoco
import numpy as np
from mink import CollisionAvoidanceLimit, Configuration, Constraint

from ..exceptions import InvalidParameter, NoCollisionPairs, UnknownFinger
from ..models import RobotModel


def _subtree(model: mujoco.MjModel, root: int) -> set[int]:
    """Bodies in the subtree of ``root`` (itself included)."""
    bodies = {root}
    # Bodies are numbered so that a parent comes before its children.
    for body in range(root + 1, model.nbody):
        if int(model.body_parentid[body]) in bodies:
            bodies.add(body)
    return bodies


def _excluded(model: mujoco.MjModel, body_a: int, body_b: int) -> bool:
    """True when an MJCF ``<exclude>`` removes contacts between the two bodies."""
    low, high = min(body_a, body_b), max(body_a, body_b)
    signatures = set(int(s) for s in model.exclude_signature)
    return ((low << 16) + high) in signatures or ((high << 16) + low) in signatures


def finger_geoms(robot: RobotModel, finger: str) -> list[int]:
    """Collision geoms of one finger: those of the bodies below its first joint.

    A collision geom is one with a non-zero ``contype`` or ``conaffinity``; geoms with
    both zero (visual meshes) never collide with anything and are left out.
    """
    if finger not in robot.finger_qpos:
        raise UnknownFinger(finger, robot.fingers)
    model = robot.model
    root = int(model.jnt_bodyid[robot.finger_qpos[finger][0]])
    bodies = _subtree(model, root)
    return [g for g in range(model.ngeom)
            if int(model.geom_bodyid[g]) in bodies
            and (int(model.geom_contype[g]) or int(model.geom_conaffinity[g]))]


def finger_collision_pairs(
    robot: RobotModel, fingers: Sequence[str] | None = None
) -> list[tuple[list[int], list[int]]]:
    """Geom groups of different fingers, as ``CollisionAvoidanceLimit`` takes them.

    Each finger's group is :func:`finger_geoms` (bodies below the finger's first joint,
    e.g. FFJ4's knuckle, LFJ5's metacarpal, THJ5's base). Every two fingers give one pair
    of groups. Two fingers never share a body, weld or parent-child link, so mink's own
    filters (same weld, parent-child) keep all of their geom pairs; mink also drops pairs
    whose contype/conaffinity bits rule a contact out. Body pairs that the MJCF
    ``<exclude>`` removes are left out here: where a pair of fingers has one, its groups
    are split by body so that the excluded bodies are never paired.

    Args:
        robot: Robot model (its ``finger_qpos`` defines the fingers).
        fingers: Fingers to include (default: the robot's driven fingers).

    Returns:
        A list of ``(geoms_a, geoms_b)`` with geom ids of two different fingers.

    Example:
        >>> from qpretarget.models import load_model
        >>> pairs = finger_collision_pairs(load_model("shadow_hand"))
        >>> len(pairs)
        10
    """
    names = list(robot.fingers if fingers is None else fingers)
    for finger in names:
        if finger not in robot.fingers:
            raise UnknownFinger(finger, robot.fingers)
    model = robot.model
    groups = {finger: finger_geoms(robot, finger) for finger in names}
    pairs: list[tuple[list[int], list[int]]] = []
    for finger_a, finger_b in itertools.combinations(names, 2):
        geoms_a, geoms_b = groups[finger_a], groups[finger_b]
        if not geoms_a or not geoms_b:
            continue
        bodies_a = sorted({int(model.geom_bodyid[g]) for g in geoms_a})
        bodies_b = sorted({int(model.geom_bodyid[g]) for g in geoms_b})
        if not any(_excluded(model, a, b) for a in bodies_a for b in bodies_b):
            pairs.append((geoms_a, geoms_b))
            continue
        for body_a, body_b in itertools.product(bodies_a, bodies_b):
            if not _excluded(model, body_a, body_b):
                pairs.append(([g for g in geoms_a if model.geom_bodyid[g] == body_a],
                              [g for g in geoms_b if model.geom_bodyid[g] == body_b]))
    return pairs


class FingerCollisionLimit(CollisionAvoidanceLimit):
    r"""Keep the fingers of a hand apart: mink's ``CollisionAvoidanceLimit`` on finger pairs.

    For every geom pair :math:`(a, b)` of two different fingers
    (:func:`finger_collision_pairs`) whose distance :math:`d` is below the trigger
    distance :math:`d_{det}` (``collision_detection_distance``), the QP gets one row

    .. math::

        -n^T \left(J_b - J_a\right) \Delta q \le \gamma\, (d - d_{min}) + \beta
        \quad [\mathrm{m}]

    with :math:`n` the unit normal between the two nearest points, :math:`J_a, J_b` their
    translational Jacobians (mink's rows), :math:`\gamma` = ``gain``, :math:`d_{min}` the
    margin (``minimum_distance_from_collisions``) and :math:`\beta` = ``bound_relaxation``.
    Above the margin a pair may close at most the fraction :math:`\gamma` of its distance to
    the margin per step; inside it (``recover=True``) the bound is negative and the pair
    must open again by :math:`\gamma (d_{min} - d)` per step, which removes the creep that
    the linearisation otherwise lets through (a discrete barrier condition). Pairs farther
    than :math:`d_{det}` get no row, so keep :math:`d_{det}` above the largest approach in
    one step (lower task gains, or add a velocity limit). The limit adds no cost; it is a
    hard inequality, with :math:`d_{min}`, :math:`d_{det}`, :math:`\beta` in [m].

    How this differs from mink: mink writes the bound as :math:`\gamma (d - d_{min}) / dt`
    above the margin and :math:`\beta` inside it. Its QP variable is the step
    :math:`\Delta q` (as its ``ConfigurationLimit`` and ``VelocityLimit`` use it), so with
    dt = 0.01 s that bound lets a pair close 100 times its distance in one step; on the
    built-in hand two fingertips driven together then overlap by 14 mm, while this bound
    keeps them 1.8 mm apart (margin 2 mm).
    ``step_bound=False`` keeps mink's rows unchanged. Only the rows of pairs within
    :math:`d_{det}` are returned (mink also returns zero rows with :math:`h = \infty`).

    Caveats (as PlaCo's documentation warns): the constraint is a local linearisation.
    Fingers driven towards each other stop at the margin but do not slide round each other,
    so the controller can sit in a local optimum with large task errors. Where two geoms
    touch (:math:`d \approx 0`, e.g. mesh geoms after a large step) the normal is undefined
    and the row can hold the pair in contact instead of pushing it out. ProxQP (dense) may
    report such ill-conditioned steps as infeasible; DAQP and quadprog solve them.

    Example:
        >>> import mink
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> limit = FingerCollisionLimit(robot, minimum_distance_from_collisions=0.002)
        >>> configuration = mink.Configuration(robot.model, robot.initial_q())
        >>> constraint = limit.compute_qp_inequalities(configuration, 0.01)
        >>> bool(np.all(constraint.h > 0.0))  # all pairs within 10 mm are outside 2 mm
        True
    """

    def __init__(
        self,
        robot: RobotModel,
        fingers: Sequence[str] | None = None,
        gain: float = 0.85,
        minimum_distance_from_collisions: float = 0.002,
        collision_detection_distance: float = 0.01,
        bound_relaxation: float = 0.0,
        step_bound: bool = True,
        recover: bool = True,
    ):
        """Build the limit.

        Args:
            robot: Robot model with its fingers.
            fingers: Fingers to keep apart (default: all five).
            gain: Fraction in (0, 1] of the distance to the margin one step may close.
            minimum_distance_from_collisions: Margin :math:`d_{min}` [m].
            collision_detection_distance: Trigger distance :math:`d_{det}` [m]; must
                exceed the margin.
            bound_relaxation: Offset :math:`\beta` added to every bound [m].
            step_bound: True bounds the step (see above); False keeps mink's bound.
            recover: With ``step_bound``, True makes a pair inside the margin open again;
                False only stops its approach there (mink's behaviour).
        """
        if not 0.0 < gain <= 1.0:
            raise InvalidParameter(f"{self.__class__.__name__} gain must be in (0, 1], "
                                   f"got {gain}.")
        if collision_detection_distance <= minimum_distance_from_collisions:
            raise InvalidParameter(
                "collision_detection_distance must exceed minimum_distance_from_collisions "
                f"({collision_detection_distance} <= {minimum_distance_from_collisions} m); "
                "otherwise pairs inside the margin are never seen.")
        self.robot = robot
        self.fingers = tuple(robot.fingers if fingers is None else fingers)
        self.step_bound = step_bound
        self.recover = recover
        self.collision_pairs = finger_collision_pairs(robot, self.fingers)
        super().__init__(
            robot.model,
            self.collision_pairs,
            gain=gain,
            minimum_distance_from_collisions=minimum_distance_from_collisions,
            collision_detection_distance=collision_detection_distance,
            bound_relaxation=bound_relaxation,
        )
        if not self.geom_id_pairs:
            raise NoCollisionPairs(
                f"No geom pair of the fingers {', '.join(self.fingers)} can collide: the "
                "fingers have no collision geoms (contype or conaffinity non-zero) or their "
                "contype/conaffinity bits rule finger-finger contacts out. Give the finger "
                "collision geoms contype=1 conaffinity=1, or build "
                "mink.CollisionAvoidanceLimit with your own geom pairs.")

    def compute_qp_inequalities(self, configuration: Configuration, dt: float) -> Constraint:
        r"""Rows :math:`G \Delta q \le h` for the finger pairs closer than :math:`d_{det}`.

        Args:
            configuration: Robot configuration :math:`q`.
            dt: Integration time step [s].

        Returns:
            ``Constraint(G, h)`` with one row per pair within :math:`d_{det}`, or an
            inactive ``Constraint()`` when there is none (mink's rows with
            ``step_bound=False``).
        """
        constraint = super().compute_qp_inequalities(configuration, dt)
        if not self.step_bound or constraint.h is None or constraint.G is None:
            return constraint
        h = np.asarray(constraint.h, dtype=float)
        active = np.flatnonzero(np.isfinite(h))
        if active.size == 0:
            return Constraint()
        relaxation = self.bound_relaxation
        bound = (h[active] - relaxation) * dt  # = gain (d - d_min) above the margin.
        # mink writes the bound inside the margin as the relaxation alone; measure d again.
        for i in np.flatnonzero(h[active] <= relaxation):
            geom_a, geom_b = self.geom_id_pairs[active[i]]
            distance = mujoco.mj_geomDistance(self.model, configuration.data, geom_a, geom_b,
                                              self.collision_detection_distance, self._fromto)
            bound[i] = self.gain * (distance - self.minimum_distance_from_collisions)
            if not self.recover:
                bound[i] = 0.0
        return Constraint(G=constraint.G[active], h=bound + relaxation)
