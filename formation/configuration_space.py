"""A robot's configuration space: formation's coordinates ``q``, tangent velocities ``v``, and the group laws.

A robot's configuration ``q`` has :attr:`ConfigurationSpace.nq` entries and its
velocity ``v`` has :attr:`ConfigurationSpace.nv` (Pinocchio's tangent velocity,
what H, C, G and every Jacobian are taken with respect to). Joint by joint:

* revolute and prismatic joints: one coordinate each, rad or m, ``q̇ = v``;
* continuous joints: their angle lifted to ℝ (not Pinocchio's ``(cos θ, sin θ)``):
  ℝ is the universal cover of SO(2), so ``q + v`` is Pinocchio's ``integrate``
  exactly and the shortest difference is the wrapped one;
* a **root joint** (joint 1, on the universe), the robot moving in its base frame:
  ``planar``, SE(2), ``q = (x, y, cos θ, sin θ)``, ``v = (v_x, v_y, ω)`` in the body
  frame; ``free_flyer``, SE(3), ``q = (x, y, z, q_x, q_y, q_z, q_w)`` (a unit
  quaternion), ``v = (v, ω)`` in the body frame. Their coordinates are Pinocchio's.

Positions move by :meth:`integrate` (``q ⊕ v``) and compare by :meth:`difference`
(``q₁ ⊖ q₀``, the tangent vector with ``q₀ ⊕ (q₁ ⊖ q₀) = q₁``), Pinocchio's Lie-group
API on the robot's model, except a planar root's block: :mod:`formation.se2` computes
the same maps without Pinocchio's cancellations at small angles. A model without a root joint is a vector space in these
coordinates (:attr:`flat`): ``integrate`` is ``q + v``, ``difference`` is
``q₁ − q₀`` with continuous rows wrapped to (−π, π], as fixed-base arms have
always been computed.

:meth:`transport` and :meth:`velocity_cross` give what a law needs to follow a
moving reference on the group: the reference's body velocity seen in the robot's
body frame, ``Ad(q⁻¹ q_d) v_d`` on the root, and its rate ``−ad(v) (Ad v_d)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from . import se2
from .errors import ConfigurationError, RobotModelError, list_choices

#: Pinocchio's continuous joints (revolute without limits: nq = 2 for (cos θ, sin θ), nv = 1).
CONTINUOUS_JOINTS = frozenset(
    {"JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned"}
)

#: The root joints formation moves, by Pinocchio's joint type: their kind's name.
ROOT_JOINTS = {"JointModelPlanar": "planar", "JointModelFreeFlyer": "free_flyer"}

_PRISMATIC = ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")


def wrap_angles(x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """``x`` with the entries where ``mask`` is True wrapped to (−π, π], rad (a new array).

    This is the shortest angle, as ``pin.difference`` gives it for a continuous
    joint: 3.0 − (−3.0) wraps to 6 − 2π ≈ −0.283. ``mask=None`` wraps every entry.
    ``x`` may have any shape whose last axis matches ``mask``.

    >>> import numpy as np
    >>> wrap_angles(np.array([3.5, 3.5]), np.array([True, False])).round(6)  # only the first is an angle
    array([-2.783185,  3.5     ])
    """
    x = np.asarray(x, dtype=float)
    wrapped = np.pi - np.mod(np.pi - x, 2.0 * np.pi)
    if mask is None:
        return wrapped
    return np.where(mask, wrapped, x)


@dataclass(frozen=True)
class RootJoint:
    """The joint that moves a robot as a whole in its base frame (always joint 1, coordinates first).

    Attributes:
        kind: ``"planar"`` (SE(2)) or ``"free_flyer"`` (SE(3)).
        name: the joint's name in the model.
        nq: its coordinates in ``q``: 4 ``(x, y, cos θ, sin θ)`` or 7 ``(x, y, z, q_x, q_y, q_z, q_w)``.
        nv: its velocity coordinates: 3 ``(v_x, v_y, ω_z)`` or 6 ``(v, ω)``, body frame, m/s and rad/s.
        twist_rows: the rows of a twist ``[v; ω]`` (6,) its velocity spans: (0, 1, 5) or (0, …, 5).

    >>> from formation.paper import PLANAR_2DOF_URDF
    >>> from formation.robot import Robot
    >>> root = Robot.from_urdf("base", PLANAR_2DOF_URDF, root_joint="planar").root
    >>> root.kind, root.nq, root.nv, root.twist_rows  # (cos θ, sin θ) in q; the twist's x, y, ω_z
    ('planar', 4, 3, (0, 1, 5))
    """

    kind: str
    name: str
    nq: int
    nv: int
    twist_rows: tuple[int, ...]

    @property
    def embedding(self) -> np.ndarray:
        """``P`` (6, nv): the root's velocity as a body twist ``[v; ω]`` is ``P v_root``."""
        out = np.zeros((6, self.nv))
        out[list(self.twist_rows), range(self.nv)] = 1.0
        return out


