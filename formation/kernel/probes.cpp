// formation._probes: what the benchmarks and the threads' tests measure beside the loop, kept out
// of the product module (formation._native). Its Dynamics are _native's (pybind11 shares bound
// types between modules): import formation._native first.

#include "dynamics.hpp"
#include "threads.hpp"

#include <pybind11/stl.h>

#include <chrono>
#include <cmath>
#include <stdexcept>
#include <string>
#include <vector>

#ifdef _OPENMP
#include <omp.h>
#endif

namespace py = pybind11;
using namespace formation;

namespace {

// The floor of the compiled loop, for benchmarks/: ``steps`` times, for every robot,
// ``rnea_calls`` RNEA and ``aba_calls`` ABA calls at the given states and nothing else.
// Returns seconds (steady clock).
double dynamics_floor(const std::vector<std::shared_ptr<Dynamics>> &robots, const Array &q, const Array &v,
                      const Array &tau, long steps, int rnea_calls, int aba_calls) {
  const int N = static_cast<int>(robots.size());
  if (N == 0) return 0.0;
  for (const auto &robot : robots)
    if (!robot) throw std::invalid_argument("dynamics_floor: None is not a model");
  const int n = robots[0]->nv();
  const double *Q = data_of(q, N * n, "q (N, n)"), *V = data_of(v, N * n, "v (N, n)");
  const double *T = data_of(tau, N * n, "tau (N, n)");
  std::vector<DynamicsData> data;  // one per distinct model, as each of the loop's threads keeps them
  std::vector<int> data_of_robot;
  for (int i = 0; i < N; ++i) {
    int at = -1;
    for (int j = 0; j < i && at < 0; ++j)
      if (robots[j] == robots[i]) at = data_of_robot[j];
    if (at < 0) {
      at = static_cast<int>(data.size());
      data.push_back(robots[i]->make_data());
    }
    data_of_robot.push_back(at);
  }
  double sink = 0.0;
  const auto start = std::chrono::steady_clock::now();
  for (long k = 0; k < steps; ++k)
    for (int i = 0; i < N; ++i) {
      const CMapV qi(Q + i * n, n), vi(V + i * n, n), ti(T + i * n, n);
      DynamicsData &d = data[data_of_robot[i]];
      for (int c = 0; c < rnea_calls; ++c) sink += robots[i]->rnea(d, qi, vi, ti)[0];
      for (int c = 0; c < aba_calls; ++c) sink += robots[i]->aba(d, qi, vi, ti)[0];
    }
  const std::chrono::duration<double> elapsed = std::chrono::steady_clock::now() - start;
  if (sink == 0.123456789) py::print("");  // keeps the calls from being optimised away
  return elapsed.count();
}

// What the cores give a data-parallel loop, for benchmarks/bench_threads.py: `regions`
// times, a[i] = 0.999 a[i] + b[i] over `doubles` entries split statically over `threads` threads
// (one OpenMP parallel region each), or with `compute` a chain of 64 multiply-adds per entry
// instead (no memory traffic). Returns seconds (steady clock). Against threads = 1 it is the
// speed-up the machine itself allows work of this shape, measured beside the loop's.
double threads_probe(long doubles, long regions, int threads, bool compute) {
  if (doubles < 1 || regions < 1 || threads < 1) throw std::invalid_argument("threads_probe: doubles, regions, threads >= 1");
  std::vector<double> a(doubles, 1.0), b(doubles, 0.5);
  const auto start = std::chrono::steady_clock::now();
  for (long r = 0; r < regions; ++r) {
#ifdef _OPENMP
#pragma omp parallel for schedule(static) num_threads(threads)
#endif
    for (long i = 0; i < doubles; ++i) {
      if (compute) {
        double x = a[i];
        for (int c = 0; c < 64; ++c) x = x * 0.999 + b[i];
        a[i] = x;
      } else {
        a[i] = 0.999 * a[i] + b[i];
      }
    }
  }
  const std::chrono::duration<double> elapsed = std::chrono::steady_clock::now() - start;
  if (a[0] == 0.123456789) py::print("");  // keeps the loop from being optimised away
  return elapsed.count();
}

// Nanoseconds per round trip of one cache line between two threads, each on a core of its own
// as the loop's team is (spin_team::Pinning): one thread writes it, the other answers, `rounds`
// times. What each hand-over of data between the loop's threads costs at this
// moment (benchmarks/bench_threads.py). NaN without OpenMP or a second thread.
double line_round_trip(long rounds) {
  if (rounds < 1) throw std::invalid_argument("line_round_trip: rounds >= 1");
  double seconds = std::nan("");
#ifdef _OPENMP
  struct alignas(64) Line {
    std::atomic<long> ball{0};
  } line;
  const spin_team::Pinning pinning(2, true);
#pragma omp parallel num_threads(2)
  {
    const int t = omp_get_thread_num();
    spin_team::Pinning::Saved saved;
    pinning.pin(t, saved);
    if (omp_get_num_threads() == 2) {
#pragma omp barrier
      if (t == 0) {
        const auto start = std::chrono::steady_clock::now();
        for (long r = 0; r < rounds; ++r) {
          line.ball.store(2 * r + 1, std::memory_order_release);
          unsigned spins = 0;
          while (line.ball.load(std::memory_order_acquire) != 2 * r + 2) spin_team::wait_a_little(spins);
        }
        seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      } else {
        for (long r = 0; r < rounds; ++r) {
          unsigned spins = 0;
          while (line.ball.load(std::memory_order_acquire) != 2 * r + 1) spin_team::wait_a_little(spins);
          line.ball.store(2 * r + 2, std::memory_order_release);
        }
      }
    }
    spin_team::Pinning::restore(saved);
  }
#endif
  return 1e9 * seconds / static_cast<double>(rounds);
}

// For tests of spin_team::Shares: items begin .. end-1 shared among `threads` threads in grains of
// `grain`. Returns (the thread that took each item, the items in the order they were taken). With
// `first` a thread's number, the other threads start only once that one's work is done: it then
// takes every item, its own segment from the front and the others' from their backs.
std::pair<std::vector<int>, std::vector<int>> shares_probe(int begin, int end, int threads, int grain, int first) {
  if (begin > end || threads < 1 || grain < 1 || first >= threads)
    throw std::invalid_argument("shares_probe: begin <= end, threads >= 1, grain >= 1, first < threads");
  const int items = end - begin;
  std::vector<int> taker(items, -1), order(items, -1);
  std::atomic<int> taken{0}, twice{0};
  std::atomic<bool> first_done{false};
  int team = threads;
  spin_team::Shares shares(begin, end, threads, grain);
  auto work = [&](int t) {
    shares.work(t, [&](int i) {
      if (taker[i - begin] != -1) twice.fetch_add(1);
      taker[i - begin] = t;
      order[taken.fetch_add(1)] = i;
    });
  };
#ifdef _OPENMP
#pragma omp parallel num_threads(threads)
  {
    const int t = omp_get_thread_num();
    // (held back only in a full team: in a short one the first might not be there)
    const bool full = omp_get_num_threads() == threads;
    if (t == 0) team = omp_get_num_threads();
    if (first >= 0 && full && t != first) {
      unsigned spins = 0;
      while (!first_done.load(std::memory_order_acquire)) spin_team::wait_a_little(spins);
    }
    work(t);
    if (t == first) first_done.store(true, std::memory_order_release);
  }
#else
  for (int d = 0; d < threads; ++d) work((std::max(first, 0) + d) % threads);  // (one after the other: the first takes them all)
#endif
  if (twice.load() != 0) throw std::logic_error("shares_probe: an item was taken twice");
  if (team != threads)
    throw std::runtime_error("shares_probe: OpenMP gave " + std::to_string(team) + " of " + std::to_string(threads) + " threads");
  return {taker, order};
}

}  // namespace

