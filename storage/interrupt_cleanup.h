// What a command interrupted by Ctrl-C (SIGINT) or SIGTERM leaves behind: nothing. The
// scratch outputs a command writes before renaming them into place (STORE.partial/,
// STORE.levels/, OUT.partial) are registered here while they exist; the handler that
// install_interrupt_cleanup() puts on SIGINT and SIGTERM removes what is registered and
// then ends the process as the signal would have (exit status 130 or 143). A SIGKILL
// leaves them, as before: the next run with the same output clears them.
//
// The handler removes them with system calls alone (unlinkat, openat, getdents64, close,
// raise): no allocation, no lock, no fork. The registry is a fixed array of slots, so
// registering takes no lock the handler could wait on.
#pragma once

#include <string>

namespace voltree {

// Once per process (the command line's main); later calls do nothing.
void install_interrupt_cleanup();

// While a RemoveOnInterrupt lives, an interrupt removes `path` (a file or a folder, whole).
// Paths longer than 4 KiB, or past the 16 slots, are not registered (the next run clears them).
class RemoveOnInterrupt {
 public:
  explicit RemoveOnInterrupt(const std::string& path);
  ~RemoveOnInterrupt();
  RemoveOnInterrupt(const RemoveOnInterrupt&) = delete;
  RemoveOnInterrupt& operator=(const RemoveOnInterrupt&) = delete;

 private:
  int slot_ = -1;
};

}  // namespace voltree
