"""The leader's task-space resolution (:mod:`formation.task_reference`) as one C loop on generated kinematics.

:class:`~formation.task_reference.TaskSpaceReference` integrates closed-loop
differential IK with RK4 on a grid of a few thousand points before the run.
Written in Python on Pinocchio, every grid point costs five kinematics calls
and a dozen small NumPy products (UR5, 12 s at 2 ms: 3 s). Here the same loop
runs in C, on the frame function that :mod:`formation.codegen` generates for
the leader's model (``formation_frame``: p, J = ∂p/∂q and J̇ in the base frame,
by automatic differentiation), called through a function pointer:

* the path is sampled beforehand, in Python, at the very times the loop asks
  for (``t_k``, ``t_k + h/2``, ``t_k + h``), so any :class:`TaskPath` works;
* every formula is the Python loop's, in its order of operations (the damped
  pseudo-inverse of :mod:`formation.linalg` and its rate, both shapes of J,
  continuous joints' short-way difference as ``numpy.mod`` computes it);
  the 3 × 3 (or n × n) Gram systems are solved by Gaussian elimination with
  partial pivoting, as LAPACK does, and a singular one gives NaN as
  ``damped_pseudo_inverse`` does.

The results equal the Python loop's to rounding (tests/test_task_reference.py
holds them to 1e-12 on the shipped circle scenarios).

The C source below is compiled once with the system C compiler (the flags of
:mod:`formation.codegen.build`) into the generated-dynamics cache, named by the
hash of the source, the compiler and the flags; the file is written to a
temporary name and moved into place, so a concurrent run finds the old file or
the new one, never half of one.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from .codegen.errors import CodegenUnavailable

__all__ = ["KERNEL_VERSION", "SOURCE", "kernel_library", "resolve"]

#: Bumped whenever the C source's meaning changes (it is hashed too: this only names the file).
KERNEL_VERSION = 1

SOURCE = r"""
/* formation.task_kernel: closed-loop differential IK, RK4, on a generated frame function. */
#include <math.h>
#include <string.h>

#define NMAX 16  /* formation.codegen.MAX_JOINTS */
#ifndef M_PI
#define M_PI 3.14159265358979323846
#endif
typedef int (*frame_fn)(int k, const double *q, const double *v, double *p, double *J, double *Jdot);

typedef struct {
  frame_fn frame; int fk; int n;
  const double *R, *t;            /* world_T_base: rotation (row-major 3x3), translation */
  double k, k_n, mu;
  const double *q_start; const unsigned char *continuous;
} problem;

/* numpy.mod(a, b) for b > 0 (floored, as npy_divmod computes it) */
static double py_mod(double a, double b) {
  double m = fmod(a, b);
  if (m) { if ((b < 0) != (m < 0)) m += b; } else m = copysign(0.0, b);
  return m;
}

/* Solve A X = B, A (s x s) row-major, B (s x c) row-major, in place, partial pivoting (LAPACK's gesv).
   Returns -1 for an exactly singular A (as numpy's LinAlgError). */
static int solve(int s, double *A, int c, double *B) {
  for (int col = 0; col < s; col++) {
    int piv = col; double best = fabs(A[col * s + col]);
    for (int r = col + 1; r < s; r++) if (fabs(A[r * s + col]) > best) { best = fabs(A[r * s + col]); piv = r; }
    if (A[piv * s + col] == 0.0) return -1;
    if (piv != col) {
      for (int j = 0; j < s; j++) { double x = A[col * s + j]; A[col * s + j] = A[piv * s + j]; A[piv * s + j] = x; }
      for (int j = 0; j < c; j++) { double x = B[col * c + j]; B[col * c + j] = B[piv * c + j]; B[piv * c + j] = x; }
    }
    for (int r = col + 1; r < s; r++) {
      double f = A[r * s + col] / A[col * s + col];
      if (f == 0.0) continue;
      for (int j = col; j < s; j++) A[r * s + j] -= f * A[col * s + j];
      for (int j = 0; j < c; j++) B[r * c + j] -= f * B[col * c + j];
    }
  }
  for (int r = s - 1; r >= 0; r--)
    for (int j = 0; j < c; j++) {
      double x = B[r * c + j];
      for (int i = r + 1; i < s; i++) x -= A[r * s + i] * B[i * c + j];
      B[r * c + j] = x / A[r * s + r];
    }
  return 0;
}

