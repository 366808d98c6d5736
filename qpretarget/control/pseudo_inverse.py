"""Damped weighted pseudo-inverses, joint-limit weighting and task prioritization (pure numpy).

These are the numerical pieces of the paper's closed-loop IK baseline (Sec. III-D/E,
eq. 12-17, Algorithm 1), with the corrections of ``paper-notes.md`` items 1-4, and the
variants of the authors' released code beside them: :func:`as_coded_prioritized_solution`
(item 14), :class:`TowardMiddleWeighting` (item 15) and :func:`adaptive_damping` (item 12).

Example:
    >>> import numpy as np
    >>> J = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    >>> np.round(damped_weighted_pseudo_inverse(J) @ np.array([1.0, 1.0]), 3)
    array([1. , 0.5, 0. ])
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np

from ..exceptions import InvalidParameter

#: Relative singular-value cut-off of the undamped pseudo-inverses (damping 0) and of the
#: null-space projectors: singular values below ``rtol`` times the Jacobian's scale count as
#: zero (its largest singular value; for a projected Jacobian, the unprojected one's norm).
DEFAULT_RTOL = 1e-10

#: Distances to a joint limit are clipped to this fraction of the joint range before they
#: enter the joint-limit criterion, so that H and its gradient stay finite at or beyond a
#: limit (the controllers clamp into the limits, so q may sit exactly on one). At this
#: distance |dH/dq| is about 2.5e11 / range, a weight that freezes the joint numerically
#: while keeping every product finite in float64.
DEFAULT_LIMIT_EPS = 1e-6


def _as_weight_factor(joint_weights: np.ndarray | None, n: int) -> np.ndarray | None:
    """Return L^-T for W1 = L L^T: a (n,) vector for diagonal W1, else a (n, n) matrix."""
    if joint_weights is None:
        return None
    weights = np.asarray(joint_weights, dtype=float)
    if weights.shape == (n,):
        if not np.all(weights > 0.0) or not np.all(np.isfinite(weights)):
            raise InvalidParameter(
                "joint_weights must be finite and positive (W1 is positive definite); got "
                f"min {weights.min():.3g}. Use 1 for an unweighted joint.")
        return 1.0 / np.sqrt(weights)
    if weights.shape == (n, n):
        try:
            factor = np.linalg.cholesky(weights)
        except np.linalg.LinAlgError as error:
            raise InvalidParameter(
                "joint_weights as a matrix must be symmetric positive definite (W1 in eq. 12); "
                "pass a (n,) vector of positive weights for a diagonal W1.") from error
        # L^-T by a triangular solve of L^T X = I (W1 is small: n <= the finger's joints).
        return np.linalg.solve(factor.T, np.eye(n))
    raise InvalidParameter(
        f"joint_weights must have shape ({n},) or ({n}, {n}) for a Jacobian with {n} columns, "
        f"got {weights.shape}.")


def _scale_columns(jacobian: np.ndarray, factor: np.ndarray | None) -> np.ndarray:
    """Return J L^-T (the Jacobian in the weighted coordinates y = L^T qdot)."""
    if factor is None:
        return jacobian
    if factor.ndim == 1:
        return jacobian * factor
    return jacobian @ factor


def _unscale(y: np.ndarray, factor: np.ndarray | None) -> np.ndarray:
    """Return qdot = L^-T y (back from the weighted coordinates)."""
    if factor is None:
        return y
    if factor.ndim == 1:
        return (factor * y.T).T
    return factor @ y


def _check_damping(damping: float) -> float:
    damping = float(damping)
    if not np.isfinite(damping) or damping < 0.0:
        raise InvalidParameter(
            f"damping must be finite and >= 0 [task units, e.g. m], got {damping}. Use 0 for "
            "the undamped pseudo-inverse (eq. 13) and e.g. 1e-2 m near singularities.")
    return damping


def _damped_pinv_unweighted(jacobian: np.ndarray, damping: float, rtol: float) -> np.ndarray:
    """J^T (J J^T + damping^2 I)^-1, or the truncated Moore-Penrose inverse for damping 0."""
    m = jacobian.shape[0]
    if damping > 0.0:
        gram = jacobian @ jacobian.T
        gram[np.diag_indices(m)] += damping * damping
        # J J^T + damping^2 I is symmetric positive definite: solve instead of inverting.
        return np.linalg.solve(gram, jacobian).T
    # Undamped: J J^T is singular for a rank-deficient J, so use the SVD, which gives
    # the minimum-norm least-squares inverse and is finite for every J.
    return np.linalg.pinv(jacobian, rcond=rtol)


def damped_weighted_pseudo_inverse(jacobian: np.ndarray,
                                   joint_weights: np.ndarray | None = None,
                                   damping: float = 0.0,
                                   rtol: float = DEFAULT_RTOL) -> np.ndarray:
    r"""Damped weighted pseudo-inverse of a task Jacobian (eq. 12, corrected).

    .. math::

        J^* = W_1^{-1} J^T \left(J W_1^{-1} J^T + W_2\right)^{-1},
        \qquad W_2 = \lambda^2 I_m

    ``paper-notes.md`` item 1: the paper swaps the sizes; here :math:`W_1` weighs the
    :math:`n` joints (:math:`n \times n`) and :math:`W_2` damps the :math:`m` task rows
    (:math:`m \times m`). :math:`\dot q = J^* v` minimises

    .. math::

        \|J \dot q - v\|^2 + \lambda^2\, \dot q^T W_1 \dot q,

    so :math:`\lambda` has the unit [task unit / joint unit], e.g. [m/rad] for a point
    task, and :math:`W_2` is in [m²]. With :math:`\lambda = 0` and :math:`W_1 = I` this
    is the Moore-Penrose inverse :math:`J^T (J J^T)^{-1}` of eq. 13 (for a full-row-rank
    :math:`J`); for :math:`\lambda = 0` it is computed from the SVD of
    :math:`J W_1^{-1/2}` with the relative cut-off ``rtol``, so it stays finite for a
    singular :math:`J` (the weighted minimum-norm least-squares inverse).

    Args:
        jacobian: Task Jacobian, shape (m, n) [task unit / joint unit].
        joint_weights: :math:`W_1`: a (n,) vector of positive weights (diagonal) or a
            symmetric positive definite (n, n) matrix; None for the identity [-].
        damping: :math:`\lambda \ge 0` [task unit / joint unit].
        rtol: Relative singular-value cut-off used when ``damping`` is 0 [-].

    Returns:
        :math:`J^*`, shape (n, m).

    Raises:
        InvalidParameter: For a negative damping or weights that are not positive definite.

    Example:
        >>> import numpy as np
        >>> J = np.array([[1.0, 1.0]])
        >>> damped_weighted_pseudo_inverse(J, joint_weights=np.array([1.0, 3.0]))
        array([[0.75],
               [0.25]])
    """
    jacobian = np.asarray(jacobian, dtype=float)
    if jacobian.ndim != 2:
        raise InvalidParameter(f"jacobian must be 2-D (m, n), got shape {jacobian.shape}.")
    damping = _check_damping(damping)
    factor = _as_weight_factor(joint_weights, jacobian.shape[1])
    scaled = _scale_columns(jacobian, factor)
    # In y = L^T qdot the weighted problem is unweighted: J* = L^-T (J L^-T)^*.
    return _unscale(_damped_pinv_unweighted(scaled, damping, rtol), factor)


def joint_limit_criterion(q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                          eps: float = DEFAULT_LIMIT_EPS) -> float:
    r"""Joint-limit performance criterion of Chan & Dubey (1995) (``paper-notes.md`` item 2).

    .. math::

        H(q) = \sum_i \frac{(q_{i,max} - q_{i,min})^2}{4 (q_{i,max} - q_i)(q_i - q_{i,min})}

    It is 1 per joint at mid-range and grows to infinity at a limit. Unlimited joints
    (an infinite or empty range) contribute 0. Distances to the limits are clipped to
    ``eps`` times the range, so H is finite at or beyond a limit.

    Args:
        q: Joint positions, shape (n,) [rad or m].
        lower: Lower limits (n,), ``-inf`` where unlimited [rad or m].
        upper: Upper limits (n,), ``+inf`` where unlimited [rad or m].
        eps: Smallest distance to a limit, as a fraction of the range [-].

    Returns:
        :math:`H(q)` [-].

    Example:
        >>> import numpy as np
        >>> float(joint_limit_criterion(np.array([0.0]), np.array([-1.0]), np.array([1.0])))
        1.0
    """
    q, lower, upper = (np.asarray(a, dtype=float) for a in (q, lower, upper))
    span = upper - lower
    limited = np.isfinite(span) & (span > 0.0)
    span = np.where(limited, span, 1.0)
    to_upper = np.maximum(np.where(limited, upper - q, 1.0), eps * span)
    to_lower = np.maximum(np.where(limited, q - lower, 1.0), eps * span)
    return float(np.sum(np.where(limited, span**2 / (4.0 * to_upper * to_lower), 0.0)))


def joint_limit_gradient(q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                         eps: float = DEFAULT_LIMIT_EPS) -> np.ndarray:
    r"""Gradient of the joint-limit criterion (eq. 17, corrected).

    .. math::

        \frac{\partial H}{\partial q_i} =
        \frac{(q_{i,max} - q_{i,min})^2 (2 q_i - q_{i,max} - q_{i,min})}
             {4 (q_{i,max} - q_i)^2 (q_i - q_{i,min})^2}

    ``paper-notes.md`` item 2: the paper prints :math:`(q_i - q_{i,min}^2)` in the
    denominator; the square belongs to the whole distance. The gradient is 0 at mid-range,
    negative below it and positive above it, and it is 0 for unlimited joints. The
    distances to the limits are clipped to ``eps`` times the range, because a controller
    that clamps into the limits can sit exactly on one, where the exact gradient is
    infinite; the clipped gradient (about ``2.5e11 / range`` for the default) is finite
    and still freezes the joint through the weighting of eq. 16.

    Args:
        q: Joint positions, shape (n,) [rad or m].
        lower: Lower limits (n,), ``-inf`` where unlimited [rad or m].
        upper: Upper limits (n,), ``+inf`` where unlimited [rad or m].
        eps: Smallest distance to a limit, as a fraction of the range [-].

    Returns:
        :math:`\partial H / \partial q`, shape (n,) [1/rad or 1/m].

    Example:
        >>> import numpy as np
        >>> joint_limit_gradient(np.array([0.0, 0.5]), np.array([-1.0, -1.0]),
        ...                      np.array([1.0, 1.0])).round(3)
        array([0.   , 1.778])
    """
    q, lower, upper = (np.asarray(a, dtype=float) for a in (q, lower, upper))
    span = upper - lower
    limited = np.isfinite(span) & (span > 0.0)
    return _limit_gradient(q, lower, upper, np.where(limited, span, 1.0), limited, eps)


def _limit_gradient(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, span: np.ndarray,
                    limited: np.ndarray, eps: float) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        # inf - inf on unlimited joints gives NaN, which np.where discards below.
        to_upper = np.maximum(upper - q, eps * span)
        to_lower = np.maximum(q - lower, eps * span)
        gradient = span**2 * (2.0 * q - upper - lower) / (4.0 * to_upper**2 * to_lower**2)
    return np.where(limited, gradient, 0.0)


def _joint_ranges(lower: np.ndarray, upper: np.ndarray, first_call: str
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Checked copies of the limits, their span and which joints are limited (a weighting's
    common start)."""
    if first_call not in ("growing", "unit"):
        raise InvalidParameter(
            f"first_call must be 'growing' (the paper) or 'unit', got {first_call!r}.")
    lower = np.asarray(lower, dtype=float).copy()
    upper = np.asarray(upper, dtype=float).copy()
    if lower.shape != upper.shape or lower.ndim != 1:
        raise InvalidParameter(
            f"lower and upper must be 1-D of one length, got {lower.shape} and {upper.shape}.")
    span = upper - lower
    return lower, upper, span, np.isfinite(span) & (span > 0.0)


