// The only file that includes lmdb.h: every MDB_* code becomes a Status here.
#include "storage/store.h"

#include <lmdb.h>
#include <sys/stat.h>
#include <xxhash.h>

#include <cstring>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "storage/codec.h"

namespace voltree {
namespace fs = std::filesystem;

namespace {

constexpr size_t kMapSize = size_t{1} << 40;  // 1 TiB of address space; the file grows as needed
constexpr size_t kBatchBytes = size_t{64} << 20;
const char* kDbs[] = {"meta", "node", "coef", "hist", "corr"};
enum Db { kMeta = 0, kNode, kCoef, kHist, kCorr, kNumDbs };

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
  j["nodes"] = m.nodes;
  j["empty_nodes"] = m.empty_nodes;
  j["raw_bytes"] = m.raw_bytes;
  j["stored_bytes"] = m.stored_bytes;
  j["apron_bytes"] = m.apron_bytes;
  j["table_bytes"] = m.table_bytes;
  j["threshold"] = m.threshold;
  j["zstd_level"] = m.zstd_level;
  j["source"] = m.source;
  return j.dump();
}

Status store_meta_from_json(const std::string& text, StoreMeta* m) {
  try {
    auto j = nlohmann::json::parse(text);
    if (j.value("magic", "") != std::string(kStoreMagic))
      return Status::Corruption("not a voltree store (bad magic)");
    int v = j.at("format_version").get<int>();
    if (v < kOldestReadableFormatVersion || v > kStoreFormatVersion)
      return Status::Unsupported("store format version " + std::to_string(v) + ", this build reads " +
                                 std::to_string(kOldestReadableFormatVersion) + " to " +
                                 std::to_string(kStoreFormatVersion) + (v < kOldestReadableFormatVersion ? ": re-import it" : ""));
    m->format_version = v;
    auto d3 = [](const nlohmann::json& a) { return Dims3{a[0].get<int64_t>(), a[1].get<int64_t>(), a[2].get<int64_t>()}; };
    m->dims = d3(j.at("dims"));
    auto t = parse_dtype(j.at("type").get<std::string>());
    if (!t) return Status::Corruption("store meta: unknown type");
    m->dtype = *t;
    auto sp = j.at("spacing");
    m->spacing = {sp[0].get<double>(), sp[1].get<double>(), sp[2].get<double>()};
    m->block = d3(j.at("block"));
    m->levels = j.at("levels").get<int>();
    auto q = j.at("quantize");
    std::string mode = q.at("mode").get<std::string>();
    if (mode == "identity") m->quantizer = Quantizer::Identity();
    else if (mode == "uniform") m->quantizer = Quantizer::Uniform(q.at("lo").get<double>(), q.at("hi").get<double>());
    else if (mode == "histogram")
      m->quantizer = Quantizer::Histogram(q.at("edges").get<std::vector<double>>(),
                                          q.at("centers").get<std::vector<double>>());
    else return Status::Corruption("store meta: unknown quantisation " + mode);
    m->value_min = j.at("value_min").get<double>();
    m->value_max = j.at("value_max").get<double>();
    m->nodes = j.at("nodes").get<int64_t>();
    m->empty_nodes = j.at("empty_nodes").get<int64_t>();
    m->raw_bytes = j.at("raw_bytes").get<int64_t>();
    m->stored_bytes = j.at("stored_bytes").get<int64_t>();
    m->apron_bytes = j.value("apron_bytes", int64_t{0});
    m->table_bytes = j.at("table_bytes").get<int64_t>();
    m->threshold = j.value("threshold", 0.0);
    m->zstd_level = j.value("zstd_level", 0);
    m->source = j.value("source", "");
  } catch (const std::exception& e) {
    return Status::Corruption(std::string("store meta: ") + e.what());
  }
  return Status::Ok();
}

// ---- Store -----------------------------------------------------------------------------

struct Store::Impl {
  MDB_env* env = nullptr;
  MDB_dbi dbi[kNumDbs] = {};
  ~Impl() {
    if (env) mdb_env_close(env);
  }

