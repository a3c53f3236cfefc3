#include "storage/summary_tables.h"

#include <algorithm>
#include <bit>
#include <cstring>
#include <type_traits>

namespace voltree {
namespace {

void put_varint(std::string* out, uint64_t v) {
  while (v >= 0x80) {
    out->push_back(static_cast<char>((v & 0x7f) | 0x80));
    v >>= 7;
  }
  out->push_back(static_cast<char>(v));
}

bool get_varint(const std::string& in, size_t* pos, uint64_t* v) {
  uint64_t r = 0;
  for (int shift = 0; shift < 64 && *pos < in.size(); shift += 7) {
    uint8_t b = static_cast<uint8_t>(in[(*pos)++]);
    r |= static_cast<uint64_t>(b & 0x7f) << shift;
    if (!(b & 0x80)) {
      *v = r;
      return true;
    }
  }
  return false;
}

// Diagonal order 0, +1, -1, +2, -2, ...: diagonal d = child - parent has 256 - |d| cells.
struct ZigzagPath {
  int16_t parent[65536], child[65536];
  int32_t index[65536];  // [parent * 256 + child] -> position on the path
  ZigzagPath() {
    int k = 0;
    for (int m = 0; m < 511; ++m) {
      int d = (m + 1) / 2 * (m % 2 ? 1 : -1);
      for (int p = std::max(0, -d); p < 256 && p + d < 256; ++p) {
        parent[k] = static_cast<int16_t>(p);
        child[k] = static_cast<int16_t>(p + d);
        index[p * 256 + p + d] = k;
        ++k;
      }
    }
  }
};

const ZigzagPath& path() {
  static const ZigzagPath p;
  return p;
}

}  // namespace

uint64_t Histogram::total() const {
  uint64_t t = 0;
  for (uint32_t c : count) t += c;
  return t;
}

uint64_t CorrTable::total() const {
  uint64_t t = 0;
  for (const auto& e : entries) t += e.count;
  return t;
}

Histogram CorrTable::child_marginal() const {
  Histogram h;
  for (const auto& e : entries) h.count[e.child] += e.count;
  return h;
}

Histogram CorrTable::parent_marginal() const {
  Histogram h;
  for (const auto& e : entries) h.count[e.parent] += e.count;
  return h;
}

int zigzag_index(int parent, int child) { return path().index[parent * 256 + child]; }

void zigzag_cell(int index, int* parent, int* child) {
  *parent = path().parent[index];
  *child = path().child[index];
}

std::string zigzag_rle_encode(const CorrTable& table) {
  std::vector<std::pair<int, uint32_t>> cells;
  cells.reserve(table.entries.size());
  for (const auto& e : table.entries) cells.emplace_back(zigzag_index(e.parent, e.child), e.count);
  std::sort(cells.begin(), cells.end());
  std::string out;
  int next = 0;
  for (const auto& [idx, count] : cells) {
    if (count == 0) continue;
    put_varint(&out, static_cast<uint64_t>(idx - next));
    put_varint(&out, count);
    next = idx + 1;
  }
  return out;
}

std::string zigzag_rle_encode_touched(uint32_t* dense, const std::vector<int>& touched) {
  const ZigzagPath& p = path();
  uint64_t set[65536 / 64] = {};
  for (int cell : touched) {
    const int k = p.index[cell];
    set[k >> 6] |= 1ull << (k & 63);
  }
  std::string out;
  out.reserve(touched.size() * 3);
  int next = 0;
  for (int w = 0; w < 65536 / 64; ++w) {
    for (uint64_t bits = set[w]; bits != 0; bits &= bits - 1) {
      const int k = w * 64 + std::countr_zero(bits);
      const int cell = p.parent[k] * 256 + p.child[k];
      put_varint(&out, static_cast<uint64_t>(k - next));
      put_varint(&out, dense[cell]);
      dense[cell] = 0;
      next = k + 1;
    }
  }
  return out;
}

Status zigzag_rle_decode(const std::string& coded, CorrTable* out) {
  const ZigzagPath& p = path();
  out->entries.clear();
  size_t pos = 0;
  uint64_t k = 0;
  while (pos < coded.size()) {
    uint64_t run, count;
    if (!get_varint(coded, &pos, &run) || !get_varint(coded, &pos, &count))
      return Status::Corruption("correspondence table: truncated run");
    k += run;
    if (k >= 65536 || count == 0 || count > 0xffffffffull)
      return Status::Corruption("correspondence table: run past the table");
    out->entries.push_back(
        {static_cast<uint8_t>(p.parent[k]), static_cast<uint8_t>(p.child[k]),
         static_cast<uint32_t>(count)});
    ++k;
  }
  return Status::Ok();
}

std::string histogram_encode(const Histogram& h) {
  std::string out;
  int next = 0;
  for (int k = 0; k < 256; ++k) {
    if (h.count[k] == 0) continue;
    put_varint(&out, static_cast<uint64_t>(k - next));
    put_varint(&out, h.count[k]);
    next = k + 1;
  }
  return out;
}

Status histogram_decode(const std::string& coded, Histogram* out) {
  *out = Histogram();
  size_t pos = 0;
  uint64_t k = 0;
  while (pos < coded.size()) {
    uint64_t run, count;
    if (!get_varint(coded, &pos, &run) || !get_varint(coded, &pos, &count))
      return Status::Corruption("histogram: truncated run");
    k += run;
    if (k >= 256 || count == 0 || count > 0xffffffffull)
      return Status::Corruption("histogram: run past 256 bins");
    out->count[k] = static_cast<uint32_t>(count);
    ++k;
  }
  return Status::Ok();
}

}  // namespace voltree

