// A planar root's group laws on SE(2) (formation/se2.py, the same operations in the same order):
// exp, log and Jlog by half-angle identities, because Pinocchio's SE(2) computes 1 − cos θ and its
// exp's V(ω) v by subtractions that cancel at the small angles of one integration stage
// (2e-8 relative at 1e-4 rad): round-off in q came out at 1e-10 in a stage's velocity. Scalars
// and the C library's sin, cos, atan2, as Python's math module calls them, so both engines round alike.
// q = (x, y, cos θ, sin θ), ξ = (v_x, v_y, ω) in the body frame.
#pragma once

#include <cmath>

namespace formation::se2 {

constexpr double kSincSeriesBelow = 1e-3;  // rad (formation.se2.SINC_SERIES_BELOW)
constexpr double kGSeriesBelow = 0.1;      // rad (formation.se2.G_SERIES_BELOW)

// sin x / x
inline double sinc(double x) {
  if (std::abs(x) < kSincSeriesBelow) {
    const double x2 = x * x;
    return 1.0 - x2 / 6.0 * (1.0 - x2 / 20.0);
  }
  return std::sin(x) / x;
}

// (sin θ − θ)/θ³
inline double g(double theta) {
  if (std::abs(theta) < kGSeriesBelow) {
    const double x = theta * theta;
    return -1.0 / 6.0 + x * (1.0 / 120.0 + x * (-1.0 / 5040.0 + x * (1.0 / 362880.0 - x / 39916800.0)));
  }
  return (std::sin(theta) - theta) / (theta * theta * theta);
}

// q ⊕ ξ into out (4), out may not alias q.
inline void integrate(const double *q, const double *xi, double *out) {
  const double x = q[0], y = q[1], c = q[2], s = q[3], vx = xi[0], vy = xi[1], w = xi[2];
  const double a = sinc(w);
  const double half = 0.5 * w;
  const double b = std::sin(half) * sinc(half);
  const double tx = a * vx - b * vy;
  const double ty = b * vx + a * vy;
  const double cw = std::cos(w), sw = std::sin(w);
  out[0] = c * tx - s * ty + x;
  out[1] = s * tx + c * ty + y;
  out[2] = c * cw - s * sw;
  out[3] = s * cw + c * sw;
}

// q₀⁻¹ q₁: its rotation's first column (r00, r10), its translation (px, py), its angle θ.
struct Relative {
  double r00, r10, px, py, theta;
};
inline Relative relative(const double *q0, const double *q1) {
  const double x0 = q0[0], y0 = q0[1], c0 = q0[2], s0 = q0[3];
  const double x1 = q1[0], y1 = q1[1], c1 = q1[2], s1 = q1[3];
  Relative r;
  r.r00 = c0 * c1 + s0 * s1;
  r.r10 = c0 * s1 - s0 * c1;
  const double dx = x1 - x0, dy = y1 - y0;
  r.px = c0 * dx + s0 * dy;
  r.py = c0 * dy - s0 * dx;
  r.theta = std::atan2(r.r10, r.r00);
  return r;
}

// q₁ ⊖ q₀ into out (3).
inline void difference(const double *q0, const double *q1, double *out) {
  const Relative r = relative(q0, q1);
  const double half = 0.5 * r.theta;
  const double alpha = std::cos(half) / sinc(half);
  out[0] = alpha * r.px + half * r.py;
  out[1] = alpha * r.py - half * r.px;
  out[2] = r.theta;
}

// ∂(q₁ ⊖ q₀)/∂q₁ = Jlog(q₀⁻¹ q₁) into the top-left 3 × 3 block of J.
template <typename Matrix>
inline void log_jacobian(const double *q0, const double *q1, Matrix &J) {
  const Relative r = relative(q0, q1);
  const double half = 0.5 * r.theta;
  const double sinc_half = sinc(half);
  const double alpha = std::cos(half) / sinc_half;
  const double alpha_rate = r.theta * g(r.theta) / (sinc_half * sinc_half);
  J(0, 0) = alpha * r.r00 + half * r.r10;
  J(0, 1) = half * r.r00 - alpha * r.r10;
  J(0, 2) = alpha_rate * r.px + 0.5 * r.py;
  J(1, 0) = alpha * r.r10 - half * r.r00;
  J(1, 1) = alpha * r.r00 + half * r.r10;
  J(1, 2) = alpha_rate * r.py - 0.5 * r.px;
  J(2, 0) = 0.0;
  J(2, 1) = 0.0;
  J(2, 2) = 1.0;
}

}  // namespace formation::se2
