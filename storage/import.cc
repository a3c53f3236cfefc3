#include "storage/import.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <sys/stat.h>
#include <unistd.h>
#include <thread>
#include <type_traits>
#include <unordered_map>
#include <vector>

#include "storage/block_source.h"
#include "storage/codec.h"
#include "storage/haar.h"
#include "storage/import_parts.h"
#include "storage/interrupt_cleanup.h"
#include "storage/node_codec.h"
#include "storage/output_path.h"
#include "storage/table_coder.h"
#include "storage/reconstruct.h"
#include "storage/summary_tables.h"
#include "storage/voxel.h"

namespace voltree {
namespace fs = std::filesystem;

namespace {

// A temporary level file: raw planes of the store's dtype, written then read sequentially.
class LevelFile final : public VolumeReader {
 public:
  static Result<std::unique_ptr<LevelFile>> Open(const std::string& path, Dims3 dims, DataType t) {
    std::unique_ptr<LevelFile> f(new LevelFile());
    f->info_.dims = dims;
    f->info_.dtype = t;
    f->info_.format = "level";
    f->fp_ = std::fopen(path.c_str(), "rb");
    if (!f->fp_) return Status::IoError(path + ": " + std::strerror(errno));
    return f;
  }
  ~LevelFile() override {
    if (fp_) std::fclose(fp_);
  }
  const VolumeInfo& info() const override { return info_; }
  Status read_planes(int64_t z0, int64_t nz, void* out) override {
    const size_t plane = static_cast<size_t>(info_.dims.x * info_.dims.y) * dtype_size(info_.dtype);
    if (z0 != next_ && std::fseek(fp_, static_cast<long>(z0 * plane), SEEK_SET) != 0)
      return Status::IoError("level file: seek failed");
    size_t want = plane * static_cast<size_t>(nz);
    if (std::fread(out, 1, want, fp_) != want) return Status::IoError("level file: short read");
    next_ = z0 + nz;
    return Status::Ok();
  }

 private:
  LevelFile() = default;
  VolumeInfo info_;
  FILE* fp_ = nullptr;
  int64_t next_ = 0;
};

// A window of consecutive planes [lo, hi) of one level, advanced in increasing z; or (the
// parts of an import, import_parts.h) a box of a level held whole.
class Window {
 public:
  Window(VolumeReader* r, Dims3 dims, DataType t)
      : r_(r), dims_(dims), ts_(dtype_size(t)), nx_(dims.x), ny_(dims.y) {}
  // The voxels of `box` (inside the level, x fastest), already in memory.
  Window(Dims3 dims, DataType t, const Box3& box, std::vector<char> voxels)
      : r_(nullptr), dims_(dims), ts_(dtype_size(t)), buf_(std::move(voxels)), lo_(box.lo.z), hi_(box.hi.z),
        x0_(box.lo.x), y0_(box.lo.y), nx_(box.hi.x - box.lo.x), ny_(box.hi.y - box.lo.y) {}
  size_t plane_bytes() const { return static_cast<size_t>(dims_.x * dims_.y) * ts_; }
  // Makes planes [lo, hi) (clipped to the level) resident.
  Status advance(int64_t lo, int64_t hi) {
    lo = std::max<int64_t>(lo, 0);
    hi = std::min(hi, dims_.z);
    const size_t pb = plane_bytes();
    if (buf_.size() < pb * static_cast<size_t>(hi - lo)) buf_.resize(pb * static_cast<size_t>(hi - lo));
    int64_t keep_lo = std::max(lo, lo_), keep_hi = std::min(hi, hi_);
    if (keep_hi > keep_lo)
      std::memmove(buf_.data(), buf_.data() + (keep_lo - lo_) * pb, (keep_hi - keep_lo) * pb);
    else
      keep_hi = lo;
    if (hi > keep_hi) RETURN_IF_ERROR(r_->read_planes(keep_hi, hi - keep_hi, buf_.data() + (keep_hi - lo) * pb));
    lo_ = lo;
    hi_ = hi;
    return Status::Ok();
  }
  // Voxel at level coordinates, clamped to the level's extent.
  // REQUIRES: the clamped voxel is resident.
  const char* at(int64_t x, int64_t y, int64_t z) const {
    x = std::clamp<int64_t>(x, 0, dims_.x - 1);
    y = std::clamp<int64_t>(y, 0, dims_.y - 1);
    z = std::clamp<int64_t>(z, 0, dims_.z - 1);
    return buf_.data() + (((z - lo_) * ny_ + (y - y0_)) * nx_ + (x - x0_)) * static_cast<int64_t>(ts_);
  }
  const Dims3& dims() const { return dims_; }
  size_t bytes() const { return buf_.size(); }

