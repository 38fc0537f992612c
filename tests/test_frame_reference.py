"""``FrameWaypoints`` (a frame's path through positions and orientations) and ``FrameReference`` (its resolution).

The path's velocities and accelerations are the derivatives of its positions and
rotations (central differences; angular ones by ``log3``); it rests at every
waypoint. The resolution on a leader's manifold makes the frame follow the path
(a holonomic base in the plane, a free flyer's full pose, a mobile manipulator's
tool, a fixed arm's tool as :class:`TaskSpaceReference` does), and its ``q̇_d``,
``q̈_d`` are the derivatives of its ``q_d`` on and between grid points.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from formation.errors import LeaderReferenceError
from formation.frame_path import FrameWaypoints
from formation.frame_reference import FrameReference
from formation.paper import PLANAR_2DOF_URDF
from formation.robot import Robot
from formation.task_reference import CirclePath, TaskSpaceReference
from moving_teams import base, flyer, mobile_arm

H = 1e-5

PATH = FrameWaypoints(
    [0.0, 1.0, 2.5, 3.0],
    [[0.0, 0.0, 1.0], [0.6, 0.2, 1.1], [0.9, 0.8, 1.3], [1.0, 1.0, 1.2]],
    orientations=[[0.0, 0.0, 0.0], [0.2, -0.1, 0.8], [0.3, 0.1, 1.6], [0.0, 0.0, 2.0]],
)


@pytest.mark.parametrize("t", [0.3, 1.0 + 1e-3, 1.7, 2.9])
def test_frame_waypoints_derivatives(t):
    p, v, a = PATH.sample(t)
    ahead, behind = PATH.sample(t + H), PATH.sample(t - H)
    np.testing.assert_allclose(v, (ahead[0] - behind[0]) / (2 * H), atol=1e-8)
    np.testing.assert_allclose(a, (ahead[1] - behind[1]) / (2 * H), atol=1e-6)
    R, w, w_dot = PATH.orientation(t)
    R_ahead, w_ahead, _ = PATH.orientation(t + H)
    R_behind, w_behind, _ = PATH.orientation(t - H)
    np.testing.assert_allclose(w, pin.log3(R_ahead @ R_behind.T) / (2 * H), atol=1e-8)  # world angular velocity
    np.testing.assert_allclose(w_dot, (w_ahead - w_behind) / (2 * H), atol=1e-6)


def test_frame_waypoints_rest_at_the_waypoints_and_hold_outside():
    for k, t in enumerate(PATH.times):
        p, v, a = PATH.sample(t)
        R, w, w_dot = PATH.orientation(t)
        np.testing.assert_allclose(p, PATH.positions[k], atol=1e-15)
        np.testing.assert_allclose(R, PATH.rotations[k], atol=1e-12)
        assert not (v.any() or a.any() or w.any() or w_dot.any())
    np.testing.assert_array_equal(PATH.sample(-1.0)[0], PATH.positions[0])
    np.testing.assert_array_equal(PATH.orientation(9.0)[0], PATH.rotations[-1])


def test_frame_waypoints_bad_input():
    with pytest.raises(LeaderReferenceError, match="strictly increasing"):
        FrameWaypoints([0.0, 0.0], [[0, 0, 0], [1, 0, 0]])
    with pytest.raises(LeaderReferenceError, match=r"one position \(x, y, z\) per time: 2 times"):
        FrameWaypoints([0.0, 1.0], [[0, 0, 0]])
    with pytest.raises(LeaderReferenceError, match="one roll-pitch-yaw"):
        FrameWaypoints([0.0, 1.0], [[0, 0, 0], [1, 0, 0]], orientations=[[0, 0, 0]])
    with pytest.raises(LeaderReferenceError, match="not a rotation matrix"):
        FrameWaypoints([0.0], [[0, 0, 0]], orientations=[2 * np.eye(3)])
    with pytest.raises(LeaderReferenceError, match="positions only"):
        FrameWaypoints([0.0], [[0, 0, 0]]).orientation(0.0)


def _start_on(robot, frame, path, joints=None):
    """A configuration whose frame is on the path's first pose (roots placed so, joints given)."""
    if robot.root is None:
        return np.asarray(joints, dtype=float)
    q = robot.configuration_from(joints)
    target = pin.SE3(path.orientation(0.0)[0] if getattr(path, "has_orientation", False) else np.eye(3), path.sample(0.0)[0])
    root_from_frame = robot.root_placement(q).inverse() * robot.frame_placement(q, frame)
    pose = robot.base_placement.inverse() * target * root_from_frame.inverse()
    q[: robot.root.nq] = robot.space.root_coordinates(pose)
    return q


