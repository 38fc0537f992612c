"""The compiled sample loop behind the fast path (``formation._native``, C++ on Pinocchio).

:class:`formation.fast.FastFormation` runs its closed loop, when the extension
was built at install, in ``formation/kernel/`` (C++): the same laws as the
per-robot path, the same polarised RNEA, the same hold and integrator, with
either straight-line code generated per model (:mod:`formation.codegen`, loaded
with ``Dynamics.use_generated``) or Pinocchio's templated RNEA, ABA and frame
kinematics compiled into the loop. At five 2-DOF arms a single Pinocchio call
from Python costs more than a whole robot-step of the compiled loop, which is why
the loop itself is compiled.

The extension is compiled header-only: it rebuilds each robot's
``pinocchio::Model`` joint by joint from the Python ``pin.Model``
(:func:`dynamics_from_model`), so it does not depend on the binary of the
Pinocchio it runs next to. ``tests/test_native.py`` holds its RNEA, ABA and mass
matrix equal to Pinocchio's for every example arm, and its trajectories equal
to the per-robot reference path.

:mod:`formation.compiled` builds and runs the loop (``Kernel``): robots whose
joints are all revolute, prismatic or continuous (any axis), on a fixed base or a
planar or free-flyer root (:data:`ROOT_JOINT_KINDS`), each with its own model and joint count, joint-synchronisation, frame-position and frame-pose
edges (the frames are added to the rebuilt models with ``Dynamics.add_frame``), the
three paper controllers. A ``Kernel`` is made of a ``TeamOptions`` (what is fixed
for a run: robots, edges, law, plant, network and sensors; :func:`options`
builds it, ``formation/kernel/options.hpp`` documents every field) and runs
from a ``RunOptions`` (its arrays, written in place). What the benchmarks
measure beside the loop is in a module of its own, ``formation._probes``.

A continuous joint (Pinocchio's ``RUBX``/``RUBY``/``RUBZ``/``RevoluteUnboundedUnaligned``,
configured by ``(cos θ, sin θ)``) is rebuilt as the revolute joint on the same
axis: formation's coordinates give it one lifted angle θ (:mod:`formation.robot`),
and in θ a continuous joint's kinematics and dynamics are a revolute joint's,
whose calc forms ``(cos θ, sin θ)`` itself. The kernel wraps the angle errors of
those joints (the ``continuous`` flags that :mod:`formation.compiled` passes).
"""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from .errors import FastPathUnsupportedError, SimulationSettingsError

try:  # built at install when a C++ compiler was available (setup.py)
    from . import _native
except ImportError as _error:  # pragma: no cover - depends on the install
    _native = None
    _IMPORT_ERROR: str = f"{type(_error).__name__}: {_error}"
else:
    _IMPORT_ERROR = ""

__all__ = ["JOINT_KINDS", "native_available", "native_unavailable_reason", "dynamics_from_model", "kernel", "options",
           "resolve_frame_reference", "frame_reference_between", "frame_reference_problem", "record_pool",
           "ROOT_JOINT_KINDS"]

#: Pinocchio joint types the compiled loop rebuilds, and their codes in ``formation/kernel/dynamics.hpp``.
JOINT_KINDS = {
    "JointModelRX": 0,
    "JointModelRY": 1,
    "JointModelRZ": 2,
    "JointModelRevoluteUnaligned": 3,
    "JointModelPX": 4,
    "JointModelPY": 5,
    "JointModelPZ": 6,
    "JointModelPrismaticUnaligned": 7,
}
#: The root joints the compiled loop rebuilds (joint 1 on the universe only), and their codes.
ROOT_JOINT_KINDS = {"JointModelPlanar": 8, "JointModelFreeFlyer": 9}
#: Continuous joints and the revolute joint each is rebuilt as (same axis; the angle θ is the coordinate).
CONTINUOUS_AS_REVOLUTE = {
    "JointModelRUBX": "JointModelRX",
    "JointModelRUBY": "JointModelRY",
    "JointModelRUBZ": "JointModelRZ",
    "JointModelRevoluteUnboundedUnaligned": "JointModelRevoluteUnaligned",
}
_UNALIGNED = {"JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"}
#: the code of the X-aligned joint of the same type (Y and Z follow)
_ALIGNED = {"JointModelRevoluteUnaligned": JOINT_KINDS["JointModelRX"], "JointModelPrismaticUnaligned": JOINT_KINDS["JointModelPX"]}

