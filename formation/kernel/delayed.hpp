// Tracking's sample (eqs. 28-35), and delayed propagation (eq. 46, formation/control/delayed.py):
// when every follower's message is from an earlier sample, the followers' references have no order
// among them, and each goes with the robot's torque, in one pass over its data instead of two.
#pragma once

#include "records.hpp"
#include "tracking.hpp"

namespace formation::tracking {

// Sample k's torques (and, with references_too, the followers' references first), four robots of
// one model per generated call (law_lanes), with this sample's record rows where the records are
// of what the laws saw (no sensors, no network: else Kernel::record recomputes the true residuals).
inline void torques(const TeamModel &m, RunData &r, long k, bool references_too) {
  r.threads.for_each(0, static_cast<int>(m.law_lanes.chunks.size()), [&](int c, ThreadScratch &w) {
    const Chunk &chunk = m.law_lanes.chunks[c];
    if (references_too)
      for (int l = 0; l < chunk.count; ++l)
        if (chunk.robot[l] > 0) reference(m, r, chunk.robot[l], k, w);
    torque_chunk(m, r, chunk, w);
    if (r.records.rows_now)
      for (int l = 0; l < chunk.count; ++l) record_robot(m, r, chunk.robot[l]);
  });
  r.threads.for_each(0, static_cast<int>(m.law_lanes.single.size()), [&](int at, ThreadScratch &w) {
    const int i = m.law_lanes.single[at];
    if (references_too && i > 0) reference(m, r, i, k, w);
    torque(m, r, i, w);
    if (r.records.rows_now) record_robot(m, r, i);
  });
}

inline void control(const TeamModel &m, RunData &r, long k) {
  if (m.networked) side_terms(m, r, true); else edge_terms(m, r, true);
  // This sample's messages go straight into their slot of the ring that later samples read
  // (a copy of all 2 M of them afterwards, on one thread, cost more than their computation at
  // thousands of robots: every line crossed between the cores twice).
  r.msg_now = r.message_ring > 1 ? r.msg_hist.data() + (k % r.message_ring) * 2 * m.layout.M : r.msg.data();
  leader_message(m, r, k);
  reference(m, r, 0, k, r.threads.scratch[0]);
  const bool delayed = m.all_delayed && k > 0;  // every message from an earlier sample (eq. 46)
  if (!delayed) references_in_order(m, r, k);
  Records &rec = r.records;
  rec.rows_now = k % rec.every == 0 && !m.sensing && !m.networked;
  if (rec.rows_now && rec.count >= rec.capacity) throw std::logic_error("recording arrays are full");
  torques(m, r, k, delayed);
}

}  // namespace formation::tracking
