// The calling thread's CPU time, for benchmarks that report CPU seconds beside wall time
// (what a rebuild or a decode costs whatever else the shared machine runs).
#pragma once

#include <time.h>

namespace voltree::bench {

inline double thread_cpu_seconds() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

}  // namespace voltree::bench
