"""A leader reference given in task space, resolved to joint space by the leader alone.

The paper's leader tracks a joint trajectory ``(q_Ld, q̇_Ld, q̈_Ld)``. To let it
follow a task-space path instead (its end frame drawing a circle, say) without
changing the structure of the controllers, the leader resolves the path into
a joint trajectory *before* the run, with its own model only, by closed-loop
differential inverse kinematics:

    q̇_d = J⁺(q_d) (ṗ(t) + k (p(t) − p(q_d))) + N(q_d) (−k_n (q_d − q_start))
    q̈_d = d/dt of the above (analytic: J̇ from Pinocchio, d/dt J⁺ from formation.linalg)

integrated with RK4 on a grid of ``step`` seconds. Between grid points the
reference is the quintic Hermite interpolant of (q_d, q̇_d, q̈_d), so position,
velocity and acceleration are continuous and each is the derivative of the
previous. ``J`` is the world-frame position Jacobian of the frame (3 rows),
``N = I − J⁺J``; no follower ever sees this: they only receive propagated
velocities, as in the paper.

The loop runs compiled (``formation/kernel/task_reference.hpp``, in
``formation._native``) on the frame kinematics that :mod:`formation.codegen`
generates for the leader's model, equal to this module's Python loop on
Pinocchio to rounding; the Python loop is the readable specification and the
fallback (no compiled extension, a model codegen does not write, no C compiler,
``FORMATION_CODEGEN=0``). :attr:`TaskSpaceReference.method` says which ran.
"""

from __future__ import annotations

import os
from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike

from .codegen.errors import CodegenUnavailable
from .errors import LeaderReferenceError, list_choices
from .linalg import damped_pseudo_inverse, damped_pseudo_inverse_rate
from .reference import LeaderReference, ReferenceSample
from .robot import Robot


#: How :class:`TaskSpaceReference` resolves the path (see its ``method`` argument).
METHODS = ("auto", "generated", "pinocchio")


class TaskPath(ABC):
    """A world-frame point path ``p(t)`` with its first two derivatives (m, m/s, m/s²)."""

    @abstractmethod
    def sample(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p, ṗ, p̈)`` at time ``t``, each shape (3,)."""

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(p, ṗ, p̈)`` at each of ``times`` (K,), each shape (K, 3); :meth:`sample` at every time."""
        rows = [self.sample(float(t)) for t in np.asarray(times, dtype=float)]
        return tuple(np.array([row[k] for row in rows], dtype=float).reshape(-1, 3) for k in range(3))


class CirclePath(TaskPath):
    """``p(t) = c + r (cos(2π f t + φ) u + sin(2π f t + φ) w)``: a circle of radius r about ``normal``.

    ``u`` and ``w`` are unit vectors spanning the plane normal to ``normal``
    (``u`` is the world axis least aligned with the normal, orthogonalised).
    """

    def __init__(self, center: ArrayLike, radius: float, frequency: float, normal: ArrayLike = (0, 0, 1), phase: float = 0.0):
        self.center = np.asarray(center, dtype=float)
        normal_vector = np.asarray(normal, dtype=float)
        if self.center.shape != (3,) or normal_vector.shape != (3,) or np.linalg.norm(normal_vector) == 0:
            raise LeaderReferenceError("circle center and normal need 3 entries, the normal non-zero")
        if not (radius > 0 and frequency >= 0):
            raise LeaderReferenceError(f"circle radius must be > 0 m and frequency >= 0 Hz, got {radius!r}, {frequency!r}")
        n = normal_vector / np.linalg.norm(normal_vector)
        axis = np.eye(3)[int(np.argmin(np.abs(n)))]
        self.u = axis - (axis @ n) * n
        self.u /= np.linalg.norm(self.u)
        self.w = np.cross(n, self.u)
        self.radius, self.omega, self.phase = float(radius), 2 * np.pi * float(frequency), float(phase)

    def sample(self, t):
        return self._at(self.omega * t + self.phase)

    def sample_many(self, times):
        # the same expressions, element by element (a column of angles against the axes' row)
        return self._at((self.omega * np.asarray(times, dtype=float) + self.phase)[:, None])

    def _at(self, angle):
        """Position, velocity and acceleration at ``angle`` (rad): a number, or a column (T, 1) of them."""
        c, s = np.cos(angle), np.sin(angle)
        r, w = self.radius, self.omega
        return (
            self.center + r * (c * self.u + s * self.w),
            r * w * (-s * self.u + c * self.w),
            -r * w * w * (c * self.u + s * self.w),
        )


