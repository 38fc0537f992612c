"""The exact time derivative of Pinocchio's ``Jlog6`` along a motion of SE(3).

:class:`formation.constraints.FramePoseOffset` has the residual ``f = log6(E)``
and Jacobians built from ``Jlog6(E)``; the tracking controller also needs their
rates, hence ``d/dt Jlog6(E(t))``. This module gives it in closed form (no
finite difference); ``formation/_native.cpp`` computes the same formulas.

``Jlog6`` (Pinocchio's ``Jlog6_impl``) is a function of ``E = (R, p)`` through
``w = log3(R)`` (θ = |w|) and ``p``, with motions ordered ``[v; ω]``::

    Jlog6 = [[A, B],      A = β w wᵀ + (1 − θ² β) I + ½ [w]×          (= Jlog3(R))
             [0, A]]      B = C A,  C = v₃ wᵀ + β w pᵀ + (wᵀp) β I + ½ [p]×,
                          v₃ = γ (wᵀp) w − (θ² γ + 2 β) p,

    β(θ) = 1/θ² − cot(θ/2) / (2θ),   γ = β'(θ)/θ,   δ = γ'(θ)/θ.

Along ``Ė = E [ξ]`` (ξ = [v_ξ; ω_ξ] the body twist of E) the inputs move as
``ẇ = A ω_ξ`` and ``ṗ = R v_ξ``, so ``θ θ̇ = wᵀẇ =: r``, ``β̇ = γ r``, ``γ̇ = δ r``,
and the product rule on the formulas above gives ``Ȧ``, ``Ċ`` and ``Ḃ = Ċ A + C Ȧ``
(:func:`jlog6_rate`). β, γ, δ cancel catastrophically in closed form at small θ
(δ has ``8/θ⁶`` terms summing to 1/3780), so below :data:`SERIES_BELOW` rad they
are evaluated from their Taylor series, which follow from cot's Bernoulli
series: ``β = Σ_{n≥1} b_n θ^{2n−2}`` with ``b_n = |B_2n| / (2n)!`` (all positive,
ratio about (θ/2π)² per term).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

__all__ = ["SERIES_BELOW", "jlog3", "jlog6", "jlog6_and_rate", "jlog6_rate", "log6_coefficients"]

#: ``b_n = |B_2n| / (2n)!``, n = 1..14: ``β(θ) = Σ b_n θ^(2n−2)``. At θ = 1 the first term left
#: out (n = 15) is 2e-24 of β and, with its factors (2n−2)(2n−4), about 1e-18 of δ.
BERNOULLI_SERIES = (
    0.08333333333333333,  # |B_2| / 2!
    0.001388888888888889,  # |B_4| / 4!
    3.306878306878307e-05,  # |B_6| / 6!
    8.267195767195768e-07,  # |B_8| / 8!
    2.08767569878681e-08,  # |B_10| / 10!
    5.284190138687493e-10,  # |B_12| / 12!
    1.3382536530684679e-11,  # |B_14| / 14!
    3.3896802963225827e-13,  # |B_16| / 16!
    8.586062056277845e-15,  # |B_18| / 18!
    2.174868698558062e-16,  # |B_20| / 20!
    5.5090028283602295e-18,  # |B_22| / 22!
    1.3954464685812522e-19,  # |B_24| / 24!
    3.534707039629467e-21,  # |B_26| / 26!
    8.953517427037546e-23,  # |B_28| / 28!
)

#: Below this angle (rad) β, γ, δ come from their series, above from the closed forms. At 1 rad
#: the closed forms' rounding is about 20 ε in δ (it enters the rate multiplied by θ³) and
#: below it the series' truncation is under 1e-17 relative.
SERIES_BELOW = 1.0


# the series of β, γ = β'/θ and δ = γ'/θ in x = θ², highest power first (for Horner's rule)
_BETA = tuple(reversed(BERNOULLI_SERIES))
_GAMMA = tuple(reversed([(2 * n - 2) * b for n, b in enumerate(BERNOULLI_SERIES, start=1)][1:]))
_DELTA = tuple(reversed([(2 * n - 2) * (2 * n - 4) * b for n, b in enumerate(BERNOULLI_SERIES, start=1)][2:]))


def _horner(coefficients: tuple[float, ...], x: float) -> float:
    value = 0.0
    for c in coefficients:
        value = value * x + c
    return value


def log6_coefficients(theta: float) -> tuple[float, float, float]:
    """``(β, γ, δ)`` at rotation angle ``theta`` (rad, 0 ≤ θ ≤ π): β of Jlog6, γ = β'/θ, δ = γ'/θ.

    ``β(0) = 1/12``, ``γ(0) = 1/360``, ``δ(0) = 1/3780``.
    """
    if theta < SERIES_BELOW:
        x = theta * theta
        return _horner(_BETA, x), _horner(_GAMMA, x), _horner(_DELTA, x)
    t = theta
    c = 1.0 / math.tan(0.5 * t)  # cot(θ/2); d/dθ cot(θ/2) = −(1 + cot²(θ/2)) / 2
    c2 = 1.0 + c * c
    t2 = t * t
    beta = 1.0 / t2 - c / (2.0 * t)
    gamma = -2.0 / (t2 * t2) + c / (2.0 * t2 * t) + c2 / (4.0 * t2)
    delta = 8.0 / (t2 * t2 * t2) - 1.5 * c / (t2 * t2 * t) - 0.75 * c2 / (t2 * t2) - 0.25 * c * c2 / (t2 * t)
    return beta, gamma, delta


# 3-vectors and 3 × 3 matrices (row-major) as tuples of floats: at this size plain Python does
# the algebra several times faster than one NumPy call per operation


def _dot(a, b) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _matvec(M, x):
    return tuple(_dot(row, x) for row in M)


def _matmul(A, B):
    columns = tuple(zip(*B))
    return tuple(tuple(_dot(row, column) for column in columns) for row in A)


def _combine(terms, diagonal: float, skew):
    """``Σ c a bᵀ + diagonal I + [skew]×`` from ``terms`` = ((c, a, b), ...): a 3 × 3 matrix."""
    rows = [[0.0, -skew[2], skew[1]], [skew[2], 0.0, -skew[0]], [-skew[1], skew[0], 0.0]]
    for c, a, b in terms:
        for i in range(3):
            ca = c * a[i]
            row = rows[i]
            row[0] += ca * b[0]
            row[1] += ca * b[1]
            row[2] += ca * b[2]
    for i in range(3):
        rows[i][i] += diagonal
    return tuple(tuple(row) for row in rows)


def _assemble(A, B) -> np.ndarray:
    """``[[A, B], [0, A]]`` (6, 6)."""
    zero = (0.0, 0.0, 0.0)
    return np.array((A[0] + B[0], A[1] + B[1], A[2] + B[2], zero + A[0], zero + A[1], zero + A[2]))


class _Blocks:
    """w, θ², (β, γ, δ), wᵀp, A, v₃, C of ``Jlog6(E)`` (the module docstring's notation)."""

    __slots__ = ("R", "p", "w", "t2", "beta", "gamma", "delta", "s", "A", "v3", "C")

    def __init__(self, error: pin.SE3) -> None:
        self.R = tuple(map(tuple, error.rotation.tolist()))
        self.p = p = tuple(error.translation.tolist())
        self.w = w = tuple(pin.log3(error.rotation).tolist())
        self.t2 = t2 = _dot(w, w)
        self.beta, self.gamma, self.delta = beta, gamma, _ = log6_coefficients(math.sqrt(t2))
        half_w = (0.5 * w[0], 0.5 * w[1], 0.5 * w[2])
        self.A = _combine(((beta, w, w),), 1.0 - t2 * beta, half_w)
        self.s = s = _dot(w, p)
        k = t2 * gamma + 2.0 * beta
        self.v3 = v3 = tuple(gamma * s * w[i] - k * p[i] for i in range(3))
        self.C = _combine(((1.0, v3, w), (beta, w, p)), s * beta, (0.5 * p[0], 0.5 * p[1], 0.5 * p[2]))

    def jlog6(self) -> np.ndarray:
        return _assemble(self.A, _matmul(self.C, self.A))

    def rate(self, twist) -> np.ndarray:
        w, p, A, C, v3 = self.w, self.p, self.A, self.C, self.v3
        beta, gamma, delta, t2, s = self.beta, self.gamma, self.delta, self.t2, self.s
        v_xi, omega_xi = tuple(twist[:3]), tuple(twist[3:])
        wd = _matvec(A, omega_xi)  # ẇ: the rotation's log moves by Jlog3 ω_ξ
        pd = _matvec(self.R, v_xi)  # ṗ: E's translation moves by R v_ξ
        r = _dot(w, wd)  # θ θ̇
        sd = _dot(wd, p) + _dot(w, pd)
        A_dot = _combine(((gamma * r, w, w), (beta, wd, w), (beta, w, wd)), -(2.0 * beta + t2 * gamma) * r,
                         (0.5 * wd[0], 0.5 * wd[1], 0.5 * wd[2]))
        k = t2 * gamma + 2.0 * beta
        a, b, c = delta * r * s + gamma * sd, gamma * s, (4.0 * gamma + t2 * delta) * r
        v3_dot = tuple(a * w[i] + b * wd[i] - c * p[i] - k * pd[i] for i in range(3))
        C_dot = _combine(((1.0, v3_dot, w), (1.0, v3, wd), (gamma * r, w, p), (beta, wd, p), (beta, w, pd)),
                         sd * beta + s * gamma * r, (0.5 * pd[0], 0.5 * pd[1], 0.5 * pd[2]))
        first, second = _matmul(C_dot, A), _matmul(C, A_dot)
        B_dot = tuple(tuple(x + y for x, y in zip(u, v)) for u, v in zip(first, second))
        return _assemble(A_dot, B_dot)


def jlog3(rotation: np.ndarray) -> np.ndarray:
    """``Jlog3(R)`` (3, 3): ``d/dt log3(R(t)) = Jlog3(R) ω`` for ``Ṙ = R [ω]×`` (ω the body angular velocity).

    The A block of :func:`jlog6`, with the same series for β at small angles.
    """
    w = tuple(pin.log3(np.asarray(rotation, dtype=float)).tolist())
    t2 = _dot(w, w)
    beta = log6_coefficients(math.sqrt(t2))[0]
    return np.array(_combine(((beta, w, w),), 1.0 - t2 * beta, (0.5 * w[0], 0.5 * w[1], 0.5 * w[2])))


def jlog6(error: pin.SE3) -> np.ndarray:
    """``Jlog6(E)`` (6, 6): ``d/dt log6(E(t)) = Jlog6(E) ξ`` for ``Ė = E [ξ]``.

    Pinocchio's formula with β and γ evaluated without cancellation. ``pin.Jlog6`` itself (4.1)
    computes them in closed form above its Taylor threshold θ = ε^¼ ≈ 1.2e-4 rad, where
    ``γ = −2/θ⁴ + … ≈ 1/360`` loses every digit: its B block is off by up to 3e-5 |p| at
    θ ≈ 2e-4 and 2e-7 |p| at 1e-3 (measured; equal to 1e-13 from 1e-2 rad up), the
    angles a pose formation passes through as it converges.
    """
    return _Blocks(error).jlog6()


def jlog6_rate(error: pin.SE3, twist: np.ndarray) -> np.ndarray:
    """``d/dt Jlog6(E(t))`` (6, 6) where ``E(t) = error`` now and ``Ė = E [twist]``.

    Args:
        error: E.
        twist: ξ (6,), E's body velocity ``(E⁻¹ Ė)^∨``, linear part first (m/s, rad/s).
    """
    return _Blocks(error).rate(np.asarray(twist, dtype=float).tolist())


def jlog6_and_rate(error: pin.SE3, twist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(jlog6(error), jlog6_rate(error, twist))`` from one evaluation of their common terms."""
    blocks = _Blocks(error)
    return blocks.jlog6(), blocks.rate(np.asarray(twist, dtype=float).tolist())
