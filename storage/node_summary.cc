#include "storage/node_summary.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#include <xxhash.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <limits>

#include "storage/output_path.h"

namespace voltree {

static_assert(std::endian::native == std::endian::little,
              "the summary file is read in place: little-endian hosts only");

namespace {

constexpr char kMagic[16] = "voltree-summary";
constexpr size_t kHeaderBytes = 64;

struct Header {
  char magic[16];
  uint32_t version, entry_bytes;
  uint64_t nodes, store_header_checksum;
  uint32_t flags, chunk_entries;
  uint64_t reserved;
  uint64_t checksum;  // of the 56 bytes before it
};
static_assert(sizeof(Header) == kHeaderBytes);

int64_t chunk_count(int64_t n) { return (n + kSummaryChunkEntries - 1) / kSummaryChunkEntries; }

size_t entries_offset(int64_t n) { return kHeaderBytes + static_cast<size_t>(chunk_count(n)) * 8; }

uint64_t chunk_checksum(const SummaryEntry* e, int64_t count) {
  return XXH3_64bits(e, static_cast<size_t>(count) * sizeof(SummaryEntry));
}

}  // namespace

float round_up_to_float(double x) {
  float f = static_cast<float>(x);
  if (static_cast<double>(f) < x) f = std::nextafter(f, std::numeric_limits<float>::infinity());
  return f;
}

// --- building --------------------------------------------------------------------------

SummaryBuilder::SummaryBuilder(const Layout& layout, const Quantizer& quantizer)
    : layout_(layout), quantizer_(quantizer) {
  const int64_t n = layout.node_count();
  entries_.reserve(n);
  node_min_.reserve(n);
  node_max_.reserve(n);
  mse_.reserve(n);
  snrmse_.reserve(n);
}

int64_t SummaryBuilder::bytes_for(int64_t n) {
  return n * static_cast<int64_t>(sizeof(SummaryEntry) + 4 * sizeof(double));
}

Status SummaryBuilder::add(NodeId id, const NodeRecord& r) {
  if (!entries_.empty() && id.raw() <= entries_.back().id)
    return Status::Internal(id.ToString() + ": nodes not in key order");
  SummaryEntry e;
  e.id = id.raw();
  e.mean_level = quantizer_.quantize(r.mean);
  // The record's subtree range, or its own [min, max] until finish() bounds the subtree.
  e.subtree_lo = r.has_ranges ? r.subtree_min : r.min;
  e.subtree_hi = r.has_ranges ? r.subtree_max : r.max;
  e.mse = r.mse;
  e.snrmse = r.snrmse;
  exact_ranges_ = exact_ranges_ && r.has_ranges;
  entries_.push_back(e);
  node_min_.push_back(r.min);
  node_max_.push_back(r.max);
  mse_.push_back(r.mse);
  snrmse_.push_back(r.snrmse);
  return Status::Ok();
}

int64_t SummaryBuilder::index_of(uint64_t raw) const {
  const auto it = std::lower_bound(entries_.begin(), entries_.end(), raw,
                                   [](const SummaryEntry& e, uint64_t v) { return e.id < v; });
  return it != entries_.end() && it->id == raw ? it - entries_.begin() : -1;
}

Status SummaryBuilder::finish() {
  const int64_t n = static_cast<int64_t>(entries_.size());
  if (n != layout_.node_count())
    return Status::Corruption(std::to_string(n) + " nodes, the layout has " + std::to_string(layout_.node_count()));
  exact_ranges_ = exact_ranges_ && n > 0;
  for (int64_t i = 0; i < n; ++i) {
    const NodeId id(entries_[i].id);
    if (!layout_.exists(id)) return Status::Corruption(id.ToString() + ": outside the layout");
    entries_[i].parent = id.level() == 0 ? -1 : static_cast<int32_t>(index_of(layout_.parent(id).raw()));
    if (id.level() > 0 && entries_[i].parent < 0) return Status::Corruption(id.ToString() + ": its parent has no record");
  }
  if (!exact_ranges_) {
    // Records without the subtree ranges (older stores): each brick bounded by the [min,
    // max] of its node and its 26 same-level neighbours (the apron's voxels lie in those
    // tiles or replicate the node's own edge), then united up the tree.
    for (int64_t i = 0; i < n; ++i) {
      const NodeId id(entries_[i].id);
      const Int3 p = id.position();
      double lo = node_min_[i], hi = node_max_[i];
      for (int dz = -1; dz <= 1; ++dz)
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx) {
            if (p.x + dx < 0 || p.y + dy < 0 || p.z + dz < 0) continue;
            const NodeId q = NodeId::Make(id.level(), p.x + dx, p.y + dy, p.z + dz);
            if (!layout_.exists(q)) continue;
            const int64_t k = index_of(q.raw());
            if (k < 0) continue;
            lo = std::min(lo, node_min_[k]);
            hi = std::max(hi, node_max_[k]);
          }
      entries_[i].subtree_lo = lo;
      entries_[i].subtree_hi = hi;
    }
    // Children have larger indices than their parents: one backward sweep.
    for (int64_t i = n - 1; i > 0; --i) {
      const int32_t q = entries_[i].parent;
      if (q < 0) continue;
      entries_[q].subtree_lo = std::min(entries_[q].subtree_lo, entries_[i].subtree_lo);
      entries_[q].subtree_hi = std::max(entries_[q].subtree_hi, entries_[i].subtree_hi);
    }
  }
  std::vector<double>().swap(node_min_);
  std::vector<double>().swap(node_max_);
  // The quantised ranges; an empty or non-finite range bounds nothing: the whole level span.
  for (SummaryEntry& e : entries_) {
    if (!(e.subtree_lo <= e.subtree_hi)) {
      e.range_lo = 0;
      e.range_hi = 255;
      continue;
    }
    e.range_lo = quantizer_.quantize(e.subtree_lo);
    e.range_hi = quantizer_.quantize(e.subtree_hi);
    if (e.range_lo > e.range_hi) std::swap(e.range_lo, e.range_hi);
  }
  // The largest gap between a parent's and a child's quantised mean over the subtree's pairs
  // (the luminance factor of Eqn 6 grows with it).
  for (int64_t i = n - 1; i > 0; --i) {
    const int32_t p = entries_[i].parent;
    if (p < 0) continue;
    const int gap = std::abs(static_cast<int>(entries_[p].mean_level) - static_cast<int>(entries_[i].mean_level));
    entries_[p].mean_gap = std::max({entries_[p].mean_gap, entries_[i].mean_gap, static_cast<uint8_t>(gap)});
  }
  // X of the data-space errors: Eqn 1 over the stored pair errors (the root's is no pair),
  // leaves 0, in ErrorModel::aggregate's order (a backward sweep).
  const int leaf = layout_.leaf_level();
  std::vector<double> sum(n), best(n);
  for (const bool mse : {true, false}) {
    const std::vector<double>& x = mse ? mse_ : snrmse_;
    std::fill(sum.begin(), sum.end(), 0.0);
    std::fill(best.begin(), best.end(), 0.0);
    for (int64_t i = n - 1; i >= 0; --i) {
      const int32_t p = entries_[i].parent;
      const double e = NodeId(entries_[i].id).level() == leaf ? 0.0 : sum[i] + best[i];
      (mse ? entries_[i].x_mse : entries_[i].x_snrmse) = round_up_to_float(e * kBoundMargin);
      if (p >= 0) {
        sum[p] += x[i];
        best[p] = std::max(best[p], e);
      }
    }
  }
  std::vector<double>().swap(mse_);
  std::vector<double>().swap(snrmse_);
  return Status::Ok();
}

