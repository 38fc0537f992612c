// Each sample's edge terms (Δf, ḟ, K Δf, the Jacobians: edges/edge.hpp), each robot's sums of
// them, Σ_j J_ijᵀ Δf_ij, its rate and Σ_j J_ijᵀ K_ij Δf_ij, and the leader's error: what every law reads.
#pragma once

#include "configuration.hpp"
#include "edges/joint_sync.hpp"
#include "workspace.hpp"

namespace formation {

// End `side` of edge e evaluated by robot `robot`'s model in thread scratch w (after its kinematics).
inline EdgeEnd edge_end(const TeamModel &m, ThreadScratch &w, int robot, int side) {
  return EdgeEnd{m.robot(robot), w.robot(m, robot), m.base_rotation[robot], m.base_translation[robot], side,
                 m.layout.n[robot], w.fJ, w.fJdot};
}

// Every edge's terms at the state the laws see (view), shared by both ends; `rates`: ḟ and J̇ too.
inline void edge_terms(const TeamModel &m, RunData &r, bool rates) {
  const StateLayout &L = m.layout;
  // the frame ends grouped by robot: one kinematics pass per robot, robots in parallel
  r.threads.for_each(0, static_cast<int>(m.frame_groups.size()), [&](int g, ThreadScratch &w) {
    const auto [begin, end] = m.frame_groups[g];
    const int robot = m.frame_ends[begin].robot;
    m.robot(robot).kinematics(w.robot(m, robot), r.q(robot), r.v(robot));
    for (int at = begin; at < end; ++at) {
      const TeamModel::FrameEnd &fe = m.frame_ends[at];
      const EdgeModel &edge = m.edges[fe.edge];
      edge.kind->end(edge, r.edges[fe.edge], edge_end(m, w, robot, fe.side));
    }
  });
  r.threads.for_each(0, m.E, [&](int t, ThreadScratch &) {  // in slot order
    const TeamModel::EdgeHot &h = m.hot[t];
    if (h.sync) {  // the flat buffers, without touching the edge's structs
      with_joints(h.m, [&](auto N) {
        double *df = r.df_all.data() + h.s, *kdf = r.kdf_all.data() + h.s;
        sync_residual(df, L.q_of(r.view, h.i), L.q_of(r.view, h.j), m.offset_slot.data() + h.s, N);
        if (h.wraps)
          for (int row : m.edges[h.e].wrap) df[row] = wrap_angle(df[row]);
        if (rates) sync_rate(r.dfdot_all.data() + h.s, L.v_of(r.view, h.i), L.v_of(r.view, h.j), N);
        product(kdf, m.gains_slot.data() + h.g, df, N);
      });
      return;
    }
    const EdgeModel &edge = m.edges[h.e];
    EdgeData &d = r.edges[h.e];
    edge.kind->terms(edge, d, r.q(edge.i), r.v(edge.i), r.q(edge.j), r.v(edge.j), rates);
    finish_terms(edge, d, r.v(edge.i), r.v(edge.j), rates);
  });
}

// Every edge from each end's side (neighbour states over the network, imperfections.hpp): its own
// measured state and the neighbour state it received.
inline void side_terms(const TeamModel &m, RunData &r, bool rates) {
  r.threads.for_each(0, m.E, [&](int e, ThreadScratch &w) {
    const EdgeModel &edge = m.edges[e];
    for (int side = 0; side < 2; ++side) {
      EdgeData &t = r.side_edges[2 * e + side];
      const Vec &d = r.delivered[2 * e + side];
      const int other = side == 0 ? edge.j : edge.i, no = m.layout.n[other], nqo = m.layout.nq[other];
      const CMapV dq(d.data(), nqo), dv(d.data() + nqo, no);
      const int own = side == 0 ? edge.i : edge.j;
      const MapV oq = r.q(own), ov = r.v(own);
      const Eigen::Ref<const Vec> qi = side == 0 ? Eigen::Ref<const Vec>(oq) : Eigen::Ref<const Vec>(dq);
      const Eigen::Ref<const Vec> vi = side == 0 ? Eigen::Ref<const Vec>(ov) : Eigen::Ref<const Vec>(dv);
      const Eigen::Ref<const Vec> qj = side == 0 ? Eigen::Ref<const Vec>(dq) : Eigen::Ref<const Vec>(oq);
      const Eigen::Ref<const Vec> vj = side == 0 ? Eigen::Ref<const Vec>(dv) : Eigen::Ref<const Vec>(ov);
      if (edge.kind->has_frames())
        for (int end = 0; end < 2; ++end) {
          const int robot = end == 0 ? edge.i : edge.j;
          m.robot(robot).kinematics(w.robot(m, robot), end == 0 ? qi : qj, end == 0 ? vi : vj);
          edge.kind->end(edge, t, edge_end(m, w, robot, end));
        }
      edge.kind->terms(edge, t, qi, vi, qj, vj, rates);
      finish_terms(edge, t, vi, vj, rates);
    }
  });
}

// Δq_L = q_L − q_Ld(t_k) at what the laws see, continuous joints wrapped: the leader's term of every law.
// On a root, q_L ⊖ q_Ld and D₁ = ∂Δq_L/∂q_L (leader_jacobian) on the group (configuration.hpp).
inline void leader_error(const TeamModel &m, RunData &r, long k) {
  const int nL = m.layout.n[0], nqL = m.layout.nq[0];
  if (m.layout.rooted[0]) {
    const CMapV goal(r.reference_row(r.ref_p, k, nqL), nqL);
    configuration::difference(m.robot(0), goal, r.q(0), m.wrap_joints[0], r.leader_error);
    configuration::difference_jacobian(m.robot(0), goal, r.q(0), r.leader_jacobian);
    return;
  }
  r.leader_error = r.q(0) - CMapV(r.reference_row(r.ref_p, k, nL), nL);
  for (int c : m.wrap_joints[0]) r.leader_error(c) = wrap_angle(r.leader_error(c));
}

// Robot i's sums over its edges (only the feedback one without `rates`). Joint synchronisations
// (J = ±I) read the flat Δf, ḟ, K Δf buffers directly: S ± x, as Eigen's S += (±1) x, the same to the bit.
template <typename Joints>
inline void robot_sums(const TeamModel &m, RunData &r, int i, bool rates, Joints N) {
  const int n = N;
  double *s0 = r.sums.data() + 3 * m.layout.o[i], *s1 = s0 + n, *s2 = s1 + n;
  for (int k = 0; k < N; ++k) s2[k] = 0.0;
  if (rates)
    for (int k = 0; k < N; ++k) s0[k] = s1[k] = 0.0;
  const double *df_base = (m.networked ? r.side_df : r.df_all).data();
  const double *dfdot_base = (m.networked ? r.side_dfdot : r.dfdot_all).data();
  const double *kdf_base = (m.networked ? r.side_kdf : r.kdf_all).data();
  for (int at = m.incidence_at[i]; at < m.incidence_at[i + 1]; ++at) {
    const TeamModel::Incidence &c = m.incidence[at];
    if (c.sync) {
      const int shift = (m.networked ? c.side * m.R_size : 0) + c.s;  // side_terms' per-end copies, or the shared terms
      const double *df = df_base + shift, *dfdot = dfdot_base + shift, *kdf = kdf_base + shift;
      if (c.side == 0) {
        for (int k = 0; k < N; ++k) s2[k] += kdf[k];
        if (rates)
          for (int k = 0; k < N; ++k) {
            s0[k] += df[k];
            s1[k] += dfdot[k];
          }
      } else {
        for (int k = 0; k < N; ++k) s2[k] -= kdf[k];
        if (rates)
          for (int k = 0; k < N; ++k) {
            s0[k] -= df[k];
            s1[k] -= dfdot[k];
          }
      }
      continue;
    }
    const EdgeData &edge = r.terms(m, c.e, c.side);
    auto S0 = r.direction(i), S1 = r.direction_rate(i), S2 = r.feedback(i);
    S2.noalias() += edge.J[c.side].transpose() * edge.kdf;
    if (!rates) continue;
    S0.noalias() += edge.J[c.side].transpose() * edge.df;
    S1.noalias() += edge.Jdot[c.side].transpose() * edge.df;
    S1.noalias() += edge.J[c.side].transpose() * edge.dfdot;
  }
}

}  // namespace formation
