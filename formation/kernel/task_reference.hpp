// The leader's task-space reference resolved before the run (formation/task_reference.py, whose
// Python loop is the readable specification and the fallback): closed-loop differential IK
//
//     q̇_d = J⁺ (ṗ + k (p − p(q_d))) + N (−k_n (q_d − q_start)),  q̈_d its analytic derivative,
//
// integrated with RK4 on a grid, on the leader's generated frame function (formation_frame: p,
// J = ∂p/∂q and J̇ in the base frame). Every formula is the Python loop's, in its order of
// operations (the damped pseudo-inverse of formation/linalg.py and its rate, both shapes of J,
// continuous joints' short-way difference as numpy.mod computes it); the Gram systems are solved by
// Gaussian elimination with partial pivoting, as LAPACK does, and a singular one gives NaN as
// damped_pseudo_inverse does. The two loops agree to rounding (tests/test_task_reference.py).
#pragma once

#include "common.hpp"
#include "generated.hpp"

#include <cmath>
#include <cstring>

namespace formation::task_reference {

constexpr int kMaxJoints = 16;  // formation.codegen.MAX_JOINTS

struct Problem {
  Generated::Frame frame;
  int fk, n;
  const double *R, *t;  // world_T_base: rotation (row-major 3 × 3), translation
  double k, k_n, mu;
  const double *q_start;
  const std::int64_t *continuous;
};

// numpy.mod(a, b) for b > 0 (floored, as npy_divmod computes it)
inline double py_mod(double a, double b) {
  double m = std::fmod(a, b);
  if (m) {
    if ((b < 0) != (m < 0)) m += b;
  } else {
    m = std::copysign(0.0, b);
  }
  return m;
}

// Solve A X = B, A (s × s) row-major, B (s × c) row-major, in place, partial pivoting (LAPACK's
// gesv). False for an exactly singular A (as numpy's LinAlgError).
inline bool solve(int s, double *A, int c, double *B) {
  for (int col = 0; col < s; col++) {
    int piv = col;
    double best = std::fabs(A[col * s + col]);
    for (int r = col + 1; r < s; r++)
      if (std::fabs(A[r * s + col]) > best) {
        best = std::fabs(A[r * s + col]);
        piv = r;
      }
    if (A[piv * s + col] == 0.0) return false;
    if (piv != col) {
      for (int j = 0; j < s; j++) std::swap(A[col * s + j], A[piv * s + j]);
      for (int j = 0; j < c; j++) std::swap(B[col * c + j], B[piv * c + j]);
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
  return true;
}

// World-frame p (3), J (3 × n row-major), and J̇ (3 × n) when v is given.
inline void kinematics(const Problem &P, const double *q, const double *v, double *p, double *J, double *Jdot) {
  const int n = P.n;
  double pb[3], Jb[3 * kMaxJoints], Jdb[3 * kMaxJoints];
  P.frame(P.fk, q, v, pb, Jb, v ? Jdb : nullptr);
  for (int r = 0; r < 3; r++) {
    p[r] = P.R[3 * r] * pb[0] + P.R[3 * r + 1] * pb[1] + P.R[3 * r + 2] * pb[2] + P.t[r];
    for (int c = 0; c < n; c++) {  // the library's J is column-major 3 × n
      J[r * n + c] = P.R[3 * r] * Jb[3 * c] + P.R[3 * r + 1] * Jb[3 * c + 1] + P.R[3 * r + 2] * Jb[3 * c + 2];
      if (v) Jdot[r * n + c] = P.R[3 * r] * Jdb[3 * c] + P.R[3 * r + 1] * Jdb[3 * c + 1] + P.R[3 * r + 2] * Jdb[3 * c + 2];
    }
  }
}

// Everything velocity() computes: pinv (n × 3), null (n × n), z, error, and the velocity.
struct Terms {
  double J[3 * kMaxJoints], pinv[kMaxJoints * 3], null[kMaxJoints * kMaxJoints], gram[9], z[kMaxJoints], error[3],
      vel[kMaxJoints];
  bool wide;
};

inline void velocity(const Problem &P, const double *p_d, const double *v_d, const double *q, Terms &T) {
  const int n = P.n, m = 3;
  double p[3], mu2 = P.mu * P.mu;
  kinematics(P, q, nullptr, p, T.J, nullptr);
  for (int r = 0; r < 3; r++) T.error[r] = p_d[r] - p[r];
  T.wide = m <= n;
  if (T.wide) {  // gram = J Jᵀ + μ² I (3 × 3); pinv = solve(gram, J)ᵀ
    double A[9], B[3 * kMaxJoints];
    for (int i = 0; i < 3; i++)
      for (int j = 0; j < 3; j++) {
        double s = 0.0;
        for (int c = 0; c < n; c++) s += T.J[i * n + c] * T.J[j * n + c];
        T.gram[i * 3 + j] = s + (i == j ? mu2 : 0.0);
      }
    std::memcpy(A, T.gram, sizeof A);
    std::memcpy(B, T.J, sizeof(double) * 3 * n);
    if (!solve(3, A, n, B))
      for (int i = 0; i < 3 * n; i++) B[i] = NAN;
    for (int c = 0; c < n; c++)
      for (int r = 0; r < 3; r++) T.pinv[c * 3 + r] = B[r * n + c];
  } else {  // gram = Jᵀ J + μ² I (n × n); pinv = solve(gram, Jᵀ)
    double A[kMaxJoints * kMaxJoints], B[kMaxJoints * 3];
    for (int i = 0; i < n; i++)
      for (int j = 0; j < n; j++) {
        double s = 0.0;
        for (int r = 0; r < 3; r++) s += T.J[r * n + i] * T.J[r * n + j];
        A[i * n + j] = s + (i == j ? mu2 : 0.0);
      }
    for (int i = 0; i < n; i++)
      for (int r = 0; r < 3; r++) B[i * 3 + r] = T.J[r * n + i];
    if (!solve(n, A, 3, B))
      for (int i = 0; i < 3 * n; i++) B[i] = NAN;
    std::memcpy(T.pinv, B, sizeof(double) * 3 * n);
  }
  for (int i = 0; i < n; i++)  // null = I − pinv J
    for (int j = 0; j < n; j++) {
      double s = 0.0;
      for (int r = 0; r < 3; r++) s += T.pinv[i * 3 + r] * T.J[r * n + j];
      T.null[i * n + j] = (i == j ? 1.0 : 0.0) - s;
    }
  for (int i = 0; i < n; i++) {  // z = −k_n (q − q_start), continuous joints the short way
    constexpr double pi = 3.14159265358979323846;
    double d = q[i] - P.q_start[i];
    if (P.continuous[i]) d = pi - py_mod(pi - d, 2.0 * pi);
    T.z[i] = -P.k_n * d;
  }
  double task[3];
  for (int r = 0; r < 3; r++) task[r] = v_d[r] + P.k * T.error[r];
  for (int i = 0; i < n; i++) {
    double a = 0.0, b = 0.0;
    for (int r = 0; r < 3; r++) a += T.pinv[i * 3 + r] * task[r];
    for (int j = 0; j < n; j++) b += T.null[i * n + j] * T.z[j];
    T.vel[i] = a + b;
  }
}

// inverse of an s × s matrix (row-major) by solve(A, I); NaN when singular
inline void inverse(int s, const double *A, double *out) {
  double W[kMaxJoints * kMaxJoints];
  std::memcpy(W, A, sizeof(double) * s * s);
  for (int i = 0; i < s; i++)
    for (int j = 0; j < s; j++) out[i * s + j] = i == j ? 1.0 : 0.0;
  if (!solve(s, W, s, out))
    for (int i = 0; i < s * s; i++) out[i] = NAN;
}

// q̈_d at (t, q) after velocity(): the analytic derivative (formation.task_reference._rates)
inline void acceleration(const Problem &P, const double *v_d, const double *a_d, const double *q, Terms &T, double *acc) {
  const int n = P.n;
  double p[3], J[3 * kMaxJoints], Jd[3 * kMaxJoints], pinv_rate[kMaxJoints * 3], mu2 = P.mu * P.mu;
  kinematics(P, q, T.vel, p, J, Jd);
  if (T.wide) {
    // gram_rate = J̇ Jᵀ + J J̇ᵀ; pinv_rate = J̇ᵀ M⁻¹ − Jᵀ M⁻¹ Ṁ M⁻¹
    double Mi[9], Md[9], X[9], Y[9];
    inverse(3, T.gram, Mi);
    for (int i = 0; i < 3; i++)
      for (int j = 0; j < 3; j++) {
        double s = 0.0, u = 0.0;
        for (int c = 0; c < n; c++) {
          s += Jd[i * n + c] * T.J[j * n + c];
          u += T.J[i * n + c] * Jd[j * n + c];
        }
        Md[i * 3 + j] = s + u;
      }
    for (int i = 0; i < 3; i++)
      for (int j = 0; j < 3; j++) {  // X = M⁻¹ Ṁ, Y = X M⁻¹
        double s = 0.0;
        for (int l = 0; l < 3; l++) s += Mi[i * 3 + l] * Md[l * 3 + j];
        X[i * 3 + j] = s;
      }
    for (int i = 0; i < 3; i++)
      for (int j = 0; j < 3; j++) {
        double s = 0.0;
        for (int l = 0; l < 3; l++) s += X[i * 3 + l] * Mi[l * 3 + j];
        Y[i * 3 + j] = s;
      }
    for (int c = 0; c < n; c++)
      for (int j = 0; j < 3; j++) {
        double a = 0.0, b = 0.0;
        for (int l = 0; l < 3; l++) {
          a += Jd[l * n + c] * Mi[l * 3 + j];
          b += T.J[l * n + c] * Y[l * 3 + j];
        }
        pinv_rate[c * 3 + j] = a - b;
      }
  } else {
    // gram = Jᵀ J + μ² I; gram_rate = J̇ᵀ J + Jᵀ J̇; pinv_rate = M⁻¹ J̇ᵀ − M⁻¹ Ṁ M⁻¹ Jᵀ
    double M[kMaxJoints * kMaxJoints], Mi[kMaxJoints * kMaxJoints], Md[kMaxJoints * kMaxJoints],
        X[kMaxJoints * kMaxJoints], Y[kMaxJoints * kMaxJoints];
    for (int i = 0; i < n; i++)
      for (int j = 0; j < n; j++) {
        double s = 0.0, a = 0.0, b = 0.0;
        for (int r = 0; r < 3; r++) {
          s += T.J[r * n + i] * T.J[r * n + j];
          a += Jd[r * n + i] * T.J[r * n + j];
          b += T.J[r * n + i] * Jd[r * n + j];
        }
        M[i * n + j] = s + (i == j ? mu2 : 0.0);
        Md[i * n + j] = a + b;
      }
    inverse(n, M, Mi);
    for (int i = 0; i < n; i++)
      for (int j = 0; j < n; j++) {
        double s = 0.0;
        for (int l = 0; l < n; l++) s += Mi[i * n + l] * Md[l * n + j];
        X[i * n + j] = s;
      }
    for (int i = 0; i < n; i++)
      for (int j = 0; j < n; j++) {
        double s = 0.0;
        for (int l = 0; l < n; l++) s += X[i * n + l] * Mi[l * n + j];
        Y[i * n + j] = s;
      }
    for (int i = 0; i < n; i++)
      for (int r = 0; r < 3; r++) {
        double a = 0.0, b = 0.0;
        for (int l = 0; l < n; l++) {
          a += Mi[i * n + l] * Jd[r * n + l];
          b += Y[i * n + l] * T.J[r * n + l];
        }
        pinv_rate[i * 3 + r] = a - b;
      }
  }
  double task[3], task_rate[3], error_rate[3];
  for (int r = 0; r < 3; r++) {
    double s = 0.0;
    for (int c = 0; c < n; c++) s += T.J[r * n + c] * T.vel[c];
    error_rate[r] = v_d[r] - s;
    task[r] = v_d[r] + P.k * T.error[r];
    task_rate[r] = a_d[r] + P.k * error_rate[r];
  }
  for (int i = 0; i < n; i++) {
    // null_rate = −(pinv_rate J + pinv J̇)
    double a = 0.0, b = 0.0, c_ = 0.0, d = 0.0;
    for (int r = 0; r < 3; r++) {
      a += pinv_rate[i * 3 + r] * task[r];
      b += T.pinv[i * 3 + r] * task_rate[r];
    }
    for (int j = 0; j < n; j++) {
      double nr = 0.0;
      for (int r = 0; r < 3; r++) nr += pinv_rate[i * 3 + r] * T.J[r * n + j] + T.pinv[i * 3 + r] * Jd[r * n + j];
      c_ += -nr * T.z[j];
      d += T.null[i * n + j] * (-P.k_n * T.vel[j]);
    }
    acc[i] = a + b + c_ + d;
  }
}

// The whole resolution: rows g = 0 .. count−1 of q, q̇, q̈ (row-major count × n). path0: p, ṗ, p̈
// at t_g (count × 9); path_mid: p, ṗ at t_g + h/2 (count × 6); path_end: at t_g + h.
inline void resolve(const Problem &P, long count, double step, const double *path0, const double *path_mid,
                    const double *path_end, double *q_out, double *v_out, double *a_out) {
  const int n = P.n;
  Terms T;
  double q[kMaxJoints], s[kMaxJoints], k1[kMaxJoints], k2[kMaxJoints], k3[kMaxJoints], k4[kMaxJoints];
  std::memcpy(q, P.q_start, sizeof(double) * n);
  for (long g = 0; g < count; g++) {
    const double *c0 = path0 + 9 * g, *cm = path_mid + 6 * g, *ce = path_end + 6 * g;
    std::memcpy(q_out + g * n, q, sizeof(double) * n);
    velocity(P, c0, c0 + 3, q, T);
    std::memcpy(v_out + g * n, T.vel, sizeof(double) * n);
    acceleration(P, c0 + 3, c0 + 6, q, T, a_out + g * n);
    if (g + 1 >= count) break;
    std::memcpy(k1, T.vel, sizeof(double) * n);
    for (int i = 0; i < n; i++) s[i] = q[i] + step / 2 * k1[i];
    velocity(P, cm, cm + 3, s, T);
    std::memcpy(k2, T.vel, sizeof(double) * n);
    for (int i = 0; i < n; i++) s[i] = q[i] + step / 2 * k2[i];
    velocity(P, cm, cm + 3, s, T);
    std::memcpy(k3, T.vel, sizeof(double) * n);
    for (int i = 0; i < n; i++) s[i] = q[i] + step * k3[i];
    velocity(P, ce, ce + 3, s, T);
    std::memcpy(k4, T.vel, sizeof(double) * n);
    for (int i = 0; i < n; i++) q[i] = q[i] + step / 6 * (((k1[i] + 2 * k2[i]) + 2 * k3[i]) + k4[i]);
  }
}

}  // namespace formation::task_reference
