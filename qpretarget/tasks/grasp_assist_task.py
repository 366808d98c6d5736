r"""Grasp assist task: press fingertips that reach the object a bounded depth into it.

The assist the paper found missing ("any method, which would assist the tracking to ensure
a firm contact with the object's surface", Sec. IV-D): with position-controlled fingers, a
fingertip commanded exactly onto a surface touches it without force, and one commanded a
few millimetres short never touches it. This task finds, with MuJoCo's distance queries
(``mj_geomDistance``), the fingertips within :attr:`~GraspAssistTask.activation_range` of
the object and drives each of them to :attr:`~GraspAssistTask.depth` inside the surface, so
the position servos squeeze with a force bounded by that depth; a fingertip whose human
target opens away from the object is let go. It presses only fingers that have an
opposing contact across the object (another finger or the palm), so that the squeeze
holds the object instead of pushing it away, and it ramps each press in over
:attr:`~GraspAssistTask.ramp_time`.

It is solved either inside a QP controller's own QP (``activation_from="targets"``, each
row on its finger's own joints: :meth:`qpretarget.sim.GraspAssist.attach`) or in a second
QP on a controller's command (``activation_from="command"``: the CLIK baseline's only
way, :meth:`qpretarget.sim.GraspAssist.command`).
"""

from __future__ import annotations

from collections.abc import Sequence

import mujoco
import numpy as np
import numpy.typing as npt
from mink import Configuration

from ..exceptions import InvalidParameter, InvalidTaskDefinition
from ..keypoints import FINGERS, KEYPOINT_INDEX
from ..models import RobotModel
from ._checks import cost_vector
from .rows_into_task import RowsIntoTask

#: Default press depth [m]: with the built-in hand's finger servos (about 100 N/m at the
#: fingertip) a press of 1 cm squeezes with about 1 N per finger.
DEFAULT_DEPTH = 0.01
#: Default activation range [m]. The retargeted fingertips of a human power grasp end
#: 10-25 mm short of the robot's surface (human and robot finger proportions differ; see
#: docs/physics.md), so the default reaches that far; 5 mm takes only fingers that nearly
#: touch.
DEFAULT_RANGE = 0.025
#: Default opening of a target, from where it was at the grasp, that lets a finger go [m].
DEFAULT_RELEASE = 0.01

#: Default time over which a press ramps from nothing to the full depth [s].
DEFAULT_RAMP_TIME = 0.3
#: Default opposition: a finger is pressed only against a contact whose outward normal
#: makes more than arccos(-0.2) = 102 degrees with its own (see GraspAssistTask).
DEFAULT_OPPOSITION = 0.2

#: Distances are searched up to this far beyond the activation range [m]; a fingertip
#: farther away only needs to be known to be far.
_SEARCH_MARGIN = 0.02

#: Accepted values of ``activation_from`` (see :class:`GraspAssistTask`).
ACTIVATION_SOURCES = ("command", "targets")


