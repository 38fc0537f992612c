"""Mathematical checks of `formation.log6`: Jlog6 and its exact rate along a motion of SE(3).

* β, γ, δ: their series (below 1 rad) and closed forms agree where both hold, and
  γ = β'/θ, δ = γ'/θ by finite differences;
* ``jlog6(E) ξ = d/dt log6(E exp(t ξ))`` at t = 0 (a sixth-order central
  difference of Pinocchio's log6), at every angle, also between 1e-4 and 1e-2 rad
  where ``pin.Jlog6`` cancels; equal to ``pin.Jlog6`` elsewhere;
* ``jlog6_rate(E, ξ) = d/dt jlog6(E exp(t ξ))`` by the same difference.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from formation import log6
from formation.log6 import SERIES_BELOW, jlog6, jlog6_rate, log6_coefficients

#: rotation angles of E, rad: the identity, Pinocchio's Taylor range, its cancelling band, the
#: series/closed-form switch from both sides, and up to near π
ANGLES = (0.0, 1e-9, 1e-5, 2e-4, 1e-3, 5e-3, 0.1, 0.7, SERIES_BELOW * (1 - 1e-9), SERIES_BELOW, 1.3, 2.5, 3.0)


def sixth_order(f, h: float):
    """d/dt f(t) at 0 by the sixth-order central difference (truncation O(h⁶))."""
    return (-f(-3 * h) + 9 * f(-2 * h) - 45 * f(-h) + 45 * f(h) - 9 * f(2 * h) + f(3 * h)) / (60 * h)


def poses(theta: float, rng: np.random.Generator, count: int = 6):
    """``count`` (E, ξ): E rotated by ``theta`` about a random axis, random translation and twist."""
    for _ in range(count):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        E = pin.SE3(pin.exp3(theta * axis), rng.normal(size=3))
        yield E, 0.5 * rng.normal(size=6)


def moving(E: pin.SE3, xi: np.ndarray):
    """t ↦ E exp(t ξ): the pose moving with body twist ξ."""
    return lambda t: E * pin.exp6(pin.Motion(t * xi))


def test_coefficients_at_zero():
    beta, gamma, delta = log6_coefficients(0.0)
    assert beta == pytest.approx(1 / 12, rel=1e-15)
    assert gamma == pytest.approx(1 / 360, rel=1e-15)
    assert delta == pytest.approx(1 / 3780, rel=1e-15)


@pytest.mark.parametrize("theta", [0.6, 0.9, 1.0, 1.2])
def test_series_and_closed_forms_agree(theta, monkeypatch):
    monkeypatch.setattr(log6, "SERIES_BELOW", 10.0)  # the series converges up to 2π
    series = log6_coefficients(theta)
    monkeypatch.setattr(log6, "SERIES_BELOW", 0.0)
    closed = log6_coefficients(theta)
    # the closed forms' cancellation: about 2 ε/θ² in β, 5 ε/θ⁴ in γ and 20 ε/θ⁶ in δ (absolute)
    eps = np.finfo(float).eps
    bounds = (2 * eps / theta**2, 5 * eps / theta**4, 20 * eps / theta**6)
    for value, other, bound in zip(series, closed, bounds):
        assert abs(value - other) <= 10 * bound, (value, other)


@pytest.mark.parametrize("theta", [0.3, 0.8, 1.5, 2.5])
def test_gamma_and_delta_are_the_derivatives(theta):
    h = 1e-3
    beta = lambda t: log6_coefficients(theta + t)[0]
    gamma = lambda t: log6_coefficients(theta + t)[1]
    assert log6_coefficients(theta)[1] == pytest.approx(sixth_order(beta, h) / theta, rel=1e-9)
    assert log6_coefficients(theta)[2] == pytest.approx(sixth_order(gamma, h) / theta, rel=1e-8)


@pytest.mark.parametrize("theta", ANGLES)
def test_jlog6_is_the_derivative_of_log6(theta):
    rng = np.random.default_rng(int(1e6 * theta) + 1)
    for E, xi in poses(theta, rng):
        expected = sixth_order(lambda t: pin.log6(moving(E, xi)(t)).vector, 1e-3)
        # the difference's rounding: about ε |log6| / h, and Pinocchio's log6 is good to 1e-13
        np.testing.assert_allclose(jlog6(E) @ xi, expected, rtol=0, atol=1e-9)


@pytest.mark.parametrize("theta", [0.0, 1e-5, 0.05, 0.5, 1.0, 2.0, 3.0])
def test_jlog6_equals_pinocchio_outside_its_cancelling_band(theta):
    rng = np.random.default_rng(int(1e3 * theta) + 2)
    for E, _ in poses(theta, rng):
        np.testing.assert_allclose(jlog6(E), pin.Jlog6(E), rtol=0, atol=1e-12)


@pytest.mark.parametrize("theta", ANGLES)
def test_jlog6_rate_is_the_time_derivative(theta):
    rng = np.random.default_rng(int(1e6 * theta) + 3)
    for E, xi in poses(theta, rng):
        rate = jlog6_rate(E, xi)
        expected = sixth_order(lambda t: jlog6(moving(E, xi)(t)), 1e-3)
        assert np.linalg.norm(rate - expected) <= 1e-9 * max(1.0, np.linalg.norm(expected))
        # the structure of Jlog6 = [[A, B], [0, A]] is kept by its rate
        np.testing.assert_array_equal(rate[3:, :3], 0.0)
        np.testing.assert_allclose(rate[3:, 3:], rate[:3, :3], rtol=0, atol=0)


def test_a_pure_translation_rate():
    # E = (I, p) moving along v only: Jlog6 = [[I, ½[p]×], [0, I]], so its rate is [[0, ½[v]×], [0, 0]]
    p, v = np.array([0.3, -0.2, 0.5]), np.array([0.1, 0.4, -0.7])
    rate = jlog6_rate(pin.SE3(np.eye(3), p), np.concatenate([v, np.zeros(3)]))
    expected = np.zeros((6, 6))
    expected[:3, 3:] = 0.5 * pin.skew(v)
    np.testing.assert_allclose(rate, expected, rtol=0, atol=1e-15)