#include "storage/reconstruct.h"
#include "storage/voxel.h"

namespace voltree {

namespace {

// Per axis of a child's valid tile: the first of the two parent voxels (local, apron'd
// coordinates: -1 .. block) under each child voxel, and that voxel's weight in quarters
// (1 for an even child coordinate, u = p - 1/4; 3 for an odd one, u = p + 1/4).
struct Taps {
  std::vector<int64_t> i0[3];
  std::vector<int32_t> w0[3];
};

void parent_taps(const Layout& layout, NodeId child, Taps* t) {
  const Box3 ct = layout.tile(child);
  const Box3 pt = layout.tile(layout.parent(child));
  const Dims3 n = layout.valid_tile(child).size();
  for (int a = 0; a < 3; ++a) {
    t->i0[a].resize(n[a]);
    t->w0[a].resize(n[a]);
    for (int64_t k = 0; k < n[a]; ++k) {
      const int64_t c = ct.lo[a] + k;      // child level coordinate
      const int64_t p = c / 2 - pt.lo[a];  // parent local voxel holding c
      t->i0[a][k] = c % 2 == 0 ? p - 1 : p;
      t->w0[a][k] = c % 2 == 0 ? 1 : 3;
    }
  }
}

}  // namespace

void interpolate_parent_x64(const Layout& layout, NodeId child, DataType dtype,
                            const void* parent_voxels, std::vector<int32_t>* out) {
  const Dims3 b = layout.block();
  const Dims3 n = layout.valid_tile(child).size();
  thread_local Taps t;
  thread_local std::vector<int32_t> along_x, along_y;
  parent_taps(layout, child, &t);
  // The parent rows and planes the taps reach.
  const int64_t y_lo = t.i0[1].front(), ny = t.i0[1].back() + 2 - y_lo;
  const int64_t z_lo = t.i0[2].front(), nz = t.i0[2].back() + 2 - z_lo;
  along_x.resize(static_cast<size_t>(nz * ny * n.x));
  along_y.resize(static_cast<size_t>(nz * n.y * n.x));
  out->resize(static_cast<size_t>(n.count()));
  dispatch_dtype(dtype, [&](auto tag) {
    using T = decltype(tag);
    if constexpr (!kSmallIntVoxel<T>) {
      return;  // REQUIRES excludes it
    } else {
      const T* P = static_cast<const T*>(parent_voxels);
      const int64_t* ix = t.i0[0].data();
      const int32_t* wx = t.w0[0].data();
      for (int64_t z = 0; z < nz; ++z) {
        for (int64_t y = 0; y < ny; ++y) {
          const T* row = P + apron_index(b, 0, y_lo + y, z_lo + z);
          int32_t* o = &along_x[static_cast<size_t>((z * ny + y) * n.x)];
          for (int64_t x = 0; x < n.x; ++x) {
            const int32_t v0 = row[ix[x]], v1 = row[ix[x] + 1];
            o[x] = wx[x] * v0 + (4 - wx[x]) * v1;
          }
        }
      }
    }
  });
  for (int64_t z = 0; z < nz; ++z) {
    for (int64_t y = 0; y < n.y; ++y) {
      const int32_t w = t.w0[1][y];
      const int32_t* r0 = &along_x[static_cast<size_t>((z * ny + t.i0[1][y] - y_lo) * n.x)];
      const int32_t* r1 = r0 + n.x;
      int32_t* o = &along_y[static_cast<size_t>((z * n.y + y) * n.x)];
      for (int64_t x = 0; x < n.x; ++x) o[x] = w * r0[x] + (4 - w) * r1[x];
    }
  }
  const int64_t plane = n.y * n.x;
  for (int64_t z = 0; z < n.z; ++z) {
    const int32_t w = t.w0[2][z];
    const int32_t* p0 = &along_y[static_cast<size_t>((t.i0[2][z] - z_lo) * plane)];
    const int32_t* p1 = p0 + plane;
    int32_t* o = out->data() + z * plane;
    for (int64_t k = 0; k < plane; ++k) o[k] = w * p0[k] + (4 - w) * p1[k];
  }
}

void interpolate_parent(const Layout& layout, NodeId child, DataType dtype,
                        const void* parent_voxels, std::vector<double>* out) {
  if (small_int_dtype(dtype)) {
    // Exact either way (multiples of 1/64 far inside double's precision); the integer
    // path is the separable one.
    thread_local std::vector<int32_t> x64;
    interpolate_parent_x64(layout, child, dtype, parent_voxels, &x64);
    out->resize(x64.size());
    for (size_t k = 0; k < x64.size(); ++k) (*out)[k] = x64[k] / 64.0;
    return;
  }
  const Box3 vt = layout.valid_tile(child);
  const Box3 ct = layout.tile(child);
  const Box3 pt = layout.tile(layout.parent(child));
  const Dims3 b = layout.block();
  const Dims3 n = vt.size();
  out->resize(static_cast<size_t>(n.count()));
  // Per axis: the two parent voxels (apron'd local index) and the weight of the first.
  auto taps = [&](int a, std::vector<int64_t>* i0, std::vector<double>* w0) {
    i0->resize(n[a]);
    w0->resize(n[a]);
    for (int64_t k = 0; k < n[a]; ++k) {
      int64_t c = ct.lo[a] + k;               // child level coordinate
      int64_t p = c / 2 - pt.lo[a];           // parent local voxel holding c
      if (c % 2 == 0) {                       // u = p - 1/4
        (*i0)[k] = p - 1;
        (*w0)[k] = 0.25;
      } else {                                // u = p + 1/4
        (*i0)[k] = p;
        (*w0)[k] = 0.75;
      }
    }
  };
  std::vector<int64_t> ix, iy, iz;
  std::vector<double> wx, wy, wz;
  taps(0, &ix, &wx);
  taps(1, &iy, &wy);
  taps(2, &iz, &wz);
  dispatch_dtype(dtype, [&](auto tag) {
    using T = decltype(tag);
    const T* P = static_cast<const T*>(parent_voxels);
    auto at = [&](int64_t x, int64_t y, int64_t z) {
      return static_cast<double>(P[apron_index(b, x, y, z)]);
    };
    size_t o = 0;
    for (int64_t z = 0; z < n.z; ++z)
      for (int64_t y = 0; y < n.y; ++y)
        for (int64_t x = 0; x < n.x; ++x) {
          int64_t x0 = ix[x], y0 = iy[y], z0 = iz[z];
          double ax = wx[x], ay = wy[y], az = wz[z];
          auto lerp_x = [&](int64_t yy, int64_t zz) {
            return ax * at(x0, yy, zz) + (1 - ax) * at(x0 + 1, yy, zz);
          };
          double c0 = ay * lerp_x(y0, z0) + (1 - ay) * lerp_x(y0 + 1, z0);
          double c1 = ay * lerp_x(y0, z0 + 1) + (1 - ay) * lerp_x(y0 + 1, z0 + 1);
          (*out)[o++] = az * c0 + (1 - az) * c1;
        }
  });
}

}  // namespace voltree
