"""Robots that move, and teams of them, for the tests of moving robots.

* :func:`base`, :func:`flyer`: the project's holonomic base (planar root) and free flyer;
* :func:`mobile_arm`: the planar 2-DOF arm on a planar root (a mobile manipulator, n = 5);
  :func:`flying_arm` a body on a free flyer with a shoulder and a continuous wrist (n = 8),
  :func:`wheeled_arm` a planar root carrying a continuous joint and a revolute one, built in code;
* :func:`random_state`: a seeded configuration (a pose for the root) and velocity;
* :class:`TwistReference`: a leader moving at a constant body twist ``q_d(t) = q_0 ⊕ t v_d``
  (a circle for a planar root, a helix for a free flyer), exact and cheap to sample.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from formation.paper import PLANAR_2DOF_URDF
from formation.reference import ConfigurationReference, ReferenceSample
from formation.robot import Robot, placement
from formation.shipped import ROBOTS_DIR

BASE_URDF = ROBOTS_DIR / "holonomic_base.urdf"
FLYER_URDF = ROBOTS_DIR / "free_flyer.urdf"


def base(name: str = "base", where=None) -> Robot:
    return Robot.from_urdf(name, BASE_URDF, where, root_joint="planar")


def flyer(name: str = "flyer", where=None) -> Robot:
    return Robot.from_urdf(name, FLYER_URDF, where, root_joint="free_flyer")


def mobile_arm(name: str = "mobile", where=None) -> Robot:
    return Robot.from_urdf(name, PLANAR_2DOF_URDF, where, root_joint="planar")


def flying_arm(name: str = "flying", where=None) -> Robot:
    """A massive body on a free-flyer root carrying a revolute shoulder and a continuous wrist: nq = 9, n = 8."""
    return built_robot(name, pin.JointModelFreeFlyer(), ("hull", "shoulder", "wrist"), (pin.JointModelRY(), pin.JointModelRUBX()), where)


def wheeled_arm(name: str = "wheeled", where=None) -> Robot:
    """A planar root, a continuous joint about z (a turret) and a revolute elbow: nq = 6, n = 5."""
    return built_robot(name, pin.JointModelPlanar(), ("root", "turret", "elbow"), (pin.JointModelRUBZ(), pin.JointModelRY()), where)


def built_robot(name, root, names, joints, where=None) -> Robot:
    """A root and a chain of joints, each body with a seeded random inertia, a ``tool`` frame at the end."""
    model = pin.Model()
    rng = np.random.default_rng(5)
    parent = 0
    for k, joint in enumerate((root, *joints)):
        offset = pin.SE3.Identity() if k == 0 else pin.SE3(np.eye(3), np.array([0.2, 0.05, 0.3]))
        parent = model.addJoint(parent, joint, offset, names[k])
        A = rng.normal(size=(3, 3))
        inertia = pin.Inertia(rng.uniform(1.0, 3.0), rng.uniform(-0.1, 0.1, 3), A @ A.T * 0.02 + 0.01 * np.eye(3))
        model.appendBodyToJoint(parent, inertia, pin.SE3.Identity())
    model.addFrame(pin.Frame("tool", parent, 0, pin.SE3(np.eye(3), np.array([0.3, 0.0, 0.1])), pin.FrameType.OP_FRAME))
    return Robot(name, model, where)


def random_state(robot: Robot, rng, speed: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """A configuration (the root at a random pose, joints in ±1.2 rad) and a velocity (normal, × speed)."""
    joints = rng.uniform(-1.2, 1.2, robot.nq - (0 if robot.root is None else robot.root.nq))
    if robot.root is None:
        q = joints
    elif robot.root.kind == "planar":
        q = robot.configuration_from(joints, root_xyz=(*rng.uniform(-2, 2, 2), 0.0), root_rpy=(0.0, 0.0, rng.uniform(-3, 3)))
    else:
        q = robot.configuration_from(joints, root_xyz=rng.uniform(-2, 2, 3), root_rpy=rng.uniform(-1.5, 1.5, 3))
    return q, speed * rng.normal(size=robot.n)


def along(robot: Robot, q: np.ndarray, v: np.ndarray, t: float) -> np.ndarray:
    """``q ⊕ t v``: where ``q`` is after ``t`` seconds at the constant body velocity ``v``."""
    return robot.integrate(q, t * v)


class TwistReference(ConfigurationReference):
    """``q_d(t) = q_0 ⊕ t v_d``, ``q̇_d = v_d``, ``q̈_d = 0``: a constant body twist (and joint rates)."""

    def __init__(self, robot: Robot, q0: np.ndarray, twist: np.ndarray) -> None:
        self.robot, self.q0, self.twist = robot, np.asarray(q0, dtype=float), np.asarray(twist, dtype=float)

    def sample(self, t: float) -> ReferenceSample:
        return ReferenceSample(self.robot.integrate(self.q0, t * self.twist), self.twist.copy(), np.zeros(self.robot.n))


def on_floor(xyz=(0.0, 0.0, 0.0), yaw: float = 0.0) -> pin.SE3:
    """A base placement with its z axis up (a floor at height z)."""
    return placement(xyz, (0.0, 0.0, yaw))


class SlidingCircleReference(ConfigurationReference):
    """A planar root sliding round a circle without turning: ``p = c + r (cos ωt, sin ωt)``, heading fixed.

    Its body velocity ``Rᵀ ṗ`` turns all the time (``Rᵀ p̈`` its exact rate, as the heading does not move), so a delayed
    message is a different one: the errors Theorem 3 bounds by ``c Δt`` are there.
    """

    def __init__(self, robot: Robot, center, radius: float, frequency: float, heading: float = 0.0) -> None:
        self.robot, self.center, self.radius = robot, np.asarray(center, dtype=float), float(radius)
        self.omega, self.heading = 2 * np.pi * float(frequency), float(heading)
        c, s = np.cos(heading), np.sin(heading)
        self._to_body = np.array([[c, s], [-s, c]])

    def sample(self, t: float) -> ReferenceSample:
        angle, r, w = self.omega * t, self.radius, self.omega
        p = self.center + r * np.array([np.cos(angle), np.sin(angle)])
        q = self.robot.configuration_from(np.zeros(self.robot.nq - 4), root_xyz=(*p, 0.0), root_rpy=(0.0, 0.0, self.heading))
        v, a = np.zeros(self.robot.n), np.zeros(self.robot.n)
        v[:2] = self._to_body @ (r * w * np.array([-np.sin(angle), np.cos(angle)]))
        a[:2] = self._to_body @ (-r * w * w * np.array([np.cos(angle), np.sin(angle)]))
        return ReferenceSample(q, v, a)
