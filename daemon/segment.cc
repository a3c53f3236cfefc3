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
#include <cstdio>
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

SlotPlan SlotPlan::For(const std::vector<uint64_t>& block_bytes) {
  SlotPlan p;
  for (uint64_t b : block_bytes) p.strides.push_back(round_up(std::max<uint64_t>(b, 1), wire::kSlotAlignment));
  std::sort(p.strides.begin(), p.strides.end());
  p.strides.erase(std::unique(p.strides.begin(), p.strides.end()), p.strides.end());
  if (p.strides.empty()) return p;
  // More sizes than classes: the class closest to the next larger one goes into it.
  while (p.strides.size() > wire::kMaxSlotClasses) {
    size_t merge = 0;
    for (size_t i = 1; i + 1 < p.strides.size(); ++i) {
      if (p.strides[i + 1] * p.strides[merge] < p.strides[merge + 1] * p.strides[i]) merge = i;
    }
    p.strides.erase(p.strides.begin() + static_cast<std::ptrdiff_t>(merge));
  }
  // The chunk: m largest slots (m <= 8), or that rounded up to a multiple of a smaller
  // stride, whichever wastes least of a chunk in the class that fits it worst; the smallest
  // chunk within 2 % waste (one class: the largest stride, no waste).
  const uint64_t largest = p.strides.back();
  auto waste = [&p](uint64_t c) {
    double w = 0;
    for (uint64_t s : p.strides) w = std::max(w, static_cast<double>(c % s) / static_cast<double>(c));
    return w;
  };
  std::vector<uint64_t> candidates;
  for (uint64_t m = 1; m <= 8; ++m) {
    candidates.push_back(m * largest);
    for (uint64_t s : p.strides) candidates.push_back(round_up(m * largest, s));
  }
  std::sort(candidates.begin(), candidates.end());
  uint64_t best = candidates.front();
  for (uint64_t c : candidates) {
    if (waste(c) <= 0.02) {
      best = c;
      break;
    }
    if (waste(c) < waste(best)) best = c;
  }
  p.chunk_bytes = best;
  for (uint64_t s : p.strides) {
    p.per_chunk.push_back(static_cast<uint32_t>(best / s));
    p.costs.push_back(best / p.per_chunk.back());
  }
  return p;
}

uint32_t SlotPlan::class_for(uint64_t bytes) const {
  for (uint32_t k = 0; k < classes(); ++k) {
    if (strides[k] >= bytes) return k;
  }
  return classes();
}

namespace {
SlotPlan plan_of(const Segment::Options& o, uint32_t* chunks) {
  if (!o.plan.strides.empty()) {
    *chunks = o.chunk_count;
    return o.plan;
  }
  *chunks = o.slot_count;
  return SlotPlan::For({std::max<uint64_t>(o.slot_bytes, 1)});
}
}  // namespace

uint64_t Segment::bytes_for(const Options& o) {
  uint32_t chunks = 0;
  const SlotPlan p = plan_of(o, &chunks);
  return round_up(slots_offset_for(chunks * p.ids_per_chunk()) + p.chunk_bytes * chunks, kPage);
}

uint32_t Segment::chunks_for(uint64_t bytes, const SlotPlan& p) {
  if (p.strides.empty()) return 0;
  uint64_t per = p.chunk_bytes + uint64_t{p.ids_per_chunk()} * sizeof(wire::SlotInfo);
  if (bytes <= 2 * kPage + per) return 0;
  uint64_t n = (bytes - 2 * kPage) / per;
  return static_cast<uint32_t>(std::min<uint64_t>(n, 0xfffffff0u / p.ids_per_chunk()));
}