PYBIND11_MODULE(_probes, m) {
  m.doc() = "probes of the machine and of the loop's pieces, for benchmarks/ and tests (formation/kernel/probes.cpp)";
  py::module_::import("formation._native");  // (its Dynamics type)
  m.def("threads_probe", &threads_probe, py::kw_only(), py::arg("doubles"), py::arg("regions"), py::arg("threads"),
        py::arg("compute") = false, py::call_guard<py::gil_scoped_release>(),
        "seconds of `regions` parallel updates of `doubles` entries on `threads` threads (benchmarks/bench_threads.py)");
  m.def("line_round_trip", &line_round_trip, py::kw_only(), py::arg("rounds"), py::call_guard<py::gil_scoped_release>(),
        "ns per round trip of a cache line between two pinned threads (benchmarks/bench_threads.py)");
  m.def("shares_probe", &shares_probe, py::kw_only(), py::arg("begin"), py::arg("end"), py::arg("threads"),
        py::arg("grain"), py::arg("first") = -1, py::call_guard<py::gil_scoped_release>(),
        "(thread per item, items in the order taken) of spin_team::Shares (tests/test_native.py)");
  m.def("dynamics_floor", &dynamics_floor, py::kw_only(), py::arg("robots"), py::arg("q"), py::arg("v"),
        py::arg("tau"), py::arg("steps"), py::arg("rnea_calls"), py::arg("aba_calls"),
        "seconds of `steps` rounds of RNEA and ABA calls per robot and nothing else (benchmarks/bench_codegen.py)");
}
