// Joint synchronisation, f = q_i − q_j − c (formation.constraints.JointSynchronization): J_ij = I,
// J_ji = −I, never formed. Parameters: the offset c (m = n_i = n_j values, rad or m). Rows that are
// angles of continuous joints are wrapped to (−π, π].
#pragma once

#include "edge.hpp"

namespace formation {

// Δf = q_i − q_j − c and (rates) ḟ = q̇_i − q̇_j on raw coordinates: the residual of both paths, the
// loop's fast one (terms.hpp, on its slot buffers) and JointSync::terms.
template <typename Joints>
inline void sync_residual(double *df, const double *qi, const double *qj, const double *offset, Joints m) {
  for (int c = 0; c < m; ++c) df[c] = qi[c] - qj[c] - offset[c];
}
template <typename Joints>
inline void sync_rate(double *dfdot, const double *vi, const double *vj, Joints m) {
  for (int c = 0; c < m; ++c) dfdot[c] = vi[c] - vj[c];
}

struct JointSyncParameters : EdgeParameters {
  Vec offset;
};

class JointSync final : public EdgeKind {
 public:
  const char *name() const override { return "joint_sync"; }
  bool has_frames() const override { return false; }
  bool wraps() const override { return true; }
  std::unique_ptr<const EdgeParameters> parse(const double *values, int count, int m, int n_i, int n_j) const override {
    if (m != n_i || m != n_j) throw std::invalid_argument("a joint synchronisation joins robots with m = n_i = n_j joints");
    if (count != m) throw std::invalid_argument("joint_sync parameters: the offset c, m values");
    auto parameters = std::make_unique<JointSyncParameters>();
    parameters->offset = CMapV(values, m);
    return parameters;
  }
  void terms(const EdgeModel &edge, EdgeData &d, const Eigen::Ref<const Vec> &qi, const Eigen::Ref<const Vec> &vi,
             const Eigen::Ref<const Vec> &qj, const Eigen::Ref<const Vec> &vj, bool rates) const override {
    const auto &c = static_cast<const JointSyncParameters &>(*edge.parameters).offset;
    sync_residual(d.df.data(), qi.data(), qj.data(), c.data(), edge.m);
    for (int row : edge.wrap) d.df(row) = wrap_angle(d.df(row));
    if (rates) sync_rate(d.dfdot.data(), vi.data(), vj.data(), edge.m);
  }
};

}  // namespace formation
