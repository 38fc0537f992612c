// The compiled sample loop of one formation (formation/compiled.py builds and runs it): a team
// (TeamModel, from TeamOptions) and one run of it (RunData, from RunOptions at start), stepped
// sample by sample: the plant integrated with the torques held (integrator.hpp), the sensors and
// the network (imperfections.hpp), the law (regulation.hpp; tracking.hpp, delayed.hpp), the
// hold (hold.hpp) and the recording (records.hpp). Each law follows formation/control/*.py line
// for line; tests hold the two engines equal.
#pragma once

#include "delayed.hpp"
#include "integrator.hpp"
#include "reduction.hpp"
#include "regulation.hpp"

#include <algorithm>
#include <memory>
#include <tuple>
#include <utility>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace formation {

// A float64 (or int64: `integers`) C-contiguous writeable array of `size` values, written in place.
template <typename T>
inline T *writable(const py::array &a, Eigen::Index size, const char *name) {
  if (!a || !py::isinstance<py::array_t<T>>(a) || !(a.flags() & py::array::c_style) || !a.writeable())
    throw std::invalid_argument(std::string(name) + ": expected a writeable C-contiguous array of " +
                                (std::is_same_v<T, double> ? "float64" : "int64"));
  if (a.size() != size)
    throw std::invalid_argument(std::string(name) + ": expected " + std::to_string(size) + " values, got " +
                                std::to_string(a.size()));
  py::array array = a;  // (the same array: its data are written in place)
  return static_cast<T *>(array.mutable_data());
}

class Kernel {
 public:
  enum Status { OK = 0, BAD_TORQUE = 1, BAD_STATE = 2 };

  explicit Kernel(const TeamOptions &options)
      : model_(std::make_shared<const TeamModel>(options)), run_(std::make_unique<RunData>(*model_)) {}

  // A kernel of the same team for another run: the model shared (it is only read), a run of its own.
  std::unique_ptr<Kernel> sibling() const { return std::unique_ptr<Kernel>(new Kernel(model_)); }

