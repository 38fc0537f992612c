"""A task-space leader reference, resolved to joints by the leader alone."""

from __future__ import annotations

import numpy as np
import pytest

from formation import Robot
from formation.errors import LeaderReferenceError
from formation.example_robots import example_robot_by_name
from formation.task_reference import CirclePath, TaskSpaceReference

Q0 = np.array([0, -1.2, 1.5, -1.9, -1.57, 0])


@pytest.fixture(scope="module")
def circle_reference():
    ur5 = Robot.from_urdf("ur5", example_robot_by_name("ur5"))
    start = ur5.frame_position(Q0, "tool0")
    # Start 2 cm off the circle: the resolution's feedback pulls the frame onto it.
    path = CirclePath(start - [0.1, 0, 0.02], radius=0.1, frequency=0.25)
    return TaskSpaceReference(ur5, "tool0", path, Q0, duration=4.0)


def test_the_frame_follows_the_path(circle_reference):
    ref = circle_reference
    errors = np.array([np.linalg.norm(ref.frame_position(t) - ref.path.sample(t)[0]) for t in np.linspace(0, 4, 201)])
    assert errors[0] == pytest.approx(0.02, rel=1e-6)
    assert np.max(errors[50:]) < 1e-5  # after 1 s (ik_gain 10 1/s: e^-10 of 2 cm, plus resolution error)


def test_velocity_and_acceleration_are_derivatives(circle_reference):
    ref, h = circle_reference, 1e-6
    for t in (0.1234, 1.0, 2.0011, 3.5):
        now, ahead, behind = ref.sample(t), ref.sample(t + h), ref.sample(t - h)
        np.testing.assert_allclose(now.velocity, (ahead.position - behind.position) / (2 * h), atol=1e-6)
        np.testing.assert_allclose(now.acceleration, (ahead.velocity - behind.velocity) / (2 * h), atol=1e-4)


def test_bad_task_reference():
    ur5 = Robot.from_urdf("ur5", example_robot_by_name("ur5"))
    with pytest.raises(LeaderReferenceError, match="radius"):
        CirclePath((0, 0, 0), radius=-1.0, frequency=1.0)
    with pytest.raises(LeaderReferenceError, match="6 entries"):
        TaskSpaceReference(ur5, "tool0", CirclePath((0.5, 0, 0.3), 0.1, 0.2), [0.0, 0.0], duration=1.0)
