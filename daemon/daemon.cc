#include "daemon/daemon.h"

#include <grp.h>
#include <unistd.h>

#include <cctype>
#include <cmath>
#include <cstdlib>
#include <thread>

#include <spdlog/spdlog.h>

#include "client/protocol.h"
#include "daemon/cache.h"
#include "daemon/catalogue.h"
#include "daemon/disk_tier.h"
#include "daemon/segment.h"
#include "daemon/server.h"
#include "daemon/workers.h"
#include "storage/secure_dir.h"

namespace voltree::daemon {

uint64_t default_mem_bytes() {
  long pages = ::sysconf(_SC_PHYS_PAGES), page = ::sysconf(_SC_PAGE_SIZE);
  uint64_t phys = pages > 0 && page > 0 ? uint64_t(pages) * uint64_t(page) : (8ull << 30);
  return std::clamp<uint64_t>(phys / 8, 64ull << 20, 16ull << 30);
}

std::string default_spill_dir() {
  if (const char* x = std::getenv("XDG_CACHE_HOME"); x && *x) {
    return std::string(x) + "/voltree/spill";
  }
  const char* home = std::getenv("HOME");
  return std::string(home && *home ? home : "/tmp") + "/.cache/voltree/spill";
}

struct Daemon::Parts {
  Catalogue catalogue;
  std::unique_ptr<Segment> segment;
  std::unique_ptr<DiskTier> disk;
  std::unique_ptr<WorkerPool> workers;
  std::unique_ptr<Server> server;
};

Status check_socket_free(const std::string& socket_path) {
  const std::string socket = socket_path.empty() ? client::wire::default_socket_path() : socket_path;
  // Before anything connects to it: a socket in another user's directory may be theirs.
  RETURN_IF_ERROR(check_socket_dir(socket));
  if (socket_in_use(socket)) {
    return Status::Unavailable(socket + " is taken: a program listens on it (another voltreed, or not a voltreed at "
                               "all); stop it or give another --socket");
  }
  return Status::Ok();
}

Result<std::unique_ptr<Daemon>> Daemon::Start(const DaemonOptions& o) {
  if (o.stores.empty()) return Status::InvalidArgument("no store to serve");
  RETURN_IF_ERROR(check_socket_free(o.socket_path));
  const std::string socket = o.socket_path.empty() ? client::wire::default_socket_path() : o.socket_path;
  std::unique_ptr<Daemon> d(new Daemon());
  d->parts_ = std::make_unique<Parts>();
  Parts& p = *d->parts_;

  for (const std::string& s : o.stores) {
    RETURN_IF_ERROR(p.catalogue.add(s, static_cast<size_t>(o.apron_cache_bytes)).WithContext("opening " + s));
    const Dataset* ds = p.catalogue.get(static_cast<uint32_t>(p.catalogue.size() - 1));
    spdlog::info("serving {} (dataset {}: {} {} blocks of {}, {} levels, {} bytes a block)",
                 ds->path, ds->id, ds->store->meta().dims.ToString(),
                 dtype_name(ds->store->meta().dtype), ds->store->meta().block.ToString(),
                 ds->store->layout().levels(), ds->block_bytes);
  }

  gid_t gid = static_cast<gid_t>(-1);
  if (!o.group.empty()) {
    group g{}, *res = nullptr;
    std::vector<char> buf(16384);
    if (::getgrnam_r(o.group.c_str(), &g, buf.data(), buf.size(), &res) != 0 || !res) {
      return Status::InvalidArgument("no such group: " + o.group);
    }
    gid = g.gr_gid;
  }

  if (int n = remove_stale_segments(::geteuid()); n > 0) {
    spdlog::info("removed {} segment(s) left by daemons that died", n);
  }
  // One slot size class per block size, all in chunks of one size (segment.h, SlotPlan).
  const SlotPlan plan = SlotPlan::For(p.catalogue.block_sizes());
  const uint64_t slot_bytes = p.catalogue.max_block_bytes();
  const uint64_t mem = o.mem_bytes ? o.mem_bytes : default_mem_bytes();
  const uint32_t chunks = Segment::chunks_for(mem, plan);
  if (chunks < 16) {
    return Status::InvalidArgument("--mem " + std::to_string(mem) + " holds " +
                                   std::to_string(chunks) + " blocks of " +
                                   std::to_string(slot_bytes) + " bytes; at least 16 needed");
  }
  p.catalogue.assign_classes(plan);
  Segment::Options so;
  so.plan = plan;
  so.chunk_count = chunks;
  so.group_readable = !o.group.empty();
  so.group = gid;
  so.prefault = o.prefault;
  ASSIGN_OR_RETURN(p.segment,
                   Segment::Create(client::wire::segment_name(::geteuid(), ::getpid()), so));
  std::string classes;
  for (uint32_t k = 0; k < plan.classes(); ++k) {
    classes += fmt::format("{}{} slots of {} bytes", k ? ", " : "",
                           uint64_t{chunks} * plan.per_chunk[k], plan.strides[k]);
  }
  spdlog::info("segment {}: {} chunks of {} bytes (as {}), {:.1f} MiB, pre-faulted in {:.2f} s",
               p.segment->name(), chunks, plan.chunk_bytes, classes,
               p.segment->bytes() / 1048576.0, p.segment->prefault_seconds());

  if (o.disk_bytes > 0) {
    DiskTier::Options dopt;
    dopt.dir = o.spill_dir.empty() ? default_spill_dir() : o.spill_dir;
    dopt.capacity_bytes = o.disk_bytes;
    dopt.payload_capacity = slot_bytes;
    dopt.lfu.log_factor = o.lfu_log_factor;
    auto disk = DiskTier::Open(dopt);
    if (!disk.ok() && o.disk_required) {
      return disk.status().WithContext("the disk tier (--disk, --spill-dir) in " + dopt.dir);
    } else if (!disk.ok()) {
      spdlog::error("disk tier {}: {}; running without one", dopt.dir, disk.status().ToString());
    } else if ((*disk)->slot_count() == 0 && o.disk_required) {
      return Status::InvalidArgument("--disk " + std::to_string(o.disk_bytes) + " holds no block of " +
                                     std::to_string(slot_bytes) + " bytes; give at least " +
                                     std::to_string((*disk)->slot_offset(1)) +
                                     " bytes, or --disk 0 for no disk tier");
    } else {
      p.disk = std::move(disk).value();
      const auto& r = p.disk->scan_report();
      spdlog::info("disk tier {}: {} slots, {} blocks kept from before{}{}", dopt.dir,
                   p.disk->slot_count(), r.valid,
                   r.bad_headers ? fmt::format(", {} bad headers dropped", r.bad_headers) : "",
                   r.reformatted ? " (new file)" : "");
    }
  }

  int workers = o.workers > 0 ? o.workers
                              : std::max(1, static_cast<int>(std::thread::hardware_concurrency()));
  p.workers = std::make_unique<WorkerPool>(workers, p.disk.get());

  ServerOptions sopt;
  sopt.socket_path = socket;
  sopt.group_access = !o.group.empty();
  sopt.group = gid;
  sopt.prefetch = o.prefetch;
  sopt.handshake_timeout_ms = std::max(o.handshake_timeout_ms, 1);
  sopt.max_connections_per_uid = std::max<uint32_t>(o.max_connections_per_uid, 1);
  sopt.max_output_total_bytes = static_cast<size_t>(std::max<uint64_t>(o.max_output_total_bytes, 1));
  Cache::Options copt;
  copt.lfu.log_factor = std::clamp<uint32_t>(o.lfu_log_factor, 1, kLfuMaxLogFactor);
  copt.decay_seconds = std::max<uint32_t>(o.decay_seconds, 1);
  // workers + 2 on the workers at once keeps a new, more urgent cut from waiting behind an
  // old queue; deeper queues let the workers announce completions together (WorkerPool:
  // a server round per ~200 us instead of per two rebuilds, 9-12% of the miss path's CPU
  // on this VM, docs/BENCHMARKS.md) at the price of up to 6 more rebuilds a worker before
  // such a cut starts. Each one in flight holds a slot and its parent's from the reserve
  // (Server), so a small cache keeps the short queue.
  const uint32_t w = static_cast<uint32_t>(workers);
  copt.max_inflight = w + 2 + std::min(6 * w, chunks / 128);
  copt.spread = workers > 1;
  p.server = std::make_unique<Server>(sopt, p.catalogue, *p.segment, p.disk.get(), *p.workers,
                                      copt);
  RETURN_IF_ERROR(p.server->listen());
  spdlog::info("listening on {} with {} workers", sopt.socket_path, workers);
  return d;
}

Daemon::~Daemon() {
  if (!parts_) return;
  Parts& p = *parts_;
  p.server.reset();  // closes connections, removes the socket
  if (p.workers) p.workers->stop();
  if (p.disk) {
    Status s = p.disk->flush();
    if (!s.ok()) spdlog::warn("disk tier flush: {}", s.ToString());
  }
  p.workers.reset();
  p.disk.reset();
  p.segment.reset();  // unlinks the segment
}

Status Daemon::run(int stop_fd) { return parts_->server->run(stop_fd); }

void Daemon::stop() { parts_->server->request_stop(); }

}  // namespace voltree::daemon
