// The edges of the formation graph on the compiled side: what an edge kind is, what is fixed for a
// run of one edge (EdgeModel) and what changes every sample (EdgeData). A kind is one small file
// (joint_sync.hpp, frame_position.hpp, frame_pose.hpp) and one line of registry.hpp.
//
// What the loop does with an edge e = (i, j) of m rows, each sample:
//   1. (kinds with frames) for each end, after its robot's kinematics(q, q̇): kind.end(), which
//      asks the end's Dynamics for the frame terms it needs (frame(): p, ∂p/∂q, their rate in the
//      base frame; frame_pose(): R, p, J^L, J̇^L) and keeps what terms() needs in its scratch;
//   2. kind.terms(): Δf (m), J_ij = ∂f/∂q_i (m × n_i), J_ji = ∂f/∂q_j (m × n_j) and, with `rates`,
//      their time derivatives along (q̇_i, q̇_j);
//   3. the loop itself: ḟ = J_ij q̇_i + J_ji q̇_j (with rates) and K Δf.
// The laws then use Δf, ḟ, K Δf and the Jacobians only (robot_sums, propagation.hpp).
#pragma once

#include "../common.hpp"
#include "../dynamics.hpp"

#include <memory>
#include <vector>

namespace formation {

// What a kind keeps of its parameters (parsed once) and per edge between end() and terms().
struct EdgeParameters {
  virtual ~EdgeParameters() = default;
};
struct EdgeScratch {
  virtual ~EdgeScratch() = default;
};

class EdgeKind;

// What is fixed for a run of one edge.
struct EdgeModel {
  int i = 0, j = 0, m = 0;  // its robots (the loop's order) and rows
  int r = 0;  // the rows' offset in R (the graph's edge order)
  int s = 0;  // the rows' offset in the loop's own Δf, ḟ, K Δf buffers (slot order: TeamModel)
  const EdgeKind *kind = nullptr;
  bool sync = false;  // a joint synchronisation: the loop's fast path (J = ±I, never formed; terms.hpp)
  int frame[2] = {-1, -1};  // each end's frame (Dynamics::add_frame), for kinds with frames
  std::vector<int> wrap;  // rows that are angles of continuous joints (wrapped to (−π, π])
  CMapM K{nullptr, 0, 0};  // the gain (m × m)
  std::unique_ptr<const EdgeParameters> parameters;
};

// What changes every sample (one per edge; with neighbour states over the network, one per end).
struct EdgeData {
  MapV df{nullptr, 0}, dfdot{nullptr, 0}, kdf{nullptr, 0};  // Δf, ḟ, K Δf: segments of the run's buffers
  Mat J[2], Jdot[2];  // ∂f/∂q_i, ∂f/∂q_j and their rates (kinds with frames)
  std::unique_ptr<EdgeScratch> scratch;  // the kind's
};

// One end of an edge as end() sees it: its robot's model, evaluated at the end's state.
struct EdgeEnd {
  const Dynamics &model;
  DynamicsData &data;  // after model.kinematics(data, q, q̇) of this end
  const Eigen::Matrix3d &base_rotation;  // the robot's base placement in the world
  const Eigen::Vector3d &base_translation;
  int side;  // 0: robot i, 1: robot j
  int n;  // the robot's joints
  Mat &fJ, &fJdot;  // 3 × (largest n) scratch of the thread's
};

class EdgeKind {
 public:
  virtual ~EdgeKind() = default;
  // Its name, as formation/compiled.py hands it over (compiled.KERNEL_EDGES).
  virtual const char *name() const = 0;
  // Whether end() is called (a kind on frames); joint_sync has none.
  virtual bool has_frames() const { return true; }
  // Whether its rows may wrap (angles of continuous joints).
  virtual bool wraps() const { return false; }
  // Its parameters (count values, in formation/compiled.py's layout of this kind), checked against
  // the edge's rows m and its robots' joint counts; std::invalid_argument says what is wrong.
  virtual std::unique_ptr<const EdgeParameters> parse(const double *values, int count, int m, int n_i, int n_j) const = 0;
  // What end() leaves for terms(), per edge (null: nothing).
  virtual std::unique_ptr<EdgeScratch> scratch(const EdgeModel &, int n_i, int n_j) const { return nullptr; }
  // End `end.side`'s frame terms (on the thread that evaluates that robot's kinematics).
  virtual void end(const EdgeModel &, EdgeData &, const EdgeEnd &) const {}
  // Δf, J_ij, J_ji and (with `rates`) J̇_ij, J̇_ji, at the ends' states (q_i, q̇_i), (q_j, q̇_j) and
  // from what end() left.
  virtual void terms(const EdgeModel &, EdgeData &, const Eigen::Ref<const Vec> &qi, const Eigen::Ref<const Vec> &vi,
                     const Eigen::Ref<const Vec> &qj, const Eigen::Ref<const Vec> &vj, bool rates) const = 0;
};

// Step 3 above, for every kind but the fast joint-synchronisation path: ḟ and K Δf.
inline void finish_terms(const EdgeModel &edge, EdgeData &d, const Eigen::Ref<const Vec> &vi,
                         const Eigen::Ref<const Vec> &vj, bool rates) {
  if (rates && !edge.sync) {
    d.dfdot.noalias() = d.J[0] * vi;
    d.dfdot.noalias() += d.J[1] * vj;
  }
  d.kdf.noalias() = edge.K * d.df;
}

}  // namespace formation
