"""Kinematic tasks (``mink.Task`` subclasses) for hand retargeting, plus mink's posture task."""

from mink import PostureTask as PostureTask

from .coupling_law import CouplingLaw as CouplingLaw
from .coupling_law import JointEqualityLaws as JointEqualityLaws
from .coupling_law import LinearCouplingLaw as LinearCouplingLaw
from .coupling_law import PolynomialCouplingLaw as PolynomialCouplingLaw
from .dip_task import DipTask as DipTask
from .fingertip_task import FingertipTask as FingertipTask
from .grasp_assist_task import GraspAssistTask as GraspAssistTask
from .keypoint_position_task import FingerPointTask as FingerPointTask
from .keypoint_position_task import KeypointPositionTask as KeypointPositionTask
from .palm_pose_task import PalmPoseTask as PalmPoseTask
from .tendon_coupling_task import TendonCouplingTask as TendonCouplingTask
from .tendon_coupling_task import fixed_tendon_pairs as fixed_tendon_pairs

__all__ = [
    "CouplingLaw",
    "DipTask",
    "FingerPointTask",
    "FingertipTask",
    "JointEqualityLaws",
    "GraspAssistTask",
    "KeypointPositionTask",
    "LinearCouplingLaw",
    "PalmPoseTask",
    "PolynomialCouplingLaw",
    "PostureTask",
    "TendonCouplingTask",
    "fixed_tendon_pairs",
]
