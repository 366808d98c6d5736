"""Kinematic limits (``mink.Limit`` subclasses) for hand retargeting, plus mink's own.

mink's ``ConfigurationLimit`` bounds the step Δq by the joint ranges [rad or m];
``VelocityLimit`` takes limits in [rad/s] (hinge) or [m/s] (slide) and bounds
|Δq| <= v_max dt.
"""

from mink import ConfigurationLimit as ConfigurationLimit
from mink import Constraint as Constraint
from mink import Limit as Limit
from mink import VelocityLimit as VelocityLimit

from .finger_collision import FingerCollisionLimit as FingerCollisionLimit
from .finger_collision import finger_collision_pairs as finger_collision_pairs
from .finger_collision import finger_geoms as finger_geoms
from .joint_position_box import JointPositionBoxLimit as JointPositionBoxLimit
from .joint_position_box import joint_position_box as joint_position_box

__all__ = [
    "ConfigurationLimit",
    "Constraint",
    "FingerCollisionLimit",
    "JointPositionBoxLimit",
    "Limit",
    "VelocityLimit",
    "finger_collision_pairs",
    "finger_geoms",
    "joint_position_box",
]
