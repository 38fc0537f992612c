"""Locking joints of example-robot-data arms, and naming every URDF the package ships.

Locking a joint (``locked_joints``) removes it with Pinocchio's
``buildReducedModel``; the reduced model must be the full one with that joint
held: its joint-space inertia is the full H's block of the free joints, at
every configuration (checked at random ones, seeded).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from formation.example_robots import ARM_ALIASES, example_robot_by_name, example_robot_data_dir, example_robot_names
from formation.robot import Robot

RNG_SEED = 20261215


def _cases():
    for alias in ARM_ALIASES:
        model = pin.buildModelFromUrdf(str(example_robot_by_name(alias)))
        for joint in model.names[1:]:
            if model.joints[model.getJointId(joint)].nq == 1:
                yield alias, joint


@pytest.mark.parametrize(("alias", "joint"), list(_cases()))
def test_every_joint_of_every_aliased_arm_can_be_locked_and_the_rest_is_the_full_model_held_there(alias, joint):
    urdf = example_robot_by_name(alias)
    full = pin.buildModelFromUrdf(str(urdf))
    value = 0.1
    robot = Robot.from_urdf("r", urdf, locked_joints={joint: value})
    assert joint not in robot.joint_names and robot.n == full.nv - 1
    assert any(frame.name == joint for frame in robot.model.frames), "the locked joint's frame keeps its name"
    locked = full.joints[full.getJointId(joint)].idx_q
    free = [k for k in range(full.nq) if k != locked]
    np.random.seed(RNG_SEED)  # pin.randomConfiguration draws from NumPy's global generator
    full_data, data = full.createData(), robot.model.createData()
    for _ in range(3):
        q = pin.randomConfiguration(full, np.maximum(full.lowerPositionLimit, -3.0), np.minimum(full.upperPositionLimit, 3.0))
        q[locked] = value
        H_full = pin.crba(full, full_data, q)
        H_full = np.triu(H_full) + np.triu(H_full, 1).T
        H = pin.crba(robot.model, data, q[free])
        H = np.triu(H) + np.triu(H, 1).T
        np.testing.assert_allclose(H, H_full[np.ix_(free, free)], rtol=0, atol=1e-12 * max(1.0, np.abs(H_full).max()))


def test_the_so100_gripper_locks_although_a_link_has_its_name():
    # A link and a joint are both called 'gripper': buildReducedModel alone refuses that.
    robot = Robot.from_urdf("so", example_robot_by_name("so100"), locked_joints={"gripper": 0.0}, load_visuals=True)
    assert robot.joint_names == ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll")
    assert robot.visual_model is not None and robot.visual_model.ngeoms > 0
    assert sum(frame.name == "gripper" for frame in robot.model.frames) == 2  # the link, and the held joint


def test_every_urdf_of_example_robot_data_has_a_name():
    robots = example_robot_data_dir() / "robots"
    named = set(example_robot_names().values())
    every = {str(path.relative_to(robots)) for path in robots.glob("*/**/*.urdf")}
    assert every and every <= named, sorted(every - named)
    assert example_robot_by_name("kinova").parent.name == "robots"  # kept under robots/, not urdf/
    assert example_robot_by_name("tiago").is_file()