def _follows(reference, robot, frame, path, times, position_atol, rotation_atol=None):
    for t in times:
        q = reference.sample(t).position
        p = robot.frame_position(q, frame)
        np.testing.assert_allclose(p[reference._rows], path.sample(t)[0][reference._rows], atol=position_atol)
        if rotation_atol is not None:
            R = robot.frame_placement(q, frame).rotation
            assert np.linalg.norm(pin.log3(path.orientation(t)[0].T @ R)) < rotation_atol


def _rates_are_derivatives(reference, robot, times):
    for t in times:
        now, ahead, behind = reference.sample(t), reference.sample(t + H), reference.sample(t - H)
        np.testing.assert_allclose(now.velocity, robot.difference(behind.position, ahead.position) / (2 * H), atol=2e-6)
        np.testing.assert_allclose(now.acceleration, (ahead.velocity - behind.velocity) / (2 * H), atol=2e-4)


def test_a_free_flyer_follows_a_full_pose():
    robot = flyer("f")
    reference = FrameReference(robot, "nose", PATH, _start_on(robot, "nose", PATH), 3.5, step=2e-3)
    assert (reference.size, reference.velocity_size) == (7, 6)
    _follows(reference, robot, "nose", PATH, np.linspace(0.0, 3.5, 15), 1e-6, 1e-6)
    _rates_are_derivatives(reference, robot, [0.5, 1.2311, 2.0, 2.7])
    np.testing.assert_allclose(np.linalg.norm(reference.q[:, 3:7], axis=1), 1.0, atol=1e-12)
    # after the duration it holds the last pose, at rest
    after = reference.sample(10.0)
    assert not (after.velocity.any() or after.acceleration.any())


def test_a_holonomic_base_follows_a_path_in_the_plane():
    robot = base("b")
    path = FrameWaypoints([0.0, 2.0, 4.0], [[0, 0, 0], [2.0, 0.5, 0], [2.5, 2.0, 0]],
                          orientations=[[0, 0, 0], [0, 0, 0.5], [0, 0, 1.5]])
    reference = FrameReference(robot, "base_link", path, robot.neutral(), 4.5, axes="xy")
    _follows(reference, robot, "base_link", path, np.linspace(0.0, 4.5, 10), 1e-6, 1e-6)
    _rates_are_derivatives(reference, robot, [0.7, 2.5, 3.3])


def test_a_mobile_manipulator_s_tool_follows_a_circle():
    robot = mobile_arm("m")
    q0 = robot.configuration_from([0.4, -0.8], root_xyz=(0.3, -0.2, 0.0), root_rpy=(0.0, 0.0, 0.6))
    path = CirclePath(center=robot.frame_position(q0, "tool") - [0.2, 0.0, 0.0], radius=0.2, frequency=0.25, normal=(0, 0, 1))
    reference = FrameReference(robot, "tool", path, q0, 4.0)
    _follows(reference, robot, "tool", path, np.linspace(0.0, 4.0, 9), 1e-5)
    _rates_are_derivatives(reference, robot, [0.5, 1.9, 3.1])


def test_on_a_fixed_arm_it_agrees_with_the_task_space_reference():
    arm = Robot.from_urdf("arm", PLANAR_2DOF_URDF)
    q0 = np.array([0.3, 0.9])
    start = arm.frame_position(q0, "tool")
    path = CirclePath(center=start - [0.1, 0.0, 0.0], radius=0.1, frequency=0.5, normal=(0, 1, 0))
    ours = FrameReference(arm, "tool", path, q0, 2.0, axes="xz")
    theirs = TaskSpaceReference(arm, "tool", path, q0, 2.0, method="pinocchio", pinv_damping=ours.mu)
    for t in np.linspace(0.0, 2.0, 9):
        np.testing.assert_allclose(arm.frame_position(ours.sample(t).position, "tool"),
                                   arm.frame_position(theirs.sample(t).position, "tool"), atol=1e-6)


