"""Argument checks shared by the tasks (costs, targets, rotations)."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from ..exceptions import InvalidRotation, InvalidTarget, InvalidTaskDefinition

#: Largest deviation from orthonormality accepted for a target rotation matrix.
ROTATION_TOLERANCE = 1e-6


def cost_vector(cost: npt.ArrayLike, size: int, owner: str, what: str = "cost") -> np.ndarray:
    """Return ``cost`` as a non-negative vector of length ``size`` (a scalar is broadcast)."""
    array = np.atleast_1d(np.asarray(cost, dtype=float))
    if array.ndim != 1 or array.shape[0] not in (1, size):
        raise InvalidTaskDefinition(
            f"{owner} {what} must be a scalar or a vector of shape ({size},), "
            f"got shape {array.shape}."
        )
    if not np.all(np.isfinite(array)) or np.any(array < 0.0):
        raise InvalidTaskDefinition(f"{owner} {what} must be finite and >= 0, got {array}.")
    return np.broadcast_to(array, (size,)).copy()


def point_target(position: npt.ArrayLike, owner: str) -> np.ndarray:
    """Return a target position as a finite float vector of shape (3,) [m]."""
    array = np.asarray(position, dtype=float)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise InvalidTarget(
            f"{owner} target must be three finite numbers [m], got {np.asarray(position)!r}."
        )
    return array.copy()


def rotation_target(rotation: npt.ArrayLike, owner: str) -> np.ndarray:
    """Return a target rotation as a (3, 3) matrix; accepts a matrix or a wxyz quaternion."""
    array = np.asarray(rotation, dtype=float)
    if not np.all(np.isfinite(array)):
        raise InvalidTarget(f"{owner} target rotation holds NaN or infinity.")
    if array.shape == (4,):
        norm = float(np.linalg.norm(array))
        if norm < 1e-9:
            raise InvalidTarget(f"{owner} target quaternion (w, x, y, z) has zero norm.")
        w, x, y, z = array / norm
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
    if array.shape != (3, 3):
        raise InvalidTarget(
            f"{owner} target rotation must be a (3, 3) matrix or a (w, x, y, z) quaternion, "
            f"got shape {array.shape}."
        )
    if (np.max(np.abs(array.T @ array - np.eye(3))) > ROTATION_TOLERANCE
            or np.linalg.det(array) < 0.0):
        raise InvalidRotation(
            f"{owner} target rotation is not a proper rotation matrix (orthonormal, det +1); "
            "orthonormalise it (e.g. scipy.spatial.transform.Rotation.from_matrix) first."
        )
    return array.copy()


def gain_value(gain: float, owner: str) -> float:
    """Return a task gain as a float in [0, 1] (mink's range)."""
    value = float(gain)
    if not 0.0 <= value <= 1.0:
        raise InvalidTaskDefinition(f"{owner} gain must be in [0, 1], got {gain!r}.")
    return value


def lm_damping_value(lm_damping: float, owner: str) -> float:
    """Return a Levenberg-Marquardt damping as a finite float >= 0."""
    value = float(lm_damping)
    if not (np.isfinite(value) and value >= 0.0):
        raise InvalidTaskDefinition(
            f"{owner} lm_damping must be a finite number >= 0, got {lm_damping!r}.")
    return value
