"""A frame's path through waypoints: positions, optionally orientations, minimum-jerk in between.

:class:`FrameWaypoints` is a :class:`~formation.task_reference.TaskPath` (``p``, ``ṗ``,
``p̈`` in the world frame) that may also carry an orientation (``R``, ``ω``, ``ω̇``,
world frame). The leader resolves it into its own configuration trajectory before
the run (:class:`formation.frame_reference.FrameReference`, or
:class:`~formation.task_reference.TaskSpaceReference` for positions on an arm).

Between waypoints ``k`` and ``k + 1`` (times ``t_k``, ``t_{k+1}``) the blend
``s(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` (:func:`formation.reference.minimum_jerk`) takes

    p(t) = p_k + s (p_{k+1} − p_k),        ṗ = ṡ (p_{k+1} − p_k),    p̈ = s̈ (p_{k+1} − p_k)
    R(t) = R_k exp(s φ_k),  φ_k = log3(R_kᵀ R_{k+1}),   ω = ṡ R_k φ_k,   ω̇ = s̈ R_k φ_k

(the rotation turns about one fixed axis per segment, the geodesic of SO(3):
``R(t) φ_k = R_k φ_k``, so the world angular velocity is ``ṡ R_k φ_k``). It is at rest
at every waypoint, holds the first before ``t_0`` and the last after the end.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from .errors import LeaderReferenceError
from .reference import minimum_jerk, segment
from .task_reference import TaskPath

__all__ = ["FrameWaypoints"]


class FrameWaypoints(TaskPath):
    """A frame through ``positions[k]`` (and ``orientations[k]``) at ``times[k]``, world frame.

    Args:
        times: strictly increasing, s, shape (K,).
        positions: m, shape (K, 3).
        orientations: ``None`` (positions only), or roll-pitch-yaw angles (rad, URDF
            convention) shape (K, 3), or rotation matrices shape (K, 3, 3).

    >>> path = FrameWaypoints([0.0, 2.0], [[0, 0, 0], [1, 0, 0]], orientations=[[0, 0, 0], [0, 0, 1.0]])
    >>> p, v, a = path.sample(1.0)
    >>> p.round(3).tolist(), v.round(3).tolist()
    ([0.5, 0.0, 0.0], [0.938, 0.0, 0.0])
    >>> R, w, w_dot = path.orientation(1.0)
    >>> w.round(3).tolist()
    [0.0, 0.0, 0.938]
    """

    def __init__(self, times: ArrayLike, positions: ArrayLike, orientations: ArrayLike | None = None) -> None:
        self.times = np.asarray(times, dtype=float)
        self.positions = np.asarray(positions, dtype=float)
        K = self.times.shape[0] if self.times.ndim == 1 else 0
        if K < 1:
            raise LeaderReferenceError(f"frame waypoint times must be a non-empty list, got {times!r}")
        if self.positions.shape != (K, 3):
            raise LeaderReferenceError(
                f"frame waypoints need one position (x, y, z) per time: {K} times, positions of shape {self.positions.shape}"
            )
        if np.any(np.diff(self.times) <= 0.0):
            raise LeaderReferenceError(f"frame waypoint times must be strictly increasing, got {times!r}")
        if not (np.all(np.isfinite(self.times)) and np.all(np.isfinite(self.positions))):
            raise LeaderReferenceError("frame waypoint times and positions must be finite")
        self.rotations = None
        if orientations is not None:
            given = np.asarray(orientations, dtype=float)
            if given.shape == (K, 3):
                given = np.array([pin.rpy.rpyToMatrix(*rpy) for rpy in given])
            if given.shape != (K, 3, 3) or not np.all(np.isfinite(given)):
                raise LeaderReferenceError(
                    f"frame waypoint orientations need one roll-pitch-yaw (3) or rotation matrix (3 x 3) per time: "
                    f"{K} times, got shape {np.shape(orientations)}"
                )
            for k, R in enumerate(given):
                if not np.allclose(R.T @ R, np.eye(3), atol=1e-9) or np.linalg.det(R) < 0:
                    raise LeaderReferenceError(f"frame waypoint orientation {k} is not a rotation matrix")
            self.rotations = given
            # each segment's rotation axis, in the world frame: R_k φ_k
            self._turns = [R0 @ pin.log3(R0.T @ R1) for R0, R1 in zip(given[:-1], given[1:])]

    @property
    def has_orientation(self) -> bool:
        """Whether the path gives orientations (a full pose) or positions only."""
        return self.rotations is not None

    def _blend(self, t: float):
        """``(k, s, ṡ, s̈)`` at ``t``; ``k = None`` before the first and after the last waypoint (at rest)."""
        if t <= self.times[0]:
            return 0, None
        if t >= self.times[-1]:
            return len(self.times) - 1, None
        k, tau, duration = segment(self.times, t)
        return k, minimum_jerk(tau, duration)

    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p, ṗ, p̈)`` at ``t``, world frame, each (3,), m, m/s, m/s²."""
        k, blend = self._blend(t)
        if blend is None:
            return self.positions[k].copy(), np.zeros(3), np.zeros(3)
        s, ds, dds = blend
        step = self.positions[k + 1] - self.positions[k]
        return self.positions[k] + s * step, ds * step, dds * step

    def _blend_many(self, times: np.ndarray):
        """``(k, s, ṡ, s̈, moving)`` at each of ``times`` (K,): :meth:`_blend` elementwise, with ``s = 0`` or 1
        and ``ṡ = s̈ = 0`` where the path is at rest (before the first or after the last waypoint)."""
        t = np.asarray(times, dtype=float)
        last = len(self.times) - 1
        before, after = t <= self.times[0], t >= self.times[-1]
        moving = ~(before | after)
        k = np.zeros(len(t), dtype=np.intp)
        s, ds, dds = np.zeros(len(t)), np.zeros(len(t)), np.zeros(len(t))
        if last > 0 and moving.any():
            k[moving] = np.searchsorted(self.times, t[moving], side="right") - 1
            duration = self.times[k[moving] + 1] - self.times[k[moving]]
            s[moving], ds[moving], dds[moving] = minimum_jerk((t[moving] - self.times[k[moving]]) / duration, duration)
        k[after] = last
        return k, s, ds, dds, moving

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p, ṗ, p̈)`` at each of ``times`` (K,), each (K, 3): :meth:`sample` elementwise, in one pass."""
        k, s, ds, dds, moving = self._blend_many(times)
        step = np.zeros((len(k), 3))
        step[moving] = self.positions[k[moving] + 1] - self.positions[k[moving]]
        return self.positions[k] + s[:, None] * step, ds[:, None] * step, dds[:, None] * step

    def orientation_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(R, ω, ω̇)`` at each of ``times`` (K,): (K, 3, 3), (K, 3), (K, 3); :meth:`orientation`
        elementwise in one pass (its ``exp3`` by Rodrigues' formula, equal to Pinocchio's to rounding).

        Raises:
            LeaderReferenceError: the path has no orientations.
        """
        if self.rotations is None:
            raise LeaderReferenceError("this frame path gives positions only (no orientations)")
        k, s, ds, dds, moving = self._blend_many(times)
        turns = np.zeros((len(k), 3))
        if len(self._turns):
            turns[moving] = np.asarray(self._turns)[k[moving]]
        R0 = self.rotations[k]
        local = s[:, None] * np.einsum("kji,kj->ki", R0, turns)  # s (R_kᵀ turn), per time
        return R0 @ _exp3_many(local), ds[:, None] * turns, dds[:, None] * turns

    def orientation(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(R, ω, ω̇)`` at ``t``: rotation (3, 3), world angular velocity (3,) rad/s and acceleration rad/s².

        Raises:
            LeaderReferenceError: the path has no orientations.
        """
        if self.rotations is None:
            raise LeaderReferenceError("this frame path gives positions only (no orientations)")
        k, blend = self._blend(t)
        if blend is None:
            return self.rotations[k].copy(), np.zeros(3), np.zeros(3)
        s, ds, dds = blend
        turn = self._turns[k]
        R0 = self.rotations[k]
        return R0 @ pin.exp3(s * (R0.T @ turn)), ds * turn, dds * turn


def _exp3_many(w: np.ndarray) -> np.ndarray:
    """``exp3`` of each row of ``w`` (K, 3): (K, 3, 3), ``I + a [w]× + b [w]×²`` with ``a = sin θ/θ``,
    ``b = (1 − cos θ)/θ²`` (their Taylor series below 1e-4 rad, where the closed forms cancel)."""
    theta2 = np.einsum("ki,ki->k", w, w)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    cross = np.zeros((len(w), 3, 3))
    cross[:, 0, 1], cross[:, 0, 2], cross[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    cross[:, 1, 0], cross[:, 2, 0], cross[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * cross + b[:, None, None] * (cross @ cross)
