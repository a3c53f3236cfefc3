#include "storage/summary_tables.h"

#include <algorithm>
#include <cstring>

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

std::string zigzag_rle_encode_dense(const uint32_t* dense) {
  const ZigzagPath& p = path();
  std::string out;
  int next = 0;
  for (int k = 0; k < 65536; ++k) {
    uint32_t c = dense[p.parent[k] * 256 + p.child[k]];
    if (c == 0) continue;
    put_varint(&out, static_cast<uint64_t>(k - next));
    put_varint(&out, c);
    next = k + 1;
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

void interpolate_parent(const Layout& layout, NodeId child, DataType dtype,
                        const void* parent_voxels, std::vector<double>* out) {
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
