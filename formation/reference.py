"""Leader references ``(q_Ld(t), q̇_Ld(t), q̈_Ld(t))``: only the leader knows them.

``q_Ld`` is a configuration of the leader (nq entries), ``q̇_Ld`` and ``q̈_Ld`` its
tangent velocity and acceleration (n entries; for a root, the body twist of
the desired pose and its rate). For a fixed-base arm all three have n entries.

* :class:`ConstantReference`: the regulation goal ``q_Ld`` (Section III); with a
  root its root part is a pose (``Robot.configuration_from``).
* :class:`SinusoidReference`: ``q_Ld = offset + amplitude sin(2π f t + phase)``
  per joint; the paper's eq. 48 is offset π/4, amplitude π/3,
  f = 0.5 Hz (``sin(π t)``).
* :class:`WaypointReference`: a smooth path through joint waypoints, one
  minimum-jerk quintic per segment (zero velocity and acceleration at every
  waypoint, so position, velocity and acceleration are continuous); given the
  robot, on its configuration manifold (``q_k ⊕ s(τ) (q_{k+1} ⊖ q_k)``).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .errors import LeaderReferenceError


@dataclass(frozen=True)
class ReferenceSample:
    """The leader's desired motion at one instant; each shape (n_L,).

    >>> sample = ConstantReference([0.5, -0.2]).sample(1.0)
    >>> sample.position, sample.velocity
    (array([ 0.5, -0.2]), array([0., 0.]))
    """

    position: np.ndarray  #: q_Ld, rad
    velocity: np.ndarray  #: q̇_Ld, rad/s
    acceleration: np.ndarray  #: q̈_Ld, rad/s²


class LeaderReference(ABC):
    """A desired joint trajectory of the leader.

    >>> reference = SinusoidReference(offset=0.0, amplitude=1.0, frequency=0.25, size=1)
    >>> isinstance(reference, LeaderReference), reference.size, reference.sample(1.0).position  # sin(π/2)
    (True, 1, array([1.]))
    """

    @property
    @abstractmethod
    def size(self) -> int:
        """Entries of ``q_Ld``: the leader's nq (its joint count n_L for a fixed-base arm)."""

    @property
    def velocity_size(self) -> int:
        """Entries of ``q̇_Ld`` and ``q̈_Ld``: the leader's n (= :attr:`size` unless it has a root)."""
        return self.size

    @abstractmethod
    def sample(self, t: float) -> ReferenceSample:
        """The desired position, velocity and acceleration at time ``t`` (s)."""

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Positions (K, nq), velocities and accelerations (K, n) at many times."""
        times = np.asarray(times, dtype=float)
        out = (np.empty((times.size, self.size)),) + tuple(np.empty((times.size, self.velocity_size)) for _ in range(2))
        for k, t in enumerate(times):
            sample = self.sample(float(t))
            out[0][k], out[1][k], out[2][k] = sample.position, sample.velocity, sample.acceleration
        return out


class ConfigurationReference(LeaderReference):
    """A reference made for one robot (``self.robot``): configurations of its nq entries, velocities of its n.

    >>> import numpy as np
    >>> from formation.paper import PLANAR_2DOF_URDF
    >>> from formation.robot import Robot
    >>> class Parked(ConfigurationReference):  # a robot on a planar base, held at its neutral configuration
    ...     def __init__(self, robot):
    ...         self.robot = robot
    ...     def sample(self, t):
    ...         return ReferenceSample(self.robot.neutral(), np.zeros(self.robot.n), np.zeros(self.robot.n))
    >>> parked = Parked(Robot.from_urdf("base", PLANAR_2DOF_URDF, root_joint="planar"))
    >>> parked.size, parked.velocity_size  # nq, n
    (6, 5)
    """

    robot = None  #: the leader, set by the subclass

    @property
    def size(self) -> int:
        return self.robot.nq

    @property
    def velocity_size(self) -> int:
        return self.robot.n


def _vector(value: ArrayLike, name: str, size: int | None = None) -> np.ndarray:
    array = np.atleast_1d(np.asarray(value, dtype=float))
    if array.ndim != 1 or not np.all(np.isfinite(array)):
        raise LeaderReferenceError(f"{name}: expected a finite vector, got {value!r}")
    if size is not None and array.shape[0] not in (1, size):
        raise LeaderReferenceError(f"{name}: expected 1 or {size} entries, got {array.shape[0]}")
    if size is not None and array.shape[0] == 1:
        array = np.full(size, array[0])
    return array


class ConstantReference(LeaderReference):
    """A constant goal ``q_Ld`` (rad), for formation regulation.

    Args:
        position: the goal configuration (nq,).
        velocity_size: n, the entries of its (zero) velocity, when it differs from nq (a root).

    >>> goal = ConstantReference([0.7853981633974483, -0.5235987755982988])  # [π/4, −π/6]
    >>> goal.size, goal.sample(3.0).acceleration
    (2, array([0., 0.]))
    """

    def __init__(self, position: ArrayLike, *, velocity_size: int | None = None) -> None:
        self._position = _vector(position, "constant reference position")
        zero = np.zeros(self._position.shape[0] if velocity_size is None else int(velocity_size))
        self._sample = ReferenceSample(self._position, zero, zero)

    @property
    def size(self) -> int:
        return self._position.shape[0]

    @property
    def velocity_size(self) -> int:
        return self._sample.velocity.shape[0]

    def sample(self, t: float) -> ReferenceSample:
        return self._sample

    def sample_many(self, times):
        count = np.size(times)
        return tuple(np.tile(x, (count, 1)) for x in (self._sample.position, self._sample.velocity, self._sample.acceleration))


class SinusoidReference(LeaderReference):
    """``q_Ld(t) = offset + amplitude · sin(2π · frequency · t + phase)``, per joint.

    Args:
        offset: rad, one per joint (or one for all joints with ``size``).
        amplitude: rad.
        frequency: Hz (the paper's ``sin(π t)`` is 0.5 Hz).
        phase: rad.
        size: number of joints, when every argument is a scalar.

    >>> reference = SinusoidReference(offset=[0.0, 0.5], amplitude=[0.2, 0.0], frequency=0.5)
    >>> reference.size, reference.sample(0.5).position.round(12)  # a quarter period: sin(π/2) = 1
    (2, array([0.2, 0.5]))
    """

    def __init__(
        self,
        offset: ArrayLike,
        amplitude: ArrayLike,
        frequency: ArrayLike,
        phase: ArrayLike = 0.0,
        size: int | None = None,
    ) -> None:
        lengths = [np.size(v) for v in (offset, amplitude, frequency, phase)]
        n = size if size is not None else max(lengths)
        self.offset = _vector(offset, "sinusoid offset", n)
        self.amplitude = _vector(amplitude, "sinusoid amplitude", n)
        self.frequency = _vector(frequency, "sinusoid frequency", n)
        self.phase = _vector(phase, "sinusoid phase", n)
        if np.any(self.frequency < 0.0):
            raise LeaderReferenceError(f"sinusoid frequency must be >= 0 Hz, got {frequency!r}")
        self._omega = 2.0 * np.pi * self.frequency

    @classmethod
    def paper(cls, size: int = 2) -> "SinusoidReference":
        """Eq. 48: ``θ(t) = π/4 + (π/3) sin(π t)`` on every joint."""
        return cls(offset=np.pi / 4, amplitude=np.pi / 3, frequency=0.5, size=size)

    @property
    def size(self) -> int:
        return self.offset.shape[0]

    def sample(self, t: float) -> ReferenceSample:
        angle = self._omega * t + self.phase
        s, c = np.sin(angle), np.cos(angle)
        return ReferenceSample(
            self.offset + self.amplitude * s,
            self.amplitude * self._omega * c,
            -self.amplitude * self._omega**2 * s,
        )

    def sample_many(self, times):
        sample = self.sample(np.asarray(times, dtype=float)[:, None])  # elementwise in t
        return tuple(np.ascontiguousarray(x) for x in (sample.position, sample.velocity, sample.acceleration))


def minimum_jerk(tau: float, duration: float) -> tuple[float, float, float]:
    """``(s, ṡ, s̈)`` of the minimum-jerk blend ``s = 10τ³ − 15τ⁴ + 6τ⁵`` at ``τ ∈ [0, 1]`` of a segment of ``duration`` s.

    It goes from 0 to 1 at rest at both ends (ṡ = s̈ = 0), so a path made of such
    segments has continuous position, velocity and acceleration.

    >>> minimum_jerk(0.5, 2.0)  # halfway: s = 1/2 at its fastest, ṡ = 15/8 / 2 s
    (0.5, 0.9375, 0.0)
    """
    shape = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    d_shape = (30 * tau**2 - 60 * tau**3 + 30 * tau**4) / duration
    dd_shape = (60 * tau - 180 * tau**2 + 120 * tau**3) / duration**2
    return shape, d_shape, dd_shape


def segment(times: np.ndarray, t: float) -> tuple[int, float, float]:
    """``(k, τ, duration)``: the segment ``[times[k], times[k+1]]`` holding ``t`` (strictly inside the times).

    >>> import numpy as np
    >>> k, tau, duration = segment(np.array([0.0, 1.0, 3.0]), 2.0)
    >>> k, float(tau), float(duration)  # the second segment, halfway, 2 s long
    (1, 0.5, 2.0)
    """
    k = int(np.searchsorted(times, t, side="right")) - 1
    duration = times[k + 1] - times[k]
    return k, (t - times[k]) / duration, duration


class WaypointReference(LeaderReference):
    """A smooth path through waypoints ``positions[k]`` reached at ``times[k]``.

    Between waypoints the path is the minimum-jerk quintic
    ``p = p_k + (p_{k+1} − p_k)(10τ³ − 15τ⁴ + 6τ⁵)``, τ = (t − t_k)/(t_{k+1} − t_k),
    which starts and ends at rest; before the first time it holds the first
    waypoint, after the last time the last one. Given a robot with a root, the
    same on its manifold: ``q = q_k ⊕ s(τ) Δ_k``, ``Δ_k = q_{k+1} ⊖ q_k``, whose body
    velocity and acceleration are exactly ``ṡ Δ_k`` and ``s̈ Δ_k`` (one direction of
    the tangent space per segment: the geodesic, a screw motion for a root).

    Args:
        times: strictly increasing, s, shape (K,).
        positions: rad, shape (K, nq) (configurations of ``robot`` if given).
        robot: the leader, for waypoints on its configuration manifold (``None``: a vector space).

    >>> path = WaypointReference([0.0, 2.0], [[0.0, 0.0], [1.0, -1.0]])
    >>> path.sample(1.0).position, path.sample(2.0).velocity  # halfway; at rest at the last waypoint
    (array([ 0.5, -0.5]), array([0., 0.]))
    """

    def __init__(self, times: ArrayLike, positions: ArrayLike, robot=None) -> None:
        self.times = np.asarray(times, dtype=float)
        self.positions = np.asarray(positions, dtype=float)
        if self.times.ndim != 1 or self.times.shape[0] < 1:
            raise LeaderReferenceError(f"waypoint times must be a non-empty list, got {times!r}")
        if self.positions.ndim != 2 or self.positions.shape[0] != self.times.shape[0]:
            raise LeaderReferenceError(
                f"waypoints need one position vector per time: {self.times.shape[0]} times, "
                f"positions of shape {self.positions.shape}"
            )
        if np.any(np.diff(self.times) <= 0.0):
            raise LeaderReferenceError(f"waypoint times must be strictly increasing, got {times!r}")
        if not (np.all(np.isfinite(self.times)) and np.all(np.isfinite(self.positions))):
            raise LeaderReferenceError("waypoint times and positions must be finite")
        self.robot = None if robot is None or robot.root is None else robot
        if self.robot is not None:
            if self.positions.shape[1] != robot.nq:
                raise LeaderReferenceError(
                    f"waypoints of robot {robot.name!r} need {robot.nq} coordinates each, got {self.positions.shape[1]}"
                )
            for k, q in enumerate(self.positions):
                robot.space.check(q, f"waypoint {k}")
            self._steps = [robot.difference(a, b) for a, b in zip(self.positions[:-1], self.positions[1:])]

    @property
    def size(self) -> int:
        return self.positions.shape[1]

    @property
    def velocity_size(self) -> int:
        return self.size if self.robot is None else self.robot.n

    def sample(self, t: float) -> ReferenceSample:
        zero = np.zeros(self.velocity_size)
        if t <= self.times[0]:
            return ReferenceSample(self.positions[0].copy(), zero, zero.copy())
        if t >= self.times[-1]:
            return ReferenceSample(self.positions[-1].copy(), zero, zero.copy())
        k, tau, duration = segment(self.times, t)
        step = self.positions[k + 1] - self.positions[k] if self.robot is None else self._steps[k]
        shape, d_shape, dd_shape = minimum_jerk(tau, duration)
        if self.robot is not None:
            return ReferenceSample(self.robot.integrate(self.positions[k], step * shape), step * d_shape, step * dd_shape)
        return ReferenceSample(self.positions[k] + step * shape, step * d_shape, step * dd_shape)