class JointLimitWeighting:
    r"""The joint-limit weights of eq. 16: heavy on joints moving toward a limit.

    .. math::

        w_i = \begin{cases}
            1 + \left|\frac{\partial H}{\partial q_i}\right|
              & \text{if } \Delta\left|\frac{\partial H}{\partial q_i}\right| \ge 0
              \text{ (moving toward a limit)} \\
            1 & \text{otherwise (moving away)}
        \end{cases}
        \qquad W_1 = \mathrm{diag}(w)

    ``paper-notes.md`` item 3: :math:`\Delta` is the change since the previous call, so
    the previous gradient is kept as state (cleared by :meth:`reset`). The first call
    after a reset has no previous gradient. ``first_call="growing"`` treats it as growing,
    as the paper does: every joint gets :math:`1 + |\partial H/\partial q_i|`, which near
    the straight start pose freezes the joints close to their limits and is the slow
    start of ``paper-notes.md`` item 9. ``first_call="unit"`` gives weight 1 on the first
    call instead.

    Args:
        lower: Lower limits (n,), ``-inf`` where unlimited [rad or m].
        upper: Upper limits (n,), ``+inf`` where unlimited [rad or m].
        first_call: ``"growing"`` (paper) or ``"unit"``, see above.
        eps: Smallest distance to a limit, as a fraction of the range [-]
            (see :func:`joint_limit_gradient`).

    Example:
        >>> import numpy as np
        >>> weighting = JointLimitWeighting(np.array([-1.0]), np.array([1.0]))
        >>> weighting.weights(np.array([0.5])).round(3)    # first call: growing
        array([2.778])
        >>> weighting.weights(np.array([0.6])).round(3)    # toward the upper limit
        array([3.93])
        >>> weighting.weights(np.array([0.4]))             # away from it
        array([1.])
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray,
                 first_call: Literal["growing", "unit"] = "growing",
                 eps: float = DEFAULT_LIMIT_EPS):
        if not 0.0 < eps < 0.5:
            raise InvalidParameter(f"eps must be in (0, 0.5) (a fraction of the range), got {eps}.")
        self.lower, self.upper, span, self.limited = _joint_ranges(lower, upper, first_call)
        self.span = np.where(self.limited, span, 1.0)
        self.first_call = first_call
        self.eps = float(eps)
        self.gradient = np.zeros_like(self.lower)
        self._previous = np.zeros_like(self.lower)
        self._has_previous = False

    def reset(self) -> None:
        """Forget the previous gradient: the next call is a first call."""
        self._has_previous = False

    def weights(self, q: np.ndarray) -> np.ndarray:
        """Return the weights :math:`w` (n,) [-] at ``q`` and remember its gradient.

        Call it once per control step: each call advances the state.
        """
        gradient = _limit_gradient(np.asarray(q, dtype=float), self.lower, self.upper,
                                   self.span, self.limited, self.eps)
        magnitude = np.abs(gradient)
        if self._has_previous:
            growing = magnitude >= self._previous
        else:
            growing = np.full(magnitude.shape, self.first_call == "growing")
        self._previous[:] = magnitude
        self.gradient[:] = gradient
        self._has_previous = True
        return np.where(growing, 1.0 + magnitude, 1.0)


def prioritized_solution(tasks: Sequence[tuple[np.ndarray, np.ndarray]],
                         damping: float | Sequence[float] = 0.0,
                         joint_weights: np.ndarray | None = None,
                         rtol: float = DEFAULT_RTOL) -> np.ndarray:
    r"""Joint velocity of a stack of prioritized tasks (Algorithm 1, corrected).

    With :math:`W_1 = L L^T` the weighted problem is solved in the coordinates
    :math:`y = L^T \dot q`, where :math:`\tilde J_i = J_i L^{-T}`:

    .. math::

        N_0 = I, \quad y_0 = 0, \qquad \text{for } i = 1 \dots k: \\
        \hat J_i = \tilde J_i N_{i-1}, \quad
        \hat v_i = v_i - \tilde J_i\, y_{i-1}, \quad
        y_i = y_{i-1} + \hat J_i^{*} \hat v_i, \quad
        N_i = N_{i-1} - \hat J_i^{\dagger} \hat J_i, \\
        \dot q = L^{-T} y_k

    ``paper-notes.md`` item 4: the inner sum runs over the tasks *before* i (so
    :math:`\hat v_i` subtracts what the higher tasks already do, :math:`J_i \dot q_{i-1}`),
    and each task adds :math:`\hat J_i^{*} \hat v_i`, a pseudo-inverse of the projected
    Jacobian. Every velocity term uses the damped form :math:`\hat J_i^{*}` of eq. 12
    (with :math:`W_1`), so singular fingers stay finite.

    The null-space projectors use the *undamped* pseudo-inverse :math:`\hat J_i^{\dagger}`
    (SVD; singular values at most ``rtol`` times :math:`\|\tilde J_i\|_F` count as zero,
    in the projector and in the velocity term alike), consistently for all levels. A damped
    :math:`\hat J^{*}\hat J` is not a projector (its eigenvalues are
    :math:`\sigma^2/(\sigma^2+\lambda^2) < 1`), so a lower task would leak into a higher
    one. With the exact projector, :math:`\tilde J_j N_i = 0` for all :math:`j \le i`, hence
    the lower tasks never change :math:`J_j \dot q` of a higher task: for every damping and
    every weighting, :math:`J_1 \dot q` equals that of the first task solved alone,
    :math:`J_1 J_1^{*} v_1`, up to singular values below ``rtol``. In :math:`\dot q`
    coordinates :math:`N` is the :math:`W_1`-orthogonal projector
    :math:`L^{-T} N L^{T}`, consistent with the weighted pseudo-inverse.
    :math:`z = 0` (the paper's arbitrary null-space vector is not used).

    Args:
        tasks: ``[(J_1, v_1), ..., (J_k, v_k)]``, highest priority first; ``J_i`` of shape
            (m_i, n) [task unit / joint unit], ``v_i`` of shape (m_i,) [task unit / s].
        damping: :math:`\lambda \ge 0` for every task, or one per task
            [task unit / joint unit].
        joint_weights: :math:`W_1` as a (n,) vector or (n, n) matrix, None for identity.
        rtol: Relative singular-value cut-off of the projectors and undamped inverses [-].

    Returns:
        :math:`\dot q`, shape (n,) [joint unit / s].

    Example:
        >>> import numpy as np
        >>> tip = (np.array([[1.0, 1.0, 0.0]]), np.array([1.0]))
        >>> dip = (np.array([[1.0, 0.0, 0.0]]), np.array([0.0]))
        >>> qdot = prioritized_solution([tip, dip])
        >>> qdot.round(6)     # the tip gets its 1.0; the DIP is 0 as far as the tip allows
        array([0., 1., 0.])
    """
    n, dampings = _check_tasks(tasks, damping)
    factor = _as_weight_factor(joint_weights, n)
    y = np.zeros(n)
    projector: np.ndarray | None = None  # N_0 = I, kept implicit
    for level, (jacobian, velocity) in enumerate(tasks):
        jacobian = np.asarray(jacobian, dtype=float)
        velocity = np.asarray(velocity, dtype=float)
        scaled = _scale_columns(jacobian, factor)
        projected = scaled if projector is None else scaled @ projector
        residual = velocity - scaled @ y
        # One SVD gives both the damped inverse and the projector. The cut-off is relative
        # to the *unprojected* Jacobian: J N carries rounding noise of order eps * |J|,
        # which must count as zero even when the whole projected Jacobian is that small
        # (an undamped inverse of the noise would give ~1e15 rad/s).
        u, singular, vt = np.linalg.svd(projected, full_matrices=False)
        cutoff = rtol * np.linalg.norm(scaled)
        keep = singular > cutoff
        lam2 = dampings[level] ** 2
        gains = np.zeros_like(singular)
        gains[keep] = singular[keep] / (singular[keep] ** 2 + lam2)
        step = vt.T @ (gains * (u.T @ residual))
        # In exact arithmetic the step lies in range(N_{i-1}) already; projecting it again
        # removes the rounding leak of small singular vectors into the higher tasks
        # (it grows as noise / s^2 without this, e.g. for undamped weighted tasks).
        y += step if projector is None else projector @ step
        if level + 1 < len(tasks):
            # N_i = N_{i-1} - Jhat^+ Jhat = N_{i-1} - V_r V_r^T, with V_r the right singular
            # vectors of Jhat above the cut-off; they lie in range(N_{i-1}).
            if projector is None:
                projector = np.eye(n) - vt[keep].T @ vt[keep]
            else:
                basis = vt[keep] @ projector     # (N V_r)^T: drops the same rounding leak
                projector = projector - basis.T @ basis
    return _unscale(y, factor)


# --- the authors' released code (paper-notes items 12, 14 and 15) --------------------------

#: Offset the authors' code adds to the denominator of eq. 17 in its toward-middle weighting
#: (paper-notes item 15) [rad^4]: it keeps the gradient finite on a limit.
AS_CODED_GRADIENT_OFFSET = 1e-7

#: Threshold epsilon of the adaptive damping of the authors' later branch (paper-notes
#: item 12) [m/rad]: below it the damping sets in.
DEFAULT_DAMPING_THRESHOLD = 1e-3


def adaptive_damping(jacobian: np.ndarray, damping_max: float,
                     threshold: float = DEFAULT_DAMPING_THRESHOLD) -> float:
    r"""The damping :math:`\lambda` of a task, grown as its Jacobian nears a singularity.

    The adaptive damping of the authors' later (MuJoCo) branch (``paper-notes.md``
    item 12), written in this module's :math:`W_2 = \lambda^2 I`:

    .. math::

        \lambda^2 = \begin{cases}
            \left(1 - (\sigma_{min} / \varepsilon)^2\right) \lambda_{max}^2
              & \sigma_{min} < \varepsilon \\
            0 & \text{otherwise}
        \end{cases}

    with :math:`\sigma_{min}` the smallest of the :math:`\min(m, n)` singular values of the
    task's own (unweighted, unprojected) Jacobian, as that code takes it. Their
    :math:`W_2 = \lambda I` with :math:`\lambda_{max} = 0.01` is this law with
    :math:`\lambda_{max} = 0.1` m/rad here. A well-conditioned task is not damped at all;
    a singular one gets the full :math:`\lambda_{max}`.

    Args:
        jacobian: Task Jacobian (m, n) [task unit / joint unit].
        damping_max: :math:`\lambda_{max} \ge 0` [task unit / joint unit].
        threshold: :math:`\varepsilon > 0` [task unit / joint unit].

    Returns:
        :math:`\lambda` [task unit / joint unit].

    Example:
        >>> import numpy as np
        >>> J = np.array([[1.0, 0.0], [0.0, 5e-4]])      # sigma_min = 0.5 epsilon
        >>> round(adaptive_damping(J, damping_max=0.1, threshold=1e-3) ** 2, 6)
        0.0075
        >>> adaptive_damping(np.eye(2), damping_max=0.1)    # far from singular: undamped
        0.0
    """
    damping_max = _check_damping(damping_max)
    threshold = float(threshold)
    if not (math.isfinite(threshold) and threshold > 0.0):
        raise InvalidParameter(f"threshold must be finite and > 0 [task unit / joint unit], "
                               f"got {threshold}; the authors' code uses 1e-3.")
    singular = np.linalg.svd(np.asarray(jacobian, dtype=float), compute_uv=False)
    smallest = float(singular[-1]) if singular.size else 0.0
    if smallest >= threshold:
        return 0.0
    return math.sqrt(1.0 - (smallest / threshold) ** 2) * damping_max


def as_coded_prioritized_solution(tasks: Sequence[tuple[np.ndarray, np.ndarray]],
                                  damping: float | Sequence[float] = 0.0,
                                  joint_weights: np.ndarray | None = None,
                                  rtol: float = DEFAULT_RTOL) -> np.ndarray:
    r"""Joint velocity of prioritized tasks as the authors' code computes it (item 14).

    .. math::

        N_0 = I, \qquad \dot q = \sum_{i=1}^{k} N_{i-1} J_i^* v_i, \qquad
        N_i = N_{i-1} (I - J_i^* J_i)

    where :math:`J_i^*` is the damped weighted pseudo-inverse (eq. 12) of the task's
    *own* Jacobian :math:`J_i`, not of the projected :math:`J_i N_{i-1}`, and
    :math:`v_i` is not corrected by what the higher tasks already do
    (``paper-notes.md`` item 14; :func:`prioritized_solution` is the textbook form of
    item 4). This is what produced the paper's numbers. Its properties differ from the
    textbook's: :math:`N_{i-1} J_i^*` does not in general solve task :math:`i` in the null
    space of the others, and with damping :math:`I - J^* J` is not a projector, so a lower
    task leaks into a higher one. For one task both forms are :math:`J_1^* v_1`.

    Args:
        tasks: ``[(J_1, v_1), ..., (J_k, v_k)]``, highest priority first.
        damping: :math:`\lambda \ge 0` for every task, or one per task.
        joint_weights: :math:`W_1` as a (n,) vector or (n, n) matrix, None for identity.
        rtol: Relative singular-value cut-off of an undamped inverse (damping 0).

    Returns:
        :math:`\dot q`, shape (n,) [joint unit / s].

    Example:
        >>> import numpy as np
        >>> tip = (np.array([[1.0, 1.0]]), np.array([1.0]))
        >>> dip = (np.array([[1.0, 0.0]]), np.array([0.0]))
        >>> as_coded_prioritized_solution([tip, dip]).round(6)   # the DIP asks for nothing
        array([0.5, 0.5])
    """
    n, dampings = _check_tasks(tasks, damping)
    qdot = np.zeros(n)
    multiplier: np.ndarray | None = None  # N_0 = I, kept implicit
    for level, (jacobian, velocity) in enumerate(tasks):
        jacobian = np.asarray(jacobian, dtype=float)
        inverse = damped_weighted_pseudo_inverse(jacobian, joint_weights, dampings[level], rtol)
        step = inverse @ np.asarray(velocity, dtype=float)
        qdot += step if multiplier is None else multiplier @ step
        if level + 1 < len(tasks):
            complement = np.eye(n) - inverse @ jacobian
            multiplier = complement if multiplier is None else multiplier @ complement
    return qdot


def _check_tasks(tasks: Sequence[tuple[np.ndarray, np.ndarray]],
                 damping: float | Sequence[float]) -> tuple[int, list[float]]:
    """The joint count of a task stack and one checked damping per task."""
    if len(tasks) == 0:
        raise InvalidParameter("A prioritized solution needs at least one (J, v) task.")
    n = np.asarray(tasks[0][0]).shape[-1]
    if isinstance(damping, Sequence):
        dampings = [_check_damping(d) for d in damping]
    elif np.ndim(damping) == 0:
        dampings = [_check_damping(damping)] * len(tasks)
    else:  # an array of dampings
        dampings = [_check_damping(d) for d in np.asarray(damping).ravel()]
    if len(dampings) != len(tasks):
        raise InvalidParameter(
            f"damping has {len(dampings)} entries for {len(tasks)} tasks; give one per task "
            "or a single number.")
    for level, (jacobian, velocity) in enumerate(tasks):
        jacobian, velocity = np.asarray(jacobian), np.asarray(velocity)
        if jacobian.ndim != 2 or jacobian.shape[1] != n or velocity.shape != jacobian.shape[:1]:
            raise InvalidParameter(
                f"Task {level}: J must be (m, {n}) and v (m,), got {jacobian.shape} and "
                f"{velocity.shape}.")
    return n, dampings


class TowardMiddleWeighting:
    r"""The joint-limit weights of eq. 16 as the authors' code switches them (item 15).

    .. math::

        w_i = \begin{cases}
            1 & \text{if } (q_i > m_i \text{ and } \dot q_i < 0) \text{ or }
                           (q_i < m_i \text{ and } \dot q_i > 0)
                \text{ (toward the middle)} \\
            1 + \left|\dfrac{(q_{i,max} - q_{i,min})^2 (2 q_i - q_{i,max} - q_{i,min})}
                {4 (q_{i,max} - q_i)^2 (q_i - q_{i,min})^2 + \delta}\right|
              & \text{otherwise}
        \end{cases}

    with :math:`m_i = (q_{i,min} + q_{i,max}) / 2`, :math:`\dot q` the joint velocity of
    the previous step and :math:`\delta` = :data:`AS_CODED_GRADIENT_OFFSET` (eq. 17
    corrected, plus the code's offset). ``paper-notes.md`` item 15: the weight is switched
    by the direction of motion relative to the middle of the range, not by the growth of
    :math:`|\partial H / \partial q|` (item 3, :class:`JointLimitWeighting`). A joint at
    rest (:math:`\dot q_i = 0`, as on the first step) is weighted: the slow start at the
    straight hand of item 9. Unlimited joints weigh 1.

    Args:
        lower: Lower limits (n,), ``-inf`` where unlimited [rad or m].
        upper: Upper limits (n,), ``+inf`` where unlimited [rad or m].
        first_call: ``"growing"`` (the code: the previous velocity is taken as zero, so
            every joint is weighted) or ``"unit"`` (weights 1 on the first call).
        offset: :math:`\delta \ge 0` [rad^4].

    Example:
        >>> import numpy as np
        >>> weighting = TowardMiddleWeighting(np.array([-1.0]), np.array([1.0]))
        >>> weighting.weights(np.array([0.5]), np.array([0.0])).round(3)   # at rest
        array([2.778])
        >>> weighting.weights(np.array([0.5]), np.array([-0.1]))           # toward 0
        array([1.])
    """

    def __init__(self, lower: np.ndarray, upper: np.ndarray,
                 first_call: Literal["growing", "unit"] = "growing",
                 offset: float = AS_CODED_GRADIENT_OFFSET):
        if not (math.isfinite(offset) and offset >= 0.0):
            raise InvalidParameter(f"offset must be finite and >= 0 [rad^4], got {offset}.")
        self.lower, self.upper, span, self.limited = _joint_ranges(lower, upper, first_call)
        # Unlimited joints get a unit range at 0: their gradient is masked out below.
        self._low = np.where(self.limited, self.lower, -0.5)
        self._high = np.where(self.limited, self.upper, 0.5)
        self.middle = 0.5 * (self._low + self._high)
        self.first_call = first_call
        self.offset = float(offset)
        self.gradient = np.zeros_like(self.lower)
        self._has_previous = False

    def reset(self) -> None:
        """The next call is a first call."""
        self._has_previous = False

    def weights(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """Return the weights :math:`w` (n,) [-] at ``q`` after moving with ``qdot``.

        Args:
            q: Joint positions (n,) [rad or m].
            qdot: Joint velocity of the previous step (n,) [rad/s or m/s].
        """
        q = np.asarray(q, dtype=float)
        qdot = np.asarray(qdot, dtype=float)
        low, high = self._low, self._high
        span = high - low
        gradient = span**2 * (2.0 * q - high - low) / (
            4.0 * (high - q) ** 2 * (q - low) ** 2 + self.offset)
        self.gradient[:] = np.where(self.limited, gradient, 0.0)
        first = not self._has_previous
        self._has_previous = True
        if first and self.first_call == "unit":
            return np.ones_like(q)
        toward_middle = ((q > self.middle) & (qdot < 0.0)) | ((q < self.middle) & (qdot > 0.0))
        return np.where(toward_middle | ~self.limited, 1.0, 1.0 + np.abs(self.gradient))
