r"""Physics in the loop: HPE readings at their rate, the controller at the control rate, and
MuJoCo at the model's time step, paced in real time or run as fast as the machine can.

One control cycle of period :math:`T_c = 1/f_c`:

1. every HPE reading whose time has come goes to :meth:`Retargeter.update`;
2. the controller steps (:meth:`Retargeter.step`) with the optional grasp assist
   (:class:`~qpretarget.sim.assist.GraspAssist`): in a QP controller's own QP it decides
   which fingers to press before the step (:meth:`~GraspAssist.prepare`), for the CLIK
   baseline it adjusts the command after it (:meth:`~GraspAssist.command`); the
   *controller time* of the cycle, measured;
3. the command becomes the position actuators' setpoints;
4. the physics advances :math:`T_c / \delta t` steps of the model's time step
   :math:`\delta t` (which must divide the period).

Paced (``realtime=True``, on an absolute schedule: cycle :math:`k` ends at
:math:`t_0 + (k + 1) T_c` of the wall clock), a cycle that ends after its deadline is a
*deadline miss*; run as fast as possible, a miss is a cycle whose
work would have outlasted it. The real-time factor is simulated time over wall time.

Example:
    >>> from qpretarget import Retargeter
    >>> from qpretarget.sim import Scene, Simulation, SimulationLoop
    >>> scene = Scene.load("shadow_ur10_table")
    >>> trial = scene.trial_model("can")
    >>> retargeter = Retargeter(scene.robot_model(), controller="qp-weighted")
    >>> loop = SimulationLoop(Simulation(trial), retargeter, control_rate=100.0)
    >>> from qpretarget.synth import HumanHand, neutral
    >>> frames = HumanHand().keypoints(neutral())[None]
    >>> stats, record = loop.run(np.array([0.0]), frames, duration=0.1)
    >>> stats.cycles, record["q"].shape
    (10, (10, 30))
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import mujoco
import numpy as np

from ..exceptions import InvalidParameter
from ..keypoints import FINGERS, TIP_POINTS
from ..retarget import Retargeter
from .assist import GraspAssist
from .scene import TrialModel


class Simulation:
    """MuJoCo physics of a trial model, driven through the robot's position actuators.

    Args:
        trial: The model to simulate (:meth:`Scene.trial_model`).
        timestep: Physics time step [s] (default: the model's own).

    Example:
        >>> from qpretarget.sim import Scene
        >>> trial = Scene.load("shadow_ur10_table").trial_model("ball")
        >>> simulation = Simulation(trial, timestep=0.001)
        >>> simulation.model.opt.timestep, simulation.robot_q().shape
        (0.001, (30,))
    """

    def __init__(self, trial: TrialModel, timestep: float | None = None):
        self.trial = trial
        self.model = trial.model
        if timestep is not None:
            if not (math.isfinite(timestep) and timestep > 0):
                raise InvalidParameter(f"{{option}} must be a positive time step [s], got "
                                       f"{timestep}.", parameter="timestep")
            self.model.opt.timestep = float(timestep)
        self.data = mujoco.MjData(self.model)
        self._actuators = np.flatnonzero(trial.actuator_joint >= 0)
        self._actuated_joints = trial.actuator_joint[self._actuators]
        self._object_adr = trial.object_qpos
        self._object_body = self.model.body(trial.obj.name).id
        self._object_geom = trial.object_geom_id
        robot_bodies = {int(self.model.jnt_bodyid[self.model.joint(j).id])
                        for j in range(self.model.njnt)
                        if self.model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE}
        # Every body of the robot's tree (the bodies below its first joint's body).
        self._robot_bodies = np.zeros(self.model.nbody, dtype=bool)
        for body in range(self.model.nbody):
            walk = body
            while walk > 0:
                if walk in robot_bodies:
                    self._robot_bodies[body] = True
                    break
                walk = int(self.model.body_parentid[walk])

    @property
    def timestep(self) -> float:
        """The physics time step [s]."""
        return float(self.model.opt.timestep)

    def reset(self, q: np.ndarray) -> None:
        """Put the robot at ``q`` with the actuators holding it, the objects where the
        model has them, and everything at rest."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.trial.robot_qpos] = q
        self.command(q)
        mujoco.mj_forward(self.model, self.data)

    def command(self, q: np.ndarray) -> None:
        """Set the position actuators' setpoints to the robot joint command ``q``."""
        self.data.ctrl[self._actuators] = q[self._actuated_joints]

    def step(self, count: int = 1) -> None:
        """Advance the physics ``count`` time steps."""
        for _ in range(count):
            mujoco.mj_step(self.model, self.data)

    def robot_q(self) -> np.ndarray:
        """The robot's joint positions now, in the robot's joint order."""
        return self.data.qpos[self.trial.robot_qpos].copy()

    @property
    def object_position(self) -> np.ndarray:
        """The object's position [m] now."""
        return self.data.qpos[self._object_adr:self._object_adr + 3].copy()

    @property
    def object_quat(self) -> np.ndarray:
        """The object's orientation (w, x, y, z) now."""
        return self.data.qpos[self._object_adr + 3:self._object_adr + 7].copy()

    def hand_geoms(self, palm_body: str) -> tuple[np.ndarray, np.ndarray]:
        """Masks over the model's geoms: the hand's (the palm body ``palm_body`` and every
        body below it) and the palm's own.

        Raises:
            InvalidParameter: When the model has no body ``palm_body``.
        """
        palm = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, palm_body)
        if palm < 0:
            raise InvalidParameter(f"The simulated model has no body {palm_body!r}, the "
                                   "robot's palm.")
        bodies = self.model.geom_bodyid
        return self._bodies_below(palm)[bodies], bodies == palm

    def _bodies_below(self, root: int) -> np.ndarray:
        """A mask over the bodies: ``root`` and every body below it."""
        below = np.zeros(self.model.nbody, dtype=bool)
        for body in range(self.model.nbody):
            walk = body
            while walk > 0 and walk != root:
                walk = int(self.model.body_parentid[walk])
            below[body] = walk == root
        return below

    def finger_geoms(self, tip_bodies: Sequence[int], palm_body: int) -> np.ndarray:
        """Masks over the model's geoms, one row per finger: the geoms of the finger whose
        tip is on each body of ``tip_bodies`` (its bodies from the palm ``palm_body`` down:
        the tip's ancestor that is a child of the palm, and every body below it)."""
        masks = np.zeros((len(tip_bodies), self.model.ngeom), dtype=bool)
        parents = self.model.body_parentid
        for row, tip in enumerate(tip_bodies):
            root = int(tip)
            while root > 0 and int(parents[root]) != palm_body:
                root = int(parents[root])
            if root > 0:
                masks[row] = self._bodies_below(root)[self.model.geom_bodyid]
        return masks

    def finger_forces(self, fingers: np.ndarray) -> np.ndarray:
        """The normal force [N] each finger (a row of ``fingers``, masks from
        :meth:`finger_geoms`) presses on the object with now: the sum over its contacts
        with the object (``mj_contactForce``'s normal component)."""
        forces = np.zeros(len(fingers))
        wrench = np.zeros(6)
        for index, contact in enumerate(self.data.contact[:self.data.ncon]):
            g1, g2 = int(contact.geom1), int(contact.geom2)
            if self._object_geom not in (g1, g2):
                continue
            other = g2 if g1 == self._object_geom else g1
            touching = fingers[:, other]
            if touching.any():
                mujoco.mj_contactForce(self.model, self.data, index, wrench)
                forces[touching] += wrench[0]
        return forces

    def object_contacts(self, hand: np.ndarray, palm: np.ndarray) -> ObjectContacts:
        """The object's contacts now: how many hand geoms (``hand``, a geom mask from
        :meth:`hand_geoms`) touch it, whether the palm (``palm``) is one, and its deepest
        penetration into anything [m]."""
        touching: set[int] = set()
        deepest = 0.0
        for contact in self.data.contact[:self.data.ncon]:
            g1, g2 = int(contact.geom1), int(contact.geom2)
            if self._object_geom not in (g1, g2):
                continue
            other = g2 if g1 == self._object_geom else g1
            deepest = max(deepest, -float(contact.dist))
            if hand[other]:
                touching.add(other)
        return ObjectContacts(len(touching), any(palm[g] for g in touching), deepest)

    def robot_object_contacts(self) -> int:
        """Contacts between the robot and the object now."""
        count = 0
        body = self.model.geom_bodyid
        for contact in self.data.contact[:self.data.ncon]:
            g1, g2 = int(contact.geom1), int(contact.geom2)
            if g1 == self._object_geom and self._robot_bodies[body[g2]]:
                count += 1
            elif g2 == self._object_geom and self._robot_bodies[body[g1]]:
                count += 1
        return count