  // A new run from sample 0: its arrays, draws and threads (RunOptions), every message and record reset.
  void start(const RunOptions &o) {
    const TeamModel &m = *model_;
    RunData &r = *run_;
    const StateLayout &L = m.layout;
    const int N = L.N, M = L.M, E = m.E;
    r.X = nullptr;  // (not started until every check below has passed)
    const Eigen::Index state = L.state_size();
    double *X = writable<double>(o.X, state, L.any_root() ? "X (Mq + M)" : "X (2 M)");
    double *U = writable<double>(o.U, M, "U (M)");
    double *R = writable<double>(o.R, m.R_size, "R (Σ m_e)");
    const long held = reference_rows(o.ref_p, o.ref_v, o.ref_a);
    if (o.rows < 0 || (o.rows > 0 && held > o.rows))
      throw std::invalid_argument("rows: 0 (the reference's) or the run's samples + 1, at least the reference's rows");
    const long S = o.rows > 0 ? static_cast<long>(o.rows) : held;  // samples + 1
    if (o.record_every < 1) throw std::invalid_argument("record_every: at least 1");
    Records rec;
    rec.capacity = static_cast<long>(o.rec_k.size());
    rec.every = o.record_every;
    rec.k = writable<std::int64_t>(o.rec_k, rec.capacity, "rec_k (capacity,)");
    rec.X = writable<double>(o.rec_X, size_product(rec.capacity, state, "rec_X"), "rec_X (capacity · (Mq + M))");
    rec.U = writable<double>(o.rec_U, size_product(rec.capacity, M, "rec_U"), "rec_U (capacity · M)");
    rec.R = writable<double>(o.rec_R, size_product(rec.capacity, m.R_size, "rec_R"), "rec_R (capacity · Σ m_e)");
    rec.V = m.tracking ? nullptr : writable<double>(o.rec_V, rec.capacity, "rec_V (capacity,)");
    // the network's and the sensors' draws of this run (empty: none)
    if (o.message_lost.size() != 0 && o.message_lost.size() != size_product(S, E, "message_lost"))
      throw std::invalid_argument("message_lost: (samples + 1, E) or empty");
    if (o.state_lost.size() != 0 && o.state_lost.size() != size_product(S, 2 * Eigen::Index(E), "state_lost"))
      throw std::invalid_argument("state_lost: (samples + 1, E, 2) or empty");
    const double *noise_q = nullptr, *noise_v = nullptr;
    if (m.sensing) {
      noise_q = data_of(o.noise_q, size_product(S, M, "noise_q"), "noise_q (samples + 1, M)");
      noise_v = data_of(o.noise_v, size_product(S, M, "noise_v"), "noise_v (samples + 1, M)");
      rec.Y = writable<double>(o.rec_Y, size_product(rec.capacity, state, "rec_Y"), "rec_Y (capacity · (Mq + M))");
    }
    if (o.threads < 1) throw std::invalid_argument("threads: at least 1");
#ifndef _OPENMP
    if (o.threads > 1) throw std::invalid_argument("threads: this build of formation._native has no OpenMP; only 1");
#endif
    // The rings keep the samples a delay reaches back to: a delay past the run reaches sample 0,
    // as one of the run's length does, so no ring is longer than the run.
    const auto ring = [S](const std::vector<std::int64_t> &delays) {
      std::int64_t largest = 0;
      for (std::int64_t d : delays) largest = std::max(largest, std::min<std::int64_t>(d, S - 1));
      return static_cast<long>(largest) + 1;
    };
    const long message_ring = m.tracking ? ring(m.message_delay) : 1, state_ring = m.networked ? ring(m.state_delay) : 1;
    zeros(r.msg_hist, size_product(message_ring, 2 * Eigen::Index(M), "the message ring"));
    if (m.networked) zeros(r.state_hist, size_product(state_ring, state, "the state ring"));
    const bool reducing = o.final_window >= 0.0;
    if (reducing && !(o.control_period > 0.0 && std::isfinite(o.final_window)))
      throw std::invalid_argument("final_window: a finite number of seconds, with control_period > 0");
    if (reducing && rec.capacity < 1) throw std::invalid_argument("a reduced run needs one row of recording");
    std::vector<ThreadScratch> scratch;
    for (int t = 0; t < o.threads; ++t) scratch.emplace_back(m);
    // -- every check passed and every allocation made: the run is this one --
    r.threads.scratch = std::move(scratch);
    r.threads.count = o.threads;
    r.threads.team.set_pinning(o.pin_threads);
    tracking::plan_references(m, r);
    r.message_ring = message_ring;
    r.state_ring = state_ring;
    r.X = X, r.U = U, r.R = R;
    r.view = X;
    r.ref_p = o.ref_p.data(), r.ref_v = o.ref_v.data(), r.ref_a = o.ref_a.data();
    r.ref_first = 0, r.ref_end = held;
    r.rows = S;
    r.records = rec;
    r.message_lost = o.message_lost.size() ? o.message_lost.data() : nullptr;
    r.state_lost = o.state_lost.size() ? o.state_lost.data() : nullptr;
    r.noise_q = noise_q, r.noise_v = noise_v;
    r.faults.clear();
    r.msg.setZero();
    r.warned.assign(N, 0);
    r.singular.clear();
    for (Vec &v : r.received) v.setZero();
    for (Vec &v : r.delivered) v.setZero();
    reducing_ = reducing;
    if (reducing) reduction_.reset(o.final_window, o.control_period, E, (S - 1) / rec.every + 1, rec.every);
    kept_ = o;  // (the arrays stay alive while the kernel uses them)
  }

  // Samples k_begin .. k_end-1: integrate into each sample (the first one only if
  // integrate_first), then compute and hold its torques and record it. Returns
  // (status, k): k is the last sample computed, or the one where the run diverged.
  // The GIL is released (other Python threads run meanwhile) and taken back every
  // 1024 samples to look for Ctrl-C, which raises KeyboardInterrupt with `count` samples kept.
  std::pair<int, long> run(long k_begin, long k_end, bool integrate_first) {
    RunData &r = *run_;
    check_range(k_begin, k_end);
    py::gil_scoped_release release;
    struct Fence {
      const TeamModel &m;
      RunData &r;
      ~Fence() {
        fence_records();
        publish_residuals(m, r);
      }
    } fence{*model_, r};
    // In blocks that end after each sample k with k % 1024 = 1023, where Python's signals are
    // looked at; on more than one thread each block is one OpenMP region (threads.hpp).
    for (long k = k_begin; k < k_end;) {
      const long stop = std::min(k_end, (k | 1023) + 1);
      const bool integrate_at_k = k > k_begin || integrate_first;
      std::pair<int, long> status;
      if (r.threads.count > 1) r.threads.team.serve(r.threads.count, [&] { status = samples(k, stop, integrate_at_k); });
      else status = samples(k, stop, integrate_at_k);
      if (status.first != OK) return status;
      if (((stop - 1) & 1023) == 1023) {
        py::gil_scoped_acquire acquire;
        if (PyErr_CheckSignals() != 0) throw py::error_already_set();
      }
      k = stop;
    }
    return {OK, k_end - 1};
  }

