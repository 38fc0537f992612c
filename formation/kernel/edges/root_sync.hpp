// Joint synchronisation between two robots on the same kind of root (formation.constraints.
// JointSynchronization with roots): the root's rows are the relative pose of the two roots against
// the desired one, log6(T_d⁻¹ X_j⁻¹ X_i) on the rows the root moves (planar: v_x, v_y, ω_z; free
// flyer: all six), by relative_pose_terms on the root joints' frames (frame_pose.hpp); the joints'
// rows are q_i − q_j − c, continuous ones wrapped, J = ±I. Parameters: T_d⁻¹ (16 values, 4 × 4
// row-major), r (the root's velocity rows: 3 or 6), nq_r (its configuration's: 4 or 7), then the
// joints' offsets c (m − r).
#pragma once

#include "frame_pose.hpp"

namespace formation {

struct RootSyncParameters : EdgeParameters {
  pin::SE3 desired_inverse = pin::SE3::Identity();
  int r = 0, nq_r = 0;
  Vec offset;  // the joints' (m − r)
};
struct RootSyncScratch : FramePoseScratch {
  Vector6 df6;
  Mat J6[2], J6dot[2];
};

class RootSync final : public EdgeKind {
 public:
  const char *name() const override { return "root_sync"; }
  bool wraps() const override { return true; }
  std::unique_ptr<const EdgeParameters> parse(const double *values, int count, int m, int n_i, int n_j) const override {
    if (count < 18 || count != 18 + m - static_cast<int>(values[16]))
      throw std::invalid_argument("root_sync parameters: T_d⁻¹ (16), r, nq_r, then the joints' m − r offsets");
    auto parameters = std::make_unique<RootSyncParameters>();
    parameters->desired_inverse = placement_of(values);
    parameters->r = static_cast<int>(values[16]);
    parameters->nq_r = static_cast<int>(values[17]);
    if (!((parameters->r == 3 && parameters->nq_r == 4) || (parameters->r == 6 && parameters->nq_r == 7)))
      throw std::invalid_argument("root_sync: a planar (r = 3, nq_r = 4) or free-flyer (r = 6, nq_r = 7) root");
    if (m != n_i || m != n_j) throw std::invalid_argument("root_sync: rows = both robots' velocity coordinates");
    parameters->offset = CMapV(values + 18, m - parameters->r);
    return parameters;
  }
  std::unique_ptr<EdgeScratch> scratch(const EdgeModel &, int n_i, int n_j) const override {
    auto s = std::make_unique<RootSyncScratch>();
    for (int side = 0; side < 2; ++side) {
      const int n = side == 0 ? n_i : n_j;
      zeros(s->JL[side], 6, n);
      zeros(s->JLdot[side], 6, n);
      zeros(s->J6[side], 6, n);
      zeros(s->J6dot[side], 6, n);
    }
    zeros(s->moved, 6, n_j);
    zeros(s->moved_rate, 6, n_j);
    return s;
  }
  void end(const EdgeModel &edge, EdgeData &d, const EdgeEnd &e) const override {  // (the root joint's frame)
    frame_pose_end(edge, static_cast<RootSyncScratch &>(*d.scratch), e);
  }
  void terms(const EdgeModel &edge, EdgeData &t, const Eigen::Ref<const Vec> &qi, const Eigen::Ref<const Vec> &vi,
             const Eigen::Ref<const Vec> &qj, const Eigen::Ref<const Vec> &vj, bool rates) const override {
    const auto &p = static_cast<const RootSyncParameters &>(*edge.parameters);
    auto &s = static_cast<RootSyncScratch &>(*t.scratch);
    relative_pose_terms(p.desired_inverse, s, vi, vj, rates, s.df6, s.J6, s.J6dot);
    static constexpr int planar[3] = {0, 1, 5};
    const int r = p.r, joints = edge.m - r;
    for (int row = 0; row < r; ++row) {
      const int from = r == 3 ? planar[row] : row;
      t.df[row] = s.df6[from];
      for (int side = 0; side < 2; ++side) {
        t.J[side].row(row) = s.J6[side].row(from);
        if (rates) t.Jdot[side].row(row) = s.J6dot[side].row(from);
      }
    }
    for (int c = 0; c < joints; ++c) {
      t.df[r + c] = qi[p.nq_r + c] - qj[p.nq_r + c] - p.offset[c];
      for (int side = 0; side < 2; ++side) {
        t.J[side].row(r + c).setZero();
        t.J[side](r + c, r + c) = side == 0 ? 1.0 : -1.0;
        if (rates) t.Jdot[side].row(r + c).setZero();
      }
    }
    for (int row : edge.wrap) t.df[row] = wrap_angle(t.df[row]);
  }
};

}  // namespace formation
