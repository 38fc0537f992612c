"""The polarisation identity: the tracking law's ``H q̈_r + C(q, q̇) q̇_r + G`` in one pass of RNEA pairs.

RNEA gives ``rnea(q, x, a) = H a + b(x, x) + G`` with ``b(v, w) = C(q, v) w``
symmetric and bilinear (Pinocchio's Christoffel Coriolis matrix), so with
``x₁ = α (v + w)`` and ``x₂ = γ (v − w)``

    H a + C(q, v) w + G = c₁ rnea(q, α (v + w), a / c₁) + c₂ rnea(q, γ (v − w), 0)

whenever ``c₁ α² = ¼``, ``c₂ γ² = −¼`` and ``c₁ + c₂ = 1``: with ``c₁ = 5/4``,
``α = 1/√5``, ``c₂ = −1/4``, ``γ = 1``,

    H a + C(q, v) w + G = 5/4 rnea(q, (v + w)/√5, 4a/5) − 1/4 rnea(q, v − w, 0).

The compiled loop (``formation/kernel/polarisation.hpp``, held equal to
:data:`POLARISATION` by ``tests/test_native.py``) and the generated code
(:mod:`formation.codegen.symbolic`, which folds these constants) compute the
tracking torque's dynamics term so; :func:`rnea_polarised` is the readable
single-robot version, checked against ``crba``, ``computeCoriolisMatrix`` and
``computeGeneralizedGravity``.
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

__all__ = ["POLARISATION", "rnea_polarised"]

#: ``(c₁, α, c₂, γ)`` (the loop relies on γ = 1).
POLARISATION = (1.25, 1.0 / math.sqrt(5.0), -0.25, 1.0)


def rnea_polarised(model: pin.Model, data: pin.Data, q, v, w, a) -> np.ndarray:
    """``H(q) a + C(q, v) w + G(q)`` from two RNEA calls (the identity above)."""
    c1, alpha, c2, gamma = POLARISATION
    first = pin.rnea(model, data, q, alpha * (v + w), a / c1).copy()
    second = pin.rnea(model, data, q, gamma * (v - w), np.zeros_like(a)).copy()
    return c1 * first + c2 * second
