#include "storage/reconstruct.h"

#include <algorithm>
#include <condition_variable>
#include <cstring>
#include <list>
#include <mutex>
#include <unordered_map>
#include <unordered_set>

#include "storage/node_codec.h"
#include "storage/voxel.h"

namespace voltree {
namespace {

size_t face_bytes(const Store& s) {
  const Dims3 b = s.layout().block();
  return static_cast<size_t>(2 * (b.y * b.z + b.x * b.z + b.x * b.y)) * dtype_size(s.meta().dtype);
}

// Offsets (in values) of the six planes in Block::faces: x planes are [z][y], y planes
// [z][x], z planes [y][x].
struct FaceOffsets {
  int64_t at[3][2];
  explicit FaceOffsets(const Dims3& b) {
    at[0][0] = 0;
    at[0][1] = b.y * b.z;
    at[1][0] = 2 * b.y * b.z;
    at[1][1] = at[1][0] + b.x * b.z;
    at[2][0] = at[1][0] + 2 * b.x * b.z;
    at[2][1] = at[2][0] + b.x * b.y;
  }
};

}  // namespace

// An LRU of interiors keyed by node, bounded in bytes (a constant node costs a few bytes:
// no voxels). Lookups hand out shared pointers, so an entry evicted while another thread
// copies from it stays alive until that copy is done; the buffers of evicted entries that
// nobody holds are reused, so a steady stream of rebuilds allocates nothing.
class Reconstructor::InteriorCache {
 public:
  InteriorCache(size_t capacity_bytes, size_t block_bytes, size_t face_bytes)
      : capacity_(capacity_bytes), block_bytes_(block_bytes), face_bytes_(face_bytes) {}

  // n's entry. Or, when there is none and no other thread is rebuilding n, a claim: the
  // caller rebuilds n, inserts it, and releases the claim (Claim below), so that two workers
  // whose blocks touch never decode the same neighbour twice. While another thread
  // holds n's claim this waits. A claim is held only while decoding, which waits for
  // nothing but the node's ancestors, so the waits cannot form a cycle.
  Interior find_or_claim(NodeId n, bool* claimed, bool wait = true, bool* busy = nullptr) {
    std::unique_lock<std::mutex> l(mu_);
    while (true) {
      auto it = map_.find(n);
      if (it != map_.end()) {
        lru_.splice(lru_.begin(), lru_, it->second.pos);
        ++hits_;
        *claimed = false;
        return it->second.block;
      }
      if (claims_.insert(n).second) {
        *claimed = true;
        return nullptr;
      }
      if (!wait) {
        *claimed = false;
        *busy = true;
        return nullptr;
      }
      cv_.wait(l);
    }
  }

  // The entries of those of ids[0..n) that are present (others left null), under one
  // lock: an apron's 26 neighbours cost one lock, not 26 (workers share the cache).
  void find_present(const NodeId* ids, int n, Interior* out) {
    std::lock_guard<std::mutex> l(mu_);
    for (int i = 0; i < n; ++i) {
      auto it = map_.find(ids[i]);
      if (it == map_.end()) continue;
      lru_.splice(lru_.begin(), lru_, it->second.pos);
      ++hits_;
      out[i] = it->second.block;
    }
  }

  void release(NodeId n) {
    {
      std::lock_guard<std::mutex> l(mu_);
      claims_.erase(n);
    }
    cv_.notify_all();
  }

  // A buffer of `voxels` (block_bytes) or faces (face_bytes), recycled when one is free.
  Buffer buffer(bool voxels) {
    {
      std::lock_guard<std::mutex> l(mu_);
      auto& list = voxels ? free_voxels_ : free_faces_;
      if (!list.empty()) {
        Buffer b = std::move(list.back());
        list.pop_back();
        return b;
      }
    }
    return std::make_shared<std::vector<char>>(voxels ? block_bytes_ : face_bytes_);
  }

  // Keeps b as n's interior (a concurrent insert of the same node keeps the first).
  void insert(NodeId n, Interior b) {
    const size_t c = cost(*b);
    if (c > capacity_) return;
    std::lock_guard<std::mutex> l(mu_);
    if (map_.count(n)) return;
    lru_.push_front(n);
    map_[n] = {std::move(b), lru_.begin()};
    used_ += c;
    while (used_ > capacity_) {
      auto it = map_.find(lru_.back());
      used_ -= cost(*it->second.block);
      recycle(std::move(it->second.block));
      map_.erase(it);
      lru_.pop_back();
    }
  }

