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
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from .errors import ConstraintDimensionError, list_choices
from .log6 import jlog6, jlog6_and_rate
from .robot import Robot, wrap_angles

JacobianPair = tuple[np.ndarray, np.ndarray]


class Constraint(ABC):
    """One edge's formation constraint ``f(q_i, q_j) ∈ R^m``."""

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

    #: True when both Jacobians are constant, so their rates are zero.
    constant_jacobians: bool = False


class JointSynchronization(Constraint):
    """Joint synchronisation ``f = q_i − q_j − c`` (the paper's eq. 47, with an optional offset).

    Both robots need the same number of joints. ``J_ij = I``, ``J_ji = −I``.

    Continuous joints (either robot's, :attr:`Robot.continuous`): their rows
    are the shortest angle, ``q_i − q_j − c`` wrapped to (−π, π], which is
    ``pin.difference(q_j + c, q_i)`` on SO(2): 3.0 and −3.0 rad differ by
    6 − 2π ≈ −0.283 rad, not 6. The wrap is locally the identity, so the
    Jacobians stay ±I (the residual jumps by 2π only where the two angles are
    exactly opposite, where the short way is not unique).

    Args:
        offset: ``c``, rad (or m for prismatic joints); a scalar or one value
            per joint. Zero gives the paper's ``q_i − q_j = 0``.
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

    def check(self, robot_i: Robot, robot_j: Robot) -> None:
        if robot_i.n != robot_j.n:
            raise ConstraintDimensionError(
                f"joint_sync between {robot_i.name!r} ({robot_i.n} joints) and "
                f"{robot_j.name!r} ({robot_j.n} joints) needs equal joint counts"
            )
        if self.offset.ndim == 1 and self.offset.shape[0] != robot_i.n:
            raise ConstraintDimensionError(
                f"joint_sync between {robot_i.name!r} and {robot_j.name!r}: offset has "
                f"{self.offset.shape[0]} entries, the robots have {robot_i.n} joints"
            )

    @staticmethod
    def wrapped_rows(robot_i: Robot, robot_j: Robot) -> np.ndarray:
        """The rows that are wrapped: a continuous joint on either robot, shape (n,), bool."""
        return robot_i.coordinates.continuous | robot_j.coordinates.continuous

    def residual(self, robot_i, q_i, robot_j, q_j):
        residual = q_i - q_j - self.offset
        if robot_i.coordinates.identity and robot_j.coordinates.identity:
            return residual
        return wrap_angles(residual, self.wrapped_rows(robot_i, robot_j))

    def jacobians(self, robot_i, q_i, robot_j, q_j):
        n = robot_i.n
        return np.eye(n), -np.eye(n)

    def jacobian_rates(self, robot_i, q_i, v_i, robot_j, q_j, v_j):
        n = robot_i.n
        return np.zeros((n, n)), np.zeros((n, n))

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
        jlog = jlog6(error)
        local_i = robot_i.frame_jacobian_local(q_i, self.frame_i)
        local_j = robot_j.frame_jacobian_local(q_j, self.frame_j)
        return jlog @ local_i, -jlog @ j_T_i.inverse().action @ local_j

    def jacobian_rates(self, robot_i, q_i, v_i, robot_j, q_j, v_j):
        error, j_T_i = self._error(robot_i, q_i, robot_j, q_j)
        local_i, rate_i = _local_jacobian_and_rate(robot_i, q_i, v_i, self.frame_i)
        local_j, rate_j = _local_jacobian_and_rate(robot_j, q_j, v_j, self.frame_j)
        adjoint = j_T_i.inverse().action  # Ad(T_i⁻¹ T_j), frame_j's twists in frame_i
        twist_i, twist_j = local_i @ v_i, local_j @ v_j
        jlog, jlog_rate = jlog6_and_rate(error, twist_i - adjoint @ twist_j)  # along E's body twist ξ
        adjoint_rate = adjoint @ pin.Motion(twist_j).action - pin.Motion(twist_i).action @ adjoint
        moved_j = adjoint @ local_j
        rate_ij = jlog_rate @ local_i + jlog @ rate_i
        rate_ji = -(jlog_rate @ moved_j + jlog @ (adjoint_rate @ local_j + adjoint @ rate_j))
        return rate_ij, rate_ji

    def __repr__(self) -> str:
        rpy = pin.rpy.matrixToRpy(self.desired.rotation)
        return (
            f"FramePoseOffset({self.frame_i!r}, {self.frame_j!r}, offset_xyz={self.desired.translation.tolist()}, "
            f"offset_rpy={rpy.tolist()})"
        )


def _local_jacobian_and_rate(robot: Robot, q: np.ndarray, v: np.ndarray, frame: str) -> JacobianPair:
    """A frame's LOCAL Jacobian (6, n) and its time derivative along ``q̇ = v`` (Pinocchio's LOCAL
    ``getFrameJacobianTimeVariation``, which is ``d/dt J^L``; the base placement does not enter)."""
    fid = robot.frame_id(frame)
    pin.computeJointJacobiansTimeVariation(robot.model, robot.data, robot.configuration(q), v)
    pin.updateFramePlacements(robot.model, robot.data)
    local = pin.getFrameJacobian(robot.model, robot.data, fid, pin.ReferenceFrame.LOCAL)
    rate = pin.getFrameJacobianTimeVariation(robot.model, robot.data, fid, pin.ReferenceFrame.LOCAL)
    return local, rate


#: Constraint kinds by their scenario-file name.
CONSTRAINT_KINDS: dict[str, type[Constraint]] = {
    JointSynchronization.kind: JointSynchronization,
    FramePositionOffset.kind: FramePositionOffset,
    FramePoseOffset.kind: FramePoseOffset,
}
