// Frame position offset, f = S (p_i − p_j) − d in the world frame (formation.constraints.
// FramePositionOffset): S the constrained axes. Parameters: the axes (m values, 0 = x, 1 = y,
// 2 = z), then d (m values, m); 1 to 3 rows.
#pragma once

#include "edge.hpp"

namespace formation {

struct FramePositionParameters : EdgeParameters {
  std::vector<int> axes;
  Vec offset;
};
struct FramePositionScratch : EdgeScratch {
  Eigen::Vector3d world[2];  // both frames' origins in the world
};

class FramePosition final : public EdgeKind {
 public:
  const char *name() const override { return "frame_position"; }
  std::unique_ptr<const EdgeParameters> parse(const double *values, int count, int m, int, int) const override {
    if (m < 1 || m > 3) throw std::invalid_argument("rows: 1 to 3 (frame position)");
    if (count != 2 * m) throw std::invalid_argument("frame_position parameters: the axes, then d: 2 m values");
    auto parameters = std::make_unique<FramePositionParameters>();
    for (int row = 0; row < m; ++row) {
      const double axis = values[row];
      if (axis != 0.0 && axis != 1.0 && axis != 2.0) throw std::invalid_argument("frame_position axes: 0, 1, 2");
      parameters->axes.push_back(static_cast<int>(axis));
    }
    parameters->offset = CMapV(values + m, m);
    return parameters;
  }
  std::unique_ptr<EdgeScratch> scratch(const EdgeModel &, int, int) const override {
    return std::make_unique<FramePositionScratch>();
  }
  // J rows: ±(R_b row a) ∂p/∂q, + at end i, − at end j
  void end(const EdgeModel &edge, EdgeData &d, const EdgeEnd &e) const override {
    const auto &axes = static_cast<const FramePositionParameters &>(*edge.parameters).axes;
    Eigen::Vector3d p;
    auto Jp = e.fJ.leftCols(e.n), Jpdot = e.fJdot.leftCols(e.n);  // (no reallocation per robot)
    e.model.frame(e.data, edge.frame[e.side], p, Jp, Jpdot);
    static_cast<FramePositionScratch &>(*d.scratch).world[e.side] = e.base_rotation * p + e.base_translation;
    const double sign = e.side == 0 ? 1.0 : -1.0;
    for (int row = 0; row < edge.m; ++row) {
      const int axis = axes[row];
      d.J[e.side].row(row).noalias() = sign * (e.base_rotation.row(axis) * Jp);
      d.Jdot[e.side].row(row).noalias() = sign * (e.base_rotation.row(axis) * Jpdot);
    }
  }
  void terms(const EdgeModel &edge, EdgeData &d, const Eigen::Ref<const Vec> &, const Eigen::Ref<const Vec> &,
             const Eigen::Ref<const Vec> &, const Eigen::Ref<const Vec> &, bool) const override {
    const auto &parameters = static_cast<const FramePositionParameters &>(*edge.parameters);
    const auto &world = static_cast<const FramePositionScratch &>(*d.scratch).world;
    for (int row = 0; row < edge.m; ++row) {
      const int axis = parameters.axes[row];
      d.df(row) = world[0](axis) - world[1](axis) - parameters.offset(row);
    }
  }
};

}  // namespace formation
