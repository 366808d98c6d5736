"""DIP task: the secondary point of each finger (the IP joint for the thumb)."""

from __future__ import annotations

from ..keypoints import DIP_INDICES
from ..models import RobotModel
from .keypoint_position_task import FingerPointTask


class DipTask(FingerPointTask):
    r"""Drive the DIP joint of one finger (the thumb's IP joint) to a target point.

    A :class:`KeypointPositionTask` on ``DIP_INDICES[finger]`` (MediaPipe 3, 7, 11, 15, 19):

    .. math::

        e(q) = p_{dip}(q) - p^*_{dip} \quad [\mathrm{m}], \qquad
        J(q) = \partial p_{dip} / \partial q \quad [\mathrm{m}/\mathrm{rad}]

    in the hand (default) or world frame. The cost is in [cost]/[m]. The DIP point sits
    on the J1 axis (the distal joint), so J1 barely moves it: use it together with the
    fingertip task, whose error J1 does change.

    On a robot whose map gives the finger no DIP, the task drives the mapped point
    nearest below the tip instead (:meth:`~qpretarget.models.RobotModel.secondary_point`:
    the PIP or the thumb MCP that dex-retargeting's configs name beside the tips), so that
    every point a map names is tracked.

    Attributes:
        finger: ``"thumb"``, ``"index"``, ``"middle"``, ``"ring"`` or ``"little"``.

    Example:
        >>> from qpretarget.models import load_model
        >>> robot = load_model("shadow_hand")
        >>> DipTask(robot, "thumb").keypoint_name
        'thumb_ip'
        >>> DipTask(robot, "index", frame="world").keypoint_name
        'index_dip'
    """

    finger_points = DIP_INDICES

    @classmethod
    def point_of(cls, robot: RobotModel, finger: str) -> int:
        """The finger's DIP, or where the map gives none its secondary point."""
        point = robot.secondary_point(finger)
        return cls.finger_points[finger] if point is None else point
