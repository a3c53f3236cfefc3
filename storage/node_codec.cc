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

// codec.h. Format 5 (written, lossless details of voxels up to 32 bits): the predicted
// details (below) in escaped sections. Format 4 (written for lossy and f64 details): the
// details only, in escaped sections. Format 3 (read): the same in sparse sections. Format 2
// (written with the apron stored): the details, then the apron, in sparse sections. Format
// 1 (dense byte planes) is not read.
constexpr uint8_t kFormatPredicted = 5;
constexpr uint8_t kFormat = 4;
constexpr uint8_t kFormatSparse = 3;
constexpr uint8_t kFormatWithApron = 2;
enum Kind : uint8_t { kDetails = 0, kRoot = 1 };

// Per-thread buffers, one set per lifting type (voxel.h's LiftInt).
template <typename W>
struct TypedScratch {
  std::vector<W> work, tmp, vals;
};
struct Scratch {
  std::vector<int64_t> vals;  // the encoder's values, and the root's
  std::vector<int64_t> high;  // f64 details: the high parts (split_wide)
  TypedScratch<int16_t> s16;
  TypedScratch<int32_t> s32;
  TypedScratch<int64_t> s64;
  TypedScratch<int128> s128;
};
Scratch& scratch() {
  thread_local Scratch s;
  return s;
}

template <typename W>
TypedScratch<W>& typed(Scratch& s) {
  if constexpr (sizeof(W) == 16) return s.s128;
  else if constexpr (sizeof(W) == 8) return s.s64;
  else if constexpr (sizeof(W) == 4) return s.s32;
  else return s.s16;
}
template <typename W>
std::vector<W>& work(Scratch& s) { return typed<W>(s).work; }
template <typename W>
std::vector<W>& vals(Scratch& s) { return typed<W>(s).vals; }
template <typename W>
std::vector<W>& tmp(Scratch& s) { return typed<W>(s).tmp; }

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

// Prediction of the details (format 5; Said and Pearlman's S+P idea in 3-D): detail octant
// o holds, along its lowest detail axis a, about minus the slope of the octant without that
// axis (o - 2^a: the low-pass for o = 1, 2, 4, i.e. the parent's voxels; octants 2, 4 and 6
// for 3, 5 and 6, 7). The S transform's h = v(2i) - v(2i + 1) is minus one voxel's step, and
// the source's values i - 1 and i + 1 lie four voxels apart, so the prediction is
// -(S(i + 1) - S(i - 1)) / 4 (one-sided, -(S(i + 1) - S(i)) / 2, at the octant's edges), and
// the stored value is the residual h - prediction = h + p, p = floor(difference / 4). Every
// source but the low-pass of octant 4 lies in the same z plane of the lifted block, which
// the plane-by-plane decoder holds; octant 4 reads the parent's neighbouring planes.
// bench/storage/coef_entropy.cc measured it: 1% (rm) to 13% (synth noise) fewer
// coefficient bytes through the same escaped sections. The decoder's loops
// (unpredict_quadrant, the z step in inverse_details) compute the same p with the edges
// taken out of the loops, so that they vectorise.
inline int lowest_axis(int octant) { return __builtin_ctz(static_cast<unsigned>(octant)); }

// p at position i of a line of n source values reached with `stride` (n >= 2).
template <typename P, typename W>
inline P slope_quarter(const W* s, int64_t i, int64_t n, int64_t stride) {
  if (i == 0) return static_cast<P>(2 * (static_cast<P>(s[stride]) - static_cast<P>(s[0]))) >> 2;
  if (i == n - 1)
    return static_cast<P>(2 * (static_cast<P>(s[i * stride]) - static_cast<P>(s[(i - 1) * stride]))) >> 2;
  return static_cast<P>(static_cast<P>(s[(i + 1) * stride]) - static_cast<P>(s[(i - 1) * stride])) >> 2;
}

// Low-pass values per axis that the parent holds as they are: ceil(valid voxels / 2). The
// low-pass is read only there, and replicated past it: past the level's edge the decoder's
// parent holds clamped copies of its own voxels, not this block's low-pass, and the encoder
// and the decoder must predict from the same values.
inline Dims3 lowpass_extent(const Layout& layout, NodeId n) {
  const Dims3 vt = layout.valid_tile(n).size();
  return {(vt.x + 1) / 2, (vt.y + 1) / 2, (vt.z + 1) / 2};
}