 private:
  VolumeReader* r_;
  Dims3 dims_;
  size_t ts_;
  std::vector<char> buf_;
  int64_t lo_ = 0, hi_ = 0;
  int64_t x0_ = 0, y0_ = 0, nx_, ny_;  // the resident box in x and y (whole planes when streamed)
};

// Copies the block of `tile` out of a window (clamping at the level's edge) into the
// apron layout: with its apron (a parent, whose apron the interpolation reads), or only
// the interior (a node being coded: formats 3 and 4 store no apron).
template <typename T>
void gather_block(const Window& w, const Box3& tile, const Dims3& b, T* out, bool apron = true) {
  const int64_t a = apron ? 1 : 0;
  const int64_t dx = w.dims().x;
  const int64_t x0 = tile.lo.x - a, x1 = tile.lo.x + b.x - 1 + a;  // inclusive
  for (int64_t z = -a; z < b.z + a; ++z)
    for (int64_t y = -a; y < b.y + a; ++y) {
      const int64_t gz = tile.lo.z + z, gy = tile.lo.y + y;
      T* row = out + apron_index(b, -a, y, z);
      // Fast path: the row lies inside the level in x.
      if (x0 >= 0 && x1 < dx) {
        std::memcpy(row, w.at(x0, gy, gz), sizeof(T) * static_cast<size_t>(x1 - x0 + 1));
      } else {
        for (int64_t x = x0; x <= x1; ++x) std::memcpy(row++, w.at(x, gy, gz), sizeof(T));
      }
    }
}

// The range of the one-voxel shell around `tile` (the apron of its brick), clamped at the
// level's edge as gather_block clamps: with the interior's range, the range of the brick
// the Reconstructor hands out (NodeRecord::brick_min/max). NaNs are skipped.
template <typename T>
void apron_shell_range(const Window& w, const Box3& tile, const Dims3& b, double* lo, double* hi) {
  auto take = [&](int64_t x, int64_t y, int64_t z) {
    T v;
    std::memcpy(&v, w.at(tile.lo.x + x, tile.lo.y + y, tile.lo.z + z), sizeof(T));
    const double d = to_double(v);
    if (d < *lo) *lo = d;
    if (d > *hi) *hi = d;
  };
  const bool inside_x = tile.lo.x >= 1 && tile.lo.x + b.x < w.dims().x;
  for (int64_t z = -1; z <= b.z; ++z)
    for (int64_t y = -1; y <= b.y; ++y) {
      if (z == -1 || z == b.z || y == -1 || y == b.y) {
        if (inside_x) {  // the row is contiguous in the window: no clamping per voxel
          const T* row = reinterpret_cast<const T*>(w.at(tile.lo.x - 1, tile.lo.y + y, tile.lo.z + z));
          T mn = row[0], mx = row[0];
          for (int64_t x = 1; x < b.x + 2; ++x) {
            mn = row[x] < mn ? row[x] : mn;
            mx = row[x] > mx ? row[x] : mx;
          }
          const double dmn = to_double(mn), dmx = to_double(mx);
          if (dmn < *lo) *lo = dmn;
          if (dmx > *hi) *hi = dmx;
          if constexpr (std::is_floating_point_v<T>) {  // a NaN in row[0] would stick: redo
            if (!(dmn == dmn) || !(dmx == dmx))
              for (int64_t x = -1; x <= b.x; ++x) take(x, y, z);
          }
        } else {
          for (int64_t x = -1; x <= b.x; ++x) take(x, y, z);
        }
      } else {
        take(-1, y, z);
        take(b.x, y, z);
      }
    }
}

// Pass 1's statistics of n voxels: the range of the finite ones, the non-finite count and
// (when not empty) the 16-bit histogram.
template <typename T>
void voxel_stats(const T* p, size_t n, double* vmin, double* vmax, int64_t* nonfinite, std::vector<uint64_t>* hist16) {
  if (n == 0) return;
  if constexpr (std::is_integral_v<T>) {  // branch-free, vectorised
    T lo = p[0], hi = p[0];
    for (size_t i = 0; i < n; ++i) {
      lo = std::min(lo, p[i]);
      hi = std::max(hi, p[i]);
    }
    *vmin = std::min(*vmin, to_double(lo));
    *vmax = std::max(*vmax, to_double(hi));
  } else {
    for (size_t i = 0; i < n; ++i) {
      double x = to_double(p[i]);
      if (!std::isfinite(x)) {  // stored as is, left out of the range
        ++*nonfinite;
        continue;
      }
      if (!(x >= *vmin)) *vmin = std::min(*vmin, x);
      if (!(x <= *vmax)) *vmax = std::max(*vmax, x);
    }
  }
  if (hist16 && !hist16->empty()) {
    for (size_t i = 0; i < n; ++i)
      (*hist16)[static_cast<uint16_t>(static_cast<int32_t>(p[i]) + (std::is_signed_v<T> ? 32768 : 0))]++;
  }
}

// Pass 1 for one level: V_l (reader) -> V_{l-1} (file), with the exact lifting low-pass.
template <typename T>
Status downsample(VolumeReader* in, Dims3 d, const std::string& out_path, Dims3 od,
                  double* vmin, double* vmax, int64_t* nonfinite, std::vector<uint64_t>* hist16,
                  const std::function<void(int64_t)>& tick) {
  using W = LiftInt<T>;
  FILE* fp = std::fopen(out_path.c_str(), "wb");
  if (!fp) return Status::IoError(out_path + ": " + std::strerror(errno));
  const size_t plane = static_cast<size_t>(d.x * d.y);
  std::vector<T> a(plane), b(plane);
  std::vector<T> o(static_cast<size_t>(od.x * od.y));
  Status st;
  auto stats = [&](const std::vector<T>& p) {
    if (vmin) voxel_stats<T>(p.data(), p.size(), vmin, vmax, nonfinite, hist16);
  };
  for (int64_t pz = 0; pz < od.z && st.ok(); ++pz) {
    int64_t z0 = 2 * pz, z1 = std::min(2 * pz + 1, d.z - 1);
    st = in->read_planes(z0, 1, a.data());
    if (st.ok() && z1 != z0) st = in->read_planes(z1, 1, b.data());
    if (!st.ok()) break;
    stats(a);
    if (z1 != z0) stats(b); else b = a;
    for (int64_t py = 0; py < od.y; ++py) {
      int64_t y0 = 2 * py, y1 = std::min(2 * py + 1, d.y - 1);
      for (int64_t px = 0; px < od.x; ++px) {
        int64_t x0 = 2 * px, x1 = std::min(2 * px + 1, d.x - 1);
        auto A = [&](int64_t x, int64_t y) { return to_lift<T>(a[y * d.x + x]); };
        auto B = [&](int64_t x, int64_t y) { return to_lift<T>(b[y * d.x + x]); };
        W l = haar_lowpass_cell<W>(A(x0, y0), A(x1, y0), A(x0, y1), A(x1, y1), B(x0, y0), B(x1, y0),
                                   B(x0, y1), B(x1, y1));
        o[py * od.x + px] = from_lift<T>(l);
      }
    }
    if (std::fwrite(o.data(), sizeof(T), o.size(), fp) != o.size())
      st = Status::IoError(out_path + ": write failed (disk full?)");
    tick(pz);
  }
  if (std::fclose(fp) != 0 && st.ok()) st = Status::IoError(out_path + ": close failed");
  return st;
}

// Quantiser lookup for integer voxel types. Parent values interpolated with weights 1/4 and
// 3/4 per axis are exact multiples of 1/64 (in double), so a table over [min, max] at 1/64
// steps, filled by Quantizer::quantize itself, returns exactly what quantize would.
class QuantLut {
 public:
  QuantLut(const Quantizer& q, DataType t, double lo, double hi) : q_(q) {
    if (!small_int_dtype(t) || !(hi >= lo) || (hi - lo) * 64 > (1 << 23)) return;
    lo64_ = static_cast<int64_t>(lo) * 64;
    lut_.resize(static_cast<size_t>((static_cast<int64_t>(hi) - static_cast<int64_t>(lo)) * 64 + 1));
    for (size_t k = 0; k < lut_.size(); ++k) lut_[k] = q.quantize(static_cast<double>(lo64_ + static_cast<int64_t>(k)) / 64.0);
  }
  uint8_t operator()(double v) const {
    if (!lut_.empty()) {
      double k = v * 64.0 - static_cast<double>(lo64_);
      if (k >= 0 && k < static_cast<double>(lut_.size()) && k == std::floor(k)) return lut_[static_cast<size_t>(k)];
    }
    return q_.quantize(v);
  }
  // Whether every value of the integer type over [min, max] and every parent value
  // interpolated from them has a table entry: then at64 answers for value × 64.
  bool exact() const { return !lut_.empty(); }
  // When exact(): the level of value v64 / 64 is table()[v64 - lo64()], no check needed.
  const uint8_t* table() const { return lut_.data(); }
  int64_t lo64() const { return lo64_; }
  uint8_t at64(int64_t v64) const {
    const uint64_t k = static_cast<uint64_t>(v64 - lo64_);
    return k < lut_.size() ? lut_[k] : q_.quantize(static_cast<double>(v64) / 64.0);
  }

