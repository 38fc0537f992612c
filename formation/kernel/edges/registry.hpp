// The edge kinds the loop computes, by the names formation/compiled.py hands over
// (compiled.KERNEL_EDGES). A new kind: its file beside these, and one line below.
#pragma once

#include "frame_pose.hpp"
#include "frame_position.hpp"
#include "joint_sync.hpp"

namespace formation {

inline const EdgeKind &edge_kind(const std::string &name) {
  static const JointSync joint_sync;
  static const FramePosition frame_position;
  static const FramePose frame_pose;
  static const EdgeKind *const kinds[] = {&joint_sync, &frame_position, &frame_pose};
  std::string valid;
  for (const EdgeKind *kind : kinds) {
    if (name == kind->name()) return *kind;
    valid += std::string(valid.empty() ? "'" : ", '") + kind->name() + "'";
  }
  throw std::invalid_argument("edge kind '" + name + "': the loop computes " + valid);
}

}  // namespace formation
