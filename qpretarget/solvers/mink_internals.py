"""Every private name of mink that qpretarget reads, each with a fallback to mink's public API.

The fast routes of :mod:`qpretarget.solvers.rows` read four names of mink 1.3 that are not
its public API (:class:`PrivateNames`). Each is read here and nowhere else, and each
has a stand-in built from public names (``mink.SE3``, ``mink.get_freejoint_dims``,
``mujoco.mj_name2id``, the model's own arrays) that gives the same numbers: a mink
without one of them is slower on that route, not wrong. Which of the two is used is
decided once, where a solver is built, never at each solve.

Example:
    >>> import mink
    >>> from qpretarget.models import load_model
    >>> robot = load_model("shadow_hand")
    >>> configuration = mink.Configuration(robot.model, robot.initial_q())
    >>> posture = mink.PostureTask(robot.model, cost=1.0)
    >>> posture_leaves_dofs_out(posture, robot.model)
    False
    >>> frame_id_lookup(configuration)(0, "body")
    0
"""

from __future__ import annotations

import dataclasses
import importlib
import os
from collections.abc import Callable
from typing import Any

import mink
import mujoco
import numpy as np
from mink import constants as mink_constants
from mink import exceptions as mink_exceptions

#: What a private name that is missing reads as (None is a value of ``_v_ids``).
_MISSING = object()


@dataclasses.dataclass(frozen=True)
class PrivateNames:
    """The private names of mink that qpretarget reads (those of mink 1.3), in one place.

    Attributes:
        lie_operations: mink's compiled SE(3) module; without it (or with
            ``MINK_DISABLE_NATIVE`` set, when mink itself computes in Python),
            :class:`PublicLieOperations` (``mink.SE3``).
        resolve_frame_id: ``mink.Configuration``'s memoised frame lookup; without it,
            :class:`FrameIds` (``mujoco.mj_name2id``, memoised).
        posture_excluded_dofs: ``mink.PostureTask``'s free-joint dofs that the posture
            leaves out (None when none); without it, ``mink.get_freejoint_dims``.
        limited_ball_joints: ``mink.ConfigurationLimit``'s qpos addresses of the limited
            ball joints; without it, the model's limited ball joints.

    Example:
        >>> PRIVATE_NAMES.posture_excluded_dofs
        '_v_ids'
    """

    lie_operations: str = "mink.lie._lie_ops_c"
    resolve_frame_id: str = "_resolve_frame_id"
    posture_excluded_dofs: str = "_v_ids"
    limited_ball_joints: str = "_ball_qposadr"


#: The names read; a test replaces them with names mink does not have, to run every fallback.
PRIVATE_NAMES = PrivateNames()


