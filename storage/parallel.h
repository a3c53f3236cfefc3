// A loop over [0, n) on several threads: chunks of consecutive indices handed out in order
// (so that work that is uneven along the index, as the deep levels' air, stays balanced,
// and reads stay roughly in key order). The one pool of the passes over many nodes: the
// image bounds' pass, the table cache's warm-up, the pair errors an edit computes ahead.
#pragma once

#include <cstdint>
#include <functional>
#include <string>

namespace voltree {

// Calls fn(begin, end) for chunks of `chunk` indices covering [0, n) exactly once, on
// `threads` threads (the calling thread is one of them; 1: all on it, in order). fn returns
// false to stop: no further chunk starts. An exception thrown by fn is caught (it must not
// end the process from a thread): the loop stops, and its what() is returned. Returns ""
// when none was thrown.
std::string for_chunks(int64_t n, int64_t chunk, int threads, const std::function<bool(int64_t, int64_t)>& fn);

}  // namespace voltree
