"""qpretarget: retarget human hand keypoints to a dexterous robot hand on an arm.

Example:
    >>> import qpretarget
    >>> retargeter = qpretarget.Retargeter("shadow_hand", controller="clik-prioritized")
    >>> retargeter.robot.nq
    24
"""

__version__ = "0.1.0"

# First, before the slow imports: in the command's process, a Ctrl-C while it starts
# ends it quietly (the module does it when imported; nothing changes elsewhere).
from . import _startup  # noqa: F401
from .exceptions import QPRetargetError, QPRetargetWarning
from .models import KeypointMap, RobotModel, load_model
from .results import RetargetResult
from .retarget import Retargeter
from .solvers import HierarchicalIKSolver, IKSolver, solve_hierarchy, solve_ik
from .targets import Targets

__all__ = [
    "HierarchicalIKSolver",
    "IKSolver",
    "KeypointMap",
    "QPRetargetError",
    "QPRetargetWarning",
    "RetargetResult",
    "Retargeter",
    "RobotModel",
    "Targets",
    "__version__",
    "load_model",
    "solve_hierarchy",
    "solve_ik",
]
