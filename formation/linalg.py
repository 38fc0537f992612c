"""The damped pseudo-inverse of eq. 32/46 and its exact time derivative.

``J⁺ = Jᵀ (J Jᵀ + μ² I)⁻¹`` for a wide or square J (m ≤ n), and
``J⁺ = (Jᵀ J + μ² I)⁻¹ Jᵀ`` for a tall J (m > n). With ``μ = 0`` and full
rank this is the Moore-Penrose inverse; ``μ > 0`` (the documented
``pinv_damping`` of the tracking controller) keeps it bounded near a
singularity at the price of a small bias. With ``μ = 0`` exactly at a
singularity the Gram matrix is singular: both functions then return NaN
(as the compiled loop's inverse does), which the simulator reports as a
non-finite torque, keeping what the run computed.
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
    jacobian: np.ndarray, jacobian_rate: np.ndarray, damping: float = 0.0
) -> np.ndarray:
    """``d/dt J⁺`` for ``J̇ = jacobian_rate``, shape (n, m), exact for the damped form above.

    With ``M = J Jᵀ + μ² I``: ``d/dt (Jᵀ M⁻¹) = J̇ᵀ M⁻¹ − Jᵀ M⁻¹ Ṁ M⁻¹``, ``Ṁ = J̇ Jᵀ + J J̇ᵀ``
    (and the transposed formula for a tall J).
    """
    m, n = jacobian.shape
    mu2 = damping * damping
    try:
        if m <= n:
            gram = jacobian @ jacobian.T + mu2 * np.eye(m)
            gram_rate = jacobian_rate @ jacobian.T + jacobian @ jacobian_rate.T
            inverse = np.linalg.inv(gram)
            return jacobian_rate.T @ inverse - jacobian.T @ inverse @ gram_rate @ inverse
        gram = jacobian.T @ jacobian + mu2 * np.eye(n)
        gram_rate = jacobian_rate.T @ jacobian + jacobian.T @ jacobian_rate
        inverse = np.linalg.inv(gram)
        return inverse @ jacobian_rate.T - inverse @ gram_rate @ inverse @ jacobian.T
    except np.linalg.LinAlgError:  # singular Gram matrix (μ = 0 at a singularity)
        return np.full((n, m), np.nan)
