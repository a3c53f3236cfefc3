#include "mpi/import_farm.h"

#include <fcntl.h>
#include <signal.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <unistd.h>
#include <xxhash.h>

#include <algorithm>
#include <bit>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <sstream>

#include "mpi/mpi_util.h"
#include "storage/import_parts.h"
#include "storage/store.h"
#include "storage/synth.h"

namespace voltree::mpi {
namespace fs = std::filesystem;
namespace {

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

constexpr char kSlabMagic[8] = {'V', 'T', 'S', 'L', 'A', 'B', '0', '1'};
constexpr char kShardMagic[8] = {'V', 'T', 'S', 'H', 'A', 'R', 'D', '1'};

std::string numbered(const std::string& dir, const char* kind, int64_t i) {
  char name[32];
  std::snprintf(name, sizeof(name), "%s-%06lld", kind, static_cast<long long>(i));
  return dir + "/" + name;
}

// Writes `bytes` to PATH.partial, then renames it to PATH: PATH exists only complete.
Status write_whole(const std::string& path, const std::string& bytes) {
  const std::string partial = path + ".partial";
  FILE* f = std::fopen(partial.c_str(), "wb");
  if (!f) return Status::IoError(partial + ": " + std::strerror(errno));
  const bool wrote = std::fwrite(bytes.data(), 1, bytes.size(), f) == bytes.size();
  if (std::fclose(f) != 0 || !wrote) return Status::IoError(partial + ": write failed (disk full?)");
  if (std::rename(partial.c_str(), path.c_str()) != 0) return Status::IoError(path + ": rename failed");
  return Status::Ok();
}

Result<std::string> read_whole(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return Status::IoError(path + ": cannot open");
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

void put_u64(std::string* s, uint64_t v) { s->append(reinterpret_cast<const char*>(&v), 8); }
void put_bytes(std::string* s, const std::string& b) {
  const uint32_t n = static_cast<uint32_t>(b.size());
  s->append(reinterpret_cast<const char*>(&n), 4);
  s->append(b);
}
// A reader over a checksummed file's bytes; any overrun makes ok false.
struct Cursor {
  const std::string& s;
  size_t at = 0;
  bool ok = true;
  uint64_t u64() {
    uint64_t v = 0;
    if (at + 8 > s.size()) return ok = false, 0;
    std::memcpy(&v, s.data() + at, 8);
    at += 8;
    return v;
  }
  std::string bytes() {
    uint32_t n = 0;
    if (at + 4 > s.size()) return ok = false, std::string();
    std::memcpy(&n, s.data() + at, 4);
    at += 4;
    if (at + n > s.size()) return ok = false, std::string();
    std::string b = s.substr(at, n);
    at += n;
    return b;
  }
};
// magic, payload, XXH3-64 of magic and payload.
std::string seal(const char magic[8], const std::string& payload) {
  std::string s(magic, 8);
  s += payload;
  put_u64(&s, XXH3_64bits(s.data(), s.size()));
  return s;
}
bool unseal(const char magic[8], const std::string& s, std::string* payload) {
  if (s.size() < 16 || std::memcmp(s.data(), magic, 8) != 0) return false;
  uint64_t sum = 0;
  std::memcpy(&sum, s.data() + s.size() - 8, 8);
  if (XXH3_64bits(s.data(), s.size() - 8) != sum) return false;
  *payload = s.substr(8, s.size() - 16);
  return true;
}

// The task counter: one int64 in rank 0's window, advanced atomically by any rank.
class TaskCounter {
 public:
  TaskCounter() {
    MPI_Win_allocate(rank() == 0 ? sizeof(int64_t) : 0, sizeof(int64_t), MPI_INFO_NULL, MPI_COMM_WORLD, &base_, &win_);
    if (rank() == 0) *base_ = 0;
    barrier_sleeping();
    MPI_Win_lock_all(0, win_);
  }
  ~TaskCounter() {
    MPI_Win_unlock_all(win_);
    barrier_sleeping();  // MPI_Win_free waits for every rank, spinning: meet first
    MPI_Win_free(&win_);
  }
  int64_t next() {
    const int64_t one = 1;
    int64_t old = 0;
    MPI_Fetch_and_op(&one, &old, MPI_INT64_T, 0, 0, MPI_SUM, win_);
    MPI_Win_flush(0, win_);
    return old;
  }

 private:
  MPI_Win win_;
  int64_t* base_ = nullptr;
};

// The plan every rank derives from the options and the input's info.
struct Plan {
  VolumeInfo info;
  Layout layout;
  int split = 0;
  Dims3 split_grid;
  int64_t subtrees = 0, slabs = 0, slab_planes = 0;
  std::vector<int64_t> brick_offset;  // bytes into input.bricks, per subtree, and the total last
  size_t ts = 1;

  NodeId root(int64_t i) const {
    return NodeId::Make(split, i % split_grid.x, (i / split_grid.x) % split_grid.y, i / (split_grid.x * split_grid.y));
  }
  // Subtree i's leaf region (no halo), clipped to the volume.
  Box3 region(int64_t i) const {
    const Box3 t = layout.tile(root(i));
    const int64_t k = layout.scale(split);
    Box3 b;
    for (int a = 0; a < 3; ++a) {
      b.lo[a] = std::min(t.lo[a] * k, info.dims[a]);
      b.hi[a] = std::min(t.hi[a] * k, info.dims[a]);
    }
    return b;
  }
  // The subtree whose region holds leaf voxel (x, y, z).
  int64_t subtree_at(int64_t x, int64_t y, int64_t z) const {
    const Dims3 b = layout.block();
    const int64_t k = layout.scale(split);
    return x / (b.x * k) + split_grid.x * (y / (b.y * k) + split_grid.y * (z / (b.z * k)));
  }
};

Result<std::unique_ptr<VolumeReader>> open_input(const FarmOptions& o) {
  if (o.synth) {
    SynthOptions synth;
    RETURN_IF_ERROR(parse_synth_spec(o.input, &synth));
    synth.dtype = o.raw.dtype.value_or(DataType::kU8);
    synth.seed = o.seed;
    return open_synth_reader(synth, /*threads=*/1, o.raw.spacing);  // a rank is one worker
  }
  RawOptions raw = o.raw;
  raw.decode_threads = 1;
  return open_volume(o.input, raw);
}

// split >= 0: that split level and slab thickness (a restart keeping the first run's tasks).
Result<Plan> make_plan(const FarmOptions& o, const std::string& out, int split = -1, int64_t slab_planes = 0) {
  Plan p;
  {
    ASSIGN_OR_RETURN(auto in, open_input(o));
    p.info = in->info();
  }
  RETURN_IF_ERROR(check_import(o.import, p.info, out));
  if (o.import.threshold != 0 || o.import.store_apron) {
    return Status::InvalidArgument("voltree-mpi import is lossless and writes format 6 (no --threshold, --store-apron)");
  }
  p.layout = Layout(p.info.dims, o.import.block);
  if (p.layout.levels() < 2) {
    return Status::InvalidArgument("the volume is one block: nothing to share among ranks (use voltree import)");
  }
  p.ts = dtype_size(p.info.dtype);
  const int64_t min_tasks = o.min_tasks > 0 ? o.min_tasks : 4 * int64_t{ranks()};
  p.split = split >= 0 ? split : import_split_level(p.layout, min_tasks);
  if (p.split >= p.layout.leaf_level()) return Status::InvalidArgument("the scratch folder's split level is not of this tree");
  p.split_grid = p.layout.grid(p.split);
  p.subtrees = p.split_grid.count();
  p.slabs = std::min<int64_t>(p.info.dims.z, min_tasks);
  p.slab_planes = slab_planes > 0 ? slab_planes : (p.info.dims.z + p.slabs - 1) / p.slabs;
  p.slabs = (p.info.dims.z + p.slab_planes - 1) / p.slab_planes;
  p.brick_offset.assign(static_cast<size_t>(p.subtrees + 1), 0);
  for (int64_t i = 0; i < p.subtrees; ++i) {
    p.brick_offset[i + 1] = p.brick_offset[i] + p.region(i).size().count() * static_cast<int64_t>(p.ts);
  }
  return p;
}

nlohmann::json plan_json(const FarmOptions& o, const Plan& p) {
  return {{"input", o.import.source_name},
          {"dims", p.info.dims.ToString()},
          {"type", dtype_name(p.info.dtype)},
          {"block", o.import.block.ToString()},
          {"quantize", o.import.quantize == Quantizer::Mode::kHistogram ? "histogram" : "uniform"},
          {"zstd_level", o.import.zstd_level},
          {"split_level", p.split},
          {"slab_planes", p.slab_planes},
          {"bricks_bytes", p.brick_offset.back()}};
}

// The bricks file, mapped (shared: the stage writes it, the subtrees read it).
class Bricks {
 public:
  static Result<std::unique_ptr<Bricks>> Open(const std::string& path, int64_t bytes, bool writable) {
    std::unique_ptr<Bricks> b(new Bricks());
    b->bytes_ = static_cast<size_t>(bytes);
    b->fd_ = ::open(path.c_str(), writable ? O_RDWR : O_RDONLY);
    if (b->fd_ < 0) return Status::IoError(path + ": " + std::strerror(errno));
    if (bytes == 0) return b;
    void* m = ::mmap(nullptr, b->bytes_, writable ? PROT_READ | PROT_WRITE : PROT_READ, MAP_SHARED, b->fd_, 0);
    if (m == MAP_FAILED) return Status::IoError(path + ": mmap: " + std::strerror(errno));
    b->map_ = static_cast<char*>(m);
    return b;
  }
  ~Bricks() {
    if (map_) ::munmap(map_, bytes_);
    if (fd_ >= 0) ::close(fd_);
  }
  char* data() { return map_; }

 private:
  Bricks() = default;
  int fd_ = -1;
  char* map_ = nullptr;
  size_t bytes_ = 0;
};

// The scratch folder on rank 0: resumed when its plan is this one, else made afresh.
Status prepare_scratch(const std::string& dir, const nlohmann::json& plan, int64_t bricks_bytes, bool* resumed) {
  *resumed = false;
  const std::string plan_path = dir + "/plan.json";
  if (fs::exists(dir)) {
    auto text = read_whole(plan_path);
    const auto old = text.ok() ? nlohmann::json::parse(*text, nullptr, false) : nlohmann::json();
    if (old != plan) {
      return Status::InvalidArgument(dir + " holds the scratch of another import (another input or options); "
                                     "remove it to start afresh");
    }
    *resumed = true;
    return Status::Ok();
  }
  std::error_code ec;
  if (!fs::create_directories(dir, ec) || ec) return Status::IoError(dir + ": cannot create");
  const std::string bricks = dir + "/input.bricks";
  const int fd = ::open(bricks.c_str(), O_RDWR | O_CREAT | O_TRUNC, 0644);
  if (fd < 0) return Status::IoError(bricks + ": " + std::strerror(errno));
  const int rc = ::ftruncate(fd, static_cast<off_t>(bricks_bytes));
  ::close(fd);
  if (rc != 0) return Status::IoError(bricks + ": cannot size it (disk full?)");
  return write_whole(plan_path, plan.dump(1));  // last: the folder is a scratch of this plan
}

// The tasks of a stage whose file is missing, found by rank 0 and sent to every rank.
std::vector<uint64_t> missing(const std::string& dir, const char* kind, int64_t count) {
  std::vector<uint64_t> todo;
  if (rank() == 0) {
    for (int64_t i = 0; i < count; ++i) {
      if (!fs::exists(numbered(dir, kind, i))) todo.push_back(static_cast<uint64_t>(i));
    }
  }
  broadcast(&todo);
  return todo;
}

// Runs the tasks `todo` first come, first served; returns the first failure of this rank.
Status farm(const std::vector<uint64_t>& todo, const std::function<Status(int64_t)>& task, int64_t* mine) {
  TaskCounter counter;
  Status st;
  for (int64_t k; st.ok() && (k = counter.next()) < static_cast<int64_t>(todo.size());) {
    st = task(static_cast<int64_t>(todo[k]));
    if (st.ok()) ++*mine;
  }
  return st;
}

// Stage 1, slab j: its planes copied into the bricks; its statistics.
Status stage_slab(const FarmOptions& o, const Plan& p, const std::string& dir, int64_t j, Bricks& bricks,
                  std::unique_ptr<VolumeReader>* reader, int64_t* next_plane) {
  const int64_t z0 = j * p.slab_planes, z1 = std::min(p.info.dims.z, z0 + p.slab_planes);
  if (!*reader || z0 < *next_plane) {  // readers stream forward only
    ASSIGN_OR_RETURN(*reader, open_input(o));
  }
  ImportStats stats = empty_import_stats(p.info.dtype, o.import.quantize);
  const Dims3 d = p.info.dims;
  const size_t row = static_cast<size_t>(d.x) * p.ts, plane = row * static_cast<size_t>(d.y);
  std::vector<char> buf(plane);
  for (int64_t z = z0; z < z1; ++z) {
    RETURN_IF_ERROR((*reader)->read_planes(z, 1, buf.data()));
    add_voxel_stats(p.info.dtype, buf.data(), static_cast<size_t>(d.x * d.y), &stats);
    for (int64_t y = 0; y < d.y; ++y) {
      // The row split at the subtrees' boundaries in x, each piece into its brick.
      for (int64_t x = 0; x < d.x;) {
        const int64_t i = p.subtree_at(x, y, z);
        const Box3 r = p.region(i);
        const Dims3 n = r.size();
        const int64_t off = ((z - r.lo.z) * n.y + (y - r.lo.y)) * n.x + (x - r.lo.x);
        std::memcpy(bricks.data() + p.brick_offset[i] + off * static_cast<int64_t>(p.ts), buf.data() + y * row + x * p.ts,
                    static_cast<size_t>(r.hi.x - x) * p.ts);
        x = r.hi.x;
      }
    }
  }
  *next_plane = z1;
  std::string payload;
  put_u64(&payload, std::bit_cast<uint64_t>(stats.vmin));
  put_u64(&payload, std::bit_cast<uint64_t>(stats.vmax));
  put_u64(&payload, static_cast<uint64_t>(stats.nonfinite));
  put_u64(&payload, stats.hist16.size());
  for (uint64_t c : stats.hist16) put_u64(&payload, c);
  return write_whole(numbered(dir, "slab", j), seal(kSlabMagic, payload));
}

// The whole volume's statistics from the slab files (rank 0), sent to every rank.
Status gather_stats(const FarmOptions& o, const Plan& p, const std::string& dir, ImportStats* out) {
  std::vector<uint64_t> packed;
  Status st;
  if (rank() == 0) {
    ImportStats all = empty_import_stats(p.info.dtype, o.import.quantize);
    for (int64_t j = 0; j < p.slabs && st.ok(); ++j) {
      const std::string path = numbered(dir, "slab", j);
      auto bytes = read_whole(path);
      std::string payload;
      if (!bytes.ok() || !unseal(kSlabMagic, *bytes, &payload)) {
        fs::remove(path);
        st = Status::Corruption(path + " is damaged and was removed: run the import again to redo it");
        break;
      }
      Cursor c{payload};
      ImportStats s;
      s.vmin = std::bit_cast<double>(c.u64());
      s.vmax = std::bit_cast<double>(c.u64());
      s.nonfinite = static_cast<int64_t>(c.u64());
      s.hist16.resize(c.u64());
      for (uint64_t& h : s.hist16) h = c.u64();
      all.add(s);
    }
    packed = {std::bit_cast<uint64_t>(all.vmin), std::bit_cast<uint64_t>(all.vmax),
              static_cast<uint64_t>(all.nonfinite)};
    packed.insert(packed.end(), all.hist16.begin(), all.hist16.end());
  }
  RETURN_IF_ERROR(agree(st));
  broadcast(&packed);
  out->vmin = std::bit_cast<double>(packed[0]);
  out->vmax = std::bit_cast<double>(packed[1]);
  out->nonfinite = static_cast<int64_t>(packed[2]);
  out->hist16.assign(packed.begin() + 3, packed.end());
  return Status::Ok();
}

// Stage 2, subtree i: its region and halo from the bricks, coded into shard i.
Status code_shard(const FarmOptions& o, const Plan& p, const std::string& dir, int64_t i, Bricks& bricks,
                  const ImportStats& stats) {
  const NodeId root = p.root(i);
  const Box3 box = subtree_input_box(p.layout, root);
  const Dims3 n = box.size();
  std::vector<char> voxels(static_cast<size_t>(n.count()) * p.ts);
  char* dst = voxels.data();
  for (int64_t z = box.lo.z; z < box.hi.z; ++z)
    for (int64_t y = box.lo.y; y < box.hi.y; ++y)
      for (int64_t x = box.lo.x; x < box.hi.x;) {
        const int64_t b = p.subtree_at(x, y, z);
        const Box3 r = p.region(b);
        const Dims3 rn = r.size();
        const int64_t x1 = std::min(r.hi.x, box.hi.x);
        const int64_t off = ((z - r.lo.z) * rn.y + (y - r.lo.y)) * rn.x + (x - r.lo.x);
        const size_t bytes = static_cast<size_t>(x1 - x) * p.ts;
        std::memcpy(dst, bricks.data() + p.brick_offset[b] + off * static_cast<int64_t>(p.ts), bytes);
        dst += bytes;
        x = x1;
      }
  std::string payload;
  uint64_t count = 0;
  std::vector<char> root_voxels;
  RETURN_IF_ERROR(code_subtree(p.layout, p.info.dtype, root, voxels, stats, o.import,
                               [&](const CodedNode& c) {
                                 put_u64(&payload, c.id.raw());
                                 put_bytes(&payload, c.rec.Encode());
                                 put_bytes(&payload, c.coef);
                                 put_bytes(&payload, c.hist);
                                 put_bytes(&payload, c.corr);
                                 ++count;
                                 return Status::Ok();
                               },
                               &root_voxels));
  std::string head;
  put_u64(&head, static_cast<uint64_t>(i));
  put_u64(&head, count);
  put_bytes(&payload, std::string(root_voxels.begin(), root_voxels.end()));
  return write_whole(numbered(dir, "shard", i), seal(kShardMagic, head + payload));
}

// Rank 0: every shard into one store, the top built, the store finished.
Status merge(const FarmOptions& o, const Plan& p, const std::string& dir, const ImportStats& stats,
             const std::string& out, ImportReport* report) {
  ASSIGN_OR_RETURN(auto assembler, ImportAssembler::Create(out, p.info, o.import, stats, p.split));
  const Dims3 sd = p.layout.level_dims(p.split);
  std::vector<char> split_voxels(static_cast<size_t>(sd.count()) * p.ts);
  for (int64_t i = 0; i < p.subtrees; ++i) {
    const std::string path = numbered(dir, "shard", i);
    auto bytes = read_whole(path);
    std::string payload;
    auto damaged = [&]() {
      fs::remove(path);
      return Status::Corruption(path + " is damaged and was removed: run the import again to redo it");
    };
    if (!bytes.ok() || !unseal(kShardMagic, *bytes, &payload)) return damaged();
    Cursor c{payload};
    if (c.u64() != static_cast<uint64_t>(i)) return damaged();
    const uint64_t count = c.u64();
    for (uint64_t k = 0; k < count && c.ok; ++k) {
      CodedNode node;
      node.id = NodeId(c.u64());
      const std::string rec = c.bytes();
      node.coef = c.bytes();
      node.hist = c.bytes();
      node.corr = c.bytes();
      if (!c.ok || !NodeRecord::Decode(rec, &node.rec).ok()) return damaged();
      RETURN_IF_ERROR(assembler->put(node));
    }
    const std::string root = c.bytes();
    const Box3 vt = p.layout.valid_tile(p.root(i));
    const Dims3 vn = vt.size();
    if (!c.ok || root.size() != static_cast<size_t>(vn.count()) * p.ts) return damaged();
    const size_t row = static_cast<size_t>(vn.x) * p.ts;
    for (int64_t z = 0; z < vn.z; ++z)
      for (int64_t y = 0; y < vn.y; ++y) {
        const int64_t at = ((vt.lo.z + z) * sd.y + (vt.lo.y + y)) * sd.x + vt.lo.x;
        std::memcpy(split_voxels.data() + at * static_cast<int64_t>(p.ts), root.data() + (z * vn.y + y) * row, row);
      }
  }
  return assembler->finish(split_voxels, report);
}

// VOLTREE_MPI_KILL_AFTER=RANK:K (tests): this rank's subtree tasks before it kills itself.
int64_t kill_after() {
  const char* e = std::getenv("VOLTREE_MPI_KILL_AFTER");
  int r = -1;
  long long k = -1;
  if (e && std::sscanf(e, "%d:%lld", &r, &k) == 2 && r == rank()) return k;
  return -1;
}

// Without --min-tasks the tasks follow the rank count; a run that resumes a scratch folder
// made on another number of ranks keeps its tasks (the split level and slab thickness in its
// plan.json, when everything else there is this import's).
std::vector<uint64_t> tasks_of_earlier_run(const FarmOptions& o, const Plan& p, const std::string& dir) {
  std::vector<uint64_t> kept;
  if (rank() == 0 && o.min_tasks == 0) {
    auto text = read_whole(dir + "/plan.json");
    auto old = text.ok() ? nlohmann::json::parse(*text, nullptr, false) : nlohmann::json();
    nlohmann::json mine = plan_json(o, p);
    if (old.is_object() && old.contains("split_level") && old.contains("slab_planes") &&
        old["split_level"].is_number_integer() && old["slab_planes"].is_number_integer()) {
      const int split = old["split_level"].get<int>();
      const int64_t slab_planes = old["slab_planes"].get<int64_t>();
      for (const char* k : {"split_level", "slab_planes", "bricks_bytes"}) {
        old.erase(k);
        mine.erase(k);
      }
      if (old == mine && split >= 0 && slab_planes > 0) kept = {static_cast<uint64_t>(split), static_cast<uint64_t>(slab_planes)};
    }
  }
  broadcast(&kept);
  return kept;
}

}  // namespace

Status run_import_farm(const FarmOptions& o, const std::string& out, FarmReport* report) {
  auto planned = make_plan(o, out);
  RETURN_IF_ERROR(agree(planned.status()));
  const std::vector<uint64_t> kept = tasks_of_earlier_run(o, *planned, out + ".mpi");
  if (!kept.empty()) {
    planned = make_plan(o, out, static_cast<int>(kept[0]), static_cast<int64_t>(kept[1]));
    RETURN_IF_ERROR(agree(planned.status()));
  }
  const Plan& p = *planned;
  report->split_level = p.split;
  report->slabs = p.slabs;
  report->subtrees = p.subtrees;
  const std::string dir = out + ".mpi";
  Status st;
  bool resumed = false;
  if (rank() == 0) {
    if (fs::exists(out) && !o.import.overwrite) st = Status::InvalidArgument(out + " exists (use --force to replace it)");
    if (st.ok()) st = prepare_scratch(dir, plan_json(o, p), p.brick_offset.back(), &resumed);
  }
  RETURN_IF_ERROR(agree(st));

  // Stage 1: the input read once, slab by slab, into the bricks; the statistics.
  auto t = Clock::now();
  std::vector<uint64_t> todo = missing(dir, "slab", p.slabs);
  report->slabs_done_before = p.slabs - static_cast<int64_t>(todo.size());
  {
    auto bricks = Bricks::Open(dir + "/input.bricks", p.brick_offset.back(), /*writable=*/true);
    st = bricks.status();
    if (bricks.ok()) {
      std::unique_ptr<VolumeReader> reader;
      int64_t next_plane = 0;
      st = farm(todo, [&](int64_t j) { return stage_slab(o, p, dir, j, **bricks, &reader, &next_plane); },
                &report->slabs_mine);
    }
  }
  RETURN_IF_ERROR(agree(st));
  ImportStats stats;
  RETURN_IF_ERROR(gather_stats(o, p, dir, &stats));
  report->stage_seconds = seconds_since(t);

  // Stage 2: the subtrees, each into its shard.
  t = Clock::now();
  todo = missing(dir, "shard", p.subtrees);
  report->subtrees_done_before = p.subtrees - static_cast<int64_t>(todo.size());
  const int64_t kill = kill_after();
  {
    auto bricks = Bricks::Open(dir + "/input.bricks", p.brick_offset.back(), /*writable=*/false);
    st = bricks.status();
    if (bricks.ok()) {
      st = farm(todo,
                [&](int64_t i) {
                  RETURN_IF_ERROR(code_shard(o, p, dir, i, **bricks, stats));
                  if (kill >= 0 && report->subtrees_mine + 1 >= kill) ::raise(SIGKILL);
                  return Status::Ok();
                },
                &report->subtrees_mine);
    }
  }
  RETURN_IF_ERROR(agree(st));
  report->code_seconds = seconds_since(t);

  // The merge, on rank 0; the others wait (sleeping).
  t = Clock::now();
  if (rank() == 0) {
    st = merge(o, p, dir, stats, out, &report->import);
    std::error_code ec;
    if (st.ok()) fs::remove_all(dir, ec);
  }
  RETURN_IF_ERROR(agree(st));
  report->merge_seconds = seconds_since(t);
  return Status::Ok();
}

}  // namespace voltree::mpi
