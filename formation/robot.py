"""`Robot`: one fixed-base manipulator, its dynamics and its kinematics in the world frame.

A robot is a named Pinocchio model with its own ``pin.Data`` and a base
placement ``world_T_base``. Pinocchio works in the base frame; this class
applies the base placement so that everything it returns about frames is in
the world frame, and it turns gravity into the base frame so that a tilted or
upside-down base has the right gravity torque.

Dynamics are the paper's eq. 1, ``H(q) q̈ + C(q, q̇) q̇ + G(q) = u``:
``H`` from CRBA (symmetrised: Pinocchio fills the upper triangle only),
``C`` from ``computeCoriolisMatrix`` (Ḣ − 2C is skew-symmetric, i.e. the
paper's ``½Ḣ + S``), ``G`` from ``computeGeneralizedGravity`` and forward
dynamics from ABA.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from .errors import LockedJointError, RobotModelError, UnknownFrameError, list_choices
from .example_robots import example_robot_package_dirs
from .model_checks import check_rigid_bodies, loaded_quietly

#: Gravity in the world frame, m/s².
WORLD_GRAVITY = np.array([0.0, 0.0, -9.81])

#: Pinocchio's continuous joints (revolute without limits: nq = 2 for (cos θ, sin θ), nv = 1).
CONTINUOUS_JOINTS = frozenset(
    {"JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned"}
)


def wrap_angles(x: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """``x`` with the entries where ``mask`` is True wrapped to (−π, π], rad (a new array).

    This is the shortest angle, as ``pin.difference`` gives it for a continuous
    joint: 3.0 − (−3.0) wraps to 6 − 2π ≈ −0.283. ``mask=None`` wraps every entry.
    ``x`` may have any shape whose last axis matches ``mask``.
    """
    x = np.asarray(x, dtype=float)
    wrapped = np.pi - np.mod(np.pi - x, 2.0 * np.pi)
    if mask is None:
        return wrapped
    return np.where(mask, wrapped, x)


class JointCoordinates:
    """The map between formation's joint vector ``q`` (nv,) and Pinocchio's configuration (nq,).

    Every joint with ``nq = nv`` keeps its coordinates; a continuous joint's
    angle θ becomes ``(cos θ, sin θ)``. Built once per model: the conversion
    is two index gathers (and nothing at all for a model without continuous joints).

    Attributes:
        continuous: True for the degrees of freedom of continuous joints, shape (nv,).
        identity: the model has no continuous joint (``q`` is Pinocchio's configuration).
    """

    def __init__(self, model: pin.Model) -> None:
        self.nq, self.nv = model.nq, model.nv
        self.continuous = np.zeros(model.nv, dtype=bool)
        plain_q, plain_v, angle_q, angle_v = [], [], [], []
        for j in range(1, model.njoints):
            joint = model.joints[j]
            if joint.shortname() in CONTINUOUS_JOINTS:
                angle_q.append(joint.idx_q)
                angle_v.append(joint.idx_v)
                self.continuous[joint.idx_v] = True
            else:
                plain_q.extend(range(joint.idx_q, joint.idx_q + joint.nq))
                plain_v.extend(range(joint.idx_v, joint.idx_v + joint.nv))
        self.identity = not angle_q
        self._plain_q, self._plain_v = np.array(plain_q, dtype=np.intp), np.array(plain_v, dtype=np.intp)
        self._cos_q = np.array(angle_q, dtype=np.intp)
        self._sin_q = self._cos_q + 1
        self._angle_v = np.array(angle_v, dtype=np.intp)

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration (nq,) of joint coordinates ``q`` (nv,); ``q`` itself without continuous joints."""
        if self.identity:
            return q
        q = np.asarray(q, dtype=float)
        out = np.empty(self.nq)
        out[self._plain_q] = q[self._plain_v]
        angles = q[self._angle_v]
        out[self._cos_q] = np.cos(angles)
        out[self._sin_q] = np.sin(angles)
        return out

    def coordinates(self, configuration: np.ndarray) -> np.ndarray:
        """Joint coordinates (nv,) of a Pinocchio configuration (nq,): continuous angles in (−π, π]."""
        configuration = np.asarray(configuration, dtype=float)
        if self.identity:
            return configuration.copy()
        out = np.empty(self.nv)
        out[self._plain_v] = configuration[self._plain_q]
        out[self._angle_v] = np.arctan2(configuration[self._sin_q], configuration[self._cos_q])
        return out


def placement(xyz: ArrayLike = (0.0, 0.0, 0.0), rpy: ArrayLike = (0.0, 0.0, 0.0)) -> pin.SE3:
    """Rigid placement from a translation (m) and roll-pitch-yaw angles (rad), URDF convention."""
    rotation = pin.rpy.rpyToMatrix(*np.asarray(rpy, dtype=float))
    return pin.SE3(rotation, np.asarray(xyz, dtype=float))


class Robot:
    """A named fixed-base manipulator.

    Attributes:
        name: the robot's name in the formation.
        model: its ``pin.Model`` (a private copy: gravity is set per robot).
        data: its ``pin.Data``, scratch space for every call below.
        base_placement: ``world_T_base``, the base frame in the world frame (read-only).
        visual_model: the URDF's visual geometry, if it was loaded.
        urdf_path: where the model came from, if from a file.
    """

    def __init__(
        self,
        name: str,
        model: pin.Model,
        base_placement: pin.SE3 | None = None,
        *,
        visual_model: pin.GeometryModel | None = None,
        urdf_path: Path | None = None,
        package_dirs: Sequence[str] = (),
    ) -> None:
        if not isinstance(name, str) or not name:
            raise RobotModelError(f"a robot needs a non-empty name, got {name!r}")
        self.name = name
        self.model = pin.Model(model)
        self._base_placement = pin.SE3.Identity() if base_placement is None else pin.SE3(base_placement)
        self.visual_model = visual_model
        self.urdf_path = urdf_path
        self.package_dirs = tuple(package_dirs)
        self._check_model()
        self.coordinates = JointCoordinates(self.model)
        # Pinocchio expresses gravity in the model's (base) frame.
        self.model.gravity.linear = self._base_placement.rotation.T @ WORLD_GRAVITY
        self.data = self.model.createData()
        self._frame_ids: dict[str, int] | None = None
        self._lower = np.tril_indices(self.model.nv, -1)
        self._rotation = self._base_placement.rotation.copy()
        self._translation = self._base_placement.translation.copy()

    @property
    def base_placement(self) -> pin.SE3:
        """``world_T_base`` (a copy): fixed at construction, since gravity depends on it."""
        return pin.SE3(self._base_placement)

    @classmethod
    def from_urdf(
        cls,
        name: str,
        urdf_path: str | Path,
        base_placement: pin.SE3 | None = None,
        *,
        package_dirs: Sequence[str | Path] = (),
        load_visuals: bool = False,
        locked_joints: Mapping[str, float] | None = None,
    ) -> "Robot":
        """Load a fixed-base robot from a URDF file.

        Args:
            name: the robot's name in the formation.
            urdf_path: the URDF file.
            base_placement: ``world_T_base``; identity if omitted.
            package_dirs: where ``package://`` mesh URIs are looked up (visuals only).
            load_visuals: also load the visual geometry (for the browser view).
            locked_joints: joints the formation must not move (a gripper's
                fingers, say), by name, with the value (rad or m) they are locked
                at; the robot keeps the remaining joints only (Pinocchio's
                ``buildReducedModel``).

        Raises:
            RobotModelError: the file is missing or cannot be parsed (the message
                holds urdfdom's own log lines), a moving link has no mass or an
                inertia no body has, a joint has a zero axis
                (:func:`formation.model_checks.check_rigid_bodies`), or the robot
                has joints the toolkit does not support.
        """
        path = Path(urdf_path)
        if path.is_dir():
            raise RobotModelError(f"robot {name!r}: the URDF path {path} is a directory, not a URDF file")
        if not path.exists():
            raise RobotModelError(f"robot {name!r}: URDF file not found: {path}")
        model = loaded_quietly(name, f"cannot parse URDF {path}", lambda: pin.buildModelFromUrdf(str(path)))
        visual_model = None
        dirs = [str(d) for d in package_dirs] + _default_package_dirs()
        if load_visuals:
            visual_model = loaded_quietly(
                name, f"cannot load the visual geometry of {path}",
                lambda: pin.buildGeomFromUrdf(model, str(path), pin.GeometryType.VISUAL, package_dirs=dirs),
            )
        if locked_joints:
            model, visual_model = _lock_joints(name, model, visual_model, locked_joints)
        check_rigid_bodies(model, name)  # (formation.model_checks: masses, inertias and axes, before anything runs)
        return cls(name, model, base_placement, visual_model=visual_model, urdf_path=path, package_dirs=dirs)

    def _check_model(self) -> None:
        if self.model.nv == 0:
            raise RobotModelError(f"robot {self.name!r}: the model has no moving joint")
        floating = [
            self.model.names[j]
            for j in range(1, self.model.njoints)
            if self.model.joints[j].shortname() in ("JointModelFreeFlyer", "JointModelPlanar")
        ]
        if floating:
            raise RobotModelError(
                f"robot {self.name!r}: joints {list_choices(floating)} are floating or planar "
                "(a mobile root); formation supports fixed-base manipulators only: remove the "
                "floating joint from the URDF (the base placement puts the robot in the world)"
            )
        unsupported = [
            f"{self.model.names[j]} ({self.model.joints[j].shortname()})"
            for j in range(1, self.model.njoints)
            if self.model.joints[j].nq != self.model.joints[j].nv
            and not (
                self.model.joints[j].shortname() in CONTINUOUS_JOINTS
                and (self.model.joints[j].nq, self.model.joints[j].nv) == (2, 1)
            )
        ]
        if unsupported:
            raise RobotModelError(
                f"robot {self.name!r}: joints {list_choices(unsupported)} have nq != nv "
                "(spherical or floating joints); formation supports revolute, prismatic and "
                "continuous joints"
            )

    # -- sizes and limits -------------------------------------------------------------

    @property
    def n(self) -> int:
        """Number of joints (degrees of freedom)."""
        return self.model.nv

    @property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(self.model.names[1:])

    @property
    def continuous(self) -> np.ndarray:
        """True for the joints that are continuous (angles lifted to ℝ, errors wrapped), shape (n,)."""
        return self.coordinates.continuous.copy()

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration (nq,) of the joint coordinates ``q`` (n,): ``(cos θ, sin θ)`` per continuous joint."""
        return self.coordinates.configuration(q)

    def joint_coordinates(self, configuration: np.ndarray) -> np.ndarray:
        """The joint coordinates (n,) of a Pinocchio configuration (nq,): continuous angles in (−π, π]."""
        return self.coordinates.coordinates(configuration)

    def joint_difference(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """``q_to − q_from`` (n,), continuous joints the short way (as ``pin.difference``), rad or m."""
        delta = np.asarray(q_to, dtype=float) - np.asarray(q_from, dtype=float)
        return delta if self.coordinates.identity else wrap_angles(delta, self.coordinates.continuous)

    @property
    def effort_limit(self) -> np.ndarray:
        """Joint torque limits from the URDF, N·m (or N), shape (n,)."""
        return np.asarray(self.model.effortLimit, dtype=float).copy()

    @property
    def position_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper joint limits from the URDF, rad (or m), each shape (n,); ∓inf for continuous joints."""
        lower = np.asarray(self.model.lowerPositionLimit, dtype=float)
        upper = np.asarray(self.model.upperPositionLimit, dtype=float)
        if self.coordinates.identity:
            return lower.copy(), upper.copy()
        c = self.coordinates
        low, high = np.full(self.n, -np.inf), np.full(self.n, np.inf)
        low[c._plain_v], high[c._plain_v] = lower[c._plain_q], upper[c._plain_q]
        return low, high

    @property
    def frame_names(self) -> tuple[str, ...]:
        """Distinct frame names, in model order."""
        return tuple(dict.fromkeys(frame.name for frame in self.model.frames))

    def frame_id(self, frame: str) -> int:
        """Index of a named frame; the error lists the valid names.

        URDFs may give a link and the fixed joint to it the same name (Unitree's
        Z1 does); the link (Pinocchio's BODY frame) wins, as it carries the geometry.
        """
        if self._frame_ids is None:
            ids: dict[str, int] = {}
            for index, item in enumerate(self.model.frames):
                if item.name not in ids or item.type == pin.FrameType.BODY:
                    ids[item.name] = index
            self._frame_ids = ids
        if frame not in self._frame_ids:
            raise UnknownFrameError(
                f"robot {self.name!r} has no frame {frame!r}; valid frames: "
                f"{list_choices(self._frame_ids)}"
            )
        return self._frame_ids[frame]

    # -- dynamics (eq. 1) -------------------------------------------------------------

    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        """Joint-space inertia ``H(q)``, shape (n, n), kg·m².

        CRBA's C++ core fills the upper triangle only; some Python bindings
        return it symmetrised, others not, so symmetrise here.
        """
        matrix = pin.crba(self.model, self.data, self.configuration(q)).copy()
        matrix[self._lower] = matrix.T[self._lower]  # copy the upper triangle down
        return matrix

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Coriolis matrix ``C(q, q̇)``, shape (n, n), with Ḣ − 2C skew-symmetric."""
        return pin.computeCoriolisMatrix(self.model, self.data, self.configuration(q), v).copy()

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """Generalised gravity ``G(q)``, shape (n,), N·m, for gravity in the world's −z."""
        return pin.computeGeneralizedGravity(self.model, self.data, self.configuration(q)).copy()

    def forward_dynamics(self, q: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Joint accelerations ``q̈ = H⁻¹ (u − C q̇ − G)``, shape (n,), by ABA."""
        return pin.aba(self.model, self.data, self.configuration(q), v, u).copy()

    # -- kinematics in the world frame ------------------------------------------------

    def frame_placement(self, q: np.ndarray, frame: str | int) -> pin.SE3:
        """``world_T_frame`` at configuration ``q``."""
        fid = self.frame_id(frame) if isinstance(frame, str) else frame
        pin.framesForwardKinematics(self.model, self.data, self.configuration(q))
        return self._base_placement * self.data.oMf[fid]

    def frame_position(self, q: np.ndarray, frame: str | int) -> np.ndarray:
        """Position of a frame's origin in the world frame, shape (3,), m."""
        fid = self.frame_id(frame) if isinstance(frame, str) else frame
        pin.framesForwardKinematics(self.model, self.data, self.configuration(q))
        return self._rotation @ self.data.oMf[fid].translation + self._translation

    def frame_jacobian(self, q: np.ndarray, frame: str | int) -> np.ndarray:
        """World-aligned Jacobian of a frame, shape (6, n): rows 0-2 ``∂p/∂q`` (world), 3-5 angular."""
        fid = self.frame_id(frame) if isinstance(frame, str) else frame
        jacobian = pin.computeFrameJacobian(
            self.model, self.data, self.configuration(q), fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        return self._rotate_rows(jacobian)

    def frame_jacobian_local(self, q: np.ndarray, frame: str | int) -> np.ndarray:
        """The frame's Jacobian in its own (LOCAL) frame, shape (6, n): the body twist ``[v; ω]``.

        The base placement does not enter: a body twist is the same in any world.
        """
        fid = self.frame_id(frame) if isinstance(frame, str) else frame
        return pin.computeFrameJacobian(
            self.model, self.data, self.configuration(q), fid, pin.ReferenceFrame.LOCAL
        ).copy()

    def frame_jacobian_time_variation(
        self, q: np.ndarray, v: np.ndarray, frame: str | int
    ) -> np.ndarray:
        """Time derivative of :meth:`frame_jacobian` along ``q̇ = v``, shape (6, n)."""
        fid = self.frame_id(frame) if isinstance(frame, str) else frame
        pin.computeJointJacobiansTimeVariation(self.model, self.data, self.configuration(q), v)
        pin.updateFramePlacements(self.model, self.data)
        rate = pin.getFrameJacobianTimeVariation(
            self.model, self.data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )
        return self._rotate_rows(rate)

    def _rotate_rows(self, jacobian: np.ndarray) -> np.ndarray:
        # The base is fixed, so rotating base-aligned rows into the world frame
        # commutes with differentiation in time.
        out = np.empty_like(jacobian)
        out[:3] = self._rotation @ jacobian[:3]
        out[3:] = self._rotation @ jacobian[3:]
        return out

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, n={self.n}, model={self.model.name!r})"


def _default_package_dirs() -> list[str]:
    """example-robot-data's share folder, so its ``package://`` mesh URIs resolve."""
    try:
        return [str(d) for d in example_robot_package_dirs()]
    except RobotModelError:
        return []


def _lock_joints(name, model, visual_model, locked: Mapping[str, float]):
    """Reduce ``model`` by locking the named joints at the given values."""
    unknown = [j for j in locked if not model.existJointName(j)]
    if unknown:
        raise LockedJointError(
            f"robot {name!r}: cannot lock unknown joints {list_choices(unknown)}; joints: "
            f"{list_choices(model.names[1:])}"
        )
    reference = pin.neutral(model)
    ids = []
    for joint, value in locked.items():
        jid = model.getJointId(joint)
        at = model.joints[jid].idx_q
        if model.joints[jid].shortname() in CONTINUOUS_JOINTS:  # the angle as (cos, sin)
            reference[at], reference[at + 1] = np.cos(float(value)), np.sin(float(value))
        elif model.joints[jid].nq != 1:
            raise LockedJointError(f"robot {name!r}: only 1-DOF joints can be locked, {joint!r} is not")
        else:
            reference[at] = float(value)
        ids.append(jid)
    model = model.copy()
    renamed = _unshare_joint_names(model)
    if visual_model is None:
        reduced, reduced_visual = pin.buildReducedModel(model, ids, reference), None
    else:
        reduced, (reduced_visual,) = pin.buildReducedModel(model, [visual_model], ids, reference)
    # Every joint and frame gets its own name back (the held joints' frames are now fixed frames).
    for frame in reduced.frames:
        frame.name = renamed.get(frame.name, frame.name)
    for k, joint in enumerate(reduced.names):
        reduced.names[k] = renamed.get(joint, joint)
    return reduced, reduced_visual


def _unshare_joint_names(model: pin.Model) -> dict[str, str]:
    """Give each joint frame whose name a link shares (and its joint) a unique name; returns new -> old.

    ``buildReducedModel`` looks the frames of joints (moving or fixed) up by
    name and refuses when a link has the same name, whichever joint is being
    locked: the SO-100's ``gripper`` is both a link and a joint, the Z1's
    ``gripperStator`` both a link and a fixed joint.
    """
    renamed: dict[str, str] = {}
    taken = {frame.name for frame in model.frames}
    joint_types = (pin.FrameType.JOINT, pin.FrameType.FIXED_JOINT)
    for frame in model.frames:
        old = frame.name
        if frame.type not in joint_types or sum(1 for f in model.frames if f.name == old) <= 1:
            continue
        new = f"{old}__joint"
        while new in taken:
            new += "_"
        taken.add(new)
        frame.name = new
        if frame.type == pin.FrameType.JOINT and model.names[frame.parentJoint] == old:
            model.names[frame.parentJoint] = new
        renamed[new] = old
    return renamed
