"""Generated straight-line dynamics per robot model, compiled once and cached by a hash of the model.

Pinocchio's generic RNEA and ABA walk the model's joint tree at run time. For
one fixed model all of that is known in advance: :mod:`.symbolic` writes the
recursions on ``casadi.SX`` with every placement, inertia, axis, armature and
gravity as a number, CasADi folds the constants and emits C, and :mod:`.build`
compiles it with the system C compiler into a shared library cached under the
model's key (:mod:`.model` says what is hashed). A 2-DOF arm's ABA is then about
a hundred operations.

Usage::

    from formation.codegen import generated_dynamics
    dyn = generated_dynamics(robot.model, frames=[(frame.parentJoint, frame.placement)], name=robot.name)
    tau = dyn.rnea(q, v, a)           # == pin.rnea(model, data, robot.configuration(q), v, a)

Models it does not write (joint types other than revolute, prismatic and
continuous, and a planar or free-flyer root as joint 1; more than
:data:`.model.MAX_JOINTS` joints; over the generation budget; no C compiler)
raise :class:`CodegenUnavailable`, and callers keep Pinocchio's generic
algorithms.

C ABI (``formation_abi_version() == 4``)
----------------------------------------

Every library exports these plain C functions (all other symbols are hidden)::

    int         formation_abi_version(void);   /* 4 */
    const char *formation_model_key(void);     /* the cache key (hex SHA-256) it was compiled for */
    int         formation_nv(void);            /* n: velocity coordinates */
    int         formation_nq(void);            /* configuration entries: n, or n + 1 with a root */
    int         formation_nframes(void);       /* frames compiled in, indexed 0..nframes-1 */

    /* τ = H(q) a + C(q, v) v + G(q)   (eq. 1, armature included; gravity folded in) */
    void formation_rnea(const double *q, const double *v, const double *a, double *tau);
    /* q̈ = H(q)⁻¹ (τ − C(q, v) v − G(q)) */
    void formation_aba(const double *q, const double *v, const double *tau, double *qdd);
    /* H(q) a + C(q, v) w + G(q) = 5/4 rnea(q, (v + w)/√5, 4a/5) − 1/4 rnea(q, v − w, 0) */
    void formation_rnea_polarised(const double *q, const double *v, const double *w, const double *a, double *out);
    /* frame k: origin p (3), J = ∂p/∂q (3 × n) and its rate J̇ (3 × n), base frame; 0, or −1 for a bad k */
    int  formation_frame(int k, const double *q, const double *v, double *p, double *J, double *Jdot);
    /* frame k: rotation R (3 × 3) and origin p (3) in the base frame, LOCAL Jacobian J (6 × n, rows
       [v; ω] in the frame, as pin.LOCAL) and its rate J̇ (6 × n); 0, or −1 for a bad k */
    int  formation_frame_pose(int k, const double *q, const double *v, double *R, double *p, double *J, double *Jdot);
    /* one control period of the plant with u held, in place on q and v: `substeps` steps of h, RK4 (rk4 = 1)
       or semi-implicit Euler (0); fv, fc (n each, or NULL): τ = u − F_v v − F_c sign(v) at each stage.
       Fixed-base models only (nq = n): a root's configuration is stepped on its group by the loop */
    void formation_integrate(int rk4, int substeps, double h, const double *u, const double *fv, const double *fc,
                             double *q, double *v);

    /* four robots of this model per call (formation.codegen.lanes): 4 if this CPU runs them (AVX2), else 0
       (always 0 with a root) */
    int  formation_lanes(void);
    /* the functions above for four robots; every array lane-minor, x[4 c + l] (n × 4 doubles), none NULL
       but fv, fc (both or neither); fixed-base models only */
    void formation_aba_4(const double *q, const double *v, const double *tau, double *qdd);
    void formation_rnea_polarised_4(const double *q, const double *v, const double *w, const double *a, double *out);
    void formation_integrate_4(int rk4, int substeps, double h, const double *u, const double *fv, const double *fc,
                               double *q, double *v);

Conventions:

* ``v``, ``a``, ``tau``, ``w`` have ``n`` doubles and ``q`` has ``nq``: formation's
  joint coordinates (a continuous joint's angle θ, not Pinocchio's ``(cos θ,
  sin θ)``; a root's Pinocchio coordinates ``(x, y, cos θ, sin θ)`` or ``(x, y,
  z, qx, qy, qz, qw)`` first, its body twist first in ``v``), in Pinocchio's joint
  order; results are in the model's base frame (the kernel applies the base
  rotation, as ``Dynamics::frame`` callers do). Jacobians are with respect to
  ``v`` (``ṗ = J v``).
* Matrices are column-major (Eigen's default): ``J[r + rows * c]``.
* A NULL input reads as zeros (``formation_rnea(q, 0, 0, g)`` is G(q)); a NULL
  output is not written. Outputs must not overlap inputs.
* Re-entrant and thread-safe: no static state, work arrays on the stack (a few
  kB at most), no allocation.
* J̇ is the exact derivative ``(∂J/∂q) q̇`` by automatic differentiation (``q̇ = v``
  without a root). With a root, ``C(q, v) w`` in ``formation_rnea_polarised`` is
  Pinocchio's ``computeCoriolisMatrix`` times ``w`` (:meth:`.symbolic.Symbols.coriolis`).

From C or C++: ``dlopen(path, RTLD_NOW | RTLD_LOCAL)`` with the path
:func:`library_path` returns, ``dlsym`` each name, and check
``formation_abi_version() == 4``, ``formation_nv() == model.nv`` and ``formation_nq()``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pinocchio as pin

from .build import ABI_VERSION, cache_dir, library_for
from .errors import CodegenUnavailable
from .load import GeneratedDynamics
from .model import MAX_JOINTS, ModelDescription, describe

__all__ = [
    "ABI_VERSION",
    "MAX_JOINTS",
    "CodegenUnavailable",
    "GeneratedDynamics",
    "ModelDescription",
    "cache_dir",
    "describe",
    "generated_dynamics",
    "library_path",
]


def library_path(
    model: pin.Model,
    frames=(),
    name: str | None = None,
    *,
    directory: Path | None = None,
    on_compile: Callable[[str], None] | None = None,
) -> Path:
    """The compiled library of ``model`` with ``frames`` (compiled now if not cached).

    Args:
        model: a ``pin.Model``, fixed-base or on a planar or free-flyer root (its gravity and
            armature as set now).
        frames: ``(parent_joint, placement)`` pairs, in the order of their index ``k``.
        name: the robot's name in messages.
        directory: the cache (default :func:`cache_dir`).
        on_compile: told ``"compiling generated dynamics for <name> (once)"`` before a compile.

    Raises:
        CodegenUnavailable: the model cannot be generated (the message says why).
    """
    description = describe(model, frames, name)
    return library_for(description, directory=directory, on_compile=on_compile)


def generated_dynamics(
    model: pin.Model,
    frames=(),
    name: str | None = None,
    *,
    directory: Path | None = None,
    on_compile: Callable[[str], None] | None = None,
) -> GeneratedDynamics:
    """:func:`library_path`, loaded (see :class:`GeneratedDynamics`)."""
    path = library_path(model, frames, name, directory=directory, on_compile=on_compile)
    return GeneratedDynamics(path, key=path.stem)
