"""A planar root's group laws on SE(2), in forms that keep every digit: exp, log and the log's Jacobian.

A planar root is ``q = (x, y, cos θ, sin θ)`` with the body velocity ``ξ = (v_x, v_y, ω)``
(:mod:`formation.configuration_space`). Pinocchio's SE(2) computes the same maps, but
by subtractions that cancel at small angles: its ``exp`` divides ``(−v_y, v_x) − R(ω)(…)``
by ω, and its ``log`` and ``Jlog`` take ``α(θ) = θ sin θ / (2 (1 − cos θ))`` with
``1 − cos θ`` by subtraction, whose relative error ``ε/(1 − cos θ) ≈ 2ε/θ²`` above its
series' threshold of 1e-4 rad is 2e-8 at 1e-4 rad and 2e-12 at 0.01 rad. One RK4 stage
turns a base by ``ω h/2``, about 1e-4 rad, so a rounding difference of 1e-16 in ``q``
came out of ``Jlog`` at 1e-10 in a stage's velocity: the integration lost digits, and the
two engines, which round differently in their last bit, drifted apart. The same maps
here, by half-angle identities that are exact and cancel nothing::

    exp:   t = V(ω) (v_x, v_y),  V = [[a, −b], [b, a]],  a = sin ω / ω = sinc ω,
                                                           b = (1 − cos ω) / ω = sin(ω/2) sinc(ω/2)
    log:   ξ = (V⁻¹ p, θ),       V⁻¹ = [[α, θ/2], [−θ/2, α]],  α = cos(θ/2) / sinc(θ/2)
    Jlog:  [[V⁻¹ R, (α' p_x + p_y/2, α' p_y − p_x/2)ᵀ], [0, 1]],
           α' = dα/dθ = (sin θ − θ) / (4 sin²(θ/2)) = θ g(θ) / sinc²(θ/2),  g = (sin θ − θ)/θ³

with ``(R, p)`` the relative pose ``q₀⁻¹ q₁`` and ``θ = atan2`` of its rotation (Pinocchio
takes an asin or an acos of one entry). ``sinc`` and ``g`` come from their Taylor series
at small angles, where the closed forms divide zero by zero or cancel. The compiled loop's
``formation/kernel/se2.hpp`` does the same operations in the same order, on scalars
(Python's :mod:`math` calls the C library, as ``std::sin`` does), so that both engines
round alike.

>>> import numpy as np
>>> q = integrate((0.0, 0.0, 1.0, 0.0), (1.0, 0.0, np.pi / 2))  # a quarter turn along an arc
>>> np.round(q, 6).tolist(), np.round(difference((0.0, 0.0, 1.0, 0.0), q), 12).tolist()
([0.63662, 0.63662, 0.0, 1.0], [1.0, 0.0, 1.570796326795])
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

__all__ = ["SINC_SERIES_BELOW", "G_SERIES_BELOW", "difference", "difference_jacobians", "integrate", "log_jacobian"]

#: Below this angle (rad) ``sinc x = sin x / x`` is ``1 − x²/6 + x⁴/120``: its truncation,
#: ``x⁶/5040``, is under 1e-21 there.
SINC_SERIES_BELOW = 1e-3

#: Below this angle (rad) ``g(θ) = (sin θ − θ)/θ³`` comes from its series through θ⁸
#: (truncation ``θ¹⁰/39916800 · 6`` relative, under 2e-19); above it the closed form's
#: cancellation costs at most ``log10(6/θ²)`` ≈ 2.8 digits of ``g``, which enters the
#: Jacobian multiplied by ``θ``.
G_SERIES_BELOW = 0.1


def _sinc(x: float) -> float:
    if abs(x) < SINC_SERIES_BELOW:
        x2 = x * x
        return 1.0 - x2 / 6.0 * (1.0 - x2 / 20.0)
    return math.sin(x) / x


def _g(theta: float) -> float:
    """``(sin θ − θ)/θ³``: −1/6 at 0."""
    if abs(theta) < G_SERIES_BELOW:
        x = theta * theta
        return -1.0 / 6.0 + x * (1.0 / 120.0 + x * (-1.0 / 5040.0 + x * (1.0 / 362880.0 - x / 39916800.0)))
    return (math.sin(theta) - theta) / (theta * theta * theta)


def integrate(q: Sequence[float], xi: Sequence[float]) -> tuple[float, float, float, float]:
    """``q ⊕ ξ``: the root at ``q = (x, y, cos θ, sin θ)`` moved at the body velocity ``ξ = (v_x, v_y, ω)`` for 1 s.

    ``(x, y) + R(θ) V(ω) (v_x, v_y)`` and the heading ``R(θ) (cos ω, sin ω)``, as Pinocchio's.
    """
    x, y, c, s = (float(e) for e in q[:4])
    vx, vy, w = (float(e) for e in xi[:3])
    a = _sinc(w)
    half = 0.5 * w
    b = math.sin(half) * _sinc(half)
    tx = a * vx - b * vy
    ty = b * vx + a * vy
    cw, sw = math.cos(w), math.sin(w)
    return (c * tx - s * ty + x, s * tx + c * ty + y, c * cw - s * sw, s * cw + c * sw)


def _relative(q0: Sequence[float], q1: Sequence[float]) -> tuple[float, float, float, float, float]:
    """``q₀⁻¹ q₁`` as ``(cos, sin)`` of its rotation (R₀ᵀ R₁'s first column), its translation ``R₀ᵀ (t₁ − t₀)``, θ."""
    x0, y0, c0, s0 = (float(e) for e in q0[:4])
    x1, y1, c1, s1 = (float(e) for e in q1[:4])
    r00 = c0 * c1 + s0 * s1
    r10 = c0 * s1 - s0 * c1
    dx, dy = x1 - x0, y1 - y0
    return r00, r10, c0 * dx + s0 * dy, c0 * dy - s0 * dx, math.atan2(r10, r00)


def difference(q0: Sequence[float], q1: Sequence[float]) -> np.ndarray:
    """``q₁ ⊖ q₀`` (3,): the body velocity ``(v_x, v_y, ω)`` with ``q₀ ⊕ it = q₁``, ω in (−π, π]."""
    _, _, px, py, theta = _relative(q0, q1)
    half = 0.5 * theta
    alpha = math.cos(half) / _sinc(half)
    return np.array([alpha * px + half * py, alpha * py - half * px, theta])


def log_jacobian(q0: Sequence[float], q1: Sequence[float]) -> np.ndarray:
    """``∂(q₁ ⊖ q₀)/∂q₁`` (3, 3) in tangent coordinates: ``Jlog(q₀⁻¹ q₁)``, Pinocchio's ``dDifference(ARG1)``."""
    r00, r10, px, py, theta = _relative(q0, q1)
    half = 0.5 * theta
    sinc_half = _sinc(half)
    alpha = math.cos(half) / sinc_half
    alpha_rate = theta * _g(theta) / (sinc_half * sinc_half)
    return np.array([
        [alpha * r00 + half * r10, half * r00 - alpha * r10, alpha_rate * px + 0.5 * py],
        [alpha * r10 - half * r00, alpha * r00 + half * r10, alpha_rate * py - 0.5 * px],
        [0.0, 0.0, 1.0],
    ])


def difference_jacobians(q0: Sequence[float], q1: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """``(∂(q₁ ⊖ q₀)/∂q₀, ∂(q₁ ⊖ q₀)/∂q₁)``, each (3, 3): Pinocchio's ``dDifference`` (ARG0, ARG1).

    The first is ``Jlog · [[−Rᵀ, R₁ᵀ (y₁ − y₀, x₀ − x₁)ᵀ], [0, −1]]``, R the relative rotation.
    """
    jlog = log_jacobian(q0, q1)
    r00, r10, _, _, _ = _relative(q0, q1)
    x0, y0 = float(q0[0]), float(q0[1])
    x1, y1, c1, s1 = (float(e) for e in q1[:4])
    dy, mdx = y1 - y0, x0 - x1
    moved = np.array([[-r00, -r10, c1 * dy + s1 * mdx], [r10, -r00, c1 * mdx - s1 * dy], [0.0, 0.0, -1.0]])
    return jlog @ moved, jlog
