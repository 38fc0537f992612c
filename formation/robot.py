"""`Robot`: one robot (a fixed-base arm, a moving base, a mobile manipulator), its dynamics and its
kinematics in the world frame.

A robot is a named Pinocchio model with its own ``pin.Data``, a base placement
``world_T_base`` and its configuration space (:mod:`formation.configuration_space`).
Pinocchio works in the base frame; this class applies the base placement so
that everything it returns about frames is in the world frame, and it turns
gravity into the base frame so that a tilted or upside-down base has the right
gravity torque. A robot with a root joint (planar or free flyer) moves in its
base frame: the base placement is the frame its root's pose is given in.

The configuration ``q`` has :attr:`Robot.nq` entries, the velocity ``v`` has
:attr:`Robot.n` (= nv); positions move by :meth:`Robot.integrate` and compare by
:meth:`Robot.difference`. Dynamics are the paper's eq. 1 in these coordinates,
``H(q) v̇ + C(q, v) v + G(q) = u``: ``H`` from CRBA (symmetrised: Pinocchio
fills the upper triangle only), ``C`` from ``computeCoriolisMatrix`` (Ḣ − 2C is
skew-symmetric, i.e. the paper's ``½Ḣ + S``), ``G`` from
``computeGeneralizedGravity`` and forward dynamics from ABA, every one with
respect to ``v``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from .configuration_space import CONTINUOUS_JOINTS, ROOT_JOINTS, ConfigurationSpace, RootJoint, wrap_angles  # noqa: F401 (wrap_angles: re-exported)
from .errors import (ConfigurationError, FastPathUnsupportedError, LockedJointError, RobotModelError, UnknownFrameError,
                     list_choices)
from .example_robots import example_robot_package_dirs
from .model_checks import check_rigid_bodies, loaded_quietly

#: Gravity in the world frame, m/s².
WORLD_GRAVITY = np.array([0.0, 0.0, -9.81])

#: ``Robot.from_urdf``'s ``root_joint``: what joins the URDF's first link to the base frame.
#: ``None``: nothing (a fixed base; a URDF with its own planar or floating root is refused);
#: ``"planar"``, ``"free_flyer"``: Pinocchio's root joint, added; ``"urdf"``: the URDF's own
#: planar or floating joint (or a fixed base if it has none).
ROOT_JOINT_CHOICES = (None, "planar", "free_flyer", "urdf")

_ADDED_ROOTS = {"planar": pin.JointModelPlanar, "free_flyer": pin.JointModelFreeFlyer}

#: The former name of :class:`~formation.configuration_space.ConfigurationSpace` (the viewer and
#: the generated code's tests build it from a model).
JointCoordinates = ConfigurationSpace


def placement(xyz: ArrayLike = (0.0, 0.0, 0.0), rpy: ArrayLike = (0.0, 0.0, 0.0)) -> pin.SE3:
    """Rigid placement from a translation (m) and roll-pitch-yaw angles (rad), URDF convention.

    >>> import numpy as np
    >>> X = placement((0.0, 0.5, 0.0), (0.0, 0.0, np.pi / 2))
    >>> X.translation.tolist(), np.round(X.rotation @ [1.0, 0.0, 0.0], 12).tolist()
    ([0.0, 0.5, 0.0], [0.0, 1.0, 0.0])
    """
    rotation = pin.rpy.rpyToMatrix(*np.asarray(rpy, dtype=float))
    return pin.SE3(rotation, np.asarray(xyz, dtype=float))


class Robot:
    """A named robot: a fixed-base manipulator, or a body on a planar or free-flyer root.

    Attributes:
        name: the robot's name in the formation.
        model: its ``pin.Model`` (a private copy: gravity is set per robot).
        data: its ``pin.Data``, scratch space for every call below.
        base_placement: ``world_T_base``, the base frame in the world frame (read-only);
            with a root joint, the fixed frame the root moves in.
        space: its configuration space (coordinates, integrate, difference).
        root: the root joint (:class:`~formation.configuration_space.RootJoint`), or ``None``.
        visual_model: the URDF's visual geometry, if it was loaded.
        urdf_path: where the model came from, if from a file.

    >>> from formation.paper import PLANAR_2DOF_URDF
    >>> arm = Robot.from_urdf("arm", PLANAR_2DOF_URDF)
    >>> arm.nq, arm.n, arm.root is None
    (2, 2, True)
    >>> base = Robot.from_urdf("base", PLANAR_2DOF_URDF, root_joint="planar")
    >>> base.nq, base.n, base.root.kind
    (6, 5, 'planar')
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
        if self.model.nv == 0:
            raise RobotModelError(f"robot {self.name!r}: the model has no moving joint")
        self.space = ConfigurationSpace(self.model, self.name)
        self.coordinates = self.space  # (the former name, which the compiled loop reads)
        self.root: RootJoint | None = self.space.root
        # Pinocchio expresses gravity in the model's (base) frame.
        self.model.gravity.linear = self._base_placement.rotation.T @ WORLD_GRAVITY
        self.data = self.model.createData()
        self._frame_ids: dict[str, int] | None = None
        self._compiled = None  # the compiled loop's copy of the model (_compiled_model; False: none)
        self._compiled_frames: dict[int, int] = {}  # its frames added for frame_jacobians, by this model's frame id
        self._lower = np.tril_indices(self.model.nv, -1)
        self._rotation = self._base_placement.rotation.copy()
        self._translation = self._base_placement.translation.copy()

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_compiled"], state["_compiled_frames"] = None, {}  # (the compiled copy does not pickle; made again on use)
        return state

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
        root_joint: str | None = None,
    ) -> "Robot":
        """Load a robot from a URDF file: a fixed base, or on a root joint that moves it.

        Args:
            name: the robot's name in the formation.
            urdf_path: the URDF file.
            base_placement: ``world_T_base``; identity if omitted. With a root joint, the
                frame the root moves in (its pose at t = 0 is part of the configuration:
                :meth:`configuration_from`).
            package_dirs: where ``package://`` mesh URIs are looked up (visuals only).
            load_visuals: also load the visual geometry (for the browser view).
            locked_joints: joints the formation must not move (a gripper's
                fingers, a mobile base's wheels), by name, with the value (rad or m)
                they are locked at; the robot keeps the remaining joints only
                (Pinocchio's ``buildReducedModel``).
            root_joint: ``None`` (a fixed base), ``"planar"`` or ``"free_flyer"``
                (Pinocchio's root joint joins the URDF's first link to the base
                frame, as ``buildModelFromUrdf(path, JointModelPlanar())`` does), or
                ``"urdf"`` (the URDF's own ``planar`` or ``floating`` joint is the root).

        Raises:
            RobotModelError: the file is missing or cannot be parsed (the message
                holds urdfdom's own log lines), ``root_joint`` is unknown, a moving link
                has no mass or an inertia no body has, a joint has a zero axis
                (:func:`formation.model_checks.check_rigid_bodies`), or the robot
                has joints the toolkit does not support.
        """
        path = Path(urdf_path)
        if path.is_dir():
            raise RobotModelError(f"robot {name!r}: the URDF path {path} is a directory, not a URDF file")
        if not path.exists():
            raise RobotModelError(f"robot {name!r}: URDF file not found: {path}")
        if root_joint not in ROOT_JOINT_CHOICES:
            raise RobotModelError(
                f"robot {name!r}: unknown root_joint {root_joint!r}; valid: {list_choices(ROOT_JOINT_CHOICES)}"
            )
        root = _ADDED_ROOTS[root_joint]() if root_joint in _ADDED_ROOTS else None
        model = loaded_quietly(
            name, f"cannot parse URDF {path}",
            lambda: pin.buildModelFromUrdf(str(path)) if root is None else pin.buildModelFromUrdf(str(path), root),
        )
        _check_root(name, model, root_joint)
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

    # -- sizes and limits -------------------------------------------------------------

    @property
    def n(self) -> int:
        """Degrees of freedom nv: the length of ``v``, ``u`` and every Jacobian's rows of ``v``."""
        return self.model.nv

    @property
    def nq(self) -> int:
        """Entries of the configuration ``q`` (= n for a fixed base; + 1 for a planar root, + 1 for a free flyer)."""
        return self.space.nq

    @property
    def joint_names(self) -> tuple[str, ...]:
        """The model's joints in order (a root joint first, as one name)."""
        return tuple(self.model.names[1:])

    @property
    def continuous(self) -> np.ndarray:
        """True for the entries of ``q`` that are continuous joints (angles lifted to ℝ, errors wrapped), shape (nq,)."""
        return self.space.continuous.copy()

    def configuration(self, q: np.ndarray) -> np.ndarray:
        """Pinocchio's configuration (model.nq,) of ``q`` (nq,): ``(cos θ, sin θ)`` per continuous joint."""
        return self.space.configuration(q)

    def joint_coordinates(self, configuration: np.ndarray) -> np.ndarray:
        """``q`` (nq,) of a Pinocchio configuration (model.nq,): continuous angles in (−π, π]."""
        return self.space.coordinates(configuration)

    def neutral(self) -> np.ndarray:
        """Every joint at 0 and the root (if any) at the base frame's origin, shape (nq,)."""
        return self.space.neutral()

    def integrate(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``q ⊕ v`` (nq,): ``q`` moved along the tangent vector ``v`` (n,) (``pin.integrate``; ``q + v`` for a fixed base)."""
        return self.space.integrate(q, v)

    def difference(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """``q_to ⊖ q_from`` (n,), rad or m: ``pin.difference`` (continuous joints and the root's angle the short way)."""
        return self.space.difference(q_from, q_to)

    def joint_difference(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """The former name of :meth:`difference`."""
        return self.space.difference(q_from, q_to)

    def difference_jacobians(self, q_from: np.ndarray, q_to: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(∂(q_to ⊖ q_from)/∂q_from, ∂(q_to ⊖ q_from)/∂q_to)``, each (n, n), in tangent coordinates."""
        return self.space.difference_jacobians(q_from, q_to)

    def root_placement(self, q: np.ndarray) -> pin.SE3:
        """``world_T_root``: the root joint's frame in the world (the base placement for a fixed base)."""
        return self._base_placement * self.space.root_placement(q)

    def configuration_from(
        self, joints: ArrayLike | None = None, *, root_xyz: ArrayLike = (0.0, 0.0, 0.0), root_rpy: ArrayLike = (0.0, 0.0, 0.0)
    ) -> np.ndarray:
        """The configuration ``q`` (nq,) with the root at a pose in the base frame and the URDF's joints at ``joints``.

        Args:
            joints: the URDF's own joints, rad or m, in the model's order after the root
                (n − root.nv entries; a continuous joint's angle); zeros if omitted.
            root_xyz: the root's position in the base frame, m.
            root_rpy: its orientation, roll-pitch-yaw (rad, URDF convention). A planar root
                takes z = 0 and roll = pitch = 0.

        Raises:
            ConfigurationError: a pose for a fixed base (other than the identity), or one a
                planar root cannot take; ``joints`` of the wrong length.
        """
        q = self.neutral()
        offset = 0 if self.root is None else self.root.nq
        count = self.nq - offset
        if joints is not None:
            values = np.asarray(joints, dtype=float).reshape(-1)
            if values.shape != (count,):
                raise ConfigurationError(
                    f"robot {self.name!r}: joints need {count} entries (the URDF's joints after the root), got {values.shape[0]}"
                )
            q[offset:] = values
        pose = placement(root_xyz, root_rpy)
        if self.root is not None:
            try:
                q[:offset] = self.space.root_coordinates(pose)
            except ConfigurationError as error:
                raise ConfigurationError(f"robot {self.name!r}: {error}") from None
        elif not pose.isIdentity():
            raise ConfigurationError(f"robot {self.name!r} has a fixed base: place it by its base placement, not a root pose")
        return q

    def velocity_from(self, joints: ArrayLike | None = None, *, root_twist: ArrayLike | None = None) -> np.ndarray:
        """The velocity ``v`` (n,): the root's body twist (planar ``(v_x, v_y, ω_z)``, free flyer ``(v, ω)``, m/s and
        rad/s in the root's own frame) then the URDF's joints' rates (rad/s or m/s); zeros where omitted."""
        v = np.zeros(self.n)
        rows = self.space.root_rows()
        count = self.n - rows.stop
        if joints is not None:
            values = np.asarray(joints, dtype=float).reshape(-1)
            if values.shape != (count,):
                raise ConfigurationError(f"robot {self.name!r}: joint velocities need {count} entries, got {values.shape[0]}")
            v[rows.stop:] = values
        if root_twist is not None:
            twist = np.asarray(root_twist, dtype=float).reshape(-1)
            if self.root is None or twist.shape != (self.root.nv,):
                expected = "none (a fixed base)" if self.root is None else f"{self.root.nv}"
                raise ConfigurationError(f"robot {self.name!r}: root_twist needs {expected} entries, got {twist.shape[0]}")
            v[rows] = twist
        return v

    @property
    def effort_limit(self) -> np.ndarray:
        """Torque (force) limits from the URDF, N·m (or N), shape (n,); unbounded on a root."""
        return np.asarray(self.model.effortLimit, dtype=float).copy()

    @property
    def position_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper limits of ``q``'s entries from the URDF, rad (or m), each shape (nq,); ∓inf for continuous
        joints and a root."""
        lower = np.asarray(self.model.lowerPositionLimit, dtype=float)
        upper = np.asarray(self.model.upperPositionLimit, dtype=float)
        c = self.space
        low, high = np.full(self.nq, -np.inf), np.full(self.nq, np.inf)
        low[c._plain_f], high[c._plain_f] = lower[c._plain_q], upper[c._plain_q]
        if self.root is not None:
            low[: self.root.nq], high[: self.root.nq] = -np.inf, np.inf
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

    # -- many configurations at once ----------------------------------------------------
    #
    # In one call of the compiled loop's copy of the model where it is built and rebuilds this robot (a
    # thousand configurations cost what ten single calls do), else row by row; the two agree to rounding.

    def mass_matrices(self, configurations: np.ndarray) -> np.ndarray:
        """``H(q_k)`` of each row of ``configurations`` (K, nq): shape (K, n, n), kg·m² (Pinocchio's CRBA)."""
        configurations = self._rows("mass_matrices", configurations)
        compiled = self._compiled_model()
        if compiled is None:
            return np.array([self.mass_matrix(q) for q in configurations]).reshape(-1, self.n, self.n)
        return compiled.mass_matrices(configurations)

    def differences(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """:meth:`difference` of each row of ``q_from`` and ``q_to`` (K, nq): (K, n)."""
        q_from, q_to = self._rows("differences", q_from), self._rows("differences", q_to)
        if self.root is None:  # (an arm's: a subtraction, its continuous angles wrapped, as difference does)
            return wrap_angles(q_to - q_from, self.space.continuous) if self.continuous.any() else q_to - q_from
        compiled = self._compiled_model()
        if compiled is None:
            return np.array([self.difference(a, b) for a, b in zip(q_from, q_to)]).reshape(-1, self.n)
        return compiled.differences(q_from, q_to, self.space.continuous_rows)

    def transports(self, q_from: np.ndarray, q_to: np.ndarray, w: np.ndarray) -> np.ndarray:
        """Each row of ``w`` (K, n), a body velocity at ``q_from``, seen at ``q_to``
        (:meth:`~formation.configuration_space.ConfigurationSpace.transport` of each row): (K, n)."""
        q_from, q_to = self._rows("transports", q_from), self._rows("transports", q_to)
        w = np.ascontiguousarray(w, dtype=float)
        if self.root is None:  # (the identity)
            return w.copy()
        compiled = self._compiled_model()
        if compiled is None:
            return np.array([self.space.transport(a, b) @ x for a, b, x in zip(q_from, q_to, w)]).reshape(-1, self.n)
        return compiled.transports(q_from, q_to, w)

    def frame_jacobians(self, configurations: np.ndarray, frame: str | int) -> tuple[np.ndarray, np.ndarray]:
        """``frame``'s world position (K, 3), m, and its world-frame Jacobian (K, 6, n) (:meth:`frame_jacobian`:
        the linear rows, then the angular) at each row of ``configurations`` (K, nq)."""
        configurations = self._rows("frame_jacobians", configurations)
        fid = self.frame_id(frame) if isinstance(frame, str) else frame
        compiled = self._compiled_model()
        if compiled is None:
            terms = [self.frame_terms(q, fid) for q in configurations]
            return (np.array([t[1] for t in terms]).reshape(-1, 3),
                    np.array([t[2] for t in terms]).reshape(-1, 6, self.n))
        if fid not in self._compiled_frames:
            added = self.model.frames[fid]
            self._compiled_frames[fid] = compiled.add_frame(int(added.parentJoint), added.placement.homogeneous)
        position, _, jacobian = compiled.frames_aligned(configurations, self._compiled_frames[fid])
        return position @ self._rotation.T + self._translation, self._rotate_rows(jacobian)

    def _rows(self, method: str, configurations: np.ndarray) -> np.ndarray:
        configurations = np.ascontiguousarray(configurations, dtype=float)
        if configurations.ndim != 2 or configurations.shape[1] != self.nq:
            raise ValueError(f"robot {self.name!r}: {method} takes configurations of shape (K, nq = {self.nq}), "
                             f"got {configurations.shape}")
        return configurations

    def _compiled_model(self):
        """The compiled loop's copy of the model (``formation._native.Dynamics``), made once; ``None`` where the
        extension is not built or does not rebuild a joint of this robot."""
        if self._compiled is None:
            self._compiled = False
            from . import native

            if native.native_available():
                try:
                    self._compiled = native.dynamics_from_model(self.model, self.name)
                except FastPathUnsupportedError:  # (a joint the compiled loop does not rebuild)
                    pass
        return self._compiled or None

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

    def frame_terms(self, q: np.ndarray, frame: str | int) -> tuple[pin.SE3, np.ndarray, np.ndarray]:
        """:meth:`frame_placement`, :meth:`frame_position` and :meth:`frame_jacobian` at ``q`` from one
        kinematics pass, each the same numbers as its own method gives."""
        fid = self.frame_id(frame) if isinstance(frame, str) else frame
        jacobian = pin.computeFrameJacobian(
            self.model, self.data, self.configuration(q), fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        )  # (it sets data.oMf[fid] as framesForwardKinematics does)
        in_base = self.data.oMf[fid]
        position = self._rotation @ in_base.translation + self._translation
        return self._base_placement * in_base, position, self._rotate_rows(jacobian)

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
        # commutes with differentiation in time. (6, n), (6,) for one joint as Pinocchio gives it, or (K, 6, n)
        # for K configurations.
        out = np.empty_like(jacobian)
        rows, into = (jacobian, out) if jacobian.ndim > 1 else (jacobian[:, None], out[:, None])
        into[..., :3, :] = self._rotation @ rows[..., :3, :]
        into[..., 3:, :] = self._rotation @ rows[..., 3:, :]
        return out

    def __repr__(self) -> str:
        root = "" if self.root is None else f", root={self.root.kind!r}, nq={self.nq}"
        return f"Robot({self.name!r}, n={self.n}{root}, model={self.model.name!r})"


def _check_root(name: str, model: pin.Model, root_joint: str | None) -> None:
    """Refuse a URDF's own planar or floating joint unless ``root_joint="urdf"`` asks for it (and a second
    root), and such a joint anywhere but at the root (it would move the links after it as a base moves)."""
    first = 2 if root_joint in _ADDED_ROOTS else 1  # the URDF's own first joint
    kinds = [j for j in range(first, model.njoints) if model.joints[j].shortname() in ROOT_JOINTS]
    inner = [j for j in kinds if model.parents[j] != first - 1]
    if inner:
        raise RobotModelError(
            f"robot {name!r}: joints {list_choices(model.names[j] for j in inner)} "
            f"({', '.join(model.joints[j].shortname() for j in inner)}) are planar or floating inside the chain (after joint {model.names[model.parents[inner[0]]]!r}); "
            "formation moves a robot on such a joint at its root only"
        )
    own = [model.names[j] for j in kinds]
    if not own or root_joint == "urdf":
        return
    if root_joint is None:
        raise RobotModelError(
            f"robot {name!r}: joints {list_choices(own)} are floating or planar (a mobile root); with "
            "root_joint=None formation loads fixed-base manipulators only: pass root_joint='urdf' to move the "
            "robot on its own root, or remove the floating joint (the base placement puts the robot in the world)"
        )
    raise RobotModelError(
        f"robot {name!r}: the URDF has its own floating or planar joints {list_choices(own)}; "
        f"root_joint={root_joint!r} would add a second root: pass root_joint='urdf' to use the URDF's"
    )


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
