// Regulation (eq. 11, formation/control/regulation.py): u_i = G_i − B_i(q) q̇_i − Σ_j J_ijᵀ K_ij Δf_ij,
// B_i(q) = B_i + γ_i H_i(q)
// (− A_L Δq_L at the leader), and its Lyapunov function V (eq. 13), recorded with each kept row.
#pragma once

#include "hold.hpp"
#include "terms.hpp"

namespace formation::regulation {

inline void control(const TeamModel &m, RunData &r, long k) {
  if (m.networked) side_terms(m, r, false); else edge_terms(m, r, false);
  leader_error(m, r, k);
  r.threads.for_each(0, m.layout.N, [&](int i, ThreadScratch &w) {
    const int n = m.layout.n[i];
    with_joints(n, [&](auto N) { robot_sums(m, r, i, false, N); });
    const double gamma = m.inertia_damping[i];
    if (gamma > 0.0) {  // B + γ H(q): RNEA(q, 0, −γ q̇) = G − γ H q̇
      w.acc.head(n) = -gamma * r.v(i);
      w.tau.head(n) = m.robot(i).rnea(w.robot(m, i), r.q(i), w.zero.head(n), w.acc.head(n));
    } else {
      w.tau.head(n) = m.robot(i).rnea(w.robot(m, i), r.q(i), w.zero.head(n), w.zero.head(n));  // G(q)
    }
    subtract_product(m.layout.at(r.U, i), w.tau.data(), m.damping_all.data() + m.damping_at[i], r.v(i).data(), n);  // G − B q̇
    r.u(i) -= r.feedback(i);
    if (i == 0 && m.layout.rooted[0]) {  // on a root: the gradient of ½ Δqᵀ A_L Δq in tangent coordinates, D₁ᵀ A_L Δq_L
      w.tmp.head(n).noalias() = m.stiffness * r.leader_error;
      r.u(0).noalias() -= r.leader_jacobian.transpose() * w.tmp.head(n);
    } else if (i == 0) {
      r.u(0).noalias() -= m.stiffness * r.leader_error;  // the leader's A_L Δq_L
    }
    hold_robot(m, r, i);
  });
}

// V = ½ Δq_Lᵀ A_L Δq_L + ½ Σ q̇ᵀ H q̇ + ½ Σ Δfᵀ K Δf (each edge once), at what the laws see and the
// shared edge terms (records.hpp's row).
inline double lyapunov(const TeamModel &m, RunData &r) {
  double value = 0.5 * r.leader_error.dot(m.stiffness * r.leader_error);
  r.threads.for_each(0, m.layout.N, [&](int i, ThreadScratch &w) {
    const int n = m.layout.n[i];
    const Dynamics &robot = m.robot(i);
    DynamicsData &data = w.robot(m, i);
    w.tmp.head(n) = robot.rnea(data, r.q(i), w.zero.head(n), w.zero.head(n));
    w.tau.head(n) = robot.rnea(data, r.q(i), w.zero.head(n), r.v(i)) - w.tmp.head(n);  // H q̇
    r.kinetic[i] = 0.5 * r.v(i).dot(w.tau.head(n));
  });
  // (the edges' terms on the threads too, in slot order as edge_terms computed them: each edge on
  // the thread that wrote its terms)
  r.threads.for_each(0, m.E, [&](int t, ThreadScratch &) {
    const EdgeData &edge = r.edges[m.hot[t].e];
    r.edge_energy[t] = 0.5 * edge.df.dot(edge.kdf);
  });
  for (int i = 0; i < m.layout.N; ++i) value += r.kinetic[i];  // in robot order, then edge order, whatever the threads
  for (int e = 0; e < m.E; ++e) value += r.edge_energy[m.slot_of_edge[e]];
  return value;
}

}  // namespace formation::regulation
