// The divergence checks: a robot's state after its integration (finite, and within the state
// limit: every |q̇| and every |q| but the lifted angles of continuous joints) and its torques
// (finite). The loop checks each robot on the thread that computed it and raises one flag;
// after a fault, Kernel.state_faults / torque_faults say which robots, with the same checks, and
// Python names the first in the reference path's order.
#pragma once

#include "common.hpp"

#include <atomic>

namespace formation {

enum StateFault : int { STATE_FINE = 0, NON_FINITE = 1, BEYOND_LIMIT = 2 };

// Robot i's state q, q̇ (N coordinates each): finite, and within the limit (limit < 0: none): every
// |q̇| and every |q| but the lifted angles of continuous joints. (x − x is 0 exactly when x is finite;
// NaN and ±∞ fail |q̇| ≤ limit, so the finite limit checks q̇'s finiteness itself.)
template <typename Joints>
inline bool state_fine(const double *q, const double *v, const std::int64_t *continuous, double limit, Joints N) {
  bool ok = true;
  if (limit < 0.0) {
    for (int c = 0; c < N; ++c) ok &= (q[c] - q[c] == 0.0) & (v[c] - v[c] == 0.0);
  } else {
    for (int c = 0; c < N; ++c)
      ok &= (q[c] - q[c] == 0.0) & (std::abs(v[c]) <= limit) & (continuous[c] != 0 || std::abs(q[c]) <= limit);
  }
  return ok;
}
// ... and a robot with a root: nq coordinates of q (its root's too), nv of q̇.
inline bool state_fine(const double *q, int nq, const double *v, int nv, const std::int64_t *continuous, double limit) {
  bool ok = true;
  for (int c = 0; c < nq; ++c) ok &= (q[c] - q[c] == 0.0) & (limit < 0.0 || continuous[c] != 0 || std::abs(q[c]) <= limit);
  for (int c = 0; c < nv; ++c) ok &= (v[c] - v[c] == 0.0) & (limit < 0.0 || std::abs(v[c]) <= limit);
  return ok;
}
// ... and if not, what is wrong with it.
template <typename Joints>
inline StateFault state_fault(const double *q, const double *v, const std::int64_t *continuous, double limit, Joints N) {
  if (state_fine(q, v, continuous, limit, N)) return STATE_FINE;
  return state_fine(q, v, continuous, -1.0, N) ? BEYOND_LIMIT : NON_FINITE;
}
inline StateFault state_fault(const double *q, int nq, const double *v, int nv, const std::int64_t *continuous, double limit) {
  if (state_fine(q, nq, v, nv, continuous, limit)) return STATE_FINE;
  return state_fine(q, nq, v, nv, continuous, -1.0) ? BEYOND_LIMIT : NON_FINITE;
}

// Robot i's torques u (n): finite.
inline bool torque_fine(const double *u, int n) { return Eigen::Map<const Vec>(u, n).allFinite(); }

// u within ±limit (comparisons keep NaN, as NumPy's minimum/maximum, so torque_fine catches it).
inline void saturate(double *u, const double *limit, int n) {
  for (int c = 0; c < n; ++c) {
    const double lim = limit[c];
    if (u[c] > lim) u[c] = lim; else if (u[c] < -lim) u[c] = -lim;
  }
}

// Set by any thread when a robot's state or its torques are at fault; read after the phase by
// thread 0 (the phase's end orders it). Written only then: one flag per robot, scanned on thread 0
// every sample, had its lines cross between the cores each sample. A cache line of their own.
struct alignas(64) Faults {
  std::atomic<bool> state{false}, torque{false};
  void clear() {
    state.store(false);
    torque.store(false);
  }
};

}  // namespace formation
