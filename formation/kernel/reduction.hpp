// A run reduced to its summary's errors as it goes, with no recording (formation/run_errors.py, in
// the loop): at each kept sample, the largest |x| of the leader error q_L − q_Ld, of the leader's
// velocity error q̇_L − q̇_Ld and of each edge's residual Δf_e (a NaN makes it inf), kept for the
// samples a final window can hold; the last sample's; and for regulation V's first, last and
// largest one-sample increase. The same operations on the same numbers as the Python reduction of
// the recorded run, so the same results bit for bit (tests/test_run_reduced.py). A fixed-base leader
// without continuous joints only (Python reduces the others' recordings).
#pragma once

#include "workspace.hpp"

#include <cmath>
#include <limits>
#include <vector>

namespace formation {

struct Reduction {
  double window = 0.0, period = 0.0;  // the final window (s), the control period Δt (s)
  int E = 0;
  long capacity = 0;  // rows of the ring: the most kept samples a final window holds
  std::vector<double> ring;  // capacity rows of [t, leader, leader rate, E edges]
  long next = 0, size = 0;
  long samples = 0;
  double last_time = 0.0;
  bool has_v = false, has_increase = false;
  double v_first = 0.0, v_last = 0.0, v_increase = 0.0;

  int width() const { return 3 + E; }
  void reset(double final_window, double control_period, int edges, long kept_rows, long every) {
    window = final_window, period = control_period, E = edges;
    const double spacing = control_period * static_cast<double>(every);
    const double held = std::ceil(final_window / spacing) + 2.0;  // (+2: the window's two ends)
    capacity = held < static_cast<double>(kept_rows) ? static_cast<long>(held) : kept_rows;
    if (capacity < 1) capacity = 1;
    ring.assign(static_cast<std::size_t>(capacity) * width(), 0.0);
    next = size = samples = 0;
    last_time = 0.0;
    has_v = has_increase = false;
  }
  double *row() { return ring.data() + next * width(); }
  void push() {
    next = (next + 1) % capacity;
    if (size < capacity) ++size;
    ++samples;
  }
  void lyapunov(double v) {
    if (!has_v) {
      v_first = v_last = v;
      has_v = true;
      return;
    }
    const double increase = v - v_last;
    if (!has_increase) v_increase = increase, has_increase = true;
    else if (std::isnan(v_increase) || std::isnan(increase)) v_increase = std::numeric_limits<double>::quiet_NaN();
    else if (increase > v_increase) v_increase = increase;
    v_last = v;
  }
  // Over the kept samples at or after the last time minus the window (NumPy's searchsorted, left):
  // column c's largest value; the last sample's, for `last`.
  double window_max(int c) const {
    if (size == 0) return 0.0;
    const double from = last_time - window;
    double out = 0.0;
    bool any = false;
    for (long s = 0; s < size; ++s) {
      const double *r = ring.data() + ((next - 1 - s + capacity) % capacity) * width();
      if (!(r[0] >= from)) continue;
      out = any ? std::max(out, r[c]) : r[c];
      any = true;
    }
    return out;
  }
  double last(int c) const { return size ? ring[((next - 1 + capacity) % capacity) * width() + c] : 0.0; }
};

// max |a − b| over n entries; inf if one is NaN (NumPy's max propagates it; run_errors.py then says inf).
inline double largest_gap(const double *a, const double *b, int n) {
  double out = 0.0;
  for (int c = 0; c < n; ++c) {
    const double x = std::abs(a[c] - b[c]);
    if (std::isnan(x)) return std::numeric_limits<double>::infinity();
    if (x > out) out = x;
  }
  return out;
}
inline double largest_abs(const double *a, int n) {
  double out = 0.0;
  for (int c = 0; c < n; ++c) {
    const double x = std::abs(a[c]);
    if (std::isnan(x)) return std::numeric_limits<double>::infinity();
    if (x > out) out = x;
  }
  return out;
}

// Kept sample k of the true state X and its residuals (df_all: what the recording would hold).
inline void reduce_sample(const TeamModel &m, RunData &r, Reduction &out, long k) {
  const StateLayout &L = m.layout;
  const int nL = L.n[0];
  double *row = out.row();
  for (int c = 0; c < out.width(); ++c) row[c] = 0.0;  // (an edge of no rows: 0, as NumPy's over no entries)
  row[0] = static_cast<double>(k) * out.period;  // t_k = k Δt, as Python's times
  row[1] = largest_gap(L.q_of(r.X, 0), r.reference_row(r.ref_p, k, nL), nL);
  row[2] = largest_gap(L.v_of(r.X, 0), r.reference_row(r.ref_v, k, nL), nL);
  for (const TeamModel::EdgeHot &h : m.hot) row[3 + h.e] = largest_abs(r.df_all.data() + h.s, h.m);
  out.last_time = row[0];
  out.push();
}

}  // namespace formation