  // Runs fn in a fresh read transaction (MDB_NOTLS: any thread, any number at once).
  template <typename F>
  Status read(F&& fn) const {
    MDB_txn* txn = nullptr;
    int rc = mdb_txn_begin(env, nullptr, MDB_RDONLY, &txn);
    if (rc) return mdb_status(rc, "read transaction");
    Status s = fn(txn);
    mdb_txn_abort(txn);
    return s;
  }

  Status get(Db db, NodeId n, std::string* payload) const {
    return read([&](MDB_txn* txn) {
      uint8_t k[8];
      n.EncodeKey(k);
      MDB_val key{8, k}, val;
      int rc = mdb_get(txn, dbi[db], &key, &val);
      if (rc) return mdb_status(rc, std::string(kDbs[db]) + " " + n.ToString());
      return unseal(val, [&] { return std::string(kDbs[db]) + " " + n.ToString(); }, payload);
    });
  }
};

Store::~Store() = default;

Result<std::unique_ptr<Store>> Store::Open(const std::string& path) {
  std::error_code ec;
  if (!fs::is_directory(path, ec)) return Status::NotFound(path + ": no such store");
  if (!fs::exists(fs::path(path) / "data.mdb", ec))
    return Status::Corruption(path + ": not a voltree store (no data.mdb)");
  std::unique_ptr<Store> s(new Store());
  s->impl_ = std::make_unique<Impl>();
  s->path_ = path;
  Impl& im = *s->impl_;
  int rc = mdb_env_create(&im.env);
  if (!rc) rc = mdb_env_set_maxdbs(im.env, kNumDbs);
  if (!rc) rc = mdb_env_set_maxreaders(im.env, 1024);
  if (!rc) rc = mdb_env_open(im.env, path.c_str(), MDB_RDONLY | MDB_NOTLS | MDB_NORDAHEAD, 0644);
  if (rc) return mdb_status(rc, path);
  int dead = 0;
  mdb_reader_check(im.env, &dead);  // clears reader slots of processes that died
  MDB_txn* txn = nullptr;
  rc = mdb_txn_begin(im.env, nullptr, MDB_RDONLY, &txn);
  if (rc) return mdb_status(rc, path);
  for (int d = 0; d < kNumDbs; ++d) {
    rc = mdb_dbi_open(txn, kDbs[d], 0, &im.dbi[d]);
    if (rc) {
      mdb_txn_abort(txn);
      return rc == MDB_NOTFOUND ? Status::Corruption(path + ": incomplete store (no " +
                                                     std::string(kDbs[d]) + " database)")
                                : mdb_status(rc, path);
    }
  }
  MDB_val key{6, const_cast<char*>("header")}, val;
  rc = mdb_get(txn, im.dbi[kMeta], &key, &val);
  std::string header;
  Status st = rc == MDB_NOTFOUND
                  ? Status::Corruption(path + ": incomplete store (the import did not finish)")
                  : (rc ? mdb_status(rc, path) : unseal(val, [&] { return path + ": meta"; }, &header));
  mdb_txn_commit(txn);  // keeps the dbi handles
  RETURN_IF_ERROR(st);
  RETURN_IF_ERROR(store_meta_from_json(header, &s->meta_).WithContext(path));
  s->layout_ = Layout(s->meta_.dims, s->meta_.block);
  if (s->layout_.levels() != s->meta_.levels)
    return Status::Corruption(path + ": meta levels disagree with dims and block");
  return s;
}

Result<NodeRecord> Store::node(NodeId n) const {
  std::string p;
  RETURN_IF_ERROR(impl_->get(kNode, n, &p));
  NodeRecord r;
  Status st = NodeRecord::Decode(p, &r);
  if (!st.ok()) return st.WithContext(n.ToString());
  return r;
}

Result<std::string> Store::coefficients(NodeId n) const {
  std::string p;
  Status s = impl_->get(kCoef, n, &p);
  if (s.IsNotFound()) return std::string();  // constant node: nothing stored
  RETURN_IF_ERROR(s);
  return p;
}

Status Store::read_coefficients(NodeId n, const std::function<Status(std::string_view)>& fn) const {
  return impl_->read([&](MDB_txn* txn) -> Status {
    uint8_t k[8];
    n.EncodeKey(k);
    MDB_val key{8, k}, val;
    int rc = mdb_get(txn, impl_->dbi[kCoef], &key, &val);
    if (rc) return mdb_status(rc, "coef " + n.ToString());
    if (val.mv_size < 8) return Status::Corruption("coef " + n.ToString() + ": value too short");
    const char* p = static_cast<const char*>(val.mv_data);
    uint64_t want;
    std::memcpy(&want, p, 8);
    if (checksum(p + 8, val.mv_size - 8) != want)
      return Status::Corruption("coef " + n.ToString() + ": checksum mismatch");
    return fn(std::string_view(p + 8, val.mv_size - 8));
  });
}

Result<Histogram> Store::histogram(NodeId n) const {
  std::string p;
  RETURN_IF_ERROR(impl_->get(kHist, n, &p));
  std::string rle;
  RETURN_IF_ERROR(zstd_unpack(p, &rle).WithContext("histogram " + n.ToString()));
  Histogram h;
  RETURN_IF_ERROR(histogram_decode(rle, &h).WithContext(n.ToString()));
  return h;
}

Result<CorrTable> Store::correspondence(NodeId child) const {
  std::string p;
  RETURN_IF_ERROR(impl_->get(kCorr, child, &p));
  std::string rle;
  RETURN_IF_ERROR(zstd_unpack(p, &rle).WithContext("correspondence " + child.ToString()));
  CorrTable t;
  RETURN_IF_ERROR(zigzag_rle_decode(rle, &t).WithContext(child.ToString()));
  return t;
}

Status Store::for_each_node(const std::function<Status(NodeId, const NodeRecord&)>& fn) const {
  return impl_->read([&](MDB_txn* txn) -> Status {
    MDB_cursor* cur = nullptr;
    int rc = mdb_cursor_open(txn, impl_->dbi[kNode], &cur);
    if (rc) return mdb_status(rc, "node cursor");
    MDB_val key, val;
    Status st;
    for (rc = mdb_cursor_get(cur, &key, &val, MDB_FIRST); rc == 0;
         rc = mdb_cursor_get(cur, &key, &val, MDB_NEXT)) {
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

Result<Store::DbStats> Store::db_stats(const std::string& name) const {
  int d = -1;
  for (int i = 0; i < kNumDbs; ++i)
    if (name == kDbs[i]) d = i;
  if (d < 0) return Status::InvalidArgument("no database " + name);
  DbStats out;
  Status st = impl_->read([&](MDB_txn* txn) -> Status {
    MDB_cursor* cur = nullptr;
    int rc = mdb_cursor_open(txn, impl_->dbi[d], &cur);
    if (rc) return mdb_status(rc, "cursor");
    MDB_val key, val;
    for (rc = mdb_cursor_get(cur, &key, &val, MDB_FIRST); rc == 0;
         rc = mdb_cursor_get(cur, &key, &val, MDB_NEXT)) {
      out.entries++;
      out.bytes += static_cast<int64_t>(val.mv_size);
    }
    mdb_cursor_close(cur);
    return Status::Ok();
  });
  RETURN_IF_ERROR(st);
  return out;
}

// ---- StoreWriter -----------------------------------------------------------------------

struct StoreWriter::Impl {
  std::string final_path, work_path;
  MDB_env* env = nullptr;
  MDB_txn* txn = nullptr;
  MDB_dbi dbi[kNumDbs] = {};
  size_t pending = 0;
  bool finished = false;

  ~Impl() {
    if (txn) mdb_txn_abort(txn);
    if (env) mdb_env_close(env);
    if (!finished && !work_path.empty()) {
      std::error_code ec;
      fs::remove_all(work_path, ec);  // never leave a partial store behind
    }
  }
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
  Status put(Db db, NodeId n, const std::string& payload) {
    uint8_t k[8];
    n.EncodeKey(k);
    std::string v = seal(payload);
    MDB_val key{8, k}, val{v.size(), v.data()};
    int rc = mdb_put(txn, dbi[db], &key, &val, 0);
    if (rc) return mdb_status(rc, std::string("writing ") + kDbs[db] + " " + n.ToString());
    pending += v.size() + 64;
    if (pending >= kBatchBytes) {
      RETURN_IF_ERROR(commit());
      RETURN_IF_ERROR(begin());
    }
    return Status::Ok();
  }
};

StoreWriter::~StoreWriter() = default;

Result<std::unique_ptr<StoreWriter>> StoreWriter::Create(const std::string& path, bool overwrite) {
  std::error_code ec;
  if (fs::exists(path, ec) && !overwrite)
    return Status::InvalidArgument(path + " exists (use --force to replace it)");
  std::unique_ptr<StoreWriter> w(new StoreWriter());
  w->impl_ = std::make_unique<Impl>();
  Impl& im = *w->impl_;
  im.final_path = path;
  im.work_path = path + ".partial";
  fs::remove_all(im.work_path, ec);
  if (!fs::create_directories(im.work_path, ec) || ec)
    return Status::IoError(im.work_path + ": " + (ec ? ec.message() : "cannot create"));
  int rc = mdb_env_create(&im.env);
  if (!rc) rc = mdb_env_set_maxdbs(im.env, kNumDbs);
  if (!rc) rc = mdb_env_set_mapsize(im.env, kMapSize);
  // NOSYNC while building: the store only becomes valid after the final sync and rename.
  if (!rc) rc = mdb_env_open(im.env, im.work_path.c_str(), MDB_NOSYNC, 0644);
  if (rc) return mdb_status(rc, im.work_path);
  RETURN_IF_ERROR(im.begin());
  for (int d = 0; d < kNumDbs; ++d) {
    rc = mdb_dbi_open(im.txn, kDbs[d], MDB_CREATE, &im.dbi[d]);
    if (rc) return mdb_status(rc, im.work_path);
  }
  return w;
}

Status StoreWriter::put_node(NodeId n, const NodeRecord& r) { return impl_->put(kNode, n, r.Encode()); }
Status StoreWriter::put_coefficients(NodeId n, const std::string& c) { return impl_->put(kCoef, n, c); }
Status StoreWriter::put_histogram(NodeId n, const std::string& c) { return impl_->put(kHist, n, c); }
Status StoreWriter::put_correspondence(NodeId n, const std::string& c) { return impl_->put(kCorr, n, c); }

Result<NodeRecord> StoreWriter::get_node(NodeId n) {
  uint8_t k[8];
  n.EncodeKey(k);
  MDB_val key{8, k}, val;
  int rc = mdb_get(impl_->txn, impl_->dbi[kNode], &key, &val);
  if (rc) return mdb_status(rc, "node " + n.ToString());
  std::string p;
  RETURN_IF_ERROR(unseal(val, [&] { return "node " + n.ToString(); }, &p));
  NodeRecord r;
  RETURN_IF_ERROR(NodeRecord::Decode(p, &r));
  return r;
}

Status StoreWriter::Finish(const StoreMeta& meta) {
  Impl& im = *impl_;
  std::string header = seal(store_meta_to_json(meta));
  MDB_val key{6, const_cast<char*>("header")}, val{header.size(), header.data()};
  int rc = mdb_put(im.txn, im.dbi[kMeta], &key, &val, 0);
  if (rc) return mdb_status(rc, "writing meta");
  RETURN_IF_ERROR(im.commit());
  rc = mdb_env_sync(im.env, 1);
  if (rc) return mdb_status(rc, "sync");
  mdb_env_close(im.env);
  im.env = nullptr;
  std::error_code ec;
  if (fs::exists(im.final_path, ec)) fs::remove_all(im.final_path, ec);
  fs::rename(im.work_path, im.final_path, ec);
  if (ec) return Status::IoError(im.final_path + ": " + ec.message());
  im.finished = true;
  return Status::Ok();
}

}  // namespace voltree