// Replaces the details of the lifted block w (dims b) by their residuals, octants 7 to 1 so
// that each source is still the true detail.
template <typename W>
void predict_details(W* w, const Dims3& b, const Dims3& lowpass) {
  const int64_t h[3] = {b.x / 2, b.y / 2, b.z / 2};
  const int64_t stride[3] = {1, b.x, b.x * b.y};
  // The low-pass octant is not stored: past the valid low-pass it becomes the replicated
  // values the decoder reads from the parent (lowpass_source).
  if (lowpass.x < h[0] || lowpass.y < h[1] || lowpass.z < h[2]) {
    for (int64_t z = 0; z < h[2]; ++z)
      for (int64_t y = 0; y < h[1]; ++y)
        for (int64_t x = 0; x < h[0]; ++x)
          w[z * stride[2] + y * stride[1] + x] =
              w[std::min(z, lowpass.z - 1) * stride[2] + std::min(y, lowpass.y - 1) * stride[1] + std::min(x, lowpass.x - 1)];
  }
  for (int o = 7; o >= 1; --o) {
    const int a = lowest_axis(o);
    if (h[a] < 2) continue;
    const int src = o - (1 << a);
    const int64_t shift = (((o & 1) - (src & 1)) * h[0]) * stride[0] + ((((o >> 1) & 1) - ((src >> 1) & 1)) * h[1]) * stride[1] +
                          ((((o >> 2) & 1) - ((src >> 2) & 1)) * h[2]) * stride[2];
    const int64_t x0 = (src & 1) * h[0], y0 = ((src >> 1) & 1) * h[1], z0 = ((src >> 2) & 1) * h[2];
    for (int64_t z = 0; z < h[2]; ++z)
      for (int64_t y = 0; y < h[1]; ++y)
        for (int64_t x = 0; x < h[0]; ++x) {
          const int64_t i[3] = {x, y, z};
          const int64_t at = (z0 + z) * stride[2] + (y0 + y) * stride[1] + (x0 + x);
          const W* line = w + at - i[a] * stride[a];
          w[at + shift] = static_cast<W>(w[at + shift] + slope_quarter<int64_t>(line, i[a], h[a], stride[a]));
        }
  }
}

// Calls f(apron'd index, interior apron'd index it is next to) for every apron voxel, in
// format 2's order: z, y, x from -1 to b.
template <typename F>
void for_each_apron(const Dims3& b, F&& f) {
  for (int64_t z = -1; z <= b.z; ++z)
    for (int64_t y = -1; y <= b.y; ++y) {
      const bool edge_yz = z < 0 || z >= b.z || y < 0 || y >= b.y;
      const int64_t cz = std::clamp<int64_t>(z, 0, b.z - 1), cy = std::clamp<int64_t>(y, 0, b.y - 1);
      for (int64_t x = -1; x <= b.x; ++x) {
        if (!edge_yz && x >= 0 && x < b.x) {
          x = b.x - 1;  // skip the interior run
          continue;
        }
        f(apron_index(b, x, y, z), apron_index(b, std::clamp<int64_t>(x, 0, b.x - 1), cy, cz));
      }
    }
}

int64_t apron_count(const Dims3& b) { return (b.x + 2) * (b.y + 2) * (b.z + 2) - b.count(); }

// Differences and sums modulo 2^64: the root's x-deltas and format 2's apron deltas of f64
// voxels (whose lifting integers take all 64 bits) wrap, and wrap back, exactly.
inline int64_t wrapping_sub(int64_t a, int64_t b) {
  return static_cast<int64_t>(static_cast<uint64_t>(a) - static_cast<uint64_t>(b));
}
inline int64_t wrapping_add(int64_t a, int64_t b) {
  return static_cast<int64_t>(static_cast<uint64_t>(a) + static_cast<uint64_t>(b));
}