/* World-frame p (3), J (3 x n row-major), and J̇ (3 x n) when v is given. */
static void kinematics(const problem *P, const double *q, const double *v, double *p, double *J, double *Jdot) {
  int n = P->n;
  double pb[3], Jb[3 * NMAX], Jdb[3 * NMAX];
  P->frame(P->fk, q, v, pb, Jb, v ? Jdb : 0);
  for (int r = 0; r < 3; r++) {
    p[r] = P->R[3 * r] * pb[0] + P->R[3 * r + 1] * pb[1] + P->R[3 * r + 2] * pb[2] + P->t[r];
    for (int c = 0; c < n; c++) {  /* library J is column-major 3 x n */
      J[r * n + c] = P->R[3 * r] * Jb[3 * c] + P->R[3 * r + 1] * Jb[3 * c + 1] + P->R[3 * r + 2] * Jb[3 * c + 2];
      if (v) Jdot[r * n + c] = P->R[3 * r] * Jdb[3 * c] + P->R[3 * r + 1] * Jdb[3 * c + 1] + P->R[3 * r + 2] * Jdb[3 * c + 2];
    }
  }
}

/* Everything _velocity computes: pinv (n x 3), null (n x n), z, error, and the velocity. */
typedef struct { double J[3 * NMAX], pinv[NMAX * 3], null[NMAX * NMAX], gram[9], z[NMAX], error[3], vel[NMAX]; int wide; } terms;

static void velocity(const problem *P, const double *p_d, const double *v_d, const double *q, terms *T) {
  int n = P->n, m = 3;
  double p[3], mu2 = P->mu * P->mu;
  kinematics(P, q, 0, p, T->J, 0);
  for (int r = 0; r < 3; r++) T->error[r] = p_d[r] - p[r];
  T->wide = m <= n;
  if (T->wide) {  /* gram = J Jᵀ + μ² I (3 x 3); pinv = solve(gram, J)ᵀ */
    double A[9], B[3 * NMAX];
    for (int i = 0; i < 3; i++)
      for (int j = 0; j < 3; j++) {
        double s = 0.0;
        for (int c = 0; c < n; c++) s += T->J[i * n + c] * T->J[j * n + c];
        T->gram[i * 3 + j] = s + (i == j ? mu2 : 0.0);
      }
    memcpy(A, T->gram, sizeof A);
    memcpy(B, T->J, sizeof(double) * 3 * n);
    if (solve(3, A, n, B)) for (int i = 0; i < 3 * n; i++) B[i] = NAN;
    for (int c = 0; c < n; c++) for (int r = 0; r < 3; r++) T->pinv[c * 3 + r] = B[r * n + c];
  } else {        /* gram = Jᵀ J + μ² I (n x n); pinv = solve(gram, Jᵀ) */
    double A[NMAX * NMAX], B[NMAX * 3];
    for (int i = 0; i < n; i++)
      for (int j = 0; j < n; j++) {
        double s = 0.0;
        for (int r = 0; r < 3; r++) s += T->J[r * n + i] * T->J[r * n + j];
        A[i * n + j] = s + (i == j ? mu2 : 0.0);
      }
    for (int i = 0; i < n; i++) for (int r = 0; r < 3; r++) B[i * 3 + r] = T->J[r * n + i];
    if (solve(n, A, 3, B)) for (int i = 0; i < 3 * n; i++) B[i] = NAN;
    memcpy(T->pinv, B, sizeof(double) * 3 * n);
  }
  for (int i = 0; i < n; i++)  /* null = I − pinv J */
    for (int j = 0; j < n; j++) {
      double s = 0.0;
      for (int r = 0; r < 3; r++) s += T->pinv[i * 3 + r] * T->J[r * n + j];
      T->null[i * n + j] = (i == j ? 1.0 : 0.0) - s;
    }
  for (int i = 0; i < n; i++) {  /* z = −k_n (q − q_start), continuous joints the short way */
    double d = q[i] - P->q_start[i];
    if (P->continuous[i]) d = M_PI - py_mod(M_PI - d, 2.0 * M_PI);
    T->z[i] = -P->k_n * d;
  }
  double task[3];
  for (int r = 0; r < 3; r++) task[r] = v_d[r] + P->k * T->error[r];
  for (int i = 0; i < n; i++) {
    double a = 0.0, b = 0.0;
    for (int r = 0; r < 3; r++) a += T->pinv[i * 3 + r] * task[r];
    for (int j = 0; j < n; j++) b += T->null[i * n + j] * T->z[j];
    T->vel[i] = a + b;
  }
}

