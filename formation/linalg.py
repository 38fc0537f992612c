"""The damped pseudo-inverse of eq. 32/46 and its exact time derivative.

``J⁺ = Jᵀ (J Jᵀ + μ² I)⁻¹`` for a wide or square J (m ≤ n), and
``J⁺ = (Jᵀ J + μ² I)⁻¹ Jᵀ`` for a tall J (m > n). With ``μ = 0`` and full
rank this is the Moore-Penrose inverse; ``μ > 0`` (the documented
``pinv_damping`` of the tracking controller) keeps it bounded near a
singularity at the price of a small bias. With ``μ = 0`` exactly at a
singularity the Gram matrix is singular: both functions then return NaN
(as the compiled loop's inverse does), which the simulator reports as a
non-finite torque, keeping what the run computed.

:func:`singularity_robust_damping` makes μ grow near a singularity, where
the smallest singular value of J falls below a threshold ε (the
singularity-robust inverse of Nakamura & Hanafusa, *Inverse kinematic
solutions with singularity robustness for robot manipulator control*, J. Dyn.
Sys. Meas. Control 108, 1986; the damping shaped by σ_min as in Chiaverini,
*Singularity-robust task-priority redundancy resolution*, IEEE Trans. Robot.
Autom. 13(3), 1997): ``μ² = μ₀² + μ_s² (1 − σ_min²/ε²)²`` below ε, ``μ₀²``
above. The square makes μ² continuous with a continuous rate at σ_min = ε, so
the exact derivative of ``J⁺`` stays continuous there too.
"""

from __future__ import annotations

import numpy as np


def damped_pseudo_inverse(jacobian: np.ndarray, damping: float = 0.0) -> np.ndarray:
    """``J⁺`` of an (m, n) matrix, shape (n, m); ``damping`` is μ (same unit as J)."""
    m, n = jacobian.shape
    mu2 = damping * damping
    try:
        if m <= n:
            gram = jacobian @ jacobian.T + mu2 * np.eye(m)
            return np.linalg.solve(gram, jacobian).T
        gram = jacobian.T @ jacobian + mu2 * np.eye(n)
        return np.linalg.solve(gram, jacobian.T)
    except np.linalg.LinAlgError:  # singular Gram matrix (μ = 0 at a singularity)
        return np.full((n, m), np.nan)


def damped_pseudo_inverse_rate(
    jacobian: np.ndarray, jacobian_rate: np.ndarray, damping: float = 0.0, damping_rate: float = 0.0
) -> np.ndarray:
    """``d/dt J⁺`` for ``J̇ = jacobian_rate``, shape (n, m), exact for the damped form above.

    With ``M = J Jᵀ + μ² I``: ``d/dt (Jᵀ M⁻¹) = J̇ᵀ M⁻¹ − Jᵀ M⁻¹ Ṁ M⁻¹``, ``Ṁ = J̇ Jᵀ + J J̇ᵀ + d(μ²)/dt I``
    (and the transposed formula for a tall J); ``damping_rate`` is ``d(μ²)/dt`` (a μ that varies,
    :func:`singularity_robust_damping`).
    """
    m, n = jacobian.shape
    mu2 = damping * damping
    try:
        if m <= n:
            gram = jacobian @ jacobian.T + mu2 * np.eye(m)
            gram_rate = jacobian_rate @ jacobian.T + jacobian @ jacobian_rate.T
            if damping_rate:
                gram_rate = gram_rate + damping_rate * np.eye(m)
            inverse = np.linalg.inv(gram)
            return jacobian_rate.T @ inverse - jacobian.T @ inverse @ gram_rate @ inverse
        gram = jacobian.T @ jacobian + mu2 * np.eye(n)
        gram_rate = jacobian_rate.T @ jacobian + jacobian.T @ jacobian_rate
        if damping_rate:
            gram_rate = gram_rate + damping_rate * np.eye(n)
        inverse = np.linalg.inv(gram)
        return inverse @ jacobian_rate.T - inverse @ gram_rate @ inverse @ jacobian.T
    except np.linalg.LinAlgError:  # singular Gram matrix (μ = 0 at a singularity)
        return np.full((n, m), np.nan)


def singularity_robust_damping(
    jacobian: np.ndarray, jacobian_rate: np.ndarray, damping: float, threshold: float, extra: float
) -> tuple[float, float]:
    """``(μ, d(μ²)/dt)``: ``μ² = μ₀² + μ_s² (1 − σ_min²/ε²)²`` where ``σ_min < ε``, else ``(μ₀, 0)``.

    Args:
        jacobian, jacobian_rate: J (m, n) and J̇.
        damping: μ₀ ≥ 0, the damping everywhere (same unit as J).
        threshold: ε > 0: below it the damping grows (same unit as J); 0 turns the growth off.
        extra: μ_s ≥ 0, the damping added at σ_min = 0 (μ² = μ₀² + μ_s² there).

    ``σ_min²`` is the smallest eigenvalue λ of the Gram matrix G (``J Jᵀ`` for a wide J, ``Jᵀ J``
    for a tall one), and ``λ̇ = uᵀ Ġ u`` with u its unit eigenvector (where λ is a simple
    eigenvalue), so ``d(μ²)/dt = −2 μ_s² (1 − λ/ε²) λ̇ / ε²``.

    Examples:
        >>> import numpy as np
        >>> from formation.linalg import singularity_robust_damping
        >>> singularity_robust_damping(np.eye(2), np.zeros((2, 2)), 1e-3, 1e-2, 1e-2)  # far from one
        (0.001, 0.0)
        >>> mu, rate = singularity_robust_damping(np.diag([1.0, 0.0]), np.zeros((2, 2)), 0.0, 1e-2, 1e-2)
        >>> float(mu)  # at a singularity: μ_s
        0.01
    """
    if not (threshold > 0.0 and extra > 0.0):
        return damping, 0.0
    m, n = jacobian.shape
    if m <= n:
        gram = jacobian @ jacobian.T
        gram_rate = jacobian_rate @ jacobian.T + jacobian @ jacobian_rate.T
    else:
        gram = jacobian.T @ jacobian
        gram_rate = jacobian_rate.T @ jacobian + jacobian.T @ jacobian_rate
    eps2 = threshold * threshold
    values, vectors = np.linalg.eigh(gram)
    smallest = max(float(values[0]), 0.0)
    if smallest >= eps2:
        return damping, 0.0
    u = vectors[:, 0]
    gap = 1.0 - smallest / eps2
    mu2 = damping * damping + extra * extra * gap * gap
    rate = -2.0 * extra * extra * gap * float(u @ gram_rate @ u) / eps2
    return float(np.sqrt(mu2)), rate
