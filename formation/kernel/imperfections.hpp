// The imperfect world between the robots and their laws (formation/imperfections/): the sensors
// (what a law sees of its own state) and the network (the neighbour states and parent messages it
// receives). The plants' model error is the TeamModel's plants and friction (integrator.hpp).
#pragma once

#include "configuration.hpp"
#include "workspace.hpp"

#include <algorithm>

namespace formation {

// The sensors (sensing.py): Y = [Q(q + n_q); q̇ + n_v] at sample k, which the laws then see (view);
// without sensing they see X itself.
// A robot with a root: its noise n_q is a tangent vector, Y's q = Q(q ⊕ n_q) (a root's coordinates
// are never quantised: their resolution is 0).
inline void measure(const TeamModel &m, RunData &r, long k) {
  if (!m.sensing) {
    r.view = r.X;
    return;
  }
  const StateLayout &L = m.layout;
  const int M = L.M, Mq = L.Mq;
  const double *nq = r.noise_q + k * M, *nv = r.noise_v + k * M;
  if (!L.any_root()) {
    for (int c = 0; c < M; ++c) {
      double y = r.X[c] + nq[c];
      const double d = m.q_resolution[c];
      if (d > 0.0) y = std::nearbyint(y / d) * d;  // round half to even, as NumPy's round
      r.Y[c] = y;
      r.Y[M + c] = r.X[M + c] + nv[c];
    }
  } else {
    for (int i = 0; i < L.N; ++i) {
      double *y = L.q_of(r.Y.data(), i);
      const double *x = L.q_of(r.X, i);
      if (L.rooted[i]) {
        configuration::integrate(m.robot(i), CMapV(x, L.nq[i]), CMapV(nq + L.o[i], L.n[i]), MapV(y, L.nq[i]));
      } else {
        for (int c = 0; c < L.n[i]; ++c) y[c] = x[c] + nq[L.o[i] + c];
      }
      for (int c = 0; c < L.nq[i]; ++c) {
        const double d = m.q_resolution[L.oq[i] + c];
        if (d > 0.0) y[c] = std::nearbyint(y[c] / d) * d;
      }
    }
    for (int c = 0; c < M; ++c) r.Y[Mq + c] = r.X[Mq + c] + nv[c];
  }
  r.view = r.Y.data();
}

// The state messages of sample k (network.py's Delivery): the robot at edge e's end `side`
// receives the other end's measured state of k − d_e (the first before that), or keeps the
// last one received when this one is lost.
inline void deliver_states(const TeamModel &m, RunData &r, long k) {
  const StateLayout &L = m.layout;
  const int size = L.state_size();
  r.state_hist.segment((k % r.state_ring) * size, size) = CMapV(r.view, size);
  for (int e = 0; e < m.E; ++e)
    for (int side = 0; side < 2; ++side) {
      if (k != 0 && r.state_lost != nullptr && r.state_lost[(k * m.E + e) * 2 + side] != 0) continue;
      const int other = side == 0 ? m.edges[e].j : m.edges[e].i, n = L.n[other], nq = L.nq[other];
      const long src = std::max(k - static_cast<long>(m.state_delay[e]), 0L);
      const double *from = r.state_hist.data() + (src % r.state_ring) * size;
      Vec &d = r.delivered[2 * e + side];
      d.head(nq) = CMapV(L.q_of(from, other), nq);
      d.tail(n) = CMapV(L.v_of(from, other), n);
    }
}

// The parent's message follower i uses at sample k: sent d_e samples ago (the first one
// before that), or the last one received if this one is lost (network.py's Delivery).
inline const Vec &receive_message(const TeamModel &m, RunData &r, int i, long k) {
  const int e = static_cast<int>(m.parent_edge[i - 1]), l = static_cast<int>(m.parent[i - 1]);
  const int nl = m.layout.n[l];
  if (k == 0 || r.message_lost == nullptr || r.message_lost[k * m.E + e] == 0) {
    const long src = std::max(k - static_cast<long>(m.message_delay[e]), 0L);
    const double *from = src == k ? r.msg_now : r.msg_hist.data() + (src % r.message_ring) * 2 * m.layout.M;
    const double *message = from + 2 * m.layout.o[l];
    double *to = r.received[i].data();
    with_joints(nl, [&](auto N) {
      for (int c = 0; c < 2 * N; ++c) to[c] = message[c];
    });
  }
  return r.received[i];
}

}  // namespace formation