#: Status codes of ``Kernel.run`` (``formation/kernel/kernel.hpp``, ``Kernel::Status``).
STATUS_OK, STATUS_BAD_TORQUE, STATUS_BAD_STATE = 0, 1, 2
#: Codes of ``Kernel.state_faults`` (``formation/kernel/faults.hpp``, ``StateFault``).
STATE_FINE, STATE_NON_FINITE, STATE_BEYOND_LIMIT = 0, 1, 2


def native_available() -> bool:
    """Whether the compiled loop was built and imports."""
    return _native is not None


def native_unavailable_reason() -> str:
    """Why it is not available ('' when it is): the import error, and how to get it."""
    if _native is not None:
        return ""
    return (
        f"formation._native is not built ({_IMPORT_ERROR}); reinstall with a C++17 compiler "
        "(pip install -e . with g++ on the PATH) to get the compiled fast path"
    )


def openmp_available() -> bool:
    """Whether the compiled loop was built with OpenMP (then it can use several threads)."""
    return native_available() and bool(getattr(_native, "OPENMP", False))


def lanes_available() -> bool:
    """Whether this CPU runs generated dynamics four robots per call (AVX2 SIMD lanes)."""
    return native_available() and bool(getattr(_native, "cpu_lanes", lambda: 0)())


def require_native() -> None:
    """Raise :class:`FastPathUnsupportedError` when the compiled loop is unavailable."""
    if _native is None:
        raise FastPathUnsupportedError(native_unavailable_reason())