/* inverse of an s x s matrix (row-major) by solve(A, I); NaN when singular */
static void inverse(int s, const double *A, double *out) {
  double W[NMAX * NMAX];
  memcpy(W, A, sizeof(double) * s * s);
  for (int i = 0; i < s; i++) for (int j = 0; j < s; j++) out[i * s + j] = i == j ? 1.0 : 0.0;
  if (solve(s, W, s, out)) for (int i = 0; i < s * s; i++) out[i] = NAN;
}

/* q̈_d at (t, q) after velocity(): the analytic derivative (formation.task_reference._rates) */
static void acceleration(const problem *P, const double *v_d, const double *a_d, const double *q, terms *T, double *acc) {
  int n = P->n;
  double p[3], J[3 * NMAX], Jd[3 * NMAX], pinv_rate[NMAX * 3], mu2 = P->mu * P->mu;
  kinematics(P, q, T->vel, p, J, Jd);
  if (T->wide) {
    /* gram_rate = J̇ Jᵀ + J J̇ᵀ; pinv_rate = J̇ᵀ M⁻¹ − Jᵀ M⁻¹ Ṁ M⁻¹ */
    double Mi[9], Md[9], X[9], Y[9];
    inverse(3, T->gram, Mi);
    for (int i = 0; i < 3; i++)
      for (int j = 0; j < 3; j++) {
        double s = 0.0, u = 0.0;
        for (int c = 0; c < n; c++) { s += Jd[i * n + c] * T->J[j * n + c]; u += T->J[i * n + c] * Jd[j * n + c]; }
        Md[i * 3 + j] = s + u;
      }
    for (int i = 0; i < 3; i++) for (int j = 0; j < 3; j++) {  /* X = M⁻¹ Ṁ, Y = X M⁻¹ */
      double s = 0.0; for (int l = 0; l < 3; l++) s += Mi[i * 3 + l] * Md[l * 3 + j]; X[i * 3 + j] = s; }
    for (int i = 0; i < 3; i++) for (int j = 0; j < 3; j++) {
      double s = 0.0; for (int l = 0; l < 3; l++) s += X[i * 3 + l] * Mi[l * 3 + j]; Y[i * 3 + j] = s; }
    for (int c = 0; c < n; c++)
      for (int j = 0; j < 3; j++) {
        double a = 0.0, b = 0.0;
        for (int l = 0; l < 3; l++) { a += Jd[l * n + c] * Mi[l * 3 + j]; b += T->J[l * n + c] * Y[l * 3 + j]; }
        pinv_rate[c * 3 + j] = a - b;
      }
  } else {
    /* gram = Jᵀ J + μ² I; gram_rate = J̇ᵀ J + Jᵀ J̇; pinv_rate = M⁻¹ J̇ᵀ − M⁻¹ Ṁ M⁻¹ Jᵀ */
    double M[NMAX * NMAX], Mi[NMAX * NMAX], Md[NMAX * NMAX], X[NMAX * NMAX], Y[NMAX * NMAX];
    for (int i = 0; i < n; i++)
      for (int j = 0; j < n; j++) {
        double s = 0.0, a = 0.0, b = 0.0;
        for (int r = 0; r < 3; r++) {
          s += T->J[r * n + i] * T->J[r * n + j];
          a += Jd[r * n + i] * T->J[r * n + j];
          b += T->J[r * n + i] * Jd[r * n + j];
        }
        M[i * n + j] = s + (i == j ? mu2 : 0.0);
        Md[i * n + j] = a + b;
      }
    inverse(n, M, Mi);
    for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
      double s = 0.0; for (int l = 0; l < n; l++) s += Mi[i * n + l] * Md[l * n + j]; X[i * n + j] = s; }
    for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
      double s = 0.0; for (int l = 0; l < n; l++) s += X[i * n + l] * Mi[l * n + j]; Y[i * n + j] = s; }
    for (int i = 0; i < n; i++)
      for (int r = 0; r < 3; r++) {
        double a = 0.0, b = 0.0;
        for (int l = 0; l < n; l++) { a += Mi[i * n + l] * Jd[r * n + l]; b += Y[i * n + l] * T->J[r * n + l]; }
        pinv_rate[i * 3 + r] = a - b;
      }
  }
  double task[3], task_rate[3], error_rate[3];
  for (int r = 0; r < 3; r++) {
    double s = 0.0;
    for (int c = 0; c < n; c++) s += T->J[r * n + c] * T->vel[c];
    error_rate[r] = v_d[r] - s;
    task[r] = v_d[r] + P->k * T->error[r];
    task_rate[r] = a_d[r] + P->k * error_rate[r];
  }
  for (int i = 0; i < n; i++) {
    /* null_rate = −(pinv_rate J + pinv J̇) */
    double a = 0.0, b = 0.0, c_ = 0.0, d = 0.0;
    for (int r = 0; r < 3; r++) { a += pinv_rate[i * 3 + r] * task[r]; b += T->pinv[i * 3 + r] * task_rate[r]; }
    for (int j = 0; j < n; j++) {
      double nr = 0.0;
      for (int r = 0; r < 3; r++) nr += pinv_rate[i * 3 + r] * T->J[r * n + j] + T->pinv[i * 3 + r] * Jd[r * n + j];
      c_ += -nr * T->z[j];
      d += T->null[i * n + j] * (-P->k_n * T->vel[j]);
    }
    acc[i] = a + b + c_ + d;
  }
}

