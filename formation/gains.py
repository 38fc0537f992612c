"""Gain normalisation: scalars, per-axis lists or matrices become one SPD matrix.

The paper's gains (``A_L``, ``B_i``, ``K_ij``) are positive-definite matrices;
users usually give a scalar or one value per joint. They are normalised once,
when a controller or graph is built, so the control laws only see matrices.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .errors import GainError


def gain_matrix(value: ArrayLike, size: int, name: str) -> np.ndarray:
    """Return ``value`` as a symmetric positive-definite ``(size, size)`` matrix.

    Args:
        value: a positive scalar (``value * I``), a vector of ``size`` positive
            entries (a diagonal matrix) or a ``(size, size)`` symmetric
            positive-definite matrix.
        size: the dimension the gain acts on (joints, or constraint rows).
        name: what the gain is, for error messages (``"edge ('1', '2') gain"``).

    Raises:
        GainError: wrong shape, non-finite, not symmetric, or not positive definite.

    Examples:
        >>> from formation.gains import gain_matrix
        >>> gain_matrix([5.0, 3.0], 2, "damping")  # one value per joint: a diagonal matrix
        array([[5., 0.],
               [0., 3.]])
        >>> gain_matrix(-1.0, 2, "edge ('1', '2') gain")
        Traceback (most recent call last):
        ...
        formation.errors.GainError: edge ('1', '2') gain: must be positive definite, got smallest eigenvalue -1
    """
    array = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(array)):
        raise GainError(f"{name}: must be finite, got {value!r}")
    if array.ndim == 0:
        matrix = float(array) * np.eye(size)
    elif array.ndim == 1:
        if array.shape[0] != size:
            raise GainError(
                f"{name}: a per-axis gain needs {size} entries, got {array.shape[0]}"
            )
        matrix = np.diag(array)
    elif array.ndim == 2:
        if array.shape != (size, size):
            raise GainError(
                f"{name}: a gain matrix must be {size}x{size}, got "
                f"{array.shape[0]}x{array.shape[1]}"
            )
        matrix = array.copy()
    else:
        raise GainError(f"{name}: expected a scalar, a vector or a matrix, got shape {array.shape}")
    if array.ndim < 2:  # diagonal: symmetric, its eigenvalues its entries (what eigvalsh returns for it, exactly)
        smallest = float(array.min())
        if smallest <= 0.0:
            raise GainError(f"{name}: must be positive definite, got smallest eigenvalue {smallest:g}")
        return matrix
    if not np.allclose(matrix, matrix.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(matrix).max())):
        raise GainError(f"{name}: must be symmetric (the proofs need K_ij = K_ji^T), got {value!r}")
    smallest = float(np.linalg.eigvalsh(0.5 * (matrix + matrix.T)).min())
    if smallest <= 0.0:
        raise GainError(
            f"{name}: must be positive definite, got smallest eigenvalue {smallest:g}"
        )
    return 0.5 * (matrix + matrix.T)


def positive_scalar(value: float, name: str) -> float:
    """Return ``value`` as a positive finite float (the paper's λ, β, ε).

    Examples:
        >>> from formation.gains import positive_scalar
        >>> positive_scalar("20", "lam")
        20.0
        >>> positive_scalar(0, "beta")
        Traceback (most recent call last):
        ...
        formation.errors.GainError: beta: expected a positive number, got 0
    """
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise GainError(f"{name}: expected a positive number, got {value!r}") from None
    if not np.isfinite(number) or number <= 0.0:
        raise GainError(f"{name}: expected a positive number, got {value!r}")
    return number