def dynamics_from_model(model: pin.Model, name: str = "robot"):
    """The compiled loop's copy of ``model``: same joints, placements, inertias, armature, gravity.

    Args:
        model: a model whose joints are all in :data:`JOINT_KINDS` or
            :data:`CONTINUOUS_AS_REVOLUTE` (its continuous joints take angles, rad), but
            for a root of :data:`ROOT_JOINT_KINDS` as joint 1 (planar or free flyer: its
            configuration on the group, Pinocchio's coordinates).
        name: the robot's name, for the error message.

    Returns:
        a ``formation._native.Dynamics`` with ``rnea``, ``aba`` and ``mass_matrix``.

    Raises:
        FastPathUnsupportedError: a joint type the compiled loop does not rebuild
            (mimic, spherical, free-flyer, …), or the extension is not built.
    """
    require_native()
    J = model.njoints - 1
    kinds, parents = [], []
    placements = np.empty((J, 4, 4))
    axes = np.zeros((J, 3))
    masses = np.empty(J)
    levers = np.empty((J, 3))
    rotational = np.empty((J, 3, 3))
    signs = np.ones(model.nv)
    neutral = None
    # a model with a root keeps each joint's own axis (the kernel's signs act on nv coordinates, q has nq)
    rooted = model.njoints > 1 and model.joints[1].shortname() in ROOT_JOINT_KINDS
    for j in range(1, model.njoints):
        shortname = model.joints[j].shortname()
        continuous = shortname in CONTINUOUS_AS_REVOLUTE
        shortname = CONTINUOUS_AS_REVOLUTE.get(shortname, shortname)
        if shortname in ROOT_JOINT_KINDS and j == 1 and model.parents[j] == 0:
            kinds.append(ROOT_JOINT_KINDS[shortname])
            parents.append(0)
            placements[0] = model.jointPlacements[1].homogeneous
            inertia = model.inertias[1]
            masses[0], levers[0], rotational[0] = inertia.mass, inertia.lever, inertia.inertia
            continue
        if shortname not in JOINT_KINDS:
            raise FastPathUnsupportedError(
                f"robot {name!r}: joint {model.names[j]!r} is a {shortname}; the compiled fast path "
                f"rebuilds only {', '.join(sorted(JOINT_KINDS))}, the continuous "
                f"{', '.join(sorted(CONTINUOUS_AS_REVOLUTE))} and a root (joint 1) "
                f"{', '.join(sorted(ROOT_JOINT_KINDS))}"
            )
        kind = JOINT_KINDS[shortname]
        parents.append(int(model.parents[j]))
        placements[j - 1] = model.jointPlacements[j].homogeneous
        if shortname in _UNALIGNED:
            if continuous:  # no axis in the bindings: the angular part of the motion subspace S
                neutral = pin.neutral(model) if neutral is None else neutral
                joint_data = model.joints[j].createData()
                model.joints[j].calc(joint_data, neutral)
                axis = np.asarray(joint_data.S, dtype=float).reshape(6)[3:].copy()
            else:
                axis = np.asarray(model.joints[j].extract().axis, dtype=float)
            aligned = np.flatnonzero(axis)
            if aligned.size == 1 and (axis[aligned[0]] == 1.0 or (axis[aligned[0]] == -1.0 and not rooted)):
                # ±e_k: an aligned joint on the coordinate times ±1 (exact, and cheaper than a generic axis)
                kind = _ALIGNED[shortname] + int(aligned[0])
                signs[model.joints[j].idx_v] = axis[aligned[0]]
            else:
                axes[j - 1] = axis
        kinds.append(kind)
        inertia = model.inertias[j]
        masses[j - 1] = inertia.mass
        levers[j - 1] = inertia.lever
        rotational[j - 1] = inertia.inertia
    return _native.Dynamics(
        kinds=kinds,
        parents=parents,
        placements=placements,
        axes=axes,
        masses=masses,
        levers=levers,
        rotational_inertias=rotational,
        armature=np.asarray(model.armature, dtype=float),
        gravity=np.asarray(model.gravity.linear, dtype=float),
        signs=signs,
    )


def options(kind: str, **fields):
    """A ``formation._native`` options struct (``formation/kernel/options.hpp``) with ``fields`` set.

    ``kind``: ``"TeamOptions"``, ``"RobotsOptions"``, ``"EdgesOptions"``, ``"LawOptions"``,
    ``"PlantOptions"``, ``"WorldOptions"`` or ``"RunOptions"``.

    Raises:
        TypeError: a field the struct does not have (the message lists those it has), or a value
            of the wrong type.
    """
    require_native()
    made = getattr(_native, kind)()
    valid = [name for name in dir(made) if not name.startswith("_")]
    for name, value in fields.items():
        if name not in valid:
            raise TypeError(f"{kind} has no field {name!r}; its fields: {', '.join(valid)}")
        setattr(made, name, value)
    return made


def kernel(team):
    """A ``formation._native.Kernel`` of the team ``options`` (a ``TeamOptions``; its runs: ``start(RunOptions)``)."""
    require_native()
    return _native.Kernel(team)


def run_side_by_side(kernels, k_begin: int, k_end: int, integrate_first: bool) -> list[tuple[int, int]]:
    """Samples ``k_begin .. k_end - 1`` of each run (``Kernel`` s of one team: ``Kernel.sibling``), in one call:
    ``(status, k)`` of each, as ``Kernel.run``."""
    require_native()
    return _native.run_side_by_side(list(kernels), int(k_begin), int(k_end), bool(integrate_first))


