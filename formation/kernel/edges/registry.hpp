// The edge kinds the loop computes, by the names formation/compiled.py hands over
// (compiled.KERNEL_EDGES). A new kind: its file beside these, and one line below.
//
// What a kind provides (edge.hpp's EdgeKind), e.g. distance.hpp, |p_i − p_j| = d between two frames:
//   name()    "distance";
//   parse()   checks m = 1 and its parameters (here d: one value), keeps them;
//   scratch() what end() leaves for terms(): each end's world origin p, W = R_b ∂p/∂q (3 × n) and Ẇ;
//   end()     asks the end's Dynamics for the terms it needs (frame(): p, ∂p/∂q, their rate in the
//             base frame) and applies the base placement;
//   terms()   Δf = ρ − d with δ = p_i − p_j, ρ = |δ|, u = δ/ρ; J_ij = uᵀ W_i, J_ji = −uᵀ W_j; with
//             rates, δ̇ = W_i q̇_i − W_j q̇_j, u̇ = (δ̇ − u uᵀ δ̇)/ρ, J̇_ij = u̇ᵀ W_i + uᵀ Ẇ_i, J̇_ji = −(u̇ᵀ W_j + uᵀ Ẇ_j).
// The loop forms ḟ and K Δf itself, and the laws use only Δf, ḟ, K Δf and the Jacobians.
#pragma once

#include "distance.hpp"
#include "frame_pose.hpp"
#include "frame_position.hpp"
#include "joint_sync.hpp"
#include "root_sync.hpp"

namespace formation {

inline const EdgeKind &edge_kind(const std::string &name) {
  static const JointSync joint_sync;
  static const FramePosition frame_position;
  static const FramePose frame_pose;
  static const Distance distance;
  static const RootSync root_sync;
  static const EdgeKind *const kinds[] = {&joint_sync, &frame_position, &frame_pose, &distance, &root_sync};
  std::string valid;
  for (const EdgeKind *kind : kinds) {
    if (name == kind->name()) return *kind;
    valid += std::string(valid.empty() ? "'" : ", '") + kind->name() + "'";
  }
  throw std::invalid_argument("edge kind '" + name + "': the loop computes " + valid);
}

}  // namespace formation
