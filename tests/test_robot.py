"""Robot loading: locked joints (reduced models), unsupported joints, visual geometry."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from formation import Robot
from formation.errors import RobotModelError, UnknownFrameError
from formation.example_robots import example_robot_urdf

PANDA = "panda_description/urdf/panda.urdf"
FINGERS = {"panda_finger_joint1": 0.02, "panda_finger_joint2": 0.02}


def test_locked_fingers_leave_the_arm_joints():
    full = Robot.from_urdf("full", example_robot_urdf(PANDA))
    arm = Robot.from_urdf("arm", example_robot_urdf(PANDA), locked_joints=FINGERS)
    assert full.n == 9 and arm.n == 7
    assert "panda_finger_joint1" not in arm.joint_names
    # The locked fingers still weigh on the arm: same gravity torque on the 7 arm joints.
    q = np.array([0.1, -0.4, 0.2, -2.0, 0.1, 1.7, 0.5])
    q_full = np.concatenate([q, [0.02, 0.02]])
    np.testing.assert_allclose(arm.gravity_torque(q), full.gravity_torque(q_full)[:7], atol=1e-12)
    np.testing.assert_allclose(
        arm.frame_position(q, "panda_hand_tcp"), full.frame_position(q_full, "panda_hand_tcp"), atol=1e-12
    )


def test_locking_an_unknown_joint_lists_the_joints():
    with pytest.raises(RobotModelError, match="panda_joint1"):
        Robot.from_urdf("p", example_robot_urdf(PANDA), locked_joints={"finger": 0.0})


def test_meshed_visuals_resolve_package_uris():
    robot = Robot.from_urdf("p", example_robot_urdf(PANDA), locked_joints=FINGERS, load_visuals=True)
    assert robot.visual_model is not None and robot.visual_model.ngeoms > 0


def test_continuous_joints_are_accepted_as_one_angle(tmp_path):
    # (continuous joints in full: tests/test_continuous.py)
    urdf = tmp_path / "wheel.urdf"
    urdf.write_text(
        "<robot name='w'><link name='a'/><link name='b'><inertial><mass value='1'/>"
        "<inertia ixx='1' iyy='1' izz='1' ixy='0' ixz='0' iyz='0'/></inertial></link>"
        "<joint name='spin' type='continuous'><parent link='a'/><child link='b'/>"
        "<axis xyz='0 0 1'/></joint></robot>"
    )
    robot = Robot.from_urdf("w", urdf)
    assert (robot.n, robot.model.nq) == (1, 2)
    assert robot.continuous.tolist() == [True]
    np.testing.assert_allclose(robot.configuration(np.array([0.5])), [np.cos(0.5), np.sin(0.5)], rtol=0, atol=0)


def test_unknown_frame_lists_valid_frames():
    robot = Robot.from_urdf("p", example_robot_urdf(PANDA), locked_joints=FINGERS)
    with pytest.raises(UnknownFrameError, match="panda_hand_tcp"):
        robot.frame_id("hand")


def _mass_matrix_robots(tmp_path):
    from moving_teams import flyer, flying_arm, mobile_arm, wheeled_arm

    wheel = tmp_path / "wheel.urdf"
    wheel.write_text(
        "<robot name='w'><link name='a'/><link name='b'><inertial><mass value='1'/><origin xyz='0.2 0 0'/>"
        "<inertia ixx='1' iyy='2' izz='3' ixy='0' ixz='0' iyz='0'/></inertial></link>"
        "<link name='c'><inertial><mass value='0.5'/><origin xyz='0 0.1 0.3'/>"
        "<inertia ixx='0.1' iyy='0.2' izz='0.3' ixy='0' ixz='0' iyz='0'/></inertial></link>"
        "<joint name='spin' type='continuous'><parent link='a'/><child link='b'/><axis xyz='0 0 1'/></joint>"
        "<joint name='tilt' type='revolute'><parent link='b'/><child link='c'/><origin xyz='0.4 0 0'/>"
        "<axis xyz='0 1 0'/><limit lower='-3' upper='3' effort='10' velocity='3'/></joint></robot>"
    )
    return [
        Robot.from_urdf("panda", example_robot_urdf(PANDA), locked_joints=FINGERS),
        Robot.from_urdf("wheel", wheel),
        flyer(), mobile_arm(), wheeled_arm(), flying_arm(),
    ]


def test_mass_matrices_in_one_call_equal_each_one(tmp_path):
    """H(q_k) of K configurations in one call (the compiled model's CRBA where it is built) equals
    mass_matrix(q_k) of each, on fixed, continuous, planar-rooted and free-flying robots."""
    from moving_teams import random_state

    rng = np.random.default_rng(7)
    for robot in _mass_matrix_robots(tmp_path):
        configurations = np.array([random_state(robot, rng)[0] for _ in range(25)])
        batch = robot.mass_matrices(configurations)
        assert batch.shape == (25, robot.n, robot.n)
        each = np.array([robot.mass_matrix(q) for q in configurations])
        np.testing.assert_allclose(batch, each, rtol=1e-12, atol=1e-12 * np.abs(each).max(), err_msg=robot.name)
        np.testing.assert_array_equal(batch, np.swapaxes(batch, 1, 2))


def test_mass_matrices_without_the_compiled_model_are_each_one(tmp_path, monkeypatch):
    from formation import native
    from moving_teams import random_state

    monkeypatch.setattr(native, "native_available", lambda: False)
    rng = np.random.default_rng(8)
    for robot in _mass_matrix_robots(tmp_path):
        configurations = np.array([random_state(robot, rng)[0] for _ in range(5)])
        np.testing.assert_array_equal(robot.mass_matrices(configurations),
                                      np.array([robot.mass_matrix(q) for q in configurations]))


def test_mass_matrices_name_the_shape_they_take():
    robot = Robot.from_urdf("panda", example_robot_urdf(PANDA), locked_joints=FINGERS)
    with pytest.raises(ValueError, match=r"robot 'panda'.*\(K, nq = 7\).*\(3, 9\)"):
        robot.mass_matrices(np.zeros((3, 9)))


def test_differences_and_transports_in_one_call_equal_each_one(tmp_path):
    """q_to ⊖ q_from and the transport of a body velocity, K rows in one call, equal the single calls on every
    kind of robot (a continuous joint's difference the short way: the rows are far apart)."""
    from moving_teams import random_state

    rng = np.random.default_rng(9)
    for robot in _mass_matrix_robots(tmp_path):
        pairs = [(random_state(robot, rng), random_state(robot, rng)) for _ in range(25)]
        q_from = np.array([a[0] for a, _ in pairs])
        q_to = np.array([b[0] for _, b in pairs])
        q_to[:, robot.continuous] += 2.0  # (continuous angles up to 4.4 rad apart: their differences wrap)
        w = np.array([a[1] for a, _ in pairs])
        each = np.array([robot.difference(a, b) for a, b in zip(q_from, q_to)])
        np.testing.assert_allclose(robot.differences(q_from, q_to), each, rtol=0, atol=1e-12, err_msg=robot.name)
        seen = np.array([robot.space.transport(a, b) @ x for a, b, x in zip(q_from, q_to, w)])
        np.testing.assert_allclose(robot.transports(q_from, q_to, w), seen, rtol=0, atol=1e-12, err_msg=robot.name)
        assert robot.differences(q_from[:0], q_to[:0]).shape == (0, robot.n)


def test_frame_jacobians_in_one_call_equal_frame_terms(tmp_path, monkeypatch):
    """A frame's world position and Jacobian at K configurations, compiled and row by row, equal frame_terms'
    (a base placement, roots, continuous joints)."""
    import pinocchio as pin

    from formation import native
    from moving_teams import random_state

    rng = np.random.default_rng(12)
    robots = _mass_matrix_robots(tmp_path)
    robots.append(Robot.from_urdf("placed", example_robot_urdf(PANDA), pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.1, 1.2), np.array([0.5, 0.2, -0.3])),
                                  locked_joints=FINGERS))
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setattr(native, "native_available", lambda: False)
            robots = [Robot(r.name, r.model, r.base_placement) for r in robots]
        for robot in robots:
            frame = robot.model.frames[robot.model.nframes - 1].name
            configurations = np.array([random_state(robot, rng)[0] for _ in range(10)])
            positions, jacobians = robot.frame_jacobians(configurations, frame)
            for k, q in enumerate(configurations):
                _, position, jacobian = robot.frame_terms(q, frame)
                np.testing.assert_allclose(positions[k], position, rtol=0, atol=1e-12, err_msg=robot.name)
                np.testing.assert_allclose(jacobians[k], jacobian, rtol=0, atol=1e-12, err_msg=robot.name)


