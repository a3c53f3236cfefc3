#include "storage/node_codec.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <vector>

#include "storage/codec.h"
#include "storage/haar.h"
#include "storage/reconstruct.h"
#include "storage/voxel.h"

namespace voltree {
namespace {

constexpr uint8_t kFormat = 1;
enum Kind : uint8_t { kDetails = 0, kRoot = 1 };

struct Scratch {
  std::vector<int64_t> w64, tmp64, vals, vals64;
  std::vector<int32_t> w32, tmp32, vals32;
};
Scratch& scratch() {
  thread_local Scratch s;
  return s;
}

template <typename W>
std::vector<W>& work(Scratch& s) {
  if constexpr (sizeof(W) == 8) return s.w64; else return s.w32;
}
template <typename W>
std::vector<W>& vals(Scratch& s) {
  if constexpr (sizeof(W) == 8) return s.vals64; else return s.vals32;
}
template <typename W>
std::vector<W>& tmp(Scratch& s) {
  if constexpr (sizeof(W) == 8) return s.tmp64; else return s.tmp32;
}

// Calls f(index in block) for every detail position, octant by octant (1..7), so each
// subband's values are contiguous in the stream.
template <typename F>
void for_each_detail(const Dims3& b, F&& f) {
  const int64_t hx = b.x / 2, hy = b.y / 2, hz = b.z / 2;
  for (int o = 1; o < 8; ++o) {
    int64_t x0 = (o & 1) * hx, y0 = ((o >> 1) & 1) * hy, z0 = ((o >> 2) & 1) * hz;
    for (int64_t z = z0; z < z0 + hz; ++z)
      for (int64_t y = y0; y < y0 + hy; ++y) {
        int64_t row = (z * b.y + y) * b.x;
        for (int64_t x = x0; x < x0 + hx; ++x) f(row + x);
      }
  }
}

// Calls f(apron'd index, interior apron'd index it is next to) for every apron voxel.
template <typename F>
void for_each_apron(const Dims3& b, F&& f) {
  for (int64_t z = -1; z <= b.z; ++z)
    for (int64_t y = -1; y <= b.y; ++y) {
      bool edge_yz = z < 0 || z >= b.z || y < 0 || y >= b.y;
      int64_t cz = std::clamp<int64_t>(z, 0, b.z - 1), cy = std::clamp<int64_t>(y, 0, b.y - 1);
      for (int64_t x = -1; x <= b.x; ++x) {
        if (!edge_yz && x >= 0 && x < b.x) {
          x = b.x - 1;  // skip the interior run
          continue;
        }
        int64_t cx = std::clamp<int64_t>(x, 0, b.x - 1);
        f(apron_index(b, x, y, z), apron_index(b, cx, cy, cz));
      }
    }
}

int64_t apron_count(const Dims3& b) { return (b.x + 2) * (b.y + 2) * (b.z + 2) - b.count(); }

template <typename T>
Status encode_typed(const Layout& layout, NodeId n, const T* v, double threshold, int level,
                    EncodedNode* out) {
  using W = LiftInt<T>;
  const Dims3 b = layout.block();
  const int64_t total = layout.voxels_with_apron();
  out->constant = std::all_of(v, v + total, [&](T x) { return std::memcmp(&x, v, sizeof(T)) == 0; });
  out->coef.clear();
  if (out->constant) {
    out->constant_value = to_double(v[0]);
    out->apron_bytes = 0;
    return Status::Ok();
  }
  Scratch& s = scratch();
  auto& w = work<W>(s);
  auto& t = tmp<W>(s);
  w.resize(b.count());
  t.resize(b.count());
  for (int64_t z = 0; z < b.z; ++z)
    for (int64_t y = 0; y < b.y; ++y) {
      const T* row = v + apron_index(b, 0, y, z);
      W* dst = w.data() + (z * b.y + y) * b.x;
      for (int64_t x = 0; x < b.x; ++x) dst[x] = to_lift<T>(row[x]);
    }
  out->coef.push_back(static_cast<char>(kFormat));
  const bool root = n.level() == 0;
  out->coef.push_back(static_cast<char>(root ? kRoot : kDetails));
  out->coef.append(4, '\0');
  size_t start = out->coef.size();
  s.vals.clear();
  if (root) {
    W prev = 0;
    for (int64_t i = 0; i < b.count(); ++i) {
      s.vals.push_back(static_cast<int64_t>(w[i]) - static_cast<int64_t>(prev));
      prev = w[i];
    }
  } else {
    haar_forward<W>(w.data(), b, t.data());
    for_each_detail(b, [&](int64_t i) {
      int64_t d = w[i];
      if (threshold > 0 && std::abs(static_cast<double>(d)) <= threshold) d = 0;
      s.vals.push_back(d);
    });
  }
  encode_section(s.vals.data(), s.vals.size(), level, &out->coef);
  uint32_t len = static_cast<uint32_t>(out->coef.size() - start);
  std::memcpy(out->coef.data() + 2, &len, 4);
  s.vals.clear();
  for_each_apron(b, [&](int64_t a, int64_t c) {
    s.vals.push_back(static_cast<int64_t>(to_lift<T>(v[a])) - static_cast<int64_t>(to_lift<T>(v[c])));
  });
  size_t apron_start = out->coef.size();
  encode_section(s.vals.data(), s.vals.size(), level, &out->coef);
  out->apron_bytes = static_cast<uint32_t>(out->coef.size() - apron_start);
  return Status::Ok();
}

template <typename T>
Status decode_typed(const Layout& layout, NodeId n, std::string_view coef, const T* parent,
                    T* out) {
  using W = LiftInt<T>;
  const Dims3 b = layout.block();
  if (coef.size() < 6 || static_cast<uint8_t>(coef[0]) != kFormat)
    return Status::Corruption(n.ToString() + ": unknown coefficient format");
  const bool root = static_cast<uint8_t>(coef[1]) == kRoot;
  if (root != (n.level() == 0)) return Status::Corruption(n.ToString() + ": wrong coefficient kind");
  if (!root && parent == nullptr) return Status::InvalidArgument(n.ToString() + ": parent needed");
  Scratch& s = scratch();
  auto& w = work<W>(s);
  auto& t = tmp<W>(s);
  w.resize(b.count());
  t.resize(b.count());
  size_t pos = 6;
  auto& dv = vals<W>(s);
  if (root) {
    s.vals.resize(b.count());
    RETURN_IF_ERROR(decode_section<int64_t>(coef, &pos, s.vals.size(), s.vals.data()));
    int64_t prev = 0;
    for (int64_t i = 0; i < b.count(); ++i) w[i] = static_cast<W>(prev += s.vals[i]);
  } else {
    const int64_t nd = b.count() - b.count() / 8;
    dv.resize(nd);
    RETURN_IF_ERROR(decode_section<W>(coef, &pos, nd, dv.data()));
    // Scatter the subbands back, a row (b.x / 2 values) at a time.
    const W* src = dv.data();
    for (int o = 1; o < 8; ++o) {
      const int64_t hx = b.x / 2, hy = b.y / 2, hz = b.z / 2;
      int64_t x0 = (o & 1) * hx, y0 = ((o >> 1) & 1) * hy, z0 = ((o >> 2) & 1) * hz;
      for (int64_t z = z0; z < z0 + hz; ++z)
        for (int64_t y = y0; y < y0 + hy; ++y, src += hx)
          std::memcpy(w.data() + (z * b.y + y) * b.x + x0, src, sizeof(W) * hx);
    }
    // The low-pass octant is the parent's octant holding this node.
    const int o = Layout::octant(n);
    const int64_t hx = b.x / 2, hy = b.y / 2, hz = b.z / 2;
    const int64_t ox = (o & 1) * hx, oy = ((o >> 1) & 1) * hy, oz = ((o >> 2) & 1) * hz;
    for (int64_t z = 0; z < hz; ++z)
      for (int64_t y = 0; y < hy; ++y) {
        const T* src = parent + apron_index(b, ox, oy + y, oz + z);
        W* dst = w.data() + (z * b.y + y) * b.x;
        for (int64_t x = 0; x < hx; ++x) dst[x] = to_lift<T>(src[x]);
      }
    haar_inverse_zy<W>(w.data(), b, t.data());
    // The x step of the inverse, fused with writing the voxels out.
    const int64_t h = b.x / 2;
    for (int64_t z = 0; z < b.z; ++z)
      for (int64_t y = 0; y < b.y; ++y) {
        const W* r = w.data() + (z * b.y + y) * b.x;
        T* o = out + apron_index(b, 0, y, z);
        for (int64_t i = 0; i < h; ++i) {
          W bb = r[i] - (r[h + i] >> 1);
          o[2 * i] = from_lift<T>(r[h + i] + bb);
          o[2 * i + 1] = from_lift<T>(bb);
        }
      }
  }
  if (root) {
    for (int64_t z = 0; z < b.z; ++z)
      for (int64_t y = 0; y < b.y; ++y) {
        T* row = out + apron_index(b, 0, y, z);
        const W* src = w.data() + (z * b.y + y) * b.x;
        for (int64_t x = 0; x < b.x; ++x) row[x] = from_lift<T>(src[x]);
      }
  }
  // Voxels past the level's edge are the clamped copies of the last valid ones (the lifting
  // of cells wholly outside the volume does not preserve them).
  const Dims3 vt = layout.valid_tile(n).size();
  if (!root && (vt.x < b.x || vt.y < b.y || vt.z < b.z)) {
    for (int64_t z = 0; z < b.z; ++z)
      for (int64_t y = 0; y < b.y; ++y)
        for (int64_t x = 0; x < b.x; ++x) {
          if (x < vt.x && y < vt.y && z < vt.z) continue;
          out[apron_index(b, x, y, z)] = out[apron_index(b, std::min(x, vt.x - 1),
                                                         std::min(y, vt.y - 1), std::min(z, vt.z - 1))];
        }
  }
  dv.resize(apron_count(b));
  RETURN_IF_ERROR(decode_section<W>(coef, &pos, dv.size(), dv.data()));
  // The apron row by row, in for_each_apron's order: whole rows where y or z is outside
  // the block (from the clamped interior row), else the two x ends.
  const W* r = dv.data();
  for (int64_t z = -1; z <= b.z; ++z)
    for (int64_t y = -1; y <= b.y; ++y) {
      T* row = out + apron_index(b, -1, y, z);
      if (z < 0 || z >= b.z || y < 0 || y >= b.y) {
        const T* src = out + apron_index(b, -1, std::clamp<int64_t>(y, 0, b.y - 1), std::clamp<int64_t>(z, 0, b.z - 1));
        row[0] = from_lift<T>(to_lift<T>(src[1]) + r[0]);
        for (int64_t x = 1; x <= b.x; ++x) row[x] = from_lift<T>(to_lift<T>(src[x]) + r[x]);
        row[b.x + 1] = from_lift<T>(to_lift<T>(src[b.x]) + r[b.x + 1]);
        r += b.x + 2;
      } else {
        row[0] = from_lift<T>(to_lift<T>(row[1]) + r[0]);
        row[b.x + 1] = from_lift<T>(to_lift<T>(row[b.x]) + r[1]);
        r += 2;
      }
    }
  if (pos != coef.size()) return Status::Corruption(n.ToString() + ": trailing coefficient bytes");
  return Status::Ok();
}

}  // namespace

Status encode_node(const Layout& layout, NodeId n, DataType dtype, const void* voxels,
                   double threshold, int zstd_level, EncodedNode* out) {
  return dispatch_dtype(dtype, [&](auto tag) {
    using T = decltype(tag);
    return encode_typed<T>(layout, n, static_cast<const T*>(voxels), threshold, zstd_level, out);
  });
}

Status decode_node(const Layout& layout, NodeId n, DataType dtype, std::string_view coef,
                   const void* parent_voxels, void* out) {
  return dispatch_dtype(dtype, [&](auto tag) {
    using T = decltype(tag);
    return decode_typed<T>(layout, n, coef, static_cast<const T*>(parent_voxels),
                           static_cast<T*>(out));
  });
}

void fill_constant(const Layout& layout, DataType dtype, double v, void* out) {
  dispatch_dtype(dtype, [&](auto tag) {
    using T = decltype(tag);
    T* o = static_cast<T*>(out);
    std::fill(o, o + layout.voxels_with_apron(), static_cast<T>(v));
  });
}

}  // namespace voltree
