"""Robot loading: locked joints (reduced models), unsupported joints, visual geometry."""

from __future__ import annotations

import numpy as np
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
