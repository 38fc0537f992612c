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

import numpy as np
import pinocchio as pin

__all__ = ["SERIES_BELOW", "jlog6", "jlog6_rate", "log6_coefficients"]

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


def log6_coefficients(theta: float) -> tuple[float, float, float]:
    """``(β, γ, δ)`` at rotation angle ``theta`` (rad, 0 ≤ θ ≤ π): β of Jlog6, γ = β'/θ, δ = γ'/θ.

    ``β(0) = 1/12``, ``γ(0) = 1/360``, ``δ(0) = 1/3780``.
    """
    if theta < SERIES_BELOW:
        x = theta * theta
        beta = gamma = delta = 0.0
        # Horner in x = θ²: β = Σ b_n x^(n−1), γ = Σ (2n−2) b_n x^(n−2), δ = Σ (2n−2)(2n−4) b_n x^(n−3)
        for n in range(len(BERNOULLI_SERIES), 0, -1):
            b = BERNOULLI_SERIES[n - 1]
            beta = beta * x + b
            if n >= 2:
                gamma = gamma * x + (2 * n - 2) * b
            if n >= 3:
                delta = delta * x + (2 * n - 2) * (2 * n - 4) * b
        return beta, gamma, delta
    t = theta
    c = 1.0 / np.tan(0.5 * t)  # cot(θ/2); d/dθ cot(θ/2) = −(1 + cot²(θ/2)) / 2
    c2 = 1.0 + c * c
    t2 = t * t
    beta = 1.0 / t2 - c / (2.0 * t)
    gamma = -2.0 / (t2 * t2) + c / (2.0 * t2 * t) + c2 / (4.0 * t2)
    delta = 8.0 / (t2 * t2 * t2) - 1.5 * c / (t2 * t2 * t) - 0.75 * c2 / (t2 * t2) - 0.25 * c * c2 / (t2 * t)
    return beta, gamma, delta


def _skew(x: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def _blocks(error: pin.SE3):
    """w, θ², (β, γ, δ), A, v₃, C of ``Jlog6(error)`` (the module docstring's notation)."""
    p = error.translation
    w = pin.log3(error.rotation)
    t2 = float(w @ w)
    beta, gamma, delta = log6_coefficients(np.sqrt(t2))
    A = beta * np.outer(w, w) + (1.0 - t2 * beta) * np.eye(3) + 0.5 * _skew(w)
    s = float(w @ p)
    v3 = (gamma * s) * w - (t2 * gamma + 2.0 * beta) * p
    C = np.outer(v3, w) + beta * np.outer(w, p) + (s * beta) * np.eye(3) + 0.5 * _skew(p)
    return w, t2, (beta, gamma, delta), A, v3, C


def jlog6(error: pin.SE3) -> np.ndarray:
    """``Jlog6(E)`` (6, 6): ``d/dt log6(E(t)) = Jlog6(E) ξ`` for ``Ė = E [ξ]``.

    Pinocchio's formula with β and γ evaluated without cancellation. ``pin.Jlog6`` itself (4.1)
    computes them in closed form above its Taylor threshold θ = ε^¼ ≈ 1.2e-4 rad, where
    ``γ = −2/θ⁴ + … ≈ 1/360`` loses every digit: its B block is off by up to 3e-5 |p| at
    θ ≈ 2e-4 and 2e-7 |p| at 1e-3 (measured; equal to 1e-13 from 1e-2 rad up), the
    angles a pose formation passes through as it converges.
    """
    _, _, _, A, _, C = _blocks(error)
    out = np.zeros((6, 6))
    out[:3, :3] = out[3:, 3:] = A
    out[:3, 3:] = C @ A
    return out


def jlog6_rate(error: pin.SE3, twist: np.ndarray) -> np.ndarray:
    """``d/dt Jlog6(E(t))`` (6, 6) where ``E(t) = error`` now and ``Ė = E [twist]``.

    Args:
        error: E.
        twist: ξ (6,), E's body velocity ``(E⁻¹ Ė)^∨``, linear part first (m/s, rad/s).
    """
    w, t2, (beta, gamma, delta), A, v3, C = _blocks(error)
    R, p = error.rotation, error.translation
    twist = np.asarray(twist, dtype=float)
    wd = A @ twist[3:]  # ẇ: the rotation's log moves by Jlog3 ω_ξ
    pd = R @ twist[:3]  # ṗ: E's translation moves by R v_ξ
    r = float(w @ wd)  # θ θ̇
    s, sd = float(w @ p), float(wd @ p + w @ pd)
    eye = np.eye(3)
    A_dot = (gamma * r) * np.outer(w, w) + beta * (np.outer(wd, w) + np.outer(w, wd))
    A_dot -= ((2.0 * beta + t2 * gamma) * r) * eye
    A_dot += 0.5 * _skew(wd)
    k = t2 * gamma + 2.0 * beta
    v3_dot = (delta * r * s + gamma * sd) * w + (gamma * s) * wd - ((4.0 * gamma + t2 * delta) * r) * p - k * pd
    C_dot = np.outer(v3_dot, w) + np.outer(v3, wd) + (gamma * r) * np.outer(w, p)
    C_dot += beta * (np.outer(wd, p) + np.outer(w, pd)) + (sd * beta + s * gamma * r) * eye + 0.5 * _skew(pd)
    out = np.zeros((6, 6))
    out[:3, :3] = out[3:, 3:] = A_dot
    out[:3, 3:] = C_dot @ A + C @ A_dot
    return out