// A detail of f64 voxels (up to 67 bits) as two 64-bit values, v = high * 2^64 + low, low
// being v modulo 2^64 read as signed: small details have high 0, so the second section is
// all zero (one byte) on any smooth volume.
inline void split_wide(int128 v, int64_t* low, int64_t* high) {
  *low = static_cast<int64_t>(static_cast<uint64_t>(v));
  *high = static_cast<int64_t>((v - *low) / (static_cast<int128>(1) << 64));
}
inline int128 join_wide(int64_t low, int64_t high) {
  return static_cast<int128>(high) * (static_cast<int128>(1) << 64) + low;
}

template <typename T>
Status encode_typed(const Layout& layout, NodeId n, const T* v, double threshold, int level,
                    bool store_apron, EncodedNode* out) {
  using W = LiftInt<T>;
  const Dims3 b = layout.block();
  // Constant: every voxel equal (bitwise, so f32 -0 and NaN payloads survive): the
  // interior's (formats 3 and 4), the apron's too (format 2, which would store the apron).
  const T first = v[apron_index(b, 0, 0, 0)];
  auto same = [&](T x) { return std::memcmp(&x, &first, sizeof(T)) == 0; };
  // A row is constant when it equals itself shifted by one voxel (memcmp: vectorised).
  out->constant = true;
  for (int64_t z = 0; z < b.z && out->constant; ++z)
    for (int64_t y = 0; y < b.y && out->constant; ++y) {
      const T* row = v + apron_index(b, 0, y, z);
      out->constant = same(row[0]) && std::memcmp(row, row + 1, sizeof(T) * static_cast<size_t>(b.x - 1)) == 0;
    }
  if (out->constant && store_apron) for_each_apron(b, [&](int64_t a, int64_t) { out->constant = out->constant && same(v[a]); });
  out->coef.clear();
  out->apron_bytes = 0;
  if (out->constant) {
    out->constant_value = to_double(first);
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
  const bool root = n.level() == 0;
  // Lossless details of voxels up to 32 bits are predicted (format 5); thresholded ones
  // would predict from values the decoder never sees, f64 details code two sections.
  const bool predicted = !store_apron && !root && threshold <= 0 && sizeof(W) <= 8;
  out->coef.push_back(static_cast<char>(store_apron ? kFormatWithApron : (predicted ? kFormatPredicted : kFormat)));
  out->coef.push_back(static_cast<char>(root ? kRoot : kDetails));
  out->coef.append(4, '\0');
  size_t start = out->coef.size();
  s.vals.clear();
  constexpr bool kWide = sizeof(W) > 8;
  if (root) {
    int64_t prev = 0;  // every lifting integer of a voxel fits 64 bits (f64's: exactly)
    for (int64_t i = 0; i < b.count(); ++i) {
      s.vals.push_back(wrapping_sub(static_cast<int64_t>(w[i]), prev));
      prev = static_cast<int64_t>(w[i]);
    }
  } else {
    haar_forward<W>(w.data(), b, t.data());
    const size_t nd = static_cast<size_t>(b.count() - b.count() / 8);
    s.vals.resize(nd);
    if constexpr (kWide) s.high.resize(nd);
    size_t k = 0;
    auto put = [&](W v) {
      if constexpr (kWide) split_wide(v, &s.vals[k], &s.high[k]);
      else s.vals[k] = v;
      ++k;
    };
    if (threshold > 0) {
      for_each_detail(b, [&](int64_t i) { put(std::abs(static_cast<double>(w[i])) <= threshold ? W{0} : w[i]); });
    } else {
      // Predicted only where it pays, judged by the residuals' magnitude (the bits they
      // take, to a first approximation) against the details', since decoding them costs
      // 6-24% more time (docs/BENCHMARKS.md, "Predicted details").
      double before = 0, after = 0;
      for_each_detail(b, [&](int64_t i) {
        put(w[i]);
        if (predicted) before += std::abs(static_cast<double>(w[i]));
      });
      if (predicted) {
        predict_details<W>(w.data(), b, lowpass_extent(layout, n));
        for_each_detail(b, [&](int64_t i) { after += std::abs(static_cast<double>(w[i])); });
        // 0.85 measured best of 0.75-1: the CT's and rm's decode lose 10% instead of 20%,
        // at the same store size or smaller (residuals a little smaller in magnitude but
        // spread wider code no smaller).
        if (after <= 0.85 * before) {
          k = 0;
          for_each_detail(b, [&](int64_t i) { put(w[i]); });
        } else {
          out->coef[0] = static_cast<char>(kFormat);
        }
      }
    }
  }
  const SectionCoding coding = store_apron ? SectionCoding::kSparse : SectionCoding::kEscaped;
  encode_section(s.vals.data(), s.vals.size(), level, &out->coef, coding);
  // f64 details: the high parts follow in a section of their own (FORMAT.md).
  if (kWide && !root) encode_section(s.high.data(), s.high.size(), level, &out->coef, coding);
  uint32_t len = static_cast<uint32_t>(out->coef.size() - start);
  std::memcpy(out->coef.data() + 2, &len, 4);
  // Format 3 stores no apron: the Reconstructor assembles it from the neighbours
  // (FORMAT.md). Format 2: each apron voxel minus the interior voxel it touches.
  if (!store_apron) return Status::Ok();
  s.vals.clear();
  for_each_apron(b, [&](int64_t a, int64_t c) {
    s.vals.push_back(wrapping_sub(static_cast<int64_t>(to_lift<T>(v[a])), static_cast<int64_t>(to_lift<T>(v[c]))));
  });
  const size_t apron_start = out->coef.size();
  encode_section(s.vals.data(), s.vals.size(), level, &out->coef, coding);
  out->apron_bytes = static_cast<uint32_t>(out->coef.size() - apron_start);
  return Status::Ok();
}

// The x step of the inverse on one row: low-pass l and details d (h values each), written
// out interleaved as voxels.
template <typename T, typename W>
inline void inverse_x_to(const W* __restrict l, const W* __restrict d, int64_t h, T* __restrict out) {
  for (int64_t i = 0; i < h; ++i) {
    const W bb = static_cast<W>(l[i] - (d[i] >> 1));
    out[2 * i] = from_lift<T>(static_cast<W>(d[i] + bb));
    out[2 * i + 1] = from_lift<T>(bb);
  }
}

// Format 5: removes the prediction from one quadrant of hx × hy residuals `r`, the source
// quadrant `src` (already true values) read along x (Axis 0) or y (Axis 1).
// The edges of each line apart, so that the inner loops vectorise.
template <typename P, typename W, int Axis>
[[gnu::always_inline]] inline void unpredict_quadrant(const W* __restrict src, W* __restrict r, int64_t hx,
                                                      int64_t hy) {
  const auto quarter = [](P d) { return static_cast<P>(d >> 2); };
  if constexpr (Axis == 0) {
    if (hx < 2) return;
    for (int64_t j = 0; j < hy; ++j) {
      W* row = r + j * hx;
      const W* s = src + j * hx;
      row[0] = static_cast<W>(row[0] - quarter(static_cast<P>(2 * (static_cast<P>(s[1]) - static_cast<P>(s[0])))));
      for (int64_t i = 1; i < hx - 1; ++i)
        row[i] = static_cast<W>(row[i] - quarter(static_cast<P>(static_cast<P>(s[i + 1]) - static_cast<P>(s[i - 1]))));
      row[hx - 1] = static_cast<W>(
          row[hx - 1] - quarter(static_cast<P>(2 * (static_cast<P>(s[hx - 1]) - static_cast<P>(s[hx - 2])))));
    }
  } else {
    if (hy < 2) return;
    for (int64_t j = 0; j < hy; ++j) {
      W* row = r + j * hx;
      const int64_t a = j == 0 ? 0 : j - 1, b = j == hy - 1 ? j : j + 1;
      const W* sa = src + a * hx;
      const W* sb = src + b * hx;
      if (b - a == 2) {
        for (int64_t i = 0; i < hx; ++i)
          row[i] = static_cast<W>(row[i] - quarter(static_cast<P>(static_cast<P>(sb[i]) - static_cast<P>(sa[i]))));
      } else {
        for (int64_t i = 0; i < hx; ++i)
          row[i] = static_cast<W>(row[i] - quarter(static_cast<P>(2 * (static_cast<P>(sb[i]) - static_cast<P>(sa[i])))));
      }
    }
  }
}

// Rebuilds a detail node's interior voxels straight from its decoded byte planes (Wb of
// them) and the parent's octant: nothing of the size of the whole lifted block is built.
// For each pair of z planes (i, hz + i) of the lifted block it gathers the pair's low
// plane (the parent's octant and detail octants 1-3) and high plane (octants 4-7), then
// runs the inverse z, y and x steps through buffers of a few planes, which stay in L1,
// and writes the two output planes of voxels.
// The planes are held quadrant by quadrant (quadrant q = x half + 2 y half, each hy rows
// of hx), not row by row: an octant's rows for one z are contiguous in the stream, so a
// quadrant is unzigzagged in one call, and the z and y steps run over whole quadrants.
// Loops of hx values per row (16 for 32^3 blocks) spent more on their set-up than on
// their work.
// W is the lifting integer: LiftInt<T>, or int16_t for i16 nodes whose values span at most
// 8191 (then every coefficient and every intermediate fits: |detail| <= 4 * span).
template <typename T, typename W, int Wb, bool Pred>
[[gnu::always_inline]] inline void inverse_details(const Dims3& b, int octant, const T* parent,
                                                   const SectionPlanes& d, const Dims3& lowpass, T* out) {
  const int64_t hx = b.x / 2, hy = b.y / 2, hz = b.z / 2, plane = b.x * b.y;
  const int64_t quad = hx * hy;     // values of one quadrant
  const int64_t band = quad * hz;   // values of one detail octant in the stream
  auto& buf = work<W>(scratch());
  if (buf.size() < static_cast<size_t>(7 * plane)) buf.resize(7 * plane);
  W* lo = buf.data();
  W* hi = lo + plane;
  W* za = hi + plane;
  W* zb = za + plane;
  W* ya = zb + plane;       // even output rows: quadrant x half 0, then 1
  W* yb = ya + 2 * quad;    // odd output rows
  W* lp = lo + 6 * plane;   // format 5 at the volume's edge: the replicated low-pass plane
  const bool edge = Pred && (lowpass.x < hx || lowpass.y < hy || lowpass.z < hz);
  const int64_t px = (octant & 1) * hx, py = ((octant >> 1) & 1) * hy, pz = ((octant >> 2) & 1) * hz;
  // The parent's octant at the replicated position (x, y, z): what the encoder predicted from.
  auto lowpass_source = [&](int64_t x, int64_t y, int64_t z) {
    return static_cast<W>(to_lift<T>(parent[apron_index(b, px + std::min(x, lowpass.x - 1), py + std::min(y, lowpass.y - 1),
                                                        pz + std::min(z, lowpass.z - 1))]));
  };
  for (int64_t i = 0; i < hz; ++i) {
    // Quadrant 0 of the low plane: the parent's octant, row by row.
    for (int64_t y = 0; y < hy; ++y) {
      const T* p = parent + apron_index(b, px, py + y, pz + i);
      W* l = lo + y * hx;
      for (int64_t x = 0; x < hx; ++x) l[x] = static_cast<W>(to_lift<T>(p[x]));
    }
    // Octants 1-3 (low plane) and 4-7 (high plane): z row i of each, in one piece.
    for (int o = 1; o < 8; ++o) {
      W* q = (o < 4 ? lo : hi) + (o & 3) * quad;
      unzigzag_planes<W, Wb>(d.data, d.n, (o - 1) * band + i * quad, quad, q);
    }
    if constexpr (Pred) {
      // The order makes every source true before it is read: 1, 2 from the low-pass, 3
      // from 2, 4 from the parent's planes i - 1 and i + 1, 5 and 6 from 4, 7 from 6.
      // The i16 narrow path's residuals fit 16 bits, their slopes may not: P is wider.
      using P = std::conditional_t<std::is_same_v<W, int16_t> && sizeof(T) == 2, int32_t, W>;
      const W* l0 = lo;
      if (edge) {
        for (int64_t y = 0; y < hy; ++y)
          for (int64_t x = 0; x < hx; ++x) lp[y * hx + x] = lowpass_source(x, y, i);
        l0 = lp;
      }
      unpredict_quadrant<P, W, 0>(l0, lo + quad, hx, hy);
      unpredict_quadrant<P, W, 1>(l0, lo + 2 * quad, hx, hy);
      unpredict_quadrant<P, W, 0>(lo + 2 * quad, lo + 3 * quad, hx, hy);
      if (hz >= 2) {
        const int64_t za_ = i == 0 ? 0 : i - 1, zb_ = i == hz - 1 ? i : i + 1;
        const bool two = zb_ - za_ == 2;
        for (int64_t y = 0; y < hy; ++y) {
          W* row = hi + y * hx;
          if (edge) {
            for (int64_t x = 0; x < hx; ++x) {
              const P diff = static_cast<P>(static_cast<P>(lowpass_source(x, y, zb_)) - static_cast<P>(lowpass_source(x, y, za_)));
              row[x] = static_cast<W>(row[x] - (static_cast<P>(two ? diff : 2 * diff) >> 2));
            }
            continue;
          }
          const T* pa = parent + apron_index(b, px, py + y, pz + za_);
          const T* pb = parent + apron_index(b, px, py + y, pz + zb_);
          const int shift = two ? 2 : 1;  // 2 * diff >> 2 == diff >> 1
          for (int64_t x = 0; x < hx; ++x) {
            const P diff = static_cast<P>(static_cast<P>(to_lift<T>(pb[x])) - static_cast<P>(to_lift<T>(pa[x])));
            row[x] = static_cast<W>(row[x] - static_cast<P>(diff >> shift));
          }
        }
      }
      unpredict_quadrant<P, W, 0>(hi, hi + quad, hx, hy);
      unpredict_quadrant<P, W, 1>(hi, hi + 2 * quad, hx, hy);
      unpredict_quadrant<P, W, 0>(hi + 2 * quad, hi + 3 * quad, hx, hy);
    }
    haar_inverse_step(lo, hi, plane, za, zb);  // z: planes 2i and 2i + 1
    for (int k = 0; k < 2; ++k) {
      const W* zp = k ? zb : za;
      const int64_t z = 2 * i + k;
      for (int xh = 0; xh < 2; ++xh)  // y: quadrant (xh, 0) low, (xh, 1) details
        haar_inverse_step(zp + xh * quad, zp + (2 + xh) * quad, quad, ya + xh * quad, yb + xh * quad);
      for (int64_t j = 0; j < hy; ++j) {  // x: rows 2j and 2j + 1
        inverse_x_to<T, W>(ya + j * hx, ya + quad + j * hx, hx, out + apron_index(b, 0, 2 * j, z));
        inverse_x_to<T, W>(yb + j * hx, yb + quad + j * hx, hx, out + apron_index(b, 0, 2 * j + 1, z));
      }
    }
  }
}

// On x86-64 also compiled for AVX2 (the kernel, inlined, is all 32-bit lanes: twice the
// width of the baseline's SSE2), picked at load time by the CPU it runs on. Not under
// ThreadSanitizer: the picking (an ifunc resolver) runs while the program is relocated,
// before the sanitizer's runtime, and its instrumented entry crashes there.
#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__) && !defined(__SANITIZE_THREAD__)
#define VOLTREE_DECODE_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define VOLTREE_DECODE_CLONES
#endif

template <typename T, bool Pred>
[[gnu::always_inline]] inline void inverse_details_width(const Dims3& b, int octant, const T* parent,
                                                         const SectionPlanes& d, bool narrow, const Dims3& lowpass,
                                                         T* out) {
  using W = LiftInt<T>;
  if constexpr (std::is_same_v<T, int16_t>) {
    if (narrow && d.width <= 2) {
      if (d.width == 1) return inverse_details<T, int16_t, 1, Pred>(b, octant, parent, d, lowpass, out);
      return inverse_details<T, int16_t, 2, Pred>(b, octant, parent, d, lowpass, out);
    }
  }
  // decode_section_planes has checked width <= sizeof(W).
  constexpr size_t kW = sizeof(W);
  switch (d.width) {
    case 1: return inverse_details<T, W, 1, Pred>(b, octant, parent, d, lowpass, out);
    case 2: return inverse_details<T, W, 2, Pred>(b, octant, parent, d, lowpass, out);
    case 3: if constexpr (kW >= 4) return inverse_details<T, W, 3, Pred>(b, octant, parent, d, lowpass, out); break;
    case 4: if constexpr (kW >= 4) return inverse_details<T, W, 4, Pred>(b, octant, parent, d, lowpass, out); break;
    case 5: if constexpr (kW == 8) return inverse_details<T, W, 5, Pred>(b, octant, parent, d, lowpass, out); break;
    case 6: if constexpr (kW == 8) return inverse_details<T, W, 6, Pred>(b, octant, parent, d, lowpass, out); break;
    case 7: if constexpr (kW == 8) return inverse_details<T, W, 7, Pred>(b, octant, parent, d, lowpass, out); break;
    case 8: if constexpr (kW == 8) return inverse_details<T, W, 8, Pred>(b, octant, parent, d, lowpass, out); break;
  }
}

template <typename T>
VOLTREE_DECODE_CLONES void inverse_details_any(const Dims3& b, int octant, const T* parent,
                                               const SectionPlanes& d, bool narrow, bool predicted,
                                               const Dims3& lowpass, T* out) {
  if (predicted) return inverse_details_width<T, true>(b, octant, parent, d, narrow, lowpass, out);
  return inverse_details_width<T, false>(b, octant, parent, d, narrow, lowpass, out);
}

// f64 details (LiftInt is 128 bits): the two sections (low and high parts, split_wide)
// joined into the whole lifted block with the parent's octant, and one inverse lifting.
// Simpler than inverse_details' plane by plane kernels, and f64 volumes are rare enough.
template <typename T>
Status decode_wide_details(const Dims3& b, int octant, std::string_view coef, size_t* pos,
                           const T* parent, T* out) {
  using W = LiftInt<T>;
  Scratch& s = scratch();
  const size_t nd = static_cast<size_t>(b.count() - b.count() / 8);
  s.vals.resize(nd);
  s.high.resize(nd);
  RETURN_IF_ERROR(decode_section<int64_t>(coef, pos, nd, s.vals.data()));
  RETURN_IF_ERROR(decode_section<int64_t>(coef, pos, nd, s.high.data()));
  // A detail of 64-bit integers is below 2^66 in magnitude (three differences): its high
  // part is in [-4, 3]. Anything else is damage, and would overflow the 128-bit lifting.
  int64_t bad = 0;
  for (int64_t h : s.high) bad += h < -4 || h > 3;
  if (bad) return Status::Corruption("f64 details: " + std::to_string(bad) + " high parts out of [-4, 3]");
  auto& w = work<W>(s);
  auto& t = tmp<W>(s);
  w.resize(static_cast<size_t>(b.count()));
  t.resize(static_cast<size_t>(b.count()));
  const int64_t hx = b.x / 2, hy = b.y / 2, hz = b.z / 2;
  const int64_t px = (octant & 1) * hx, py = ((octant >> 1) & 1) * hy, pz = ((octant >> 2) & 1) * hz;
  for (int64_t z = 0; z < hz; ++z)
    for (int64_t y = 0; y < hy; ++y) {
      const T* p = parent + apron_index(b, px, py + y, pz + z);
      W* dst = w.data() + (z * b.y + y) * b.x;
      for (int64_t x = 0; x < hx; ++x) dst[x] = to_lift<T>(p[x]);
    }
  size_t k = 0;
  for_each_detail(b, [&](int64_t i) {
    w[static_cast<size_t>(i)] = join_wide(s.vals[k], s.high[k]);
    ++k;
  });
  haar_inverse<W>(w.data(), b, t.data());
  for (int64_t z = 0; z < b.z; ++z)
    for (int64_t y = 0; y < b.y; ++y) {
      T* row = out + apron_index(b, 0, y, z);
      const W* src = w.data() + (z * b.y + y) * b.x;
      for (int64_t x = 0; x < b.x; ++x) row[x] = from_lift<T>(src[x]);
    }
  return Status::Ok();
}

template <typename T>
Status decode_typed(const Layout& layout, NodeId n, std::string_view coef, const T* parent,
                    bool narrow, T* out) {
  using W = LiftInt<T>;
  const Dims3 b = layout.block();
  const uint8_t format = coef.size() >= 6 ? static_cast<uint8_t>(coef[0]) : 0;
  if (format != kFormatPredicted && format != kFormat && format != kFormatSparse && format != kFormatWithApron)
    return Status::Corruption(n.ToString() + ": unknown coefficient format");
  if (format == kFormatPredicted && (sizeof(W) > 8 || static_cast<uint8_t>(coef[1]) == kRoot))
    return Status::Corruption(n.ToString() + ": predicted coefficients of a root or of f64 voxels");
  const bool root = static_cast<uint8_t>(coef[1]) == kRoot;
  if (root != (n.level() == 0)) return Status::Corruption(n.ToString() + ": wrong coefficient kind");
  if (!root && parent == nullptr) return Status::InvalidArgument(n.ToString() + ": parent needed");
  Scratch& s = scratch();
  size_t pos = 6;
  // Format 2's apron deltas: in W, or modulo 2^64 for f64 (wrapping_sub).
  using ApronW = std::conditional_t<(sizeof(W) > 8), int64_t, W>;
  auto& dv = vals<ApronW>(s);
  if (root) {
    s.vals.resize(b.count());
    RETURN_IF_ERROR(decode_section<int64_t>(coef, &pos, s.vals.size(), s.vals.data()));
    int64_t prev = 0;
    for (int64_t z = 0; z < b.z; ++z)
      for (int64_t y = 0; y < b.y; ++y) {
        T* row = out + apron_index(b, 0, y, z);
        const int64_t* src = s.vals.data() + (z * b.y + y) * b.x;
        for (int64_t x = 0; x < b.x; ++x) {
          prev = wrapping_add(prev, src[x]);
          row[x] = from_lift<T>(static_cast<W>(prev));
        }
      }
  } else if constexpr (sizeof(W) > 8) {
    RETURN_IF_ERROR(decode_wide_details<T>(b, Layout::octant(n), coef, &pos, parent, out).WithContext(n.ToString()));
  } else {
    SectionPlanes d;
    RETURN_IF_ERROR(decode_section_planes(coef, &pos, b.count() - b.count() / 8, sizeof(W), &d));
    inverse_details_any<T>(b, Layout::octant(n), parent, d, narrow, format == kFormatPredicted,
                           lowpass_extent(layout, n), out);
  }
  // Voxels past the level's edge are the clamped copies of the last valid ones (the lifting
  // of cells wholly outside the volume does not preserve them).
  const Dims3 vt = layout.valid_tile(n).size();
  // Row by row, in storage order: a row inside the valid y and z range gets its x tail,
  // any other row is a copy of the clamped row, which is already complete by then.
  if (!root && (vt.x < b.x || vt.y < b.y || vt.z < b.z)) {
    for (int64_t z = 0; z < b.z; ++z)
      for (int64_t y = 0; y < b.y; ++y) {
        T* row = out + apron_index(b, 0, y, z);
        if (y < vt.y && z < vt.z) {
          std::fill(row + vt.x, row + b.x, row[vt.x - 1]);
        } else {
          const T* src = out + apron_index(b, 0, std::min(y, vt.y - 1), std::min(z, vt.z - 1));
          std::copy(src, src + b.x, row);
        }
      }
  }
  if (format != kFormatWithApron) {
    if (pos != coef.size()) return Status::Corruption(n.ToString() + ": trailing coefficient bytes");
    return Status::Ok();
  }
  dv.resize(apron_count(b));
  RETURN_IF_ERROR(decode_section<ApronW>(coef, &pos, dv.size(), dv.data()));
  // Format 2's apron in for_each_apron's order: whole rows where y or z is outside the
  // block (from the clamped interior row), else the two x ends.
  const ApronW* r = dv.data();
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
                   double threshold, int zstd_level, bool store_apron, EncodedNode* out) {
  return dispatch_dtype(dtype, [&](auto tag) {
    using T = decltype(tag);
    return encode_typed<T>(layout, n, static_cast<const T*>(voxels), threshold, zstd_level, store_apron, out);
  });
}

Status decode_node(const Layout& layout, NodeId n, DataType dtype, std::string_view coef,
                   const void* parent_voxels, bool narrow, void* out) {
  return dispatch_dtype(dtype, [&](auto tag) {
    using T = decltype(tag);
    return decode_typed<T>(layout, n, coef, static_cast<const T*>(parent_voxels), narrow,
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
