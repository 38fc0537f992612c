"""A planar root's SE(2) laws (formation/se2.py, kernel/se2.hpp): exact where Pinocchio's cancel, the same elsewhere.

The angles that matter are one RK4 stage's turn, ``ω h/2`` (1e-4 rad for 0.1 rad/s
at 2 ms), and a leader's or an edge's small heading errors: there a rounding of
1e-16 in q must come out of ``log`` and ``Jlog`` as about 1e-16, or the engines
drift apart (tests/test_compiled_roots.py holds them over 1000 samples).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from conftest import require_native_backend
from formation import se2
from moving_teams import base, wheeled_arm

#: Rotation angles of the relative pose (rad): zero, below and across every series threshold, large.
ANGLES = (0.0, 1e-12, 1e-9, 1e-6, 9.9e-4, 1e-3, 1e-4, 2.4e-4, 0.0999, 0.1, 0.5, 2.0, 3.1)


def _planar_model() -> pin.Model:
    model = pin.Model()
    model.addJoint(0, pin.JointModelPlanar(), pin.SE3.Identity(), "root")
    return model


def _pair(rng, angle: float, reach: float = 1.0):
    """A seeded configuration and a tangent vector turning by ``angle``, translating by about ``reach`` m."""
    theta = rng.uniform(-np.pi, np.pi)
    q0 = np.array([*rng.uniform(-3.0, 3.0, 2), np.cos(theta), np.sin(theta)])
    xi = np.array([*(reach * rng.normal(size=2)), angle * rng.choice((-1.0, 1.0))])
    return q0, xi


@pytest.mark.parametrize("angle", ANGLES)
def test_log_inverts_exp_to_round_off_at_every_angle(angle, rng):
    for _ in range(20):
        q0, xi = _pair(rng, angle)
        q1 = np.array(se2.integrate(q0, xi))
        np.testing.assert_allclose(se2.difference(q0, q1), xi, rtol=0, atol=4e-15 * (1.0 + np.abs(xi).max()))
        assert abs(np.hypot(q1[2], q1[3]) - 1.0) < 1e-15


@pytest.mark.parametrize("angle", (0.5, 1.0, 2.0, 3.1))
def test_away_from_small_angles_the_laws_are_pinocchios(angle, rng):
    """Where Pinocchio's closed forms keep their digits, both compute the same maps."""
    model = _planar_model()
    for _ in range(20):
        q0, xi = _pair(rng, angle)
        q1 = pin.integrate(model, q0, xi)
        np.testing.assert_allclose(se2.integrate(q0, xi), q1, rtol=0, atol=1e-14)
        np.testing.assert_allclose(se2.difference(q0, q1), pin.difference(model, q0, q1), rtol=0, atol=1e-13)
        d0, d1 = se2.difference_jacobians(q0, q1)
        np.testing.assert_allclose(d0, pin.dDifference(model, q0, q1, pin.ARG0), rtol=0, atol=1e-13)
        np.testing.assert_allclose(d1, pin.dDifference(model, q0, q1, pin.ARG1), rtol=0, atol=1e-13)
        np.testing.assert_array_equal(d1, se2.log_jacobian(q0, q1))


@pytest.mark.parametrize("angle", ANGLES)
def test_the_difference_jacobians_are_the_finite_differences(angle, rng):
    step = 1e-6
    for _ in range(5):
        q0, xi = _pair(rng, angle)
        q1 = se2.integrate(q0, xi)
        d0, d1 = se2.difference_jacobians(q0, q1)
        e = np.eye(3)
        fd1 = np.column_stack([(se2.difference(q0, se2.integrate(q1, step * c)) - se2.difference(q0, se2.integrate(q1, -step * c)))
                               / (2 * step) for c in e])
        fd0 = np.column_stack([(se2.difference(se2.integrate(q0, step * c), q1) - se2.difference(se2.integrate(q0, -step * c), q1))
                               / (2 * step) for c in e])
        np.testing.assert_allclose(d1, fd1, rtol=0, atol=1e-8)
        np.testing.assert_allclose(d0, fd0, rtol=0, atol=1e-8)


@pytest.mark.parametrize("angle", (1e-12, 1e-9, 1e-4, 2.4e-4, 1e-3, 1e-2))
def test_a_rounding_of_q_stays_a_rounding(angle, rng):
    """The cause of the engines' drift: q₀ moved by 1e-14 (a few roundings) moves ``Jlog`` and ``log`` by
    about as much (Pinocchio's SE(2) moved its ``Jlog`` by 7e-10 at 1e-4 rad), and ``exp`` likewise."""
    for _ in range(50):
        q0, xi = _pair(rng, angle, reach=2e-3)  # one stage's motion
        q1 = se2.integrate(q0, xi)
        nudged = se2.integrate(q0, 1e-14 * rng.normal(size=3))
        assert np.abs(se2.log_jacobian(nudged, q1) - se2.log_jacobian(q0, q1)).max() < 1e-13
        assert np.abs(se2.difference(nudged, q1) - se2.difference(q0, q1)).max() < 1e-13
        xi_nudged = xi * (1.0 + 1e-14 * rng.normal(size=3))
        assert np.abs(np.subtract(se2.integrate(q0, xi_nudged), q1)).max() < 1e-15


@pytest.mark.parametrize("make", [base, wheeled_arm])
def test_a_planar_roots_configuration_space_uses_them(make, rng):
    """The root's block by formation.se2, every other joint by Pinocchio (a continuous turret lifted to ℝ)."""
    robot = make("r")
    space = robot.coordinates
    for angle in (1e-9, 1e-4, 0.3):
        q0, xi = _pair(rng, angle)
        q = np.concatenate([q0, rng.normal(size=robot.nq - 4)])
        v = np.concatenate([xi, rng.normal(size=robot.n - 3)])
        moved = space.integrate(q, v)
        np.testing.assert_array_equal(moved[:4], se2.integrate(q0, xi))
        np.testing.assert_allclose(moved[4:], q[4:] + v[3:], rtol=0, atol=1e-15)
        np.testing.assert_array_equal(space.difference(q, moved)[:3], se2.difference(q, moved))
        d0, d1 = space.difference_jacobians(q, moved)
        e0, e1 = se2.difference_jacobians(q, moved)
        np.testing.assert_array_equal(d0[:3, :3], e0)
        np.testing.assert_array_equal(d1[:3, :3], e1)
        np.testing.assert_array_equal(d1[3:, 3:], np.eye(robot.n - 3))
        assert not d1[:3, 3:].any() and not d1[3:, :3].any()
        np.testing.assert_array_equal(space.difference_rate(q, moved, v), d1 @ v)


@pytest.mark.parametrize("angle", ANGLES)
def test_the_kernel_rounds_as_the_reference_path(angle, rng):
    """kernel/se2.hpp: the same operations in the same order, so the same doubles (to a rounding or two)."""
    require_native_backend()
    from formation import native

    robot = base("r")
    compiled = native.dynamics_from_model(robot.model, robot.name)
    for _ in range(20):
        q0, xi = _pair(rng, angle)
        q1 = robot.integrate(q0, xi)
        np.testing.assert_allclose(compiled.integrate(q0, xi), q1, rtol=0, atol=5e-16)
        np.testing.assert_allclose(compiled.difference(q0, q1), robot.difference(q0, q1), rtol=0, atol=5e-16)
        np.testing.assert_allclose(compiled.difference_jacobian(q0, q1), robot.difference_jacobians(q0, q1)[1],
                                   rtol=0, atol=5e-16)
