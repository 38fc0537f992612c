// The memory a run's recording is written into, kept between runs (records.hpp writes into it).
//
// Why: at thousands of robots the recording is the only memory a run touches for the first
// time, 64 bytes per 2-DOF arm and sample (128 MB for 5000 arms and 400 samples). Fresh pages
// fault in the sample loop; the kernel zeroes each one, one fault at a time, while the other
// threads wait at the next barrier (on 2 threads the loop was then no faster than on one). So a block
//  - comes, when it can, from the blocks of earlier runs that nothing refers to any more
//    (a study or a benchmark runs the same team many times): no fault at all;
//  - is otherwise allocated 2 MiB-aligned, advised to transparent huge pages as NumPy does, and
//    touched before the loop by the run's threads, each its own contiguous part, so that the
//    kernel zeroes it in parallel (blocks under 2 MiB are plain allocations).
// A freed block goes back to the pool while the pool holds at most `limit` bytes (oldest
// blocks released first) and at most 64 blocks; `record_pool(limit=0)` releases them all and
// keeps none.
#pragma once

#include <sys/mman.h>

#include <cstddef>
#include <cstdlib>
#include <list>
#include <mutex>
#include <new>

namespace record_pool {

constexpr std::size_t kAlignment = std::size_t(2) << 20;  // a transparent huge page
constexpr std::size_t kPage = 4096;
constexpr std::size_t kLine = 64;
constexpr std::size_t kMaxKept = 64;  // blocks (each take() looks through them all)

struct Stats {
  std::size_t limit = std::size_t(256) << 20;  // bytes the pool may keep (256 MiB)
  std::size_t kept_bytes = 0;
  std::size_t reused = 0;     // blocks handed out again
  std::size_t allocated = 0;  // blocks allocated fresh
};

class Pool {
 public:
  // A block of at least `bytes` bytes (uninitialised, as np.empty): a kept one of at most twice
  // the size if there is one, else a fresh one touched by `threads` threads.
  void *take(std::size_t bytes, int threads, std::size_t &capacity) {
    {
      std::lock_guard<std::mutex> lock(mutex_);
      auto best = kept_.end();
      for (auto it = kept_.begin(); it != kept_.end(); ++it)
        if (it->bytes >= bytes && it->bytes <= 2 * bytes + kPage && (best == kept_.end() || it->bytes < best->bytes))
          best = it;
      if (best != kept_.end()) {
        void *data = best->data;
        capacity = best->bytes;
        stats_.kept_bytes -= best->bytes;
        kept_.erase(best);
        ++stats_.reused;
        return data;
      }
      ++stats_.allocated;
    }
    // small blocks as malloc would give them (a few pages fault, no matter); large ones on huge
    // pages, touched now by the run's threads
    const bool large = bytes >= kAlignment;
    const std::size_t alignment = large ? kAlignment : kLine;
    if (bytes > static_cast<std::size_t>(-1) - alignment) throw std::bad_alloc();  // (the rounding would wrap)
    capacity = (bytes + alignment - 1) / alignment * alignment;
    void *data = std::aligned_alloc(alignment, capacity);
    if (data == nullptr) throw std::bad_alloc();
    if (large) {
#ifdef MADV_HUGEPAGE
      madvise(data, capacity, MADV_HUGEPAGE);  // advice only: without huge pages, 4 KiB pages
#endif
      touch(static_cast<char *>(data), capacity, threads);
    }
    return data;
  }

  // `data` is no longer referred to: keep it for a later run, or release it.
  void give_back(void *data, std::size_t capacity) {
    std::lock_guard<std::mutex> lock(mutex_);
    if (capacity > stats_.limit) {
      std::free(data);
      return;
    }
    kept_.push_back({data, capacity});
    stats_.kept_bytes += capacity;
    trim();
  }

  Stats stats() {
    std::lock_guard<std::mutex> lock(mutex_);
    return stats_;
  }

  void set_limit(std::size_t limit) {
    std::lock_guard<std::mutex> lock(mutex_);
    stats_.limit = limit;
    trim();
  }

 private:
  struct Block {
    void *data;
    std::size_t bytes;
  };

  static void touch(char *data, std::size_t bytes, int threads) {
    const long pages = static_cast<long>(bytes / kPage);
    (void)threads;
#ifdef _OPENMP
#pragma omp parallel for schedule(static) num_threads(threads > 0 ? threads : 1)
#endif
    for (long p = 0; p < pages; ++p) data[p * kPage] = 0;  // one write per page: the kernel maps it
  }

  void trim() {  // with mutex_ held: the oldest first
    while ((stats_.kept_bytes > stats_.limit || kept_.size() > kMaxKept) && !kept_.empty()) {
      stats_.kept_bytes -= kept_.front().bytes;
      std::free(kept_.front().data);
      kept_.pop_front();
    }
  }

  std::mutex mutex_;
  std::list<Block> kept_;
  Stats stats_;
};

// One per process; never destroyed (blocks may be given back during interpreter shutdown).
inline Pool &pool() {
  static Pool *instance = new Pool();
  return *instance;
}

// A block handed to Python: exposes its bytes through the buffer protocol, goes back to the pool
// when the last array viewing it is gone.
class Block {
 public:
  Block(std::size_t bytes, int threads) : bytes_(bytes) { data_ = pool().take(bytes, threads, capacity_); }
  ~Block() { pool().give_back(data_, capacity_); }
  Block(const Block &) = delete;
  Block &operator=(const Block &) = delete;
  void *data() const { return data_; }
  std::size_t bytes() const { return bytes_; }

 private:
  void *data_ = nullptr;
  std::size_t bytes_ = 0, capacity_ = 0;
};

}  // namespace record_pool
