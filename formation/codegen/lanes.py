"""Four robots of one model per call: the generated ABA, plant step and polarised RNEA in SIMD lanes.

The straight-line code of :mod:`.symbolic` has no branches, so four robots of the
same model can run through it at once, one per lane of a 256-bit vector (AVX2):
each instruction of the CasADi function becomes one vector instruction, and
``sin``/``cos`` become glibc's vector ``_ZGVdN4v_sin``/``_ZGVdN4v_cos`` (libmvec),
one call for four angles. A 2-DOF arm's RK4 step spends most of its time in the
four ABAs' eight ``sincos`` and three divisions each; in lanes those are shared
by four robots.

Layout: every array argument is *lane-minor*, ``x[4 c + l]`` = coordinate ``c``
of the robot in lane ``l`` (``nv × 4`` doubles). The lanes never mix: each
lane's result is the scalar code's arithmetic, in the same order (``-ffp-contract=off``:
no fused multiply-add), so a robot's result does not depend on its lane or on
the other three. Only ``sin`` and ``cos`` differ from libm's scalar ones, by at
most 4 ulp (glibc's stated bound for libmvec).

Exported (ABI 3; :mod:`formation.codegen`):

* ``int formation_lanes(void)``: 4 when this CPU runs the lane code (AVX2), else 0;
* ``formation_aba_4(q, v, tau, qdd)``, ``formation_rnea_polarised_4(q, v, w, a, out)``;
* ``formation_integrate_4(rk4, substeps, h, u, fv, fc, q, v)``: ``formation_integrate``
  for four robots (friction arrays lane-minor too, or both NULL).

Without libmvec at link time (not glibc) ``sin``/``cos`` are libm's, lane by lane.
"""

from __future__ import annotations

import casadi as ca

__all__ = ["LANES", "LaneUnsupported", "lane_source"]

LANES = 4
#: Lane functions of at most this many instructions are inlined where they are called.
INLINE_INSTRUCTIONS = 800


class LaneUnsupported(Exception):
    """The function uses an operation the lane emitter does not write (the library then has no lanes)."""


_BINARY = {ca.OP_ADD: "{0} + {1}", ca.OP_SUB: "{0} - {1}", ca.OP_MUL: "{0} * {1}", ca.OP_DIV: "{0} / {1}"}
_UNARY = {
    ca.OP_NEG: "-{0}",
    ca.OP_SQ: "{0} * {0}",
    ca.OP_TWICE: "{0} + {0}",
    ca.OP_INV: "1.0 / {0}",
    ca.OP_ASSIGN: "{0}",
    ca.OP_SIN: "FL_SIN({0})",
    ca.OP_COS: "FL_COS({0})",
    ca.OP_SQRT: "FL_MAP(sqrt, {0})",
    ca.OP_FABS: "FL_MAP(fabs, {0})",
}


def _number(value: float) -> str:
    if value != value or value in (float("inf"), float("-inf")):
        raise LaneUnsupported(f"constant {value}")
    return repr(float(value))


def lane_function(function: ca.Function, name: str, inputs: list[str], outputs: list[str]) -> str:
    """C of ``static void name(inputs..., outputs...)`` on arrays of lane vectors: ``function``'s instructions as vector ones.

    Raises:
        LaneUnsupported: an operation not in the tables above.
    """
    work = max(function.sz_w(), 1)
    lines = []
    for k in range(function.n_instructions()):
        op = function.instruction_id(k)
        args, res = function.instruction_input(k), function.instruction_output(k)
        if op == ca.OP_INPUT:
            lines.append(f"  w{res[0]} = {inputs[args[0]]}[{args[1]}];")
        elif op == ca.OP_OUTPUT:
            lines.append(f"  {outputs[res[0]]}[{res[1]}] = w{args[0]};")
        elif op == ca.OP_CONST:
            lines.append(f"  w{res[0]} = FL_BROADCAST({_number(function.instruction_constant(k))});")
        elif op in _BINARY:
            lines.append(f"  w{res[0]} = {_BINARY[op].format(f'w{args[0]}', f'w{args[1]}')};")
        elif op in _UNARY:
            lines.append(f"  w{res[0]} = {_UNARY[op].format(f'w{args[0]}')};")
        else:
            raise LaneUnsupported(f"{function.name()}: CasADi operation {op}")
    signature = ", ".join([f"const fl_v4 *restrict {x}" for x in inputs] + [f"fl_v4 *restrict {x}" for x in outputs])
    declarations = "".join(f"  fl_v4 {', '.join(f'w{i}' for i in range(s, min(s + 16, work)))};\n" for s in range(0, work, 16))
    # small models inlined into the integrator's stages; large ones called (six inlined copies of a
    # 7-joint ABA quadrupled the compile, for a call's cost that is nothing beside the ABA)
    qualifier = "static inline __attribute__((always_inline))" if len(lines) <= INLINE_INSTRUCTIONS else "static __attribute__((noinline))"
    return f"{qualifier} void {name}({signature}) {{\n{declarations}" + "\n".join(lines) + "\n}"