_ROOTS = {
    "planar": dict(nq=4, nv=3, twist_rows=(0, 1, 5)),
    "free_flyer": dict(nq=7, nv=6, twist_rows=(0, 1, 2, 3, 4, 5)),
}


class ConfigurationSpace:
    """One robot model's configuration manifold, in formation's coordinates (the module docstring).

    Built once per model; a fixed-base model without continuous joints costs
    nothing (``q`` is Pinocchio's configuration, ``integrate`` is ``+``).

    Attributes:
        nq: entries of ``q``.
        nv: entries of ``v`` (the robot's degrees of freedom).
        root: the root joint, or ``None`` for a fixed base.
        flat: no root joint: the space is a vector space in these coordinates.
        continuous: True for the entries of ``q`` that are continuous joints' lifted angles, shape (nq,).
        identity: ``q`` is Pinocchio's configuration itself (no continuous joint).

    Raises:
        RobotModelError: a planar or free-flyer joint that is not the root (joint 1 on the
            universe), or a joint with nq != nv other than those and continuous joints.

    >>> import numpy as np
    >>> from formation.paper import PLANAR_2DOF_URDF
    >>> from formation.robot import Robot
    >>> space = Robot.from_urdf("base", PLANAR_2DOF_URDF, root_joint="planar").coordinates
    >>> q = space.integrate(space.neutral(), np.array([1.0, 0.0, 0.0, 0.2, 0.0]))  # 1 m along x
    >>> q[:2], space.difference(space.neutral(), q)
    (array([1., 0.]), array([1. , 0. , 0. , 0.2, 0. ]))
    """

    def __init__(self, model: pin.Model, name: str = "robot") -> None:
        self.model = model
        self.nv = model.nv
        self.root: RootJoint | None = None
        plain_q, plain_f, angle_q, angle_v, angle_f, unsupported = [], [], [], [], [], []
        f = 0  # the next entry of formation's q
        for j in range(1, model.njoints):
            joint = model.joints[j]
            kind = joint.shortname()
            if kind in ROOT_JOINTS:
                if j != 1 or model.parents[j] != 0:
                    raise RobotModelError(
                        f"robot {name!r}: joint {model.names[j]!r} is {ROOT_JOINTS[kind]} but not the root; "
                        "a planar or floating joint must join the robot's first link to the world"
                    )
                self.root = RootJoint(ROOT_JOINTS[kind], model.names[j], **_ROOTS[ROOT_JOINTS[kind]])
            elif kind in CONTINUOUS_JOINTS:
                angle_q.append(joint.idx_q)
                angle_v.append(joint.idx_v)
                angle_f.append(f)
                f += 1
                continue
            elif joint.nq != joint.nv:
                unsupported.append(f"{model.names[j]} ({kind})")
                continue
            plain_q.extend(range(joint.idx_q, joint.idx_q + joint.nq))
            plain_f.extend(range(f, f + joint.nq))
            f += joint.nq
        if unsupported:
            raise RobotModelError(
                f"robot {name!r}: joints {list_choices(unsupported)} have nq != nv (spherical joints, say); "
                "formation supports revolute, prismatic and continuous joints, and a planar or "
                "free-flyer root"
            )
        self.nq = f
        self.flat = self.root is None
        self.identity = not angle_q
        self.continuous = np.zeros(self.nq, dtype=bool)
        self.continuous[angle_f] = True
        self._plain_q, self._plain_f = np.array(plain_q, dtype=np.intp), np.array(plain_f, dtype=np.intp)
        self._cos_q = np.array(angle_q, dtype=np.intp)
        self._sin_q = self._cos_q + 1
        #: the velocity rows of the continuous joints (behind a root's), whose differences wrap
        self.continuous_rows = np.array(angle_v, dtype=np.intp)
        self._angle_f = np.array(angle_f, dtype=np.intp)
        self._eye = np.eye(self.nv)
        self._root_embedding = None if self.root is None else self.root.embedding
        # a planar root's block by formation.se2 (Pinocchio's SE(2) cancels at small angles), every
        # other joint's by Pinocchio (a root is joint 1: its block comes first in q and v)
        self._planar = self.root is not None and self.root.kind == "planar"

    # -- coordinates ------------------------------------------------------------------

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration (model.nq,) of ``q`` (nq,); ``q`` itself without continuous joints."""
        if self.identity:
            return q
        q = np.asarray(q, dtype=float)
        out = np.empty(self.model.nq)
        out[self._plain_q] = q[self._plain_f]
        angles = q[self._angle_f]
        out[self._cos_q] = np.cos(angles)
        out[self._sin_q] = np.sin(angles)
        return out

    def coordinates(self, configuration: np.ndarray) -> np.ndarray:
        """``q`` (nq,) of a Pinocchio configuration (model.nq,): continuous angles in (−π, π]."""
        configuration = np.asarray(configuration, dtype=float)
        if self.identity:
            return configuration.copy()
        out = np.empty(self.nq)
        out[self._plain_f] = configuration[self._plain_q]
        out[self._angle_f] = np.arctan2(configuration[self._sin_q], configuration[self._cos_q])
        return out

    def neutral(self) -> np.ndarray:
        """Every joint at 0, the root (if any) at the base frame's origin and axes, shape (nq,)."""
        return self.coordinates(pin.neutral(self.model))

    # -- the group laws -----------------------------------------------------------------

    def integrate(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``q ⊕ v`` (nq,): where ``q`` goes moving at the constant tangent velocity ``v`` (nv,) for 1 s."""
        if self.flat:
            return q + v
        moved = pin.integrate(self.model, self.configuration(q), v)
        if self._planar:
            moved[:4] = se2.integrate(q, v)
        if self.identity:
            return moved
        out = self.coordinates(moved)
        out[self._angle_f] = np.asarray(q, dtype=float)[self._angle_f] + v[self.continuous_rows]  # lifted, exact
        return out

    def difference(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """``q_to ⊖ q_from`` (nv,): the tangent vector at ``q_from`` with ``q_from ⊕ it = q_to``.

        Continuous joints and the root's angles take the short way (rad, in (−π, π]).
        """
        if self.flat:
            delta = np.asarray(q_to, dtype=float) - np.asarray(q_from, dtype=float)
            return delta if self.identity else wrap_angles(delta, self.continuous)
        out = pin.difference(self.model, self.configuration(q_from), self.configuration(q_to))
        if self._planar:
            out[:3] = se2.difference(q_from, q_to)
        return out

    def difference_jacobians(self, q_from: np.ndarray, q_to: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(∂(q_to ⊖ q_from)/∂q_from, ∂(q_to ⊖ q_from)/∂q_to)``, each (nv, nv), in tangent coordinates.

        ``(−I, I)`` for a flat space; on a root the second is ``Jlog(q_from⁻¹ q_to)``.
        """
        if self.flat:
            return -self._eye, self._eye
        a, b = self.configuration(q_from), self.configuration(q_to)
        d0 = pin.dDifference(self.model, a, b, pin.ArgumentPosition.ARG0)
        d1 = pin.dDifference(self.model, a, b, pin.ArgumentPosition.ARG1)
        if self._planar:  # (block diagonal: joint by joint)
            d0[:3, :3], d1[:3, :3] = se2.difference_jacobians(q_from, q_to)
        return d0, d1

    def difference_rate(self, q_from: np.ndarray, q_to: np.ndarray, v_to: np.ndarray) -> np.ndarray:
        """``d/dt (q_to ⊖ q_from)`` (nv,) while ``q_to`` moves at the body velocity ``v_to`` (``q_from`` still).

        ``∂(q_to ⊖ q_from)/∂q_to · v_to``: ``v_to`` itself (the same array) in a flat space;
        on a root, the inverse of the exponential's right Jacobian applied to it.
        """
        if self.flat:
            return v_to
        a, b = self.configuration(q_from), self.configuration(q_to)
        jacobian = pin.dDifference(self.model, a, b, pin.ArgumentPosition.ARG1)
        if self._planar:
            jacobian[:3, :3] = se2.log_jacobian(q_from, q_to)
        return jacobian @ v_to

    def transport(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """The map (nv, nv) of body velocities at ``q_from`` to body velocities at ``q_to``.

        On the root, ``Ad(M_to⁻¹ M_from)`` (the same motion seen from the other body
        frame); the identity on every other joint. ``−J₁⁻¹ J₀`` of :meth:`difference_jacobians`.
        """
        if self.flat:
            return self._eye
        out = self._eye.copy()
        r, P = self.root, self._root_embedding
        adjoint = (self.root_placement(q_to).inverse() * self.root_placement(q_from)).action
        out[: r.nv, : r.nv] = P.T @ adjoint @ P
        return out

    def velocity_cross(self, v: np.ndarray, w: np.ndarray) -> np.ndarray:
        """``ad(v) w`` (nv,): the motion cross product on the root's rows, zero on the joints' rows.

        ``d/dt (transport(q_d, q) w) = transport(q_d, q) ẇ − ad(v) transport(q_d, q) w``
        along ``q̇ = v``, ``q̇_d = w`` (the body velocities).
        """
        out = np.zeros(self.nv)
        if self.flat:
            return out
        r, P = self.root, self._root_embedding
        twist = pin.Motion(P @ v[: r.nv]).cross(pin.Motion(P @ w[: r.nv])).vector
        out[: r.nv] = twist[list(r.twist_rows)]
        return out

    def root_rows(self) -> slice:
        """The rows of ``v`` (and the leading entries' block of ``q``'s) that belong to the root; empty without one."""
        return slice(0, 0 if self.root is None else self.root.nv)

    # -- the root's pose ----------------------------------------------------------------

    def root_placement(self, q: np.ndarray) -> pin.SE3:
        """The root's pose in the base frame (identity for a fixed base)."""
        if self.root is None:
            return pin.SE3.Identity()
        q = np.asarray(q, dtype=float)
        if self.root.kind == "free_flyer":
            return pin.XYZQUATToSE3(q[:7])
        x, y, c, s = q[:4]
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return pin.SE3(rotation, np.array([x, y, 0.0]))

    def root_coordinates(self, pose: pin.SE3, tolerance: float = 1e-9) -> np.ndarray:
        """The root's coordinates (root.nq,) placing it at ``pose`` in the base frame.

        Raises:
            ConfigurationError: no root, or a planar root asked for z ≠ 0 or a rotation
                other than about z (roll, pitch ≠ 0), beyond ``tolerance`` (m, rad).
        """
        if self.root is None:
            raise ConfigurationError("a fixed-base robot has no root to place")
        if self.root.kind == "free_flyer":
            return np.asarray(pin.SE3ToXYZQUAT(pose), dtype=float)
        z = float(pose.translation[2]) + 0.0  # (+ 0.0: no "-0" in the message)
        roll, pitch, yaw = pin.rpy.matrixToRpy(pose.rotation) + 0.0
        if abs(z) > tolerance or abs(roll) > tolerance or abs(pitch) > tolerance:
            raise ConfigurationError(
                f"a planar root moves in its base frame's x-y plane: it takes z = 0 and roll = pitch = 0, "
                f"got z = {z:g} m, roll = {roll:g} rad, pitch = {pitch:g} rad (the base placement sets the plane)"
            )
        return np.array([pose.translation[0], pose.translation[1], np.cos(yaw), np.sin(yaw)])

    def check(self, q: np.ndarray, label: str = "q", tolerance: float = 1e-6) -> None:
        """Raise :class:`ConfigurationError` unless the root's rotation in ``q`` (nq,) is a unit quaternion or (cos, sin)."""
        if self.root is None:
            return
        block = np.asarray(q, dtype=float)[3:7] if self.root.kind == "free_flyer" else np.asarray(q, dtype=float)[2:4]
        norm = float(np.linalg.norm(block))
        if not abs(norm - 1.0) <= tolerance:
            what = "quaternion (q_x, q_y, q_z, q_w)" if self.root.kind == "free_flyer" else "(cos θ, sin θ)"
            raise ConfigurationError(
                f"{label}: the {self.root.kind} root's {what} has norm {norm:.6g}, not 1 (place the root from a "
                "pose with Robot.configuration_from)"
            )

    # -- labels -----------------------------------------------------------------------

    def labels(self) -> tuple[list[str], list[str]]:
        """Names with units of ``q``'s entries (nq) and of ``v``'s (nv), in order (for reports)."""
        model = self.model
        q_labels, v_labels = [], []
        for j in range(1, model.njoints):
            name, kind = model.names[j], model.joints[j].shortname()
            if kind == "JointModelPlanar":
                q_labels += [f"{name}.x (m)", f"{name}.y (m)", f"{name}.cos θ", f"{name}.sin θ"]
                v_labels += [f"{name}.v_x (m/s, body)", f"{name}.v_y (m/s, body)", f"{name}.ω_z (rad/s)"]
            elif kind == "JointModelFreeFlyer":
                q_labels += [f"{name}.{c} (m)" for c in "xyz"] + [f"{name}.q_{c}" for c in "xyzw"]
                v_labels += [f"{name}.v_{c} (m/s, body)" for c in "xyz"] + [f"{name}.ω_{c} (rad/s, body)" for c in "xyz"]
            else:
                unit = "m" if kind in _PRISMATIC else "rad"
                q_labels += [f"{name} ({unit})"] * (1 if kind in CONTINUOUS_JOINTS else model.joints[j].nq)
                v_labels += [f"{name} ({unit}/s)"] * model.joints[j].nv
        return q_labels, v_labels


def rk4_step(space: ConfigurationSpace, q: np.ndarray, x: np.ndarray, h: float, rates) -> tuple[np.ndarray, np.ndarray]:
    """One classical Runge-Kutta step of ``q̇ = w(q, x)`` (a body velocity), ``ẋ = r(q, x)``, on the manifold.

    Munthe-Kaas's form (RKMK4): the stages are ``q ⊕ ξ`` for tangent vectors ξ at the
    step's start, whose rates ``ξ̇ = difference_rate(q, q ⊕ ξ, w)`` (the exponential's
    inverse right Jacobian) make RK4's weights act on a vector space: fourth order,
    and every stage and the result on the manifold. In a flat space ``q ⊕ ξ = q + ξ``
    and ``ξ̇ = w``: this is the classical RK4, operation for operation.

    Args:
        space: the configuration space of ``q``.
        q: the configuration at the step's start (nq,).
        x: the other state (a velocity (nv,), or an empty array).
        h: the step, s.
        rates: ``rates(c, q, x) -> (w, ẋ)`` at the stage time ``t + c h`` (c = 0, ½, ½, 1).

    >>> import numpy as np
    >>> from formation.paper import PLANAR_2DOF_URDF
    >>> from formation.robot import Robot
    >>> space = Robot.from_urdf("arm", PLANAR_2DOF_URDF).coordinates
    >>> q, x = rk4_step(space, np.zeros(2), np.ones(2), 0.1, lambda t, q, x: (x, np.zeros(2)))  # q̇ = x, ẋ = 0
    >>> q, x
    (array([0.1, 0.1]), array([1., 1.]))
    """
    w1, r1 = rates(0.0, q, x)
    q2, x2 = space.integrate(q, 0.5 * h * w1), x + 0.5 * h * r1
    w2, r2 = rates(0.5, q2, x2)
    w2 = space.difference_rate(q, q2, w2)
    q3, x3 = space.integrate(q, 0.5 * h * w2), x + 0.5 * h * r2
    w3, r3 = rates(0.5, q3, x3)
    w3 = space.difference_rate(q, q3, w3)
    q4, x4 = space.integrate(q, h * w3), x + h * r3
    w4, r4 = rates(1.0, q4, x4)
    w4 = space.difference_rate(q, q4, w4)
    return space.integrate(q, h / 6.0 * (w1 + 2.0 * w2 + 2.0 * w3 + w4)), x + h / 6.0 * (r1 + 2.0 * r2 + 2.0 * r3 + r4)


def root_offset_pose(kind: str, offset: ArrayLike) -> pin.SE3:
    """A relative root pose from its offset coordinates: planar ``(x, y, θ)``, free flyer ``(x, y, z, roll, pitch, yaw)``.

    >>> import numpy as np
    >>> pose = root_offset_pose("planar", [0.5, 0.0, np.pi / 2])
    >>> pose.translation, np.round(pose.rotation[:2, 0], 12)
    (array([0.5, 0. , 0. ]), array([0., 1.]))
    """
    offset = np.asarray(offset, dtype=float)
    if kind == "planar":
        x, y, theta = offset
        return pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, theta), np.array([x, y, 0.0]))
    return pin.SE3(pin.rpy.rpyToMatrix(*offset[3:]), offset[:3].copy())


def root_offset_coordinates(kind: str, pose: pin.SE3) -> np.ndarray:
    """The inverse of :func:`root_offset_pose` (planar: the rotation's yaw).

    >>> import numpy as np
    >>> root_offset_coordinates("planar", root_offset_pose("planar", [0.5, -0.2, 0.3])).round(12)
    array([ 0.5, -0.2,  0.3])
    """
    rpy = pin.rpy.matrixToRpy(pose.rotation)
    if kind == "planar":
        return np.array([pose.translation[0], pose.translation[1], rpy[2]])
    return np.concatenate([pose.translation, rpy])