def test_frame_reference_bad_input():
    robot = base("b")
    with pytest.raises(LeaderReferenceError, match="q_start of 'b' needs 4 entries"):
        FrameReference(robot, "top", PATH, np.zeros(3), 1.0)
    with pytest.raises(LeaderReferenceError, match="axes must be distinct letters"):
        FrameReference(robot, "top", PATH, robot.neutral(), 1.0, axes="xw")


def test_joint_waypoints_on_a_root_follow_the_geodesic():
    from formation.reference import ConstantReference, WaypointReference

    robot = mobile_arm("m")
    waypoints = [robot.configuration_from([0.1, 0.2], root_xyz=(0, 0, 0), root_rpy=(0, 0, 0.3)),
                 robot.configuration_from([0.5, -0.2], root_xyz=(1.0, 0.5, 0), root_rpy=(0, 0, 2.0)),
                 robot.configuration_from([0.0, 0.0], root_xyz=(1.5, -0.5, 0), root_rpy=(0, 0, -2.5))]
    reference = WaypointReference([0.0, 1.0, 3.0], waypoints, robot=robot)
    assert (reference.size, reference.velocity_size) == (6, 5)
    _rates_are_derivatives(reference, robot, [0.3, 0.9, 1.5, 2.8])
    for k, t in enumerate((0.0, 1.0, 3.0)):
        assert np.max(np.abs(robot.difference(waypoints[k], reference.sample(t).position))) < 1e-12
    # each segment is one direction of the tangent space: the body velocity keeps its direction
    v1, v2 = reference.sample(1.2).velocity, reference.sample(2.6).velocity
    np.testing.assert_allclose(v1 / np.linalg.norm(v1), v2 / np.linalg.norm(v2), atol=1e-12)
    with pytest.raises(LeaderReferenceError, match="need 6 coordinates each, got 5"):
        WaypointReference([0.0, 1.0], np.zeros((2, 5)), robot=robot)
    goal = ConstantReference(waypoints[1], velocity_size=5)
    assert goal.sample(3.0).velocity.shape == (5,) and goal.sample_many([0.0, 1.0])[1].shape == (2, 5)


def test_a_reference_of_the_wrong_sizes_is_refused_with_both_sizes():
    from formation.control import FormationRegulation
    from formation.graph import FormationGraph
    from formation.reference import ConstantReference

    graph = FormationGraph([base("b")], [], leader="b")
    with pytest.raises(LeaderReferenceError, match="'b' has 4 coordinates and 3 velocities, its reference has 3$"):
        FormationRegulation(graph, ConstantReference(np.zeros(3)), damping=1.0, leader_stiffness=1.0)


def _signed_arm() -> Robot:
    """A fixed-base arm with an axis of (0, −1, 0) (the compiled model's signed coordinates) and a continuous wrist."""
    model = pin.Model()
    rng = np.random.default_rng(11)
    parent = 0
    for k, joint in enumerate((pin.JointModelRZ(), pin.JointModelRevoluteUnaligned(np.array([0.0, -1.0, 0.0])),
                               pin.JointModelRY(), pin.JointModelRUBX())):
        offset = pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.3]) if k else np.zeros(3))
        parent = model.addJoint(parent, joint, offset, f"j{k}")
        A = rng.normal(size=(3, 3))
        model.appendBodyToJoint(parent, pin.Inertia(rng.uniform(1, 2), rng.uniform(-0.1, 0.1, 3), A @ A.T * 0.02 + 0.01 * np.eye(3)),
                                pin.SE3.Identity())
    model.addFrame(pin.Frame("tool", parent, 0, pin.SE3(np.eye(3), np.array([0.1, 0.0, 0.2])), pin.FrameType.OP_FRAME))
    return Robot("signed", model, pin.SE3(pin.rpy.rpyToMatrix(0.1, -0.2, 0.4), np.array([0.3, -0.1, 0.2])))


