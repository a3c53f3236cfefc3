// The only file that includes lmdb.h: every MDB_* code becomes a Status here.
#include "storage/store.h"

#include "storage/series.h"

#include <lmdb.h>
#include <fcntl.h>
#include <setjmp.h>
#include <signal.h>
#include <sys/file.h>
#include <sys/mman.h>
#include <sys/stat.h>
#include <sys/sysmacros.h>
#include <unistd.h>
#include <xxhash.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cerrno>
#include <cmath>
#include <mutex>
#include <optional>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "storage/codec.h"
#include "storage/interrupt_cleanup.h"
#include "storage/node_summary.h"
#include "storage/output_path.h"
#include "storage/pack.h"
#include "storage/table_coder.h"

namespace voltree {
namespace fs = std::filesystem;

namespace {

constexpr size_t kMapSize = size_t{1} << 40;  // 1 TiB of address space; the file grows as needed

// Creates and opens a writable environment at `path` with a map of kMapSize, or of an
// eighth of it at a time down to 1 GiB where the address space refuses the reservation
// (ENOMEM: `ulimit -v`, or ThreadSanitizer's shadow layout). On failure *env is null.
int open_env_shrinking(MDB_env** env, const std::string& path, unsigned flags, int max_dbs) {
  int rc = ENOMEM;
  for (size_t map = kMapSize; rc == ENOMEM && map >= (size_t{1} << 30); map /= 8) {
    rc = mdb_env_create(env);
    if (!rc) rc = mdb_env_set_maxdbs(*env, max_dbs);
    if (!rc) rc = mdb_env_set_mapsize(*env, map);
    if (!rc) rc = mdb_env_open(*env, path.c_str(), flags, 0644);
    if (rc && *env) {
      mdb_env_close(*env);
      *env = nullptr;
    }
  }
  return rc;
}
// The import reads back what it wrote (records to aggregate parents and normalise Eqn 1,
// every value to pack them) through LMDB's map, whose pages stay mapped and count in the RSS
// the user sees (issue 16 item 5: 2.9 GiB of a 2048³ u16 store). The map is read-only (no
// MDB_WRITEMAP: LMDB writes with pwrite and copies a page it changes), so its pages are the
// file's, in the page cache: dropped, the next read maps them again. They are dropped every
// kDropReads reads (gets, puts, cursor steps) and every kDropBytes of values read, since a
// fault maps the neighbouring pages already in the page cache too (the kernel's fault-around,
// 64 KiB): a record read among values just written maps 16 pages. LMDB does not say where
// its map is (MDB_envinfo::me_mapaddr is set only for MDB_FIXEDMAP), so it is looked up in
// /proc/self/maps by the file's device and inode, once per environment.
struct MapRange {
  char* addr = nullptr;
  size_t bytes = 0;
};
MapRange find_map_of(const std::string& file) {
  struct stat st;
  if (::stat(file.c_str(), &st) != 0) return {};
  std::FILE* maps = std::fopen("/proc/self/maps", "re");
  if (!maps) return {};
  MapRange found;
  char line[4096];
  while (std::fgets(line, sizeof line, maps)) {
    unsigned long lo, hi, offset, inode;
    unsigned dev_major, dev_minor;
    char perms[8];
    if (std::sscanf(line, "%lx-%lx %7s %lx %x:%x %lu", &lo, &hi, perms, &offset, &dev_major, &dev_minor,
                    &inode) != 7) {
      continue;
    }
    if (offset == 0 && inode == st.st_ino && dev_major == major(st.st_dev) && dev_minor == minor(st.st_dev)) {
      found = {reinterpret_cast<char*>(lo), hi - lo};
      break;
    }
  }
  std::fclose(maps);
  return found;
}
constexpr size_t kDropReads = 256;                 // × 64 KiB of fault-around: 16 MiB
constexpr size_t kDropBytes = size_t{16} << 20;
// Drops this process's pages of env's map (`map`: find_map_of its data file). Nothing is
// done for a writable map, whose pages may be the only copy of what was written.
void drop_map_pages(MDB_env* env, const MapRange& map) {
  unsigned flags = 0;
  MDB_envinfo info;
  MDB_stat st;
  if (!env || !map.addr || mdb_env_get_flags(env, &flags) != 0 || (flags & MDB_WRITEMAP) ||
      mdb_env_info(env, &info) != 0 || mdb_env_stat(env, &st) != 0) {
    return;
  }
  const size_t bytes = std::min(map.bytes, (info.me_last_pgno + 1) * size_t{st.ms_psize});
  (void)::madvise(map.addr, bytes, MADV_DONTNEED);  // advice: a failure costs only memory
}
constexpr size_t kBatchBytes = size_t{64} << 20;
constexpr char kScratchFile[] = "build.mdb";  // format 5: the per-node values before packing
std::atomic<uint64_t> g_store_serial{0};       // Store::Impl::serial
// Formats 2-4 (and the import's scratch file): meta, node, coef, hist, corr. Format 5:
// meta and pack (storage/pack.h: each node's record, tables and coefficients in its pack).
const char* kDbs[] = {"meta", "node", "coef", "hist", "corr", "pack"};
enum Db { kMeta = 0, kNode, kCoef, kHist, kCorr, kPack, kNumDbs };
constexpr Db kPerNodeDbs[] = {kNode, kCoef, kHist, kCorr};
// The part of a pack that each per-node database's value became.
pack::Part part_of(Db db) {
  switch (db) {
    case kCoef: return pack::kCoefficients;
    case kHist: return pack::kHistogram;
    case kCorr: return pack::kCorrespondence;
    default: return pack::kRecord;
  }
}

Status mdb_status(int rc, const std::string& what) {
  if (rc == MDB_SUCCESS) return Status::Ok();
  std::string m = what + ": " + mdb_strerror(rc);
  switch (rc) {
    case MDB_NOTFOUND: return Status::NotFound(m);
    case MDB_CORRUPTED:
    case MDB_PAGE_NOTFOUND:
    case MDB_INVALID:
    case MDB_VERSION_MISMATCH: return Status::Corruption(m);
    case MDB_MAP_FULL:
    case MDB_READERS_FULL:
    case MDB_TXN_FULL: return Status::ResourceExhausted(m);
    case ENOSPC: return Status::ResourceExhausted(m);
    case ENOENT: return Status::NotFound(m);
    default: return Status::IoError(m);
  }
}

// Value = checksum (8 bytes LE) + payload. The checksum is XXH3-64 (seed 0): it is on the
// decode path of every block, and XXH3 checks the bytes several times faster than XXH64
// (format 2; format 1 used XXH64).
uint64_t checksum(const void* p, size_t n) { return XXH3_64bits(p, n); }

// ---- reads that survive a damaged file ----
//
// LMDB maps data.mdb and follows the page numbers and sizes it finds in it. LMDB 0.9.24
// (Debian's) refuses a page number past its meta's last page (MDB_PAGE_NOTFOUND), but not
// a file shorter than that last page (truncated), nor a value whose size runs past the end
// of the file, nor node offsets outside their page (a page overwritten with garbage):
// reading those is a SIGBUS (past the end of the file, inside the map) or a SIGSEGV. Open
// checks the file against LMDB's
// meta page (a truncated file); every LMDB call and every checksum over mapped bytes runs
// under fault_guarded, where such a fault ends the read with a Corruption error instead of
// the process. Only LMDB (C) and XXH3 run inside a guard: nothing with a destructor is
// skipped by the jump. Faults outside a guard go to the previous handler (or the default
// action: the process dies as it would have).
thread_local sigjmp_buf* t_fault_jmp = nullptr;
struct sigaction g_prev_bus, g_prev_segv;

void on_fault(int sig, siginfo_t* info, void* ctx) {
  if (sigjmp_buf* j = t_fault_jmp) {
    t_fault_jmp = nullptr;
    siglongjmp(*j, sig);
  }
  const struct sigaction& prev = sig == SIGBUS ? g_prev_bus : g_prev_segv;
  if ((prev.sa_flags & SA_SIGINFO) && prev.sa_sigaction) {
    prev.sa_sigaction(sig, info, ctx);
    return;
  }
  if (!(prev.sa_flags & SA_SIGINFO) && prev.sa_handler != SIG_DFL && prev.sa_handler != SIG_IGN) {
    prev.sa_handler(sig);
    return;
  }
  ::signal(sig, SIG_DFL);  // returning re-runs the access: the default action, a core
}

void install_fault_handler() {
  static std::once_flag once;
  std::call_once(once, [] {
    struct sigaction sa {};
    sa.sa_sigaction = on_fault;
    // NODEFER: the handler leaves by siglongjmp without restoring a mask, so the signal
    // must not be blocked while it runs (sigsetjmp(j, 0): no sigprocmask on every read).
    sa.sa_flags = SA_SIGINFO | SA_NODEFER;
    sigemptyset(&sa.sa_mask);
    ::sigaction(SIGBUS, &sa, &g_prev_bus);
    ::sigaction(SIGSEGV, &sa, &g_prev_segv);
  });
}

// Runs f; false when it faulted on the map (the file is damaged).
template <typename F>
bool fault_guarded(F&& f) {
  sigjmp_buf j;
  if (sigsetjmp(j, 0) != 0) return false;
  t_fault_jmp = &j;
  f();
  t_fault_jmp = nullptr;
  return true;
}

Status damaged(const std::string& what) {
  return Status::Corruption(what + ": the store's file is damaged (a read ran past the end "
                                   "of data.mdb)");
}

// mdb_get plus the checksum over the value's bytes (which touches every mapped page of it),
// under one guard; *sum_ok tells whether the checksum matched (when rc == 0).
int guarded_get(MDB_txn* txn, MDB_dbi dbi, MDB_val* key, MDB_val* val, bool* faulted,
                bool* sum_ok) {
  int rc = MDB_CORRUPTED;
  bool ok = false;
  *faulted = !fault_guarded([&] {
    rc = mdb_get(txn, dbi, key, val);
    if (rc == 0 && val->mv_size >= 8) {
      uint64_t want;
      std::memcpy(&want, val->mv_data, 8);
      ok = checksum(static_cast<const char*>(val->mv_data) + 8, val->mv_size - 8) == want;
    }
  });
  *sum_ok = ok;
  return rc;
}

std::string seal(const std::string& payload) {
  uint64_t h = checksum(payload.data(), payload.size());
  std::string v(8 + payload.size(), '\0');
  std::memcpy(v.data(), &h, 8);
  std::memcpy(v.data() + 8, payload.data(), payload.size());
  return v;
}

// what() names the value in an error; it is called only on failure, so the read path
// builds no strings.
template <typename What>
Status unseal(const MDB_val& v, What&& what, std::string* payload) {
  if (v.mv_size < 8) return Status::Corruption(what() + ": value too short");
  const char* p = static_cast<const char*>(v.mv_data);
  uint64_t want;
  std::memcpy(&want, p, 8);
  uint64_t got = checksum(p + 8, v.mv_size - 8);
  if (want != got) return Status::Corruption(what() + ": checksum mismatch");
  payload->assign(p + 8, v.mv_size - 8);
  return Status::Ok();
}

}  // namespace

// ---- NodeRecord ------------------------------------------------------------------------

namespace {
template <typename V>
void put(std::string* s, V v) {
  s->append(reinterpret_cast<const char*>(&v), sizeof(V));
}
template <typename V>
bool get(const std::string& s, size_t* pos, V* v) {
  if (*pos + sizeof(V) > s.size()) return false;
  std::memcpy(v, s.data() + *pos, sizeof(V));
  *pos += sizeof(V);
  return true;
}
constexpr uint16_t kRecordVersion = 1;
}  // namespace

std::string NodeRecord::Encode() const {
  std::string s;
  put(&s, kRecordVersion);
  put(&s, flags);
  put(&s, constant);
  put(&s, mean);
  put(&s, min);
  put(&s, max);
  put(&s, valid_voxels);
  put(&s, mse);
  put(&s, snrmse);
  put(&s, mse_error);
  put(&s, snrmse_error);
  put(&s, coef_bytes);
  put(&s, apron_bytes);
  // The range extension: appended after the version-1 fields, so a reader of version 1
  // (which ignores trailing bytes) still reads the record.
  if (has_ranges) {
    put(&s, brick_min);
    put(&s, brick_max);
    put(&s, subtree_min);
    put(&s, subtree_max);
  }
  return s;
}

Status NodeRecord::Decode(const std::string& b, NodeRecord* r) {
  size_t pos = 0;
  uint16_t version;
  bool ok = get(b, &pos, &version) && version == kRecordVersion && get(b, &pos, &r->flags) &&
            get(b, &pos, &r->constant) && get(b, &pos, &r->mean) && get(b, &pos, &r->min) &&
            get(b, &pos, &r->max) && get(b, &pos, &r->valid_voxels) && get(b, &pos, &r->mse) &&
            get(b, &pos, &r->snrmse) && get(b, &pos, &r->mse_error) &&
            get(b, &pos, &r->snrmse_error) && get(b, &pos, &r->coef_bytes) &&
            get(b, &pos, &r->apron_bytes);
  if (!ok) return Status::Corruption("node record: bad layout");
  r->has_ranges = false;
  if (pos < b.size()) {
    if (!(get(b, &pos, &r->brick_min) && get(b, &pos, &r->brick_max) &&
          get(b, &pos, &r->subtree_min) && get(b, &pos, &r->subtree_max)))
      return Status::Corruption("node record: bad range extension");
    r->has_ranges = true;
  }
  return Status::Ok();
}

// ---- meta JSON -------------------------------------------------------------------------

std::string store_meta_to_json(const StoreMeta& m) {
  nlohmann::json j;
  j["magic"] = kStoreMagic;
  j["format_version"] = m.format_version;
  j["dims"] = {m.dims.x, m.dims.y, m.dims.z};
  j["type"] = dtype_name(m.dtype);
  j["spacing"] = {m.spacing.x, m.spacing.y, m.spacing.z};
  j["block"] = {m.block.x, m.block.y, m.block.z};
  j["levels"] = m.levels;
  j["quantize"] = {{"mode", Quantizer::mode_name(m.quantizer.mode())},
                   {"lo", m.quantizer.lo()},
                   {"hi", m.quantizer.hi()},
                   {"edges", m.quantizer.edges()},
                   {"centers", m.quantizer.centers()}};
  j["value_min"] = m.value_min;
  j["value_max"] = m.value_max;
  j["nonfinite_voxels"] = m.nonfinite_voxels;
  j["scale"] = {{"slope", m.scale_slope}, {"inter", m.scale_inter}};
  if (m.orientation.present())
    j["orientation"] = {{"qform_code", m.orientation.qform_code}, {"qform", m.orientation.qform},
                        {"sform_code", m.orientation.sform_code}, {"sform", m.orientation.sform}};
  j["nodes"] = m.nodes;
  j["empty_nodes"] = m.empty_nodes;
  j["raw_bytes"] = m.raw_bytes;
  j["stored_bytes"] = m.stored_bytes;
  j["apron_bytes"] = m.apron_bytes;
  j["table_bytes"] = m.table_bytes;
  if (m.record_bytes > 0) j["record_bytes"] = m.record_bytes;
  if (m.format_version >= kFirstPackedFormatVersion) j["pack_shift"] = m.pack_shift;
  j["threshold"] = m.threshold;
  j["zstd_level"] = m.zstd_level;
  j["source"] = m.source;
  // replace: a source name that is not UTF-8 (any byte string is a Linux file name) is
  // recorded with U+FFFD instead of throwing.
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

namespace {

// Each field read through these, so that a missing field, a null (what nlohmann writes for
// a non-finite double) or a wrong type is a Corruption naming the field, not a bare
// nlohmann message.
const nlohmann::json& field(const nlohmann::json& j, const char* key, const char* where, Status* st) {
  static const nlohmann::json kNull;
  if (!st->ok()) return kNull;
  if (!j.is_object() || !j.contains(key)) {
    *st = Status::Corruption(std::string("store meta: ") + where + key + " is missing");
    return kNull;
  }
  return j[key];
}
double num(const nlohmann::json& v, const char* key, Status* st) {
  if (!st->ok()) return 0;
  if (!v.is_number()) {
    *st = Status::Corruption(std::string("store meta: ") + key + " is " +
                             (v.is_null() ? "null (a non-finite value was recorded; re-import the volume)"
                                          : std::string("a ") + v.type_name() + ", not a number"));
    return 0;
  }
  return v.get<double>();
}
int64_t integer(const nlohmann::json& v, const char* key, Status* st) {
  if (!st->ok()) return 0;
  if (!v.is_number_integer()) {
    *st = Status::Corruption(std::string("store meta: ") + key + " is " +
                             (v.is_null() ? std::string("null") : std::string("a ") + v.type_name()) +
                             ", not an integer");
    return 0;
  }
  return v.get<int64_t>();
}
Vec3 vec3(const nlohmann::json& v, const char* key, Status* st) {
  if (st->ok() && (!v.is_array() || v.size() != 3))
    *st = Status::Corruption(std::string("store meta: ") + key + " is not a list of 3 numbers");
  if (!st->ok()) return {};
  return {num(v[0], key, st), num(v[1], key, st), num(v[2], key, st)};
}
Dims3 dims3(const nlohmann::json& v, const char* key, Status* st) {
  if (st->ok() && (!v.is_array() || v.size() != 3))
    *st = Status::Corruption(std::string("store meta: ") + key + " is not a list of 3 integers");
  if (!st->ok()) return {};
  return {integer(v[0], key, st), integer(v[1], key, st), integer(v[2], key, st)};
}
std::string text(const nlohmann::json& v, const char* key, Status* st) {
  if (!st->ok()) return {};
  if (!v.is_string()) {
    *st = Status::Corruption(std::string("store meta: ") + key + " is not a string");
    return {};
  }
  return v.get<std::string>();
}
std::vector<double> numbers(const nlohmann::json& v, const char* key, Status* st) {
  std::vector<double> out;
  if (st->ok() && !v.is_array()) *st = Status::Corruption(std::string("store meta: ") + key + " is not a list");
  if (!st->ok()) return out;
  for (const auto& x : v) out.push_back(num(x, key, st));
  return out;
}

}  // namespace

namespace {
// What Layout needs of a meta before it is built from it (Store::Open): the block shapes
// the import writes (even sides, 2..512), dims that give at most NodeId::kMaxLevels levels,
// and a voxel count far from int64 overflow (2^48). A hostile meta (block 0, dims -1, ...)
// looped forever in Layout or overflowed its arithmetic (seen while writing
// fuzz/fuzz_store_values, which runs this path).
Status check_geometry(const StoreMeta& m) {
  for (int a = 0; a < 3; ++a) {
    const int64_t b = m.block[a], d = m.dims[a];
    if (b < 2 || b > 512 || b % 2) {
      return Status::Corruption("store meta: block " + m.block.ToString() +
                                ": sides must be even and in 2..512");
    }
    if (d < 1 || d > (b << (NodeId::kMaxLevels - 1))) {
      return Status::Corruption("store meta: dims " + m.dims.ToString() + " out of range for block " +
                                m.block.ToString());
    }
  }
  int64_t xy = 0, xyz = 0;
  if (__builtin_mul_overflow(m.dims.x, m.dims.y, &xy) || __builtin_mul_overflow(xy, m.dims.z, &xyz) ||
      xyz > (int64_t{1} << 48)) {
    return Status::Corruption("store meta: dims " + m.dims.ToString() + ": too many voxels");
  }
  if (m.levels < 1 || m.levels > NodeId::kMaxLevels) {
    return Status::Corruption("store meta: levels " + std::to_string(m.levels) + " out of range");
  }
  return Status::Ok();
}
}  // namespace

Status store_meta_from_json(const std::string& json, StoreMeta* m) {
  // parse(..., allow_exceptions = false) answers a discarded value for bad JSON; nothing
  // below throws (every access is type-checked first), and the try is the last guard.
  try {
    const auto j = nlohmann::json::parse(json, nullptr, /*allow_exceptions=*/false);
    if (j.is_discarded()) return Status::Corruption("store meta: not valid JSON");
    if (!j.is_object() || !j.contains("magic") || !j["magic"].is_string() ||
        j["magic"].get<std::string>() != kStoreMagic)
      return Status::Corruption("not a voltree store (bad magic)");
    Status st;
    const int v = static_cast<int>(integer(field(j, "format_version", "", &st), "format_version", &st));
    RETURN_IF_ERROR(st);
    if (v < kOldestReadableFormatVersion || v > kStoreFormatVersion)
      return Status::Unsupported("store format version " + std::to_string(v) + ", this build reads " +
                                 std::to_string(kOldestReadableFormatVersion) + " to " +
                                 std::to_string(kStoreFormatVersion) + (v < kOldestReadableFormatVersion ? ": re-import it" : ""));
    m->format_version = v;
    m->dims = dims3(field(j, "dims", "", &st), "dims", &st);
    const std::string type = text(field(j, "type", "", &st), "type", &st);
    RETURN_IF_ERROR(st);
    auto t = parse_dtype(type);
    if (!t) return Status::Corruption("store meta: unknown type " + type);
    m->dtype = *t;
    m->spacing = vec3(field(j, "spacing", "", &st), "spacing", &st);
    m->block = dims3(field(j, "block", "", &st), "block", &st);
    m->levels = static_cast<int>(integer(field(j, "levels", "", &st), "levels", &st));
    const nlohmann::json& q = field(j, "quantize", "", &st);
    const std::string mode = text(field(q, "mode", "quantize.", &st), "quantize.mode", &st);
    RETURN_IF_ERROR(st);
    if (mode == "identity") {
      m->quantizer = Quantizer::Identity();
    } else if (mode == "uniform") {
      const double lo = num(field(q, "lo", "quantize.", &st), "quantize.lo", &st);
      const double hi = num(field(q, "hi", "quantize.", &st), "quantize.hi", &st);
      m->quantizer = Quantizer::Uniform(lo, hi);
    } else if (mode == "histogram") {
      auto edges = numbers(field(q, "edges", "quantize.", &st), "quantize.edges", &st);
      auto centers = numbers(field(q, "centers", "quantize.", &st), "quantize.centers", &st);
      m->quantizer = Quantizer::Histogram(std::move(edges), std::move(centers));
    } else {
      return Status::Corruption("store meta: unknown quantisation " + mode);
    }
    m->value_min = num(field(j, "value_min", "", &st), "value_min", &st);
    m->value_max = num(field(j, "value_max", "", &st), "value_max", &st);
    m->nodes = integer(field(j, "nodes", "", &st), "nodes", &st);
    m->empty_nodes = integer(field(j, "empty_nodes", "", &st), "empty_nodes", &st);
    m->raw_bytes = integer(field(j, "raw_bytes", "", &st), "raw_bytes", &st);
    m->stored_bytes = integer(field(j, "stored_bytes", "", &st), "stored_bytes", &st);
    m->table_bytes = integer(field(j, "table_bytes", "", &st), "table_bytes", &st);
  m->record_bytes = j.contains("record_bytes") ? integer(j["record_bytes"], "record_bytes", &st) : 0;
    m->pack_shift = 6;
    if (v >= kFirstPackedFormatVersion) {
      m->pack_shift = static_cast<int>(integer(field(j, "pack_shift", "", &st), "pack_shift", &st));
      if (st.ok() && m->pack_shift != 0 && m->pack_shift != 3 && m->pack_shift != 6)
        return Status::Corruption("store meta: pack_shift " + std::to_string(m->pack_shift) + " is not 0, 3 or 6");
    }
    // Optional fields (older stores lack them).
    m->apron_bytes = j.contains("apron_bytes") ? integer(j["apron_bytes"], "apron_bytes", &st) : 0;
    m->threshold = j.contains("threshold") ? num(j["threshold"], "threshold", &st) : 0.0;
    m->zstd_level = j.contains("zstd_level") ? static_cast<int>(integer(j["zstd_level"], "zstd_level", &st)) : 0;
    m->source = j.contains("source") ? text(j["source"], "source", &st) : std::string();
    m->nonfinite_voxels = j.contains("nonfinite_voxels") ? integer(j["nonfinite_voxels"], "nonfinite_voxels", &st) : 0;
    m->scale_slope = 1;
    m->scale_inter = 0;
    if (j.contains("scale")) {
      const nlohmann::json& sc = j["scale"];
      m->scale_slope = num(field(sc, "slope", "scale.", &st), "scale.slope", &st);
      m->scale_inter = num(field(sc, "inter", "scale.", &st), "scale.inter", &st);
      if (st.ok() && m->scale_slope == 0) return Status::Corruption("store meta: scale.slope is 0");
    }
    m->orientation = Orientation();
    if (j.contains("orientation")) {  // optional: NIfTI inputs only, stores since issue 20
      const nlohmann::json& o = j["orientation"];
      m->orientation.qform_code = static_cast<int>(integer(field(o, "qform_code", "orientation.", &st), "orientation.qform_code", &st));
      m->orientation.sform_code = static_cast<int>(integer(field(o, "sform_code", "orientation.", &st), "orientation.sform_code", &st));
      const auto q = numbers(field(o, "qform", "orientation.", &st), "orientation.qform", &st);
      const auto s = numbers(field(o, "sform", "orientation.", &st), "orientation.sform", &st);
      RETURN_IF_ERROR(st);
      if (q.size() != 16 || s.size() != 16) return Status::Corruption("store meta: orientation matrices are not 4x4");
      std::copy(q.begin(), q.end(), m->orientation.qform.begin());
      std::copy(s.begin(), s.end(), m->orientation.sform.begin());
    }
    RETURN_IF_ERROR(st);
    RETURN_IF_ERROR(check_geometry(*m));
    if (!std::isfinite(m->value_min) || !std::isfinite(m->value_max))
      return Status::Corruption("store meta: the value range is not finite");
  } catch (const std::exception& e) {
    return Status::Corruption(std::string("store meta: ") + e.what());
  }
  return Status::Ok();
}

// ---- Store -----------------------------------------------------------------------------

struct Store::Impl {
  MDB_env* env = nullptr;
  std::once_flag map_once;  // drop_mapped_pages: where the map is, looked up once
  MapRange map;
  MDB_dbi dbi[kNumDbs] = {};
  bool packed = false;  // format 5: the values are in packs
  int pack_shift = 6;
  uint64_t serial = 0;  // this Store's number in the process (the decoded-table cache's key)
  ~Impl() {
    if (env) mdb_env_close(env);
  }

  // Runs fn in a fresh read transaction (MDB_NOTLS: any thread, any number at once).
  template <typename F>
  Status read(F&& fn) const {
    MDB_txn* txn = nullptr;
    int rc = MDB_CORRUPTED;
    if (!fault_guarded([&] { rc = mdb_txn_begin(env, nullptr, MDB_RDONLY, &txn); })) {
      if (txn) mdb_txn_abort(txn);
      return damaged("read transaction");
    }
    if (rc) return mdb_status(rc, "read transaction");
    Status s = fn(txn);
    mdb_txn_abort(txn);
    return s;
  }

  // A node's part in its pack (format 5), checked: the pack's directory and the part's own
  // bytes, under the fault guard. *data points into the map (valid while txn lives).
  // NotFound: no pack, no such member, or the part is absent.
  Status get_part(MDB_txn* txn, Db db, NodeId n, const char** data, size_t* size) const {
    const pack::Part part = part_of(db);
    uint8_t k[8];
    pack::pack_of(n, pack_shift).EncodeKey(k);
    MDB_val key{8, k}, val;
    int rc = MDB_CORRUPTED;
    pack::Damage damage = pack::Damage::kNone;
    pack::Spans spans;
    bool found = false, intact = false;
    const bool ran = fault_guarded([&] {
      rc = mdb_get(txn, dbi[kPack], &key, &val);
      if (rc) return;
      const char* v = static_cast<const char*>(val.mv_data);
      damage = pack::check(v, val.mv_size);
      if (damage != pack::Damage::kNone) return;
      found = pack::find(v, n, &spans);
      if (found) damage = pack::check_spans(v, val.mv_size, spans);
      if (found && damage == pack::Damage::kNone && spans[part].length)
        intact = pack::part_intact(v, spans[part]);
    });
    auto what = [&] { return std::string(kDbs[db]) + " " + n.ToString(); };
    if (!ran) return damaged(what());
    if (rc) return mdb_status(rc, what() + " (pack " + pack::pack_of(n, pack_shift).ToString() + ")");
    if (damage != pack::Damage::kNone)
      return Status::Corruption(what() + ": " + pack::damage_text(damage) + " (pack " +
                                pack::pack_of(n, pack_shift).ToString() + ")");
    if (!found) return Status::NotFound(what() + ": not in its pack");
    if (!spans[part].length) return Status::NotFound(what() + ": not stored");
    if (!intact) return Status::Corruption(what() + ": checksum mismatch");
    *data = static_cast<const char*>(val.mv_data) + spans[part].offset + 8;
    *size = spans[part].length - 8;
    return Status::Ok();
  }

  // Every record of every pack, in key order: each step of the cursor, the directory's
  // check and every record's checksum under the fault guard; the records are decoded and
  // handed to fn outside it (their pages were read under it).
  Status for_each_packed_node(const std::function<Status(NodeId, const NodeRecord&)>& fn) const {
    return read([&](MDB_txn* txn) -> Status {
      MDB_cursor* cur = nullptr;
      int rc = mdb_cursor_open(txn, dbi[kPack], &cur);
      if (rc) return mdb_status(rc, "pack cursor");
      MDB_val key, val;
      Status st;
      pack::Damage damage = pack::Damage::kNone;
      bool records_intact = false;
      auto step = [&](MDB_cursor_op op) {
        if (!fault_guarded([&] {
              rc = mdb_cursor_get(cur, &key, &val, op);
              if (rc) return;
              const char* v = static_cast<const char*>(val.mv_data);
              damage = pack::check(v, val.mv_size);
              if (damage != pack::Damage::kNone) return;
              records_intact = true;
              for (uint32_t i = 0; i < pack::count(v) && records_intact; ++i) {
                pack::Spans sp;
                pack::member(v, i, &sp);
                if (!pack::ascending(v, i)) damage = pack::Damage::kOrder;
                if (damage == pack::Damage::kNone) damage = pack::check_spans(v, val.mv_size, sp);
                if (damage != pack::Damage::kNone) return;
                records_intact = sp[pack::kRecord].length >= 8 && pack::part_intact(v, sp[pack::kRecord]);
              }
            })) {
          st = damaged("pack cursor");
          return false;
        }
        return rc == 0;
      };
      for (bool more = step(MDB_FIRST); more; more = step(MDB_NEXT)) {
        if (key.mv_size != 8) { st = Status::Corruption("pack: bad key"); break; }
        const NodeId pk = NodeId::DecodeKey(static_cast<const uint8_t*>(key.mv_data));
        if (damage != pack::Damage::kNone) {
          st = Status::Corruption("pack " + pk.ToString() + ": " + pack::damage_text(damage));
          break;
        }
        if (!records_intact) {
          st = Status::Corruption("pack " + pk.ToString() + ": a node record's checksum mismatch");
          break;
        }
        const char* v = static_cast<const char*>(val.mv_data);
        for (uint32_t i = 0; i < pack::count(v) && st.ok(); ++i) {
          pack::Spans sp;
          const NodeId n = pack::member(v, i, &sp);
          if (pack::pack_of(n, pack_shift) != pk) {
            st = Status::Corruption("pack " + pk.ToString() + " holds " + n.ToString() + ", not one of its nodes");
            break;
          }
          const std::string p(v + sp[pack::kRecord].offset + 8, sp[pack::kRecord].length - 8);
          NodeRecord r;
          st = NodeRecord::Decode(p, &r).WithContext(n.ToString());
          if (st.ok()) st = fn(n, r);
        }
        if (!st.ok()) break;
      }
      mdb_cursor_close(cur);
      if (st.ok() && rc != MDB_NOTFOUND) st = mdb_status(rc, "pack cursor");
      return st;
    });
  }

  Status get(Db db, NodeId n, std::string* payload) const {
    if (packed) {
      return read([&](MDB_txn* txn) {
        const char* p = nullptr;
        size_t size = 0;
        RETURN_IF_ERROR(get_part(txn, db, n, &p, &size));
        payload->assign(p, size);
        return Status::Ok();
      });
    }
    return read([&](MDB_txn* txn) {
      uint8_t k[8];
      n.EncodeKey(k);
      MDB_val key{8, k}, val;
      bool faulted, sum_ok;
      int rc = guarded_get(txn, dbi[db], &key, &val, &faulted, &sum_ok);
      if (faulted) return damaged(std::string(kDbs[db]) + " " + n.ToString());
      if (rc) return mdb_status(rc, std::string(kDbs[db]) + " " + n.ToString());
      if (!sum_ok && val.mv_size >= 8)
        return Status::Corruption(std::string(kDbs[db]) + " " + n.ToString() + ": checksum mismatch");
      return unseal(val, [&] { return std::string(kDbs[db]) + " " + n.ToString(); }, payload);
    });
  }
};

Store::~Store() = default;

namespace {
// LMDB's answer when lock.mdb cannot be opened for writing: no permission (another
// user's store, a read-only file), a read-only file system, or not a file at all.
bool lock_file_unwritable(int rc) { return rc == EACCES || rc == EPERM || rc == EROFS || rc == EISDIR; }
}  // namespace

int64_t Store::file_bytes() const {
  std::error_code ec;
  int64_t total = 0;
  for (const auto& e : std::filesystem::directory_iterator(path_, ec)) {
    if (e.path().filename() == "lock.mdb" || !e.is_regular_file(ec)) continue;
    const auto size = e.file_size(ec);
    if (!ec) total += static_cast<int64_t>(size);
  }
  return total;
}

namespace {
StoreFileId file_id_of(const struct stat& st) {
  return {static_cast<uint64_t>(st.st_dev), static_cast<uint64_t>(st.st_ino),
          static_cast<int64_t>(st.st_size),
          static_cast<int64_t>(st.st_mtim.tv_sec) * 1000000000 + st.st_mtim.tv_nsec};
}
}  // namespace

Result<StoreFileId> Store::CurrentFileId(const std::string& path) {
  const std::string data = (fs::path(path) / "data.mdb").string();
  struct stat st;
  if (::stat(data.c_str(), &st) != 0) {
    const int err = errno;
    if (err == ENOENT || err == ENOTDIR) return Status::NotFound(path + ": no such store");
    return Status::IoError(data + ": " + std::strerror(err));
  }
  return file_id_of(st);
}

uint64_t Store::fingerprint() const {
  const std::string m = store_meta_to_json(meta_);
  XXH64_state_t* st = XXH64_createState();
  XXH64_reset(st, 0x766f6c74726565ull);
  XXH64_update(st, m.data(), m.size());
  const uint64_t facts[4] = {file_id_.dev, file_id_.ino, static_cast<uint64_t>(file_id_.size),
                             static_cast<uint64_t>(file_id_.mtime_ns)};
  XXH64_update(st, facts, sizeof(facts));
  const uint64_t h = XXH64_digest(st);
  XXH64_freeState(st);
  return h;
}

Result<std::unique_ptr<Store>> Store::Open(const std::string& path) {
  std::error_code ec;
  if (!fs::is_directory(path, ec)) {
    // A file there (a volume given where a store was meant) is not "no such store".
    if (fs::exists(path, ec))
      return Status::NotFound(path + ": not a store (a file; a store is the directory voltree import makes)");
    return Status::NotFound(path + ": no such store");
  }
  if (is_series(path)) return resolve_step(path, std::nullopt).status();  // "give --time 0..N-1"
  if (!fs::exists(fs::path(path) / "data.mdb", ec))
    return Status::NotFound(path + ": not a voltree store (a folder with no data.mdb)");
  install_fault_handler();
  std::unique_ptr<Store> s(new Store());
  s->impl_ = std::make_unique<Impl>();
  s->path_ = path;
  Impl& im = *s->impl_;
  const unsigned flags = MDB_RDONLY | MDB_NOTLS | MDB_NORDAHEAD;
  // A store never grows once written: the map is its data file's size, not the 1 TiB its
  // writer reserved (refused under `ulimit -v` or ThreadSanitizer, and held once per store a
  // daemon opens). LMDB raises it to the committed pages if the file is shorter.
  std::error_code size_ec;
  const uintmax_t data_bytes = fs::file_size(fs::path(path) / "data.mdb", size_ec);
  // LMDB takes an empty file for a new environment and fails writing its meta pages
  // through the read-only descriptor ("Bad file descriptor"): say what it is.
  if (!size_ec && data_bytes == 0)
    return Status::Corruption(path + ": data.mdb is empty (0 bytes): not a whole store (an interrupted copy?)");
  auto open_env = [&](unsigned extra) {
    if (im.env) mdb_env_close(im.env);
    im.env = nullptr;
    int rc = mdb_env_create(&im.env);
    if (!rc) rc = mdb_env_set_maxdbs(im.env, kNumDbs);
    if (!rc) rc = mdb_env_set_maxreaders(im.env, 1024);
    if (!rc && !size_ec && data_bytes > 0) rc = mdb_env_set_mapsize(im.env, static_cast<size_t>(data_bytes));
    if (!rc) rc = mdb_env_open(im.env, path.c_str(), flags | extra, 0644);
    return rc;
  };
  int rc = open_env(0);
  if (lock_file_unwritable(rc)) {
    // Even a read-only LMDB reader opens lock.mdb for writing (its reader table). A store
    // of another user, or in a read-only directory, is read without it: safe, since a
    // store never changes once renamed into place (no writer to coordinate with).
    rc = open_env(MDB_NOLOCK);
  } else if (!rc) {
    int dead = 0;
    mdb_reader_check(im.env, &dead);  // clears reader slots of processes that died
  }
  // LMDB's words for a file it does not know ("MDB_INVALID: File is not an LMDB file").
  if (rc == MDB_INVALID || rc == MDB_VERSION_MISMATCH)
    return Status::Corruption(path + ": data.mdb is not an LMDB file of a version this reads: not a voltree store, or "
                              "one damaged at its start");
  if (rc) return mdb_status(rc, path);
  // The file must hold every page LMDB's meta says it has (mm_last_pg): a truncated file
  // would fault on the first read of a page past its end.
  {
    MDB_envinfo info;
    MDB_stat est;
    struct stat fst;
    rc = mdb_env_info(im.env, &info);
    if (!rc) rc = mdb_env_stat(im.env, &est);
    if (rc) return mdb_status(rc, path);
    // The file LMDB opened (not the path, which a re-import may have replaced since).
    const std::string data = (fs::path(path) / "data.mdb").string();
    mdb_filehandle_t fd;
    rc = mdb_env_get_fd(im.env, &fd);
    if (rc) return mdb_status(rc, path);
    if (::fstat(fd, &fst) != 0) return Status::IoError(data + ": " + std::strerror(errno));
    s->file_id_ = file_id_of(fst);
    const uint64_t need = (uint64_t{info.me_last_pgno} + 1) * est.ms_psize;
    if (static_cast<uint64_t>(fst.st_size) < need)
      return Status::Corruption(path + ": data.mdb is truncated (" + std::to_string(fst.st_size) +
                                " bytes; its LMDB meta page says " + std::to_string(need) + ": " +
                                std::to_string(info.me_last_pgno + 1) + " pages of " +
                                std::to_string(est.ms_psize) + ")");
  }
  MDB_txn* txn = nullptr;
  if (!fault_guarded([&] { rc = mdb_txn_begin(im.env, nullptr, MDB_RDONLY, &txn); })) {
    if (txn) mdb_txn_abort(txn);
    return damaged(path);
  }
  if (rc) return mdb_status(rc, path);
  // The meta first: its format version says which databases hold the values.
  auto open_db = [&](Db d) -> Status {
    if (!fault_guarded([&] { rc = mdb_dbi_open(txn, kDbs[d], 0, &im.dbi[d]); }))
      return damaged(path + ": " + kDbs[d] + " database");
    if (rc == MDB_NOTFOUND)
      return Status::Corruption(path + ": incomplete store (no " + std::string(kDbs[d]) + " database)");
    return mdb_status(rc, path);
  };
  Status st = open_db(kMeta);
  std::string header;
  if (st.ok()) {
    MDB_val key{6, const_cast<char*>("header")}, val;
    bool faulted, sum_ok;
    rc = guarded_get(txn, im.dbi[kMeta], &key, &val, &faulted, &sum_ok);
    st = faulted ? damaged(path + ": meta")
         : rc == MDB_NOTFOUND
             ? Status::Corruption(path + ": incomplete store (the import did not finish)")
             : (rc ? mdb_status(rc, path) : unseal(val, [&] { return path + ": meta"; }, &header));
  }
  if (st.ok()) st = store_meta_from_json(header, &s->meta_).WithContext(path);
  s->header_checksum_ = checksum(header.data(), header.size());
  if (st.ok()) {
    im.packed = s->meta_.format_version >= kFirstPackedFormatVersion;
    im.serial = ++g_store_serial;
    im.pack_shift = s->meta_.pack_shift;
    if (im.packed) {
      st = open_db(kPack);
    } else {
      for (Db d : kPerNodeDbs) {
        if (st.ok()) st = open_db(d);
      }
    }
  }
  if (!st.ok()) {
    mdb_txn_abort(txn);
    return st;
  }
  mdb_txn_commit(txn);  // keeps the dbi handles
  s->layout_ = Layout(s->meta_.dims, s->meta_.block);
  if (s->layout_.levels() != s->meta_.levels)
    return Status::Corruption(path + ": meta levels disagree with dims and block");
  return s;
}

// LMDB answers NOTFOUND when a damaged page hides a key (a flipped bit in the key, a
// branch that leads elsewhere): for a value that the layout or the node's record says is
// stored, that is damage, never "nothing stored" (a constant node, served as such).
namespace {
Status missing_is_corruption(Status s, const char* what, NodeId n, bool stored) {
  if (!s.IsNotFound() || !stored) return s;
  return Status::Corruption(std::string(what) + " " + n.ToString() +
                            ": missing from the store, though " +
                            (std::string(what) == "coef" ? "its node record says it is stored"
                                                         : "the layout has the node") +
                            " (the LMDB file is damaged)");
}
}  // namespace

Result<NodeRecord> Store::node(NodeId n) const {
  std::string p;
  RETURN_IF_ERROR(missing_is_corruption(impl_->get(kNode, n, &p), "node", n, layout_.exists(n)));
  NodeRecord r;
  Status st = NodeRecord::Decode(p, &r);
  if (!st.ok()) return st.WithContext(n.ToString());
  return r;
}

Result<std::string> Store::coefficients(NodeId n) const {
  ASSIGN_OR_RETURN(NodeRecord r, node(n));
  std::string p;
  Status s = impl_->get(kCoef, n, &p);
  if (s.IsNotFound() && r.is_constant()) return std::string();  // nothing stored
  RETURN_IF_ERROR(missing_is_corruption(s, "coef", n, true));
  return p;
}

Status Store::read_coefficients(NodeId n, const std::function<Status(std::string_view)>& fn) const {
  if (impl_->packed) {
    return impl_->read([&](MDB_txn* txn) -> Status {
      const char* p = nullptr;
      size_t size = 0;
      RETURN_IF_ERROR(impl_->get_part(txn, kCoef, n, &p, &size));
      return fn(std::string_view(p, size));
    });
  }
  return impl_->read([&](MDB_txn* txn) -> Status {
    uint8_t k[8];
    n.EncodeKey(k);
    MDB_val key{8, k}, val;
    bool faulted, sum_ok;
    int rc = guarded_get(txn, impl_->dbi[kCoef], &key, &val, &faulted, &sum_ok);
    if (faulted) return damaged("coef " + n.ToString());
    if (rc) return mdb_status(rc, "coef " + n.ToString());
    if (val.mv_size < 8) return Status::Corruption("coef " + n.ToString() + ": value too short");
    const char* p = static_cast<const char*>(val.mv_data);
    if (!sum_ok) return Status::Corruption("coef " + n.ToString() + ": checksum mismatch");
    return fn(std::string_view(p + 8, val.mv_size - 8));
  });
}

Result<Histogram> Store::histogram(NodeId n) const {
  std::string p;
  Status got = impl_->get(kHist, n, &p);
  // Format 5 stores a child's histogram only where it is not its table's child marginal
  // (always is, as the import builds them): the table is stored, the histogram derived.
  if (got.IsNotFound() && impl_->packed && n.level() > 0) {
    ASSIGN_OR_RETURN(CorrTable t, correspondence(n));
    return t.child_marginal();
  }
  RETURN_IF_ERROR(missing_is_corruption(got, "histogram", n, layout_.exists(n)));
  std::string rle;
  RETURN_IF_ERROR(zstd_unpack(p, &rle).WithContext("histogram " + n.ToString()));
  Histogram h;
  RETURN_IF_ERROR(histogram_decode(rle, &h).WithContext(n.ToString()));
  return h;
}

namespace {
// The table a thread decoded last (format 5): ErrorModel::Load asks for a node's histogram,
// which is its table's child marginal, and then for the table itself; one decode serves
// both. Keyed by the Store's serial number (never reused), not its address.
struct LastTable {
  uint64_t store = 0;
  NodeId node;
  CorrTable table;
};
thread_local LastTable t_last_table;
}  // namespace

Result<CorrTable> Store::correspondence(NodeId child) const {
  LastTable& last = t_last_table;
  if (impl_->packed && last.store == impl_->serial && last.node == child) return last.table;
  std::string p;
  RETURN_IF_ERROR(missing_is_corruption(impl_->get(kCorr, child, &p), "correspondence", child,
                                        child.level() > 0 && layout_.exists(child)));
  CorrTable t;
  if (impl_->packed) {
    RETURN_IF_ERROR(corr_table_decode(p, &t).WithContext(child.ToString()));
    last = {impl_->serial, child, t};
    return t;
  }
  std::string rle;
  RETURN_IF_ERROR(zstd_unpack(p, &rle).WithContext("correspondence " + child.ToString()));
  RETURN_IF_ERROR(zigzag_rle_decode(rle, &t).WithContext(child.ToString()));
  return t;
}

void Store::drop_mapped_pages() const {
  std::call_once(impl_->map_once, [&] { impl_->map = find_map_of((fs::path(path_) / "data.mdb").string()); });
  drop_map_pages(impl_->env, impl_->map);
}

Status Store::for_each_node(const std::function<Status(NodeId, const NodeRecord&)>& fn) const {
  if (impl_->packed) return impl_->for_each_packed_node(fn);
  return impl_->read([&](MDB_txn* txn) -> Status {
    MDB_cursor* cur = nullptr;
    int rc = mdb_cursor_open(txn, impl_->dbi[kNode], &cur);
    if (rc) return mdb_status(rc, "node cursor");
    MDB_val key, val;
    Status st;
    // Each step, and the checksum over the value it finds, under the fault guard.
    auto step = [&](MDB_cursor_op op) {
      uint64_t touched = 0;  // unseal below checks it; here it only reads every page once
      if (!fault_guarded([&] {
            rc = mdb_cursor_get(cur, &key, &val, op);
            if (rc == 0) touched = checksum(val.mv_data, val.mv_size);
          })) {
        st = damaged("node cursor");
        return false;
      }
      (void)touched;
      return rc == 0;
    };
    for (bool more = step(MDB_FIRST); more; more = step(MDB_NEXT)) {
      if (key.mv_size != 8) { st = Status::Corruption("node: bad key"); break; }
      NodeId n = NodeId::DecodeKey(static_cast<const uint8_t*>(key.mv_data));
      std::string p;
      st = unseal(val, [&] { return "node " + n.ToString(); }, &p);
      if (!st.ok()) break;
      NodeRecord r;
      st = NodeRecord::Decode(p, &r).WithContext(n.ToString());
      if (!st.ok()) break;
      st = fn(n, r);
      if (!st.ok()) break;
    }
    mdb_cursor_close(cur);
    if (st.ok() && rc != MDB_NOTFOUND) st = mdb_status(rc, "node cursor");
    return st;
  });
}

// ---- StoreWriter -----------------------------------------------------------------------


struct StoreWriter::Impl {
  std::string final_path, work_path;
  int format_version = kStoreFormatVersion;
  // The per-node databases: data.mdb itself (formats 2-4), or the scratch file that
  // Finish packs into data.mdb (format 5).
  MDB_env* env = nullptr;
  MapRange map;  // env's map (drop_map_pages)
  MDB_txn* txn = nullptr;
  MDB_dbi dbi[kNumDbs] = {};
  size_t pending = 0;
  bool finished = false;
  StoreMeta written;

  bool packed() const { return format_version >= kFirstPackedFormatVersion; }
  std::string scratch_file() const { return (fs::path(work_path) / kScratchFile).string(); }

  // The per-node summary (storage/node_summary.h) of the records in node_dbi, written into
  // the store's directory before the header, for the header `sealed_header` (a complete
  // layout only: a store of part of one, as some tests write, gets none and is read by the
  // record pass; so does a store whose summary could not be built).
  Status write_summary(MDB_txn* t, MDB_dbi node_dbi, const StoreMeta& meta, const std::string& sealed_header) {
    const Layout layout(meta.dims, meta.block);
    SummaryBuilder builder(layout, meta.quantizer);
    MDB_cursor* cur = nullptr;
    int rc = mdb_cursor_open(t, node_dbi, &cur);
    if (rc) return mdb_status(rc, "node cursor");
    MDB_val key, val;
    Status st;
    std::string payload;
    int64_t reads = 0;
    for (rc = mdb_cursor_get(cur, &key, &val, MDB_FIRST); rc == 0 && st.ok();
         rc = mdb_cursor_get(cur, &key, &val, MDB_NEXT)) {
      if (key.mv_size != 8) {
        st = Status::Corruption("a node key of " + std::to_string(key.mv_size) + " bytes");
        continue;  // ends the loop
      }
      const NodeId n = NodeId::DecodeKey(static_cast<const uint8_t*>(key.mv_data));
      NodeRecord r;
      st = unseal(val, [&] { return "node " + n.ToString(); }, &payload);
      if (st.ok()) st = NodeRecord::Decode(payload, &r);
      if (st.ok()) st = builder.add(n, r);
      if (++reads % kDropReads == 0) drop_map_pages(env, map);
    }
    mdb_cursor_close(cur);
    // Records that make no summary (what a writer's tests put) leave the store without one:
    // the readers' record pass meets the same problem and reports it.
    if (!st.ok()) return Status::Ok();
    if (rc != MDB_NOTFOUND) return mdb_status(rc, "node cursor");
    if (!builder.finish().ok()) return Status::Ok();
    uint64_t header_checksum;
    std::memcpy(&header_checksum, sealed_header.data(), 8);
    const bool exact = builder.exact_ranges();
    return WriteSummaryFile(work_path, header_checksum, exact, builder.take());
  }

  // A value of the scratch file, unsealed; empty when absent.
  Status scratch_value(MDB_txn* t, Db db, NodeId n, std::string* payload) {
    uint8_t k[8];
    n.EncodeKey(k);
    MDB_val key{8, k}, val;
    payload->clear();
    const int rc = mdb_get(t, dbi[db], &key, &val);
    if (rc == MDB_NOTFOUND) return Status::Ok();
    if (rc) return mdb_status(rc, std::string("reading ") + kDbs[db] + " " + n.ToString());
    return unseal(val, [&] { return std::string(kDbs[db]) + " " + n.ToString(); }, payload);
  }

  // Format 5: every node's values, read from the scratch file in key order, into packs in
  // data.mdb (appended in key order: full B-tree pages, nothing freed), then the header
  // with the bytes as packed; synced; the scratch file removed.
  Status pack_into_data_file(StoreMeta* meta) {
    struct Env {
      MDB_env* e = nullptr;
      ~Env() { if (e) mdb_env_close(e); }
    } out;
    struct Txn {
      MDB_txn* t = nullptr;
      ~Txn() { if (t) mdb_txn_abort(t); }
    } wtx, rtx;
    int rc = open_env_shrinking(&out.e, work_path, MDB_NOSYNC, kNumDbs);
    if (rc) return mdb_status(rc, work_path);
    const MapRange out_map = find_map_of((fs::path(work_path) / "data.mdb").string());
    MDB_dbi meta_dbi, pack_dbi;
    auto begin_out = [&] {
      int r = mdb_txn_begin(out.e, nullptr, 0, &wtx.t);
      if (!r) r = mdb_dbi_open(wtx.t, kDbs[kMeta], MDB_CREATE, &meta_dbi);
      if (!r) r = mdb_dbi_open(wtx.t, kDbs[kPack], MDB_CREATE, &pack_dbi);
      return mdb_status(r, work_path);
    };
    auto commit_out = [&] {
      const int r = mdb_txn_commit(wtx.t);
      wtx.t = nullptr;
      return mdb_status(r, "commit");
    };
    RETURN_IF_ERROR(begin_out());
    rc = mdb_txn_begin(env, nullptr, MDB_RDONLY, &rtx.t);
    if (rc) return mdb_status(rc, scratch_file());

    pack::Builder builder;
    NodeId current;
    size_t batch = 0;
    std::array<int64_t, pack::kParts> bytes{};
    auto flush = [&]() -> Status {
      for (int k = 0; k < pack::kParts; ++k) bytes[k] += builder.payload_bytes()[k];
      std::string v = builder.finish();
      uint8_t k[8];
      current.EncodeKey(k);
      MDB_val key{8, k}, val{v.size(), v.data()};
      const int r = mdb_put(wtx.t, pack_dbi, &key, &val, MDB_APPEND);
      if (r) return mdb_status(r, "writing pack " + current.ToString());
      batch += v.size();
      if (batch < kBatchBytes) return Status::Ok();
      batch = 0;
        RETURN_IF_ERROR(commit_out());
      return begin_out();
    };
    MDB_cursor* cur = nullptr;
    rc = mdb_cursor_open(rtx.t, dbi[kNode], &cur);
    if (rc) return mdb_status(rc, "node cursor");
    MDB_val key, val;
    Status st;
    std::string record, coef, hist, corr;
    size_t bytes_since_drop = 0, reads_since_drop = 0;
    for (rc = mdb_cursor_get(cur, &key, &val, MDB_FIRST); rc == 0 && st.ok();
         rc = mdb_cursor_get(cur, &key, &val, MDB_NEXT)) {
      const NodeId n = NodeId::DecodeKey(static_cast<const uint8_t*>(key.mv_data));
      st = unseal(val, [&] { return "node " + n.ToString(); }, &record);
      if (st.ok()) st = scratch_value(rtx.t, kCoef, n, &coef);
      if (st.ok()) st = scratch_value(rtx.t, kHist, n, &hist);
      if (st.ok()) st = scratch_value(rtx.t, kCorr, n, &corr);
      if (!st.ok()) break;
      if (!builder.empty() && pack::pack_of(n, meta->pack_shift) != current) st = flush();
      if (!st.ok()) break;
      if (builder.size() + 72 + record.size() + hist.size() + corr.size() + coef.size() > 0xffffffffu)
        return Status::Internal("pack " + current.ToString() + ": over 4 GiB");
      current = pack::pack_of(n, meta->pack_shift);
      builder.add(n, {record, hist, corr, coef});
      // What was read of the scratch file is copied into the builder: its pages go, and so
      // do those of data.mdb that the appends read.
      bytes_since_drop += record.size() + hist.size() + corr.size() + coef.size();
      reads_since_drop += 4;
      if (bytes_since_drop >= kDropBytes || reads_since_drop >= kDropReads) {
        drop_map_pages(env, map);
        drop_map_pages(out.e, out_map);
        bytes_since_drop = reads_since_drop = 0;
      }
    }
    mdb_cursor_close(cur);
    RETURN_IF_ERROR(st);
    if (rc != MDB_NOTFOUND) return mdb_status(rc, "node cursor");
    if (!builder.empty()) RETURN_IF_ERROR(flush());

    meta->stored_bytes = bytes[pack::kCoefficients];
    meta->table_bytes = bytes[pack::kHistogram] + bytes[pack::kCorrespondence];
    meta->record_bytes = bytes[pack::kRecord];
    std::string header = seal(store_meta_to_json(*meta));
    RETURN_IF_ERROR(write_summary(rtx.t, dbi[kNode], *meta, header));
    MDB_val hkey{6, const_cast<char*>("header")}, hval{header.size(), header.data()};
    rc = mdb_put(wtx.t, meta_dbi, &hkey, &hval, 0);
    if (rc) return mdb_status(rc, "writing meta");
    RETURN_IF_ERROR(commit_out());
    rc = mdb_env_sync(out.e, 1);
    if (rc) return mdb_status(rc, "sync");
    mdb_txn_abort(rtx.t);
    rtx.t = nullptr;
    mdb_env_close(env);
    env = nullptr;
    std::error_code ec;
    fs::remove(scratch_file(), ec);
    fs::remove(scratch_file() + "-lock", ec);
    if (ec) return Status::IoError(scratch_file() + ": " + ec.message());
    return Status::Ok();
  }

  ~Impl() {
    if (txn) mdb_txn_abort(txn);
    if (env) mdb_env_close(env);
    if (!finished && !work_path.empty()) {
      std::error_code ec;
      fs::remove_all(work_path, ec);  // never leave a partial store behind
    }
    if (lock_fd >= 0) ::close(lock_fd);  // after the removal: no second import clears it first
  }
  int lock_fd = -1;  // work_path, flock'ed while this writer builds there
  std::unique_ptr<RemoveOnInterrupt> interrupt_guard;  // work_path, on Ctrl-C
  Status begin() {
    int rc = mdb_txn_begin(env, nullptr, 0, &txn);
    return mdb_status(rc, "write transaction");
  }
  Status commit() {
    int rc = mdb_txn_commit(txn);
    txn = nullptr;
    pending = 0;
    return mdb_status(rc, "commit");
  }
  // Counts reads of the map (a get, a put's path, a cursor step); drops its pages every
  // kDropReads.
  void note_reads(size_t n) {
    reads_since_drop += n;
    if (reads_since_drop < kDropReads) return;
    drop_map_pages(env, map);
    reads_since_drop = 0;
  }
  size_t reads_since_drop = 0;
  Status put(Db db, NodeId n, const std::string& payload) {
    uint8_t k[8];
    n.EncodeKey(k);
    std::string v = seal(payload);
    MDB_val key{8, k}, val{v.size(), v.data()};
    int rc = mdb_put(txn, dbi[db], &key, &val, 0);
    if (rc) return mdb_status(rc, std::string("writing ") + kDbs[db] + " " + n.ToString());
    note_reads(1);
    pending += v.size() + 64;
    if (pending >= kBatchBytes) {
      RETURN_IF_ERROR(commit());
      RETURN_IF_ERROR(begin());
    }
    return Status::Ok();
  }
};

StoreWriter::~StoreWriter() = default;

bool is_voltree_store(const std::string& path) {
  struct stat st;
  if (::lstat(path.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) return false;
  auto s = Store::Open(path);
  // Unsupported: the magic matched, the format version is one this build does not read.
  return s.ok() || s.status().code() == Status::Code::kUnsupported;
}

namespace {

// An import holds an exclusive flock on its PATH.partial/ while it builds there, released
// when the process ends however it ends. The lock tells a leftover of a killed import from
// the directory of one still running (a second shell, another user of the workstation),
// which the second import would otherwise delete as stale, failing both. Returns the fd,
// or Unavailable when another process holds the lock.
Result<int> lock_partial_store(const std::string& partial, const std::string& path) {
  const int fd = ::open(partial.c_str(), O_RDONLY | O_DIRECTORY | O_NOFOLLOW | O_CLOEXEC);
  if (fd < 0) return Status::IoError(partial + ": " + std::strerror(errno));
  if (::flock(fd, LOCK_EX | LOCK_NB) != 0) {
    const int err = errno;
    ::close(fd);
    if (err == EWOULDBLOCK)
      return Status::Unavailable(path + ": another import is building it (in " + partial +
                                 "); wait for it to finish, or import to another path");
    return Status::IoError(partial + ": flock: " + std::strerror(err));
  }
  return fd;
}

// PATH.partial may be left by an import that was killed: a directory holding at most
// LMDB's two files and the scratch file of a format-5 import (and its lock). Anything else
// there is not ours to delete.
Status remove_stale_partial_store(const std::string& partial) {
  struct stat st;
  if (::lstat(partial.c_str(), &st) != 0) return Status::Ok();
  bool ours = S_ISDIR(st.st_mode);
  std::error_code ec;
  if (ours) {
    for (const auto& e : fs::directory_iterator(partial, ec)) {
      const std::string name = e.path().filename().string();
      const bool lmdb = name == "data.mdb" || name == "lock.mdb" || name == kScratchFile ||
                        name == std::string(kScratchFile) + "-lock";
      if (!lmdb || !e.is_regular_file(ec)) ours = false;
    }
  }
  if (!ours || ec)
    return Status::InvalidArgument(partial + " exists and is not a leftover of an import "
                                   "(the scratch name of this store); move it away");
  fs::remove_all(partial, ec);
  if (ec) return Status::IoError(partial + ": cannot remove a stale partial store: " + ec.message());
  return Status::Ok();
}

}  // namespace

Result<std::unique_ptr<StoreWriter>> StoreWriter::Create(const std::string& path, bool overwrite,
                                                          int format_version) {
  if (format_version < kOldestReadableFormatVersion || format_version > kStoreFormatVersion)
    return Status::InvalidArgument("cannot write store format " + std::to_string(format_version));
  std::error_code ec;
  struct stat st;
  if (::lstat(path.c_str(), &st) == 0) {
    // --force replaces a store, never an unrelated file or directory (or /dev/null): the
    // hint names --force only where it would replace what is there.
    if (!overwrite) {
      return Status::InvalidArgument(path + (is_voltree_store(path)
                                                 ? std::string(" exists (use --force to replace it)")
                                                 : std::string(" exists and is not a voltree store: not replaced "
                                                               "(move or remove it, or choose another -o)")));
    }
    if (!is_voltree_store(path))
      return Status::InvalidArgument(path + " exists and is not a voltree store; --force replaces "
                                     "only a store (remove it yourself if it is to go)");
  }
  std::unique_ptr<StoreWriter> w(new StoreWriter());
  w->impl_ = std::make_unique<Impl>();
  Impl& im = *w->impl_;
  im.final_path = path;
  im.format_version = format_version;
  const std::string partial = path + ".partial";
  if (::lstat(partial.c_str(), &st) == 0 && S_ISDIR(st.st_mode)) {
    ASSIGN_OR_RETURN(const int held, lock_partial_store(partial, path));  // a running import's: refused
    ::close(held);
  }
  RETURN_IF_ERROR(remove_stale_partial_store(partial));
  {
    // The output's folder must be there: a mistyped -o creates no folders (it made
    // /nonexist/dir for -o /nonexist/dir/x.voltree).
    const fs::path parent = fs::path(path).parent_path();
    struct stat ps;
    if (!parent.empty() && (::stat(parent.c_str(), &ps) != 0 || !S_ISDIR(ps.st_mode)))
      return Status::InvalidArgument("the folder " + parent.string() + " of " + path +
                                     (::stat(parent.c_str(), &ps) != 0 ? " does not exist" : " is not a folder"));
  }
  if (!fs::create_directories(partial, ec) || ec)
    return Status::IoError(partial + ": " + (ec ? ec.message() : "cannot create"));
  im.work_path = partial;  // from here on, the writer's to remove
  im.interrupt_guard = std::make_unique<RemoveOnInterrupt>(partial);
  ASSIGN_OR_RETURN(im.lock_fd, lock_partial_store(partial, path));
  // NOSYNC while building: the store only becomes valid after the final sync and rename.
  if (im.packed()) {
    const int rc = open_env_shrinking(&im.env, im.scratch_file(), MDB_NOSYNC | MDB_NOSUBDIR, kNumDbs);
    if (rc) return mdb_status(rc, im.scratch_file());
  } else {
    const int rc = open_env_shrinking(&im.env, im.work_path, MDB_NOSYNC, kNumDbs);
    if (rc) return mdb_status(rc, im.work_path);
  }
  im.map = find_map_of(im.packed() ? im.scratch_file() : (fs::path(im.work_path) / "data.mdb").string());
  int rc = 0;
  RETURN_IF_ERROR(im.begin());
  for (Db d : {kMeta, kNode, kCoef, kHist, kCorr}) {
    rc = mdb_dbi_open(im.txn, kDbs[d], MDB_CREATE, &im.dbi[d]);
    if (rc) return mdb_status(rc, im.work_path);
  }
  return w;
}

Status StoreWriter::put_node(NodeId n, const NodeRecord& r) { return impl_->put(kNode, n, r.Encode()); }
Result<NodeRecord> StoreWriter::get_node(NodeId n) {
  uint8_t k[8];
  n.EncodeKey(k);
  MDB_val key{8, k}, val;
  const int rc = mdb_get(impl_->txn, impl_->dbi[kNode], &key, &val);
  impl_->note_reads(1);
  if (rc == MDB_NOTFOUND) return Status::NotFound("node " + n.ToString() + " not written yet");
  if (rc) return mdb_status(rc, "reading node " + n.ToString());
  std::string payload;
  RETURN_IF_ERROR(unseal(val, [&] { return "node " + n.ToString(); }, &payload));
  NodeRecord r;
  RETURN_IF_ERROR(NodeRecord::Decode(payload, &r));
  return r;
}

Status StoreWriter::rewrite_nodes(const std::function<void(NodeId, NodeRecord*)>& fn) {
  Impl& im = *impl_;
  // Batches of records read, changed and put back, each batch one transaction: a cursor
  // does not survive the commit, so each batch starts again at the key after the last.
  constexpr size_t kBatch = 4096;
  std::optional<std::array<uint8_t, 8>> after;
  for (;;) {
    std::vector<std::pair<std::array<uint8_t, 8>, std::string>> batch;
    MDB_cursor* cur = nullptr;
    int rc = mdb_cursor_open(im.txn, im.dbi[kNode], &cur);
    if (rc) return mdb_status(rc, "node cursor");
    MDB_val key, val;
    if (after) {
      key = {8, after->data()};
      rc = mdb_cursor_get(cur, &key, &val, MDB_SET_RANGE);
      if (rc == 0 && key.mv_size == 8 && std::memcmp(key.mv_data, after->data(), 8) == 0) {
        rc = mdb_cursor_get(cur, &key, &val, MDB_NEXT);
      }
    } else {
      rc = mdb_cursor_get(cur, &key, &val, MDB_FIRST);
    }
    for (; rc == 0 && batch.size() < kBatch; rc = mdb_cursor_get(cur, &key, &val, MDB_NEXT)) {
      if (key.mv_size != 8) {
        mdb_cursor_close(cur);
        return Status::Corruption("a node key of " + std::to_string(key.mv_size) + " bytes");
      }
      std::array<uint8_t, 8> k;
      std::memcpy(k.data(), key.mv_data, 8);
      std::string payload;
      Status st = unseal(val, [&] { return NodeId::DecodeKey(k.data()).ToString(); }, &payload);
      if (!st.ok()) {
        mdb_cursor_close(cur);
        return st;
      }
      batch.emplace_back(k, std::move(payload));
      im.note_reads(1);
    }
    mdb_cursor_close(cur);
    if (rc != 0 && rc != MDB_NOTFOUND) return mdb_status(rc, "node cursor");
    if (batch.empty()) return Status::Ok();
    for (auto& [k, payload] : batch) {
      NodeRecord r;
      RETURN_IF_ERROR(NodeRecord::Decode(payload, &r));
      const NodeId n = NodeId::DecodeKey(k.data());
      fn(n, &r);
      RETURN_IF_ERROR(im.put(kNode, n, r.Encode()));
    }
    after = batch.back().first;
    if (rc == MDB_NOTFOUND) return Status::Ok();
  }
}

Status StoreWriter::put_coefficients(NodeId n, const std::string& c) { return impl_->put(kCoef, n, c); }
Status StoreWriter::put_histogram(NodeId n, const std::string& c) { return impl_->put(kHist, n, c); }
Status StoreWriter::put_correspondence(NodeId n, const std::string& c) { return impl_->put(kCorr, n, c); }

const StoreMeta& StoreWriter::written_meta() const { return impl_->written; }

Status StoreWriter::Finish(const StoreMeta& meta) {
  Impl& im = *impl_;
  // Never a store that cannot be opened: the header is read back as Open will read it.
  const std::string json = store_meta_to_json(meta);
  StoreMeta check;
  if (Status st = store_meta_from_json(json, &check); !st.ok())
    return Status::Internal("refusing to write a store that would not open: " + st.message());
  if (im.packed() != (meta.format_version >= kFirstPackedFormatVersion))
    return Status::Internal("the store's meta says format " + std::to_string(meta.format_version) +
                            ", its writer writes " + std::to_string(im.format_version));
  im.written = meta;
  im.written.pack_shift = pack::pack_shift_for(meta.block.count() * static_cast<int64_t>(dtype_size(meta.dtype)));
  if (im.packed()) {
    RETURN_IF_ERROR(im.commit());
    RETURN_IF_ERROR(im.pack_into_data_file(&im.written));
  } else {
    std::string header = seal(json);
    RETURN_IF_ERROR(im.write_summary(im.txn, im.dbi[kNode], meta, header));
    MDB_val key{6, const_cast<char*>("header")}, val{header.size(), header.data()};
    int rc = mdb_put(im.txn, im.dbi[kMeta], &key, &val, 0);
    if (rc) return mdb_status(rc, "writing meta");
    RETURN_IF_ERROR(im.commit());
    rc = mdb_env_sync(im.env, 1);
    if (rc) return mdb_status(rc, "sync");
    mdb_env_close(im.env);
    im.env = nullptr;
  }
  struct stat st;
  if (::lstat(im.final_path.c_str(), &st) != 0) {
    if (std::rename(im.work_path.c_str(), im.final_path.c_str()) != 0)
      return Status::IoError(im.final_path + ": rename failed: " + std::strerror(errno));
    im.finished = true;
    return fsync_parent_dir(im.final_path);
  }
  // Replacing a store (checked at Create; again here, since time has passed).
  if (!is_voltree_store(im.final_path))
    return Status::InvalidArgument(im.final_path + " is no longer a voltree store; not replacing it");
  // One atomic swap where the file system has it: PATH is the old store, then the new one.
  const std::string old_path = im.work_path;  // after the swap the old store is here
  if (::renameat2(AT_FDCWD, im.work_path.c_str(), AT_FDCWD, im.final_path.c_str(), RENAME_EXCHANGE) != 0) {
    if (errno != EINVAL && errno != ENOSYS && errno != ENOTSUP)
      return Status::IoError(im.final_path + ": exchange with " + im.work_path + " failed: " + std::strerror(errno));
    // No RENAME_EXCHANGE: the old store aside, the new one in. A crash in between leaves
    // both complete stores, under PATH.old and PATH.partial; never a mix.
    const std::string aside = im.final_path + ".old";
    std::error_code ec;
    if (is_voltree_store(aside)) fs::remove_all(aside, ec);
    if (std::rename(im.final_path.c_str(), aside.c_str()) != 0)
      return Status::IoError(im.final_path + ": cannot move the old store aside: " + std::strerror(errno));
    if (std::rename(im.work_path.c_str(), im.final_path.c_str()) != 0) {
      const int e = errno;
      std::rename(aside.c_str(), im.final_path.c_str());  // the old store back
      return Status::IoError(im.final_path + ": rename failed: " + std::strerror(e));
    }
    im.finished = true;
    RETURN_IF_ERROR(fsync_parent_dir(im.final_path));
    fs::remove_all(aside, ec);
    return Status::Ok();
  }
  im.finished = true;
  // The swap made durable before the old store is deleted: a crash here leaves the new
  // store at PATH and the old one at PATH.partial (removed by the next import).
  RETURN_IF_ERROR(fsync_parent_dir(im.final_path));
  std::error_code ec;
  fs::remove_all(old_path, ec);
  if (ec) return Status::IoError(old_path + ": the old store could not be removed: " + ec.message());
  return Status::Ok();
}

}  // namespace voltree