def test_one_joint_robot_frame_jacobians_are_its_rotated_rows_one_and_many():
    """A one-joint robot's frame Jacobian is Pinocchio's (6,) vector, its rows turned into the world by the base
    rotation; frame_jacobians gives the same at each of several configurations, (K, 6, 1)."""
    model = pin.Model()
    joint = model.addJoint(0, pin.JointModelRY(), pin.SE3.Identity(), "j")
    model.appendBodyToJoint(joint, pin.Inertia.FromSphere(1.0, 0.1), pin.SE3.Identity())
    model.addFrame(pin.Frame("tip", joint, 0, pin.SE3(np.eye(3), np.array([0.3, 0.0, 0.0])), pin.FrameType.OP_FRAME))
    base = pin.SE3(pin.rpy.rpyToMatrix(0.3, -0.2, 0.7), np.array([1.0, 2.0, 0.5]))
    robot = Robot("one", model, base)
    configurations = np.array([[0.4], [-1.1]])
    _, many = robot.frame_jacobians(configurations, "tip")
    assert many.shape == (2, 6, 1)
    for q, jacobian in zip(configurations, many):
        data = model.createData()
        local = pin.computeFrameJacobian(model, data, q, model.getFrameId("tip"), pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        one = robot.frame_jacobian(q, "tip")
        assert local.shape == one.shape == (6,)
        np.testing.assert_allclose(one, np.concatenate([base.rotation @ local[:3], base.rotation @ local[3:]]), atol=1e-15)
        np.testing.assert_allclose(jacobian[:, 0], one, atol=1e-12)
