// A robot's configuration space in the loop (formation/configuration_space.py's ConfigurationSpace):
// q ⊕ v (pinocchio::integrate), q₁ ⊖ q₀ (pinocchio::difference), ∂(q₁ ⊖ q₀)/∂q₁ (pinocchio::dDifference)
// on the robot's own model, and what a leader on a root needs to follow a reference on the group:
// the transport Ad(q⁻¹ q_d) of a body velocity and the motion cross product ad(v) w on the root's
// rows. Only robots with a planar or free-flyer root come here: an arm's q moves by + (integrator.hpp).
// Continuous joints are revolute ones in the loop's model (dynamics.hpp): their differences are
// wrapped to (−π, π] here, as Pinocchio's (cos θ, sin θ) joints give them on the reference path.
// A planar root's block is se2.hpp's (Pinocchio's SE(2) cancels at small angles), as on the
// reference path (formation/configuration_space.py); a root is joint 1, its block first. Behind a
// planar root the joints are revolute or prismatic in the loop's model (nq = nv for them), whose
// ⊕, ⊖ and ∂⊖ are +, − and the identity: written out, without Pinocchio's walk over the joints
// (these run several times per RK4 step).
#pragma once

#include "common.hpp"
#include "dynamics.hpp"
#include "se2.hpp"

#include <pinocchio/algorithm/joint-configuration.hpp>

#include <vector>

namespace formation::configuration {

// q ⊕ v into out (nq), out may not alias q.
inline void integrate(const Dynamics &robot, const Eigen::Ref<const Vec> &q, const Eigen::Ref<const Vec> &v,
                      Eigen::Ref<Vec> out) {
  if (robot.root() == PLANAR) {
    se2::integrate(q.data(), v.data(), out.data());
    const auto t = q.size() - 4;
    out.tail(t) = q.tail(t) + v.tail(t);
    return;
  }
  pin::integrate(robot.model(), q, v, out);
}

// q_to ⊖ q_from into out (nv): continuous joints (`wrap`, velocity rows) the short way.
inline void difference(const Dynamics &robot, const Eigen::Ref<const Vec> &q_from, const Eigen::Ref<const Vec> &q_to,
                       const std::vector<int> &wrap, Eigen::Ref<Vec> out) {
  if (robot.root() == PLANAR) {
    se2::difference(q_from.data(), q_to.data(), out.data());
    const auto t = q_to.size() - 4;
    out.tail(t) = q_to.tail(t) - q_from.tail(t);
  } else {
    pin::difference(robot.model(), q_from, q_to, out);
  }
  for (int c : wrap) out[c] = wrap_angle(out[c]);
}

// D₁ = ∂(q_to ⊖ q_from)/∂q_to (nv × nv) into J: Jlog on the root, the identity on the joints.
inline void difference_jacobian(const Dynamics &robot, const Eigen::Ref<const Vec> &q_from,
                                const Eigen::Ref<const Vec> &q_to, Eigen::Ref<Mat> J) {
  J.setZero();
  if (robot.root() == PLANAR) {
    se2::log_jacobian(q_from.data(), q_to.data(), J);
    const auto t = J.rows() - 3;
    J.bottomRightCorner(t, t).setIdentity();
    return;
  }
  pin::dDifference(robot.model(), q_from, q_to, J, pin::ARG1);
}

// The root's placement in the base frame from its coordinates (ConfigurationSpace.root_placement).
inline pin::SE3 root_placement(const Dynamics &robot, const double *q) {
  if (robot.root() == FREE_FLYER) {
    const Eigen::Quaterniond rotation(q[6], q[3], q[4], q[5]);  // (q_x, q_y, q_z, q_w) in q
    return pin::SE3(rotation.toRotationMatrix(), Eigen::Vector3d(q[0], q[1], q[2]));
  }
  Eigen::Matrix3d rotation;
  rotation << q[2], -q[3], 0.0, q[3], q[2], 0.0, 0.0, 0.0, 1.0;
  return pin::SE3(rotation, Eigen::Vector3d(q[0], q[1], 0.0));
}

// The rows of a body twist [v; ω] the root's velocity spans (RootJoint.twist_rows).
inline int twist_row(const Dynamics &robot, int c) {
  static constexpr int planar[3] = {0, 1, 5};
  return robot.root() == PLANAR ? planar[c] : c;
}

// T w into out (nv): the body velocity w at q_from seen at q_to, Ad(X(q_to)⁻¹ X(q_from)) on the
// root's rows, w itself on the joints' (ConfigurationSpace.transport). out may not alias w.
inline void transport(const Dynamics &robot, const double *q_from, const double *q_to, const Eigen::Ref<const Vec> &w,
                      Eigen::Ref<Vec> out) {
  const int r = robot.root_nv();
  pin::Motion::Vector6 twist = pin::Motion::Vector6::Zero();
  for (int c = 0; c < r; ++c) twist[twist_row(robot, c)] = w[c];
  const pin::SE3 relative = root_placement(robot, q_to).actInv(root_placement(robot, q_from));
  const pin::Motion::Vector6 seen = relative.toActionMatrix() * twist;
  for (int c = 0; c < r; ++c) out[c] = seen[twist_row(robot, c)];
  out.tail(out.size() - r) = w.tail(w.size() - r);
}

// ad(v) w on the root's rows, 0 on the joints' (ConfigurationSpace.velocity_cross), into out (nv).
inline void velocity_cross(const Dynamics &robot, const Eigen::Ref<const Vec> &v, const Eigen::Ref<const Vec> &w,
                           Eigen::Ref<Vec> out) {
  const int r = robot.root_nv();
  pin::Motion::Vector6 a = pin::Motion::Vector6::Zero(), b = pin::Motion::Vector6::Zero();
  for (int c = 0; c < r; ++c) {
    a[twist_row(robot, c)] = v[c];
    b[twist_row(robot, c)] = w[c];
  }
  const pin::Motion cross = pin::Motion(a).cross(pin::Motion(b));
  out.setZero();
  for (int c = 0; c < r; ++c) out[c] = cross.toVector()[twist_row(robot, c)];
}

}  // namespace formation::configuration
