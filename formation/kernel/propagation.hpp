// A follower's message from its parent's (eq. 32, bracketed as eq. 46), over a joint-synchronisation
// or a task-space parent edge, and the null-space posture task of redundant followers.
#pragma once

#include "configuration.hpp"
#include "pseudo_inverse.hpp"
#include "workspace.hpp"

namespace formation {

// A follower's posture terms N z and d/dt (N z) (n each, in its scratch), or none (null).
struct Posture {
  const double *v = nullptr, *a = nullptr;
};

// Follower i's first report of a Jacobian below the singularity threshold (Python warns as the
// per-robot path does: take_singularities).
template <typename S>
inline void check_singularity(const TeamModel &m, RunData &r, int i, long k, S &w, bool wide) {
  if (r.warned[i]) return;
  double sigma = 0.0;
  if (!singular(w, wide, m.singularity_threshold, sigma)) return;
  r.warned[i] = 1;
#ifdef _OPENMP
#pragma omp critical(formation_singular)
#endif
  r.singular.emplace_back(i, k, sigma);
}

// Follower i's message over a task-space parent edge, in w: a Scratch, SmallScratch or Rows3Scratch.
// (Every entry is written before it is read, so whose scratch it is changes no result.)
template <typename S>
inline Posture propagate_task_in(const TeamModel &m, RunData &r, int i, long k, const Vec &incoming, S &w) {
  const int f = i - 1, l = static_cast<int>(m.parent[f]);
  const int own = m.parent_hot[f].own, other = 1 - own;
  const int n = m.layout.n[i], nl = m.layout.n[l];
  const double eps = m.epsilon[i];
  const int e = static_cast<int>(m.parent_edge[f]), rows = m.edges[e].m;
  const EdgeData &edge = r.terms(m, e, own);
  auto out_v = r.message_velocity(r.msg_now, i), out_a = r.message_acceleration(r.msg_now, i);
  const auto src_v = incoming.head(nl), src_a = incoming.tail(nl);
  w.J = edge.J[own];  // (copies: a few dozen doubles, into the scratch's own type)
  w.Jd = edge.Jdot[own];
  w.Jl = edge.J[other];
  w.Jld = edge.Jdot[other];
  w.df = edge.df;
  w.dfdot = edge.dfdot;
  // J⁺ and its rate enter only multiplied by vectors, so they are applied, never formed:
  // J⁺ (J_l w), d/dt J⁺ (J_l w), ... (matrix-vector products of m × n, where forming the n × n_l
  // projector and the n × n null-space matrix and their rates took most of the arithmetic).
  const bool wide = rows <= n;
  damped_gram(w, wide, m.mu, m.singularity_threshold, m.singularity_damping);
  w.w = src_v;
  w.w.noalias() += eps * (w.Jl.transpose() * w.df);
  w.wdot = src_a;
  w.wdot.noalias() += eps * (w.Jld.transpose() * w.df);
  w.wdot.noalias() += eps * (w.Jl.transpose() * w.dfdot);
  // q̇_ip = −J⁺ J_l w, q̈_ip = −(d/dt J⁺) J_l w − J⁺ (J̇_l w + J_l ẇ)
  w.y.noalias() = w.Jl * w.w;
  w.yd.noalias() = w.Jld * w.w;
  w.yd.noalias() += w.Jl * w.wdot;
  apply_pinv(w, w.y, w.p1, wide);
  out_v = -w.p1;
  apply_pinv_rate(w, w.y, w.p1, wide);
  apply_pinv(w, w.yd, w.p2, wide);
  out_a = -w.p1 - w.p2;
  check_singularity(m, r, i, k, w, wide);
  if (m.posture_gain > 0.0 && n > rows) {  // q̇_ir += N z, N = I − J⁺J, z = −k_n (q − q_posture)
    if (m.layout.rooted[i]) {  // q ⊖ q_posture, and no posture for the root: it goes where the formation takes it
      w.z.resize(n);
      configuration::difference(m.robot(i), m.posture.segment(m.layout.oq[i], m.layout.nq[i]), r.q(i), m.wrap_joints[i], w.z);
      w.z.head(m.robot(i).root_nv()).setZero();
    } else {
      w.z = r.q(i) - m.posture.segment(m.layout.oq[i], n);
      for (int c : m.wrap_joints[i]) w.z(c) = wrap_angle(w.z(c));
    }
    w.z *= -m.posture_gain;
    w.zdot = -m.posture_gain * r.v(i);
    if (m.layout.rooted[i]) w.zdot.head(m.robot(i).root_nv()).setZero();
    // N z = z − J⁺ (J z); d/dt (N z) = ż − (d/dt J⁺)(J z) − J⁺ (J̇ z + J ż)
    w.y.noalias() = w.J * w.z;
    w.yd.noalias() = w.Jd * w.z;
    w.yd.noalias() += w.J * w.zdot;
    apply_pinv(w, w.y, w.p1, wide);
    w.posture_v = w.z - w.p1;
    apply_pinv_rate(w, w.y, w.p1, wide);
    apply_pinv(w, w.yd, w.p2, wide);
    w.posture_a = w.zdot - w.p1 - w.p2;
    return {w.posture_v.data(), w.posture_a.data()};
  }
  return {};
}

// ... in the thread's own scratch where the sizes are at most 7 (sized anew only when they change),
// else the follower's. (One scratch per follower at thousands of arms made the loop wait on memory.)
inline Posture propagate_task(const TeamModel &m, RunData &r, int i, long k, const Vec &incoming, ThreadScratch &ws) {
  const int n = m.layout.n[i], nl = m.layout.n[m.parent[i - 1]];
  switch (m.scratch_kind[i]) {
    case ROWS3_SCRATCH:
      ws.rows3.fit(3, n, nl);
      return propagate_task_in(m, r, i, k, incoming, ws.rows3);
    case SMALL_SCRATCH:
      ws.small.fit(m.edges[m.parent_edge[i - 1]].m, n, nl);
      return propagate_task_in(m, r, i, k, incoming, ws.small);
    default: return propagate_task_in(m, r, i, k, incoming, r.scratch[m.scratch_at[i]]);
  }
}

// Follower i's message over a joint-synchronisation parent edge (n = n_l), from the slot buffers as
// robot_sums: J_il = σ I, J_li = −σ I, so q̇_ip = (q̇_lp − σ ε Δf) / (1 + μ²).
template <typename Joints>
inline void propagate_sync(const TeamModel &m, RunData &r, int i, const Vec &incoming, Joints N) {
  const TeamModel::ParentHot &ph = m.parent_hot[i - 1];
  const double sigma = ph.own == 0 ? 1.0 : -1.0, scale = 1.0 / (1.0 + m.mu * m.mu), se = sigma * m.epsilon[i];
  const int shift = (m.networked ? ph.own * m.R_size : 0) + ph.s;
  const double *__restrict df = (m.networked ? r.side_df : r.df_all).data() + shift;
  const double *__restrict dfdot = (m.networked ? r.side_dfdot : r.dfdot_all).data() + shift;
  const double *__restrict src_v = incoming.data(), *__restrict src_a = src_v + int(N);
  double *__restrict out_v = r.msg_now + 2 * m.layout.o[i], *__restrict out_a = out_v + int(N);
  for (int c = 0; c < N; ++c) {
    out_v[c] = (src_v[c] - se * df[c]) * scale;
    out_a[c] = (src_a[c] - se * dfdot[c]) * scale;
  }
}

}  // namespace formation
