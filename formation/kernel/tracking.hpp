// Tracking with reference propagation down the tree (eqs. 28-35, formation/control/tracking.py):
// the leader's message, each robot's nominal reference and its torque, and instant propagation's
// schedule (each follower after its parent's message of this sample, on the team's threads).
// Delayed propagation (eq. 46) is delayed.hpp.
#pragma once

#include "hold.hpp"
#include "imperfections.hpp"
#include "polarisation.hpp"
#include "propagation.hpp"
#include "terms.hpp"

namespace formation::tracking {

// The leader's message (eq. 28): [q̇_Lp, q̈_Lp] = [q̇_Ld, q̈_Ld] − λ [Δq_L, Δq̇_L].
inline void leader_message(const TeamModel &m, RunData &r, long k) {
  const int nL = m.layout.n[0];
  leader_error(m, r, k);
  if (m.layout.rooted[0]) {  // on a root: [w − λ Δq_L, T q̈_Ld − ad(q̇_L) w − λ D₁ (q̇_L − w)], w = T q̇_Ld (configuration.hpp)
    const Dynamics &robot = m.robot(0);
    const double *goal = r.reference_row(r.ref_p, k, m.layout.nq[0]), *q = r.q(0).data();
    configuration::transport(robot, goal, q, CMapV(r.reference_row(r.ref_v, k, nL), nL), r.leader_seen);
    r.leader_rate_error = r.v(0) - r.leader_seen;
    r.message_velocity(r.msg_now, 0) = r.leader_seen;
    r.message_velocity(r.msg_now, 0).noalias() -= m.lam * r.leader_error;
    configuration::transport(robot, goal, q, CMapV(r.reference_row(r.ref_a, k, nL), nL), r.leader_seen_rate);
    MapV acceleration = r.message_acceleration(r.msg_now, 0);
    configuration::velocity_cross(robot, r.v(0), r.leader_seen, acceleration);
    acceleration = r.leader_seen_rate - acceleration;
    r.leader_seen_rate.noalias() = r.leader_jacobian * r.leader_rate_error;
    acceleration.noalias() -= m.lam * r.leader_seen_rate;
    return;
  }
  r.leader_rate_error = r.v(0) - CMapV(r.reference_row(r.ref_v, k, nL), nL);
  r.message_velocity(r.msg_now, 0) = CMapV(r.reference_row(r.ref_v, k, nL), nL);
  r.message_velocity(r.msg_now, 0).noalias() -= m.lam * r.leader_error;
  r.message_acceleration(r.msg_now, 0) = CMapV(r.reference_row(r.ref_a, k, nL), nL);
  r.message_acceleration(r.msg_now, 0).noalias() -= m.lam * r.leader_rate_error;
}

// Robot i's nominal reference q̇_r, q̈_r into ref_vel, ref_acc (and, for a follower, its message) at
// sample k: eqs. 29, 33 (propagation: 31-32, or 46).
inline void reference(const TeamModel &m, RunData &r, int i, long k, ThreadScratch &w) {
  with_joints(m.layout.n[i], [&](auto N) {  // (one dispatch on n for the whole robot)
    const int n = N, o = m.layout.o[i];
    robot_sums(m, r, i, true, N);
    Posture posture;
    if (i > 0) {
      const Vec &incoming = receive_message(m, r, i, k);
      if (m.parent_hot[i - 1].sync) propagate_sync(m, r, i, incoming, N); else posture = propagate_task(m, r, i, k, incoming, w);
    }
    // [q̇_r, q̈_r] = [q̇_p, q̈_p] − β_i [J_iᵀΔf_i, d/dt J_iᵀΔf_i]  (loops: at a few joints Eigen's
    // dynamic-size expressions cost more than their arithmetic)
    const double beta = m.beta[i];
    const double *__restrict pv = r.msg_now + 2 * o, *__restrict pa = pv + n;
    const double *__restrict d0 = r.sums.data() + 3 * o, *__restrict d1 = d0 + n;
    double *__restrict vel = r.ref_vel.data() + o, *__restrict acc = r.ref_acc.data() + o;
    for (int c = 0; c < N; ++c) {
      vel[c] = pv[c] - beta * d0[c];
      acc[c] = pa[c] - beta * d1[c];
    }
    if (posture.v != nullptr)
      for (int c = 0; c < N; ++c) {
        vel[c] += posture.v[c];
        acc[c] += posture.a[c];
      }
  });
}

// u = H q̈_r + C(q, q̇) q̇_r + G − B s − K J_iᵀΔf_i, s = q̇ − q̇_r (eqs. 30, 35); the first three
// terms by polarisation (Dynamics::polarised: one generated call, or two RNEA). A damping shaped by
// the inertia, B + γ H(q) (formation/control/base.py's damping_laws), goes into the acceleration:
// H q̈_r − γ H s = H (q̈_r − γ s), no product with H of its own.
inline void torque(const TeamModel &m, RunData &r, int i, ThreadScratch &w) {
  const int n = m.layout.n[i], o = m.layout.o[i];
  const CMapV vel(r.ref_vel.data() + o, n);
  auto s = w.tmp.head(n);
  {
    const double *vi = m.layout.v_of(r.view, i);
    for (int c = 0; c < n; ++c) s[c] = vi[c] - vel[c];
  }
  const double gamma = m.inertia_damping[i];
  if (gamma > 0.0) w.acc.head(n) = CMapV(r.ref_acc.data() + o, n) - gamma * s;  // (polarised scales it in place)
  const CMapV acc(gamma > 0.0 ? w.acc.data() : r.ref_acc.data() + o, n);
  m.robot(i).polarised(w.robot(m, i), r.q(i), r.v(i), vel, acc, s, w.tau.head(n), w.tmp2.head(n), w.acc.head(n),
                       w.zero.head(n));
  with_joints(n, [&](auto N) { finish_torque(m, r, i, w.tau.data(), s.data(), N); });
}

// torque() for the four robots of chunk c: one formation_rnea_polarised_4 call.
inline void torque_chunk(const TeamModel &m, RunData &r, const Chunk &c, ThreadScratch &w) {
  const StateLayout &L = m.layout;
  with_joints(L.n[c.robot[0]], [&](auto N) {  // (arms only: nq = n)
    const int n = N;
    double *Q = w.lane.data(), *V = Q + 4 * n, *W = V + 4 * n, *A = W + 4 * n, *out = A + 4 * n;
    for (int l = 0; l < 4; ++l) {
      const int o = L.o[c.robot[l]];
      const double *vq = L.q_of(r.view, c.robot[l]), *vv = L.v_of(r.view, c.robot[l]);
      for (int k = 0; k < N; ++k) {
        Q[4 * k + l] = vq[k];
        V[4 * k + l] = vv[k];
        W[4 * k + l] = r.ref_vel[o + k];
        A[4 * k + l] = r.ref_acc[o + k];
      }
      const double gamma = m.inertia_damping[c.robot[l]];  // B + γ H(q): as torque()
      if (gamma > 0.0)
        for (int k = 0; k < N; ++k) A[4 * k + l] -= gamma * (V[4 * k + l] - W[4 * k + l]);
    }
    m.robot(c.robot[0]).polarised4(Q, V, W, A, out);
    double *tau = w.tau.data(), *s = w.tmp.data();
    for (int l = 0; l < c.count; ++l) {
      const int i = c.robot[l], o = L.o[i];
      const double *vv = L.v_of(r.view, i);
      for (int k = 0; k < N; ++k) {
        tau[k] = out[4 * k + l];
        s[k] = vv[k] - r.ref_vel[o + k];
      }
      finish_torque(m, r, i, tau, s, N);
    }
  });
}

// Instant propagation's references on the team's threads: thread t takes the t-th of `threads`
// consecutive runs of the followers, of about equal cost (a task-space follower's counted 8 times:
// its propagation costs about that many joint-synchronised ones'). In the loop's depth-first order
// (compiled.py) a run is whole subtrees but for the robots on the paths to its first ones, so few
// parents are in another run. Each thread computes first those of its followers that a later run's
// robots hang from (and their ancestors in its run), then the rest, each after its parent: a later
// run waits for those few only.
inline void plan_references(const TeamModel &m, RunData &r) {
  const int N = m.layout.N, threads = r.threads.count;
  r.its_refs.clear();
  r.ref_at.assign(1, 0);
  r.ref_thread.assign(N, 0);
  r.ready.reset();
  if (!m.tracking || threads < 2 || N < 2) return;
  std::vector<double> cost(N, 0.0);
  double total = 0.0;
  for (int i = 1; i < N; ++i) total += cost[i] = (m.parent_hot[i - 1].sync ? 1.0 : 8.0) * m.layout.n[i];
  double before = 0.0;
  for (int i = 1; i < N; ++i) {  // the run whose share of the cost holds the follower's middle
    r.ref_thread[i] = std::min(threads - 1, static_cast<int>((before + 0.5 * cost[i]) * threads / total));
    before += cost[i];
  }
  std::vector<char> early(N, 0);  // a parent of a later run's robot, or an ancestor of one in its run
  for (int i = N - 1; i >= 1; --i) {  // (children after their parents: each early[i] is final here)
    const int p = static_cast<int>(m.parent[i - 1]);
    if (p > 0 && (r.ref_thread[p] != r.ref_thread[i] || early[i])) early[p] = 1;
  }
  for (int t = 0; t < threads; ++t) {
    for (int pass = 1; pass >= 0; --pass)
      for (int i = 1; i < N; ++i)
        if (r.ref_thread[i] == t && early[i] == pass) r.its_refs.push_back(i);
    r.ref_at.push_back(static_cast<int>(r.its_refs.size()));
  }
  r.ready = std::make_unique<std::atomic<long>[]>(N);
  for (int i = 0; i < N; ++i) r.ready[i].store(0, std::memory_order_relaxed);
  r.reference_phase = 0;
}

// Eqs. 30-35 for every follower on the team, with this sample's messages (instant propagation):
// each thread its run (plan_references), each robot after its parent's message; a parent in
// another thread's run is waited for (ready). A team short of threads computes them all on
// thread 0, parents first (a run nobody takes would keep its children's threads waiting).
inline void references_on_threads(const TeamModel &m, RunData &r, long k) {
  const long phase = ++r.reference_phase;
  r.ready[0].store(phase, std::memory_order_release);  // the leader's message: computed before, on this thread
  auto share = [&](int t, int T) {
    ThreadScratch &w = r.threads.scratch[t];
    if (T != r.threads.count) {
      if (t == 0)
        for (int i = 1; i < m.layout.N; ++i) reference(m, r, i, k, w);
      return;
    }
    for (int at = r.ref_at[t]; at < r.ref_at[t + 1]; ++at) {
      const int i = r.its_refs[at], p = static_cast<int>(m.parent[i - 1]);
      if (r.ref_thread[p] != t) {  // (the leader's is thread 0's)
        unsigned spins = 0;
        while (r.ready[p].load(std::memory_order_acquire) != phase) spin_team::wait_a_little(spins);
      }
      reference(m, r, i, k, w);
      r.ready[i].store(phase, std::memory_order_release);
    }
  };
  r.threads.team.run(share);
}

// The followers' references with this sample's messages, parents first: in robot order, or each
// thread its run of them.
inline void references_in_order(const TeamModel &m, RunData &r, long k) {
  if (r.threads.count > 1 && r.threads.team.active()) references_on_threads(m, r, k);
  else for (int i = 1; i < m.layout.N; ++i) reference(m, r, i, k, r.threads.scratch[0]);  // (parents first)
}

}  // namespace formation::tracking
