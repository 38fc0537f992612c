// The loop's threads: a team of OpenMP threads kept for many short parallel phases (the sample
// loop: 3 to 20 phases per sample, each a few hundred µs or less at thousands of robots), and a
// run's Threads, which hands each phase's items (robots, edges) to the team.
//
// Why: an OpenMP parallel region per phase costs its fork and join (microseconds with libgomp),
// many times what two threads meeting on one atomic counter cost (benchmarks/bench_threads.py).
// Team::serve opens one region; thread 0 runs the caller's serial code, and whenever it calls
// Team::run the others, spinning meanwhile, run their part of that job.
//
// A job's body(t, T) runs once on every thread t of the T in the team; run returns when all are
// done. Bodies must not throw on threads other than 0 (as inside any OpenMP region); what
// thread 0's part or the serial code throws ends the region, once the others are done with
// the job, and serve rethrows it on the calling thread.
#pragma once

#include <algorithm>
#include <atomic>
#include <exception>
#include <memory>
#include <thread>
#include <type_traits>
#include <vector>

#if defined(__linux__)
#include <pthread.h>
#include <sched.h>
#endif

#ifdef _OPENMP
#include <omp.h>
#endif
#if defined(__x86_64__)
#include <immintrin.h>
#endif

namespace spin_team {

// One spin of a waiting thread: a pause, and after a while a yield of the core, so that a
// thread that waits long (a descheduled partner on a loaded machine) lets others run.
inline void wait_a_little(unsigned &spins) {
#if defined(__x86_64__)
  _mm_pause();
#endif
  if (++spins > (1u << 14)) std::this_thread::yield();
}

// Each thread of a team on a core of its own, for the team's region: left to itself, the OS may
// keep both threads of a 2-thread run on one core for much of a run, and the loop is then slower
// than on 1 thread (formation.compiled's FORMATION_PIN_THREADS). Thread 0 keeps the
// core it is on; thread t takes the t-th core after it among those the process may use. Each
// thread's own affinity comes back when the region ends. Nothing is pinned when the team has
// more threads than the process has cores, or when off.
class Pinning {
 public:
  struct Saved {  // a thread's own affinity while it is pinned
#if defined(__linux__)
    cpu_set_t mask;
#endif
    bool kept = false;
  };
  // (on the thread that opens the region)
  Pinning(int threads, bool on) {
#if defined(__linux__)
    cpu_set_t allowed;
    CPU_ZERO(&allowed);
    if (!on || threads < 2 || pthread_getaffinity_np(pthread_self(), sizeof allowed, &allowed) != 0) return;
    const int here = sched_getcpu();
    if (here < 0 || !CPU_ISSET(here, &allowed)) return;
    std::vector<int> usable;
    int at = 0;
    for (int c = 0; c < CPU_SETSIZE; ++c)
      if (CPU_ISSET(c, &allowed)) {
        if (c == here) at = static_cast<int>(usable.size());
        usable.push_back(c);
      }
    if (static_cast<int>(usable.size()) < threads) return;
    // the cores after thread 0's, in the allowed order: processes whose threads 0 the OS spread
    // over different cores then pin their other threads to different cores too
    for (int t = 0; t < threads; ++t) cores_.push_back(usable[(at + t) % usable.size()]);
#else
    (void)threads, (void)on;
#endif
  }
  // (on thread t of the region) pins it, keeping its own affinity in `saved`
  void pin(int t, Saved &saved) const {
#if defined(__linux__)
    saved.kept = false;
    if (t >= static_cast<int>(cores_.size())) return;
    if (pthread_getaffinity_np(pthread_self(), sizeof saved.mask, &saved.mask) != 0) return;
    cpu_set_t one;
    CPU_ZERO(&one);
    CPU_SET(cores_[t], &one);
    saved.kept = pthread_setaffinity_np(pthread_self(), sizeof one, &one) == 0;
#else
    (void)t, (void)saved;
#endif
  }
  static void restore(const Saved &saved) {
#if defined(__linux__)
    if (saved.kept) pthread_setaffinity_np(pthread_self(), sizeof saved.mask, &saved.mask);
#else
    (void)saved;
#endif
  }
 private:
  std::vector<int> cores_;  // per thread of the team (empty: no pinning)
};

// Items begin .. end-1 of one phase shared among a team of T: thread t owns the t-th of T equal
// segments, the same every phase of that size, and takes its items from its segment's front in
// grains; a thread done with its own takes grains from the backs of the others'. With the threads
// equally fast each takes only its own, so an item's data (a robot's state, its messages, its
// edges) stays in one core's caches from phase to phase and from sample to sample; with one
// slower, the other takes over the end of its segment. (A split that hands part of every phase
// to whichever thread is free moves that part between the cores at random, and was slower.) Each
// phase makes its own, on the posting thread's stack (kept as a member next to the team, the same
// split was slower: its lines are written by both threads).
class Shares {
 public:
  // items begin .. end-1 among `threads`, taken in grains of `grain` (a local of the thread that
  // posts the phase: what the team reads of it is published by the post)
  Shares(int begin, int end, int threads, int grain)
      : threads_(std::max(1, threads)), grain_(std::max(1, grain)) {
    if (threads_ > INLINE) heap_.reset(new Segment[threads_]);
    const long items = end - begin;
    for (int t = 0; t < threads_; ++t)
      segment(t).range.store(pack(begin + static_cast<int>(items * t / threads_),
                                  begin + static_cast<int>(items * (t + 1) / threads_)),
                             std::memory_order_relaxed);
  }
  // (thread t of the `threads`) body(i) for every item it takes
  template <typename Body>
  void work(int t, Body &&body) {
    int lo, hi;
    while (take(segment(t), true, lo, hi))
      for (int i = lo; i < hi; ++i) body(i);
    for (int d = 1; d < threads_; ++d)
      while (take(segment((t + d) % threads_), false, lo, hi))
        for (int i = lo; i < hi; ++i) body(i);
  }

