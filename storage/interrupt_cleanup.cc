#include "storage/interrupt_cleanup.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <cstdint>
#include <cstring>

namespace voltree {
namespace {

constexpr int kSlots = 16;
constexpr size_t kPathBytes = 4096;

struct Slot {
  std::atomic<int> state{0};  // 0 free, 1 being written, 2 registered
  char path[kPathBytes];
};
Slot g_slots[kSlots];

// The record getdents64 fills: the kernel's layout (glibc's struct dirent64 is the same,
// but it is declared only under _GNU_SOURCE, and readdir allocates).
struct LinuxDirent64 {
  uint64_t d_ino;
  int64_t d_off;
  unsigned short d_reclen;
  unsigned char d_type;
  char d_name[];
};

// The scratch trees are shallow (a store folder, a folder of level files); past this depth
// the rest is left for the next run to clear.
constexpr int kMaxDepth = 8;

// Removes `name` under the folder `dir` (AT_FDCWD: the working folder), a file or a folder
// whole, with system calls alone: unlinkat, openat, getdents64, lseek, close. No
// allocation, no lock and no fork: a handler that forks is stopped by ThreadSanitizer, and
// rightly, since the child of a process with threads inherits whatever lock one held.
void remove_tree(int dir, const char* name, int depth) {
  if (::unlinkat(dir, name, 0) == 0 || errno == ENOENT) return;
  if (errno != EISDIR && errno != EPERM) return;  // Linux says EISDIR; POSIX allows EPERM
  if (depth < kMaxDepth) {
    const int fd = ::openat(dir, name, O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
    if (fd >= 0) {
      // Removing while reading could skip entries: read from the start again until a
      // pass finds nothing to remove.
      alignas(8) char buf[2048];
      for (bool found = true; found;) {
        found = false;
        if (::lseek(fd, 0, SEEK_SET) != 0) break;
        for (;;) {
          const long n = ::syscall(SYS_getdents64, fd, buf, sizeof buf);
          if (n <= 0) break;
          for (long off = 0; off < n;) {
            const auto* e = reinterpret_cast<const LinuxDirent64*>(buf + off);
            off += e->d_reclen;
            const char* en = e->d_name;
            if (en[0] == '.' && (en[1] == 0 || (en[1] == '.' && en[2] == 0))) continue;
            remove_tree(fd, en, depth + 1);
            found = true;
          }
        }
      }
      ::close(fd);
    }
  }
  ::unlinkat(dir, name, AT_REMOVEDIR);
}

void on_interrupt(int sig) {
  // ThreadSanitizer delivers the raised signal after the handler returns: leave errno as found.
  const int saved_errno = errno;
  for (Slot& s : g_slots)
    if (s.state.load(std::memory_order_acquire) == 2) remove_tree(AT_FDCWD, s.path, 0);
  // End as the signal would have: the shell sees 130 (SIGINT) or 143 (SIGTERM).
  ::signal(sig, SIG_DFL);
  ::raise(sig);
  errno = saved_errno;
}

}  // namespace

void install_interrupt_cleanup() {
  static std::atomic<bool> installed{false};
  if (installed.exchange(true)) return;
  for (int sig : {SIGINT, SIGTERM}) {
    struct sigaction old {};
    if (::sigaction(sig, nullptr, &old) == 0 && old.sa_handler == SIG_IGN) continue;  // nohup, a background job
    struct sigaction sa {};
    sa.sa_handler = on_interrupt;
    sigfillset(&sa.sa_mask);  // one handler at a time, SIGINT and SIGTERM both
    ::sigaction(sig, &sa, nullptr);
  }
}

RemoveOnInterrupt::RemoveOnInterrupt(const std::string& path) {
  if (path.empty() || path.size() >= kPathBytes) return;
  for (int i = 0; i < kSlots; ++i) {
    int expected = 0;
    if (!g_slots[i].state.compare_exchange_strong(expected, 1, std::memory_order_acq_rel)) continue;
    std::memcpy(g_slots[i].path, path.c_str(), path.size() + 1);
    g_slots[i].state.store(2, std::memory_order_release);
    slot_ = i;
    return;
  }
}

RemoveOnInterrupt::~RemoveOnInterrupt() {
  if (slot_ >= 0) g_slots[slot_].state.store(0, std::memory_order_release);
}

}  // namespace voltree
