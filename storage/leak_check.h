// Leak checks (make test-asan) around third-party code that keeps memory to the end of the
// process by design. In other builds both are nothing.
// - `UncheckedForLeaks`: allocations made inside its scope are not reported (OpenMPI's
//   MPI_Init and MPI_Finalize). Everything else the process allocates is still checked.
// - `check_leaks_now_and_not_at_exit()`: for code that allocates all the time and that
//   suppressions cannot name (Mesa's llvmpipe: its frames are "<unknown module>"), the
//   process is checked once, before it first runs that code.
#pragma once

#if defined(__SANITIZE_ADDRESS__)
#define VOLTREE_LEAK_CHECKED 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define VOLTREE_LEAK_CHECKED 1
#endif
#endif

#ifdef VOLTREE_LEAK_CHECKED
#include <sanitizer/lsan_interface.h>
#endif

namespace voltree {

class UncheckedForLeaks {
 public:
#ifdef VOLTREE_LEAK_CHECKED
  UncheckedForLeaks() { __lsan_disable(); }
  ~UncheckedForLeaks() { __lsan_enable(); }
#else
  UncheckedForLeaks() {}  // user-provided: a scope object, not an unused variable
#endif
  UncheckedForLeaks(const UncheckedForLeaks&) = delete;
  UncheckedForLeaks& operator=(const UncheckedForLeaks&) = delete;
};

inline void check_leaks_now_and_not_at_exit() {
#ifdef VOLTREE_LEAK_CHECKED
  __lsan_do_leak_check();  // later calls do nothing
#endif
}

}  // namespace voltree
