// The recording: one row per kept sample of X (Mq + M), U (M), R (Σ m_e), Y (Mq + M, with sensing) and,
// for regulation, V; sample-major rows, as the state itself, written into the memory of
// record_pool.hpp. Python hands out each robot's columns as views. (Robot-major blocks wrote a few
// doubles into a different cache line per robot, array and sample: at thousands of robots a fifth
// of the loop went to those scattered partial-line stores.)
#pragma once

#include "workspace.hpp"

#include <cstring>
#if defined(__x86_64__)
#include <immintrin.h>  // _mm_stream_si64, _mm_sfence (the records' non-temporal stores)
#endif

namespace formation {

// Robot i's entries of record row `count`, and those of its edges as the later robot (each edge once).
inline void record_robot(const TeamModel &m, RunData &r, int i) {
  const StateLayout &L = m.layout;
  const int M = L.M, S = L.state_size();
  Records &rec = r.records;
  double *to_x = rec.X + rec.count * S, *to_u = rec.U + rec.count * M, *to_r = rec.R + rec.count * m.R_size;
  // Non-temporal stores (x86-64): the recording is written once per run and read only by Python
  // afterwards, so its lines go to memory without being read into the cache first (each ordinary
  // store to a fresh line waited for that read). Unrolled: a few doubles each.
  const auto copy = [](const double *from, double *to, auto N) {
#if defined(__x86_64__)
    for (int c = 0; c < N; ++c) {
      long long bits;
      std::memcpy(&bits, from + c, sizeof bits);
      _mm_stream_si64(reinterpret_cast<long long *>(to + c), bits);
    }
#else
    for (int c = 0; c < N; ++c) to[c] = from[c];
#endif
  };
  const int oq = L.oq[i], nq = L.nq[i], v = L.Mq + L.o[i];
  with_joints(L.n[i], [&](auto N) {
    const int o = L.o[i];
    if (L.rooted[i]) copy(r.X + oq, to_x + oq, nq); else copy(r.X + oq, to_x + oq, N);
    copy(r.X + v, to_x + v, N);
    copy(r.U + o, to_u + o, N);
    if (m.sensing) {
      double *to_y = rec.Y + rec.count * S;
      if (L.rooted[i]) copy(r.Y.data() + oq, to_y + oq, nq); else copy(r.Y.data() + oq, to_y + oq, N);
      copy(r.Y.data() + v, to_y + v, N);
    }
  });
  for (int t = m.later_at[i]; t < m.later_at[i + 1]; ++t) {
    const TeamModel::EdgeHot &h = m.hot[t];  // (the compact headers, not the edges' structs)
    with_joints(h.m, [&](auto N) { copy(r.df_all.data() + h.s, to_r + h.r, N); });  // (Δf: the residual)
  }
}

// Row `count`'s sample index; the row is then kept.
inline void keep_row(RunData &r, long k) {
  r.records.k[r.records.count] = k;
  ++r.records.count;
}

// The records' non-temporal stores made visible before Python reads them, on every way out of
// run(): this thread drains its write-combining buffers. (On more than one thread the records are
// written only inside the team's regions, and every thread of a team fences its own stores before
// its region ends: spin_team::Team::serve.)
inline void fence_records() {
#if defined(__x86_64__)
  _mm_sfence();
#endif
}

// R (graph order) from the edges' Δf (slot order), on every way out of run(). The loop itself works
// in slot order only: R's graph order put edges of both threads into most of its cache lines,
// written by both every sample.
inline void publish_residuals(const TeamModel &m, RunData &r) {
  for (const TeamModel::EdgeHot &h : m.hot)
    for (int c = 0; c < h.m; ++c) r.R[h.r + c] = r.df_all[h.s + c];
}

}  // namespace formation