class GraspAssistTask(RowsIntoTask):
    r"""Drive the fingertips that are near the object to a fixed depth inside its surface.

    For each finger :math:`i`, :math:`d_i(q)` is the signed distance from its fingertip
    geom to the object geom (negative when they overlap), :math:`p_i` the fingertip's
    point nearest the object and :math:`n_i` the object's outward normal there (the unit
    vector from the object's nearest point to :math:`p_i`). With :math:`a_i \in \{0, 1\}`
    the finger's activation and :math:`s_i \in [0, 1]` its ramp (see :meth:`update`) and
    the depth :math:`\delta`:

    .. math::

        e_i(q) = a_i \, (d_i(q) - d_i^*), \quad
        d_i^* = (1 - s_i)\, \hat d_i - s_i \delta \quad [\mathrm{m}], \qquad
        J_i(q) = a_i \, n_i^T J_p(p_i, q)\, P_i

    where :math:`J_p(p_i, q)` is the world translational Jacobian of the point
    :math:`p_i` fixed in the fingertip's body: moving the fingertip by :math:`\Delta p`
    changes its distance by :math:`n_i^T \Delta p` to first order (the object does not
    move with :math:`q`). :math:`P_i` is the identity, or with ``finger_joints_only`` the
    projection onto finger :math:`i`'s own joints (the other columns zero: the press is
    the finger's, and never moves the arm, the wrist or another finger). The press's
    setpoint :math:`d_i^*` goes from :math:`\hat d_i`, where the retargeted command puts
    the fingertip, to :math:`-\delta` as :math:`s_i` ramps from 0 to 1; at :math:`s_i = 1`
    the error is zero at :math:`d_i = -\delta`, a press of exactly :math:`\delta` into the
    surface, whatever the human target asks, so a position servo of stiffness :math:`k`
    squeezes with about :math:`k \delta` and no more. :math:`\hat d_i` depends on
    ``activation_from``, which says what the configuration given to :meth:`update` is:

    * ``"command"`` (default): the retargeted command itself, without any press (the
      assist as a second QP on a controller's output). :math:`\hat d_i = d_i(q)` at the
      configuration evaluated, so :math:`e_i = a_i s_i (d_i + \delta)`: one Newton step
      from the command goes the fraction :math:`s_i` of the way to the full press.
    * ``"targets"``: a configuration that already holds the presses (the controller's own
      :math:`q`, when the task is solved inside its QP). Deciding from it would latch: a
      pressed fingertip is inside the surface, so always "near". The fingertip geom is
      instead moved by :math:`t_i - k_i(q)` (its human target :math:`t_i` less the robot's
      tip keypoint :math:`k_i`), to where the controller's fingertip task would put it
      without the press, and :math:`\hat d_i = \max(d_i(\text{moved}), -\delta)` is measured
      there once per :meth:`update` (the normals the opposition and release tests use
      too). Clamped at :math:`-\delta`, the setpoint is never deeper than the full press.
      Without targets, the configuration given is used as it is.

    A finger is a *candidate* when its fingertip, as ``activation_from`` says, is within
    ``activation_range`` of the object (:math:`\hat d_i \le r`); it stays one while
    :math:`\hat d_i \le r + \delta` (hysteresis, so that a press in progress does not
    flicker). A candidate is pressed only against an opposing contact: another candidate
    or the palm (when it is within :math:`r` too) whose outward normal :math:`n_j` points
    across the object from its own, :math:`n_i^T n_j \le -c` (``opposition`` :math:`c`,
    default 0.2: more than 102 degrees apart); a pressed finger stays pressed while
    :math:`n_i^T n_j \le -c_k` (``keep_opposition`` :math:`c_k`, default :math:`c`: no
    hysteresis). Pressed alone, or against nothing across the object, a finger would push
    the object off its support instead of squeezing it.
    A pressed finger's :math:`s_i` rises from 0 to 1 over ``ramp_time`` (so the press does
    not strike the object), and drops to 0 when it is let go, with its rows.

    A finger is let go when it leaves the range, or when its human target opens away
    from the object: when the target :math:`t_i`, expressed in the robot's hand frame,
    moves along the contact normal (also in the hand frame) by more than
    ``release_range`` from where it was when the finger took hold. Measured in the hand
    frame, this is the human's hand opening, whatever the object and the arm do; it is
    relative because human and robot fingers differ: a retargeted target that "touches"
    for the human can lie a centimetre or two off the robot's surface. That reference is
    kept while the finger stays in range, so a finger let go because the human opened is
    taken again only when the target closes back within ``release_range`` of it (or after
    leaving the range), not from wherever the opening hand has got to.

    The bound: the setpoint is never more than :math:`\delta` inside the surface, so the
    fingertip is commanded at most :math:`\delta` past where it touches (to the QP's
    trade-off with the other tasks), and a position servo of Cartesian stiffness
    :math:`k` at the fingertip squeezes with at most about :math:`k \delta`, and never
    more than its actuator's force limit.

    Built with ``step_cost`` :math:`w_s`, the task has one more row per joint :math:`j` of
    each finger, :math:`e = 0`, :math:`J = a_i\, \mathbf{1}_j^T` (zero unless the finger is
    pressed): they add :math:`w_s^2 \|\Delta q_{(i)}\|^2` to a QP, damped least squares on
    the pressed finger's own joints. A zero error leaves where the press settles as it is
    and only shortens the steps toward it; in a controller's QP, whose configuration
    carries the presses from step to step, it keeps a finger pressed against its joint
    limits from chattering (see :mod:`qpretarget.sim.assist`).

    The distances are measured in ``scene``, the model simulated (robot and object),
    whose robot joints are set from the configuration of ``robot`` at each evaluation;
    the object's pose comes from :meth:`set_scene_state` (the physics state). Costs:
    ``cost`` in [cost]/[m], one per finger. The rows of a finger that is not pressed are
    zero (and, when no finger is pressed, written without a distance query), so in a
    controller's QP the task changes nothing until a finger is pressed.

    Example:
        >>> import mink
        >>> from qpretarget.sim import Scene
        >>> scene = Scene.load("shadow_ur10_table")
        >>> trial = scene.trial_model("can")
        >>> robot = scene.robot_model()
        >>> task = GraspAssistTask(robot, trial.model, "can_geom", depth=0.008)
        >>> configuration = mink.Configuration(robot.model, robot.initial_q())
        >>> task.update(configuration).tolist()  # the hand at home, far from the can
        [False, False, False, False, False]
        >>> task.compute_error(configuration).tolist()
        [0.0, 0.0, 0.0, 0.0, 0.0]
    """

    def __init__(self, robot: RobotModel, scene: mujoco.MjModel, object_geom: str | int, *,
                 depth: float = DEFAULT_DEPTH, activation_range: float = DEFAULT_RANGE,
                 release_range: float | None = None, cost: npt.ArrayLike = 1.0,
                 gain: float = 1.0, lm_damping: float = 0.0,
                 fingers: Sequence[str] | None = None,
                 ramp_time: float = DEFAULT_RAMP_TIME,
                 opposition: float | None = DEFAULT_OPPOSITION,
                 keep_opposition: float | None = None,
                 activation_from: str = "command", finger_joints_only: bool = False,
                 step_cost: npt.ArrayLike | None = None):
        """Build the task.

        Args:
            robot: The robot the configurations are of (the controllers' model).
            scene: The simulated model: the robot's joints (by name) and the object.
            object_geom: The object's geom, by name or id in ``scene``.
            depth: How far inside the surface an active fingertip is driven [m], > 0.
            activation_range: Distance at which a fingertip is taken into the grasp [m].
            release_range: How far a finger's target must open away from the object,
                from where it was when the finger took hold, to let it go [m]
                (default: :data:`DEFAULT_RELEASE`).
            cost: Weight per finger (scalar or one per finger) [cost]/[m].
            gain: Task gain in [0, 1].
            lm_damping: Levenberg-Marquardt damping.
            fingers: The fingers assisted (default: the robot's driven fingers,
                :attr:`~qpretarget.models.RobotModel.fingers`: all five on a five-finger
                hand).
            ramp_time: Time over which a press ramps in [s] (0: at once).
            opposition: How far across the object an opposing contact's normal must point,
                -n_i . n_j >= this (None: press every candidate).
            keep_opposition: The same for a finger pressed at the last update (None: as
                ``opposition``).
            activation_from: ``"command"`` (the configuration given to :meth:`update` is
                the retargeted command, without presses) or ``"targets"`` (it holds the
                presses: decide from the fingertips moved onto the human targets); see
                the class docstring. An attribute, read at every :meth:`update`.
            finger_joints_only: Each finger's row on its own joints only (an attribute,
                read at every evaluation).
            step_cost: None, or the weight [cost]/[rad] of one row per joint of each
                finger that damps a pressed finger's joint steps (zero error: a damped
                least-squares step, see the class docstring).
        """
        self.fingers = tuple(robot.fingers if fingers is None else fingers)
        unknown = [finger for finger in self.fingers if finger not in FINGERS]
        if unknown or not self.fingers:
            raise InvalidParameter(
                f"fingers must be some of {', '.join(FINGERS)}, got {list(self.fingers)}.")
        #: Assisted fingers; the rows are one per finger, then the step rows (if any).
        self.n = len(self.fingers)
        # Per finger, its own joints' columns (robot dofs), for finger_joints_only.
        self._own_dofs = [np.asarray(robot.finger_dofs[finger], dtype=int)
                          for finger in self.fingers]
        self._step_rows = (0 if step_cost is None
                           else sum(len(dofs) for dofs in self._own_dofs))
        self.k = self.n + self._step_rows
        super().__init__(cost=np.zeros(self.k), gain=gain, lm_damping=lm_damping)
        self.set_cost(cost)
        if step_cost is not None:
            self.set_step_cost(step_cost)
        for name, value in (("depth", depth), ("activation_range", activation_range)):
            if not (np.isfinite(value) and value > 0):
                raise InvalidParameter(f"{{option}} must be a positive distance [m], got "
                                       f"{value}.", parameter=name)
        self.depth = float(depth)
        self.activation_range = float(activation_range)
        self.release_range = (DEFAULT_RELEASE if release_range is None
                              else float(release_range))
        if not (np.isfinite(ramp_time) and ramp_time >= 0):
            raise InvalidParameter(f"{{option}} must be a time [s] >= 0, got {ramp_time}.",
                                   parameter="ramp_time")
        self.ramp_time = float(ramp_time)
        self.opposition = None if opposition is None else float(opposition)
        self.keep_opposition = None if keep_opposition is None else float(keep_opposition)
        if activation_from not in ACTIVATION_SOURCES:
            raise InvalidParameter(f"{{option}} must be one of {', '.join(ACTIVATION_SOURCES)}"
                                   f", got {activation_from!r}.", parameter="activation_from")
        self.activation_from = activation_from
        self.finger_joints_only = bool(finger_joints_only)
        self.robot = robot
        self.scene = scene
        self.scene_data = mujoco.MjData(scene)
        if isinstance(object_geom, str):
            geom_id = mujoco.mj_name2id(scene, mujoco.mjtObj.mjOBJ_GEOM, object_geom)
            if geom_id < 0:
                raise InvalidParameter(f"The scene has no geom {object_geom!r}.",
                                       parameter="object_geom")
            object_geom = geom_id
        self.object_geom = int(object_geom)
        joints = [scene.joint(name).id for name in robot.joint_names]
        self._qpos = np.array([scene.jnt_qposadr[j] for j in joints], dtype=int)
        self._dofs = np.array([scene.jnt_dofadr[j] for j in joints], dtype=int)
        self.tip_keypoints = [KEYPOINT_INDEX[f"{finger}_tip"] for finger in self.fingers]
        self.tip_bodies = []
        self.tip_geoms = []
        for keypoint in self.tip_keypoints:
            body_name = robot.model.body(int(robot.keypoint_body_ids[keypoint])).name
            body = scene.body(body_name).id
            geoms = self._collision_geoms(scene, body)
            # A tip frame of its own without geoms (a URDF's fixed tip link): the finger's
            # last body with collision geometry is the fingertip.
            while not geoms and body > 0 and scene.body_parentid[body] > 0:
                body = int(scene.body_parentid[body])
                geoms = self._collision_geoms(scene, body)
            if not geoms:
                raise InvalidTaskDefinition(
                    f"The fingertip body {body_name!r} has no collision geom to measure "
                    "distances from.")
            self.tip_bodies.append(body)
            self.tip_geoms.append(geoms[0])
        self._tip_offsets = robot.keypoint_offsets[self.tip_keypoints].copy()
        hand = scene.body(robot.model.body(robot.hand_body_id).name).id
        self.hand_body = int(hand)
        self.palm_geoms = [g for g in range(scene.ngeom) if scene.geom_bodyid[g] == hand
                           and (scene.geom_contype[g] or scene.geom_conaffinity[g])]
        self.active = np.zeros(self.n, dtype=bool)
        self.ramp = np.zeros(self.n)
        self.palm_distance = np.inf
        self.palm_normal = np.zeros(3)
        self._hold_reference = np.full((self.n, 3), np.nan)
        self._hold_normal = np.zeros((self.n, 3))
        self._cached_q: np.ndarray | None = None
        self.distances = np.zeros(self.n)
        self.points = np.zeros((self.n, 3))
        self.normals = np.zeros((self.n, 3))
        #: What the last :meth:`update` decided from (``activation_from``): the distances
        #: and normals of the fingertips at the command, or moved onto their targets.
        self.decision_distances = np.full(self.n, np.inf)
        self.decision_normals = np.zeros((self.n, 3))
        #: :math:`\hat d_i` of the press setpoints (``"targets"``), set by :meth:`update`.
        self.setpoint_reference = np.zeros(self.n)
        self._fromto = np.zeros(6)
        self._jacp = np.zeros((3, scene.nv))
        self._row = np.zeros(robot.model.nv)

    @staticmethod
    def _collision_geoms(scene: mujoco.MjModel, body: int) -> list[int]:
        """The geoms of ``body`` that collide."""
        return [g for g in range(scene.ngeom) if scene.geom_bodyid[g] == body
                and (scene.geom_contype[g] or scene.geom_conaffinity[g])]

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(depth={self.depth}, "
                f"activation_range={self.activation_range}, fingers={list(self.fingers)}, "
                f"activation_from={self.activation_from!r})")

    def set_cost(self, cost: npt.ArrayLike) -> None:
        """Set the press rows' weight, scalar or one per finger, [cost]/[m]."""
        self.cost[:self.n] = cost_vector(cost, self.n, self.__class__.__name__)

    def set_step_cost(self, cost: npt.ArrayLike) -> None:
        """Set the step rows' weight, scalar or one per finger, [cost]/[rad] (a task built
        with ``step_cost``)."""
        if not self._step_rows:
            raise InvalidTaskDefinition("This GraspAssistTask was built without step rows "
                                        "(step_cost=None).")
        per_finger = cost_vector(cost, self.n, self.__class__.__name__, "step cost")
        self.cost[self.n:] = np.repeat(
            per_finger, [len(dofs) for dofs in self._own_dofs])

    def set_scene_state(self, qpos: np.ndarray) -> None:
        """Take the scene's state (its full qpos, e.g. the physics ``data.qpos``): where the
        object is. The robot's entries are overwritten at each evaluation."""
        self.scene_data.qpos[:] = qpos
        self._cached_q = None

    def release(self) -> None:
        """Let every finger go."""
        self.active[:] = False
        self.ramp[:] = 0.0
        self._hold_reference[:] = np.nan

    # --- geometry -------------------------------------------------------------------------
    def _measure(self, configuration: Configuration) -> None:
        """Distances, nearest fingertip points and normals at the configuration (cached)."""
        q = configuration.q
        if self._cached_q is not None and np.array_equal(q, self._cached_q):
            return
        data = self.scene_data
        data.qpos[self._qpos] = q
        mujoco.mj_kinematics(self.scene, data)
        mujoco.mj_comPos(self.scene, data)
        distmax = self.activation_range + self.depth + _SEARCH_MARGIN
        for i, geom in enumerate(self.tip_geoms):
            self.distances[i] = self._distance(geom, distmax, self.normals[i])
            # fromto runs from the fingertip's nearest point to the object's.
            self.points[i] = self._fromto[:3]
        self.palm_distance, self.palm_normal = np.inf, np.zeros(3)
        normal = np.zeros(3)
        for geom in self.palm_geoms:
            distance = self._distance(geom, distmax, normal)
            if distance < min(distmax, self.palm_distance) and normal.any():
                self.palm_distance = float(distance)
                self.palm_normal = normal.copy()
        self._cached_q = q.copy()

    def _distance(self, geom: int, distmax: float, normal: np.ndarray) -> float:
        """The signed distance from ``geom`` to the object (at most ``distmax``), and the
        object's outward normal into ``normal`` (zero when beyond ``distmax``)."""
        distance = mujoco.mj_geomDistance(self.scene, self.scene_data, geom, self.object_geom,
                                          distmax, self._fromto)
        gap = self._fromto[:3] - self._fromto[3:]
        norm = float(np.linalg.norm(gap))
        if distance >= distmax or norm < 1e-12:
            normal[:] = 0.0
        else:
            # Outward normal: toward the fingertip when apart, away from its deepest point
            # when overlapping.
            normal[:] = gap / norm * (1.0 if distance >= 0 else -1.0)
        return float(distance)

    def _tip_keypoints(self) -> np.ndarray:
        """World positions (k, 3) of the fingers' tip keypoints at the measured
        configuration."""
        data = self.scene_data
        return data.xpos[self.tip_bodies] + np.einsum(
            "kij,kj->ki", data.xmat[self.tip_bodies].reshape(-1, 3, 3), self._tip_offsets)

    def _measure_at_targets(self, targets: np.ndarray) -> None:
        """Decision distances and normals of the fingertip geoms moved by target less tip
        keypoint, after :meth:`_measure` (the geoms' poses are put back)."""
        distmax = self.activation_range + self.depth + _SEARCH_MARGIN
        far = self.activation_range + self.depth
        shifts = targets - self._tip_keypoints()
        geom_xpos = self.scene_data.geom_xpos
        for i, geom in enumerate(self.tip_geoms):
            shift = shifts[i]
            length = float(np.sqrt(shift.dot(shift)))
            # A translation by |shift| changes the distance by at most |shift|: a fingertip
            # that stays beyond the hysteresis range needs no query (nor a NaN target).
            if not np.isfinite(length) or self.distances[i] - length > far:
                self.decision_distances[i] = np.inf
                self.decision_normals[i] = 0.0
                continue
            kept = geom_xpos[geom].copy()
            geom_xpos[geom] += shift
            self.decision_distances[i] = self._distance(geom, distmax,
                                                        self.decision_normals[i])
            geom_xpos[geom] = kept

    def _finger_rows(self, tip_targets: np.ndarray) -> np.ndarray:
        """The assisted fingers' rows (k, 3) of targets given for all five or for them."""
        targets = np.asarray(tip_targets, dtype=float)
        if targets.shape == (self.n, 3):
            return targets
        if targets.shape == (len(FINGERS), 3):
            return targets[[FINGERS.index(finger) for finger in self.fingers]]
        raise InvalidParameter(f"tip_targets must have shape ({len(FINGERS)}, 3) or "
                               f"({self.n}, 3), got {targets.shape}.",
                               parameter="tip_targets")

    def update(self, configuration: Configuration,
               tip_targets: np.ndarray | None = None, dt: float | None = None
               ) -> np.ndarray:
        """Decide which fingers are pressed, from the configuration (the retargeted
        command, or with ``activation_from="targets"`` the controller's own, presses and
        all) and the human's fingertip targets in the world (5, 3) (or None), and
        advance the presses' ramps by ``dt`` [s] (None: no ramp, a press is full at once).

        Returns:
            The activation per finger (a copy).

        Example:
            >>> import mink
            >>> from qpretarget.sim import Scene
            >>> scene = Scene.load("shadow_ur10_table")
            >>> trial, robot = scene.trial_model("ball"), scene.robot_model()
            >>> task = GraspAssistTask(robot, trial.model, "ball_geom",
            ...                        activation_from="targets")
            >>> configuration = mink.Configuration(robot.model, robot.initial_q())
            >>> bool(task.update(configuration, task.robot_points(configuration), 0.01).any())
            False
        """
        self._measure(configuration)
        targets = None if tip_targets is None else self._finger_rows(tip_targets)
        if self.activation_from == "targets" and targets is not None:
            self._measure_at_targets(targets)
        else:
            self.decision_distances[:] = self.distances
            self.decision_normals[:] = self.normals
        distances, normals = self.decision_distances, self.decision_normals
        held = self.active | (self.ramp > 0)
        near = np.where(held, distances <= self.activation_range + self.depth,
                        distances <= self.activation_range)
        in_range = near.copy()
        if targets is not None:
            hand_position = self.scene_data.xpos[self.hand_body]
            hand_rotation = self.scene_data.xmat[self.hand_body].reshape(3, 3)
            local = (targets - hand_position) @ hand_rotation
            local_normals = normals @ hand_rotation
            taking_hold = near & np.isnan(self._hold_reference[:, 0])
            self._hold_reference[taking_hold] = local[taking_hold]
            self._hold_normal[taking_hold] = local_normals[taking_hold]
            opening = np.einsum("ij,ij->i", self._hold_normal, local - self._hold_reference)
            # Where the target opened, or a NaN target: let go.
            near &= opening <= self.release_range
        candidates = near.copy()
        if self.opposition is not None and candidates.any():
            # A finger is pressed only against an opposing contact (another candidate or
            # the palm): pressed alone, or against nothing across the object, it would
            # push the object away instead of squeezing it.
            others = [self.palm_normal] if self.palm_distance <= self.activation_range else []
            keep = self.opposition if self.keep_opposition is None else self.keep_opposition
            for i in np.flatnonzero(near):
                opposing = [normals[j] for j in np.flatnonzero(near) if j != i] + others
                threshold = keep if self.active[i] else self.opposition
                if not opposing or min(float(normals[i] @ n) for n in opposing) > -threshold:
                    candidates[i] = False
        self.active = candidates
        step = 1.0 if self.ramp_time == 0 or dt is None else float(dt) / self.ramp_time
        self.ramp = np.where(self.active, np.minimum(self.ramp + step, 1.0), 0.0)
        # A finger's grasp reference lasts while it is in range: let go because its target
        # opened, it is taken again when the target closes back, not at once from where it
        # opened to (the human still opening the hand would be re-grasped at every step).
        self._hold_reference[~in_range] = np.nan
        # The setpoints' start, never deeper than the full press (finite where active).
        self.setpoint_reference = np.where(
            self.active, np.maximum(np.where(np.isfinite(distances), distances, 0.0),
                                    -self.depth), 0.0)
        return self.active.copy()

    def _setpoints(self) -> np.ndarray:
        r"""The setpoints :math:`d_i^*` [m] of ``activation_from="targets"``: from where the
        press started to the full depth inside, along the ramp."""
        return (1.0 - self.ramp) * self.setpoint_reference - self.ramp * self.depth

    def press_depths(self) -> np.ndarray:
        r"""How far inside the object the press asks each fingertip to go now [m], (n,):
        :math:`\max(-d_i^*, 0)` (with ``activation_from="command"``, :math:`s_i \delta`),
        0 for a finger not pressed.

        Example:
            >>> from qpretarget.sim import Scene
            >>> scene = Scene.load("shadow_ur10_table")
            >>> task = GraspAssistTask(scene.robot_model(), scene.trial_model("ball").model,
            ...                        "ball_geom")
            >>> task.press_depths()
            array([0., 0., 0., 0., 0.])
        """
        if self.activation_from == "targets":
            asked = np.maximum(-self._setpoints(), 0.0)
        else:
            asked = self.ramp * self.depth
        return np.where(self.active, asked, 0.0)

    def robot_points(self, configuration: Configuration) -> np.ndarray:
        """World positions (k, 3) of the assisted fingers' tip keypoints at the
        configuration.

        Example:
            >>> import mink
            >>> from qpretarget.sim import Scene
            >>> scene = Scene.load("shadow_ur10_table")
            >>> trial, robot = scene.trial_model("ball"), scene.robot_model()
            >>> task = GraspAssistTask(robot, trial.model, "ball_geom")
            >>> task.robot_points(mink.Configuration(robot.model, robot.initial_q())).shape
            (5, 3)
        """
        self._measure(configuration)
        return self._tip_keypoints()

    # --- mink ----------------------------------------------------------------------------
    def compute_error(self, configuration: Configuration) -> np.ndarray:
        r"""Compute :math:`e_i = a_i (d_i - d_i^*)` (with ``activation_from="command"``,
        :math:`a_i s_i (d_i + \delta)`) [m], then the step rows' zeros, shape (k,)."""
        error = np.zeros(self.k)
        if not self.active.any():
            return error
        self._measure(configuration)
        n = self.n
        if self.activation_from == "targets":
            error[:n] = np.where(self.active, self.distances - self._setpoints(), 0.0)
        else:
            error[:n] = np.where(self.active, self.ramp * (self.distances + self.depth), 0.0)
        return error  # the step rows' error is zero

    def compute_jacobian(self, configuration: Configuration) -> np.ndarray:
        r"""Compute :math:`J_i = a_i n_i^T J_p(p_i) P_i` [m/rad], then the step rows
        :math:`a_i E_i` (unit rows on finger :math:`i`'s joints), shape (k, nv)."""
        jacobian = np.zeros((self.k, configuration.model.nv))
        if not self.active.any():
            return jacobian
        self._measure(configuration)
        data = self.scene_data
        first = self.n
        for i, dofs in enumerate(self._own_dofs):
            if self._step_rows and self.active[i]:
                jacobian[first + np.arange(len(dofs)), dofs] = 1.0
            first += len(dofs)
        for i in np.flatnonzero(self.active).tolist():
            mujoco.mj_jac(self.scene, data, self._jacp, None, self.points[i],
                          self.tip_bodies[i])
            row = self.normals[i] @ self._jacp[:, self._dofs]
            if self.finger_joints_only:
                own = self._own_dofs[i]
                jacobian[i, own] = row[own]
            else:
                jacobian[i] = row
        return jacobian

    def qp_rows_into(self, configuration: Configuration, rows: np.ndarray,
                     errors: np.ndarray) -> float:
        r"""Write the cost-weighted rows :math:`W J` into ``rows`` (k, nv) and
        :math:`-\alpha W e` into ``errors`` (k,): mink's ``compute_qp_residual`` into the
        caller's buffers (the fast route of :mod:`qpretarget.solvers`). With no finger
        pressed both are zero and nothing is measured.

        Returns:
            The Levenberg-Marquardt term ``lm_damping * |alpha W e|^2``.

        Example:
            >>> import mink
            >>> from qpretarget.sim import Scene
            >>> scene = Scene.load("shadow_ur10_table")
            >>> trial, robot = scene.trial_model("ball"), scene.robot_model()
            >>> task = GraspAssistTask(robot, trial.model, "ball_geom")
            >>> rows, errors = np.ones((5, robot.model.nv)), np.ones(5)
            >>> task.qp_rows_into(mink.Configuration(robot.model), rows, errors)
            0.0
            >>> bool(rows.any() or errors.any())
            False
        """
        if not self.active.any():
            rows[:] = 0.0
            errors[:] = 0.0
            return 0.0
        rows[:] = self.compute_jacobian(configuration)
        rows *= self.cost[:, None]
        np.multiply(self.compute_error(configuration), self.cost, out=errors)
        errors *= -self.gain
        lm_damping = self.lm_damping
        return lm_damping * float(errors.dot(errors)) if lm_damping else 0.0
