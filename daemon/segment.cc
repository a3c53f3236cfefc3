#include "daemon/segment.h"

#include <dirent.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <boost/interprocess/mapped_region.hpp>
#include <boost/interprocess/shared_memory_object.hpp>
#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <optional>
#include <thread>
#include <vector>

namespace voltree::daemon {

namespace bip = boost::interprocess;
namespace wire = client::wire;

namespace {
uint64_t round_up(uint64_t v, uint64_t a) { return (v + a - 1) / a * a; }
constexpr uint64_t kPage = 4096;

uint64_t slots_offset_for(uint32_t slot_count) {
  return round_up(wire::kSegmentHeaderBytes + uint64_t{slot_count} * sizeof(wire::SlotInfo),
                  kPage);
}

// Writes one byte of every page of [p + begin, p + end) (the pages are still zero).
void touch_pages(uint8_t* p, uint64_t begin, uint64_t end) {
  for (uint64_t off = begin; off < end; off += kPage) {
    reinterpret_cast<volatile uint8_t*>(p)[off] = 0;
  }
}

// Makes every page ready for the workers' first write, now: tmpfs allocates the pages
// (MADV_POPULATE_WRITE, one call), and then every page is written once from user space.
// The populate alone is not enough under a hypervisor that shadows the guest's page tables
// (this VM): the first user-space write to each page still traps, ~7.5 us a page (a
// 39 KB slot: 76 us, when rebuilding it takes ~35 us; bench/daemon, docs/bench/daemon.md),
// and the workers paid that on every slot's first fill. The writes are split over the
// cores (they trap independently); on a machine without shadow paging they cost one store
// a page.
void prefault(uint8_t* p, uint64_t n) {
#ifdef MADV_POPULATE_WRITE
  (void)::madvise(p, n, MADV_POPULATE_WRITE);  // else the writes below fault them in
#endif
  const uint64_t pages = n / kPage;
  const uint64_t threads =
      std::clamp<uint64_t>(std::thread::hardware_concurrency(), 1, std::max<uint64_t>(pages / 4096, 1));
  std::vector<std::thread> pool;
  const uint64_t per = (pages + threads - 1) / threads * kPage;
  for (uint64_t t = 1; t < threads; ++t) {
    pool.emplace_back(touch_pages, p, std::min(n, t * per), std::min(n, (t + 1) * per));
  }
  touch_pages(p, 0, std::min(n, per));
  for (auto& t : pool) t.join();
}
}  // namespace

struct Segment::Impl {
  std::optional<bip::shared_memory_object> shm;
  std::optional<bip::mapped_region> region;
};

uint64_t Segment::bytes_for(const Options& o) {
  uint64_t stride = round_up(o.slot_bytes, wire::kSlotAlignment);
  return round_up(slots_offset_for(o.slot_count) + stride * o.slot_count, kPage);
}

uint32_t Segment::slots_for(uint64_t bytes, uint64_t slot_bytes) {
  uint64_t stride = round_up(slot_bytes, wire::kSlotAlignment);
  uint64_t per = stride + sizeof(wire::SlotInfo);
  if (bytes <= 2 * kPage + per) return 0;
  uint64_t n = (bytes - 2 * kPage) / per;
  return static_cast<uint32_t>(std::min<uint64_t>(n, 0xfffffff0u));
}

Result<std::unique_ptr<Segment>> Segment::Create(const std::string& name, const Options& o) {
  if (o.slot_count == 0 || o.slot_bytes == 0) {
    return Status::InvalidArgument("segment needs at least one slot of nonzero size");
  }
  const uint64_t bytes = bytes_for(o);
  struct statvfs vfs;
  if (::statvfs("/dev/shm", &vfs) == 0) {
    uint64_t avail = uint64_t{vfs.f_bavail} * vfs.f_frsize;
    if (bytes > avail) {
      return Status::ResourceExhausted("segment of " + std::to_string(bytes >> 20) +
                                       " MiB does not fit in /dev/shm (" +
                                       std::to_string(avail >> 20) + " MiB free); lower --mem");
    }
  }
  std::unique_ptr<Segment> seg(new Segment());
  seg->impl_ = std::make_unique<Impl>();
  seg->name_ = name;
  seg->bytes_ = bytes;
  const mode_t mode = o.group_readable ? 0640 : 0600;
  try {
    bip::permissions perm(mode);
    seg->impl_->shm.emplace(bip::create_only, name.c_str(), bip::read_write, perm);
    int fd = seg->impl_->shm->get_mapping_handle().handle;
    // shm_open applies the umask; fchmod sets exactly the mode (Boost does too; be sure).
    if (::fchmod(fd, mode) != 0) {
      return Status::IoError("segment " + name + ": fchmod: " + std::strerror(errno));
    }
    if (o.group_readable && o.group != static_cast<gid_t>(-1) &&
        ::fchown(fd, static_cast<uid_t>(-1), o.group) != 0) {
      int e = errno;
      bip::shared_memory_object::remove(name.c_str());
      return Status::IoError("segment " + name + ": chown to group: " + std::strerror(e));
    }
    seg->impl_->shm->truncate(static_cast<bip::offset_t>(bytes));
    seg->impl_->region.emplace(*seg->impl_->shm, bip::read_write, 0, bytes);
  } catch (const bip::interprocess_exception& e) {
    if (seg->impl_->shm) bip::shared_memory_object::remove(name.c_str());
    seg->impl_->shm.reset();
    return Status::IoError("segment " + name + ": " + e.what());
  }
  seg->base_ = static_cast<uint8_t*>(seg->impl_->region->get_address());
  if (o.prefault) {
    auto t0 = std::chrono::steady_clock::now();
    prefault(seg->base_, bytes);
    seg->prefault_seconds_ =
        std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }
  auto* h = reinterpret_cast<wire::SegmentHeader*>(seg->base_);
  std::memset(h, 0, sizeof(*h));
  h->layout_version = wire::kSegmentLayoutVersion;
  h->header_bytes = wire::kSegmentHeaderBytes;
  h->segment_bytes = bytes;
  h->slot_info_offset = wire::kSegmentHeaderBytes;
  h->slots_offset = slots_offset_for(o.slot_count);
  h->slot_stride = round_up(o.slot_bytes, wire::kSlotAlignment);
  h->slot_count = o.slot_count;
  h->daemon_pid = static_cast<uint32_t>(::getpid());
  h->created_unix_ns = static_cast<uint64_t>(
      std::chrono::duration_cast<std::chrono::nanoseconds>(
          std::chrono::system_clock::now().time_since_epoch())
          .count());
  for (uint32_t i = 0; i < o.slot_count; ++i) {
    *seg->slot_info(i) = wire::SlotInfo{0, wire::kNoDataset, 0, 0};
  }
  // The magic goes last: a client that attaches early sees no magic and retries/fails.
  __atomic_thread_fence(__ATOMIC_RELEASE);
  std::memcpy(h->magic, wire::kSegmentMagic, sizeof(h->magic));
  return seg;
}

void Segment::begin_fill(uint32_t i) const {
  uint64_t* g = &slot_info(i)->generation;
  const uint64_t v = __atomic_load_n(g, __ATOMIC_RELAXED);
  __atomic_store_n(g, v + 1 + (v & 1), __ATOMIC_RELAXED);  // odd, and changed
  // Seqlock writer: the odd generation is visible before any byte of the new block.
  __atomic_thread_fence(__ATOMIC_RELEASE);
}

void Segment::end_fill(uint32_t i) const {
  uint64_t* g = &slot_info(i)->generation;
  // Release: the block's bytes and its SlotInfo fields before the even generation.
  const uint64_t v = __atomic_load_n(g, __ATOMIC_RELAXED);
  __atomic_store_n(g, v + 2 - (v & 1), __ATOMIC_RELEASE);  // even, and changed
}

void Segment::set_capacity(uint32_t lease_capacity, uint32_t connection_share) const {
  auto* h = reinterpret_cast<wire::SegmentHeader*>(base_);
  __atomic_store_n(&h->lease_capacity, lease_capacity, __ATOMIC_RELAXED);
  __atomic_store_n(&h->connection_share, connection_share, __ATOMIC_RELAXED);
}

Segment::~Segment() {
  if (!impl_) return;
  impl_->region.reset();
  if (impl_->shm) {
    impl_->shm.reset();
    bip::shared_memory_object::remove(name_.c_str());
  }
}

int remove_stale_segments(uid_t uid) {
  const std::string prefix = "voltreed-" + std::to_string(uid) + "-";
  DIR* d = ::opendir("/dev/shm");
  if (!d) return 0;
  int removed = 0;
  while (dirent* e = ::readdir(d)) {
    std::string n = e->d_name;
    if (n.compare(0, prefix.size(), prefix) != 0) continue;
    char* end = nullptr;
    long pid = std::strtol(n.c_str() + prefix.size(), &end, 10);
    if (!end || *end != '\0' || pid <= 0) continue;
    if (pid == ::getpid()) continue;
    if (::kill(static_cast<pid_t>(pid), 0) == 0 || errno == EPERM) continue;  // still runs
    struct stat st;
    std::string path = "/dev/shm/" + n;
    if (::stat(path.c_str(), &st) != 0 || st.st_uid != uid) continue;
    if (bip::shared_memory_object::remove(("/" + n).c_str())) ++removed;
  }
  ::closedir(d);
  return removed;
}

}  // namespace voltree::daemon
