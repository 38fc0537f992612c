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


# -- the compiled loop on generated kinematics (formation/kernel/task_reference.hpp) against the Python loop ----


def _resolved_both_ways(robot, frame, path, q0, duration, **gains):
    fast = TaskSpaceReference(robot, frame, path, q0, duration=duration, method="generated", **gains)
    slow = TaskSpaceReference(robot, frame, path, q0, duration=duration, method="pinocchio", **gains)
    assert (fast.method, slow.method) == ("generated", "pinocchio")
    return fast, slow


def _assert_same_grid(fast, slow):
    assert fast.q.shape == slow.q.shape
    # both integrate the same ODE; they differ by rounding only (kinematics by generated code vs Pinocchio,
    # 3 x 3 solves by hand vs LAPACK), and the closed loop does not let it grow
    np.testing.assert_allclose(fast.q, slow.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.v, slow.v, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fast.a, slow.a, rtol=0, atol=1e-12)


@pytest.mark.parametrize("name, duration", [("ur5_pandas", None), ("ur5_pandas_payload", 3.0), ("own_arms", 3.0)])
def test_generated_loop_equals_pinocchio_loop_on_shipped_circles(name, duration):
    from formation.scenario import build, load_scenario
    from formation.shipped import resolve_scenario

    scenario = load_scenario(resolve_scenario(name))
    reference = build(scenario).reference
    assert reference.method == "generated", reference.fallback_reason  # what formation-run uses
    duration = duration or scenario.simulation.duration + 0.01  # ur5_pandas: the whole run, as build() resolves it
    fast, slow = _resolved_both_ways(
        reference.robot, reference.frame, reference.path, reference.q_start, duration,
        step=reference.step, ik_gain=reference.k, posture_gain=reference.k_n, pinv_damping=reference.mu,
    )
    _assert_same_grid(fast, slow)
    if duration == scenario.simulation.duration + 0.01:
        np.testing.assert_array_equal(fast.q, reference.q)


def test_generated_loop_on_a_tilted_base_and_continuous_joints():
    """World placement applied to p, J, J̇; continuous joints' lifted angles (Kinova's joint 1 at π)."""
    from formation.robot import placement

    kinova = Robot.from_urdf("kinova", example_robot_by_name("kinova"), placement((0.2, -0.1, 0.3), (0.3, -0.2, 1.0)))
    assert kinova.continuous.any()
    q0 = np.array([np.pi, 3.0, 1.5, 0.0, 3.0, 0.0])
    frame = kinova.frame_names[-1]
    start = kinova.frame_position(q0, frame)
    path = CirclePath(start + [0.0, 0.05, 0.01], radius=0.05, frequency=0.3, normal=(0.2, 0.1, 1.0))
    _assert_same_grid(*_resolved_both_ways(kinova, frame, path, q0, 2.0, posture_gain=2.0))


def test_generated_loop_with_fewer_joints_than_rows():
    """A 2-DOF planar arm: J is 3 x 2, the tall branch of the damped pseudo-inverse."""
    from pathlib import Path

    arm = Robot.from_urdf("arm", Path(__file__).resolve().parents[1] / "robots" / "planar_2dof.urdf")
    q0 = np.array([0.3, 0.8])
    frame = arm.frame_names[-1]
    start = arm.frame_position(q0, frame)
    path = CirclePath(start - [0.05, 0.0, 0.0], radius=0.05, frequency=0.5, normal=(0, 1, 0))  # in the arm's plane
    fast, slow = _resolved_both_ways(arm, frame, path, q0, 2.0, pinv_damping=1e-2)
    _assert_same_grid(fast, slow)
    assert np.max(np.abs(fast.v)) > 0.1  # it moved


def test_generated_loop_falls_back_without_codegen(monkeypatch):
    monkeypatch.setenv("FORMATION_CODEGEN", "0")
    ur5 = Robot.from_urdf("ur5", example_robot_by_name("ur5"))
    path = CirclePath(ur5.frame_position(Q0, "tool0") - [0.1, 0, 0], radius=0.1, frequency=0.25)
    reference = TaskSpaceReference(ur5, "tool0", path, Q0, duration=0.1)
    assert reference.method == "pinocchio" and "FORMATION_CODEGEN" in reference.fallback_reason
    with pytest.raises(LeaderReferenceError, match="valid: 'auto', 'generated', 'pinocchio'"):
        TaskSpaceReference(ur5, "tool0", path, Q0, duration=0.1, method="fast")


def test_circle_samples_many_times_as_one_at_a_time():
    path = CirclePath((0.4, 0.1, 0.3), radius=0.1, frequency=0.25, normal=(0.1, 0.2, 1.0), phase=0.3)
    times = np.linspace(0.0, 4.0, 37)
    many = path.sample_many(times)
    for k, t in enumerate(times):
        for got, expected in zip(many, path.sample(t)):
            np.testing.assert_allclose(got[k], expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("spacing", [2e-3, 1e-3])  # on the grid's nodes (2 ms) and between them
def test_resolved_reference_samples_many_times_as_one_at_a_time_bit_for_bit(circle_reference, spacing):
    """The compiled loop samples every control period at once: the same bits as sample() one time at a time,
    at the grid's nodes, between them, before t = 0 and after the resolved duration."""
    ref = circle_reference
    times = np.concatenate([[-0.5, 0.0], np.arange(1, 4001) * spacing / 2, [3.9999999, 4.0, 4.5], np.linspace(0.0, 4.0, 997)])
    many = ref.sample_many(times)
    for k, t in enumerate(times):
        one = ref.sample(float(t))
        for got, expected in zip(many, (one.position, one.velocity, one.acceleration)):
            assert np.array_equal(got[k].view(np.int64), np.asarray(expected).view(np.int64)), (t, got[k], expected)


def test_a_leader_on_a_root_is_sent_to_the_frame_reference():
    # this grid moves q by +: a root's configuration is on its group (FrameReference resolves it there)
    from formation.shipped import ROBOTS_DIR

    base = Robot.from_urdf("base", ROBOTS_DIR / "holonomic_base.urdf", root_joint="planar")
    path = CirclePath([0.0, 0.0, 0.0], 0.5, 0.1)
    with pytest.raises(LeaderReferenceError, match="'base' is on a planar root.*FrameReference"):
        TaskSpaceReference(base, "top", path, base.neutral(), 1.0)
