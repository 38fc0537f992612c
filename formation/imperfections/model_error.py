"""Model error: the plant a robot really is, against the nominal model its controller uses.

The controller computes ``H q̈_r + C q̇_r + G`` and every Jacobian from the
nominal model (the URDF). The simulated plant may differ:

* every moving body's mass and rotational inertia scaled by ``mass_scale``
  (a uniform change of density: centres of mass unchanged);
* a payload (mass, centre of mass and rotational inertia about it, in a named
  frame's axes) rigidly attached at that frame;
* joint friction acting on the plant only:
  ``τ_plant = u − F_v q̇ − F_c sign(q̇)`` (viscous ``F_v`` in N·m·s/rad,
  Coulomb ``F_c`` in N·m, per joint; sign(0) = 0).

The kinematics are unchanged (same joints and frames), so task-space edges
keep their meaning. The plant's ``q̈ = ABA_plant(q, q̇, τ_plant)`` replaces the
nominal ABA in both simulation paths.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from ..errors import ImperfectionError
from ..robot import Robot
from .sensing import _per_joint


@dataclass(frozen=True)
class Payload:
    """A rigid payload at a frame.

    Attributes:
        frame: a frame of the robot's model (link or joint name).
        mass: kg, > 0.
        com: its centre of mass in the frame, (3,), m.
        inertia: its rotational inertia about the centre of mass, in the frame's axes, (3, 3), kg·m².
    """

    frame: str
    mass: float
    com: np.ndarray = field(default_factory=lambda: np.zeros(3))
    inertia: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mass) and self.mass > 0):
            raise ImperfectionError(f"payload mass must be > 0 kg, got {self.mass!r}")
        com = np.asarray(self.com, dtype=float)
        inertia = np.asarray(self.inertia, dtype=float)
        if inertia.shape == (3,):
            inertia = np.diag(inertia)
        if com.shape != (3,) or not np.all(np.isfinite(com)):
            raise ImperfectionError(f"payload com must be 3 finite numbers (m), got {self.com!r}")
        if inertia.shape != (3, 3) or not np.allclose(inertia, inertia.T) or np.linalg.eigvalsh(inertia)[0] < -1e-12:
            raise ImperfectionError(
                f"payload inertia must be [ixx, iyy, izz] or a symmetric positive semi-definite 3 x 3 matrix (kg·m²), got {self.inertia!r}"
            )
        object.__setattr__(self, "com", com)
        object.__setattr__(self, "inertia", inertia)


@dataclass(frozen=True)
class ModelError:
    """How robot i's plant differs from its nominal model.

    Attributes:
        mass_scale: factor (> 0) on every body's mass and rotational inertia.
        payload: a payload attached at a frame, or ``None``.
        viscous_friction: ``F_v`` per joint (or one for all), N·m·s/rad, ≥ 0.
        coulomb_friction: ``F_c`` per joint (or one for all), N·m, ≥ 0.
    """

    mass_scale: float = 1.0
    payload: Payload | None = None
    viscous_friction: ArrayLike = 0.0
    coulomb_friction: ArrayLike = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.mass_scale) and self.mass_scale > 0):
            raise ImperfectionError(f"mass_scale must be > 0, got {self.mass_scale!r}")

    @property
    def ideal(self) -> bool:
        return (
            self.mass_scale == 1.0
            and self.payload is None
            and not np.any(self.viscous_friction)
            and not np.any(self.coulomb_friction)
        )

    def friction(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """``(F_v, F_c)``, each (n,)."""
        return (
            _per_joint(self.viscous_friction, n, "viscous_friction"),
            _per_joint(self.coulomb_friction, n, "coulomb_friction"),
        )

    def plant_model(self, robot: Robot) -> pin.Model:
        """The plant's ``pin.Model``: ``robot.model`` with the inertias changed.

        Raises:
            ImperfectionError: the payload's frame is unknown or fixed to the base (it would not move).
        """
        model = pin.Model(robot.model)
        if self.mass_scale != 1.0:
            s = self.mass_scale
            for j in range(1, model.njoints):
                body = model.inertias[j]
                model.inertias[j] = pin.Inertia(body.mass * s, body.lever.copy(), body.inertia * s)
        if self.payload is not None:
            payload = self.payload
            if payload.frame not in robot.frame_names:
                raise ImperfectionError(
                    f"robot {robot.name!r} has no frame {payload.frame!r} for the payload; frames: "
                    + ", ".join(repr(f) for f in robot.frame_names)
                )
            frame = model.frames[robot.frame_id(payload.frame)]
            if frame.parentJoint == 0:
                raise ImperfectionError(
                    f"robot {robot.name!r}: frame {payload.frame!r} is fixed to the base; a payload there does not move"
                )
            body = pin.Inertia(payload.mass, payload.com, payload.inertia)
            joint = frame.parentJoint
            model.inertias[joint] = model.inertias[joint] + frame.placement.act(body)
        return model

    def plant(self, robot: Robot) -> Robot:
        """The plant as a :class:`Robot` (same name, base placement and kinematics)."""
        return Robot(robot.name, self.plant_model(robot), robot.base_placement)

    def describe(self, n: int) -> dict:
        viscous, coulomb = self.friction(n)
        out: dict = {"mass_scale": self.mass_scale}
        if self.payload is not None:
            out["payload"] = {
                "frame": self.payload.frame,
                "mass": self.payload.mass,
                "com": self.payload.com.tolist(),
                "inertia": self.payload.inertia.tolist(),
            }
        if viscous.any():
            out["viscous_friction"] = viscous.tolist()
        if coulomb.any():
            out["coulomb_friction"] = coulomb.tolist()
        return out


def friction_torque(viscous: np.ndarray, coulomb: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``F_v q̇ + F_c sign(q̇)``, N·m (what the plant's joints lose)."""
    return viscous * v + coulomb * np.sign(v)
