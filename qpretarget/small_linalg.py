"""Linear algebra of 3-vectors and 3x3 matrices written out, for the path every HPE
reading takes.

numpy's general routines (``np.cross``, ``np.linalg.det``, ``np.linalg.norm``) check and
dispatch for arrays of any shape, which costs more than the arithmetic of one 3-vector:
at 30 readings a second it does not matter, in a loop that pre-processes every reading
in a few tens of microseconds it does. Each function here is the textbook formula.

Example:
    >>> import numpy as np
    >>> determinant_3x3(np.diag([1.0, 2.0, 3.0])), cross_3(np.eye(3)[0], np.eye(3)[1])
    (6.0, array([0., 0., 1.]))
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["cross_3", "determinant_3x3", "norm_3"]


def determinant_3x3(matrix: np.ndarray) -> float:
    """The determinant of a 3x3 matrix, by the rule of Sarrus.

    Example:
        >>> determinant_3x3(np.array([[0.0, 1, 0], [1, 0, 0], [0, 0, 1]]))
        -1.0
    """
    (a, b, c), (e, f, g), (h, i, j) = matrix.tolist()
    return a * (f * j - g * i) - b * (e * j - g * h) + c * (e * i - f * h)


def cross_3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The cross product of two 3-vectors.

    Example:
        >>> cross_3(np.array([0.0, 1, 0]), np.array([0.0, 0, 1]))
        array([1., 0., 0.])
    """
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                     a[0] * b[1] - a[1] * b[0]])


def norm_3(vector: np.ndarray) -> float:
    """The Euclidean length of a 3-vector.

    Example:
        >>> norm_3(np.array([3.0, 4.0, 0.0]))
        5.0
    """
    return math.sqrt(float(vector @ vector))