Result<BuiltSummary> BuildSummary(const Store& store) {
  SummaryBuilder b(store.layout(), store.meta().quantizer);
  int64_t count = 0;
  Status st = store.for_each_node([&](NodeId id, const NodeRecord& r) -> Status {
    // The pass touches every pack's directory: its pages leave the RSS as it goes.
    if (++count % 1024 == 0) store.drop_mapped_pages();
    return b.add(id, r);
  });
  store.drop_mapped_pages();
  if (st.ok()) st = b.finish();
  if (!st.ok()) return st.WithContext(store.path());
  BuiltSummary out;
  out.exact_ranges = b.exact_ranges();
  out.entries = b.take();
  return out;
}

// --- the file --------------------------------------------------------------------------

Status WriteSummaryFile(const std::string& dir, uint64_t header_checksum, bool exact_ranges,
                        const std::vector<SummaryEntry>& entries) {
  namespace fs = std::filesystem;
  const std::string path = (fs::path(dir) / kSummaryFileName).string();
  const std::string partial = path + ".partial";
  const int64_t n = static_cast<int64_t>(entries.size());
  Header h{};
  std::memcpy(h.magic, kMagic, sizeof(kMagic));
  h.version = kSummaryVersion;
  h.entry_bytes = sizeof(SummaryEntry);
  h.nodes = static_cast<uint64_t>(n);
  h.store_header_checksum = header_checksum;
  h.flags = exact_ranges ? 1u : 0u;
  h.chunk_entries = kSummaryChunkEntries;
  h.checksum = XXH3_64bits(&h, offsetof(Header, checksum));
  std::vector<uint64_t> sums(static_cast<size_t>(chunk_count(n)));
  for (size_t c = 0; c < sums.size(); ++c) {
    const int64_t first = static_cast<int64_t>(c) * kSummaryChunkEntries;
    sums[c] = chunk_checksum(entries.data() + first, std::min<int64_t>(kSummaryChunkEntries, n - first));
  }
  // Only a regular file (or nothing) is replaced: a directory or a link there is the user's.
  RETURN_IF_ERROR(check_output_file(path, "the summary file"));
  ScopedFd f;
  f.fd = ::open(partial.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC | O_NOFOLLOW, 0644);
  if (f.fd < 0) return Status::IoError(partial + ": cannot create: " + std::strerror(errno));
  RETURN_IF_ERROR(write_all(f.fd, &h, sizeof(h), partial));
  RETURN_IF_ERROR(write_all(f.fd, sums.data(), sums.size() * 8, partial));
  RETURN_IF_ERROR(write_all(f.fd, entries.data(), entries.size() * sizeof(SummaryEntry), partial));
  if (::fsync(f.fd) != 0) return Status::IoError(partial + ": fsync failed: " + std::strerror(errno));
  ::close(f.fd);
  f.fd = -1;
  if (std::rename(partial.c_str(), path.c_str()) != 0) {
    const int e = errno;
    ::unlink(partial.c_str());
    return Status::IoError(path + ": rename failed: " + std::strerror(e));
  }
  return fsync_parent_dir(path);
}