def resolve_task_reference(dynamics, frame: int, rotation, translation, q_start, continuous, step: float,
                           path0, path_mid, path_end, *, ik_gain: float, posture_gain: float,
                           pinv_damping: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, q̇, q̈)`` of :class:`formation.task_reference.TaskSpaceReference`'s grid, each (count, n), compiled.

    Args:
        dynamics: the leader's model (:func:`dynamics_from_model`) with ``frame`` added and its
            generated code in use (``use_generated``).
        rotation, translation: ``world_T_base`` (3, 3) and (3,).
        q_start: (n,), rad; continuous: (n,) the continuous joints.
        step: the grid step h, s.
        path0: (count, 9) ``p, ṗ, p̈`` at ``t_k = k h``; path_mid: (count, 6) ``p, ṗ`` at
            ``t_k + h/2``; path_end: (count, 6) at ``t_k + h`` (m, m/s, m/s²).
        ik_gain, posture_gain, pinv_damping: k (1/s), k_n (1/s), μ (m).
    """
    require_native()
    return _native.resolve_task_reference(
        dynamics=dynamics, frame=int(frame), rotation=np.ascontiguousarray(rotation, dtype=float),
        translation=np.ascontiguousarray(translation, dtype=float), q_start=np.ascontiguousarray(q_start, dtype=float),
        continuous=np.asarray(continuous, dtype=np.int64), step=float(step), path0=np.ascontiguousarray(path0, dtype=float),
        path_mid=np.ascontiguousarray(path_mid, dtype=float), path_end=np.ascontiguousarray(path_end, dtype=float),
        ik_gain=float(ik_gain), posture_gain=float(posture_gain), pinv_damping=float(pinv_damping),
    )


def resolve_frame_reference(problem: dict, *, step: float, path0, path_mid, path_end, rot0, rot_mid,
                            rot_end) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, q̇, q̈)`` of :class:`formation.frame_reference.FrameReference`'s grid, (count, nq), (count, n) twice, compiled.

    Args:
        problem: the resolution's settings (:func:`frame_reference_problem`).
        step: the grid step h, s.
        path0: (count, 9) ``p, ṗ, p̈`` at ``t_k = k h``; path_mid: (count, 6) ``p, ṗ`` at
            ``t_k + h/2``; path_end: (count, 6) at ``t_k + h`` (m, m/s, m/s²).
        rot0: (count, 15) ``R_d`` (row-major), ``ω_d``, ``ω̇_d`` at ``t_k``; rot_mid, rot_end: (count, 12)
            ``R_d``, ``ω_d`` (rad/s, rad/s²); read only when the path is oriented.
    """
    require_native()
    return _native.resolve_frame_reference(
        **problem, step=float(step), **{name: _floats(table) for name, table in (
            ("path0", path0), ("path_mid", path_mid), ("path_end", path_end), ("rot0", rot0), ("rot_mid", rot_mid),
            ("rot_end", rot_end))},
    )


