// The daemon's heap: set up once in main(), before any thread starts.
//
// The workers' Reconstructors allocate the buffers of their apron caches (up to
// --apron-cache bytes per store, storage/reconstruct.h) while they rebuild, and on this VM
// every fresh page costs a fault, a clear and a shadow-page trap (~10 us): a cold daemon
// spent a third of its miss path's CPU there (docs/bench/daemon.md). So the daemon keeps
// its heap in one arena that never shrinks, and faults that arena's first bytes in at start
// (as huge pages where the kernel allows): the rebuild buffers are then carved from memory
// that is already mapped, and memory freed is kept for the next ones.
#pragma once

#include <cstdint>

namespace voltree::daemon {

// One malloc arena for every thread (the workers allocate a few buffers a rebuild: no
// contention to speak of), nothing given back to the kernel on free, and, when
// prefault_bytes > 0, that many bytes of the arena faulted in now. Returns the seconds
// the pre-fault took. Call before any thread starts.
double prepare_heap(uint64_t prefault_bytes);

}  // namespace voltree::daemon
