// Jlog6 and its exact rate (formation/log6.py, the same formulas; docs/equations.md 2.5), and the
// motion cross product: what the frame-pose edges (edges/frame_pose.hpp) are made of.
#pragma once

#include "common.hpp"

#include <pinocchio/spatial.hpp>

namespace formation {

// b_n = |B_2n| / (2n)!, n = 1..14: β(θ) = Σ b_n θ^(2n−2) (formation.log6.BERNOULLI_SERIES)
constexpr double kBernoulliSeries[14] = {
    0.08333333333333333,    0.001388888888888889,   3.306878306878307e-05,  8.267195767195768e-07,
    2.08767569878681e-08,   5.284190138687493e-10,  1.3382536530684679e-11, 3.3896802963225827e-13,
    8.586062056277845e-15,  2.174868698558062e-16,  5.5090028283602295e-18, 1.3954464685812522e-19,
    3.534707039629467e-21,  8.953517427037546e-23};
constexpr double kSeriesBelow = 1.0;  // rad (formation.log6.SERIES_BELOW)

// β(θ) = 1/θ² − cot(θ/2)/(2θ), γ = β'/θ, δ = γ'/θ: series below 1 rad (the closed forms cancel), else closed.
inline void log6_coefficients(double theta, double &beta, double &gamma, double &delta) {
  if (theta < kSeriesBelow) {
    const double x = theta * theta;
    beta = gamma = delta = 0.0;
    for (int n = 14; n >= 1; --n) {
      const double b = kBernoulliSeries[n - 1];
      beta = beta * x + b;
      if (n >= 2) gamma = gamma * x + (2 * n - 2) * b;
      if (n >= 3) delta = delta * x + (2 * n - 2) * (2 * n - 4) * b;
    }
    return;
  }
  const double t = theta, c = 1.0 / std::tan(0.5 * t), c2 = 1.0 + c * c, t2 = t * t;
  beta = 1.0 / t2 - c / (2.0 * t);
  gamma = -2.0 / (t2 * t2) + c / (2.0 * t2 * t) + c2 / (4.0 * t2);
  delta = 8.0 / (t2 * t2 * t2) - 1.5 * c / (t2 * t2 * t) - 0.75 * c2 / (t2 * t2) - 0.25 * c * c2 / (t2 * t);
}

// What Jlog6(E) = [[A, C A], [0, A]] is made of: w = log3(R_E), θ², β, γ, δ, wᵀp, A, v₃, C.
struct Log6Blocks {
  Eigen::Vector3d w, v3;
  double t2 = 0, beta = 0, gamma = 0, delta = 0, s = 0;
  Eigen::Matrix3d A, C;
  explicit Log6Blocks(const pin::SE3 &E) {
    const Eigen::Vector3d &p = E.translation();
    w = pin::log3(E.rotation());
    t2 = w.squaredNorm();
    log6_coefficients(std::sqrt(t2), beta, gamma, delta);
    A.noalias() = beta * w * w.transpose();
    A.diagonal().array() += 1.0 - t2 * beta;
    pin::addSkew(0.5 * w, A);
    s = w.dot(p);
    v3 = (gamma * s) * w - (t2 * gamma + 2.0 * beta) * p;
    C.noalias() = v3 * w.transpose();
    C.noalias() += beta * w * p.transpose();
    C.diagonal().array() += s * beta;
    pin::addSkew(0.5 * p, C);
  }
  void jlog6(Matrix6 &out) const {
    out.setZero();
    out.topLeftCorner<3, 3>() = A;
    out.bottomRightCorner<3, 3>() = A;
    out.topRightCorner<3, 3>().noalias() = C * A;
  }
  // d/dt Jlog6(E(t)) along Ė = E [ξ] (ξ = [v; ω], E's body twist)
  void rate(const pin::SE3 &E, const Vector6 &xi, Matrix6 &out) const {
    const Eigen::Vector3d &p = E.translation();
    const Eigen::Vector3d wd = A * xi.tail<3>();             // ẇ = Jlog3 ω_ξ
    const Eigen::Vector3d pd = E.rotation() * xi.head<3>();  // ṗ = R v_ξ
    const double r = w.dot(wd), sd = wd.dot(p) + w.dot(pd);  // θ θ̇, d/dt wᵀp
    Eigen::Matrix3d Ad, Cd;
    Ad.noalias() = (gamma * r) * w * w.transpose();
    Ad.noalias() += beta * (wd * w.transpose() + w * wd.transpose());
    Ad.diagonal().array() -= (2.0 * beta + t2 * gamma) * r;
    pin::addSkew(0.5 * wd, Ad);
    const double k = t2 * gamma + 2.0 * beta;
    const Eigen::Vector3d v3d =
        (delta * r * s + gamma * sd) * w + (gamma * s) * wd - ((4.0 * gamma + t2 * delta) * r) * p - k * pd;
    Cd.noalias() = v3d * w.transpose();
    Cd.noalias() += v3 * wd.transpose();
    Cd.noalias() += (gamma * r) * w * p.transpose();
    Cd.noalias() += beta * (wd * p.transpose() + w * pd.transpose());
    Cd.diagonal().array() += sd * beta + s * gamma * r;
    pin::addSkew(0.5 * pd, Cd);
    out.setZero();
    out.topLeftCorner<3, 3>() = Ad;
    out.bottomRightCorner<3, 3>() = Ad;
    out.topRightCorner<3, 3>().noalias() = Cd * A;
    out.topRightCorner<3, 3>().noalias() += C * Ad;
  }
};

// ad(ν) (6 × 6): the motion cross product ν × · for ν = [v; ω] (pin.Motion(ν).action)
inline Matrix6 motion_cross(const Vector6 &nu) {
  Matrix6 out = Matrix6::Zero();
  pin::addSkew(nu.tail<3>(), out.topLeftCorner<3, 3>());
  pin::addSkew(nu.head<3>(), out.topRightCorner<3, 3>());
  pin::addSkew(nu.tail<3>(), out.bottomRightCorner<3, 3>());
  return out;
}

}  // namespace formation
