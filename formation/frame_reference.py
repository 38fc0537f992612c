"""A leader reference given by one of its frames' path, resolved on the leader's configuration manifold.

Like :class:`~formation.task_reference.TaskSpaceReference`, the leader resolves a
world-frame path of one of its frames (a position path such as
:class:`~formation.task_reference.CirclePath`, or a :class:`~formation.frame_path.FrameWaypoints`
with or without orientations) into its own configuration trajectory *before* the
run, with its own model only; no follower sees the path. This resolution works in
tangent coordinates, so it serves a leader on a planar or free-flyer root (a
mobile base, a free flyer, a mobile manipulator) as well as an arm. Closed-loop
differential inverse kinematics, with ``q̇_d`` the leader's tangent velocity:

    ν = [S (ṗ_d + k (p_d − p(q_d)));  ω_d + k log3(R_d R(q_d)ᵀ)]        (orientation rows if the path has them)
    q̇_d = J⁺ ν + N z,    N = I − J⁺ J,    z = −k_n (q_d ⊖ q_start) on the joints (0 on a root)

``J`` is the frame's world Jacobian (``S`` its selected position rows, then the
angular rows), ``J⁺`` the damped pseudo-inverse of :mod:`formation.linalg`. With
``J`` of full row rank the frame's errors decay as ``e^{−kt}``: the position's
exactly, and the orientation's body error ``log3(R_dᵀ R)`` too (``d/dt log3(R_dᵀ R) =
Jlog3 (ω_b − R_eᵀ ω_d,b)``, and ``Jlog3(R) log3(R) = log3(R)``). Its exact derivative,

    q̈_d = (d/dt J⁺) ν + J⁺ ν̇ + Ṅ z + N ż,   ν̇ = [S (p̈_d + k (ṗ_d − J_p q̇_d));  ω̇_d + k Jlog3(R_e) R_eᵀ (ω_d − R_e ω)]

with ``R_e = R_d Rᵀ``, ``ω = J_ω q̇_d``, ``Ṅ = −(d/dt J⁺) J − J⁺ J̇``, ``ż = −k_n q̇_d`` on the
joints. ``q_d`` advances by RK4 on the manifold (``q_d ⊕ ξ``,
:func:`formation.configuration_space.rk4_step`) on a grid of ``step`` seconds; a
time between grid points takes one RK4 step from the grid point before it, so
``q̇_d`` and ``q̈_d`` are always the law's values at the sampled ``q_d``.

The grid runs compiled (``formation/kernel/frame_reference.hpp``, in ``formation._native``) on
Pinocchio's algorithms of the compiled loop's copy of the leader's model, equal to this module's
Python loop to rounding; the Python loop is the readable specification and the fallback (no
compiled extension, a joint it does not rebuild). :attr:`FrameReference.method` says which ran.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike

from .configuration_space import rk4_step
from .errors import FastPathUnsupportedError, LeaderReferenceError, list_choices
from .linalg import damped_pseudo_inverse, damped_pseudo_inverse_rate
from .log6 import jlog3
from .reference import ConfigurationReference, ReferenceSample
from .robot import Robot
from .task_reference import FramePathResolution

_AXES = {"x": 0, "y": 1, "z": 2}

#: How :class:`FrameReference` resolves the path (its ``method`` argument).
METHODS = ("auto", "compiled", "python")


class FrameReference(FramePathResolution, ConfigurationReference):
    """The leader's configuration reference that makes its ``frame`` follow ``path`` (position, optionally orientation).

    Args:
        robot: the leader (its model and base placement only).
        frame: the frame that follows the path.
        path: a world-frame path: ``path.sample(t) -> (p, ṗ, p̈)``, and, if
            ``path.has_orientation``, ``path.orientation(t) -> (R, ω, ω̇)``.
        q_start: the leader's configuration at t = 0 (nq,).
        duration: how long to resolve, s (after it the reference holds still).
        step: grid step of the resolution, s.
        ik_gain: k, 1/s: how fast the resolved motion converges onto the path.
        posture_gain: k_n, 1/s: null-space pull of the joints towards ``q_start`` (not the root's).
        pinv_damping: μ of the damped pseudo-inverse.
        axes: the world axes of the position that are followed (``"xy"`` for a base on the floor).
        method: ``"compiled"`` (the compiled loop's resolution, ``formation/kernel/frame_reference.hpp``),
            ``"python"`` (this module's loop, the specification) or ``"auto"`` (compiled where the
            extension is built and rebuilds the leader's joints, else Python). :attr:`method` says
            which ran, :attr:`fallback_reason` why auto fell back.

    Raises:
        LeaderReferenceError: bad sizes or settings, or a resolution that is not finite.
    """

    def __init__(
        self,
        robot: Robot,
        frame: str,
        path,
        q_start: ArrayLike,
        duration: float,
        *,
        step: float = 2e-3,
        ik_gain: float = 10.0,
        posture_gain: float = 1.0,
        pinv_damping: float = 1e-3,
        axes: str = "xyz",
        method: str = "auto",
    ) -> None:
        count = self._keep_settings(robot, frame, path, q_start, robot.nq, duration, step, ik_gain, posture_gain, pinv_damping)
        unknown = [a for a in axes if a not in _AXES]
        if unknown or not axes or len(set(axes)) != len(axes):
            raise LeaderReferenceError(f"axes must be distinct letters among {list_choices(_AXES)}, got {axes!r}")
        self._rows = [_AXES[a] for a in axes]
        self.oriented = bool(getattr(path, "has_orientation", False))
        self._joints = np.ones(robot.n)
        self._joints[robot.space.root_rows()] = 0.0  # the posture acts on the joints only
        self._last = None  # (t, (q, q̇, q̈)) of the last time between grid points
        self._native = None  # the compiled resolution's settings (_problem)
        self._resolve_grid(count, method, METHODS, self._resolve_compiled, FastPathUnsupportedError)
        if not (np.all(np.isfinite(self.q)) and np.all(np.isfinite(self.a))):
            raise LeaderReferenceError(f"the frame path of {robot.name!r} could not be resolved (non-finite configurations)")

    def _problem(self) -> dict:
        """The compiled resolution's settings (:func:`formation.native.frame_reference_problem`), made once.

        Raises:
            FastPathUnsupportedError: the extension is not built, or a joint it does not rebuild.
        """
        if self._native is None:
            from . import native

            if not native.native_available():
                raise FastPathUnsupportedError(native.native_unavailable_reason())
            robot = self.robot
            dynamics = native.dynamics_from_model(robot.model, robot.name)
            frame = robot.model.frames[self._fid]
            base = robot.base_placement
            self._native = native.frame_reference_problem(
                dynamics, dynamics.add_frame(int(frame.parentJoint), frame.placement.homogeneous), base.rotation,
                base.translation, self.q_start, self._joints.astype(np.int64),
                robot.space.continuous_rows, self._rows, self.oriented,
                ik_gain=self.k, posture_gain=self.k_n, pinv_damping=self.mu,
            )
        return self._native

    def __getstate__(self) -> dict:
        state = dict(self.__dict__)
        state["_native"] = None  # (the compiled model does not pickle; it is made again on use)
        return state

    def _path_rows(self, times: np.ndarray, accelerations: bool) -> tuple[np.ndarray, np.ndarray]:
        """The path at ``times`` (K,) as the compiled resolution reads it: ``p, ṗ[, p̈]`` (K, 6 or 9) and
        ``R_d, ω_d[, ω̇_d]`` (K, 12 or 15; zeros for a path of positions only)."""
        p, v, a = self.path.sample_many(times)
        path = np.hstack([p, v, a] if accelerations else [p, v])
        rotations = np.zeros((len(times), 15 if accelerations else 12))
        if self.oriented:
            R, w, w_dot = _orientations(self.path, times)
            rotations[:, :9], rotations[:, 9:12] = R.reshape(len(times), 9), w
            if accelerations:
                rotations[:, 12:] = w_dot
        return path, rotations

    def _resolve_compiled(self, count: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The grid by the compiled loop's resolution (``formation/kernel/frame_reference.hpp``).

        Raises:
            FastPathUnsupportedError: the extension is not built, or a joint it does not rebuild.
        """
        from . import native

        problem, h = self._problem(), self.step
        t = np.arange(count) * h  # t_k = k h, as the Python loop computes it, and its stage times
        (path0, rot0), (path_mid, rot_mid), (path_end, rot_end) = (
            self._path_rows(t, True), self._path_rows(t + 0.5 * h, False), self._path_rows(t + 1.0 * h, False))
        return native.resolve_frame_reference(problem, step=h, path0=path0, path_mid=path_mid, path_end=path_end,
                                              rot0=rot0, rot_mid=rot_mid, rot_end=rot_end)

    def _resolve_python(self, count: int) -> None:
        """The grid by the Python loop on Pinocchio (the specification; the fallback)."""
        robot, step = self.robot, self.step
        self.q = np.empty((count, robot.nq))
        self.v = np.empty((count, robot.n))
        self.a = np.empty((count, robot.n))
        q, nothing = self.q_start.copy(), np.zeros(0)
        for k in range(count):
            t = k * step
            self.q[k] = q
            self.v[k], self.a[k] = self.rates(t, q)
            if k + 1 < count:
                q = rk4_step(robot.space, q, nothing, step, lambda c, q, x, t=t: (self.velocity(t + c * step, q)[0], x))[0]

    # -- the resolution law -----------------------------------------------------------

    def velocity(self, t: float, q: np.ndarray):
        """``q̇_d`` (n,) at ``(t, q_d)``, and the terms :meth:`rates` reuses to differentiate it."""
        robot = self.robot
        p_d, v_d, a_d = self.path.sample(t)
        placement, position, full = robot.frame_terms(q, self._fid)
        jacobian = full[self._rows]
        command = v_d[self._rows] + self.k * (p_d - position)[self._rows]
        orientation = None
        if self.oriented:
            R_d, w_d, w_dot_d = self.path.orientation(t)
            R = placement.rotation
            R_e = R_d @ R.T
            jacobian = np.vstack([jacobian, full[3:]])
            command = np.concatenate([command, w_d + self.k * pin.log3(R_e)])
            orientation = (R_e, w_d, w_dot_d)
        pinv = damped_pseudo_inverse(jacobian, self.mu)
        null = np.eye(robot.n) - pinv @ jacobian
        z = -self.k_n * self._joints * robot.difference(self.q_start, q)
        velocity = pinv @ command + null @ z
        return velocity, (v_d, a_d, jacobian, command, pinv, null, z, orientation)

    def rates(self, t: float, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(q̇_d, q̈_d)`` of the resolved motion at ``(t, q_d)``, each (n,)."""
        robot = self.robot
        velocity, (v_d, a_d, jacobian, command, pinv, null, z, orientation) = self.velocity(t, q)
        full_rate = robot.frame_jacobian_time_variation(q, velocity, self._fid)
        jacobian_rate = full_rate[self._rows]
        rows = len(self._rows)
        command_rate = a_d[self._rows] + self.k * (v_d[self._rows] - jacobian[:rows] @ velocity)
        if orientation is not None:
            R_e, w_d, w_dot_d = orientation
            jacobian_rate = np.vstack([jacobian_rate, full_rate[3:]])
            omega = jacobian[rows:] @ velocity
            log_rate = jlog3(R_e) @ (R_e.T @ (w_d - R_e @ omega))  # d/dt log3(R_d Rᵀ), along its body velocity
            command_rate = np.concatenate([command_rate, w_dot_d + self.k * log_rate])
        pinv_rate = damped_pseudo_inverse_rate(jacobian, jacobian_rate, self.mu)
        null_rate = -(pinv_rate @ jacobian + pinv @ jacobian_rate)
        acceleration = pinv_rate @ command + pinv @ command_rate + null_rate @ z + null @ (-self.k_n * self._joints * velocity)
        return velocity, acceleration

    # -- the reference ----------------------------------------------------------------

    def sample_many(self, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`sample` at each of ``times``: (K, nq), (K, n), (K, n). Times between grid points (a control
        period the grid's step does not divide) take their RK4 step in one call of the compiled resolution
        where the grid was resolved so, equal to :meth:`sample`'s to rounding."""
        times = np.asarray(times, dtype=float).reshape(-1)
        if self.method != "compiled":
            return super().sample_many(times)
        last, step = len(self.q) - 1, self.step
        q = np.empty((len(times), self.robot.nq))
        v, a = np.zeros((len(times), self.robot.n)), np.zeros((len(times), self.robot.n))
        nearest = np.rint(times / step)  # (half to even, as round)
        early, late = times <= 0.0, times >= last * step
        grid = ~(early | late) & (np.abs(times - nearest * step) <= 1e-9 * step)
        between = ~(early | late | grid)
        q[early], v[early], a[early] = self.q[0], self.v[0], self.a[0]
        q[late] = self.q[last]  # (at rest after the grid)
        index = nearest[grid].astype(np.intp)
        q[grid], v[grid], a[grid] = self.q[index], self.v[index], self.a[index]
        if between.any():
            from . import native

            t = times[between]
            k = np.minimum((t / step).astype(np.intp), last - 1)
            start = k * step
            h = t - start
            (path_mid, rot_mid), (path_end, rot_end), (path_t, rot_t) = (
                self._path_rows(start + 0.5 * h, False), self._path_rows(start + 1.0 * h, False), self._path_rows(t, True))
            q[between], v[between], a[between] = native.frame_reference_between(
                self._problem(), q_grid=self.q[k], v_grid=self.v[k], h=h, path_mid=path_mid, path_end=path_end,
                path_t=path_t, rot_mid=rot_mid, rot_end=rot_end, rot_t=rot_t,
            )
        return q, v, a

    def sample(self, t: float) -> ReferenceSample:
        held = self._held(t)
        if held is not None:
            return held
        last = len(self.q) - 1
        nearest = int(round(t / self.step))
        if abs(t - nearest * self.step) <= 1e-9 * self.step:  # a grid point (a control period that the step divides)
            return ReferenceSample(self.q[nearest].copy(), self.v[nearest].copy(), self.a[nearest].copy())
        if self._last is not None and self._last[0] == t:  # the loop and its recorder ask for each time twice
            return ReferenceSample(*(x.copy() for x in self._last[1]))
        k = min(int(t / self.step), last - 1)
        start = k * self.step
        h = t - start
        q = rk4_step(self.robot.space, self.q[k], np.zeros(0), h,
                     lambda c, q, x: (self.velocity(start + c * h, q)[0], x))[0]
        values = (q, *self.rates(t, q))
        self._last = (t, values)
        return ReferenceSample(*(x.copy() for x in values))


def _orientations(path, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``path.orientation`` at each of ``times``: (K, 3, 3), (K, 3), (K, 3); in one pass where the path has one."""
    if hasattr(path, "orientation_many"):
        return path.orientation_many(times)
    rows = [path.orientation(float(t)) for t in times]
    return tuple(np.array([row[k] for row in rows], dtype=float) for k in range(3))
