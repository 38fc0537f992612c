// A team of OpenMP threads kept for many short parallel phases (formation/_native.cpp's sample
// loop: 3 to 20 phases per sample, each a few hundred µs or less at thousands of robots).
//
// Why: an OpenMP parallel region per phase costs its fork and join, measured here at 1.5-2.8 µs
// on 2 vCPUs (libgomp; its barrier alone 0.7 µs), against 0.06 µs for two threads meeting on one
// atomic counter. Team::serve opens one region; thread 0 runs the caller's serial code, and
// whenever it calls Team::run the others, spinning meanwhile, run their part of that job.
//
// A job's body(t, T) runs once on every thread t of the T in the team; run returns when all are
// done. Bodies must not throw on threads other than 0 (as inside any OpenMP region); what
// thread 0's part or the serial code throws ends the region, once the others are done with
// the job, and serve rethrows it on the calling thread.
#pragma once

#include <atomic>
#include <exception>
#include <thread>
#include <type_traits>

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

class Team {
 public:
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
#pragma omp parallel num_threads(threads)
    {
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
  std::atomic<long> epoch_{0};  // jobs posted (and the quit) in this region
  std::atomic<int> done_{0};  // threads other than 0 done with the current job
  std::atomic<bool> quit_{false};
};

}  // namespace spin_team