  // Keeps only the faces of n's entry (its voxels were asked for and copied out; what is
  // left to serve is its neighbours' aprons).
  void drop_voxels(NodeId n) {
    std::lock_guard<std::mutex> l(mu_);
    auto it = map_.find(n);
    if (it == map_.end() || !it->second.block->voxels) return;
    auto lean = std::make_shared<Block>(*it->second.block);
    lean->voxels = nullptr;
    used_ -= block_bytes_;
    recycle(std::move(it->second.block));
    it->second.block = std::move(lean);
  }

  // Forgets every entry; the buffers nobody holds are kept for reuse.
  void clear() {
    std::lock_guard<std::mutex> l(mu_);
    for (auto& [n, e] : map_) recycle(std::move(e.block));
    map_.clear();
    lru_.clear();
    used_ = 0;
  }

  uint64_t hits() {
    std::lock_guard<std::mutex> l(mu_);
    return hits_;
  }

 private:
  static constexpr size_t kConstantCost = 64;
  size_t cost(const Block& b) const {
    return b.constant ? kConstantCost : (b.voxels ? block_bytes_ : 0) + face_bytes_;
  }
  // REQUIRES: mu_ held. Keeps the buffers of a block that only this cache held, up to the
  // capacity's worth.
  void recycle(Interior b) {
    if (b.use_count() != 1 || b->constant) return;
    if (b->voxels && b->voxels.use_count() == 1 && free_voxels_.size() * block_bytes_ < capacity_)
      free_voxels_.push_back(b->voxels);
    if (b->faces && b->faces.use_count() == 1 && free_faces_.size() * face_bytes_ < capacity_)
      free_faces_.push_back(b->faces);
  }
  struct Entry {
    Interior block;
    std::list<NodeId>::iterator pos;
  };
  const size_t capacity_, block_bytes_, face_bytes_;
  std::mutex mu_;
  std::list<NodeId> lru_;
  std::unordered_map<NodeId, Entry> map_;
  std::unordered_set<NodeId> claims_;  // nodes being rebuilt by some thread
  std::condition_variable cv_;         // a claim was released
  std::vector<Buffer> free_voxels_, free_faces_;
  size_t used_ = 0;
  uint64_t hits_ = 0;
};

Reconstructor::Reconstructor(const Store& store, size_t neighbour_cache_bytes)
    : store_(store),
      block_bytes_(static_cast<size_t>(store.layout().voxels_with_apron()) *
                   dtype_size(store.meta().dtype)),
      apron_stored_(store.meta().format_version < 3),
      cache_(std::make_unique<InteriorCache>(neighbour_cache_bytes, block_bytes_, face_bytes(store))) {}

Reconstructor::~Reconstructor() = default;

Reconstructor::Stats Reconstructor::stats() const {
  return {decoded_.load(), indirect_decoded_.load(), cache_->hits(), clamped_aprons_.load()};
}

void Reconstructor::drop_cache() const { cache_->clear(); }

Status Reconstructor::decode(NodeId n, const NodeRecord& rec, const void* parent_voxels, void* out) const {
  ++decoded_;
  const StoreMeta& m = store_.meta();
  const bool narrow = m.dtype == DataType::kI16 && m.threshold == 0 && rec.max - rec.min <= kNarrowSpan;
  Status s = store_.read_coefficients(n, [&](std::string_view coef) {
    return decode_node(store_.layout(), n, m.dtype, coef, parent_voxels, narrow, out);
  });
  if (s.IsNotFound()) return Status::Corruption(n.ToString() + ": coefficients missing");
  return s.WithContext(store_.path());
}

void Reconstructor::extract_faces(const void* v, Block* blk) const {
  const Dims3 b = store_.layout().block();
  const FaceOffsets fo(b);
  blk->faces = cache_->buffer(/*voxels=*/false);
  dispatch_dtype(store_.meta().dtype, [&](auto tag) {
    using T = decltype(tag);
    const T* in = static_cast<const T*>(v);
    T* f = reinterpret_cast<T*>(blk->faces->data());
    for (int64_t z = 0; z < b.z; ++z) {
      for (int64_t y = 0; y < b.y; ++y) {
        const T* row = in + apron_index(b, 0, y, z);
        f[fo.at[0][0] + z * b.y + y] = row[0];
        f[fo.at[0][1] + z * b.y + y] = row[b.x - 1];
      }
      std::copy_n(in + apron_index(b, 0, 0, z), b.x, f + fo.at[1][0] + z * b.x);
      std::copy_n(in + apron_index(b, 0, b.y - 1, z), b.x, f + fo.at[1][1] + z * b.x);
    }
    for (int64_t y = 0; y < b.y; ++y) {
      std::copy_n(in + apron_index(b, 0, y, 0), b.x, f + fo.at[2][0] + y * b.x);
      std::copy_n(in + apron_index(b, 0, y, b.z - 1), b.x, f + fo.at[2][1] + y * b.x);
    }
  });
}

// The voxels a child's decode reads from its parent's entry (a constant parent: filled
// into a per-thread buffer).
const void* Reconstructor::parent_voxels(const Block& p) const {
  if (p.constant) {
    thread_local std::vector<char> filled;
    filled.resize(block_bytes_);
    fill_constant(store_.layout(), store_.meta().dtype, p.value, filled.data());
    return filled.data();
  }
  return p.voxels ? p.voxels->data() : nullptr;
}

// A claim from find_or_claim, released when it goes out of scope (after the insert, or
// on an error path without one).
class Reconstructor::Claim {
 public:
  Claim(InteriorCache& c, NodeId n) : c_(c), n_(n) {}
  ~Claim() {
    if (held) c_.release(n_);
  }
  Claim(const Claim&) = delete;
  Claim& operator=(const Claim&) = delete;
  bool held = false;