  // The reference's rows for samples first .. first + K - 1 from now on (arrays as RunOptions' ref_*
  // with K rows): a run that is reduced as it goes (formation/compiled.py) holds one part of its
  // reference at a time, so that its memory does not grow with its duration.
  void hold_reference(const Array &p, const Array &v, const Array &a, long first) {
    RunData &r = *run_;
    if (r.X == nullptr) throw std::logic_error("Kernel.hold_reference before Kernel.start");
    const long held = reference_rows(p, v, a);
    if (first < 0 || first + held > r.rows)
      throw std::invalid_argument("hold_reference: samples " + std::to_string(first) + " .. " +
                                  std::to_string(first + held - 1) + " are not all in the run's 0 .. " +
                                  std::to_string(r.rows - 1));
    kept_.ref_p = p, kept_.ref_v = v, kept_.ref_a = a;  // (alive while the kernel reads them)
    r.ref_p = p.data(), r.ref_v = v.data(), r.ref_a = a.data();
    r.ref_first = first, r.ref_end = first + held;
  }

  // The recording emptied: the next kept sample is written to row 0 again (the rows read before are
  // Python's to keep; a run reduced as it goes reuses one block of rows).
  void clear_records() { run_->records.count = 0; }

  // Rows of the recording (a reduced run: 1 once a sample is kept, the last one, in row 0).
  long count() const { return reducing_ ? std::min<long>(reduction_.samples, 1) : run_->records.count; }

  // A reduced run's errors so far: samples, stop_time, and for the leader error, the leader's velocity
  // error and each edge (graph order) the largest |x| over the final window and at the last sample; V's.
  py::dict errors() const {
    if (!reducing_) throw std::logic_error("Kernel.errors: the run was not started with a final_window");
    const Reduction &e = reduction_;
    py::dict out;
    out["samples"] = e.samples;
    out["stop_time"] = e.samples ? e.last_time : 0.0;
    out["leader"] = py::make_tuple(e.window_max(1), e.last(1), e.window_max(2));
    std::vector<double> window(e.E), last(e.E);
    for (int c = 0; c < e.E; ++c) window[c] = e.window_max(3 + c), last[c] = e.last(3 + c);
    out["edges_window"] = window;
    out["edges_last"] = last;
    if (e.has_v) out["lyapunov"] = py::make_tuple(e.v_first, e.v_last, e.has_increase ? py::object(py::float_(e.v_increase)) : py::none());
    else out["lyapunov"] = py::none();
    return out;
  }
  int threads() const { return run_->threads.count; }