 private:
  const Quantizer& q_;
  int64_t lo64_ = 0;
  std::vector<uint8_t> lut_;
};

// The summary tables' run-length codes are packed at zstd level 1: on rm 512^3 and noise
// 512^3 it is both faster than level 3 and 0.3-1.7% smaller (small inputs, where level 3's
// longer match search finds nothing more).
constexpr int kTableZstdLevel = 1;

struct NodeOut {
  bool built = false;  // by build_node; else an empty slot
  NodeId id;
  NodeRecord rec;
  std::string coef, hist, corr;
};

struct ThreadScratch {
  std::vector<char> block, parent;
  NodeId parent_id{~uint64_t{0}};  // whose voxels `parent` holds (siblings come in pairs)
  std::vector<double> interp;
  std::vector<int32_t> interp64;
  std::vector<uint32_t> dense = std::vector<uint32_t>(65536);
  std::vector<int> touched;
  std::vector<int> touched_buf;  // the exact path's cells, appended without a branch
};

template <typename T>
Status build_node(const Layout& layout, NodeId n, const Window& w, const Window* pw,
                  const QuantLut& q, const ImportOptions& opt, ThreadScratch& s, NodeOut* out) {
  const Dims3 b = layout.block();
  s.block.resize(layout.voxels_with_apron() * sizeof(T));
  T* v = reinterpret_cast<T*>(s.block.data());
  gather_block<T>(w, layout.tile(n), b, v, /*apron=*/opt.store_apron);
  EncodedNode enc;
  enc.coef.swap(out->coef);  // the slot's buffer from an earlier slab, reused (no page faults)
  RETURN_IF_ERROR(encode_node(layout, n, dtype_of<T>(), v, opt.threshold, opt.zstd_level, opt.store_apron, &enc));
  out->built = true;
  out->id = n;
  NodeRecord& r = out->rec;
  if (enc.constant) {
    r.flags |= NodeRecord::kConstant;
    r.constant = enc.constant_value;
  }
  r.coef_bytes = static_cast<uint32_t>(enc.coef.size());
  r.apron_bytes = enc.apron_bytes;
  out->coef.swap(enc.coef);

  // Statistics, histogram and (for a child) the correspondence table and squared error
  // against the interpolated parent, over the valid voxels. Integer types with the
  // quantiser's table go in integers (exact: sums of integers, parent values × 64, the
  // squared error in 1/4096 units) in one pass, the histogram then being the table's child
  // marginal; f32 goes in double.
  const Box3 vt = layout.valid_tile(n);
  const Dims3 vn = vt.size();
  Histogram h;
  double sum = 0, sum2 = 0, mn = INFINITY, mx = -INFINITY, se = 0;
  int64_t finite = 0;  // f32: the voxels summarised
  constexpr bool kInteger = std::is_integral_v<T>;
  // The paths in integers: the voxel types of at most 16 bits (voxel.h kSmallIntVoxel); u32
  // and i32 are summarised in double, as the floats are (exactly: every sum below 2^53 per
  // voxel), their squares and products being past 64-bit integers.
  const bool exact = kSmallIntVoxel<T> && q.exact();
  if (pw) {
    // The parent's voxels with apron, as the Reconstructor will hand them out.
    NodeId p = layout.parent(n);
    if (!(p == s.parent_id)) {
      s.parent.resize(s.block.size());
      gather_block<T>(*pw, layout.tile(p), b, reinterpret_cast<T*>(s.parent.data()));
      s.parent_id = p;
    }
  }
  s.touched.clear();
  // An empty node (one value throughout) under a parent block of one value, apron included
  // (in practice: outside the structure): every sum in closed form, the same numbers the
  // loops give for integers.
  bool uniform = kSmallIntVoxel<T> && enc.constant;
  if (uniform && pw) {
    const T* P = reinterpret_cast<const T*>(s.parent.data());
    // Bitwise equal throughout (integer types) when equal to itself shifted by one voxel.
    uniform = std::memcmp(P, P + 1, sizeof(T) * static_cast<size_t>(layout.voxels_with_apron() - 1)) == 0;
  }
  if (uniform) {
    const int64_t count = vn.count(), c = static_cast<int64_t>(v[apron_index(b, 0, 0, 0)]);
    sum = static_cast<double>(c * count);
    sum2 = static_cast<double>(c * c * count);
    mn = mx = static_cast<double>(c);
    h.count[q(static_cast<double>(c))] = static_cast<uint32_t>(count);
    if (pw) {
      const int64_t p = static_cast<int64_t>(reinterpret_cast<const T*>(s.parent.data())[0]);
      const int cell = q(static_cast<double>(p)) * 256 + q(static_cast<double>(c));
      s.dense[cell] = static_cast<uint32_t>(count);
      s.touched.push_back(cell);
      se = static_cast<double>((c - p) * (c - p) * count);
    }
  } else if (exact) {
    if (pw) interpolate_parent_x64(layout, n, dtype_of<T>(), s.parent.data(), &s.interp64);
    int64_t isum = 0, isum2 = 0, imn = INT64_MAX, imx = INT64_MIN;
    // Per row: the range, the sums and the squared error, each in its own loop so that it
    // vectorises (u8 sums in 32-bit lanes: a row of at most 512 voxels cannot overflow
    // them), then the table's cells. Runs of one cell (the uniform stretches that mixing
    // layers and backgrounds are made of) are counted in a register and added once: a
    // counter bumped voxel after voxel would wait on its own store each time.
    using Acc = std::conditional_t<sizeof(T) == 1, int32_t, int64_t>;
    s.touched_buf.resize(65537);
    int* touched = s.touched_buf.data();
    uint32_t* const dense = s.dense.data();  // hoisted: touched's stores could alias it
    const uint8_t* const lut = q.table();
    const int64_t lo64 = q.lo64();
    size_t nt = 0, k = 0;
    auto add_run = [&](int cell, uint32_t run) {
      touched[nt] = cell;
      nt += dense[cell] == 0;
      dense[cell] += run;
    };
    for (int64_t z = 0; z < vn.z; ++z)
      for (int64_t y = 0; y < vn.y; ++y, k += static_cast<size_t>(vn.x)) {
        const T* row = v + apron_index(b, 0, y, z);
        const int32_t* ip = pw ? s.interp64.data() + k : nullptr;
        // In T and one loop each, written as selects: so they vectorise (std::min's
        // reference return and a shared loop keep GCC 12 from it).
        T rmn = row[0], rmx = row[0];
        for (int64_t x = 0; x < vn.x; ++x) rmn = row[x] < rmn ? row[x] : rmn;
        for (int64_t x = 0; x < vn.x; ++x) rmx = row[x] > rmx ? row[x] : rmx;
        Acc rs = 0, rs2 = 0;
        for (int64_t x = 0; x < vn.x; ++x) {
          const Acc d = static_cast<Acc>(row[x]);
          rs += d;
          rs2 += d * d;
        }
        int64_t rse = 0;
        if (pw) {
          for (int64_t x = 0; x < vn.x; ++x) {
            const int64_t e = static_cast<int64_t>(row[x]) * 64 - ip[x];
            rse += e * e;
          }
          int run_cell = lut[ip[0] - lo64] * 256 + lut[static_cast<int64_t>(row[0]) * 64 - lo64];
          uint32_t run = 0;
          for (int64_t x = 0; x < vn.x; ++x) {
            const int cell = lut[ip[x] - lo64] * 256 + lut[static_cast<int64_t>(row[x]) * 64 - lo64];
            if (cell != run_cell) {
              add_run(run_cell, run);
              run_cell = cell;
              run = 0;
            }
            ++run;
          }
          add_run(run_cell, run);
        } else {
          for (int64_t x = 0; x < vn.x; ++x) h.count[lut[static_cast<int64_t>(row[x]) * 64 - lo64]]++;
        }
        isum += static_cast<int64_t>(rs);
        isum2 += static_cast<int64_t>(rs2);
        imn = std::min(imn, static_cast<int64_t>(rmn));
        imx = std::max(imx, static_cast<int64_t>(rmx));
        se += static_cast<double>(rse);
      }
    s.touched.assign(touched, touched + nt);
    se /= 4096.0;
    sum = static_cast<double>(isum);
    sum2 = static_cast<double>(isum2);
    mn = static_cast<double>(imn);
    mx = static_cast<double>(imx);
    for (int cell : s.touched) h.count[cell & 255] += s.dense[cell];
  } else {
    if (pw) interpolate_parent(layout, n, dtype_of<T>(), s.parent.data(), &s.interp);
    size_t k = 0;
    for (int64_t z = 0; z < vn.z; ++z)
      for (int64_t y = 0; y < vn.y; ++y) {
        const T* row = v + apron_index(b, 0, y, z);
        for (int64_t x = 0; x < vn.x; ++x, ++k) {
          const double d = to_double(row[x]);
          // +-Inf and NaN (f32, f64) are stored bit-exactly but summarised nowhere: the node's
          // statistics, histogram, table and error are over its finite voxels.
          if (!std::isfinite(d)) continue;
          ++finite;
          sum += d;
          sum2 += d * d;
          mn = std::min(mn, d);
          mx = std::max(mx, d);
          h.count[q(d)]++;
          if (!pw) continue;
          const double pv = s.interp[k];
          if (std::isfinite(pv)) se += (d - pv) * (d - pv);
          const int cell = q(pv) * 256 + q(d);
          if (s.dense[cell]++ == 0) s.touched.push_back(cell);
        }
      }
  }
  if (kInteger) finite = vn.count();
  const double count = static_cast<double>(std::max<int64_t>(finite, 1));
  r.valid_voxels = static_cast<uint64_t>(finite);
  if (finite == 0) mn = mx = 0;  // every voxel non-finite
  r.mean = sum / count;
  r.min = mn;
  r.max = mx;
  r.has_ranges = true;
  r.brick_min = mn;
  r.brick_max = mx;
  apron_shell_range<T>(w, layout.tile(n), b, &r.brick_min, &r.brick_max);
  zstd_pack(histogram_encode(h), kTableZstdLevel, &out->hist);

  if (pw) {
    // Format 5: context-modelled (table_coder.h), and the histogram left out where it is
    // the table's child marginal (both count the valid voxels by level: always); format 2
    // (--store-apron): zigzag runs, zstd.
    if (opt.store_apron) {
      zstd_pack(zigzag_rle_encode_touched(s.dense.data(), s.touched), kTableZstdLevel, &out->corr);
    } else {
      std::array<uint32_t, 256> marginal{};
      for (int cell : s.touched) marginal[static_cast<size_t>(cell & 0xff)] += s.dense[static_cast<size_t>(cell)];
      if (marginal == h.count) out->hist.clear();
      out->corr = corr_table_encode_touched(s.dense.data(), s.touched);
    }
    const double var = std::max(0.0, sum2 / count - r.mean * r.mean);
    r.mse = se / count;
    r.snrmse = r.mse / (var + 1.0);
  }
  return Status::Ok();
}

class TempDir {
 public:
  explicit TempDir(std::string p) : path_(std::move(p)) {}
  // Clears a leftover of a killed import (a directory of level files only) and creates
  // the directory. Anything else at the path is not ours: refused, never deleted.
  Status Create() {
    std::error_code ec;
    struct stat st;
    if (::lstat(path_.c_str(), &st) == 0) {
      bool ours = S_ISDIR(st.st_mode);
      for (const auto& e : fs::directory_iterator(path_, ec)) {
        const std::string name = e.path().filename().string();
        if (name.rfind("level", 0) != 0 || e.path().extension() != ".raw" || !e.is_regular_file(ec)) ours = false;
      }
      if (!ours || ec)
        return Status::InvalidArgument(path_ + " exists and is not a leftover of an import "
                                       "(the scratch name of this store's levels); move it away");
      fs::remove_all(path_, ec);
    }
    if (!fs::create_directories(path_, ec) || ec)
      return Status::IoError(path_ + ": cannot create: " + (ec ? ec.message() : std::string("exists")));
    created_ = true;
    guard_ = std::make_unique<RemoveOnInterrupt>(path_);
    return Status::Ok();
  }
  ~TempDir() {
    std::error_code ec;
    if (created_) fs::remove_all(path_, ec);
  }
  std::string file(int level) const { return path_ + "/level" + std::to_string(level) + ".raw"; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  bool created_ = false;
  std::unique_ptr<RemoveOnInterrupt> guard_;
};

Quantizer make_quantizer(DataType t, Quantizer::Mode mode, double lo, double hi,
                         const std::vector<uint64_t>& hist16) {
  if (t == DataType::kU8) return Quantizer::Identity();
  if (mode != Quantizer::Mode::kHistogram || hist16.empty()) return Quantizer::Uniform(lo, hi);
  // Equal-population levels over the 16-bit histogram.
  const int64_t offset = t == DataType::kI16 ? 32768 : 0;
  uint64_t total = 0;
  for (uint64_t c : hist16) total += c;
  std::vector<double> edges, centers;
  uint64_t acc = 0, level_sum_n = 0;
  double level_sum = 0;
  int level = 0;
  for (int64_t i = 0; i < 65536; ++i) {
    if (!hist16[i]) continue;
    double value = static_cast<double>(i - offset);
    // Start a new level when this one holds its share of the voxels.
    if (level < 255 && acc >= total * static_cast<uint64_t>(level + 1) / 256 && level_sum_n > 0) {
      edges.push_back(value);
      centers.push_back(level_sum / static_cast<double>(level_sum_n));
      level_sum = 0;
      level_sum_n = 0;
      ++level;
    }
    acc += hist16[i];
    level_sum += value * static_cast<double>(hist16[i]);
    level_sum_n += hist16[i];
  }
  centers.push_back(level_sum_n ? level_sum / static_cast<double>(level_sum_n) : hi);
  while (edges.size() < 255) {  // fewer distinct values than levels
    edges.push_back(hi + 1 + static_cast<double>(edges.size()));
    centers.push_back(hi);
  }
  return Quantizer::Histogram(std::move(edges), std::move(centers));
}

// What a node's record takes from its children's, which were written a level before:
// Eqn 1 over the data-space errors, e(b) = sum_j e_bj + max_j e(b_j) (leaves 0), not yet
// normalised; and NodeRecord::subtree_min/max, the node's brick range united with its
// children's subtree ranges. Read back from the writer, so no record stays in memory
// (issue 16: ~2 GiB of records for 1 TiB of u16 in 32³ blocks); a subtree coded on its own
// (import_parts.h) keeps its last level's records.
template <typename GetRecord>
Status aggregate_from_children(const Layout& layout, NodeId n, NodeRecord* r, const GetRecord& get_node) {
  r->subtree_min = r->brick_min;
  r->subtree_max = r->brick_max;
  NodeId ch[8];
  const int k = n.level() < layout.leaf_level() ? layout.children(n, ch) : 0;
  double sm = 0, ss = 0, mm = 0, ms = 0;
  for (int i = 0; i < k; ++i) {
    ASSIGN_OR_RETURN(NodeRecord c, get_node(ch[i]));
    sm += c.mse;
    ss += c.snrmse;
    mm = std::max(mm, c.mse_error);
    ms = std::max(ms, c.snrmse_error);
    r->subtree_min = std::min(r->subtree_min, c.subtree_min);
    r->subtree_max = std::max(r->subtree_max, c.subtree_max);
  }
  r->mse_error = sm + mm;
  r->snrmse_error = ss + ms;
  return Status::Ok();
}

// Eqn 1's errors normalised so that the largest is 1: e(b) >= e(b_j), so the largest is
// the root's, known once the root is written; one more pass over the records.
Status normalise_data_errors(StoreWriter& writer) {
  ASSIGN_OR_RETURN(NodeRecord root, writer.get_node(NodeId::Make(0, 0, 0, 0)));
  const double xm = root.mse_error, xs = root.snrmse_error;
  if (!(xm > 0) && !(xs > 0)) return Status::Ok();
  return writer.rewrite_nodes([&](NodeId, NodeRecord* r) {
    if (xm > 0) r->mse_error /= xm;
    if (xs > 0) r->snrmse_error /= xs;
  });
}

// Rebuilds every leaf of the finished store and compares it with the input, slab by slab.
template <typename T>
Status measure_lossy_error(const ReaderFactory& open_input, const std::string& path, ImportReport* rep) {
  ASSIGN_OR_RETURN(auto store, Store::Open(path));
  ASSIGN_OR_RETURN(auto in, open_input());
  const Layout& L = store->layout();
  const Dims3 d = L.dims(), b = L.block(), g = L.grid(L.leaf_level());
  auto source = make_local_block_source(*store, static_cast<size_t>(g.x * g.y + 64) * Reconstructor(*store).block_bytes());
  std::vector<T> plane(static_cast<size_t>(d.x * d.y * b.z));
  double se = 0, mx = 0;
  for (int64_t bz = 0; bz < g.z; ++bz) {
    const int64_t z0 = bz * b.z, nz = std::min(b.z, d.z - z0);
    RETURN_IF_ERROR(in->read_planes(z0, nz, plane.data()));
    std::vector<NodeId> cut;
    for (int64_t y = 0; y < g.y; ++y)
      for (int64_t x = 0; x < g.x; ++x) cut.push_back(NodeId::Make(L.leaf_level(), x, y, bz));
    ASSIGN_OR_RETURN(auto lease, source->acquire(cut));
    RETURN_IF_ERROR(lease->wait_all(std::chrono::milliseconds(0)));  // the local source's are whole, or damaged
    for (const BlockView& v : lease->ready()) {
      const Box3 t = L.valid_tile(v.id);
      const T* vox = static_cast<const T*>(v.voxels);
      for (int64_t z = t.lo.z; z < t.hi.z; ++z)
        for (int64_t y = t.lo.y; y < t.hi.y; ++y)
          for (int64_t x = t.lo.x; x < t.hi.x; ++x) {
            const double want = to_double(plane[((z - z0) * d.y + y) * d.x + x]);
            if (!std::isfinite(want)) continue;  // not summarised (the range is over finite voxels)
            double e = to_double(vox[apron_index(b, x - t.lo.x, y - t.lo.y, z - t.lo.z)]) - want;
            se += e * e;
            mx = std::max(mx, std::abs(e));
          }
    }
  }
  rep->lossy = true;
  rep->max_abs_error = mx;
  rep->rmse = std::sqrt(se / static_cast<double>(d.count()));
  const double range = rep->meta.value_max - rep->meta.value_min;
  rep->psnr_db = rep->rmse > 0 ? 20 * std::log10(std::max(range, 1.0) / rep->rmse) : INFINITY;
  return Status::Ok();
}

// Writes one coded node's values and record; the meta's byte and node counts grow by it.
// aggregate: the record's Eqn 1 and subtree range taken from its children's records (put
// before) now; else they are in it already (a subtree coded on its own, import_parts.h).
Status put_coded_node(const Layout& layout, StoreWriter& writer, NodeId id, NodeRecord* rec, const std::string& coef,
                      const std::string& hist, const std::string& corr, bool aggregate, StoreMeta* meta) {
  if (!coef.empty()) RETURN_IF_ERROR(writer.put_coefficients(id, coef));
  // Empty: format 5, where the histogram is its table's child marginal.
  if (!hist.empty()) RETURN_IF_ERROR(writer.put_histogram(id, hist));
  if (id.level() > 0) RETURN_IF_ERROR(writer.put_correspondence(id, corr));
  meta->stored_bytes += static_cast<int64_t>(coef.size());
  meta->apron_bytes += rec->apron_bytes;
  meta->table_bytes += static_cast<int64_t>(hist.size() + corr.size());
  if (rec->is_constant()) meta->empty_nodes++;
  if (aggregate) {
    RETURN_IF_ERROR(aggregate_from_children(layout, id, rec, [&](NodeId c) { return writer.get_node(c); }));
  }
  return writer.put_node(id, *rec);
}

// Pass 2 for levels `top` .. 0: every node of each level coded from that level's voxels
// and its parent level's (open_level(l): a reader of level l's planes), written level by
// level from `top` up, each record aggregated from its children's (level top + 1's must be
// in the writer already when top is not the leaf level).
template <typename T>
Status code_levels(const Layout& layout, int top, const std::function<Result<std::unique_ptr<VolumeReader>>(int)>& open_level,
                   StoreWriter& writer, const QuantLut& qlut, const ImportOptions& opt, StoreMeta* meta,
                   int64_t* nodes_done) {
  const DataType dt = dtype_of<T>();
  const Dims3 b = layout.block();
  const int threads = opt.threads > 0 ? opt.threads : std::max(1u, std::thread::hardware_concurrency());
  std::vector<ThreadScratch> scratch(threads);
  const int64_t nodes_total = layout.node_count();
  for (int l = top; l >= 0; --l) {
    ASSIGN_OR_RETURN(std::unique_ptr<VolumeReader> in, open_level(l));
    std::unique_ptr<VolumeReader> pin;
    if (l > 0) {
      ASSIGN_OR_RETURN(pin, open_level(l - 1));
    }
    Window w(in.get(), layout.level_dims(l), dt);
    std::unique_ptr<Window> pw;
    if (pin) pw = std::make_unique<Window>(pin.get(), layout.level_dims(l - 1), dt);
    const Dims3 gl = layout.grid(l);
    // Two slabs of results: the workers build one while the calling thread writes the
    // other to the store (LMDB takes one writer), so the writes do not stall the workers.
    std::vector<NodeOut> outs(static_cast<size_t>(gl.x * gl.y)), written(outs.size());
    auto write_slab = [&](std::vector<NodeOut>& slab) -> Status {
      for (NodeOut& o : slab) {
        if (!o.built) continue;  // none (the first slab's predecessor)
        RETURN_IF_ERROR(put_coded_node(layout, writer, o.id, &o.rec, o.coef, o.hist, o.corr, /*aggregate=*/true, meta));
        // Emptied, keeping the buffers: the slab after next reuses them.
        o.built = false;
        o.rec = NodeRecord();
        o.coef.clear();
        o.hist.clear();
        o.corr.clear();
        if (opt.progress) opt.progress({"blocks", ++*nodes_done, nodes_total});
      }
      return Status::Ok();
    };
    // Work is handed out by family: the (up to) four children of one parent in this slab,
    // to one thread in a row, so that the parent's block is gathered once per slab (in
    // row order, siblings in y went to other threads and each gathered it again).
    const int64_t fgx = (gl.x + 1) / 2, families = fgx * ((gl.y + 1) / 2);
    for (int64_t bz = 0; bz < gl.z; ++bz) {
      RETURN_IF_ERROR(w.advance(bz * b.z - 1, (bz + 1) * b.z + 1));
      // The parent's whole tile with apron (shared by two consecutive child slabs).
      if (pw) RETURN_IF_ERROR(pw->advance((bz / 2) * b.z - 1, (bz / 2 + 1) * b.z + 1));
      std::atomic<int64_t> next{0};
      std::vector<Status> errs(threads);
      auto work = [&](int tid) {
        for (int64_t f; (f = next.fetch_add(1)) < families;) {
          for (int k = 0; k < 4; ++k) {
            const int64_t x = 2 * (f % fgx) + (k & 1), y = 2 * (f / fgx) + (k >> 1);
            if (x >= gl.x || y >= gl.y) continue;
            const int64_t i = y * gl.x + x;
            Status s = build_node<T>(layout, NodeId::Make(l, x, y, bz), w, pw.get(), qlut, opt, scratch[tid], &outs[i]);
            if (!s.ok()) {
              errs[tid] = s;
              return;
            }
          }
        }
      };
      std::vector<std::thread> pool;
      for (int t = 1; t < threads; ++t) pool.emplace_back(work, t);
      Status ws = write_slab(written);  // the previous slab, while this one is built
      work(0);
      for (auto& th : pool) th.join();
      RETURN_IF_ERROR(ws);
      for (const Status& e : errs) RETURN_IF_ERROR(e);
      std::swap(outs, written);
    }
    RETURN_IF_ERROR(write_slab(written));
  }
  return Status::Ok();
}

// The header's fields that describe the volume and the build (the counts are the coding's).
void fill_meta(const VolumeInfo& info, const Layout& layout, const ImportOptions& opt, const Quantizer& q, double vmin,
               double vmax, int64_t nonfinite, StoreMeta* meta) {
  meta->dims = info.dims;
  meta->dtype = info.dtype;
  meta->spacing = info.spacing;
  meta->block = layout.block();
  meta->levels = layout.levels();
  meta->quantizer = q;
  meta->value_min = vmin;
  meta->value_max = vmax;
  meta->nonfinite_voxels = nonfinite;
  meta->scale_slope = info.scale_slope;
  meta->scale_inter = info.scale_inter;
  meta->orientation = info.orientation;
  meta->nodes = layout.node_count();
  meta->raw_bytes = info.dims.count() * static_cast<int64_t>(dtype_size(info.dtype));
  meta->threshold = opt.threshold;
  meta->format_version = opt.store_apron ? 2 : kStoreFormatVersion;
  meta->zstd_level = opt.zstd_level;
  meta->source = opt.source_name;
}

template <typename T>
Status import_typed(const ReaderFactory& open_input, const VolumeInfo& info, const std::string& out,
                    const ImportOptions& opt, ImportReport* report) {
  const auto t0 = std::chrono::steady_clock::now();
  const DataType dt = info.dtype;
  const Layout layout(info.dims, opt.block);
  const int L = layout.levels();
  auto progress = [&](const char* phase, int64_t done, int64_t total) {
    if (opt.progress) opt.progress({phase, done, total});
  };

  ASSIGN_OR_RETURN(const size_t need, check_import_memory(info.dims, info.dtype, opt));
  report->peak_slab_bytes = need;

  ASSIGN_OR_RETURN(auto writer, StoreWriter::Create(out, opt.overwrite, opt.store_apron ? 2 : kStoreFormatVersion));
  TempDir tmp(out + ".levels");
  RETURN_IF_ERROR(tmp.Create());

  // Pass 1: the lower levels, stats and the 16-bit histogram.
  double vmin = INFINITY, vmax = -INFINITY;
  int64_t nonfinite = 0;
  std::vector<uint64_t> hist16;
  if ((dt == DataType::kU16 || dt == DataType::kI16) && opt.quantize == Quantizer::Mode::kHistogram)
    hist16.assign(65536, 0);
  int64_t planes_total = 0, planes_done = 0;
  for (int l = L - 1; l > 0; --l) planes_total += layout.level_dims(l - 1).z;
  if (L == 1) {  // a single block: stats from the whole input
    ASSIGN_OR_RETURN(auto in, open_input());
    std::vector<T> p(static_cast<size_t>(info.dims.x * info.dims.y));
    for (int64_t z = 0; z < info.dims.z; ++z) {
      RETURN_IF_ERROR(in->read_planes(z, 1, p.data()));
      for (T v : p) {
        const double x = to_double(v);
        if (!std::isfinite(x)) {
          ++nonfinite;
          continue;
        }
        vmin = std::min(vmin, x);
        vmax = std::max(vmax, x);
      }
    }
  }
  for (int l = L - 1; l > 0; --l) {
    std::unique_ptr<VolumeReader> in;
    if (l == L - 1) {
      ASSIGN_OR_RETURN(in, open_input());
    } else {
      ASSIGN_OR_RETURN(in, LevelFile::Open(tmp.file(l), layout.level_dims(l), dt));
    }
    const bool first = l == L - 1;
    RETURN_IF_ERROR(downsample<T>(in.get(), layout.level_dims(l), tmp.file(l - 1), layout.level_dims(l - 1),
                                  first ? &vmin : nullptr, first ? &vmax : nullptr, &nonfinite,
                                  first ? &hist16 : nullptr,
                                  [&](int64_t) { progress("levels", ++planes_done, planes_total); }));
  }
  if (!(vmin <= vmax)) vmin = vmax = 0;
  const Quantizer q = make_quantizer(dt, opt.quantize, vmin, vmax, hist16);
  const QuantLut qlut(q, dt, vmin, vmax);

  // Pass 2: every node, level by level from the leaves.
  StoreMeta meta;
  int64_t nodes_done = 0;
  auto open_level = [&](int l) -> Result<std::unique_ptr<VolumeReader>> {
    if (l == L - 1) return open_input();
    ASSIGN_OR_RETURN(auto f, LevelFile::Open(tmp.file(l), layout.level_dims(l), dt));
    return std::unique_ptr<VolumeReader>(std::move(f));
  };
  RETURN_IF_ERROR(code_levels<T>(layout, L - 1, open_level, *writer, qlut, opt, &meta, &nodes_done));
  RETURN_IF_ERROR(normalise_data_errors(*writer));

  fill_meta(info, layout, opt, q, vmin, vmax, nonfinite, &meta);
  progress("finish", 0, 1);
  RETURN_IF_ERROR(writer->Finish(meta));
  progress("finish", 1, 1);
  report->meta = writer->written_meta();
  report->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (opt.threshold > 0) RETURN_IF_ERROR(measure_lossy_error<T>(open_input, out, report));
  return Status::Ok();
}

}  // namespace

Result<size_t> check_import_memory(const Dims3& dims, DataType dtype, const ImportOptions& opt) {
  // Two level windows and two slabs of results (one being built, one being written).
  const Layout layout(dims, opt.block);
  const Dims3 b = opt.block;
  const double ts = static_cast<double>(dtype_size(dtype));
  // In doubles: a volume of 60000^3 overflows no product on the way to the message.
  const double slab = static_cast<double>(dims.x) * static_cast<double>(dims.y) * static_cast<double>(b.z + 2) * ts;
  const double pslab = static_cast<double>((dims.x + 1) / 2) * static_cast<double>((dims.y + 1) / 2) *
                       static_cast<double>(b.z + 2) * ts;
  const Dims3 g = layout.grid(layout.levels() - 1);
  const double results = static_cast<double>(g.x) * static_cast<double>(g.y) *
                         static_cast<double>(layout.voxels_with_apron()) * ts;
  const double need = slab + pslab + 2 * results + static_cast<double>(size_t{64} << 20);
  const double half_ram =
      static_cast<double>(sysconf(_SC_PHYS_PAGES)) * static_cast<double>(sysconf(_SC_PAGESIZE)) / 2;
  const double limit = static_cast<double>(opt.memory_limit);
  if (need > limit && !(opt.memory_limit_grows && need <= half_ram)) {
    const double mib = 1048576.0;
    const std::string now = opt.memory_limit >= (uint64_t{1} << 20)
                                ? std::to_string(opt.memory_limit >> 20) + " MiB"
                                : std::to_string(opt.memory_limit) + " bytes";
    char need_text[64];
    std::snprintf(need_text, sizeof need_text, "%.0f", need / mib);
    char at_least[64];
    std::snprintf(at_least, sizeof at_least, "%.0f", std::ceil(need / mib) + 1);
    return Status::ResourceExhausted(std::string("import needs about ") + need_text +
                                     " MiB for one slab of blocks; raise --memory (now " + now + ") to at least " +
                                     at_least + "M");
  }
  return static_cast<size_t>(need);
}

Status check_import_options(const ImportOptions& opt) {
  const Dims3 b = opt.block;
  if (b.x < 2 || b.y < 2 || b.z < 2 || b.x % 2 || b.y % 2 || b.z % 2)
    return Status::InvalidArgument("--block " + b.ToString() + ": every side must be even and >= 2");
  if (b.x > 512 || b.y > 512 || b.z > 512)
    return Status::InvalidArgument("--block " + b.ToString() + ": sides above 512 are not supported");
  if (opt.zstd_level < 1 || opt.zstd_level > 22)
    return Status::InvalidArgument("--zstd-level must be 1..22");
  if (opt.threshold < 0) return Status::InvalidArgument("--threshold must be >= 0");
  return Status::Ok();
}

Status check_import(const ImportOptions& opt, const VolumeInfo& info, const std::string& out) {
  RETURN_IF_ERROR(check_import_options(opt));
  const Dims3 b = opt.block;
  if (info.dims.x <= 0 || info.dims.y <= 0 || info.dims.z <= 0)
    return Status::InvalidArgument("volume has no voxels");
  // The input must survive the import: not the store, nor inside it or its scratch
  // directories (each is replaced or deleted).
  for (const std::string& o : {out, out + ".partial", out + ".levels"})
    RETURN_IF_ERROR(check_not_an_input(info.files, o));
  if (!std::isfinite(info.scale_slope) || info.scale_slope == 0 || !std::isfinite(info.scale_inter))
    return Status::InvalidArgument("the input's value scaling is not usable (slope " +
                                   std::to_string(info.scale_slope) + ")");
  Layout probe(info.dims, b);
  if (probe.levels() > NodeId::kMaxLevels)
    return Status::InvalidArgument("volume too large for block " + b.ToString());
  return Status::Ok();
}

Status import_volume(const ReaderFactory& open_input, const std::string& out,
                     const ImportOptions& opt, ImportReport* report) {
  RETURN_IF_ERROR(check_import_options(opt));
  VolumeInfo info;
  {
    ASSIGN_OR_RETURN(auto in, open_input());
    info = in->info();
  }
  RETURN_IF_ERROR(check_import(opt, info, out));
  report->warnings = info.warnings;
  // On failure the writer removes its PATH.partial and TempDir its levels, each only if
  // it made them: a path that was refused is never deleted.
  return dispatch_dtype(info.dtype, [&](auto tag) {
    return import_typed<decltype(tag)>(open_input, info, out, opt, report);
  });
}

// ---- The import in parts (import_parts.h) ----

void ImportStats::add(const ImportStats& o) {
  vmin = std::min(vmin, o.vmin);
  vmax = std::max(vmax, o.vmax);
  nonfinite += o.nonfinite;
  if (hist16.size() == o.hist16.size()) {
    for (size_t i = 0; i < hist16.size(); ++i) hist16[i] += o.hist16[i];
  }
}

ImportStats empty_import_stats(DataType t, Quantizer::Mode mode) {
  ImportStats s;
  if ((t == DataType::kU16 || t == DataType::kI16) && mode == Quantizer::Mode::kHistogram) s.hist16.assign(65536, 0);
  return s;
}

void add_voxel_stats(DataType t, const void* voxels, size_t n, ImportStats* s) {
  dispatch_dtype(t, [&](auto tag) {
    using T = decltype(tag);
    voxel_stats<T>(static_cast<const T*>(voxels), n, &s->vmin, &s->vmax, &s->nonfinite, &s->hist16);
  });
}

int import_split_level(const Layout& layout, int64_t min_subtrees) {
  const int deepest = std::max(0, layout.levels() - 2);
  for (int l = 0; l < deepest; ++l) {
    if (layout.grid(l).count() >= min_subtrees) return l;
  }
  return deepest;
}

namespace {

// The subtree's region at level l grown by `halo` voxels, clipped to the level.
Box3 grown_region(const Layout& layout, NodeId root, int level, int64_t halo) {
  const int64_t k = int64_t{1} << (level - root.level());
  const Box3 tile = layout.tile(root);
  const Dims3 d = layout.level_dims(level);
  Box3 box;
  for (int a = 0; a < 3; ++a) {
    box.lo[a] = std::max<int64_t>(0, tile.lo[a] * k - halo);
    box.hi[a] = std::min<int64_t>(d[a], tile.hi[a] * k + halo);
  }
  return box;
}

// The halo at level l: one voxel at the root's level, doubling per level below.
int64_t halo_at(NodeId root, int level) { return int64_t{1} << (level - root.level()); }

// Level l - 1 over `box` from level l (window `fine`), by the import's own low-pass.
template <typename T>
std::vector<char> downsample_box(const Window& fine, const Box3& box) {
  using W = LiftInt<T>;
  const Dims3 d = fine.dims();
  const Dims3 n = box.size();
  std::vector<char> out(static_cast<size_t>(n.count()) * sizeof(T));
  T* o = reinterpret_cast<T*>(out.data());
  std::vector<int64_t> x0(static_cast<size_t>(n.x)), x1(static_cast<size_t>(n.x));
  for (int64_t i = 0; i < n.x; ++i) {
    x0[i] = 2 * (box.lo.x + i);
    x1[i] = std::min(x0[i] + 1, d.x - 1);
  }
  for (int64_t pz = box.lo.z; pz < box.hi.z; ++pz) {
    const int64_t z0 = 2 * pz, z1 = std::min(2 * pz + 1, d.z - 1);
    for (int64_t py = box.lo.y; py < box.hi.y; ++py) {
      const int64_t y0 = 2 * py, y1 = std::min(2 * py + 1, d.y - 1);
      // Rows of the fine box are contiguous in x from 2 * box.lo.x.
      const int64_t xb = 2 * box.lo.x;
      const T* a0 = reinterpret_cast<const T*>(fine.at(xb, y0, z0)) - xb;
      const T* a1 = reinterpret_cast<const T*>(fine.at(xb, y1, z0)) - xb;
      const T* b0 = reinterpret_cast<const T*>(fine.at(xb, y0, z1)) - xb;
      const T* b1 = reinterpret_cast<const T*>(fine.at(xb, y1, z1)) - xb;
      for (int64_t i = 0; i < n.x; ++i) {
        const int64_t xa = x0[i], xc = x1[i];
        W l = haar_lowpass_cell<W>(to_lift<T>(a0[xa]), to_lift<T>(a0[xc]), to_lift<T>(a1[xa]), to_lift<T>(a1[xc]),
                                   to_lift<T>(b0[xa]), to_lift<T>(b0[xc]), to_lift<T>(b1[xa]), to_lift<T>(b1[xc]));
        *o++ = from_lift<T>(l);
      }
    }
  }
  return out;
}

template <typename T>
Status code_subtree_typed(const Layout& layout, NodeId root, std::vector<char> leaf_voxels, const ImportStats& st,
                          const ImportOptions& opt, const std::function<Status(const CodedNode&)>& emit,
                          std::vector<char>* root_voxels) {
  const DataType dt = dtype_of<T>();
  const int leaf = layout.leaf_level(), top = root.level();
  double vmin = st.vmin, vmax = st.vmax;
  if (!(vmin <= vmax)) vmin = vmax = 0;
  const Quantizer q = make_quantizer(dt, opt.quantize, vmin, vmax, st.hist16);
  const QuantLut qlut(q, dt, vmin, vmax);
  // Every level's box, from the leaves up.
  std::vector<std::unique_ptr<Window>> win(static_cast<size_t>(leaf + 1));
  const Box3 leaf_box = grown_region(layout, root, leaf, halo_at(root, leaf));
  if (leaf_voxels.size() != static_cast<size_t>(leaf_box.size().count()) * sizeof(T)) {
    return Status::InvalidArgument("code_subtree: the leaf voxels are not the subtree's input box");
  }
  win[leaf] = std::make_unique<Window>(layout.level_dims(leaf), dt, leaf_box, std::move(leaf_voxels));
  for (int l = leaf - 1; l >= top; --l) {
    const Box3 box = grown_region(layout, root, l, halo_at(root, l));
    win[l] = std::make_unique<Window>(layout.level_dims(l), dt, box, downsample_box<T>(*win[l + 1], box));
  }
  // The nodes, level by level from the leaves; each level's records kept for its parents.
  ThreadScratch scratch;
  NodeOut out;
  std::unordered_map<uint64_t, NodeRecord> below, here;
  const Int3 p = root.position();
  for (int l = leaf; l > top; --l) {
    const int64_t k = int64_t{1} << (l - top);
    const Dims3 g = layout.grid(l);
    here.clear();
    for (int64_t z = p.z * k; z < std::min(g.z, (p.z + 1) * k); ++z)
      for (int64_t y = p.y * k; y < std::min(g.y, (p.y + 1) * k); ++y)
        for (int64_t x = p.x * k; x < std::min(g.x, (p.x + 1) * k); ++x) {
          const NodeId n = NodeId::Make(l, x, y, z);
          out.rec = NodeRecord();
          out.hist.clear();
          out.corr.clear();
          RETURN_IF_ERROR(build_node<T>(layout, n, *win[l], win[l - 1].get(), qlut, opt, scratch, &out));
          RETURN_IF_ERROR(aggregate_from_children(layout, n, &out.rec, [&](NodeId c) -> Result<NodeRecord> {
            auto it = below.find(c.raw());
            if (it == below.end()) return Status::Internal("code_subtree: no record of child " + c.ToString());
            return it->second;
          }));
          here.emplace(n.raw(), out.rec);
          CodedNode coded{n, out.rec, out.coef, out.hist, out.corr};
          RETURN_IF_ERROR(emit(coded));
        }
    std::swap(below, here);
    win[l].reset();  // no longer needed: its parents are coded
  }
  // The root's voxels over its valid tile.
  const Box3 vt = layout.valid_tile(root);
  const Dims3 n = vt.size();
  root_voxels->resize(static_cast<size_t>(n.count()) * sizeof(T));
  char* dst = root_voxels->data();
  for (int64_t z = vt.lo.z; z < vt.hi.z; ++z)
    for (int64_t y = vt.lo.y; y < vt.hi.y; ++y, dst += n.x * sizeof(T)) {
      std::memcpy(dst, win[top]->at(vt.lo.x, y, z), static_cast<size_t>(n.x) * sizeof(T));
    }
  return Status::Ok();
}

}  // namespace

Box3 subtree_input_box(const Layout& layout, NodeId root) {
  return grown_region(layout, root, layout.leaf_level(), halo_at(root, layout.leaf_level()));
}

Status code_subtree(const Layout& layout, DataType t, NodeId root, const std::vector<char>& leaf_voxels,
                    const ImportStats& stats, const ImportOptions& options,
                    const std::function<Status(const CodedNode&)>& emit, std::vector<char>* root_voxels) {
  if (options.threshold != 0 || options.store_apron) {
    return Status::InvalidArgument("an import in parts is lossless and format 5 (no --threshold, no --store-apron)");
  }
  if (root.level() >= layout.leaf_level()) return Status::InvalidArgument("code_subtree: the root is a leaf");
  return dispatch_dtype(t, [&](auto tag) {
    return code_subtree_typed<decltype(tag)>(layout, root, leaf_voxels, stats, options, emit, root_voxels);
  });
}

struct ImportAssembler::Impl {
  std::string out;
  VolumeInfo info;
  ImportOptions opt;
  ImportStats stats;
  Layout layout;
  int split = 0;
  std::unique_ptr<StoreWriter> writer;
  std::unique_ptr<TempDir> tmp;
  StoreMeta meta;  // the counts so far
  std::chrono::steady_clock::time_point t0;