def _combine(basis: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """``basis @ nodes`` at each of K times, as a sum in node order: basis (3, 6, K), nodes (6, n, K) → (3, n, K).

    Element-wise products and additions, not a BLAS product: the same operations in the same
    order for one time (:meth:`TaskSpaceReference.sample`, K = 1) and for many at once
    (``sample_many``), so the two agree bit for bit; with the times on the last axis, many cost a
    few array operations instead of one small matrix product each.
    """
    values = basis[:, 0, None, :] * nodes[None, 0]
    for m in range(1, 6):
        values = values + basis[:, m, None, :] * nodes[None, m]
    return values


class FramePathResolution:
    """What the leader references that resolve a frame's path before the run share: the
    settings and their checks, the grid's held ends, where the frame is.

    The subclass (:class:`TaskSpaceReference`, :class:`~formation.frame_reference.FrameReference`)
    resolves ``q`` (K, nq), ``v`` and ``a`` (K, n) on a grid of ``step`` seconds.
    """

    def _keep_settings(self, robot: Robot, frame: str, path, q_start: ArrayLike, size: int, duration: float, step: float,
                       ik_gain: float, posture_gain: float, pinv_damping: float) -> int:
        """Checks and keeps the settings (``q_start`` of ``size`` entries); returns the grid's point count."""
        self.robot, self.frame, self.path = robot, frame, path
        self._fid = robot.frame_id(frame)
        q0 = np.asarray(q_start, dtype=float)
        if q0.shape != (size,):
            raise LeaderReferenceError(f"q_start of {robot.name!r} needs {size} entries, got shape {q0.shape}")
        if not (duration > 0 and step > 0):
            raise LeaderReferenceError(f"duration and step must be positive, got {duration!r}, {step!r}")
        self.k, self.k_n, self.mu, self.q_start = float(ik_gain), float(posture_gain), float(pinv_damping), q0
        self.step = float(step)
        return int(np.ceil(duration / step)) + 1

    def _resolve_grid(self, count: int, method: str, methods: tuple[str, str, str], compiled, unavailable) -> None:
        """Resolve the grid into ``q``, ``v``, ``a``: ``methods`` are ``(auto, compiled, python)``; ``compiled(count)``
        gives the grid or raises ``unavailable``, then auto takes ``_resolve_python(count)``, the specification
        (:attr:`method` says which ran, :attr:`fallback_reason` why auto fell back)."""
        _, fast, python = methods
        if method not in methods:
            raise LeaderReferenceError(f"unknown resolution method {method!r}; valid: {list_choices(methods)}")
        self.method, self.fallback_reason = python, ""
        if method != python:
            try:
                self.q, self.v, self.a = compiled(count)
                self.method = fast
            except unavailable as error:
                if method == fast:
                    raise
                self.fallback_reason = str(error)
        if self.method == python:
            self._resolve_python(count)

    def _held(self, t: float) -> ReferenceSample | None:
        """The sample at or before the grid's start, or at or after its end (then still); None in between."""
        last = len(self.q) - 1
        if t <= 0.0:
            return ReferenceSample(self.q[0].copy(), self.v[0].copy(), self.a[0].copy())
        if t >= last * self.step:
            zero = np.zeros(self.robot.n)
            return ReferenceSample(self.q[last].copy(), zero, zero.copy())
        return None

    def frame_position(self, t: float) -> np.ndarray:
        """Where the resolved reference puts the frame at time t (world, m): for checks and plots."""
        return self.robot.frame_position(self.sample(t).position, self._fid)


class TaskSpaceReference(FramePathResolution, LeaderReference):
    """The leader's joint reference that makes its ``frame`` follow ``path``.

    Args:
        robot: the leader (its model and base placement only).
        frame: the frame that follows the path (e.g. ``"tool0"``).
        path: the world-frame path.
        q_start: the leader's joint configuration at t = 0, rad.
        duration: how long to resolve, s (after it the reference holds still).
        step: grid step of the resolution, s.
        ik_gain: k, 1/s: how fast the resolved motion converges onto the path.
        posture_gain: k_n, 1/s: null-space pull towards ``q_start`` (redundant leaders).
        pinv_damping: μ of the damped pseudo-inverse, m.
        method: ``"auto"`` (the C loop on generated kinematics when it can be had, else
            the Python loop), ``"generated"`` (the C loop, or :class:`CodegenUnavailable`),
            ``"pinocchio"`` (the Python loop on Pinocchio).

    Attributes:
        method: the loop that resolved it, ``"generated"`` or ``"pinocchio"``.
        fallback_reason: why ``"auto"`` fell back to the Python loop (empty otherwise).
    """

    def __init__(
        self,
        robot: Robot,
        frame: str,
        path: TaskPath,
        q_start: ArrayLike,
        duration: float,
        *,
        step: float = 2e-3,
        ik_gain: float = 10.0,
        posture_gain: float = 1.0,
        pinv_damping: float = 1e-3,
        method: str = "auto",
    ) -> None:
        if robot.root is not None:  # (its q is on a group: this grid moves q by +)
            raise LeaderReferenceError(
                f"{robot.name!r} is on a {robot.root.kind} root: its task-space path is resolved by "
                "formation.frame_reference.FrameReference"
            )
        count = self._keep_settings(robot, frame, path, q_start, robot.n, duration, step, ik_gain, posture_gain, pinv_damping)
        self._resolve_grid(count, method, METHODS, self._resolve_generated, CodegenUnavailable)
        if not np.all(np.isfinite(self.q)):
            raise LeaderReferenceError(f"the task-space path of {robot.name!r} could not be resolved (non-finite joints)")

    def _resolve_generated(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grid by the compiled loop's resolution (``formation/kernel/task_reference.hpp``), on the
        model's generated frame function."""
        if os.environ.get("FORMATION_CODEGEN", "").strip().lower() in ("0", "false", "no", "off"):
            raise CodegenUnavailable("generated code off (FORMATION_CODEGEN=0)")
        from . import codegen, compiled, native

        if not native.native_available():
            raise CodegenUnavailable(native.native_unavailable_reason())
        robot = self.robot
        frame = robot.model.frames[self._fid]
        dynamics = native.dynamics_from_model(robot.model, robot.name)
        index = dynamics.add_frame(int(frame.parentJoint), frame.placement.homogeneous)
        # the leader's frames as the compiled loop asks for them when its edges use only this frame: one cache entry
        dynamics.use_generated(str(codegen.library_path(
            robot.model, frames=[(int(frame.parentJoint), frame.placement)], name=robot.name, on_compile=compiled._announce,
        )))
        h = self.step
        t = np.arange(count) * h  # t_k = k h, as the Python loop computes it, and its stage times
        p0, v0, a0 = self.path.sample_many(t)
        pm, vm, _ = self.path.sample_many(t + h / 2)
        pe, ve, _ = self.path.sample_many(t + h)
        base = robot.base_placement
        return native.resolve_task_reference(
            dynamics, index, base.rotation, base.translation, self.q_start, robot.continuous, h,
            np.hstack([p0, v0, a0]), np.hstack([pm, vm]), np.hstack([pe, ve]),
            ik_gain=self.k, posture_gain=self.k_n, pinv_damping=self.mu,
        )

    def _resolve_python(self, count: int) -> None:
        """The grid by the Python loop on Pinocchio (the specification; the fallback)."""
        robot, step = self.robot, self.step
        self.q = np.empty((count, robot.n))
        self.v = np.empty((count, robot.n))
        self.a = np.empty((count, robot.n))
        q = self.q_start.copy()
        for k in range(count):
            t = k * step
            self.q[k] = q
            self.v[k], self.a[k] = self._rates(t, q)
            if k + 1 < count:  # RK4 on q̇_d = g(t, q_d); the inner stages need no q̈_d
                k1 = self.v[k]
                k2 = self._velocity(t + step / 2, q + step / 2 * k1)[0]
                k3 = self._velocity(t + step / 2, q + step / 2 * k2)[0]
                k4 = self._velocity(t + step, q + step * k3)[0]
                q = q + step / 6 * (k1 + 2 * k2 + 2 * k3 + k4)

    def _velocity(self, t: float, q: np.ndarray):
        """``q̇_d`` at ``(t, q_d)``, and what :meth:`_rates` reuses to differentiate it."""
        robot = self.robot
        p_d, v_d, a_d = self.path.sample(t)
        jacobian = robot.frame_jacobian(q, self._fid)[:3]
        error = p_d - robot.frame_position(q, self._fid)
        pinv = damped_pseudo_inverse(jacobian, self.mu)
        null = np.eye(robot.n) - pinv @ jacobian
        z = -self.k_n * robot.joint_difference(self.q_start, q)  # continuous joints: the short way
        velocity = pinv @ (v_d + self.k * error) + null @ z
        return velocity, (v_d, a_d, jacobian, error, pinv, null, z)

    def _rates(self, t: float, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q̇_d, q̈_d)`` of the resolved motion at ``(t, q_d)``."""
        robot = self.robot
        velocity, (v_d, a_d, jacobian, error, pinv, null, z) = self._velocity(t, q)
        jacobian_rate = robot.frame_jacobian_time_variation(q, velocity, self._fid)[:3]
        pinv_rate = damped_pseudo_inverse_rate(jacobian, jacobian_rate, self.mu)
        null_rate = -(pinv_rate @ jacobian + pinv @ jacobian_rate)
        error_rate = v_d - jacobian @ velocity
        acceleration = (
            pinv_rate @ (v_d + self.k * error)
            + pinv @ (a_d + self.k * error_rate)
            + null_rate @ z
            + null @ (-self.k_n * velocity)
        )
        return velocity, acceleration

    @property
    def size(self) -> int:
        return self.robot.n

    def sample(self, t: float) -> ReferenceSample:
        held = self._held(t)
        if held is not None:
            return held
        last = len(self.q) - 1
        k = min(int(t / self.step), last - 1)
        h = self.step
        s = (t - k * h) / h
        # Quintic Hermite basis on [0, 1] for value, first and second derivative at both ends.
        s2, s3, s4, s5 = s * s, s**3, s**4, s**5
        basis = np.array([
            [1 - 10 * s3 + 15 * s4 - 6 * s5, s - 6 * s3 + 8 * s4 - 3 * s5, 0.5 * (s2 - 3 * s3 + 3 * s4 - s5),
             10 * s3 - 15 * s4 + 6 * s5, -4 * s3 + 7 * s4 - 3 * s5, 0.5 * (s3 - 2 * s4 + s5)],
            [-30 * s2 + 60 * s3 - 30 * s4, 1 - 18 * s2 + 32 * s3 - 15 * s4, 0.5 * (2 * s - 9 * s2 + 12 * s3 - 5 * s4),
             30 * s2 - 60 * s3 + 30 * s4, -12 * s2 + 28 * s3 - 15 * s4, 0.5 * (3 * s2 - 8 * s3 + 5 * s4)],
            [-60 * s + 180 * s2 - 120 * s3, -36 * s + 96 * s2 - 60 * s3, 0.5 * (2 - 18 * s + 36 * s2 - 20 * s3),
             60 * s - 180 * s2 + 120 * s3, -24 * s + 84 * s2 - 60 * s3, 0.5 * (6 * s - 24 * s2 + 20 * s3)],
        ])
        nodes = np.stack([self.q[k], h * self.v[k], h * h * self.a[k], self.q[k + 1], h * self.v[k + 1], h * h * self.a[k + 1]])
        values = _combine(basis[:, :, None], nodes[:, :, None])[:, :, 0]
        return ReferenceSample(values[0], values[1] / h, values[2] / (h * h))

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`sample` at many times (K,): positions, velocities, accelerations, each (K, n); bit for bit.

        The same operations as :meth:`sample` on whole columns (the basis' polynomials element-wise,
        in its order; the powers of ``s`` by Python's ``**`` as there; each time's ``basis @ nodes``
        one matrix product, NumPy's stacked ``matmul`` of the same two matrices): the compiled loop
        samples a run's every control period (ur5_pandas: 12 001 times, 0.4 s one by one).
        """
        times = np.asarray(times, dtype=float).reshape(-1)
        n, last, h = self.robot.n, len(self.q) - 1, self.step
        position, velocity, acceleration = (np.empty((times.size, n)) for _ in range(3))
        before, after = times <= 0.0, times >= last * h
        position[before], velocity[before], acceleration[before] = self.q[0], self.v[0], self.a[0]
        position[after], velocity[after], acceleration[after] = self.q[last], 0.0, 0.0
        inside = np.flatnonzero(~(before | after))
        if inside.size:
            t = times[inside]
            k = np.minimum((t / h).astype(np.int64), last - 1)  # int() of a positive number: truncation
            s = (t - k * h) / h
            # A run samples a few distinct s (its period against the resolution step): the basis once
            # for each distinct value, then gathered; the same numbers as per time.
            u, which = np.unique(s, return_inverse=True)  # (the distinct s, and which one each time has)
            u2 = u * u
            u3, u4, u5 = (np.array([x**p for x in u.tolist()]) for p in (3, 4, 5))  # Python's pow, as sample()
            basis = np.empty((u.size, 3, 6))
            basis[:, 0] = np.stack([1 - 10 * u3 + 15 * u4 - 6 * u5, u - 6 * u3 + 8 * u4 - 3 * u5, 0.5 * (u2 - 3 * u3 + 3 * u4 - u5),
                                    10 * u3 - 15 * u4 + 6 * u5, -4 * u3 + 7 * u4 - 3 * u5, 0.5 * (u3 - 2 * u4 + u5)], axis=1)
            basis[:, 1] = np.stack([-30 * u2 + 60 * u3 - 30 * u4, 1 - 18 * u2 + 32 * u3 - 15 * u4, 0.5 * (2 * u - 9 * u2 + 12 * u3 - 5 * u4),
                                    30 * u2 - 60 * u3 + 30 * u4, -12 * u2 + 28 * u3 - 15 * u4, 0.5 * (3 * u2 - 8 * u3 + 5 * u4)], axis=1)
            basis[:, 2] = np.stack([-60 * u + 180 * u2 - 120 * u3, -36 * u + 96 * u2 - 60 * u3, 0.5 * (2 - 18 * u + 36 * u2 - 20 * u3),
                                    60 * u - 180 * u2 + 120 * u3, -24 * u + 84 * u2 - 60 * u3, 0.5 * (6 * u - 24 * u2 + 20 * u3)], axis=1)
            values = _combine(np.take(basis.transpose(1, 2, 0), which.reshape(-1), axis=2),
                              np.take(self._hermite_nodes(), k, axis=2)).transpose(2, 0, 1)  # (K, 3, n), as sample()'s
            position[inside], velocity[inside], acceleration[inside] = values[:, 0], values[:, 1] / h, values[:, 2] / (h * h)
        return position, velocity, acceleration

    def _hermite_nodes(self) -> np.ndarray:
        """Each interval's ``[q_k, h q̇_k, h² q̈_k, q_k+1, h q̇_k+1, h² q̈_k+1]`` as :meth:`sample` stacks them, intervals last: (6, n, K − 1); built once."""
        if getattr(self, "_nodes", None) is None:
            h = self.step
            nodes = np.stack([self.q[:-1], h * self.v[:-1], h * h * self.a[:-1], self.q[1:], h * self.v[1:], h * h * self.a[1:]])
            self._nodes = np.ascontiguousarray(nodes.transpose(0, 2, 1))
        return self._nodes