@dataclass(frozen=True)
class ObjectContacts:
    """The object's contacts at one instant (:meth:`Simulation.object_contacts`).

    Attributes:
        hand_geoms: Distinct geoms of the hand touching the object.
        palm: Whether one of them is the palm's.
        penetration: The object's deepest penetration into any geom [m] (0 when none).
    """

    hand_geoms: int
    palm: bool
    penetration: float


@dataclass
class LoopStats:
    """What a run of the loop cost, per control cycle.

    Attributes:
        control_rate: Control cycles per second [Hz].
        physics_rate: Physics steps per second [Hz].
        realtime: Whether the loop was paced to the wall clock.
        controller_time: Wall time of the controller (update, step, assist) per cycle [s].
        cycle_time: Wall time of each cycle's work (controller and physics) [s].
        deadline_misses: Cycles whose work outlasted the control period.
        wall_time: Wall time of the whole run [s].
        sim_time: Simulated time [s].
    """

    control_rate: float
    physics_rate: float
    realtime: bool
    controller_time: np.ndarray
    cycle_time: np.ndarray
    deadline_misses: int
    wall_time: float
    sim_time: float
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def cycles(self) -> int:
        """Control cycles run."""
        return int(self.controller_time.size)

    @property
    def real_time_factor(self) -> float:
        """Simulated time over wall time (1 when paced and keeping up)."""
        return self.sim_time / self.wall_time if self.wall_time > 0 else float("inf")

    @property
    def misses_per_10k(self) -> float:
        """Deadline misses per 10^4 cycles."""
        return 1e4 * self.deadline_misses / max(self.cycles, 1)

    def as_dict(self) -> dict[str, Any]:
        """The figures as plain numbers (for JSON), times in microseconds.

        Example:
            >>> stats = LoopStats(100.0, 500.0, False, np.full(4, 1e-4), np.full(4, 2e-4),
            ...                   0, 0.01, 0.04)
            >>> stats.as_dict()["controller_p99_us"], stats.as_dict()["real_time_factor"]
            (100.0, 4.0)
        """
        controller = self.controller_time * 1e6
        cycle = self.cycle_time * 1e6
        return {
            "control_rate": self.control_rate, "physics_rate": self.physics_rate,
            "realtime": self.realtime, "cycles": self.cycles,
            "controller_p50_us": float(np.percentile(controller, 50)) if controller.size else 0.0,
            "controller_p99_us": float(np.percentile(controller, 99)) if controller.size else 0.0,
            "cycle_p50_us": float(np.percentile(cycle, 50)) if cycle.size else 0.0,
            "cycle_p99_us": float(np.percentile(cycle, 99)) if cycle.size else 0.0,
            "deadline_misses": self.deadline_misses,
            "misses_per_10k": self.misses_per_10k,
            "wall_time": self.wall_time, "sim_time": self.sim_time,
            "real_time_factor": self.real_time_factor, **self.extra,
        }


