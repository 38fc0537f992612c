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

__all__ = ["SERIES_BELOW", "jlog6", "jlog6_and_rate", "jlog6_rate", "log6_coefficients"]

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
_EYE = np.eye(3)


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


def _skew(x: np.ndarray) -> np.ndarray:
    """``[x]×`` (3, 3): ``[x]× y = x × y``."""
    a, b, c = x
    return np.array(((0.0, -c, b), (c, 0.0, -a), (-b, a, 0.0)))


class _Blocks:
    """w, θ², (β, γ, δ), wᵀp, A, v₃, C of ``Jlog6(E)`` (the module docstring's notation)."""

    __slots__ = ("R", "p", "w", "t2", "beta", "gamma", "delta", "s", "A", "v3", "C")

    def __init__(self, error: pin.SE3) -> None:
        self.R, self.p = R, p = error.rotation, error.translation
        self.w = w = pin.log3(R)
        self.t2 = t2 = float(w @ w)
        self.beta, self.gamma, self.delta = beta, gamma, _ = log6_coefficients(math.sqrt(t2))
        self.A = beta * (w[:, None] * w) + (1.0 - t2 * beta) * _EYE + 0.5 * _skew(w)
        self.s = s = float(w @ p)
        self.v3 = v3 = (gamma * s) * w - (t2 * gamma + 2.0 * beta) * p
        self.C = v3[:, None] * w + beta * (w[:, None] * p) + (s * beta) * _EYE + 0.5 * _skew(p)

    def jlog6(self) -> np.ndarray:
        out = np.zeros((6, 6))
        out[:3, :3] = out[3:, 3:] = self.A
        out[:3, 3:] = self.C @ self.A
        return out

    def rate(self, twist: np.ndarray) -> np.ndarray:
        w, p, A, C, v3 = self.w, self.p, self.A, self.C, self.v3
        beta, gamma, delta, t2, s = self.beta, self.gamma, self.delta, self.t2, self.s
        wd = A @ twist[3:]  # ẇ: the rotation's log moves by Jlog3 ω_ξ
        pd = self.R @ twist[:3]  # ṗ: E's translation moves by R v_ξ
        r = float(w @ wd)  # θ θ̇
        sd = float(wd @ p + w @ pd)
        w_wd = wd[:, None] * w  # ẇ wᵀ
        A_dot = (gamma * r) * (w[:, None] * w) + beta * (w_wd + w_wd.T) - ((2.0 * beta + t2 * gamma) * r) * _EYE
        A_dot += 0.5 * _skew(wd)
        k = t2 * gamma + 2.0 * beta
        v3_dot = (delta * r * s + gamma * sd) * w + (gamma * s) * wd - ((4.0 * gamma + t2 * delta) * r) * p - k * pd
        C_dot = v3_dot[:, None] * w + v3[:, None] * wd + (gamma * r) * (w[:, None] * p)
        C_dot += beta * (wd[:, None] * p + w[:, None] * pd) + (sd * beta + s * gamma * r) * _EYE + 0.5 * _skew(pd)
        out = np.zeros((6, 6))
        out[:3, :3] = out[3:, 3:] = A_dot
        out[:3, 3:] = C_dot @ A + C @ A_dot
        return out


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
    return _Blocks(error).rate(np.asarray(twist, dtype=float))


def jlog6_and_rate(error: pin.SE3, twist: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(jlog6(error), jlog6_rate(error, twist))`` from one evaluation of their common terms."""
    blocks = _Blocks(error)
    return blocks.jlog6(), blocks.rate(np.asarray(twist, dtype=float))
