"""Formation constraints ``f_ij(q_i, q_j) = 0`` (eqs. 2-7) and their Jacobians.

A constraint is a stateless description of one edge's residual. The residual
``Δf_ij = f_ij(q_i, q_j)`` is the paper's *virtual force* (eq. 4); the desired
formation is ``Δf_ij = 0``. Every constraint gives

* :meth:`Constraint.residual`: ``f_ij``, shape (m,);
* :meth:`Constraint.jacobians`: ``J_ij = ∂f/∂q_i`` (m, n_i) and ``J_ji = ∂f/∂q_j`` (m, n_j),
  eqs. 6-7, so that ``ḟ_ij = J_ij q̇_i + J_ji q̇_j`` (eq. 5);
* :meth:`Constraint.jacobian_rates`: ``J̇_ij`` and ``J̇_ji`` along (q̇_i, q̇_j), which the
  tracking controller needs to differentiate its references exactly.

Robot ``i`` is the edge's first robot, ``j`` its second. Task-space residuals
are in the world frame, with each robot's base placement applied.

Every Jacobian is with respect to the robots' tangent velocities ``v``
(:attr:`Robot.n` columns), and every rate is the time derivative along
``q̇ = v`` (``q`` moving by ``Robot.integrate``): for a fixed-base arm these are the
joint velocities, for a robot on a planar or free-flyer root the root's body twist
comes first.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from .configuration_space import root_offset_coordinates, root_offset_pose
from .errors import ConstraintDimensionError, list_choices
from .log6 import jlog6, jlog6_and_rate
from .robot import Robot, wrap_angles

JacobianPair = tuple[np.ndarray, np.ndarray]


class Constraint(ABC):
    """One edge's formation constraint ``f(q_i, q_j) ∈ R^m``.

    >>> import numpy as np
    >>> from formation.constraints import JointSynchronization
    >>> from formation.paper import planar_arms
    >>> a, b = planar_arms(2)
    >>> edge = JointSynchronization()
    >>> edge.dimension(a, b), edge.residual(a, np.array([0.3, 0.1]), b, np.array([0.1, 0.1]))
    (2, array([0.2, 0. ]))
    """

    #: Short name used in scenario files and error messages.
    kind: str = ""
    #: Unit of the residual rows, for tables and figures.
    unit: str = ""

    @abstractmethod
    def dimension(self, robot_i: Robot, robot_j: Robot) -> int:
        """Number of residual rows m for this pair of robots."""

    def check(self, robot_i: Robot, robot_j: Robot) -> None:
        """Raise :class:`ConstraintDimensionError` if the constraint cannot join these robots."""

    @abstractmethod
    def residual(self, robot_i: Robot, q_i: np.ndarray, robot_j: Robot, q_j: np.ndarray) -> np.ndarray:
        """``f_ij(q_i, q_j)``, shape (m,)."""

    @abstractmethod
    def jacobians(
        self, robot_i: Robot, q_i: np.ndarray, robot_j: Robot, q_j: np.ndarray
    ) -> JacobianPair:
        """``(J_ij, J_ji) = (∂f/∂q_i, ∂f/∂q_j)``, shapes (m, n_i) and (m, n_j) (eqs. 6-7)."""

    def jacobians_many(self, robot_i: Robot, q_i: np.ndarray, robot_j: Robot, q_j: np.ndarray) -> JacobianPair:
        """:meth:`jacobians` at each row of ``q_i`` (K, nq_i) and ``q_j`` (K, nq_j): shapes (K, m, n_i), (K, m, n_j).

        Row by row here; a kind whose Jacobians are the frames' own evaluates them for all rows at
        once (:meth:`formation.robot.Robot.frame_jacobians`), equal to rounding.
        """
        pairs = [self.jacobians(robot_i, a, robot_j, b) for a, b in zip(q_i, q_j)]
        m = self.dimension(robot_i, robot_j)
        return (np.array([p[0] for p in pairs]).reshape(len(pairs), m, robot_i.n),
                np.array([p[1] for p in pairs]).reshape(len(pairs), m, robot_j.n))

    @abstractmethod
    def jacobian_rates(
        self,
        robot_i: Robot,
        q_i: np.ndarray,
        v_i: np.ndarray,
        robot_j: Robot,
        q_j: np.ndarray,
        v_j: np.ndarray,
    ) -> JacobianPair:
        """``(J̇_ij, J̇_ji)``: time derivatives of :meth:`jacobians` along ``q̇_i = v_i, q̇_j = v_j``."""

    def terms(
        self,
        robot_i: Robot,
        q_i: np.ndarray,
        v_i: np.ndarray,
        robot_j: Robot,
        q_j: np.ndarray,
        v_j: np.ndarray,
    ) -> tuple[np.ndarray, JacobianPair, JacobianPair]:
        """``(residual, jacobians, jacobian_rates)`` at once (a kind may share their common terms)."""
        return (
            self.residual(robot_i, q_i, robot_j, q_j),
            self.jacobians(robot_i, q_i, robot_j, q_j),
            self.jacobian_rates(robot_i, q_i, v_i, robot_j, q_j, v_j),
        )

    #: True when both Jacobians are constant for every pair of robots, so their rates are zero.
    constant_jacobians: bool = False

    def has_constant_jacobians(self, robot_i: Robot, robot_j: Robot) -> bool:
        """True when both Jacobians are constant for these two robots (their rates are then zero)."""
        return self.constant_jacobians


class JointSynchronization(Constraint):
    """Joint synchronisation ``f = q_i − q_j − c`` (the paper's eq. 47, with an optional offset).

    Both robots need the same number of joints. ``J_ij = I``, ``J_ji = −I``.

    Continuous joints (either robot's, :attr:`Robot.continuous`): their rows
    are the shortest angle, ``q_i − q_j − c`` wrapped to (−π, π], which is
    ``pin.difference(q_j + c, q_i)`` on SO(2): 3.0 and −3.0 rad differ by
    6 − 2π ≈ −0.283 rad, not 6. The wrap is locally the identity, so the
    Jacobians stay ±I (the residual jumps by 2π only where the two angles are
    exactly opposite, where the short way is not unique).

    Roots (both robots on the same kind of root joint): the root's rows are the
    difference on the group, the relative pose of the two roots against the
    desired one, ``log(T_d⁻¹ X_j⁻¹ X_i)`` with ``X`` each root's world placement
    (:meth:`Robot.root_placement`): 6 rows ``[v; ω]`` for free flyers, the 3 rows
    ``(x, y, θ)`` of SE(2) for planar roots (whose base frames' z axes must be
    parallel). Its Jacobians are those of :class:`FramePoseOffset` on the two root
    frames, whose body twists are the roots' velocities; they are no longer constant.

    Args:
        offset: ``c``, rad (or m for prismatic joints); a scalar or one value
            per joint. Zero gives the paper's ``q_i − q_j = 0``. With roots, one
            value per velocity coordinate, the root's first: the desired pose of
            root i in root j's frame, planar ``(x, y, θ)``, free flyer
            ``(x, y, z, roll, pitch, yaw)`` (m, rad), then the joints' offsets.

    >>> import numpy as np
    >>> from formation.paper import planar_arms
    >>> a, b = planar_arms(2)
    >>> q_a, q_b = np.array([0.5, 0.0]), np.array([0.2, 0.0])
    >>> JointSynchronization(offset=0.1).residual(a, q_a, b, q_b)
    array([ 0.2, -0.1])
    >>> [J.tolist() for J in JointSynchronization().jacobians(a, q_a, b, q_b)]
    [[[1.0, 0.0], [0.0, 1.0]], [[-1.0, -0.0], [-0.0, -1.0]]]
    """

    kind = "joint_sync"
    unit = "rad"
    constant_jacobians = True

    def __init__(self, offset: ArrayLike = 0.0) -> None:
        self.offset = np.asarray(offset, dtype=float)
        if self.offset.ndim > 1:
            raise ConstraintDimensionError(
                f"joint_sync offset must be a scalar or a vector, got shape {self.offset.shape}"
            )

    def dimension(self, robot_i: Robot, robot_j: Robot) -> int:
        return robot_i.n

    def has_constant_jacobians(self, robot_i: Robot, robot_j: Robot) -> bool:
        return robot_i.root is None and robot_j.root is None

    def check(self, robot_i: Robot, robot_j: Robot) -> None:
        if robot_i.n != robot_j.n:
            raise ConstraintDimensionError(
                f"joint_sync between {robot_i.name!r} ({robot_i.n} joints) and "
                f"{robot_j.name!r} ({robot_j.n} joints) needs equal joint counts"
            )
        kinds = [None if r.root is None else r.root.kind for r in (robot_i, robot_j)]
        if kinds[0] != kinds[1]:
            raise ConstraintDimensionError(
                f"joint_sync between {robot_i.name!r} (root: {kinds[0] or 'none, a fixed base'}) and "
                f"{robot_j.name!r} (root: {kinds[1] or 'none, a fixed base'}) needs the same kind of root"
            )
        if self.offset.ndim == 1 and self.offset.shape[0] != robot_i.n:
            raise ConstraintDimensionError(
                f"joint_sync between {robot_i.name!r} and {robot_j.name!r}: offset has "
                f"{self.offset.shape[0]} entries, the robots have {robot_i.n} joints"
            )
        if kinds[0] is not None and self.offset.ndim == 0 and self.offset != 0.0:
            raise ConstraintDimensionError(
                f"joint_sync between {robot_i.name!r} and {robot_j.name!r} (on {kinds[0]} roots): give the "
                f"offset as {robot_i.n} values, the root's pose first, not one number for all"
            )
        if kinds[0] == "planar":
            tilt = robot_j.base_placement.rotation.T @ robot_i.base_placement.rotation
            if not np.allclose(tilt[:, 2], (0.0, 0.0, 1.0), rtol=0.0, atol=1e-9):
                raise ConstraintDimensionError(
                    f"joint_sync between the planar roots of {robot_i.name!r} and {robot_j.name!r}: their base "
                    "frames' z axes must be parallel (the roots move in parallel planes)"
                )

    @staticmethod
    def wrapped_rows(robot_i: Robot, robot_j: Robot) -> np.ndarray:
        """The rows that are wrapped: a continuous joint on either robot, shape (n,), bool (never a root's)."""
        if robot_i.root is None and robot_j.root is None:
            return robot_i.coordinates.continuous | robot_j.coordinates.continuous
        at = robot_i.root.nq
        joints = robot_i.coordinates.continuous[at:] | robot_j.coordinates.continuous[at:]
        return np.concatenate([np.zeros(robot_i.root.nv, dtype=bool), joints])

    def residual(self, robot_i, q_i, robot_j, q_j):
        if robot_i.root is not None:
            return self._with_roots(robot_i, q_i, robot_j, q_j, None)[0]
        residual = q_i - q_j - self.offset
        if robot_i.coordinates.identity and robot_j.coordinates.identity:
            return residual
        return wrap_angles(residual, self.wrapped_rows(robot_i, robot_j))

    def jacobians(self, robot_i, q_i, robot_j, q_j):
        if robot_i.root is not None:
            return self._with_roots(robot_i, q_i, robot_j, q_j, None)[1]
        n = robot_i.n
        return np.eye(n), -np.eye(n)

    def jacobian_rates(self, robot_i, q_i, v_i, robot_j, q_j, v_j):
        if robot_i.root is not None:
            return self._with_roots(robot_i, q_i, robot_j, q_j, (v_i, v_j))[2]
        n = robot_i.n
        return np.zeros((n, n)), np.zeros((n, n))

    def terms(self, robot_i, q_i, v_i, robot_j, q_j, v_j):
        if robot_i.root is not None:  # one evaluation of the roots' relative pose for all three
            return self._with_roots(robot_i, q_i, robot_j, q_j, (v_i, v_j))
        return super().terms(robot_i, q_i, v_i, robot_j, q_j, v_j)

    def offset_at(self, robot_i: Robot, q_i: np.ndarray, robot_j: Robot, q_j: np.ndarray) -> np.ndarray:
        """The offset ``c`` (n,) that makes the residual zero at ``(q_i, q_j)``: ``q_i − q_j``, the roots' relative pose first."""
        if robot_i.root is None:
            return np.asarray(q_i, dtype=float) - np.asarray(q_j, dtype=float)
        at = robot_i.root.nq
        relative = robot_j.root_placement(q_j).inverse() * robot_i.root_placement(q_i)
        joints = np.asarray(q_i, dtype=float)[at:] - np.asarray(q_j, dtype=float)[at:]
        return np.concatenate([root_offset_coordinates(robot_i.root.kind, relative), joints])

    def _with_roots(self, robot_i, q_i, robot_j, q_j, velocities):
        """(residual, Jacobians, rates or None) of an edge between two rooted robots (rates with ``velocities``)."""
        root, n = robot_i.root, robot_i.n
        offset = np.broadcast_to(self.offset, (n,))
        rows = list(root.twist_rows)
        at_q, at_v = root.nq, root.nv
        desired_inverse = root_offset_pose(root.kind, offset[:at_v]).inverse()
        X_i, X_j = robot_i.root_placement(q_i), robot_j.root_placement(q_j)
        j_T_i = X_j.inverse() * X_i
        error = desired_inverse * j_T_i
        joints = np.asarray(q_i, dtype=float)[at_q:] - np.asarray(q_j, dtype=float)[at_q:] - offset[at_v:]
        wrapped = self.wrapped_rows(robot_i, robot_j)[at_v:]
        residual = np.concatenate([pin.log6(error).vector[rows], wrap_angles(joints, wrapped)])
        local = np.zeros((6, n))  # each root frame's LOCAL Jacobian: its body twist is the root's velocity
        local[:, :at_v] = root.embedding
        j_ij, j_ji = np.zeros((n, n)), np.zeros((n, n))
        j_ij[at_v:, at_v:] = np.eye(n - at_v)
        j_ji[at_v:, at_v:] = -np.eye(n - at_v)
        pose_ij, pose_ji = _relative_pose_jacobians(error, j_T_i, local, local)
        j_ij[:at_v], j_ji[:at_v] = pose_ij[rows], pose_ji[rows]
        rates = None
        if velocities is not None:
            still = np.zeros((6, n))  # d/dt of a root frame's LOCAL Jacobian: constant
            rate_ij, rate_ji = _relative_pose_rates(error, j_T_i, local, still, local, still, *velocities)
            rates = (np.zeros((n, n)), np.zeros((n, n)))
            rates[0][:at_v], rates[1][:at_v] = rate_ij[rows], rate_ji[rows]
        return residual, (j_ij, j_ji), rates

    def __repr__(self) -> str:
        return f"JointSynchronization(offset={self.offset.tolist()})"


_AXES = {"x": 0, "y": 1, "z": 2}


class FramePositionOffset(Constraint):
    """Frame position offset ``f = S (p_i(q_i) − p_j(q_j) − d)``, world frame.

    ``p_i`` is the origin of ``frame_i`` on robot i in the world frame (base
    placement applied), likewise ``p_j``; ``d`` is the desired offset
    ``p_i − p_j`` in metres. ``S`` selects the world axes that are constrained
    (all three by default; ``axes="xz"`` gives a planar formation in the
    world's x-z plane).

    Jacobians: ``J_ij = S J_p,i``, ``J_ji = −S J_p,j`` with ``J_p`` the
    world-frame linear rows of the frame Jacobian; their rates come from
    Pinocchio's ``getFrameJacobianTimeVariation``.

    >>> import numpy as np
    >>> from formation.paper import planar_arms
    >>> a, b = planar_arms(2)  # bases 0.5 m apart along y
    >>> q = np.array([0.3, 0.2])
    >>> edge = FramePositionOffset("tool", "tool", offset=(0.0, -0.5, 0.0))
    >>> bool(abs(edge.residual(a, q, b, q)).max() < 1e-12)  # the same joints: p_a − p_b is the bases' offset
    True
    >>> FramePositionOffset("tool", "tool", axes="xz").dimension(a, b)
    2
    """

    kind = "frame_offset"
    unit = "m"

    def __init__(
        self,
        frame_i: str,
        frame_j: str,
        offset: ArrayLike = (0.0, 0.0, 0.0),
        axes: str | Sequence[str] = "xyz",
    ) -> None:
        self.frame_i = frame_i
        self.frame_j = frame_j
        axes_list = list(axes)
        unknown = [a for a in axes_list if a not in _AXES]
        if unknown or not axes_list or len(set(axes_list)) != len(axes_list):
            raise ConstraintDimensionError(
                f"frame_offset axes must be distinct letters among {list_choices(_AXES)}, got {axes!r}"
            )
        self.axes = "".join(axes_list)
        self._rows = [_AXES[a] for a in axes_list]
        offset_array = np.asarray(offset, dtype=float)
        if offset_array.shape == (3,):
            self.offset = offset_array[self._rows]
        elif offset_array.shape == (len(self._rows),):
            self.offset = offset_array
        else:
            raise ConstraintDimensionError(
                f"frame_offset offset must have 3 entries (x, y, z) or one per constrained "
                f"axis ({len(self._rows)}), got shape {offset_array.shape}"
            )

    def dimension(self, robot_i, robot_j):
        return len(self._rows)

    def check(self, robot_i, robot_j):
        robot_i.frame_id(self.frame_i)
        robot_j.frame_id(self.frame_j)

    def residual(self, robot_i, q_i, robot_j, q_j):
        p_i = robot_i.frame_position(q_i, self.frame_i)
        p_j = robot_j.frame_position(q_j, self.frame_j)
        return (p_i - p_j)[self._rows] - self.offset

    def jacobians(self, robot_i, q_i, robot_j, q_j):
        j_i = robot_i.frame_jacobian(q_i, self.frame_i)[self._rows]
        j_j = robot_j.frame_jacobian(q_j, self.frame_j)[self._rows]
        return j_i, -j_j

    def jacobians_many(self, robot_i, q_i, robot_j, q_j):
        j_i = robot_i.frame_jacobians(q_i, self.frame_i)[1]
        j_j = robot_j.frame_jacobians(q_j, self.frame_j)[1]
        return j_i[:, self._rows], -j_j[:, self._rows]

    def jacobian_rates(self, robot_i, q_i, v_i, robot_j, q_j, v_j):
        r_i = robot_i.frame_jacobian_time_variation(q_i, v_i, self.frame_i)[self._rows]
        r_j = robot_j.frame_jacobian_time_variation(q_j, v_j, self.frame_j)[self._rows]
        return r_i, -r_j

    def __repr__(self) -> str:
        return (
            f"FramePositionOffset({self.frame_i!r}, {self.frame_j!r}, "
            f"offset={self.offset.tolist()}, axes={self.axes!r})"
        )


class FramePoseOffset(Constraint):
    """Relative pose ``f = log6(T_d⁻¹ · T_j⁻¹ T_i) ∈ R⁶`` of two frames (SE(3)).

    ``T_i``, ``T_j`` are the world placements of ``frame_i`` and ``frame_j``;
    ``T_d`` is the desired pose of frame_i seen from frame_j (``offset_xyz`` in m,
    ``offset_rpy`` in rad, URDF convention). The residual is Pinocchio's
    ``log6`` of the pose error, expressed in the desired frame: rows 0-2 linear
    (m), rows 3-5 angular (rad); it is zero exactly when ``T_j⁻¹ T_i = T_d``.

    Jacobians, with ``E = T_d⁻¹ T_j⁻¹ T_i`` and ``J^L`` the frames' LOCAL Jacobians
    (``ν = J^L q̇`` the frame's body twist ``[v; ω]``):
    ``J_ij = Jlog6(E) J_i^L`` and ``J_ji = −Jlog6(E) Ad(T_i⁻¹ T_j) J_j^L``, since E's
    body twist is ``ξ = ν_i − Ad(T_i⁻¹ T_j) ν_j`` and ``ḟ = Jlog6(E) ξ``. ``Jlog6`` is
    :func:`formation.log6.jlog6` (Pinocchio's formula, evaluated without the
    cancellation ``pin.Jlog6`` has between 1e-4 and 1e-2 rad).

    Their rates are exact (:meth:`jacobian_rates`): with ``X = T_i⁻¹ T_j``,
    ``d/dt Ad(X) = Ad(X) ad(ν_j) − ad(ν_i) Ad(X)`` and ``d/dt Jlog6(E)`` in closed
    form along ξ (:func:`formation.log6.jlog6_rate`),
    ``J̇_ij = J̇log6 J_i^L + Jlog6 J̇_i^L`` and
    ``J̇_ji = −(J̇log6 Ad(X) J_j^L + Jlog6 (d/dt Ad(X)) J_j^L + Jlog6 Ad(X) J̇_j^L)``,
    with ``J̇^L`` Pinocchio's LOCAL ``getFrameJacobianTimeVariation``.

    >>> import numpy as np
    >>> from formation.paper import planar_arms
    >>> a, b = planar_arms(2)
    >>> edge = FramePoseOffset("tool", "tool", offset_xyz=(0.0, -0.5, 0.0))
    >>> q = np.array([0.3, 0.2])
    >>> bool(abs(edge.residual(a, q, b, q)).max() < 1e-12)
    True
    >>> edge.dimension(a, b)
    6
    """

    kind = "frame_pose"
    unit = "m, rad"

    def __init__(
        self,
        frame_i: str,
        frame_j: str,
        offset_xyz: ArrayLike = (0.0, 0.0, 0.0),
        offset_rpy: ArrayLike = (0.0, 0.0, 0.0),
    ) -> None:
        xyz = np.asarray(offset_xyz, dtype=float)
        rpy = np.asarray(offset_rpy, dtype=float)
        if xyz.shape != (3,) or rpy.shape != (3,):
            raise ConstraintDimensionError(
                f"frame_pose offset_xyz and offset_rpy need 3 entries each, got shapes {xyz.shape} and {rpy.shape}"
            )
        self.frame_i, self.frame_j = frame_i, frame_j
        self.desired = pin.SE3(pin.rpy.rpyToMatrix(*rpy), xyz)
        self._desired_inverse = self.desired.inverse()

    @property
    def desired_inverse(self) -> pin.SE3:
        """``T_d⁻¹``, as the residual uses it (the compiled loop takes it as is)."""
        return self._desired_inverse

    def dimension(self, robot_i, robot_j):
        return 6

    def check(self, robot_i, robot_j):
        robot_i.frame_id(self.frame_i)
        robot_j.frame_id(self.frame_j)

    def _error(self, robot_i, q_i, robot_j, q_j):
        placement_i = robot_i.frame_placement(q_i, self.frame_i)
        placement_j = robot_j.frame_placement(q_j, self.frame_j)
        j_T_i = placement_j.inverse() * placement_i
        return self._desired_inverse * j_T_i, j_T_i

    def residual(self, robot_i, q_i, robot_j, q_j):
        error, _ = self._error(robot_i, q_i, robot_j, q_j)
        return pin.log6(error).vector

    def jacobians(self, robot_i, q_i, robot_j, q_j):
        error, j_T_i = self._error(robot_i, q_i, robot_j, q_j)
        local_i = robot_i.frame_jacobian_local(q_i, self.frame_i)
        local_j = robot_j.frame_jacobian_local(q_j, self.frame_j)
        return _relative_pose_jacobians(error, j_T_i, local_i, local_j)

    def jacobian_rates(self, robot_i, q_i, v_i, robot_j, q_j, v_j):
        error, j_T_i = self._error(robot_i, q_i, robot_j, q_j)
        local_i, rate_i = _local_jacobian_and_rate(robot_i, q_i, v_i, self.frame_i)
        local_j, rate_j = _local_jacobian_and_rate(robot_j, q_j, v_j, self.frame_j)
        return _relative_pose_rates(error, j_T_i, local_i, rate_i, local_j, rate_j, v_i, v_j)

    def __repr__(self) -> str:
        rpy = pin.rpy.matrixToRpy(self.desired.rotation)
        return (
            f"FramePoseOffset({self.frame_i!r}, {self.frame_j!r}, offset_xyz={self.desired.translation.tolist()}, "
            f"offset_rpy={rpy.tolist()})"
        )


def _relative_pose_jacobians(error: pin.SE3, j_T_i: pin.SE3, local_i: np.ndarray, local_j: np.ndarray) -> JacobianPair:
    """``(Jlog6(E) J_i^L, −Jlog6(E) Ad(T_i⁻¹ T_j) J_j^L)`` for ``E = T_d⁻¹ T_j⁻¹ T_i`` (``j_T_i = T_j⁻¹ T_i``)."""
    jlog = jlog6(error)
    return jlog @ local_i, -jlog @ j_T_i.inverse().action @ local_j


def _relative_pose_rates(error, j_T_i, local_i, rate_i, local_j, rate_j, v_i, v_j) -> JacobianPair:
    """The time derivatives of :func:`_relative_pose_jacobians` along ``q̇_i = v_i``, ``q̇_j = v_j``.

    ``rate_i``, ``rate_j``: ``d/dt J^L`` of each frame (:class:`FramePoseOffset`'s docstring has the formulas).
    """
    adjoint = j_T_i.inverse().action  # Ad(T_i⁻¹ T_j), frame_j's twists in frame_i
    twist_i, twist_j = local_i @ v_i, local_j @ v_j
    jlog, jlog_rate = jlog6_and_rate(error, twist_i - adjoint @ twist_j)  # along E's body twist ξ
    adjoint_rate = adjoint @ pin.Motion(twist_j).action - pin.Motion(twist_i).action @ adjoint
    moved_j = adjoint @ local_j
    rate_ij = jlog_rate @ local_i + jlog @ rate_i
    rate_ji = -(jlog_rate @ moved_j + jlog @ (adjoint_rate @ local_j + adjoint @ rate_j))
    return rate_ij, rate_ji


def _local_jacobian_and_rate(robot: Robot, q: np.ndarray, v: np.ndarray, frame: str) -> JacobianPair:
    """A frame's LOCAL Jacobian (6, n) and its time derivative along ``q̇ = v`` (Pinocchio's LOCAL
    ``getFrameJacobianTimeVariation``, which is ``d/dt J^L``; the base placement does not enter)."""
    fid = robot.frame_id(frame)
    pin.computeJointJacobiansTimeVariation(robot.model, robot.data, robot.configuration(q), v)
    pin.updateFramePlacements(robot.model, robot.data)
    local = pin.getFrameJacobian(robot.model, robot.data, fid, pin.ReferenceFrame.LOCAL)
    rate = pin.getFrameJacobianTimeVariation(robot.model, robot.data, fid, pin.ReferenceFrame.LOCAL)
    return local, rate


class FrameDistance(Constraint):
    """Distance between two frames ``f = |p_i(q_i) − p_j(q_j)| − d``, one row (m).

    The constraint of distance-based formations: only the frames' mutual
    distance is held, not their offset's direction, so the formation may turn
    and move as a rigid body. ``p_i``, ``p_j`` are the frames' origins in the
    world frame (base placements applied), ``d > 0`` the desired distance in
    metres.

    With ``δ = p_i − p_j``, ``ρ = |δ|``, ``u = δ/ρ`` and ``J_p`` the world-frame
    linear rows of each frame's Jacobian: ``J_ij = uᵀ J_p,i``, ``J_ji = −uᵀ J_p,j``.
    Their rates along ``(q̇_i, q̇_j)``: ``δ̇ = J_p,i q̇_i − J_p,j q̇_j``,
    ``u̇ = (δ̇ − u uᵀ δ̇)/ρ``, ``J̇_ij = u̇ᵀ J_p,i + uᵀ J̇_p,i``,
    ``J̇_ji = −(u̇ᵀ J_p,j + uᵀ J̇_p,j)``. Where the frames meet (``ρ = 0``, far from
    any formation with ``d > 0``) ``u`` is taken as the world's x axis.

    >>> FrameDistance("tool", "tool", 0.5)
    FrameDistance('tool', 'tool', distance=0.5)
    """

    kind = "distance"
    unit = "m"

    def __init__(self, frame_i: str, frame_j: str, distance: float) -> None:
        value = float(distance)
        if not value > 0.0 or not np.isfinite(value):
            raise ConstraintDimensionError(f"distance must be a positive number of metres, got {distance!r}")
        self.frame_i, self.frame_j = frame_i, frame_j
        self.distance = value

    def dimension(self, robot_i, robot_j):
        return 1

    def check(self, robot_i, robot_j):
        robot_i.frame_id(self.frame_i)
        robot_j.frame_id(self.frame_j)

    def _direction(self, robot_i, q_i, robot_j, q_j) -> tuple[np.ndarray, float]:
        """``(u, ρ)``: the unit vector from p_j to p_i (world) and the frames' distance."""
        delta = robot_i.frame_position(q_i, self.frame_i) - robot_j.frame_position(q_j, self.frame_j)
        rho = float(np.linalg.norm(delta))
        return (delta / rho if rho > 0.0 else np.array([1.0, 0.0, 0.0])), rho

    def residual(self, robot_i, q_i, robot_j, q_j):
        return np.array([self._direction(robot_i, q_i, robot_j, q_j)[1] - self.distance])

    def jacobians(self, robot_i, q_i, robot_j, q_j):
        u, _ = self._direction(robot_i, q_i, robot_j, q_j)
        j_i = robot_i.frame_jacobian(q_i, self.frame_i)[:3]
        j_j = robot_j.frame_jacobian(q_j, self.frame_j)[:3]
        return (u @ j_i)[None, :], -(u @ j_j)[None, :]

    def jacobians_many(self, robot_i, q_i, robot_j, q_j):
        p_i, j_i = robot_i.frame_jacobians(q_i, self.frame_i)
        p_j, j_j = robot_j.frame_jacobians(q_j, self.frame_j)
        delta = p_i - p_j
        rho = np.linalg.norm(delta, axis=1)
        u = np.where(rho[:, None] > 0.0, delta / np.where(rho > 0.0, rho, 1.0)[:, None], [1.0, 0.0, 0.0])
        return (np.einsum("kr,krn->kn", u, j_i[:, :3])[:, None, :],
                -np.einsum("kr,krn->kn", u, j_j[:, :3])[:, None, :])

    def jacobian_rates(self, robot_i, q_i, v_i, robot_j, q_j, v_j):
        u, rho = self._direction(robot_i, q_i, robot_j, q_j)
        j_i = robot_i.frame_jacobian(q_i, self.frame_i)[:3]
        j_j = robot_j.frame_jacobian(q_j, self.frame_j)[:3]
        r_i = robot_i.frame_jacobian_time_variation(q_i, v_i, self.frame_i)[:3]
        r_j = robot_j.frame_jacobian_time_variation(q_j, v_j, self.frame_j)[:3]
        delta_rate = j_i @ v_i - j_j @ v_j
        u_rate = (delta_rate - u * (u @ delta_rate)) / rho if rho > 0.0 else np.zeros(3)
        return (u_rate @ j_i + u @ r_i)[None, :], -(u_rate @ j_j + u @ r_j)[None, :]

    def __repr__(self) -> str:
        return f"FrameDistance({self.frame_i!r}, {self.frame_j!r}, distance={self.distance!r})"


#: Constraint kinds by their scenario-file name.
CONSTRAINT_KINDS: dict[str, type[Constraint]] = {
    JointSynchronization.kind: JointSynchronization,
    FramePositionOffset.kind: FramePositionOffset,
    FramePoseOffset.kind: FramePoseOffset,
    FrameDistance.kind: FrameDistance,
}