def _resolutions():
    """(robot, frame, path, q_start, duration, axes) for the compiled and the Python loop alike."""
    from moving_teams import flying_arm, wheeled_arm

    out = []
    robot = flyer("f")
    out.append((robot, "nose", PATH, _start_on(robot, "nose", PATH), 3.2, "xyz"))
    robot = base("b")
    plane = FrameWaypoints([0.0, 2.0, 4.0], [[0, 0, 0], [2.0, 0.5, 0], [2.5, 2.0, 0]], orientations=[[0, 0, 0], [0, 0, 0.5], [0, 0, 1.5]])
    out.append((robot, "base_link", plane, robot.neutral(), 4.2, "xy"))
    robot = mobile_arm("m")
    q0 = robot.configuration_from([0.4, -0.8], root_xyz=(0.3, -0.2, 0.0), root_rpy=(0.0, 0.0, 0.6))
    circle = CirclePath(center=robot.frame_position(q0, "tool") - [0.2, 0.0, 0.0], radius=0.2, frequency=0.25, normal=(0, 0, 1))
    out.append((robot, "tool", circle, q0, 3.0, "xyz"))
    robot = wheeled_arm("w")  # a planar root, a continuous turret: the posture's difference the short way
    q0 = robot.configuration_from([2.9, 1.0], root_xyz=(0.1, 0.2, 0.0), root_rpy=(0.0, 0.0, -0.4))
    start = robot.frame_position(q0, "tool")  # (the elbow bent, away from its stretched singularity)
    line = FrameWaypoints([0.0, 1.5], [start, start + [0.2, -0.15, 0.05]])
    out.append((robot, "tool", line, q0, 2.0, "xyz"))
    robot = flying_arm("a")
    q0 = robot.configuration_from([0.3, 3.0], root_xyz=(0.0, 0.0, 1.0), root_rpy=(0.1, 0.0, 0.2))
    pose = FrameWaypoints([0.0, 2.0], [robot.frame_position(q0, "tool"), robot.frame_position(q0, "tool") + [0.3, 0.2, -0.1]],
                          orientations=[robot.frame_placement(q0, "tool").rotation, pin.rpy.rpyToMatrix(0.4, -0.3, 1.0)])
    out.append((robot, "tool", pose, q0, 2.5, "xyz"))
    robot = _signed_arm()  # a fixed base (the group laws are +), a base placement, a full pose on an arm
    q0 = np.array([0.2, -0.4, 0.7, 3.0])
    tool = robot.frame_placement(q0, "tool")
    pose = FrameWaypoints([0.0, 1.5], [tool.translation, tool.translation + [0.05, 0.05, -0.05]],
                          orientations=[tool.rotation, tool.rotation @ pin.exp3(np.array([0.2, 0.0, 0.3]))])
    out.append((robot, "tool", pose, q0, 2.0, "xz"))
    return out


