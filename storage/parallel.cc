#include "storage/parallel.h"

#include <algorithm>
#include <atomic>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

namespace voltree {

std::string for_chunks(int64_t n, int64_t chunk, int threads, const std::function<bool(int64_t, int64_t)>& fn) {
  chunk = std::max<int64_t>(chunk, 1);
  std::atomic<int64_t> next{0};
  std::atomic<bool> stop{false};
  std::mutex mu;
  std::string thrown;
  auto work = [&] {
    try {
      for (int64_t begin; !stop.load(std::memory_order_relaxed) && (begin = next.fetch_add(chunk)) < n;) {
        if (!fn(begin, std::min(n, begin + chunk))) stop = true;
      }
    } catch (const std::exception& e) {
      std::lock_guard<std::mutex> lock(mu);
      if (thrown.empty()) thrown = e.what()[0] != '\0' ? e.what() : "an exception";
      stop = true;
    }
  };
  std::vector<std::thread> pool;
  for (int k = 1; k < threads; ++k) pool.emplace_back(work);
  work();
  for (std::thread& th : pool) th.join();
  return thrown;
}

}  // namespace voltree
