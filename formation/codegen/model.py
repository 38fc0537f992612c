"""What of a ``pin.Model`` the generated code depends on, read once into plain numbers, and its hash.

The generator never looks at a ``pin.Model`` again after :func:`describe`: every
number it folds into the code (placements, inertias, armature, gravity, joint
axes, the frames asked for) is in a :class:`ModelDescription`, and
:meth:`ModelDescription.digest` hashes exactly those numbers, bit for bit
(``float.hex``), so two models with the same digest generate the same code and a
model that differs in any folded number (a tilted base changes ``gravity``, a
locked finger changes a placement) gets its own compiled library.

Joints are the ones :mod:`formation.native` rebuilds: revolute and prismatic
about x, y, z or an unaligned axis, continuous joints as the revolute joint on
the same axis (formation's coordinate for them is the lifted angle θ, see
:class:`formation.robot.JointCoordinates`), and a planar or free-flyer root as
joint 1. The coordinates of the generated functions are therefore formation's
``q``: a root's Pinocchio coordinates (``(x, y, cos θ, sin θ)`` or ``(x, y, z,
quaternion xyzw)``, nq = nv + 1) followed by one number per other joint, and
velocities of nv entries (the root's body twist first).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .errors import CodegenUnavailable

__all__ = ["MAX_JOINTS", "JointDescription", "FrameDescription", "ModelDescription", "describe"]

#: Largest number of joints generated; bigger models keep Pinocchio's generic algorithms.
#: A 7-joint arm generates and compiles in 2-5 s; a 16-joint chain with generic
#: placements and one frame took 20 s (2-core machine under load), which the limit
#: keeps as the worst first run.
MAX_JOINTS = 16

#: Rotation entries (and translations, m) this close to 0 or ±1 are taken as 0 or ±1: they are the
#: rounding residue of cos(π/2) in a URDF's rpy (6e-17), and as exact numbers they fold away.
#: The change is far below the algorithms' own rounding (tests hold the results to Pinocchio's to 1e-12).
SNAP = 1e-14

_REVOLUTE = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2, "JointModelRevoluteUnaligned": None}
_PRISMATIC = {"JointModelPX": 0, "JointModelPY": 1, "JointModelPZ": 2, "JointModelPrismaticUnaligned": None}
_CONTINUOUS = {"JointModelRUBX": 0, "JointModelRUBY": 1, "JointModelRUBZ": 2, "JointModelRevoluteUnboundedUnaligned": None}
#: The roots written (joint 1 on the base only), by Pinocchio's name: (kind, nq, nv).
ROOTS = {"JointModelPlanar": ("planar", 4, 3), "JointModelFreeFlyer": ("free_flyer", 7, 6)}
#: (nq, nv) by joint kind: a 1-DOF joint's (None), and each root's.
_SIZES = {None: (1, 1), **{kind: (nq, nv) for kind, nq, nv in ROOTS.values()}}


@dataclass(frozen=True)
class JointDescription:
    """One joint, in its parent joint's frame: a 1-DOF joint, or a planar or free-flyer root.

    Attributes:
        revolute: True for a revolute (or continuous) joint, False for prismatic (and a root).
        axis: the joint axis (3,) in its own frame, unit length; ±e_k for aligned joints
            (a root: zeros, its motion subspace is :attr:`root`'s).
        parent: the parent joint's index (0 = the base).
        rotation: the joint placement's rotation (3, 3) in the parent joint's frame at q = 0.
        translation: the joint placement's translation (3,), m.
        mass: kg; lever: the centre of mass (3,) in the joint's frame, m;
        inertia: rotational inertia (3, 3) about the centre of mass, kg·m².
        armature: rotor inertia added to the joint's diagonal, kg·m² (or kg); a root's, one per
            velocity coordinate (a tuple).
        root: ``"planar"`` or ``"free_flyer"`` for a root (joint 1), None for a 1-DOF joint.
    """

    revolute: bool
    axis: tuple[float, float, float]
    parent: int
    rotation: np.ndarray
    translation: np.ndarray
    mass: float
    lever: np.ndarray
    inertia: np.ndarray
    armature: float | tuple[float, ...]
    root: str | None = None

    @property
    def nq(self) -> int:
        """Entries of the configuration: 1, or 4 (planar) and 7 (free flyer) for a root."""
        return _SIZES[self.root][0]

    @property
    def nv(self) -> int:
        """Velocity coordinates: 1, or 3 (planar) and 6 (free flyer) for a root."""
        return _SIZES[self.root][1]

    @property
    def aligned(self) -> tuple[int, float] | None:
        """``(k, sign)`` when the axis is ``sign · e_k`` exactly, else None (a generic axis)."""
        nonzero = [k for k in range(3) if self.axis[k] != 0.0]
        if len(nonzero) == 1 and abs(self.axis[nonzero[0]]) == 1.0:
            return nonzero[0], self.axis[nonzero[0]]
        return None


@dataclass(frozen=True)
class FrameDescription:
    """A frame fixed to joint ``parent`` at ``rotation``, ``translation`` (in that joint's frame)."""

    parent: int
    rotation: np.ndarray
    translation: np.ndarray


@dataclass(frozen=True)
class ModelDescription:
    """Every number of a model that the generated code folds in.

    Attributes:
        name: for messages only (not hashed).
        joints: joints 1..J in Pinocchio's order (a root first); without a root, joint ``j``'s
            coordinate is ``q[j - 1]``, after a root ``q[j - 1 + root nq − 1]`` and ``v[j - 1 + root nv − 1]``.
        gravity: gravity's linear part in the base frame (3,), m/s².
        frames: the frames whose kinematics are generated, indexed 0.. in this order.
    """

    name: str
    joints: tuple[JointDescription, ...]
    gravity: np.ndarray
    frames: tuple[FrameDescription, ...] = ()

    @property
    def nv(self) -> int:
        """Velocity coordinates."""
        return sum(joint.nv for joint in self.joints)

    @property
    def nq(self) -> int:
        """Configuration entries (nv, + 1 with a root)."""
        return sum(joint.nq for joint in self.joints)

    @property
    def root(self) -> str | None:
        """The root's kind (``"planar"``, ``"free_flyer"``), or None for a fixed base."""
        return self.joints[0].root if self.joints else None

    def digest(self, extra: str = "") -> str:
        """SHA-256 (hex) of every folded number, bit-exact, plus ``extra`` (the generator's version and flags)."""
        h = hashlib.sha256()

        def numbers(*values) -> None:
            for value in values:
                for x in np.asarray(value, dtype=float).ravel():
                    h.update(float(x).hex().encode())
                    h.update(b",")
            h.update(b";")

        h.update(extra.encode() + b"|")
        for joint in self.joints:
            if joint.root is not None:
                h.update(joint.root.encode())
            h.update(b"R" if joint.revolute else b"P")
            h.update(str(joint.parent).encode())
            numbers(joint.axis, joint.rotation, joint.translation, joint.mass, joint.lever, joint.inertia, joint.armature)
        h.update(b"|g")
        numbers(self.gravity)
        for frame in self.frames:
            h.update(b"F" + str(frame.parent).encode())
            numbers(frame.rotation, frame.translation)
        return h.hexdigest()


def _snapped(x) -> np.ndarray:
    x = np.array(x, dtype=float)
    for target in (0.0, 1.0, -1.0):
        x[np.abs(x - target) < SNAP] = target
    return x


def _snapped_gravity(g) -> np.ndarray:
    """Gravity with components below SNAP of its size zeroed: a base turned about the vertical by π
    leaves rounding residues (1e-15 m/s²) that would give it a cache entry of its own."""
    g = np.array(g, dtype=float)
    g[np.abs(g) < SNAP * np.linalg.norm(g)] = 0.0
    return g


def _axis(model: pin.Model, j: int, shortname: str, table: dict) -> np.ndarray:
    k = table[shortname]
    if k is not None:
        return np.eye(3)[k]
    if shortname == "JointModelRevoluteUnboundedUnaligned":  # no axis in the bindings: the angular part of S
        joint_data = model.joints[j].createData()
        model.joints[j].calc(joint_data, pin.neutral(model))
        return np.asarray(joint_data.S, dtype=float).reshape(6)[3:].copy()
    return np.asarray(model.joints[j].extract().axis, dtype=float).copy()


def describe(
    model: pin.Model,
    frames: tuple[tuple[int, pin.SE3 | np.ndarray], ...] | list = (),
    name: str | None = None,
    max_joints: int = MAX_JOINTS,
) -> ModelDescription:
    """Read what the generated code needs from ``model`` (a fixed base, or a planar or free-flyer root).

    Args:
        model: its gravity (base frame) and armature are read as they are now
            (:class:`formation.robot.Robot` sets gravity from the base placement).
        frames: ``(parent_joint, placement)`` pairs, placement a ``pin.SE3`` or a
            4 × 4 homogeneous matrix in the joint's frame (as ``Dynamics.add_frame``
            takes them); a frame of the model is ``(frame.parentJoint, frame.placement)``.
        name: the robot's name in messages (default: the model's).
        max_joints: the size limit (:data:`MAX_JOINTS`).

    Raises:
        CodegenUnavailable: a joint type the generator does not write, more than
            ``max_joints`` joints, or a frame on a joint the model does not have.
    """
    name = name or model.name or "robot"
    J = model.njoints - 1
    if J > max_joints:
        raise CodegenUnavailable(
            f"robot {name!r}: {J} joints, more than the {max_joints} generated dynamics are written for; "
            "Pinocchio's generic algorithms are used"
        )
    joints = []
    for j in range(1, model.njoints):
        shortname = model.joints[j].shortname()
        root = None
        if shortname in ROOTS and j == 1 and model.parents[j] == 0:
            root, revolute, axis = ROOTS[shortname][0], False, np.zeros(3)
        else:
            for table, revolute in ((_REVOLUTE, True), (_PRISMATIC, False), (_CONTINUOUS, True)):
                if shortname in table:
                    axis = _axis(model, j, shortname, table)
                    break
            else:
                valid = sorted({**_REVOLUTE, **_PRISMATIC, **_CONTINUOUS})
                roots = " or ".join(sorted(ROOTS))
                raise CodegenUnavailable(
                    f"robot {name!r}: joint {model.names[j]!r} is a {shortname}; generated dynamics are written for "
                    f"{', '.join(valid)}, and a {roots} as joint 1"
                )
        placement = model.jointPlacements[j]
        inertia = model.inertias[j]
        idx, nv = model.joints[j].idx_v, model.joints[j].nv
        armature = tuple(float(x) for x in model.armature[idx : idx + nv]) if root else float(model.armature[idx])
        joints.append(
            JointDescription(
                revolute=revolute,
                axis=tuple(float(x) for x in _snapped(axis)),
                parent=int(model.parents[j]),
                rotation=_snapped(placement.rotation),
                translation=_snapped(placement.translation),
                mass=float(inertia.mass),
                lever=np.array(inertia.lever, dtype=float),
                inertia=np.array(inertia.inertia, dtype=float),
                armature=armature,
                root=root,
            )
        )
    described_frames = []
    for k, (parent, where) in enumerate(frames):
        if not 0 <= int(parent) <= J:
            raise CodegenUnavailable(f"robot {name!r}: frame {k} is on joint {parent}, the model has joints 0..{J}")
        T = where.homogeneous if isinstance(where, pin.SE3) else np.asarray(where, dtype=float)
        described_frames.append(FrameDescription(int(parent), _snapped(T[:3, :3]), _snapped(T[:3, 3])))
    return ModelDescription(
        name=name,
        joints=tuple(joints),
        gravity=_snapped_gravity(model.gravity.linear),
        frames=tuple(described_frames),
    )
