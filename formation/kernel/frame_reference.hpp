// The leader's frame-path reference resolved before the run on its configuration manifold
// (formation/frame_reference.py, whose Python loop is the readable specification and the fallback):
//
//     ν = [S (ṗ_d + k (p_d − p(q_d)));  ω_d + k log3(R_d R(q_d)ᵀ)]        (orientation rows if the path has them)
//     q̇_d = J⁺ ν + N z,   N = I − J⁺ J,   z = −k_n (q_d ⊖ q_start) on the joints,   q̈_d its exact derivative,
//
// q_d advanced by RK4 on the manifold (formation.configuration_space.rk4_step, Munthe-Kaas's form)
// on a grid. The same formulas in the same order as the Python loop, on Pinocchio's generic
// algorithms of the loop's copy of the model (its LOCAL_WORLD_ALIGNED frame Jacobian and rate, as
// Robot.frame_terms and Robot.frame_jacobian_time_variation), its group laws
// (configuration.hpp) and Jlog3 (log6.hpp); the two loops agree to rounding
// (tests/test_frame_reference.py). A singular Gram matrix (μ = 0 at a singularity) gives non-finite
// rows, which the Python side refuses, as it does its own.
#pragma once

#include "common.hpp"
#include "configuration.hpp"
#include "dynamics.hpp"
#include "log6.hpp"

#include <vector>

namespace formation::frame_reference {

struct Problem {
  const Dynamics *robot;
  int frame;                        // Dynamics::add_frame's index
  Eigen::Matrix3d R_base;           // world_R_base
  Eigen::Vector3d t_base;           // world_p_base, m
  std::vector<int> rows;            // the followed world axes of the position (0, 1, 2)
  bool oriented;                    // the orientation's three rows follow too
  double k, k_n, mu;                // ik gain, posture gain (1/s), damping of J⁺
  Vec q_start, joints;              // joints: −k_n on the joints' rows, 0 on a root's (z's factor)
  std::vector<int> wrap;            // continuous joints' velocity rows (the short-way difference)
};

// The path at one time: p, ṗ (and p̈ at grid times), R_d (row-major 3 × 3), ω_d (and ω̇_d), world frame.
struct PathAt {
  const double *p, *v, *a, *R, *w, *wd;
};

// What velocity() computes and rates() reuses (Python's terms tuple).
struct Terms {
  Mat J, Jr, pinv, null;
  Vec command, z, vel;
  Eigen::Matrix3d R_e;
};

class Resolver {
 public:
  explicit Resolver(const Problem &P) : P_(P), d_(P.robot->make_data()) {
    const int n = P.robot->nv();
    m_ = static_cast<int>(P.rows.size()) + (P.oriented ? 3 : 0);
    J6_.setZero(6, n);
    dJ6_.setZero(6, n);
    zero_.setZero(n);
    diff_.setZero(n);
    D1_.setZero(n, n);
    T_.J.setZero(m_, n);
    T_.Jr.setZero(m_, n);
    T_.command.setZero(m_);
    T_.z.setZero(n);
  }

  // q̇_d at (t, q): into T_.vel, with the terms rates() reuses
  void velocity(const PathAt &at, const Vec &q) {
    const int n = P_.robot->nv(), r = static_cast<int>(P_.rows.size());
    Eigen::Matrix3d R;
    Eigen::Vector3d p;
    world_frame(q, zero_, R, p);
    for (int i = 0; i < r; i++) {
      const int a = P_.rows[i];
      T_.J.row(i) = J6_.row(a);
      T_.command[i] = at.v[a] + P_.k * (at.p[a] - p[a]);
    }
    if (P_.oriented) {
      const Eigen::Matrix3d R_d = Eigen::Map<const Eigen::Matrix<double, 3, 3, Eigen::RowMajor>>(at.R);
      T_.R_e = R_d * R.transpose();
      T_.J.bottomRows(3) = J6_.bottomRows(3);
      const Eigen::Vector3d log = pin::log3(T_.R_e);
      for (int i = 0; i < 3; i++) T_.command[r + i] = at.w[i] + P_.k * log[i];
    }
    const double mu2 = P_.mu * P_.mu;
    if (m_ <= n) {  // J⁺ = solve(J Jᵀ + μ² I, J)ᵀ
      gram_ = T_.J * T_.J.transpose();
      gram_.diagonal().array() += mu2;
      T_.pinv = gram_.partialPivLu().solve(T_.J).transpose();
    } else {  // J⁺ = solve(Jᵀ J + μ² I, Jᵀ)
      gram_ = T_.J.transpose() * T_.J;
      gram_.diagonal().array() += mu2;
      T_.pinv = gram_.partialPivLu().solve(T_.J.transpose());
    }
    T_.null = -T_.pinv * T_.J;
    T_.null.diagonal().array() += 1.0;
    configuration::difference(*P_.robot, P_.q_start, q, P_.wrap, diff_);
    T_.z = P_.joints.cwiseProduct(diff_);
    T_.vel = T_.pinv * T_.command + T_.null * T_.z;
  }