  // run_side_by_side: the kernels' samples k_begin .. k_end - 1, sample by sample together where every
  // kernel is of one team on one thread; (status, k) of each, as run(). Signals are looked at as run()
  // looks at them (KeyboardInterrupt: every run keeps the samples it computed).
  static std::vector<std::pair<int, long>> side_by_side(const std::vector<Kernel *> &kernels, long k_begin, long k_end,
                                                        bool integrate_first) {
    std::vector<std::pair<int, long>> out(kernels.size(), {OK, k_end - 1});
    bool together = !kernels.empty();
    for (std::size_t a = 0; a < kernels.size(); ++a) {
      if (kernels[a] == nullptr) throw std::invalid_argument("kernels: expected Kernel objects, got None");
      for (std::size_t b = 0; b < a; ++b)
        if (kernels[b] == kernels[a]) throw std::invalid_argument("kernels: the same run twice");
      kernels[a]->check_range(k_begin, k_end);
      together = together && kernels[a]->model_ == kernels[0]->model_ && kernels[a]->run_->threads.count == 1;
    }
    if (!together) {
      for (std::size_t a = 0; a < kernels.size(); ++a) out[a] = kernels[a]->run(k_begin, k_end, integrate_first);
      return out;
    }
    const TeamModel &m = *kernels[0]->model_;
    std::vector<std::size_t> live(kernels.size());
    std::vector<RunData *> runs;  // the live runs' data, in live's order (made again when a run stops)
    for (std::size_t a = 0; a < live.size(); ++a) live[a] = a, runs.push_back(kernels[a]->run_.get());
    py::gil_scoped_release release;
    struct Fence {
      const std::vector<Kernel *> &kernels;
      ~Fence() {
        fence_records();
        for (Kernel *kernel : kernels) publish_residuals(*kernel->model_, *kernel->run_);
      }
    } fence{kernels};
    for (long k = k_begin; k < k_end && !live.empty();) {
      const long stop = std::min(k_end, (k | 1023) + 1);
      for (; k < stop && !live.empty(); ++k) {
        const bool stepped = k > k_begin || integrate_first;
        if (stepped) integrate_side_by_side(m, runs);
        std::size_t kept = 0;
        for (std::size_t a : live) {
          Kernel &kernel = *kernels[a];
          int status = stepped && kernel.run_->faults.state.load(std::memory_order_relaxed) ? BAD_STATE : OK;
          if (status == OK) status = kernel.after_step(k);
          if (status != OK) out[a] = {status, k}; else live[kept++] = a;
        }
        if (kept < live.size()) {
          live.resize(kept);
          runs.clear();
          for (std::size_t a : live) runs.push_back(kernels[a]->run_.get());
        }
      }
      if (!live.empty() && ((stop - 1) & 1023) == 1023) {
        py::gil_scoped_acquire acquire;
        if (PyErr_CheckSignals() != 0) throw py::error_already_set();
      }
    }
    return out;
  }
  // (chunks, robots alone) of the plant's step, for tests and benchmarks.
  std::pair<int, int> plant_lane_plan() const {
    return {static_cast<int>(model_->plant_lanes.chunks.size()), static_cast<int>(model_->plant_lanes.single.size())};
  }

  // (robot, sample, σ_min) for each follower whose parent-edge Jacobian first fell below the
  // singularity threshold since the last call (Python warns as the per-robot path does).
  std::vector<std::tuple<int, long, double>> take_singularities() {
    std::vector<std::tuple<int, long, double>> out;
    out.swap(run_->singular);
    // by sample, then robot: the order of the single-threaded loop, whatever the threads did
    std::sort(out.begin(), out.end(), [](const auto &a, const auto &b) {
      return std::make_pair(std::get<1>(a), std::get<0>(a)) < std::make_pair(std::get<1>(b), std::get<0>(b));
    });
    return out;
  }

  // Per robot (the loop's order), what is wrong with its state now (StateFault) and whether its
  // torques held now are not finite: after a run stopped on BAD_STATE or BAD_TORQUE, Python names
  // the first robot in the reference path's order from these (the loop's own checks, faults.hpp).
  std::vector<int> state_faults() const {
    const TeamModel &m = *model_;
    const RunData &r = *run_;
    std::vector<int> out(m.layout.N, STATE_FINE);
    if (r.X == nullptr) return out;
    for (int i = 0; i < m.layout.N; ++i)
      out[i] = m.layout.rooted[i]
          ? state_fault(m.layout.q_of(r.X, i), m.layout.nq[i], m.layout.v_of(r.X, i), m.layout.n[i],
                        m.continuous.data() + m.layout.oq[i], m.state_limit)
          : state_fault(m.layout.q_of(r.X, i), m.layout.v_of(r.X, i), m.continuous.data() + m.layout.oq[i],
                        m.state_limit, m.layout.n[i]);
    return out;
  }
  std::vector<int> torque_faults() const {
    const TeamModel &m = *model_;
    std::vector<int> out(m.layout.N, 0);
    if (run_->U == nullptr) return out;
    for (int i = 0; i < m.layout.N; ++i) out[i] = !torque_fine(m.layout.at(run_->U, i), m.layout.n[i]);
    return out;
  }

 private:
  // The rows of a reference (p: K × nq_L, v and a: K × n_L), checked.
  long reference_rows(const Array &p, const Array &v, const Array &a) const {
    const int nL = model_->layout.n[0], nqL = model_->layout.nq[0];
    if (v.size() % nL != 0 || v.size() < nL || a.size() != v.size() || p.size() != v.size() / nL * nqL)
      throw std::invalid_argument("references: (K, nq_L), (K, n_L) and (K, n_L), K at least 1");
    return static_cast<long>(v.size() / nL);
  }

