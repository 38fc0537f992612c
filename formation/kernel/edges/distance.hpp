// Distance between two frames, f = |p_i − p_j| − d in the world frame (formation.constraints.
// FrameDistance), one row. Parameters: d (1 value, m, positive).
#pragma once

#include "edge.hpp"

namespace formation {

struct DistanceParameters : EdgeParameters {
  double distance = 0.0;
};
// each end's world origin p, W = R_b ∂p/∂q (3 × n) and Ẇ
struct DistanceScratch : EdgeScratch {
  DistanceScratch(int n_i, int n_j) {
    zeros(W[0], 3, n_i), zeros(Wdot[0], 3, n_i);
    zeros(W[1], 3, n_j), zeros(Wdot[1], 3, n_j);
  }
  Eigen::Vector3d world[2];
  Mat W[2], Wdot[2];
};

class Distance final : public EdgeKind {
 public:
  const char *name() const override { return "distance"; }
  std::unique_ptr<const EdgeParameters> parse(const double *values, int count, int m, int, int) const override {
    if (m != 1) throw std::invalid_argument("rows: 1 (distance)");
    if (count != 1) throw std::invalid_argument("distance parameters: d, 1 value");
    if (!(values[0] > 0.0)) throw std::invalid_argument("distance d: a positive number of metres");
    auto parameters = std::make_unique<DistanceParameters>();
    parameters->distance = values[0];
    return parameters;
  }
  std::unique_ptr<EdgeScratch> scratch(const EdgeModel &, int n_i, int n_j) const override {
    return std::make_unique<DistanceScratch>(n_i, n_j);
  }
  void end(const EdgeModel &edge, EdgeData &d, const EdgeEnd &e) const override {
    auto &s = static_cast<DistanceScratch &>(*d.scratch);
    Eigen::Vector3d p;
    auto Jp = e.fJ.leftCols(e.n), Jpdot = e.fJdot.leftCols(e.n);  // (no reallocation per robot)
    e.model.frame(e.data, edge.frame[e.side], p, Jp, Jpdot);
    s.world[e.side] = e.base_rotation * p + e.base_translation;
    s.W[e.side].noalias() = e.base_rotation * Jp;
    s.Wdot[e.side].noalias() = e.base_rotation * Jpdot;
  }
  // Δf = ρ − d with δ = p_i − p_j, ρ = |δ|, u = δ/ρ; J_ij = uᵀ W_i, J_ji = −uᵀ W_j; with rates,
  // δ̇ = W_i q̇_i − W_j q̇_j, u̇ = (δ̇ − u uᵀ δ̇)/ρ, J̇_ij = u̇ᵀ W_i + uᵀ Ẇ_i, J̇_ji = −(u̇ᵀ W_j + uᵀ Ẇ_j).
  // The frames never meet where d > 0 holds (ρ = 0 only far from the formation; u is then any unit vector).
  void terms(const EdgeModel &edge, EdgeData &t, const Eigen::Ref<const Vec> &, const Eigen::Ref<const Vec> &vi,
             const Eigen::Ref<const Vec> &, const Eigen::Ref<const Vec> &vj, bool rates) const override {
    auto &s = static_cast<DistanceScratch &>(*t.scratch);
    const Eigen::Vector3d delta = s.world[0] - s.world[1];
    const double rho = delta.norm();
    const Eigen::Vector3d u = rho > 0.0 ? Eigen::Vector3d(delta / rho) : Eigen::Vector3d::UnitX();
    t.df(0) = rho - static_cast<const DistanceParameters &>(*edge.parameters).distance;
    t.J[0].noalias() = u.transpose() * s.W[0];
    t.J[1].noalias() = -(u.transpose() * s.W[1]);
    if (!rates) return;
    const Eigen::Vector3d delta_rate = s.W[0] * vi - s.W[1] * vj;
    const Eigen::Vector3d u_rate = rho > 0.0 ? Eigen::Vector3d((delta_rate - u * u.dot(delta_rate)) / rho)
                                             : Eigen::Vector3d::Zero();
    t.Jdot[0].noalias() = u_rate.transpose() * s.W[0];
    t.Jdot[0].noalias() += u.transpose() * s.Wdot[0];
    t.Jdot[1].noalias() = -(u_rate.transpose() * s.W[1]);
    t.Jdot[1].noalias() -= u.transpose() * s.Wdot[1];
  }
};

}  // namespace formation