class SimulationLoop:
    """The retargeter driving the simulated robot: readings, control, physics.

    Args:
        simulation: The physics (:class:`Simulation`).
        retargeter: The :class:`~qpretarget.Retargeter` of the simulation's robot.
        control_rate: Control cycles per second [Hz]; the physics time step must divide
            its period.
        assist: An optional :class:`~qpretarget.sim.assist.GraspAssist`, attached to the
            retargeter's controller (:meth:`~qpretarget.sim.assist.GraspAssist.attach`)
            or applied to its command.
        realtime: Pace each cycle to the wall clock (an absolute schedule).
        spin: Paced, wait for each deadline by spinning on the clock instead of sleeping.
            It takes a whole core, but keeps it and its caches warm: on this project's
            2-core VMs a cycle after a sleep ran 2-3x slower (controller p50 313 against
            138 us at 500 Hz control; 400 against 4 deadline misses per 10^4 cycles).

    Raises:
        InvalidParameter: When the physics time step does not divide the control period.
    """

    def __init__(self, simulation: Simulation, retargeter: Retargeter, control_rate: float,
                 assist: GraspAssist | None = None, realtime: bool = False,
                 spin: bool = False):
        if not (math.isfinite(control_rate) and control_rate > 0):
            raise InvalidParameter(f"{{option}} must be a positive rate [Hz], got "
                                   f"{control_rate}.", parameter="control_rate")
        period = 1.0 / control_rate
        substeps = period / simulation.timestep
        if abs(substeps - round(substeps)) > 1e-6 or round(substeps) < 1:
            raise InvalidParameter(
                f"The physics step {simulation.timestep * 1e3:g} ms does not divide the "
                f"control period {period * 1e3:g} ms; choose a control rate that is the "
                "physics rate divided by a whole number ({option}).",
                parameter="control_rate")
        self.simulation = simulation
        self.retargeter = retargeter
        self.control_rate = float(control_rate)
        self.period = period
        self.substeps = int(round(substeps))
        self.assist = assist
        self.realtime = realtime
        self.spin = spin
        self._kinematics = mujoco.MjData(retargeter.robot.model)
        robot = retargeter.robot
        palm = mujoco.mj_id2name(robot.model, mujoco.mjtObj.mjOBJ_BODY, robot.hand_body_id)
        self._hand, self._palm = simulation.hand_geoms(palm or "")
        self._palm_body = simulation.model.body(palm).id
        # The assisted fingers' geoms, for their forces on the object.
        self._fingers = (None if assist is None else simulation.finger_geoms(
            assist.task.tip_bodies, self._palm_body))
        # The record's five columns (thumb first) the assisted fingers fill; a hand
        # without some finger leaves its column unpressed.
        self._finger_columns = (None if assist is None else
                                [FINGERS.index(finger) for finger in assist.task.fingers])

    def run(self, hpe_t: np.ndarray, keypoints: np.ndarray, duration: float | None = None,
            record: bool = True, progress: bool = False) -> tuple[LoopStats, dict[str, Any]]:
        """Run the loop over a recorded HPE stream from its first reading.

        The robot starts at the retargeter's configuration, held by its actuators.

        Args:
            hpe_t: Reading times [s] (N,).
            keypoints: Readings (N, 21, 3) [m] in the world (NaN frames are dropouts).
            duration: Simulated time [s] (default: to the last reading).
            record: Keep the per-cycle record (``t``, ``q``, ``ctrl``, ``qpos``,
                ``object_pos``, ``object_quat``, ``keypoints``, ``contacts``, ``command``;
                for the judge: ``hand_geoms`` and ``palm_contact``, the object's contacts
                with the hand, ``palm_distance`` [m] from the palm body's origin, and
                ``start_penetration`` [m], the object's deepest penetration at the start;
                with the assist, per finger: ``press_depth`` [m], how far inside the
                object its press asks the fingertip to go, and ``finger_force`` [N], the
                normal force the finger presses the object with).
            progress: Show a progress bar.

        Returns:
            The :class:`LoopStats` and the record (empty when ``record`` is False).
        """
        hpe_t = np.asarray(hpe_t, dtype=float)
        keypoints = np.asarray(keypoints, dtype=float)
        if hpe_t.ndim != 1 or keypoints.shape != (hpe_t.size, 21, 3) or hpe_t.size == 0:
            raise InvalidParameter(
                f"The stream needs times (N,) and keypoints (N, 21, 3); got {hpe_t.shape} and "
                f"{keypoints.shape}.")
        t0 = float(hpe_t[0])
        span = float(hpe_t[-1] - t0) if duration is None else float(duration)
        cycles = max(int(math.floor(span * self.control_rate + 1e-9)), 1)
        simulation, retargeter, assist = self.simulation, self.retargeter, self.assist
        model, data = simulation.model, simulation.data
        simulation.reset(retargeter.q)
        if assist is not None:
            assist.reset()
        nq = retargeter.robot.nq
        log: dict[str, Any] = {}
        if record:
            log = {"t": np.zeros(cycles), "q": np.zeros((cycles, nq)),
                   "ctrl": np.zeros((cycles, model.nu)), "qpos": np.zeros((cycles, model.nq)),
                   "object_pos": np.zeros((cycles, 3)), "object_quat": np.zeros((cycles, 4)),
                   "keypoints": np.full((cycles, 21, 3), np.nan),
                   "command": np.zeros((cycles, nq)), "contacts": np.zeros(cycles, dtype=int),
                   "assist_active": np.zeros((cycles, 5), dtype=bool),
                   "hand_geoms": np.zeros(cycles, dtype=int),
                   "palm_contact": np.zeros(cycles, dtype=bool),
                   "palm_distance": np.zeros(cycles),
                   "finger_force": np.zeros((cycles, 5)), "press_depth": np.zeros((cycles, 5)),
                   "start_penetration": simulation.object_contacts(
                       self._hand, self._palm).penetration}
        controller_time = np.zeros(cycles)
        cycle_time = np.zeros(cycles)
        misses = 0
        iterator = range(cycles)
        if progress:
            from tqdm import tqdm

            iterator = tqdm(iterator, desc="simulate", unit="cycle")
        tips = list(TIP_POINTS)
        next_reading = 0
        last_reading = np.full((21, 3), np.nan)
        started = time.perf_counter()
        for k in iterator:
            now = k * self.period
            begin = time.perf_counter()
            while next_reading < hpe_t.size and hpe_t[next_reading] - t0 <= now + 1e-9:
                frame = keypoints[next_reading]
                last_reading = frame
                retargeter.update(frame, float(hpe_t[next_reading]))
                next_reading += 1
            if assist is not None and assist.in_qp and retargeter.targets is not None:
                # In the controller's QP: the presses of this step are decided from where
                # the controller is and the targets it is about to track.
                assist.prepare(retargeter.q, self._tip_targets(tips), data.qpos,
                               self.period)
            q = retargeter.step(self.period)
            command = q
            if assist is not None and not assist.in_qp and retargeter.targets is not None:
                command = assist.command(q, self._tip_targets(tips), data.qpos,
                                         self.period)
            middle = time.perf_counter()
            simulation.command(command)
            simulation.step(self.substeps)
            end = time.perf_counter()
            controller_time[k] = middle - begin
            cycle_time[k] = end - begin
            if record:
                log["t"][k] = now + self.period
                log["q"][k] = data.qpos[simulation.trial.robot_qpos]
                log["ctrl"][k] = data.ctrl
                log["qpos"][k] = data.qpos
                log["object_pos"][k] = simulation.object_position
                log["object_quat"][k] = simulation.object_quat
                log["keypoints"][k] = last_reading
                log["command"][k] = command
                log["contacts"][k] = simulation.robot_object_contacts()
                touching = simulation.object_contacts(self._hand, self._palm)
                log["hand_geoms"][k] = touching.hand_geoms
                log["palm_contact"][k] = touching.palm
                log["palm_distance"][k] = float(np.linalg.norm(
                    data.xpos[self._palm_body] - log["object_pos"][k]))
                if assist is not None and self._fingers is not None:
                    columns = self._finger_columns
                    log["assist_active"][k, columns] = assist.task.active
                    log["press_depth"][k, columns] = assist.task.press_depths()
                    log["finger_force"][k, columns] = simulation.finger_forces(self._fingers)
            if self.realtime:
                # An absolute schedule: cycle k ends at started + (k + 1) T_c, so a late
                # wake-up is made up by the next cycles instead of adding up.
                # (loop_rate_limiters.RateLimiter starts each period when its sleep ends:
                # measured here, its oversleeps added up to a real-time factor of 0.92 at
                # 500 Hz.)
                deadline = started + (k + 1) * self.period
                slack = deadline - time.perf_counter()
                if slack <= 0.0:
                    misses += 1
                elif self.spin:
                    while time.perf_counter() < deadline:
                        pass
                else:
                    time.sleep(slack)
            elif cycle_time[k] > self.period:
                misses += 1
        wall = time.perf_counter() - started
        stats = LoopStats(self.control_rate, 1.0 / simulation.timestep, self.realtime,
                          controller_time, cycle_time, misses, wall, cycles * self.period)
        return stats, log

    def _tip_targets(self, tips: list[int]) -> np.ndarray:
        """The human fingertip targets in the world (5, 3): the hand-frame targets placed
        in the frame the controller tracks them in."""
        retargeter = self.retargeter
        targets = retargeter.targets
        assert targets is not None  # the loop asks only once a reading has come
        controller = retargeter.controller
        data = self._kinematics
        retargeter.robot.forward(data, retargeter.q)
        if controller.point_frame == "world":
            origin, axes = controller.target_frame(data)
        else:
            origin, axes = retargeter.robot.hand_pose(data)
        return origin + targets.hand_points[tips] @ axes.T