  // (q̇_d, q̈_d) at (t, q) into vel, acc
  void rates(const PathAt &at, const Vec &q, Eigen::Ref<Vec> vel, Eigen::Ref<Vec> acc) {
    const int n = P_.robot->nv(), r = static_cast<int>(P_.rows.size());
    velocity(at, q);
    Eigen::Matrix3d R;
    Eigen::Vector3d p;
    world_frame(q, T_.vel, R, p);
    Vec command_rate(m_);
    const Vec moved = T_.J.topRows(r) * T_.vel;
    for (int i = 0; i < r; i++) {
      const int a = P_.rows[i];
      T_.Jr.row(i) = dJ6_.row(a);
      command_rate[i] = at.a[a] + P_.k * (at.v[a] - moved[i]);
    }
    if (P_.oriented) {
      T_.Jr.bottomRows(3) = dJ6_.bottomRows(3);
      const Eigen::Vector3d omega = T_.J.bottomRows(3) * T_.vel;
      const Eigen::Vector3d w_d = Eigen::Map<const Eigen::Vector3d>(at.w);
      // d/dt log3(R_d Rᵀ) along its body velocity (formation.frame_reference.FrameReference.rates)
      const Eigen::Vector3d log_rate =
          Log6Blocks(pin::SE3(T_.R_e, Eigen::Vector3d::Zero())).A * (T_.R_e.transpose() * (w_d - T_.R_e * omega));
      for (int i = 0; i < 3; i++) command_rate[r + i] = at.wd[i] + P_.k * log_rate[i];
    }
    const double mu2 = P_.mu * P_.mu;
    Mat pinv_rate;
    if (m_ <= n) {  // d/dt (Jᵀ M⁻¹) = J̇ᵀ M⁻¹ − Jᵀ M⁻¹ Ṁ M⁻¹, Ṁ = J̇ Jᵀ + J J̇ᵀ (formation.linalg)
      gram_ = T_.J * T_.J.transpose();
      gram_.diagonal().array() += mu2;
      const Mat gram_rate = T_.Jr * T_.J.transpose() + T_.J * T_.Jr.transpose();
      const Mat inverse = gram_.inverse();
      pinv_rate = T_.Jr.transpose() * inverse - T_.J.transpose() * inverse * gram_rate * inverse;
    } else {
      gram_ = T_.J.transpose() * T_.J;
      gram_.diagonal().array() += mu2;
      const Mat gram_rate = T_.Jr.transpose() * T_.J + T_.J.transpose() * T_.Jr;
      const Mat inverse = gram_.inverse();
      pinv_rate = inverse * T_.Jr.transpose() - inverse * gram_rate * inverse * T_.J.transpose();
    }
    const Mat null_rate = -(pinv_rate * T_.J + T_.pinv * T_.Jr);
    vel = T_.vel;
    acc = pinv_rate * T_.command + T_.pinv * command_rate + null_rate * T_.z +
          T_.null * P_.joints.cwiseProduct(T_.vel);
  }

  // d/dt (q_to ⊖ q_from) while q_to moves at the body velocity w (ConfigurationSpace.difference_rate)
  void difference_rate(const Vec &q_from, const Vec &q_to, Vec &w) {
    if (P_.robot->root() < 0) return;
    configuration::difference_jacobian(*P_.robot, q_from, q_to, D1_);
    w = D1_ * w;
  }

  void integrate(const Vec &q, const Vec &v, Vec &out) const {
    if (P_.robot->root() < 0) {
      out = q + v;
      return;
    }
    configuration::integrate(*P_.robot, q, v, out);
  }

 private:
  // The frame's world rotation and position, and its world-aligned Jacobian and rate (J6_, dJ6_) at (q, v)
  void world_frame(const Vec &q, const Vec &v, Eigen::Matrix3d &R, Eigen::Vector3d &p) {
    P_.robot->kinematics(d_, q, v);
    P_.robot->frame_aligned(d_, P_.frame, R, p, J6_, dJ6_);
    R = P_.R_base * R;
    p = P_.R_base * p + P_.t_base;
    J6_.topRows(3) = P_.R_base * J6_.topRows(3);
    J6_.bottomRows(3) = P_.R_base * J6_.bottomRows(3);
    dJ6_.topRows(3) = P_.R_base * dJ6_.topRows(3);
    dJ6_.bottomRows(3) = P_.R_base * dJ6_.bottomRows(3);
  }

  const Problem &P_;
  DynamicsData d_;
  int m_ = 0;
  Mat J6_, dJ6_, D1_, gram_;
  Vec zero_, diff_;