  // A started run, and samples k_begin .. k_end - 1 within the reference it holds.
  void check_range(long k_begin, long k_end) const {
    const RunData &r = *run_;
    if (r.X == nullptr) throw std::logic_error("Kernel.run before Kernel.start");
    if (k_begin < r.ref_first || k_end > r.ref_end || k_begin >= k_end)
      throw std::invalid_argument("run: bad sample range (samples " + std::to_string(k_begin) + " .. " +
                                  std::to_string(k_end - 1) + ", the reference held: " + std::to_string(r.ref_first) +
                                  " .. " + std::to_string(r.ref_end - 1) + ")");
  }

  // Samples k_begin .. k_end-1 of run (integrating into the first only if integrate_first).
  std::pair<int, long> samples(long k_begin, long k_end, bool integrate_first) {
    const TeamModel &m = *model_;
    RunData &r = *run_;
    for (long k = k_begin; k < k_end; ++k) {
      if (k > k_begin || integrate_first) {
        integrate(m, r);
        if (r.faults.state.load(std::memory_order_relaxed)) return {BAD_STATE, k};
      }
      const int status = after_step(k);
      if (status != OK) return {status, k};
    }
    return {OK, k_end - 1};
  }

  // Sample k once the plant is there: the sensors, the network, the law and its torques held (OK, or
  // BAD_TORQUE), the recording.
  int after_step(long k) {
    const TeamModel &m = *model_;
    RunData &r = *run_;
    measure(m, r, k);
    if (m.networked) deliver_states(m, r, k);
    if (m.tracking) tracking::control(m, r, k); else regulation::control(m, r, k);
    if (r.faults.torque.load(std::memory_order_relaxed)) return BAD_TORQUE;
    if (k % r.records.every == 0) {
      if (r.records.rows_now) finish_record(k); else record(k);  // (tracking wrote the rows with the torques)
    }
    return OK;
  }

  // The record of sample k: the rows of every robot and edge (record_robot), then finish_record.
  void record(long k) {
    const TeamModel &m = *model_;
    RunData &r = *run_;
    if (r.records.count >= r.records.capacity) throw std::logic_error("recording arrays are full");
    if (m.sensing || m.networked) {  // the records are of the true state: its residuals, its V
      r.view = r.X;
      edge_terms(m, r, false);
      if (!m.tracking) leader_error(m, r, k);
    }
    r.threads.for_each(0, m.layout.N, [&](int i, ThreadScratch &) { record_robot(m, r, i); });  // (each robot's columns are its own)
    finish_record(k);
  }
  // Row count's sample index (and V for regulation); the row is then kept.
  void finish_record(long k) {
    RunData &r = *run_;
    if (!model_->tracking) r.records.V[r.records.count] = regulation::lyapunov(*model_, r);
    if (reducing_) {  // reduced, and row 0 written again at the next kept sample
      reduce_sample(*model_, r, reduction_, k);
      if (!model_->tracking) reduction_.lyapunov(r.records.V[0]);
      r.records.k[0] = k;
      return;
    }
    keep_row(r, k);
  }

  explicit Kernel(std::shared_ptr<const TeamModel> model) : model_(std::move(model)), run_(std::make_unique<RunData>(*model_)) {}

  std::shared_ptr<const TeamModel> model_;
  std::unique_ptr<RunData> run_;
  RunOptions kept_;
  Reduction reduction_;
  bool reducing_ = false;
};

// Samples k_begin .. k_end - 1 of each of several runs (kernels of one team, Kernel::sibling), in one
// call: a study's points that differ in their starts only run so block after block. On one thread
// each, they go sample by sample together, the plant's step of all of them packed into lanes across
// the runs (integrate_side_by_side: a 5-arm team's fifth arm no longer fills a call of four lanes
// alone); otherwise one after the other. Each run's numbers are those of the run alone (a lane's
// arithmetic is its own; none reads another run). (status, k) of each, as Kernel::run; a run that
// has stopped is left out by the caller.
inline std::vector<std::pair<int, long>> run_side_by_side(const std::vector<Kernel *> &kernels, long k_begin, long k_end,
                                                          bool integrate_first) {
  return Kernel::side_by_side(kernels, k_begin, k_end, integrate_first);
}

}  // namespace formation
