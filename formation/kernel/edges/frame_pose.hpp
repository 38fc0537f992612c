// Frame pose offset, f = log6(T_d⁻¹ T_j⁻¹ T_i), 6 rows (formation.constraints.FramePoseOffset), with
// the exact Jacobian rates of formation.log6. Parameters: T_d⁻¹ (16 values, 4 × 4 row-major).
#pragma once

#include "../log6.hpp"
#include "edge.hpp"

namespace formation {

struct FramePoseParameters : EdgeParameters {
  pin::SE3 desired_inverse = pin::SE3::Identity();
};
// both frames' world placements, LOCAL Jacobians and their rates, and Ad(T_i⁻¹ T_j) J_j^L with its rate
struct FramePoseScratch : EdgeScratch {
  pin::SE3 T[2] = {pin::SE3::Identity(), pin::SE3::Identity()};
  Mat JL[2], JLdot[2], moved, moved_rate;
};

// An end's frame: its world placement (base placement applied, as Robot.frame_placement), J^L and J̇^L.
inline void frame_pose_end(const EdgeModel &edge, FramePoseScratch &s, const EdgeEnd &e) {
  Eigen::Matrix3d R;
  Eigen::Vector3d p;
  e.model.frame_pose(e.data, edge.frame[e.side], R, p, s.JL[e.side], s.JLdot[e.side]);
  s.T[e.side] = pin::SE3(e.base_rotation * R, e.base_rotation * p + e.base_translation);
}

// Δf = log6(E), E = T_d⁻¹ T_j⁻¹ T_i; J_ij = Jlog6(E) J_i^L, J_ji = −Jlog6(E) Ad(X) J_j^L with
// X = T_i⁻¹ T_j; with `rates` their exact derivatives along (q̇_i, q̇_j) = (vi, vj):
// J̇_ij = J̇log6 J_i^L + Jlog6 J̇_i^L, J̇_ji = −(J̇log6 Ad(X) J_j^L + Jlog6 (Ȧd(X) J_j^L + Ad(X) J̇_j^L)),
// J̇log6 along E's body twist ξ = ν_i − Ad(X) ν_j, Ȧd(X) = Ad(X) ad(ν_j) − ad(ν_i) Ad(X).
// (frame_pose's terms, and root_sync's on the roots' frames: root_sync.hpp)
template <typename DF>
inline void relative_pose_terms(const pin::SE3 &desired_inverse, FramePoseScratch &s, const Eigen::Ref<const Vec> &vi,
                                const Eigen::Ref<const Vec> &vj, bool rates, DF &&df, Mat (&J)[2], Mat (&Jdot)[2]) {
  const pin::SE3 j_T_i = s.T[1].actInv(s.T[0]);
  const pin::SE3 E = desired_inverse * j_T_i;
  df = pin::log6(E).toVector();
  const Log6Blocks blocks(E);
  Matrix6 jlog;
  blocks.jlog6(jlog);
  const Matrix6 adjoint = j_T_i.inverse().toActionMatrix();
  s.moved.noalias() = adjoint * s.JL[1];
  J[0].noalias() = jlog * s.JL[0];
  J[1].noalias() = -(jlog * s.moved);
  if (!rates) return;
  const Vector6 twist_i = s.JL[0] * vi, twist_j = s.JL[1] * vj;
  Matrix6 jlog_rate;
  blocks.rate(E, twist_i - adjoint * twist_j, jlog_rate);
  const Matrix6 adjoint_rate = adjoint * motion_cross(twist_j) - motion_cross(twist_i) * adjoint;
  Jdot[0].noalias() = jlog_rate * s.JL[0];
  Jdot[0].noalias() += jlog * s.JLdot[0];
  s.moved_rate.noalias() = adjoint_rate * s.JL[1];
  s.moved_rate.noalias() += adjoint * s.JLdot[1];
  Jdot[1].noalias() = -(jlog_rate * s.moved);
  Jdot[1].noalias() -= jlog * s.moved_rate;
}

class FramePose final : public EdgeKind {
 public:
  const char *name() const override { return "frame_pose"; }
  std::unique_ptr<const EdgeParameters> parse(const double *values, int count, int m, int, int) const override {
    if (m != 6) throw std::invalid_argument("rows: 6 (frame pose)");
    if (count != 16) throw std::invalid_argument("frame_pose parameters: T_d⁻¹, 16 values (4 × 4)");
    auto parameters = std::make_unique<FramePoseParameters>();
    parameters->desired_inverse = placement_of(values);
    return parameters;
  }
  std::unique_ptr<EdgeScratch> scratch(const EdgeModel &, int n_i, int n_j) const override {
    auto s = std::make_unique<FramePoseScratch>();
    for (int side = 0; side < 2; ++side) {
      zeros(s->JL[side], 6, side == 0 ? n_i : n_j);
      zeros(s->JLdot[side], 6, side == 0 ? n_i : n_j);
    }
    zeros(s->moved, 6, n_j);
    zeros(s->moved_rate, 6, n_j);
    return s;
  }
  void end(const EdgeModel &edge, EdgeData &d, const EdgeEnd &e) const override {
    frame_pose_end(edge, static_cast<FramePoseScratch &>(*d.scratch), e);
  }
  // Δf, J and J̇ of the relative pose (relative_pose_terms)
  void terms(const EdgeModel &edge, EdgeData &t, const Eigen::Ref<const Vec> &, const Eigen::Ref<const Vec> &vi,
             const Eigen::Ref<const Vec> &, const Eigen::Ref<const Vec> &vj, bool rates) const override {
    relative_pose_terms(static_cast<const FramePoseParameters &>(*edge.parameters).desired_inverse,
                        static_cast<FramePoseScratch &>(*t.scratch), vi, vj, rates, t.df, t.J, t.Jdot);
  }
};

}  // namespace formation
