"""Controllers behind one interface: the CLIK baseline and the QP controllers.

* :mod:`.clik`: the paper's baseline (:mod:`.pseudo_inverse` holds its equations);
* :mod:`.weighted` (``qp-weighted``), :mod:`.hierarchy` (``qp-hierarchy``) and
  :mod:`.mink_reference` (``mink-ik``), sharing :mod:`.qp_controller`, with the
  hold-or-project policy of :mod:`.safety`.

Example:
    >>> from qpretarget.control import CONTROLLERS
    >>> sorted(name for name in CONTROLLERS if name.startswith("clik"))
    ['clik-augmented', 'clik-prioritized', 'clik-single']
"""

from .base import CONTROLLERS as CONTROLLERS
from .base import Controller as Controller
from .base import ControllerStats as ControllerStats
from .base import Setting as Setting
from .base import controller_config_class as controller_config_class
from .base import make_controller as make_controller
from .base import register_controller as register_controller
from .clik import AugmentedTaskCLIK as AugmentedTaskCLIK
from .clik import CLIKConfig as CLIKConfig
from .clik import CLIKController as CLIKController
from .clik import PrioritizedTaskCLIK as PrioritizedTaskCLIK
from .clik import SingleTaskCLIK as SingleTaskCLIK
from .hierarchy import HierarchicalQP as HierarchicalQP
from .hierarchy import HierarchyConfig as HierarchyConfig
from .mink_reference import MinkIK as MinkIK
from .pseudo_inverse import JointLimitWeighting as JointLimitWeighting
from .pseudo_inverse import damped_weighted_pseudo_inverse as damped_weighted_pseudo_inverse
from .pseudo_inverse import joint_limit_criterion as joint_limit_criterion
from .pseudo_inverse import joint_limit_gradient as joint_limit_gradient
from .pseudo_inverse import prioritized_solution as prioritized_solution
from .qp_controller import QPConfig as QPConfig
from .qp_controller import QPController as QPController
from .task_list import TaskLevels as TaskLevels
from .task_list import TaskList as TaskList
from .weighted import WeightedQP as WeightedQP

__all__ = [
    "CONTROLLERS",
    "AugmentedTaskCLIK",
    "CLIKConfig",
    "CLIKController",
    "Controller",
    "ControllerStats",
    "HierarchicalQP",
    "HierarchyConfig",
    "JointLimitWeighting",
    "MinkIK",
    "PrioritizedTaskCLIK",
    "QPConfig",
    "QPController",
    "Setting",
    "SingleTaskCLIK",
    "TaskLevels",
    "TaskList",
    "WeightedQP",
    "controller_config_class",
    "damped_weighted_pseudo_inverse",
    "joint_limit_criterion",
    "joint_limit_gradient",
    "make_controller",
    "prioritized_solution",
    "register_controller",
]
