// What the laws end each robot's torque with: the effort limits (if asked) and the torque check,
// on the thread that computed it (not one pass over all of U after each sample). Python then names
// the robot from the held torques, as the other paths do.
#pragma once

#include "faults.hpp"
#include "workspace.hpp"

namespace formation {

inline void hold_robot(const TeamModel &m, RunData &r, int i) {
  const int n = m.layout.n[i];
  double *u = m.layout.at(r.U, i);
  if (m.saturate) saturate(u, m.layout.at(m.effort_limit.data(), i), n);
  if (!torque_fine(u, n)) r.faults.torque.store(true, std::memory_order_relaxed);
}

// Robot i's torque u_i = τ − B_i s − Σ_j J_ijᵀ K_ij Δf_ij from its dynamics term τ and s (its
// sliding vector: q̇ for regulation, q̇ − q̇_r for tracking), held.
template <typename Joints>
inline void finish_torque(const TeamModel &m, RunData &r, int i, const double *tau, const double *s, Joints N) {
  double *u = m.layout.at(r.U, i);
  subtract_product(u, tau, m.damping_all.data() + m.damping_at[i], s, N);  // τ − B s
  const double *fb = r.sums.data() + 3 * m.layout.o[i] + 2 * int(N);
  for (int c = 0; c < N; ++c) u[c] -= fb[c];
  hold_robot(m, r, i);
}

}  // namespace formation
