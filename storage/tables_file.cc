#include "storage/tables_file.h"

#include <fcntl.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#include <xxhash.h>

#include <algorithm>
#include <bit>
#include <cerrno>
#include <cstddef>
#include <cstring>
#include <filesystem>
#include <limits>

#include "storage/output_path.h"

namespace voltree {

static_assert(std::endian::native == std::endian::little,
              "the tables file is read in place: little-endian hosts only");

namespace {

constexpr char kMagic[16] = "voltree-tables\0";
constexpr size_t kHeaderBytes = 128;

struct Header {
  char magic[16];
  uint32_t version, chunk_nodes;
  uint64_t nodes, store_header_checksum, file_bytes, directory_checksum;
  uint64_t bounds_offset, bounds_count;
  uint32_t bounds_metric, bounds_width;
  uint64_t bounds_checksum;
  char reserved[32];
  uint64_t checksum;  // of the 120 bytes before it
};
static_assert(sizeof(Header) == kHeaderBytes);

int64_t chunk_count(int64_t n) { return (n + kTablesChunkNodes - 1) / kTablesChunkNodes; }

int64_t nodes_of_chunk(int64_t c, int64_t n) {
  return std::min<int64_t>(kTablesChunkNodes, n - c * int64_t{kTablesChunkNodes});
}

size_t padded8(size_t n) { return (n + 7) & ~size_t{7}; }

// A chunk of k nodes: valid voxels, the three starts arrays, then the cells and bins.
size_t chunk_bytes(int64_t k, uint64_t cells, uint64_t marginal, uint64_t hist) {
  return padded8(static_cast<size_t>(k) * 8 + static_cast<size_t>(k + 1) * 3 * 4 +
                 static_cast<size_t>(cells + marginal + hist) * 4);
}

size_t directory_offset() { return kHeaderBytes; }
size_t chunks_offset(int64_t chunks) { return kHeaderBytes + static_cast<size_t>(chunks) * sizeof(TablesChunkEntry); }

// The pieces of chunk `base` of k nodes.
struct ChunkParts {
  const uint64_t* valid;
  const uint32_t *cell_start, *marginal_start, *hist_start;
  const TableCell* cells;
  const TableBin *marginal, *hist;
};

ChunkParts parts_of(const char* base, int64_t k, const TablesChunkEntry& e) {
  ChunkParts p;
  p.valid = reinterpret_cast<const uint64_t*>(base);
  p.cell_start = reinterpret_cast<const uint32_t*>(base + k * 8);
  p.marginal_start = p.cell_start + (k + 1);
  p.hist_start = p.marginal_start + (k + 1);
  p.cells = reinterpret_cast<const TableCell*>(p.hist_start + (k + 1));
  p.marginal = reinterpret_cast<const TableBin*>(p.cells + e.cells);
  p.hist = p.marginal + e.marginal;
  return p;
}

}  // namespace

// --- writing ---------------------------------------------------------------------------

TablesFileWriter::~TablesFileWriter() {
  if (fd_ >= 0) ::close(fd_);
  if (!done_ && !partial_.empty()) ::unlink(partial_.c_str());
}

Result<std::unique_ptr<TablesFileWriter>> TablesFileWriter::Create(const std::string& dir, uint64_t header_checksum,
                                                                   int64_t node_count) {
  std::unique_ptr<TablesFileWriter> w(new TablesFileWriter());
  w->path_ = (std::filesystem::path(dir) / kTablesFileName).string();
  // Only a regular file (or nothing) is replaced: a directory or a link there is the user's.
  RETURN_IF_ERROR(check_output_file(w->path_, "the tables file"));
  const std::string partial = w->path_ + ".partial";
  RETURN_IF_ERROR(remove_stale_partial_file(partial));
  ASSIGN_OR_RETURN(w->fd_, create_exclusive(partial));
  w->partial_ = partial;
  w->header_checksum_ = header_checksum;
  w->nodes_ = node_count;
  w->dir_.resize(static_cast<size_t>(chunk_count(node_count)));
  // The header and the directory are written last, over these zeros.
  const std::vector<char> zeros(chunks_offset(chunk_count(node_count)), 0);
  RETURN_IF_ERROR(write_all(w->fd_, zeros.data(), zeros.size(), partial));
  w->offset_ = static_cast<int64_t>(zeros.size());
  return w;
}

Status TablesFileWriter::add_chunk(const std::vector<NodeTablesRef>& nodes) {
  const int64_t c = static_cast<int64_t>(added_ / kTablesChunkNodes);
  if (added_ >= nodes_ || static_cast<int64_t>(nodes.size()) != nodes_of_chunk(c, nodes_))
    return Status::InvalidArgument(path_ + ": chunk " + std::to_string(c) + " of the wrong size");
  const int64_t k = static_cast<int64_t>(nodes.size());
  uint64_t cells = 0, marginal = 0, hist = 0;
  for (const NodeTablesRef& r : nodes) {
    cells += static_cast<uint64_t>(r.cells_end - r.cells);
    marginal += static_cast<uint64_t>(r.marginal_end - r.marginal);
    hist += static_cast<uint64_t>(r.hist_end - r.hist);
  }
  constexpr uint64_t kMax = std::numeric_limits<uint32_t>::max();
  if (cells > kMax || marginal > kMax || hist > kMax)
    return Status::InvalidArgument(path_ + ": chunk " + std::to_string(c) + " holds more than 2^32 cells");
  const size_t bytes = chunk_bytes(k, cells, marginal, hist);
  buffer_.assign(bytes, 0);
  TablesChunkEntry e{static_cast<uint64_t>(offset_), bytes, static_cast<uint32_t>(cells),
                     static_cast<uint32_t>(marginal), static_cast<uint32_t>(hist), 0, 0};
  // The parts, written through the same layout the reader uses.
  ChunkParts p = parts_of(buffer_.data(), k, e);
  auto* valid = const_cast<uint64_t*>(p.valid);
  auto* cs = const_cast<uint32_t*>(p.cell_start);
  auto* ms = const_cast<uint32_t*>(p.marginal_start);
  auto* hs = const_cast<uint32_t*>(p.hist_start);
  auto* cell_out = const_cast<TableCell*>(p.cells);
  auto* marginal_out = const_cast<TableBin*>(p.marginal);
  auto* hist_out = const_cast<TableBin*>(p.hist);
  uint32_t ci = 0, mi = 0, hi = 0;
  for (int64_t j = 0; j < k; ++j) {
    const NodeTablesRef& r = nodes[static_cast<size_t>(j)];
    valid[j] = r.valid_voxels;
    cs[j] = ci, ms[j] = mi, hs[j] = hi;
    const auto nc = static_cast<uint32_t>(r.cells_end - r.cells);
    const auto nm = static_cast<uint32_t>(r.marginal_end - r.marginal);
    const auto nh = static_cast<uint32_t>(r.hist_end - r.hist);
    if (nc > 0) std::memcpy(cell_out + ci, r.cells, nc * sizeof(TableCell));
    if (nm > 0) std::memcpy(marginal_out + mi, r.marginal, nm * sizeof(TableBin));
    if (nh > 0) std::memcpy(hist_out + hi, r.hist, nh * sizeof(TableBin));
    ci += nc, mi += nm, hi += nh;
  }
  cs[k] = ci, ms[k] = mi, hs[k] = hi;
  e.checksum = XXH3_64bits(buffer_.data(), bytes);
  RETURN_IF_ERROR(write_all(fd_, buffer_.data(), bytes, partial_));
  dir_[static_cast<size_t>(c)] = e;
  offset_ += static_cast<int64_t>(bytes);
  added_ += k;
  return Status::Ok();
}

Status TablesFileWriter::add_bounds(uint32_t metric, uint32_t per_node, const std::vector<float>& bounds) {
  if (added_ != nodes_ || bounds_offset_ != 0 || per_node == 0 ||
      bounds.size() != static_cast<size_t>(nodes_) * per_node)
    return Status::InvalidArgument(path_ + ": bounds of the wrong size, or before the last chunk");
  const size_t bytes = bounds.size() * sizeof(float);
  RETURN_IF_ERROR(write_all(fd_, bounds.data(), bytes, partial_));
  bounds_offset_ = static_cast<uint64_t>(offset_);
  bounds_count_ = bounds.size();
  bounds_metric_ = metric;
  bounds_width_ = per_node;
  bounds_checksum_ = XXH3_64bits(bounds.data(), bytes);
  offset_ += static_cast<int64_t>(bytes);
  // The file stays a multiple of 8 bytes.
  if (const size_t pad = padded8(static_cast<size_t>(offset_)) - static_cast<size_t>(offset_); pad > 0) {
    const char zeros[8] = {};
    RETURN_IF_ERROR(write_all(fd_, zeros, pad, partial_));
    offset_ += static_cast<int64_t>(pad);
  }
  return Status::Ok();
}

Status TablesFileWriter::finish() {
  if (added_ != nodes_)
    return Status::Internal(path_ + ": " + std::to_string(added_) + " of " + std::to_string(nodes_) + " nodes added");
  Header h{};
  std::memcpy(h.magic, kMagic, sizeof(kMagic));
  h.version = kTablesVersion;
  h.chunk_nodes = kTablesChunkNodes;
  h.nodes = static_cast<uint64_t>(nodes_);
  h.store_header_checksum = header_checksum_;
  h.file_bytes = static_cast<uint64_t>(offset_);
  h.directory_checksum = XXH3_64bits(dir_.data(), dir_.size() * sizeof(TablesChunkEntry));
  h.bounds_offset = bounds_offset_;
  h.bounds_count = bounds_count_;
  h.bounds_metric = bounds_metric_;
  h.bounds_width = bounds_width_;
  h.bounds_checksum = bounds_checksum_;
  h.checksum = XXH3_64bits(&h, offsetof(Header, checksum));
  if (::pwrite(fd_, dir_.data(), dir_.size() * sizeof(TablesChunkEntry), directory_offset()) !=
          static_cast<ssize_t>(dir_.size() * sizeof(TablesChunkEntry)) ||
      ::pwrite(fd_, &h, sizeof(h), 0) != static_cast<ssize_t>(sizeof(h)))
    return Status::IoError(partial_ + ": write failed: " + std::strerror(errno));
  if (::fsync(fd_) != 0) return Status::IoError(partial_ + ": fsync failed: " + std::strerror(errno));
  ::close(fd_);
  fd_ = -1;
  if (std::rename(partial_.c_str(), path_.c_str()) != 0)
    return Status::IoError(path_ + ": rename failed: " + std::strerror(errno));
  done_ = true;
  return fsync_parent_dir(path_);
}

// --- reading ---------------------------------------------------------------------------

TablesMap::~TablesMap() {
  if (map_) ::munmap(map_, map_bytes_);
}

Result<std::unique_ptr<TablesMap>> TablesMap::Open(const std::string& store_dir, uint64_t header_checksum,
                                                   int64_t node_count) {
  const std::string path = (std::filesystem::path(store_dir) / kTablesFileName).string();
  ScopedFd f(::open(path.c_str(), O_RDONLY | O_CLOEXEC));
  if (f.fd < 0) {
    if (errno == ENOENT) return Status::NotFound(path + ": no tables file");
    return Status::IoError(path + ": " + std::strerror(errno));
  }
  struct stat st;
  if (::fstat(f.fd, &st) != 0) return Status::IoError(path + ": " + std::strerror(errno));
  if (!S_ISREG(st.st_mode)) return Status::Corruption(path + ": not a regular file");
  const size_t size = static_cast<size_t>(st.st_size);
  if (size < kHeaderBytes) return Status::Corruption(path + ": too short for a tables file");
  Header h;
  RETURN_IF_ERROR(read_all(f.fd, &h, sizeof(h), 0, path));
  if (std::memcmp(h.magic, kMagic, sizeof(kMagic)) != 0) return Status::Corruption(path + ": not a tables file");
  if (h.checksum != XXH3_64bits(&h, offsetof(Header, checksum)))
    return Status::Corruption(path + ": header checksum mismatch");
  if (h.version != kTablesVersion || h.chunk_nodes != kTablesChunkNodes)
    return Status::Unsupported(path + ": tables file version " + std::to_string(h.version) + " (this build reads " +
                               std::to_string(kTablesVersion) + ")");
  if (h.store_header_checksum != header_checksum)
    return Status::Corruption(path + ": the tables of another store header (`voltree summarize --tables --force` "
                                     "writes this store's)");
  if (h.nodes != static_cast<uint64_t>(node_count))
    return Status::Corruption(path + ": " + std::to_string(h.nodes) + " nodes, the store has " +
                              std::to_string(node_count));
  const int64_t chunks = chunk_count(node_count);
  if (h.file_bytes != size || size < chunks_offset(chunks))
    return Status::Corruption(path + ": " + std::to_string(size) + " bytes, its header says " +
                              std::to_string(h.file_bytes));
  std::unique_ptr<TablesMap> m(new TablesMap());
  m->path_ = path;
  m->count_ = node_count;
  m->chunks_.resize(static_cast<size_t>(chunks));
  RETURN_IF_ERROR(read_all(f.fd, m->chunks_.data(), m->chunks_.size() * sizeof(TablesChunkEntry),
                           static_cast<off_t>(directory_offset()), path));
  if (XXH3_64bits(m->chunks_.data(), m->chunks_.size() * sizeof(TablesChunkEntry)) != h.directory_checksum)
    return Status::Corruption(path + ": chunk directory checksum mismatch");
  // Each chunk where the directory says, of the size its counts make, inside the file.
  for (int64_t c = 0; c < chunks; ++c) {
    const TablesChunkEntry& e = m->chunks_[static_cast<size_t>(c)];
    const size_t want = chunk_bytes(nodes_of_chunk(c, node_count), e.cells, e.marginal, e.hist);
    if (e.offset % 8 != 0 || e.offset < chunks_offset(chunks) || e.bytes != want || e.offset > size ||
        e.bytes > size - e.offset)
      return Status::Corruption(path + ": chunk " + std::to_string(c) + " lies outside the file");
  }
  if (h.bounds_offset != 0) {
    if (h.bounds_offset % 4 != 0 || h.bounds_offset < chunks_offset(chunks) || h.bounds_width == 0 ||
        h.bounds_count != static_cast<uint64_t>(node_count) * h.bounds_width || h.bounds_offset > size ||
        h.bounds_count > (size - h.bounds_offset) / sizeof(float))
      return Status::Corruption(path + ": the bounds section lies outside the file");
    m->bounds_offset_ = h.bounds_offset;
    m->bounds_count_ = h.bounds_count;
    m->bounds_metric_ = h.bounds_metric;
    m->bounds_width_ = h.bounds_width;
    m->bounds_checksum_ = h.bounds_checksum;
  }
  m->state_ = std::make_unique<std::atomic<uint8_t>[]>(static_cast<size_t>(chunks));
  for (int64_t c = 0; c < chunks; ++c) m->state_[static_cast<size_t>(c)].store(0, std::memory_order_relaxed);
  void* p = ::mmap(nullptr, size, PROT_READ, MAP_SHARED, f.fd, 0);
  if (p == MAP_FAILED) return Status::IoError(path + ": mmap failed: " + std::strerror(errno));
  m->map_ = p;
  m->map_bytes_ = size;
  return m;
}

Status TablesMap::check_chunk(size_t c) const {
  const TablesChunkEntry& e = chunks_[c];
  const char* base = static_cast<const char*>(map_) + e.offset;
  const std::string where = path_ + ": chunk " + std::to_string(c) + " (nodes " +
                            std::to_string(c * kTablesChunkNodes) + "..)";
  if (XXH3_64bits(base, e.bytes) != e.checksum) return Status::Corruption(where + ": checksum mismatch");
  const int64_t k = nodes_of_chunk(static_cast<int64_t>(c), count_);
  const ChunkParts p = parts_of(base, k, e);
  const uint32_t* starts[3] = {p.cell_start, p.marginal_start, p.hist_start};
  const uint32_t ends[3] = {e.cells, e.marginal, e.hist};
  for (int a = 0; a < 3; ++a) {
    if (starts[a][0] != 0 || starts[a][k] != ends[a]) return Status::Corruption(where + ": starts do not add up");
    for (int64_t j = 0; j < k; ++j)
      if (starts[a][j] > starts[a][j + 1]) return Status::Corruption(where + ": starts out of order");
  }
  return Status::Ok();
}

bool TablesMap::node(int64_t i, NodeTablesRef* out, std::string* why) const {
  const size_t c = static_cast<size_t>(i / kTablesChunkNodes);
  uint8_t s = state_[c].load(std::memory_order_acquire);
  if (s == 0) {
    // Two threads may check the same chunk at once; both find the same answer, one reports it.
    Status st = check_chunk(c);
    uint8_t expected = 0;
    if (state_[c].compare_exchange_strong(expected, st.ok() ? 1 : 2, std::memory_order_acq_rel) && !st.ok() && why)
      *why = st.ToString();
    s = st.ok() ? 1 : 2;
  }
  if (s != 1) return false;
  const TablesChunkEntry& e = chunks_[c];
  const int64_t k = nodes_of_chunk(static_cast<int64_t>(c), count_);
  const ChunkParts p = parts_of(static_cast<const char*>(map_) + e.offset, k, e);
  const int64_t j = i - static_cast<int64_t>(c) * kTablesChunkNodes;
  out->valid_voxels = p.valid[j];
  out->cells = p.cells + p.cell_start[j], out->cells_end = p.cells + p.cell_start[j + 1];
  out->marginal = p.marginal + p.marginal_start[j], out->marginal_end = p.marginal + p.marginal_start[j + 1];
  out->hist = p.hist + p.hist_start[j], out->hist_end = p.hist + p.hist_start[j + 1];
  return true;
}

const float* TablesMap::bounds(uint32_t metric, uint32_t per_node, std::string* why) const {
  if (bounds_offset_ == 0 || metric != bounds_metric_ || per_node != bounds_width_) return nullptr;
  const auto* p = reinterpret_cast<const float*>(static_cast<const char*>(map_) + bounds_offset_);
  uint8_t s = bounds_state_.load(std::memory_order_acquire);
  if (s == 0) {
    const bool good = XXH3_64bits(p, bounds_count_ * sizeof(float)) == bounds_checksum_;
    uint8_t expected = 0;
    if (bounds_state_.compare_exchange_strong(expected, good ? 1 : 2, std::memory_order_acq_rel) && !good && why)
      *why = path_ + ": the bounds section: checksum mismatch";
    s = good ? 1 : 2;
  }
  return s == 1 ? p : nullptr;
}

Status TablesMap::check_all() const {
  const uintptr_t page = static_cast<uintptr_t>(::sysconf(_SC_PAGESIZE));
  for (size_t c = 0; c < chunks_.size(); ++c) {
    Status st = check_chunk(c);
    if (!st.ok()) return st;
    // The pages read for the check leave this process's map again (they stay in the page
    // cache): a check of the whole file must not hold all of it in the RSS.
    const uintptr_t begin = reinterpret_cast<uintptr_t>(map_) + chunks_[c].offset;
    const uintptr_t from = begin & ~(page - 1), to = begin + chunks_[c].bytes;
    ::madvise(reinterpret_cast<void*>(from), to - from, MADV_DONTNEED);
  }
  if (bounds_offset_ != 0 && bounds(bounds_metric_, bounds_width_) == nullptr)
    return Status::Corruption(path_ + ": the bounds section: checksum mismatch");
  return Status::Ok();
}

}  // namespace voltree