 public:
  Terms T_;
};

// Row m of the path's tables: p, ṗ (and p̈ when `width` is 9); R_d, ω_d (and ω̇_d when `rot_width` is 15).
inline PathAt path_at(const Problem &P, const double *path, int width, const double *rot, int rot_width, long m) {
  const double *row = path + width * m;
  const double *R = P.oriented ? rot + rot_width * m : nullptr;
  return PathAt{row, row + 3, width == 9 ? row + 6 : nullptr, R, R ? R + 9 : nullptr,
                R && rot_width == 15 ? R + 12 : nullptr};
}

// One RK4 step of h from q, whose velocity is w1 (rk4_step: the stages q ⊕ ξ, their rates brought
// back to q's tangent space), the path at the step's middle and end; into out.
struct Step {
  explicit Step(int nq, int n) : q2(nq), q3(nq), q4(nq), xi(n), w2(n), w3(n), w4(n) {}
  void operator()(Resolver &S, const Vec &q, const Vec &w1, double h, const PathAt &mid, const PathAt &end, Vec &out) {
    S.integrate(q, (0.5 * h) * w1, q2);
    S.velocity(mid, q2);
    w2 = S.T_.vel;
    S.difference_rate(q, q2, w2);
    S.integrate(q, (0.5 * h) * w2, q3);
    S.velocity(mid, q3);
    w3 = S.T_.vel;
    S.difference_rate(q, q3, w3);
    S.integrate(q, h * w3, q4);
    S.velocity(end, q4);
    w4 = S.T_.vel;
    S.difference_rate(q, q4, w4);
    xi = (h / 6.0) * (((w1 + 2.0 * w2) + 2.0 * w3) + w4);
    S.integrate(q, xi, out);
  }
  Vec q2, q3, q4, xi, w2, w3, w4;
};

// The whole grid: rows g = 0 .. count−1 of q (count × nq), q̇ and q̈ (count × nv), row-major. path0:
// p, ṗ, p̈ at t_g (count × 9); path_mid, path_end: p, ṗ at t_g + h/2 and t_g + h (count × 6);
// rot0: R_d, ω_d, ω̇_d at t_g (count × 15); rot_mid, rot_end: R_d, ω_d (count × 12), when oriented.
inline void resolve(const Problem &P, long count, double h, const double *path0, const double *path_mid,
                    const double *path_end, const double *rot0, const double *rot_mid, const double *rot_end,
                    double *q_out, double *v_out, double *a_out) {
  const int nq = P.robot->nq(), n = P.robot->nv();
  Resolver S(P);
  Step step(nq, n);
  Vec q = P.q_start, next(nq), w1(n), acc(n);
  for (long g = 0; g < count; g++) {
    Eigen::Map<Vec>(q_out + g * nq, nq) = q;
    S.rates(path_at(P, path0, 9, rot0, 15, g), q, w1, acc);
    Eigen::Map<Vec>(v_out + g * n, n) = w1;
    Eigen::Map<Vec>(a_out + g * n, n) = acc;
    if (g + 1 >= count) break;
    step(S, q, w1, h, path_at(P, path_mid, 6, rot_mid, 12, g), path_at(P, path_end, 6, rot_end, 12, g), next);
    q = next;
  }
}

// Times between grid points (FrameReference.sample): for each row m, one RK4 step of h_m from the
// grid point before it (q_grid, its velocity v_grid), then the rates at t_m. path_mid, path_end: p, ṗ
// at start + h/2 and start + h (count × 6); path_t: p, ṗ, p̈ at t (count × 9); rot_*: as resolve's.
inline void between(const Problem &P, long count, const double *q_grid, const double *v_grid, const double *h,
                    const double *path_mid, const double *path_end, const double *path_t, const double *rot_mid,
                    const double *rot_end, const double *rot_t, double *q_out, double *v_out, double *a_out) {
  const int nq = P.robot->nq(), n = P.robot->nv();
  Resolver S(P);
  Step step(nq, n);
  Vec q(nq), w1(n), moved(nq), vel(n), acc(n);
  for (long m = 0; m < count; m++) {
    q = Eigen::Map<const Vec>(q_grid + m * nq, nq);
    w1 = Eigen::Map<const Vec>(v_grid + m * n, n);  // (the law's velocity at the grid point: its row)
    step(S, q, w1, h[m], path_at(P, path_mid, 6, rot_mid, 12, m), path_at(P, path_end, 6, rot_end, 12, m), moved);
    S.rates(path_at(P, path_t, 9, rot_t, 15, m), moved, vel, acc);
    Eigen::Map<Vec>(q_out + m * nq, nq) = moved;
    Eigen::Map<Vec>(v_out + m * n, n) = vel;
    Eigen::Map<Vec>(a_out + m * n, n) = acc;
  }
}

}  // namespace formation::frame_reference