@pytest.mark.parametrize("case", range(6))
def test_the_compiled_resolution_equals_the_python_loop(case):
    """The compiled grid (formation/kernel/frame_reference.hpp) equals the Python loop's to rounding, on
    planar and free-flying roots, continuous joints, signed axes, a base placement, with and without orientation."""
    robot, frame, path, q0, duration, axes = _resolutions()[case]
    compiled = FrameReference(robot, frame, path, q0, duration, axes=axes, method="compiled")
    python = FrameReference(robot, frame, path, q0, duration, axes=axes, method="python")
    assert (compiled.method, python.method) == ("compiled", "python")
    assert compiled.q.shape == python.q.shape == (int(np.ceil(duration / 2e-3)) + 1, robot.nq)
    np.testing.assert_allclose(compiled.q, python.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(compiled.v, python.v, rtol=0, atol=1e-11 * max(1.0, np.abs(python.v).max()))
    np.testing.assert_allclose(compiled.a, python.a, rtol=0, atol=1e-10 * max(1.0, np.abs(python.a).max()))
    assert np.abs(python.v).max() > 0.05  # (the frame moves: a comparison of still grids would show nothing)


def test_auto_resolution_falls_back_to_python_without_the_compiled_loop(monkeypatch):
    from formation import native

    robot, frame, path, q0, duration, axes = _resolutions()[1]
    assert FrameReference(robot, frame, path, q0, 0.5, axes=axes).method == "compiled"
    monkeypatch.setattr(native, "native_available", lambda: False)
    monkeypatch.setattr(native, "native_unavailable_reason", lambda: "the compiled extension is not built")
    reference = FrameReference(robot, frame, path, q0, 0.5, axes=axes)
    assert reference.method == "python" and "not built" in reference.fallback_reason
    with pytest.raises(Exception, match="not built"):
        FrameReference(robot, frame, path, q0, 0.5, axes=axes, method="compiled")
    with pytest.raises(LeaderReferenceError, match=r"unknown resolution method 'fast'; valid: .*'compiled'"):
        FrameReference(robot, frame, path, q0, 0.5, axes=axes, method="fast")


def test_frame_waypoints_sampled_many_at_once_equal_one_at_a_time():
    times = np.concatenate([[-1.0, 0.0], np.linspace(0.0, 3.0, 301), [1.0, 2.5, 3.0, 4.0]])
    many = PATH.sample_many(times), PATH.orientation_many(times)
    for k, t in enumerate(times):
        one = PATH.sample(t), PATH.orientation(t)
        for got, want in zip((*many[0], *many[1]), (*one[0], *one[1])):
            np.testing.assert_allclose(got[k], want, rtol=0, atol=1e-13)
    still = FrameWaypoints([1.0], [[1.0, 2.0, 3.0]], orientations=[[0.0, 0.0, 1.0]])
    p, v, a = still.sample_many(np.array([0.0, 1.0, 2.0]))
    assert (p == [1.0, 2.0, 3.0]).all() and not (v.any() or a.any())
    np.testing.assert_allclose(still.orientation_many(np.array([0.5]))[0][0], pin.rpy.rpyToMatrix(0, 0, 1.0), atol=1e-15)


@pytest.mark.parametrize("case", range(6))
def test_times_between_grid_points_equal_one_step_of_the_python_loop(case):
    """sample_many at a control period the grid's step does not divide (1.5 ms against 2 ms): the compiled
    step from the grid point before each time equals :meth:`FrameReference.sample` of the Python loop."""
    robot, frame, path, q0, duration, axes = _resolutions()[case]
    compiled = FrameReference(robot, frame, path, q0, duration, axes=axes, method="compiled")
    python = FrameReference(robot, frame, path, q0, duration, axes=axes, method="python")
    times = np.concatenate([[-0.1, 0.0], np.arange(1, int(duration / 1.5e-3) + 3) * 1.5e-3, [duration + 1.0]])
    q, v, a = compiled.sample_many(times)
    between = 0
    for k, t in enumerate(times):
        want = python.sample(float(t))
        between += python._last is not None and python._last[0] == float(t)
        np.testing.assert_allclose(q[k], want.position, rtol=0, atol=1e-12, err_msg=f"t = {t}")
        np.testing.assert_allclose(v[k], want.velocity, rtol=0, atol=1e-11 * max(1.0, np.abs(python.v).max()))
        np.testing.assert_allclose(a[k], want.acceleration, rtol=0, atol=1e-10 * max(1.0, np.abs(python.a).max()))
    assert between > len(times) // 2  # (most times are between grid points: the step is what is compared)


def test_a_compiled_resolution_pickles_and_samples_between_grid_points_after():
    import pickle

    robot, frame, path, q0, duration, axes = _resolutions()[1]
    reference = FrameReference(robot, frame, path, q0, 1.0, axes=axes)
    times = np.array([0.0013, 0.5, 0.7771])
    want = reference.sample_many(times)
    again = pickle.loads(pickle.dumps(reference))
    for got, expected in zip(again.sample_many(times), want):
        np.testing.assert_array_equal(got, expected)
