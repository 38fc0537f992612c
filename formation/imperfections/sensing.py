"""Sensors: what a robot's controller measures of its own joints.

Robot i's controller (and, through the network, its neighbours) sees

    q_meas = Q(q ⊕ n_q),   q̇_meas = q̇ + n_v,   n_q ~ N(0, σ_q²), n_v ~ N(0, σ_v²) per coordinate,

with ``Q(x) = δ · round(x / δ)`` an encoder of resolution ``δ`` rad (round half
to even; no quantisation where ``δ = 0``). The noise passes through the
quantiser, as an encoder's analogue noise does. The plant keeps the true state,
and the results record both.

The noise lives in the tangent space (one σ per velocity coordinate, n of them):
``q ⊕ n_q`` is ``q + n_q`` for a fixed-base arm and ``Robot.integrate(q, n_q)`` on a
root, whose pose is then off by a small body displacement (m, rad) and still a
pose. A root has no encoder: its resolution must be 0.

The draws are made once per run, for every robot in the graph's robot order,
from ``numpy.random.default_rng(seed)``: both simulation paths apply the same
numbers, and a seed gives the same noise whatever else changes.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ..errors import ImperfectionError


def _per_joint(value: ArrayLike, n: int, label: str) -> np.ndarray:
    array = np.broadcast_to(np.asarray(value, dtype=float), (n,)) if np.ndim(value) == 0 else np.asarray(value, dtype=float)
    if array.shape != (n,):
        raise ImperfectionError(f"{label} must be a number or one value per joint ({n}), got shape {array.shape}")
    if not np.all(np.isfinite(array)) or np.any(array < 0):
        raise ImperfectionError(f"{label} must be finite and >= 0, got {array.tolist()}")
    return array.copy()


@dataclass(frozen=True)
class SensorModel:
    """One robot's joint sensors.

    Attributes:
        q_noise: σ_q per joint, (n,), rad (standard deviation of the position noise).
        v_noise: σ_v per joint, (n,), rad/s.
        q_resolution: δ per joint, (n,), rad (0: no quantisation).
    """

    q_noise: np.ndarray
    v_noise: np.ndarray
    q_resolution: np.ndarray

    @classmethod
    def make(cls, n: int, *, q_noise: ArrayLike = 0.0, v_noise: ArrayLike = 0.0, q_resolution: ArrayLike = 0.0) -> "SensorModel":
        """Scalars (every joint) or one value per joint, checked."""
        return cls(
            _per_joint(q_noise, n, "q_noise"), _per_joint(v_noise, n, "v_noise"), _per_joint(q_resolution, n, "q_resolution")
        )

    @property
    def ideal(self) -> bool:
        return not (self.q_noise.any() or self.v_noise.any() or self.q_resolution.any())

    def quantise(self, q: np.ndarray, skip: int = 0) -> np.ndarray:
        """``Q(q)``: δ · round(q / δ) on the joints with δ > 0 (any leading axes).

        ``skip``: the root's velocity coordinates, whose δ (0) do not apply to ``q``, which
        then holds the joints' coordinates only.
        """
        delta = self.q_resolution[skip:]
        if not delta.any():
            return q
        safe = np.where(delta > 0, delta, 1.0)
        return np.where(delta > 0, np.round(q / safe) * safe, q)


@dataclass(frozen=True)
class SensorNoise:
    """One robot's noise for a whole run: ``q`` and ``v``, each (S, n), rad and rad/s."""

    q: np.ndarray
    v: np.ndarray


@dataclass(frozen=True)
class Sensing:
    """Every robot's sensors and the seed of their noise.

    Attributes:
        sensors: by robot name (robots not named measure exactly).
        seed: ``numpy.random.default_rng(seed)``.
    """

    sensors: Mapping[str, SensorModel]
    seed: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ImperfectionError(f"sensing seed must be a whole number >= 0, got {self.seed!r}")

    @property
    def ideal(self) -> bool:
        return all(sensor.ideal for sensor in self.sensors.values())

    def check(self, sizes: Mapping[str, int], roots: Mapping[str, int] | None = None) -> None:
        """Every sensor names a robot of the formation and has its joint count (n, a root's velocity coordinates
        included); ``roots``: the robots on a root by name, with their root's nv, where the resolution must be 0."""
        unknown = [name for name in self.sensors if name not in sizes]
        if unknown:
            raise ImperfectionError(f"sensing names unknown robots {unknown}; robots: {list(sizes)}")
        for name, sensor in self.sensors.items():
            if sensor.q_noise.shape != (sizes[name],):
                raise ImperfectionError(f"the sensors of robot {name!r} have {sensor.q_noise.shape[0]} joints, the robot {sizes[name]}")
            if roots and name in roots and sensor.q_resolution[: roots[name]].any():
                raise ImperfectionError(
                    f"the sensors of robot {name!r}: its root's first {roots[name]} coordinates have no encoder; "
                    f"their q_resolution must be 0, got {sensor.q_resolution[: roots[name]].tolist()}"
                )

    def draw(self, robot_names: Sequence[str], sizes: Mapping[str, int], samples: int) -> dict[str, SensorNoise]:
        """The noise of every robot for ``samples`` samples, drawn in ``robot_names`` order (q, then v)."""
        rng = np.random.default_rng(self.seed)
        noise = {}
        for name in robot_names:
            n = sizes[name]
            unit_q = rng.standard_normal((samples, n))
            unit_v = rng.standard_normal((samples, n))
            sensor = self.sensors.get(name)
            if sensor is None:
                noise[name] = SensorNoise(np.zeros((samples, n)), np.zeros((samples, n)))
            else:
                noise[name] = SensorNoise(unit_q * sensor.q_noise, unit_v * sensor.v_noise)
        return noise

    def measure(
        self, name: str, q: np.ndarray, v: np.ndarray, noise: SensorNoise, k: int, robot=None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Robot ``name``'s measured ``(q, q̇)`` at sample k (``robot``: its model, needed when it has a root)."""
        sensor = self.sensors.get(name)
        if robot is None or robot.root is None:
            q_meas = q + noise.q[k]
            if sensor is not None:
                q_meas = sensor.quantise(q_meas)
            return q_meas, v + noise.v[k]
        q_meas = robot.integrate(q, noise.q[k])  # the noise is a tangent vector
        if sensor is not None:
            at = robot.root.nq
            q_meas[at:] = sensor.quantise(q_meas[at:], skip=robot.root.nv)
        return q_meas, v + noise.v[k]

    def describe(self) -> dict:
        """What the sensors do, for ``summary.json``."""
        return {
            "seed": self.seed,
            "robots": {
                name: {
                    "q_noise": sensor.q_noise.tolist(),
                    "v_noise": sensor.v_noise.tolist(),
                    "q_resolution": sensor.q_resolution.tolist(),
                }
                for name, sensor in self.sensors.items()
                if not sensor.ideal
            },
            "unit": "rad (q_noise, q_resolution: standard deviation, encoder step), rad/s (v_noise)",
        }