_PRELUDE = r"""
/* -- four robots per call (formation/codegen/lanes.py) -------------------------------------------- */
#pragma GCC push_options
#pragma GCC target("avx2")
typedef double fl_v4 __attribute__((vector_size(32)));
/* lane-minor double arrays read and written as vectors: unaligned, and allowed to alias double */
typedef double fl_v4u __attribute__((vector_size(32), aligned(8), may_alias));
#define FL_LOAD(p) (*(const fl_v4u *)(p))
#define FL_STORE(p, x) (*(fl_v4u *)(p) = (x))
#define FL_BROADCAST(c) ((fl_v4){c, c, c, c})
static inline __attribute__((always_inline)) fl_v4 fl_map_(double (*f)(double), fl_v4 x) {
  return (fl_v4){f(x[0]), f(x[1]), f(x[2]), f(x[3])};
}
#define FL_MAP(f, x) fl_map_(f, x)
#ifdef FORMATION_MVEC
fl_v4 _ZGVdN4v_sin(fl_v4);
fl_v4 _ZGVdN4v_cos(fl_v4);
#define FL_SIN(x) _ZGVdN4v_sin(x)
#define FL_COS(x) _ZGVdN4v_cos(x)
#else
#define FL_SIN(x) fl_map_(sin, x)
#define FL_COS(x) fl_map_(cos, x)
#endif
"""

_INTEGRATOR = r"""
/* τ at a stage: u − (F_v q̇ + F_c sign(q̇)) with friction (fv not NULL), lane by lane; else u itself. */
static inline __attribute__((always_inline)) const fl_v4 *fl_stage_torque_(const fl_v4 *u, const double *fv,
                                                                            const double *fc, const fl_v4 *v, fl_v4 *tau) {
  if (fv == 0) return u;
  for (int c = 0; c < FORMATION_NV; ++c)
    for (int l = 0; l < 4; ++l) {
      const double x = v[c][l];
      tau[c][l] = u[c][l] - (fv[4 * c + l] * x + fc[4 * c + l] * (double)((x > 0.0) - (x < 0.0)));
    }
  return tau;
}
#define FL_IN(name, p) fl_v4 name[FORMATION_NV]; for (int c = 0; c < FORMATION_NV; ++c) name[c] = FL_LOAD((p) + 4 * c)
#define FL_OUT(p, name) for (int c = 0; c < FORMATION_NV; ++c) FL_STORE((p) + 4 * c, name[c])
#define PLANT_STEP_NAME formation_plant_step_4_
#define PLANT_STEP_T fl_v4
#define PLANT_STEP_NQ FORMATION_NV
#define PLANT_STEP_NV FORMATION_NV
#define PLANT_STEP_PARAMETERS
#define PLANT_STEP_ABA(q, v, tau, qdd) formation_aba_4_(q, v, tau, qdd)
#define PLANT_STEP_TORQUE(u, fv, fc, v, tau) fl_stage_torque_(u, fv, fc, v, tau)
%(plant_step)s
/* formation_integrate's steps (the same plant_step.h), for the four robots of the lanes. */
FORMATION_EXPORT void formation_integrate_4(int rk4, int substeps, double h, const double *u, const double *fv,
                                            const double *fc, double *q, double *v) {
  FL_IN(Q, q);
  FL_IN(V, v);
  FL_IN(U, u);
  formation_plant_step_4_(rk4, substeps, h, U, fv, fc, Q, V);
  FL_OUT(q, Q);
  FL_OUT(v, V);
}
FORMATION_EXPORT void formation_aba_4(const double *q, const double *v, const double *tau, double *qdd) {
  FL_IN(Q, q);
  FL_IN(V, v);
  FL_IN(T, tau);
  fl_v4 A[FORMATION_NV];
  formation_aba_4_(Q, V, T, A);
  FL_OUT(qdd, A);
}
FORMATION_EXPORT void formation_rnea_polarised_4(const double *q, const double *v, const double *w, const double *a,
                                                 double *out) {
  FL_IN(Q, q);
  FL_IN(V, v);
  FL_IN(W, w);
  FL_IN(A, a);
  fl_v4 T[FORMATION_NV];
  formation_rnea_polarised_4_(Q, V, W, A, T);
  FL_OUT(out, T);
}
#pragma GCC pop_options
/* AVX2 at run time (the code above needs it; the kernel uses the scalar functions otherwise) */
FORMATION_EXPORT int formation_lanes(void) { return __builtin_cpu_supports("avx2") ? 4 : 0; }
"""

_NO_LANES = "FORMATION_EXPORT int formation_lanes(void) { return 0; }  /* an operation the lane emitter does not write */"


def lane_source(aba: ca.Function, polarised: ca.Function, plant_step: str) -> str:
    """The lane section of the C file (after ``FORMATION_NV`` and ``FORMATION_EXPORT`` are defined).

    ``plant_step``: the text of ``formation/kernel/plant_step.h`` (:func:`.build.plant_step_source`),
    compiled here for the lanes' vectors.

    A model whose code uses an operation the emitter does not write gets only
    ``formation_lanes() == 0`` (and stubs, so the ABI's symbols exist).
    """
    try:
        body = "\n".join([
            lane_function(aba, "formation_aba_4_", ["q", "v", "tau"], ["qdd"]),
            lane_function(polarised, "formation_rnea_polarised_4_", ["q", "v", "w", "a"], ["out"]),
        ])
    except LaneUnsupported:
        stubs = (
            "FORMATION_EXPORT void formation_integrate_4(int rk4, int substeps, double h, const double *u, const double *fv,"
            " const double *fc, double *q, double *v) {}\n"
            "FORMATION_EXPORT void formation_aba_4(const double *q, const double *v, const double *tau, double *qdd) {}\n"
            "FORMATION_EXPORT void formation_rnea_polarised_4(const double *q, const double *v, const double *w,"
            " const double *a, double *out) {}\n"
        )
        return stubs + _NO_LANES
    return _PRELUDE + body + _INTEGRATOR.replace("%(plant_step)s", plant_step)