 private:
  struct alignas(64) Segment {  // (a cache line each: an owner's takes do not disturb the others)
    std::atomic<unsigned long long> range{0};  // the items not yet taken: [front, back) packed
  };
  static constexpr int INLINE = 8;
  Segment &segment(int t) { return heap_ ? heap_[t] : inline_[t]; }
  static unsigned long long pack(int front, int back) {
    return static_cast<unsigned long long>(static_cast<unsigned>(front)) << 32 | static_cast<unsigned>(back);
  }
  // A grain from the segment's front (its owner) or back (another thread): [lo, hi); false once empty.
  bool take(Segment &segment, bool front, int &lo, int &hi) const {
    unsigned long long range = segment.range.load(std::memory_order_relaxed);
    for (;;) {
      const int f = static_cast<int>(range >> 32), b = static_cast<int>(range & 0xffffffffu);
      if (f >= b) return false;
      if (front) lo = f, hi = std::min(b, f + grain_);
      else lo = std::max(f, b - grain_), hi = b;
      if (segment.range.compare_exchange_weak(range, front ? pack(hi, b) : pack(f, lo), std::memory_order_relaxed))
        return true;
    }
  }
  Segment inline_[INLINE];
  std::unique_ptr<Segment[]> heap_;  // (more threads than INLINE)
  const int threads_, grain_;
};

class alignas(64) Team {
 public:
  // Pin each thread to a core of its own while serving (Pinning; the default).
  void set_pinning(bool on) { pinning_ = on; }

  // serial() on thread 0 of a new region of `threads` threads while the others serve its
  // jobs; returns when serial returns (rethrowing what it threw). Each thread drains its
  // write-combining buffers (sfence) before the region ends: the loop's records are written
  // with non-temporal stores.
  template <typename Serial>
  void serve(int threads, Serial &&serial) {
    epoch_.store(0, std::memory_order_relaxed);
    quit_.store(false, std::memory_order_relaxed);
    std::exception_ptr error;
#ifdef _OPENMP
    const Pinning pinning(threads, pinning_);
#pragma omp parallel num_threads(threads)
    {
      Pinning::Saved saved;
      pinning.pin(omp_get_thread_num(), saved);
      if (omp_get_thread_num() == 0) {
        run_serial(omp_get_num_threads(), serial, error);
        quit_.store(true, std::memory_order_relaxed);
        epoch_.fetch_add(1, std::memory_order_release);
      } else {
        serve_jobs(omp_get_thread_num());
      }
#if defined(__x86_64__)
      _mm_sfence();
#endif
      Pinning::restore(saved);
    }
#else
    (void)threads;
    run_serial(1, serial, error);
#endif
    if (error) std::rethrow_exception(error);
  }

