"""Coupling laws J1 = f(J2) for :class:`~qpretarget.tasks.TendonCouplingTask`."""

from __future__ import annotations

import abc
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ..exceptions import InvalidParameter
from ..models import JointCoupling, joint_equality_slope, joint_equality_target


class CouplingLaw(abc.ABC):
    """A law :math:`q_{J1} = f(q_{J2})` [rad] and its derivative :math:`f'` [rad/rad].

    Subclasses implement :meth:`value` and :meth:`derivative`, both element-wise on
    arrays of J2 angles, so one law serves every finger at once.
    """

    @abc.abstractmethod
    def value(self, q_j2: npt.ArrayLike) -> np.ndarray:
        """J1 angle [rad] the law asks for at the J2 angle(s) ``q_j2`` [rad]."""

    @abc.abstractmethod
    def derivative(self, q_j2: npt.ArrayLike) -> np.ndarray:
        """Derivative :math:`df/dq_{J2}` [rad/rad] at ``q_j2``."""


@dataclass(frozen=True)
class LinearCouplingLaw(CouplingLaw):
    r"""Linear law :math:`q_{J1} = r\, q_{J2} + c`.

    The default ``ratio=1, offset=0`` is the equal split that the Menagerie model's fixed
    tendons (J0 = J1 + J2) assume; the real hand does not move that way
    (mujoco_menagerie#132), so change the ratio or use another law to match it.

    Attributes:
        ratio: :math:`r` [rad/rad].
        offset: :math:`c` [rad].

    Example:
        >>> law = LinearCouplingLaw(ratio=0.5, offset=0.1)
        >>> law.value([0.0, 1.0]), law.derivative([0.0, 1.0])
        (array([0.1, 0.6]), array([0.5, 0.5]))
    """

    ratio: float = 1.0
    offset: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.ratio) and np.isfinite(self.offset)):
            raise InvalidParameter(
                f"LinearCouplingLaw needs a finite ratio and offset, got {self.ratio}, "
                f"{self.offset}.")

    def value(self, q_j2: npt.ArrayLike) -> np.ndarray:
        """J1 angle [rad] at ``q_j2`` [rad]."""
        return self.ratio * np.asarray(q_j2, dtype=float) + self.offset

    def derivative(self, q_j2: npt.ArrayLike) -> np.ndarray:
        """The constant ratio [rad/rad], shaped like ``q_j2``."""
        return np.full(np.shape(q_j2), float(self.ratio))


@dataclass(frozen=True)
class PolynomialCouplingLaw(CouplingLaw):
    r"""Polynomial law :math:`q_{J1} = \sum_k c_k\, q_{J2}^k` (coefficients lowest first).

    Fit it to recorded J1/J2 pairs of a real hand (``numpy.polynomial.polynomial.polyfit``
    gives the coefficients in this order). A law that keeps J1 near zero until J2 nears
    its limit, as the real Shadow hand does (mujoco_menagerie#132), is a steep polynomial
    such as ``(0, 0, 0, 0.4)``; the exact "J2 first, then J1" motion is not a function of
    J2 and cannot be written as one.

    Attributes:
        coefficients: :math:`(c_0, c_1, \dots)`, :math:`c_k` in [rad^(1-k)].

    Example:
        >>> law = PolynomialCouplingLaw((0.0, 0.2, 0.5))
        >>> law.value(2.0), law.derivative(2.0)
        (array(2.4), array(2.2))
    """

    coefficients: Sequence[float] = (0.0, 1.0)

    def __post_init__(self) -> None:
        coefficients = tuple(float(c) for c in self.coefficients)
        if not coefficients or not np.all(np.isfinite(coefficients)):
            raise InvalidParameter(
                "PolynomialCouplingLaw needs at least one finite coefficient, lowest order "
                f"first; got {self.coefficients!r}.")
        object.__setattr__(self, "coefficients", coefficients)

    def value(self, q_j2: npt.ArrayLike) -> np.ndarray:
        """J1 angle [rad] at ``q_j2`` [rad]."""
        return np.asarray(np.polynomial.polynomial.polyval(
            np.asarray(q_j2, dtype=float), self.coefficients))

    def derivative(self, q_j2: npt.ArrayLike) -> np.ndarray:
        """Derivative [rad/rad] at ``q_j2``."""
        slope = np.polynomial.polynomial.polyder(self.coefficients)
        return np.asarray(np.polynomial.polynomial.polyval(
            np.asarray(q_j2, dtype=float), slope))


class JointEqualityLaws(CouplingLaw):
    r"""The laws of a model's own joint equalities (MJCF ``<equality><joint>``, URDF
    ``<mimic>``), one per coupled pair, as one law evaluated for all pairs at once:
    :math:`q_{f,i} = q_{f0,i} + p_i(q_{l,i} - q_{l0,i})`, MuJoCo's ``polycoef`` quartic
    :math:`p_i` (:func:`~qpretarget.models.joint_equality_target`).

    Unlike the element-wise laws, ``value`` and ``derivative`` take the leaders' positions
    of every pair, in the order of ``couplings`` (last axis of length ``len(couplings)``).
    With it a :class:`~qpretarget.tasks.TendonCouplingTask` states a model's joint
    equalities from ``q`` alone: the rows of mink's ``EqualityConstraintTask``, which
    reads them from MuJoCo's constraint arrays (a mask and a dense copy of the constraint
    Jacobian at every solve).

    Example:
        >>> from qpretarget.models import JointCoupling
        >>> laws = JointEqualityLaws([JointCoupling(1, 0, (0.1, 2.0, 0.0, 0.0, 0.0)),
        ...                           JointCoupling(3, 2, (0.0, 0.5, 0.0, 0.0, 0.0))])
        >>> laws.value([0.5, 0.5]), laws.derivative([0.5, 0.5])
        (array([1.1 , 0.25]), array([2. , 0.5]))
    """

    def __init__(self, couplings: Sequence[JointCoupling]) -> None:
        self.couplings = tuple(couplings)
        self._polycoef = np.array([c.polycoef for c in self.couplings], dtype=float).T
        self._leader_zero = np.array([c.leader_zero for c in self.couplings], dtype=float)
        self._follower_zero = np.array([c.follower_zero for c in self.couplings],
                                       dtype=float)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({list(self.couplings)!r})"

    def value(self, q_j2: npt.ArrayLike) -> np.ndarray:
        """The followers' positions [rad or m] at the leaders' positions ``q_j2``."""
        return joint_equality_target(np.asarray(q_j2, dtype=float), self._polycoef,
                                     self._leader_zero, self._follower_zero)

    def derivative(self, q_j2: npt.ArrayLike) -> np.ndarray:
        """:math:`dq_f/dq_l` per pair at ``q_j2``."""
        return joint_equality_slope(np.asarray(q_j2, dtype=float), self._polycoef,
                                    self._leader_zero)