 private:
  InteriorCache& c_;
  NodeId n_;
};

Result<Reconstructor::Interior> Reconstructor::interior(NodeId n, bool wait) const {
  Claim claim(*cache_, n);
  bool busy = false;
  if (Interior hit = cache_->find_or_claim(n, &claim.held, wait, &busy)) return hit;
  if (busy) return Interior();  // another thread is rebuilding it
  ASSIGN_OR_RETURN(NodeRecord rec, store_.node(n));
  auto b = std::make_shared<Block>();
  if (rec.is_constant()) {
    b->constant = true;
    b->value = rec.constant;
    cache_->insert(n, b);
    return Interior(std::move(b));
  }
  Interior parent;
  const void* pv = nullptr;
  if (n.level() > 0) {
    ASSIGN_OR_RETURN(parent, interior(store_.layout().parent(n)));
    pv = parent_voxels(*parent);
    // A parent's entry keeps its voxels (only leaves drop theirs).
    if (!pv) return Status::Internal(n.ToString() + ": parent cached without its voxels");
  }
  // Kept whole: the walk that asked for it as a neighbour usually asks for it next.
  b->voxels = cache_->buffer(/*voxels=*/true);
  RETURN_IF_ERROR(decode(n, rec, pv, b->voxels->data()));
  ++indirect_decoded_;
  extract_faces(b->voxels->data(), b.get());
  cache_->insert(n, b);
  return Interior(std::move(b));
}

Status Reconstructor::from_parent(NodeId n, const void* parent, void* out) const {
  const Layout& layout = store_.layout();
  if (!layout.exists(n)) return Status::InvalidArgument(n.ToString() + ": no such node");
  if (n.level() > 0 && parent == nullptr)
    return Status::InvalidArgument(n.ToString() + ": parent needed");
  bool constant = false;
  double value = 0;
  Claim claim(*cache_, n);
  if (Interior hit = cache_->find_or_claim(n, &claim.held); hit && (hit->constant || hit->voxels)) {
    constant = hit->constant;
    value = hit->value;
    if (constant) {
      fill_constant(layout, store_.meta().dtype, value, out);
    } else {
      std::memcpy(out, hit->voxels->data(), block_bytes_);
      hit.reset();
      if (layout.is_leaf(n)) cache_->drop_voxels(n);  // a leaf is nobody's parent
    }
  } else if (hit) {
    ASSIGN_OR_RETURN(NodeRecord rec, store_.node(n));
    RETURN_IF_ERROR(decode(n, rec, parent, out));  // only its faces were kept
  } else {
    ASSIGN_OR_RETURN(NodeRecord rec, store_.node(n));
    auto b = std::make_shared<Block>();
    if (rec.is_constant()) {
      constant = b->constant = true;
      value = b->value = rec.constant;
      fill_constant(layout, store_.meta().dtype, value, out);
    } else {
      RETURN_IF_ERROR(decode(n, rec, parent, out));
      // Its neighbours' aprons need its faces; a node with children may be the parent of
      // a neighbour that one of them rebuilds, so it keeps its voxels too.
      extract_faces(out, b.get());
      if (!layout.is_leaf(n)) {
        b->voxels = cache_->buffer(/*voxels=*/true);
        std::memcpy(b->voxels->data(), out, block_bytes_);
      }
    }
    cache_->insert(n, std::move(b));
  }
  if (claim.held) {
    claim.held = false;  // released before the apron, which waits for the neighbours
    cache_->release(n);
  }
  if (apron_stored_) return Status::Ok();
  return dispatch_dtype(store_.meta().dtype, [&](auto tag) {
    using T = decltype(tag);
    return fill_apron<T>(n, constant, value, static_cast<T*>(out));
  });
}

Status Reconstructor::reconstruct(NodeId n, void* out) const {
  const Layout& layout = store_.layout();
  if (!layout.exists(n)) return Status::InvalidArgument(n.ToString() + ": no such node");
  if (n.level() == 0) return from_parent(n, nullptr, out);
  ASSIGN_OR_RETURN(Interior parent, interior(layout.parent(n)));
  const void* pv = parent_voxels(*parent);
  if (!pv) return Status::Internal(n.ToString() + ": parent cached without its voxels");
  return from_parent(n, pv, out);
}

// The apron voxel at tile coordinate c (-1 or b) along an axis is the level's voxel at
// q = clamp(lo + c, 0, valid - 1) (layout.h), which lies in the block `q / b` — the
// neighbour, or this block at the volume's edge — at q mod b. Interior coordinates map to
// themselves in the neighbour next to this block along the other axes: its interior
// holds the same clamped copies past the valid extent as this block's. Along an axis
// where the source is a neighbour (offset ±1) the source coordinate is that neighbour's
// boundary plane (b - 1 below, 0 above), so every voxel taken from a neighbour is on one
// of its faces, and the faces are what the cache keeps.
template <typename T>
Status Reconstructor::fill_apron(NodeId n, bool self_constant, double value, T* out) const {
  const Layout& layout = store_.layout();
  const Dims3 b = layout.block(), d = layout.level_dims(n.level());
  const Int3 pos = n.position();
  const Box3 tile = layout.tile(n);
  const FaceOffsets fo(b);
  // Per axis, the three ranges of tile coordinates: [-1], [0, b), [b]; for each, the block
  // offset of the source (-1, 0, +1) and the first source coordinate in it.
  struct Range {
    int64_t begin, count, offset, src;
  };
  Range r[3][3];
  const int64_t lo[3] = {tile.lo.x, tile.lo.y, tile.lo.z}, p0[3] = {pos.x, pos.y, pos.z};
  for (int a = 0; a < 3; ++a) {
    auto side = [&](int64_t c) {
      const int64_t q = std::clamp<int64_t>(lo[a] + c, 0, d[a] - 1);
      const int64_t blk = q / b[a];
      return Range{c, 1, blk - p0[a], q - blk * b[a]};
    };
    r[a][0] = side(-1);
    r[a][1] = Range{0, b[a], 0, 0};
    r[a][2] = side(b[a]);
  }
  const T self_value = static_cast<T>(value);
  // The neighbours the ranges read from, fetched once each (several ranges can share one at
  // the volume's edges): those cached in one go, the others rebuilt below.
  Interior held[27];
  bool damaged[27] = {};  // a neighbour whose rebuild found damaged values: clamped to our own
  {
    NodeId ids[27];
    int slot[27], count = 0;
    bool want[27] = {};
    for (int iz = 0; iz < 3; ++iz)
      for (int iy = 0; iy < 3; ++iy)
        for (int ix = 0; ix < 3; ++ix) {
          const int64_t ox = r[0][ix].offset, oy = r[1][iy].offset, oz = r[2][iz].offset;
          const int k = static_cast<int>((ox + 1) + 3 * ((oy + 1) + 3 * (oz + 1)));
          if ((ox == 0 && oy == 0 && oz == 0) || want[k]) continue;
          want[k] = true;
          ids[count] = NodeId::Make(n.level(), pos.x + ox, pos.y + oy, pos.z + oz);
          slot[count++] = k;
        }
    Interior found[27];
    cache_->find_present(ids, count, found);
    // The missing ones: rebuild those nobody else is rebuilding first, then wait for the
    // rest, which are then most likely done.
    bool lost[27] = {};
    for (int pass = 0; pass < 2; ++pass)
      for (int i = 0; i < count; ++i) {
        if (found[i] || lost[i]) continue;
        auto got = interior(ids[i], /*wait=*/pass == 1);
        if (got.ok()) {
          found[i] = std::move(got).value();
        } else if (got.status().IsCorruption()) {
          lost[i] = true;
        } else {
          return got.status();
        }
      }
    bool any = false;
    for (int i = 0; i < count; ++i) {
      held[slot[i]] = std::move(found[i]);
      damaged[slot[i]] = lost[i];
      any |= lost[i];
      if (lost[i] && damage_listener_) damage_listener_(n, ids[i]);
    }
    if (any) ++clamped_aprons_;
  }
  for (int iz = 0; iz < 3; ++iz)
    for (int iy = 0; iy < 3; ++iy)
      for (int ix = 0; ix < 3; ++ix) {
        if (ix == 1 && iy == 1 && iz == 1) continue;  // the interior
        const Range &rx = r[0][ix], &ry = r[1][iy], &rz = r[2][iz];
        auto dst = [&](int64_t y, int64_t z) { return out + apron_index(b, rx.begin, ry.begin + y, rz.begin + z); };
        if (rx.offset == 0 && ry.offset == 0 && rz.offset == 0) {
          if (self_constant) continue;  // its own voxels at the volume's edge: already there
          for (int64_t z = 0; z < rz.count; ++z)
            for (int64_t y = 0; y < ry.count; ++y)
              std::copy_n(out + apron_index(b, rx.src, ry.src + y, rz.src + z), rx.count, dst(y, z));
          continue;
        }
        const int k = static_cast<int>((rx.offset + 1) + 3 * ((ry.offset + 1) + 3 * (rz.offset + 1)));
        if (damaged[k]) {
          if (self_constant) continue;  // the apron holds our value already
          // Our own nearest voxels, as at the volume's edge.
          auto near = [&](const Range& rg, int64_t side) { return rg.offset < 0 ? 0 : rg.offset > 0 ? side - 1 : rg.src; };
          const int64_t sx = near(rx, b.x), sy = near(ry, b.y), sz = near(rz, b.z);
          for (int64_t z = 0; z < rz.count; ++z)
            for (int64_t y = 0; y < ry.count; ++y) {
              const T* from = out + apron_index(b, sx, ry.offset ? sy : sy + y, rz.offset ? sz : sz + z);
              if (rx.offset) std::fill_n(dst(y, z), rx.count, *from);
              else std::copy_n(from, rx.count, dst(y, z));
            }
          continue;
        }
        Interior& h = held[k];
        if (!h) return Status::Internal(n.ToString() + ": a neighbour of the apron was not fetched");
        if (h->constant) {
          const T v = static_cast<T>(h->value);
          // A constant node's apron already holds its value.
          if (self_constant && std::memcmp(&v, &self_value, sizeof(T)) == 0) continue;
          for (int64_t z = 0; z < rz.count; ++z)
            for (int64_t y = 0; y < ry.count; ++y) std::fill_n(dst(y, z), rx.count, v);
          continue;
        }
        // The plane of the first axis along which the source is a neighbour.
        const T* f = reinterpret_cast<const T*>(h->faces->data());
        if (rx.offset != 0) {
          const T* plane = f + fo.at[0][rx.offset < 0 ? 1 : 0];
          const int64_t row = b.x + 2;  // one voxel per row of the block: a column, strided
          for (int64_t z = 0; z < rz.count; ++z) {
            T* to = dst(0, z);
            const T* from = plane + (rz.src + z) * b.y + ry.src;
            for (int64_t y = 0; y < ry.count; ++y) to[y * row] = from[y];
          }
        } else if (ry.offset != 0) {
          const T* plane = f + fo.at[1][ry.offset < 0 ? 1 : 0];
          for (int64_t z = 0; z < rz.count; ++z)
            std::copy_n(plane + (rz.src + z) * b.x + rx.src, rx.count, dst(0, z));
        } else {
          const T* plane = f + fo.at[2][rz.offset < 0 ? 1 : 0];
          for (int64_t y = 0; y < ry.count; ++y)
            std::copy_n(plane + (ry.src + y) * b.x + rx.src, rx.count, dst(y, 0));
        }
      }
  return Status::Ok();
}

}  // namespace voltree