  template <typename T>
  Status finish_typed(const std::vector<char>& split_voxels, ImportReport* report) {
    const DataType dt = info.dtype;
    if (split_voxels.size() != static_cast<size_t>(layout.level_dims(split).count()) * sizeof(T)) {
      return Status::InvalidArgument("ImportAssembler: the split level's voxels have the wrong size");
    }
    {  // The split level as a level file, and the levels above it from it (pass 1's way).
      FILE* f = std::fopen(tmp->file(split).c_str(), "wb");
      if (!f) return Status::IoError(tmp->file(split) + ": " + std::strerror(errno));
      const bool wrote = std::fwrite(split_voxels.data(), 1, split_voxels.size(), f) == split_voxels.size();
      if (std::fclose(f) != 0 || !wrote) return Status::IoError(tmp->file(split) + ": write failed (disk full?)");
    }
    for (int l = split; l > 0; --l) {
      ASSIGN_OR_RETURN(auto in, LevelFile::Open(tmp->file(l), layout.level_dims(l), dt));
      RETURN_IF_ERROR(downsample<T>(in.get(), layout.level_dims(l), tmp->file(l - 1), layout.level_dims(l - 1), nullptr,
                                    nullptr, nullptr, nullptr, [](int64_t) {}));
    }
    double vmin = stats.vmin, vmax = stats.vmax;
    if (!(vmin <= vmax)) vmin = vmax = 0;
    const Quantizer q = make_quantizer(dt, opt.quantize, vmin, vmax, stats.hist16);
    const QuantLut qlut(q, dt, vmin, vmax);
    auto open_level = [&](int l) -> Result<std::unique_ptr<VolumeReader>> {
      ASSIGN_OR_RETURN(auto f, LevelFile::Open(tmp->file(l), layout.level_dims(l), dt));
      return std::unique_ptr<VolumeReader>(std::move(f));
    };
    int64_t done = 0;
    RETURN_IF_ERROR(code_levels<T>(layout, split, open_level, *writer, qlut, opt, &meta, &done));
    RETURN_IF_ERROR(normalise_data_errors(*writer));
    fill_meta(info, layout, opt, q, vmin, vmax, stats.nonfinite, &meta);
    RETURN_IF_ERROR(writer->Finish(meta));
    report->meta = writer->written_meta();
    report->warnings = info.warnings;
    report->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return Status::Ok();
  }
};

ImportAssembler::~ImportAssembler() = default;

Result<std::unique_ptr<ImportAssembler>> ImportAssembler::Create(const std::string& out, const VolumeInfo& info,
                                                                 const ImportOptions& options,
                                                                 const ImportStats& stats, int split) {
  RETURN_IF_ERROR(check_import(options, info, out));
  if (options.threshold != 0 || options.store_apron) {
    return Status::InvalidArgument("an import in parts is lossless and format 5 (no --threshold, no --store-apron)");
  }
  std::unique_ptr<ImportAssembler> a(new ImportAssembler());
  a->impl_ = std::make_unique<Impl>();
  Impl& m = *a->impl_;
  m.t0 = std::chrono::steady_clock::now();
  m.out = out;
  m.info = info;
  m.opt = options;
  m.stats = stats;
  m.layout = Layout(info.dims, options.block);
  m.split = split;
  if (split < 0 || split >= m.layout.leaf_level()) return Status::InvalidArgument("ImportAssembler: bad split level");
  ASSIGN_OR_RETURN(m.writer, StoreWriter::Create(out, options.overwrite, kStoreFormatVersion));
  m.tmp = std::make_unique<TempDir>(out + ".levels");
  RETURN_IF_ERROR(m.tmp->Create());
  return a;
}

Status ImportAssembler::put(const CodedNode& node) {
  Impl& m = *impl_;
  if (node.id.level() <= m.split) return Status::InvalidArgument("ImportAssembler: " + node.id.ToString() + " is the top's");
  NodeRecord rec = node.rec;
  return put_coded_node(m.layout, *m.writer, node.id, &rec, node.coef, node.hist, node.corr, /*aggregate=*/false,
                        &m.meta);
}

Status ImportAssembler::finish(const std::vector<char>& split_voxels, ImportReport* report) {
  return dispatch_dtype(impl_->info.dtype,
                        [&](auto tag) { return impl_->finish_typed<decltype(tag)>(split_voxels, report); });
}

}  // namespace voltree
