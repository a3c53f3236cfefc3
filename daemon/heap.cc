#include "daemon/heap.h"

#include <malloc.h>
#include <sys/mman.h>

#include <chrono>
#include <cstdlib>
#include <cstring>
#include <vector>

namespace voltree::daemon {

namespace {
// Pieces below the mmap threshold, so that they come from (and go back to) the arena.
constexpr size_t kPiece = size_t{1} << 20;
constexpr uintptr_t kHugePage = uintptr_t{2} << 20;
}  // namespace

double prepare_heap(uint64_t prefault_bytes) {
  // Blocks up to 32 MiB from the arena (the default threshold adapts, and until it has,
  // a freed buffer of a few hundred KB goes back to the kernel), no trimming of its top,
  // and one arena: memory a worker frees is what the next rebuild, on any thread, reuses.
  mallopt(M_MMAP_THRESHOLD, 32 << 20);
  mallopt(M_TRIM_THRESHOLD, static_cast<int>((1u << 31) - 1));
  mallopt(M_ARENA_MAX, 1);
  if (prefault_bytes == 0) return 0;
  const auto t0 = std::chrono::steady_clock::now();
  std::vector<void*> pieces;
  for (uint64_t got = 0; got < prefault_bytes; got += kPiece) {
    void* p = std::malloc(kPiece);
    if (!p) break;
    pieces.push_back(p);
  }
  if (!pieces.empty()) {
    // The pieces are contiguous at the arena's top: advise the whole range as huge pages
    // (one fault and one shadow mapping per 2 MiB where THP is "madvise"), fault it in,
    // and write it once from user space (where huge pages are off, that write is what
    // maps each page for good).
    auto lo = reinterpret_cast<uintptr_t>(pieces.front());
    auto hi = reinterpret_cast<uintptr_t>(pieces.back()) + kPiece;
    if (hi > lo) {
      const uintptr_t a = (lo + kHugePage - 1) & ~(kHugePage - 1), b = hi & ~(kHugePage - 1);
      if (b > a) (void)::madvise(reinterpret_cast<void*>(a), b - a, MADV_HUGEPAGE);
#ifdef MADV_POPULATE_WRITE
      const uintptr_t pa = (lo + 4095) & ~uintptr_t{4095}, pb = hi & ~uintptr_t{4095};
      if (pb > pa) (void)::madvise(reinterpret_cast<void*>(pa), pb - pa, MADV_POPULATE_WRITE);
#endif
    }
    for (void* p : pieces) std::memset(p, 0, kPiece);
    for (auto it = pieces.rbegin(); it != pieces.rend(); ++it) std::free(*it);
  }
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace voltree::daemon