SummaryMap::~SummaryMap() {
  if (map_) ::munmap(map_, map_bytes_);
}

Result<std::unique_ptr<SummaryMap>> SummaryMap::Open(const std::string& store_dir, uint64_t header_checksum,
                                                     int64_t node_count) {
  const std::string path = (std::filesystem::path(store_dir) / kSummaryFileName).string();
  ScopedFd f;
  f.fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (f.fd < 0) {
    if (errno == ENOENT) return Status::NotFound(path + ": no summary");
    return Status::IoError(path + ": " + std::strerror(errno));
  }
  struct stat st;
  if (::fstat(f.fd, &st) != 0) return Status::IoError(path + ": " + std::strerror(errno));
  const size_t size = static_cast<size_t>(st.st_size);
  if (size < kHeaderBytes) return Status::Corruption(path + ": too short for a summary");
  Header h;
  RETURN_IF_ERROR(read_all(f.fd, &h, sizeof(h), 0, path));
  if (std::memcmp(h.magic, kMagic, sizeof(kMagic)) != 0) return Status::Corruption(path + ": not a summary file");
  if (h.checksum != XXH3_64bits(&h, offsetof(Header, checksum)))
    return Status::Corruption(path + ": header checksum mismatch");
  if (h.version != kSummaryVersion || h.entry_bytes != sizeof(SummaryEntry) ||
      h.chunk_entries != kSummaryChunkEntries)
    return Status::Unsupported(path + ": summary version " + std::to_string(h.version) + " (this build reads " +
                               std::to_string(kSummaryVersion) + ")");
  if (h.store_header_checksum != header_checksum)
    return Status::Corruption(path + ": the summary of another store header");
  if (h.nodes != static_cast<uint64_t>(node_count))
    return Status::Corruption(path + ": " + std::to_string(h.nodes) + " nodes, the store has " +
                              std::to_string(node_count));
  const int64_t n = node_count;
  const size_t want = entries_offset(n) + static_cast<size_t>(n) * sizeof(SummaryEntry);
  if (size != want)
    return Status::Corruption(path + ": " + std::to_string(size) + " bytes, its header says " + std::to_string(want));
  // Every chunk against its checksum, read through a buffer: the check maps nothing.
  std::vector<uint64_t> sums(static_cast<size_t>(chunk_count(n)));
  RETURN_IF_ERROR(read_all(f.fd, sums.data(), sums.size() * 8, kHeaderBytes, path));
  std::vector<SummaryEntry> buffer(kSummaryChunkEntries);
  for (size_t c = 0; c < sums.size(); ++c) {
    const int64_t first = static_cast<int64_t>(c) * kSummaryChunkEntries;
    const int64_t count = std::min<int64_t>(kSummaryChunkEntries, n - first);
    RETURN_IF_ERROR(read_all(f.fd, buffer.data(), static_cast<size_t>(count) * sizeof(SummaryEntry),
                             static_cast<off_t>(entries_offset(n) + static_cast<size_t>(first) * sizeof(SummaryEntry)),
                             path));
    if (chunk_checksum(buffer.data(), count) != sums[c])
      return Status::Corruption(path + ": checksum mismatch in entries " + std::to_string(first) + ".." +
                                std::to_string(first + count - 1));
  }
  ::posix_fadvise(f.fd, 0, 0, POSIX_FADV_RANDOM);
  void* m = ::mmap(nullptr, size, PROT_READ, MAP_SHARED, f.fd, 0);
  if (m == MAP_FAILED) return Status::IoError(path + ": mmap failed: " + std::strerror(errno));
  // The cut reaches scattered nodes: no read-ahead around each fault.
  ::madvise(m, size, MADV_RANDOM);
  std::unique_ptr<SummaryMap> s(new SummaryMap());
  s->map_ = m;
  s->map_bytes_ = size;
  s->entries_ = reinterpret_cast<const SummaryEntry*>(static_cast<const char*>(m) + entries_offset(n));
  s->count_ = n;
  s->exact_ranges_ = (h.flags & 1u) != 0;
  return s;
}

}  // namespace voltree
