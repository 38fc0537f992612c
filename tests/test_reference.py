"""Leader references: their velocity and acceleration are the derivatives of their position."""

from __future__ import annotations

import numpy as np
import pytest

from formation import ConstantReference, SinusoidReference, WaypointReference
from formation.errors import LeaderReferenceError

REFERENCES = {
    "sinusoid": SinusoidReference(offset=[0.1, -0.2, 0.3], amplitude=[0.5, 0.2, 1.0], frequency=[0.5, 1.5, 0.2], phase=[0.0, 1.0, -0.4]),
    "waypoints": WaypointReference([0.0, 1.0, 2.5, 3.0], [[0.0, 0.0], [1.0, -0.5], [0.2, 0.4], [0.3, 0.3]]),
}


@pytest.mark.parametrize("name", sorted(REFERENCES))
def test_derivatives_match_finite_differences(name):
    reference = REFERENCES[name]
    step = 1e-6
    for t in np.linspace(-0.2, 3.3, 41):
        now, ahead, behind = reference.sample(t), reference.sample(t + step), reference.sample(t - step)
        np.testing.assert_allclose(now.velocity, (ahead.position - behind.position) / (2 * step), atol=1e-6)
        np.testing.assert_allclose(now.acceleration, (ahead.velocity - behind.velocity) / (2 * step), atol=1e-5)


def test_paper_sinusoid_is_eq_48():
    reference = SinusoidReference.paper()
    for t in (0.0, 0.3, 1.7):
        expected = np.pi / 4 + np.pi / 3 * np.sin(np.pi * t)
        np.testing.assert_allclose(reference.sample(t).position, [expected, expected], rtol=0, atol=1e-15)


def test_waypoints_are_reached_at_rest():
    reference = REFERENCES["waypoints"]
    for t, p in zip(reference.times, reference.positions):
        sample = reference.sample(t)
        np.testing.assert_allclose(sample.position, p, atol=1e-15)
        np.testing.assert_allclose(sample.velocity, 0.0, atol=1e-12)
        np.testing.assert_allclose(sample.acceleration, 0.0, atol=1e-9)


def test_constant_reference():
    sample = ConstantReference([0.5, -0.5]).sample(12.0)
    np.testing.assert_array_equal(sample.position, [0.5, -0.5])
    np.testing.assert_array_equal(sample.velocity, [0.0, 0.0])


@pytest.mark.parametrize(
    "build, words",
    [
        (lambda: WaypointReference([0.0, 1.0, 1.0], [[0.0], [1.0], [2.0]]), "strictly increasing"),
        (lambda: WaypointReference([0.0, 1.0], [[0.0], [1.0], [2.0]]), "one position vector per time"),
        (lambda: SinusoidReference(offset=[0.0, 0.0], amplitude=[1.0, 1.0, 1.0], frequency=1.0), "expected 1 or"),
        (lambda: SinusoidReference(offset=0.0, amplitude=1.0, frequency=-1.0, size=2), ">= 0 Hz"),
        (lambda: ConstantReference([np.nan]), "finite"),
    ],
)
def test_bad_references(build, words):
    with pytest.raises(LeaderReferenceError, match=words):
        build()


@pytest.mark.parametrize("name", sorted(REFERENCES) + ["constant"])
def test_sample_many_equals_sample(name):
    reference = REFERENCES.get(name) or ConstantReference([0.5, -0.5])
    times = np.linspace(-0.5, 3.5, 37)
    many = reference.sample_many(times)
    for k, t in enumerate(times):
        one = reference.sample(float(t))
        for table, value in zip(many, (one.position, one.velocity, one.acceleration)):
            np.testing.assert_allclose(table[k], value, rtol=0, atol=1e-15)