Result<std::unique_ptr<Segment>> Segment::Create(const std::string& name, const Options& o) {
  uint32_t chunks = 0;
  const SlotPlan plan = plan_of(o, &chunks);
  if (chunks == 0 || plan.strides.empty() || (o.slot_bytes == 0 && o.plan.strides.empty()) ||
      plan.classes() > wire::kMaxSlotClasses) {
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
  const uint32_t ids = chunks * plan.ids_per_chunk();
  h->slots_offset = slots_offset_for(ids);
  h->slot_stride = plan.strides.back();
  h->slot_count = ids;
  h->chunk_bytes = plan.chunk_bytes;
  h->chunk_count = chunks;
  h->slots_per_chunk_max = plan.ids_per_chunk();
  h->class_count = plan.classes();
  for (uint32_t k = 0; k < plan.classes(); ++k) {
    h->classes[k].stride = plan.strides[k];
    h->classes[k].per_chunk = plan.per_chunk[k];
  }
  seg->plan_ = plan;
  h->daemon_pid = static_cast<uint32_t>(::getpid());
  h->created_unix_ns = static_cast<uint64_t>(
      std::chrono::duration_cast<std::chrono::nanoseconds>(
          std::chrono::system_clock::now().time_since_epoch())
          .count());
  // No block anywhere; each id's offset as if its chunk held the largest class (a chunk's
  // class is set when it is first used: slot_table.h).
  const uint32_t largest = plan.classes() - 1, per = plan.ids_per_chunk();
  for (uint32_t i = 0; i < ids; ++i) {
    const uint32_t j = i % per;
    const uint64_t off = seg->offset_of(i / per, j < plan.per_chunk[largest] ? j : 0, largest);
    *seg->slot_info(i) = wire::SlotInfo{0, wire::kNoDataset, 0, 0, off};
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

void Segment::set_capacity(uint64_t lease_capacity_bytes, uint64_t connection_share_bytes) const {
  auto* h = reinterpret_cast<wire::SegmentHeader*>(base_);
  const uint64_t chunk = plan_.chunk_bytes;
  __atomic_store_n(&h->lease_capacity_bytes, lease_capacity_bytes, __ATOMIC_RELAXED);
  __atomic_store_n(&h->connection_share_bytes, connection_share_bytes, __ATOMIC_RELAXED);
  __atomic_store_n(&h->lease_capacity, static_cast<uint32_t>(lease_capacity_bytes / chunk), __ATOMIC_RELAXED);
  __atomic_store_n(&h->connection_share, static_cast<uint32_t>(connection_share_bytes / chunk), __ATOMIC_RELAXED);
}

Segment::~Segment() {
  if (!impl_) return;
  impl_->region.reset();
  if (impl_->shm) {
    impl_->shm.reset();
    bip::shared_memory_object::remove(name_.c_str());
  }
}

namespace {
// Whether `pid` runs: not a process that is gone, nor a zombie (killed, not yet reaped by
// its parent: the segment stayed while a shell that had `kill -9`ed a background daemon
// had not waited for it). A PID another program took since is taken as alive: removing a
// running daemon's segment (a binary of another name) would cut off its clients.
bool daemon_alive(pid_t pid) {
  if (::kill(pid, 0) != 0 && errno != EPERM) return false;
  const std::string proc = "/proc/" + std::to_string(pid);
  if (FILE* f = std::fopen((proc + "/stat").c_str(), "r")) {
    // "PID (COMM) STATE ...": the state follows the last ')'.
    char buf[512];
    const size_t n = std::fread(buf, 1, sizeof buf - 1, f);
    std::fclose(f);
    buf[n] = '\0';
    const char* close = std::strrchr(buf, ')');
    if (close && close[1] == ' ' && (close[2] == 'Z' || close[2] == 'X')) return false;
  }
  return true;
}
}  // namespace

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
    if (daemon_alive(static_cast<pid_t>(pid))) continue;
    struct stat st;
    std::string path = "/dev/shm/" + n;
    if (::stat(path.c_str(), &st) != 0 || st.st_uid != uid) continue;
    if (bip::shared_memory_object::remove(("/" + n).c_str())) ++removed;
  }
  ::closedir(d);
  return removed;
}

}  // namespace voltree::daemon