def frame_reference_between(problem: dict, *, q_grid, v_grid, h, path_mid, path_end, path_t, rot_mid, rot_end,
                            rot_t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, q̇, q̈)`` of :class:`formation.frame_reference.FrameReference` at times between its grid points, compiled:
    one RK4 step of ``h`` (M,) from each grid point before them (``q_grid`` (M, nq), its velocity ``v_grid``),
    the path at the step's middle and end (``path_mid``, ``path_end`` (M, 6); ``rot_mid``, ``rot_end`` (M, 12))
    and at the time itself (``path_t`` (M, 9), ``rot_t`` (M, 15)), as :func:`resolve_frame_reference` takes them."""
    require_native()
    return _native.frame_reference_between(
        **problem, **{name: _floats(table) for name, table in (
            ("q_grid", q_grid), ("v_grid", v_grid), ("h", h), ("path_mid", path_mid), ("path_end", path_end),
            ("path_t", path_t), ("rot_mid", rot_mid), ("rot_end", rot_end), ("rot_t", rot_t))},
    )


def frame_reference_problem(dynamics, frame: int, rotation, translation, q_start, joints, wrap, rows, oriented: bool,
                            *, ik_gain: float, posture_gain: float, pinv_damping: float) -> dict:
    """The settings of a compiled frame-path resolution, as :func:`resolve_frame_reference` and
    :func:`frame_reference_between` take them.

    Args:
        dynamics: the leader's model (:func:`dynamics_from_model`, Pinocchio's algorithms: no
            generated code) with ``frame`` added.
        rotation, translation: ``world_T_base`` (3, 3) and (3,).
        q_start: (nq,); joints: (n,) 1 on the joints' velocity rows, 0 on a root's; wrap: the
            continuous joints' velocity rows; rows: the followed world axes of the position (0, 1, 2);
            oriented: the orientation's rows follow too.
        ik_gain, posture_gain, pinv_damping: k (1/s), k_n (1/s), μ.
    """
    return dict(
        dynamics=dynamics, frame=int(frame), rotation=_floats(rotation), translation=_floats(translation),
        q_start=_floats(q_start), joints=np.asarray(joints, dtype=np.int64), wrap=np.asarray(wrap, dtype=np.int64),
        rows=np.asarray(rows, dtype=np.int64), oriented=bool(oriented), ik_gain=float(ik_gain),
        posture_gain=float(posture_gain), pinv_damping=float(pinv_damping),
    )


def _floats(array) -> np.ndarray:
    return np.ascontiguousarray(array, dtype=float)


def size_errors() -> tuple[type[BaseException], ...]:
    """What the compiled loop raises for a size it cannot hold: ``MemoryError`` (an allocation that
    failed, C++'s ``std::bad_alloc``) and ``formation._native.SizeError`` (a size past its types).
    :mod:`formation.compiled` raises :class:`~formation.errors.SimulationSizeError` for both."""
    require_native()
    return (MemoryError, _native.SizeError)


def record_arrays(shapes: dict[str, tuple[tuple[int, ...], type]], *, threads: int = 1) -> dict[str, np.ndarray]:
    """Uninitialised arrays (as ``np.empty``) of ``shapes`` (name: (shape, dtype)), all in one block of the pool.

    The block is one a finished run no longer uses, if there is one of about the size (no page
    of it faults in the sample loop), else fresh memory touched by ``threads`` threads before the
    loop. It goes back to the pool when the last array viewing it is gone; see
    :func:`record_pool`. Each array starts on a 64-byte boundary (a cache line).
    """
    require_native()
    sizes = {name: math.prod(shape) * np.dtype(dtype).itemsize for name, (shape, dtype) in shapes.items()}  # (exact ints)
    starts, total = {}, 0
    for name, size in sizes.items():
        starts[name] = total
        total += -(-size // 64) * 64
    raw = np.frombuffer(_native.RecordBlock(bytes=max(total, 64), threads=max(1, int(threads))), dtype=np.uint8)
    return {
        name: raw[starts[name]:starts[name] + sizes[name]].view(dtype).reshape(shape)
        for name, (shape, dtype) in shapes.items()
    }


def record_pool(*, limit: int | None = None) -> dict[str, int]:
    """The pool that keeps the recordings' memory between compiled runs: its figures, and its ``limit``.

    At thousands of robots a run's recording is the only memory it touches for the first time,
    and fresh pages fault inside the sample loop, one at a time (with 2 threads on 5000 arms
    the loop ran no faster than on one). So a recording's block, once no result views it any
    more, is kept for the next run of about its size, while the pool holds at most ``limit``
    bytes (default 256 MiB; the oldest blocks are released first). ``limit=0`` releases every
    kept block and keeps none from then on.

    Returns ``{"limit", "kept_bytes", "reused", "allocated"}``: the limit and the bytes kept now
    (bytes), and how many blocks were handed out again and how many allocated fresh (counts).
    """
    require_native()
    if limit is not None and (isinstance(limit, bool) or not isinstance(limit, (int, np.integer)) or limit < 0):
        raise SimulationSettingsError(f"record_pool: limit must be a whole number of bytes >= 0, got {limit!r}")
    return dict(_native.record_pool(limit=None if limit is None else int(limit)))