/* The whole resolution: rows k = 0..count-1 of q, q̇, q̈ (row-major count x n).
   path0: p, ṗ, p̈ at t_k (count x 9); path_mid: p, ṗ at t_k + h/2 (count x 6); path_end: at t_k + h. */
__attribute__((visibility("default")))
int formation_task_resolve(void *frame, int fk, int n, int count, double step,
                           const double *R, const double *t, double k, double k_n, double mu,
                           const double *q_start, const unsigned char *continuous,
                           const double *path0, const double *path_mid, const double *path_end,
                           double *q_out, double *v_out, double *a_out) {
  if (n < 1 || n > NMAX) return -1;
  problem P = {(frame_fn)frame, fk, n, R, t, k, k_n, mu, q_start, continuous};
  terms T;
  double q[NMAX], s[NMAX], k1[NMAX], k2[NMAX], k3[NMAX], k4[NMAX];
  memcpy(q, q_start, sizeof(double) * n);
  for (int g = 0; g < count; g++) {
    const double *c0 = path0 + 9 * g, *cm = path_mid + 6 * g, *ce = path_end + 6 * g;
    memcpy(q_out + g * n, q, sizeof(double) * n);
    velocity(&P, c0, c0 + 3, q, &T);
    memcpy(v_out + g * n, T.vel, sizeof(double) * n);
    acceleration(&P, c0 + 3, c0 + 6, q, &T, a_out + g * n);
    if (g + 1 >= count) break;
    memcpy(k1, T.vel, sizeof(double) * n);
    for (int i = 0; i < n; i++) s[i] = q[i] + step / 2 * k1[i];
    velocity(&P, cm, cm + 3, s, &T); memcpy(k2, T.vel, sizeof(double) * n);
    for (int i = 0; i < n; i++) s[i] = q[i] + step / 2 * k2[i];
    velocity(&P, cm, cm + 3, s, &T); memcpy(k3, T.vel, sizeof(double) * n);
    for (int i = 0; i < n; i++) s[i] = q[i] + step * k3[i];
    velocity(&P, ce, ce + 3, s, &T); memcpy(k4, T.vel, sizeof(double) * n);
    for (int i = 0; i < n; i++) q[i] = q[i] + step / 6 * (((k1[i] + 2 * k2[i]) + 2 * k3[i]) + k4[i]);
  }
  return 0;
}
"""

_P = ctypes.POINTER(ctypes.c_double)
_LIBRARY: ctypes.CDLL | None = None


def _kernel_path() -> tuple[Path, list[str]]:
    from .codegen import build

    command_head = [*build.compiler(), *build.CFLAGS]
    digest = hashlib.sha256((SOURCE + "\0" + " ".join(command_head)).encode()).hexdigest()[:24]
    return build.cache_dir() / f"task_kernel-{KERNEL_VERSION}-{digest}.so", command_head


def kernel_library() -> ctypes.CDLL:
    """The compiled kernel, loaded (compiled into the cache on first use, well under a second).

    Raises:
        CodegenUnavailable: no C compiler, it failed, or the cache cannot be written.
    """
    global _LIBRARY
    if _LIBRARY is not None:
        return _LIBRARY
    path, command_head = _kernel_path()
    if not path.is_file():
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=path.parent, prefix="task_kernel.build.") as work:
                source, output = Path(work) / "task_kernel.c", Path(work) / "task_kernel.so"
                source.write_text(SOURCE)
                result = subprocess.run(
                    [*command_head, "-o", str(output), str(source), "-lm"], capture_output=True, text=True, timeout=120
                )
                if result.returncode != 0:
                    raise CodegenUnavailable(f"the C compiler failed on the task-space kernel:\n{result.stderr.strip()[-2000:]}")
                os.replace(output, path)  # same file system: atomic
        except (OSError, subprocess.SubprocessError) as error:
            raise CodegenUnavailable(f"cannot compile the task-space kernel into {path.parent}: {error}") from None
    try:
        library = ctypes.CDLL(str(path))
    except OSError as error:
        raise CodegenUnavailable(f"cannot load the task-space kernel {path}: {error}") from None
    function = library.formation_task_resolve
    function.restype = ctypes.c_int
    function.argtypes = [
        ctypes.c_void_p, ctypes.c_int, ctypes.c_int, ctypes.c_int, ctypes.c_double,
        _P, _P, ctypes.c_double, ctypes.c_double, ctypes.c_double,
        _P, ctypes.POINTER(ctypes.c_ubyte), _P, _P, _P, _P, _P, _P,
    ]
    _LIBRARY = library
    return library


def _array(x, shape) -> np.ndarray:
    out = np.ascontiguousarray(x, dtype=float)
    if out.shape != shape:
        raise ValueError(f"expected shape {shape}, got {out.shape}")
    return out


def resolve(
    dynamics,
    frame_index: int,
    rotation: np.ndarray,
    translation: np.ndarray,
    q_start: np.ndarray,
    continuous: np.ndarray,
    step: float,
    path0: np.ndarray,
    path_mid: np.ndarray,
    path_end: np.ndarray,
    *,
    ik_gain: float,
    posture_gain: float,
    pinv_damping: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(q, q̇, q̈)`` on the grid, each (count, n), by the C loop.

    Args:
        dynamics: a :class:`formation.codegen.GeneratedDynamics` of the leader's model.
        frame_index: the path's frame in that library.
        rotation, translation: ``world_T_base`` (3, 3) and (3,).
        q_start: (n,), rad; continuous: (n,) bool, the continuous joints.
        step: grid step h, s.
        path0: (count, 9): ``p, ṗ, p̈`` at ``t_k = k h``; path_mid: (count, 6) ``p, ṗ`` at
            ``t_k + h/2``; path_end: (count, 6) at ``t_k + h`` (m, m/s, m/s²).
        ik_gain, posture_gain, pinv_damping: k (1/s), k_n (1/s), μ (m).

    Raises:
        CodegenUnavailable: the kernel cannot be compiled or loaded.
    """
    library = kernel_library()
    n = dynamics.nv
    count = len(path0)
    R, t = _array(rotation, (3, 3)), _array(translation, (3,))
    q0 = _array(q_start, (n,))
    mask = np.ascontiguousarray(continuous, dtype=np.uint8).reshape(n)
    path0, path_mid, path_end = _array(path0, (count, 9)), _array(path_mid, (count, 6)), _array(path_end, (count, 6))
    q, v, a = (np.empty((count, n)) for _ in range(3))
    frame = ctypes.cast(dynamics._lib.formation_frame, ctypes.c_void_p)

    def p(x):
        return x.ctypes.data_as(_P)

    status = library.formation_task_resolve(
        frame, int(frame_index), n, count, float(step), p(R), p(t),
        float(ik_gain), float(posture_gain), float(pinv_damping),
        p(q0), mask.ctypes.data_as(ctypes.POINTER(ctypes.c_ubyte)), p(path0), p(path_mid), p(path_end),
        p(q), p(v), p(a),
    )
    if status != 0:
        raise CodegenUnavailable(f"the task-space kernel takes 1 to 16 joints, not {n}")
    return q, v, a