class PublicLieOperations:
    """The SE(3) operations the frame rows need, with mink's public ``SE3`` and ``SO3``.

    The same functions, on the same ``wxyz_xyz`` arrays, as mink's compiled module: they
    are what mink's Python route computes when that module is missing, so the rows match
    ``mink.FrameTask``'s own in either case (to rounding).

    Example:
        >>> identity = np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        >>> shifted = np.array([1.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0])
        >>> PublicLieOperations.se3_rminus(shifted, identity).round(12).tolist()
        [0.1, 0.0, 0.0, 0.0, 0.0, 0.0]
    """

    @staticmethod
    def xmat_xpos_to_wxyz_xyz(xmat: np.ndarray, xpos: np.ndarray) -> np.ndarray:
        """A MuJoCo frame (row-major rotation, position) as ``wxyz_xyz``."""
        return mink.SE3.from_rotation_and_translation(
            rotation=mink.SO3.from_matrix(xmat.reshape(3, 3)), translation=xpos).wxyz_xyz

    @staticmethod
    def se3_rminus(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        r""":math:`\log(b^{-1} a)`, the twist from ``b`` to ``a``."""
        return mink.SE3(wxyz_xyz=a).minus(mink.SE3(wxyz_xyz=b))

    @staticmethod
    def se3_inverse_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        r""":math:`a^{-1} b` as ``wxyz_xyz``."""
        return (mink.SE3(wxyz_xyz=a).inverse() @ mink.SE3(wxyz_xyz=b)).wxyz_xyz

    @staticmethod
    def se3_jlog(a: np.ndarray) -> np.ndarray:
        """The right Jacobian of the logarithm at ``a`` (6x6)."""
        return mink.SE3(wxyz_xyz=a).jlog()


def lie_operations() -> Any:
    """mink's compiled SE(3) operations, or :class:`PublicLieOperations` without them.

    ``MINK_DISABLE_NATIVE`` (mink's own switch) makes mink compute in Python, and so the
    public operations are used then too.

    Example:
        >>> hasattr(lie_operations(), "se3_jlog")
        True
    """
    if os.environ.get("MINK_DISABLE_NATIVE", ""):
        return PublicLieOperations
    try:
        return importlib.import_module(PRIVATE_NAMES.lie_operations)
    except ImportError:
        return PublicLieOperations


class FrameIds:
    """Frame ids by (name or id, frame type), looked up with ``mujoco.mj_name2id`` and kept.

    Refuses what mink refuses, with mink's errors (``UnsupportedFrame``, ``InvalidFrame``).

    Example:
        >>> from qpretarget.models import load_model
        >>> model = load_model("shadow_hand").model
        >>> frame_ids = FrameIds(model)
        >>> site = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_SITE, 0)
        >>> frame_ids(site, "site"), frame_ids(0, "site")
        (0, 0)
    """

    def __init__(self, model: mujoco.MjModel):
        self.model = model
        self._ids: dict[tuple[str | int, str], int] = {}

    def __call__(self, frame_name: str | int, frame_type: str) -> int:
        key = (frame_name, frame_type)
        found = self._ids.get(key)
        if found is None:
            found = self._ids[key] = self._resolve(frame_name, frame_type)
        return found

    def _resolve(self, frame_name: str | int, frame_type: str) -> int:
        model = self.model
        if frame_type not in mink_constants.SUPPORTED_FRAMES:
            raise mink_exceptions.UnsupportedFrame(frame_type, mink_constants.SUPPORTED_FRAMES)
        if isinstance(frame_name, str):
            frame_id = mujoco.mj_name2id(model, mink_constants.FRAME_TO_ENUM[frame_type],
                                         frame_name)
            if frame_id == -1:
                raise mink_exceptions.InvalidFrame(frame_name, frame_type, model)
            return int(frame_id)
        frame_id = int(frame_name)
        if not 0 <= frame_id < getattr(model, mink_constants.FRAME_TO_COUNT_ATTR[frame_type]):
            raise mink_exceptions.InvalidFrame(frame_id, frame_type, model)
        return frame_id


def frame_id_lookup(configuration: mink.Configuration) -> Callable[[str | int, str], int]:
    """The frame lookup of ``configuration``: mink's own memoised one, else :class:`FrameIds`.

    Example:
        >>> from qpretarget.models import load_model
        >>> configuration = mink.Configuration(load_model("shadow_hand").model)
        >>> frame_id_lookup(configuration)(0, "geom")
        0
    """
    lookup = getattr(configuration, PRIVATE_NAMES.resolve_frame_id, None)
    return lookup if callable(lookup) else FrameIds(configuration.model)


def posture_leaves_dofs_out(task: mink.PostureTask, model: mujoco.MjModel) -> bool:
    """Whether a ``mink.PostureTask`` leaves some dofs out (a free joint's, on ``model``).

    Example:
        >>> from qpretarget.models import load_model
        >>> model = load_model("shadow_hand").model
        >>> posture_leaves_dofs_out(mink.PostureTask(model, cost=1.0), model)
        False
    """
    excluded = getattr(task, PRIVATE_NAMES.posture_excluded_dofs, _MISSING)
    if excluded is _MISSING:
        return len(mink.get_freejoint_dims(model)[1]) > 0
    return excluded is not None


def limits_ball_joints(limit: mink.ConfigurationLimit) -> bool:
    """Whether a ``mink.ConfigurationLimit`` limits a ball joint (rows, not box bounds).

    Example:
        >>> from qpretarget.models import load_model
        >>> limits_ball_joints(mink.ConfigurationLimit(load_model("shadow_hand").model))
        False
    """
    addresses: Any = getattr(limit, PRIVATE_NAMES.limited_ball_joints, _MISSING)
    if addresses is _MISSING:
        model = limit.model
        balls = model.jnt_type == mujoco.mjtJoint.mjJNT_BALL
        return bool(np.any(balls & (model.jnt_limited != 0)))
    return len(addresses) > 0