  // Inside serve, on thread 0 (where the serial code runs): jobs go to the team.
  bool active() const {
#ifdef _OPENMP
    return active_ && omp_get_thread_num() == 0;
#else
    return active_;
#endif
  }

  // (thread 0, inside serve) body(t, T) on every thread of the team; returns when all are done.
  template <typename Body>
  void run(Body &body) {
    using B = std::remove_reference_t<Body>;
    job_ = [](void *context, int t, int T) { (*static_cast<B *>(context))(t, T); };
    context_ = const_cast<void *>(static_cast<const void *>(&body));
    done_.store(0, std::memory_order_relaxed);
    epoch_.fetch_add(1, std::memory_order_release);  // (publishes job_, context_, size_)
    std::exception_ptr error;
    try {  // (the others use the body until they are done: wait for them whatever happens here)
      body(0, size_);
    } catch (...) {
      error = std::current_exception();
    }
    unsigned spins = 0;
    while (done_.load(std::memory_order_acquire) != size_ - 1) wait_a_little(spins);
    if (error) std::rethrow_exception(error);
  }

 private:
  // (thread 0) serial() in a team of `size`, with what it throws kept in error
  template <typename Serial>
  void run_serial(int size, Serial &serial, std::exception_ptr &error) {
    size_ = size;
    active_ = true;
    try {
      serial();
    } catch (...) {
      error = std::current_exception();
    }
    active_ = false;
  }

  void serve_jobs(int t) {
    long seen = 0;
    for (;;) {
      unsigned spins = 0;
      long epoch;
      while ((epoch = epoch_.load(std::memory_order_acquire)) == seen) wait_a_little(spins);
      seen = epoch;
      if (quit_.load(std::memory_order_relaxed)) return;
      job_(context_, t, size_);
      done_.fetch_add(1, std::memory_order_release);
    }
  }

  void (*job_)(void *, int, int) = nullptr;
  void *context_ = nullptr;
  int size_ = 1;
  bool active_ = false;
  bool pinning_ = true;
  // (a cache line of their own, as the class: the members a kernel adds after its team do not
  // share it with these, which every phase writes on both threads)
  alignas(64) std::atomic<long> epoch_{0};  // jobs posted (and the quit) in this region
  std::atomic<int> done_{0};  // threads other than 0 done with the current job
  std::atomic<bool> quit_{false};
};

}  // namespace spin_team

namespace formation {

// A run's threads: their count, the team that serves run()'s phases, and each thread's scratch.
template <typename Scratch>
struct Threads {
  int count = 1;
  std::vector<Scratch> scratch;  // one per thread
  spin_team::Team team;  // run()'s threads, kept for all the phases of up to 1024 samples

  // body(i, scratch) for items begin .. end-1 (robots, edges, ...), on `count` threads (each item on
  // one thread): each thread its own segment first, then the ends of the others' (spin_team::Shares).
  // The partition changes no result: each item is computed alone, whichever thread takes it.
  // Inside run() the phase goes to the kept team; elsewhere it opens an OpenMP region.
  template <typename Body>
  void for_each(int begin, int end, Body &&body) {
#ifdef _OPENMP
    if (count > 1 && end - begin > 1) {
      // grains of at least 8 items: robots one cache line of q apart stay on one thread
      spin_team::Shares shares(begin, end, count, std::max(8, (end - begin) / (16 * count)));
      auto share = [&](int t, int) {
        Scratch &w = scratch[t];
        shares.work(t, [&](int i) { body(i, w); });
      };
      if (team.active()) {  // inside run(): the team that waits for this phase
        team.run(share);
        return;
      }
#pragma omp parallel num_threads(count)
      share(omp_get_thread_num(), omp_get_num_threads());
      return;
    }
#endif
    for (int i = begin; i < end; ++i) body(i, scratch[0]);
  }
};

}  // namespace formation
