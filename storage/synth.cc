// Procedural volumes (synth.h). The expensive part is multi-octave value noise over whole
// planes; it is evaluated octave by octave with the lattice interpolated separably:
// for one plane and octave of lattice spacing S, the lattice values are first
// interpolated in z (a 2-D slice of (X/S+2)(Y/S+2) values, computed lazily per lattice
// row), then in y per image row, then in x per voxel from precomputed index/weight tables.
// That costs about two hashes per voxel for the finest octave and a lerp per voxel for
// each coarser one, instead of eight hashes per voxel per octave.
#include "storage/synth.h"

#include "storage/output_path.h"

#include <fcntl.h>
#include <sys/statvfs.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <barrier>
#include <cerrno>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <thread>
#include <type_traits>
#include <vector>

#include "storage/interrupt_cleanup.h"
#include "storage/output_path.h"
#include "storage/voxel.h"

namespace voltree {
namespace {

uint64_t splitmix64(uint64_t& s) {
  uint64_t z = (s += 0x9e3779b97f4a7c15ull);
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
  return z ^ (z >> 31);
}

// Lattice value in [-1, 1) for integer point (i, j, k) of one octave.
inline float lattice(int64_t i, int64_t j, int64_t k, uint32_t seed) {
  uint32_t h = static_cast<uint32_t>(i) * 0x8da6b343u + static_cast<uint32_t>(j) * 0xd8163841u +
               static_cast<uint32_t>(k) * 0xcb1ab31fu + seed;
  h ^= h >> 16;
  h *= 0x85ebca6bu;
  h ^= h >> 13;
  h *= 0xc2b2ae35u;
  h ^= h >> 16;
  return static_cast<float>(h >> 8) * (2.0f / 16777216.0f) - 1.0f;
}

inline float fade(float t) { return t * t * (3.0f - 2.0f * t); }
inline float lerp(float a, float b, float t) { return a + (b - a) * t; }

int64_t pow2_floor(int64_t v) {
  int64_t p = 1;
  while (p * 2 <= v) p *= 2;
  return p;
}

// Per-axis interpolation tables of one octave: voxel v (centre v + 0.5) lies between
// lattice points base + idx[v] and base + idx[v] + 1 with weight w[v].
struct AxisTable {
  int64_t base = 0;
  int64_t count = 0;  // lattice points spanned, including the last +1
  std::vector<int32_t> idx;
  std::vector<float> w;
  std::vector<int32_t> runs;  // voxels where idx changes, then n: runs of one lattice cell

  void build(int64_t n, double inv_s, double offset) {
    idx.resize(static_cast<size_t>(n));
    w.resize(static_cast<size_t>(n));
    base = static_cast<int64_t>(std::floor(0.5 * inv_s + offset));
    int64_t last = base;
    for (int64_t v = 0; v < n; ++v) {
      double u = (static_cast<double>(v) + 0.5) * inv_s + offset;
      int64_t i = static_cast<int64_t>(std::floor(u));
      idx[static_cast<size_t>(v)] = static_cast<int32_t>(i - base);
      w[static_cast<size_t>(v)] = fade(static_cast<float>(u - static_cast<double>(i)));
      last = i;
    }
    count = last - base + 2;
    runs.clear();
    for (int64_t v = 0; v < n; ++v) {
      if (v == 0 || idx[static_cast<size_t>(v)] != idx[static_cast<size_t>(v - 1)]) runs.push_back(static_cast<int32_t>(v));
    }
    runs.push_back(static_cast<int32_t>(n));
  }
};

struct Octave {
  double inv_s;      // 1 / lattice spacing in voxels
  float amp;         // weight, already divided by the sum of weights
  double z_offset;   // lattice offset along z (lattice units)
  uint32_t seed;
  AxisTable x, y;
};

struct Scratch {
  std::vector<float> acc, slice, row, field;
  std::vector<uint8_t> slice_done, mask;
};

Scratch& thread_scratch() {
  thread_local Scratch s;
  return s;
}

// Normalised fBm of value noise: sum of octaves with amplitude (S / S_max)^H, divided by
// the sum of amplitudes, so values lie in [-1, 1] (standard deviation ~0.2-0.3).
class Fbm {
 public:
  Fbm() = default;
  // Octaves with spacing s_max, s_max/2, ..., s_min (powers of two). 2-D when !three_d.
  Fbm(const Dims3& dims, int64_t s_max, int64_t s_min, double hurst, bool three_d, uint64_t seed)
      : dims_(dims), three_d_(three_d) {
    double total = 0;
    for (int64_t s = s_max; s >= s_min; s /= 2) {
      Octave o;
      o.inv_s = 1.0 / static_cast<double>(s);
      o.amp = static_cast<float>(std::pow(static_cast<double>(s) / static_cast<double>(s_max), hurst));
      total += o.amp;
      // Random lattice offsets per octave keep lattice points of different octaves from
      // lining up (visible seams at the coarse lattice).
      double off[3];
      for (double& v : off) v = static_cast<double>(splitmix64(seed) >> 11) * 0x1.0p-53;
      o.seed = static_cast<uint32_t>(splitmix64(seed));
      o.z_offset = off[2];
      o.x.build(dims.x, o.inv_s, off[0]);
      o.y.build(dims.y, o.inv_s, off[1]);
      octaves_.push_back(std::move(o));
      if (s == 1) break;
    }
    for (auto& o : octaves_) o.amp = static_cast<float>(o.amp / total);
  }

  // out[y * X + x] = fbm at voxel (x, y, z) for rows y with mask[y] != 0 (all rows when
  // mask is null); other rows are left as they are.
  void plane(int64_t z, const uint8_t* mask, float* out, Scratch& sc) const {
    const int64_t X = dims_.x, Y = dims_.y;
    for (int64_t y = 0; y < Y; ++y) {
      if (!mask || mask[y]) std::fill(out + y * X, out + (y + 1) * X, 0.0f);
    }
    for (const Octave& o : octaves_) {
      int64_t kz = 0;
      float tz = 0;
      if (three_d_) {
        double u = (static_cast<double>(z) + 0.5) * o.inv_s + o.z_offset;
        kz = static_cast<int64_t>(std::floor(u));
        tz = fade(static_cast<float>(u - static_cast<double>(kz)));
      }
      const int64_t nxl = o.x.count, nyl = o.y.count;
      sc.slice.resize(static_cast<size_t>(nxl * nyl));
      sc.slice_done.assign(static_cast<size_t>(nyl), 0);
      sc.row.resize(static_cast<size_t>(nxl));
      auto slice_row = [&](int64_t j) -> const float* {
        float* r = sc.slice.data() + j * nxl;
        if (!sc.slice_done[static_cast<size_t>(j)]) {
          const int64_t gj = o.y.base + j;
          for (int64_t i = 0; i < nxl; ++i) {
            const int64_t gi = o.x.base + i;
            float a = lattice(gi, gj, kz, o.seed);
            r[i] = three_d_ ? lerp(a, lattice(gi, gj, kz + 1, o.seed), tz) : a;
          }
          sc.slice_done[static_cast<size_t>(j)] = 1;
        }
        return r;
      };
      const int32_t* ix = o.x.idx.data();
      const float* wx = o.x.w.data();
      for (int64_t y = 0; y < Y; ++y) {
        if (mask && !mask[y]) continue;
        const int64_t j = o.y.idx[static_cast<size_t>(y)];
        const float ty = o.y.w[static_cast<size_t>(y)];
        const float* r0 = slice_row(j);
        const float* r1 = slice_row(j + 1);
        float* row = sc.row.data();
        for (int64_t i = 0; i < nxl; ++i) row[i] = lerp(r0[i], r1[i], ty);
        float* dst = out + y * X;
        const float amp = o.amp;
        if (o.inv_s < 0.3) {
          // Spacing >= 4: runs of >= 3 voxels share one lattice cell; the inner loop is a
          // contiguous multiply-add the compiler vectorises.
          const int32_t* runs = o.x.runs.data();
          const size_t nruns = o.x.runs.size() - 1;
          for (size_t r = 0; r < nruns; ++r) {
            const int32_t xb = runs[r], xe = runs[r + 1];
            const int32_t i = ix[xb];
            const float a = amp * row[i], da = amp * (row[i + 1] - row[i]);
            for (int32_t x = xb; x < xe; ++x) dst[x] += a + da * wx[x];
          }
        } else {
          for (int64_t x = 0; x < X; ++x) {
            const int32_t i = ix[x];
            dst[x] += amp * lerp(row[i], row[i + 1], wx[x]);
          }
        }
      }
    }
  }

 private:
  Dims3 dims_;
  bool three_d_ = true;
  std::vector<Octave> octaves_;
};

// Standard deviation of the fBm over a sample of planes, to scale it to a known spread.
// Computed from the field itself (deterministic), on a small grid when the volume is big.
double fbm_sigma(const Fbm& f, const Dims3& dims, bool three_d) {
  Scratch sc;
  std::vector<float> plane(static_cast<size_t>(dims.x * dims.y));
  double sum = 0, sum2 = 0;
  int64_t n = 0;
  const int64_t nz = three_d ? std::min<int64_t>(dims.z, 4) : 1;
  for (int64_t k = 0; k < nz; ++k) {
    const int64_t z = three_d ? (dims.z * (2 * k + 1)) / (2 * nz) : 0;
    f.plane(z, nullptr, plane.data(), sc);
    for (float v : plane) {
      sum += v;
      sum2 += static_cast<double>(v) * v;
      ++n;
    }
  }
  double mean = sum / static_cast<double>(n);
  double var = sum2 / static_cast<double>(n) - mean * mean;
  return var > 1e-12 ? std::sqrt(var) : 1.0;
}

}  // namespace

// The per-kind field: fills one plane of f in [0,1].
struct SynthVolume::Impl {
  SynthOptions opt;

  // noise
  Fbm noise;
  float noise_gain = 1;

  // rm: interface height h(x, y) (voxels), per-row extent of h, turbulence fBm.
  std::vector<float> height;
  std::vector<float> row_hmin, row_hmax;
  Fbm turbulence;
  float turb_gain = 1;  // B / sigma_T: displacement in voxels per unit fBm
  float turb_norm = 1;  // 1 / sigma_T
  float band = 1;       // W: half-width of the mixing layer (voxels)
  static constexpr float kHeavy = 0.8f, kLight = 0.2f;

  // marschner-lobb: the (x, y) term, added to a per-plane z term.
  std::vector<float> ml_xy;

  void build() {
    const Dims3& d = opt.dims;
    uint64_t seed = opt.seed * 0x2545f4914f6cdd1dull + static_cast<uint64_t>(opt.kind) + 1;
    switch (opt.kind) {
      case SynthKind::kNoise: {
        const int64_t big = std::max({d.x, d.y, d.z});
        noise = Fbm(d, std::max<int64_t>(1, pow2_floor(big / 2)), 1, 0.7, true, seed);
        // About +-3.3 sigma fills [0, 1]; the rare tails clip.
        noise_gain = static_cast<float>(0.15 / fbm_sigma(noise, d, true));
        break;
      }
      case SynthKind::kRm: build_rm(seed); break;
      case SynthKind::kMarschnerLobb: {
        constexpr double kFm = 6, kAlpha = 0.25, kPi = 3.14159265358979323846;
        ml_xy.resize(static_cast<size_t>(d.x * d.y));
        for (int64_t y = 0; y < d.y; ++y) {
          const double yy = -1 + 2 * (static_cast<double>(y) + 0.5) / static_cast<double>(d.y);
          for (int64_t x = 0; x < d.x; ++x) {
            const double xx = -1 + 2 * (static_cast<double>(x) + 0.5) / static_cast<double>(d.x);
            const double r = std::sqrt(xx * xx + yy * yy);
            const double rho_r = std::cos(2 * kPi * kFm * std::cos(kPi * r / 2));
            ml_xy[static_cast<size_t>(y * d.x + x)] =
                static_cast<float>(kAlpha * (1 + rho_r) / (2 * (1 + kAlpha)));
          }
        }
        break;
      }
    }
  }

  void build_rm(uint64_t seed) {
    const Dims3& d = opt.dims;
    const int64_t n = std::min(d.x, d.y);
    const double Z = static_cast<double>(d.z);
    // Bubbles and spikes: 2-D fBm from an eighth of the cross-section (about eight
    // dominant fingers across, as in a multi-mode RM experiment) down to 2 voxels.
    Fbm h2(Dims3{d.x, d.y, 1}, std::max<int64_t>(1, pow2_floor(n / 8)), std::min<int64_t>(2, pow2_floor(n)),
           0.8, false, seed);
    const double sigma_h = fbm_sigma(h2, Dims3{d.x, d.y, 1}, false);
    height.resize(static_cast<size_t>(d.x * d.y));
    Scratch sc;
    h2.plane(0, nullptr, height.data(), sc);
    const double amp = 0.07 * Z;
    row_hmin.assign(static_cast<size_t>(d.y), 1e30f);
    row_hmax.assign(static_cast<size_t>(d.y), -1e30f);
    for (int64_t y = 0; y < d.y; ++y) {
      for (int64_t x = 0; x < d.x; ++x) {
        float& h = height[static_cast<size_t>(y * d.x + x)];
        // Normalised to unit spread, then sharpened at the extremes: spikes of heavy fluid
        // reach further than the broad bubbles of light fluid.
        double g = h / sigma_h;
        double shaped = g + (g < 0 ? 0.35 : 0.15) * g * std::fabs(g);
        // Saturate at 4 units so the layer (with its band) stays clear of the top and
        // bottom: 0.28 Z + 0.12 Z + 2 < 0.5 Z for Z > 20.
        shaped = 4 * std::tanh(shaped / 4);
        h = static_cast<float>(0.5 * Z + amp * shaped);
        row_hmin[static_cast<size_t>(y)] = std::min(row_hmin[static_cast<size_t>(y)], h);
        row_hmax[static_cast<size_t>(y)] = std::max(row_hmax[static_cast<size_t>(y)], h);
      }
    }
    // Fine turbulence: 3-D fBm from n/16 down to one voxel, rougher (Hurst 0.5).
    turbulence = Fbm(d, std::max<int64_t>(1, pow2_floor(n / 16)), 1, 0.5, true, seed ^ 0x9e3779b97f4a7c15ull);
    const double sigma_t = fbm_sigma(turbulence, d, true);
    const double b = std::max(1.0, 0.04 * Z);
    turb_gain = static_cast<float>(b / sigma_t);
    turb_norm = static_cast<float>(1 / sigma_t);
    band = static_cast<float>(3 * b + 2);
  }

  void plane_rm(int64_t z, float* f, Scratch& sc) const {
    const Dims3& d = opt.dims;
    const float zc = static_cast<float>(z) + 0.5f;
    sc.mask.assign(static_cast<size_t>(d.y), 0);
    bool any = false;
    for (int64_t y = 0; y < d.y; ++y) {
      if (zc > row_hmin[static_cast<size_t>(y)] - band && zc < row_hmax[static_cast<size_t>(y)] + band) {
        sc.mask[static_cast<size_t>(y)] = 1;
        any = true;
      }
    }
    sc.field.resize(static_cast<size_t>(d.x * d.y));
    if (any) turbulence.plane(z, sc.mask.data(), sc.field.data(), sc);
    const float inv_band = 1.0f / band;
    for (int64_t y = 0; y < d.y; ++y) {
      const float* h = height.data() + y * d.x;
      float* dst = f + y * d.x;
      if (!sc.mask[static_cast<size_t>(y)]) {
        for (int64_t x = 0; x < d.x; ++x) dst[x] = zc < h[x] ? kHeavy : kLight;
        continue;
      }
      const float* t = sc.field.data() + y * d.x;
      for (int64_t x = 0; x < d.x; ++x) {
        const float s = zc - h[x];
        if (std::fabs(s) >= band) {
          dst[x] = s < 0 ? kHeavy : kLight;
          continue;
        }
        // env: 1 in the middle of the layer, 0 at its edges (plateaus stay exact there).
        const float q = s * inv_band;
        const float env = (1 - q * q) * (1 - q * q);
        const float disp = s + turb_gain * env * t[x];
        const float delta = 0.75f + 6.0f * env;  // a diffuse, mixed zone mid-layer
        float c = std::clamp((disp + delta) / (2 * delta), 0.0f, 1.0f);
        c = c * c * (3 - 2 * c);
        // Molecularly mixed fluid in the middle of the layer: partial concentrations that
        // follow the turbulence, faded out towards the layer's edges.
        const float mixed = std::clamp(0.5f + 0.35f * t[x] * turb_norm, 0.0f, 1.0f);
        c += (mixed - c) * (0.6f * env * env);
        dst[x] = kHeavy + (kLight - kHeavy) * c;
      }
    }
  }

  void plane(int64_t z, float* f, Scratch& sc) const {
    const Dims3& d = opt.dims;
    const int64_t n = d.x * d.y;
    switch (opt.kind) {
      case SynthKind::kNoise:
        noise.plane(z, nullptr, f, sc);
        for (int64_t i = 0; i < n; ++i) f[i] = std::clamp(0.5f + noise_gain * f[i], 0.0f, 1.0f);
        break;
      case SynthKind::kRm: plane_rm(z, f, sc); break;
      case SynthKind::kMarschnerLobb: {
        constexpr double kAlpha = 0.25, kPi = 3.14159265358979323846;
        const double zz = -1 + 2 * (static_cast<double>(z) + 0.5) / static_cast<double>(d.z);
        const float zt = static_cast<float>((1 - std::sin(kPi * zz / 2)) / (2 * (1 + kAlpha)));
        for (int64_t i = 0; i < n; ++i) f[i] = std::clamp(zt + ml_xy[static_cast<size_t>(i)], 0.0f, 1.0f);
        break;
      }
    }
  }
};

namespace {

// f in [0, 1]: round half up by truncation of a non-negative value (lrint is a libm call
// per voxel and shows in profiles).
template <typename T>
void quantize(const float* f, int64_t n, T* out, float scale, int32_t bias) {
  for (int64_t i = 0; i < n; ++i) out[i] = static_cast<T>(static_cast<int32_t>(f[i] * scale + 0.5f) + bias);
}

}  // namespace

std::optional<SynthKind> parse_synth_kind(std::string_view s) {
  if (s == "rm") return SynthKind::kRm;
  if (s == "noise") return SynthKind::kNoise;
  if (s == "marschner-lobb" || s == "ml") return SynthKind::kMarschnerLobb;
  return std::nullopt;
}

const char* synth_kind_name(SynthKind k) {
  switch (k) {
    case SynthKind::kRm: return "rm";
    case SynthKind::kNoise: return "noise";
    case SynthKind::kMarschnerLobb: return "marschner-lobb";
  }
  return "?";
}

SynthVolume::SynthVolume(std::unique_ptr<Impl> impl) : impl_(std::move(impl)) {}
SynthVolume::~SynthVolume() = default;
const SynthOptions& SynthVolume::options() const { return impl_->opt; }

Result<std::unique_ptr<SynthVolume>> SynthVolume::Create(const SynthOptions& options) {
  const Dims3& d = options.dims;
  for (int a = 0; a < 3; ++a) {
    if (d[a] < 1 || d[a] > (int64_t{1} << 31)) {
      return Status::InvalidArgument("synth: dims " + d.ToString() + " must be between 1 and 2^31 per side");
    }
  }
  if (d.x * d.y > (int64_t{1} << 32)) {
    return Status::InvalidArgument("synth: a " + std::to_string(d.x) + "x" + std::to_string(d.y) +
                                   " plane is too large (over 2^32 voxels)");
  }
  auto impl = std::make_unique<Impl>();
  impl->opt = options;
  impl->build();
  return std::unique_ptr<SynthVolume>(new SynthVolume(std::move(impl)));
}

void SynthVolume::generate(int64_t z0, int64_t nz, void* out) const {
  const Dims3& d = impl_->opt.dims;
  const int64_t n = d.x * d.y;
  Scratch& sc = thread_scratch();
  sc.acc.resize(static_cast<size_t>(n));
  const size_t size = dtype_size(impl_->opt.dtype);
  for (int64_t k = 0; k < nz; ++k) {
    float* f = sc.acc.data();
    impl_->plane(z0 + k, f, sc);
    void* dst = static_cast<char*>(out) + static_cast<size_t>(k * n) * size;
    // The field's [0, 1] over the integer type's whole range; floats as they are.
    dispatch_dtype(impl_->opt.dtype, [&](auto tag) {
      using T = decltype(tag);
      T* o = static_cast<T*>(dst);
      constexpr double lo = static_cast<double>(std::numeric_limits<T>::lowest());
      constexpr double hi = static_cast<double>(std::numeric_limits<T>::max());
      if constexpr (std::is_floating_point_v<T>) {
        for (int64_t i = 0; i < n; ++i) o[i] = static_cast<T>(f[i]);
      } else if constexpr (sizeof(T) <= 2) {  // in float, as the first stores were made
        quantize(f, n, o, static_cast<float>(hi - lo), static_cast<int32_t>(lo));
      } else {  // 32 bits: in double (float has 24 bits)
        for (int64_t i = 0; i < n; ++i)
          o[i] = static_cast<T>(std::clamp(std::floor(static_cast<double>(f[i]) * (hi - lo) + 0.5) + lo, lo, hi));
      }
    });
  }
}

std::string synth_nhdr_path(const std::string& raw_path) {
  std::filesystem::path p(raw_path);
  if (p.has_extension()) return p.replace_extension(".nhdr").string();
  return raw_path + ".nhdr";
}

namespace {

Status write_all(int fd, const void* data, int64_t n, int64_t offset, const std::string& path) {
  const char* p = static_cast<const char*>(data);
  while (n > 0) {
    ssize_t w = ::pwrite(fd, p, static_cast<size_t>(std::min<int64_t>(n, int64_t{1} << 30)), offset);
    if (w < 0) {
      if (errno == EINTR) continue;
      if (errno == ENOSPC) return Status::ResourceExhausted(path + ": disk full");
      return Status::IoError(path + ": write failed: " + std::strerror(errno));
    }
    p += w;
    n -= w;
    offset += w;
  }
  return Status::Ok();
}

Status write_sidecar(const SynthOptions& o, const std::string& raw_path, const std::string& nhdr) {
  std::string text = "NRRD0004\n# voltree synth " + std::string(synth_kind_name(o.kind)) + " --dims " +
                     o.dims.ToString() + " --type " + dtype_name(o.dtype) + " --seed " +
                     std::to_string(o.seed) + "\ntype: " + dtype_nrrd_name(o.dtype) +
                     "\ndimension: 3\nsizes: " + std::to_string(o.dims.x) + " " + std::to_string(o.dims.y) +
                     " " + std::to_string(o.dims.z) + "\nspacings: 1 1 1\nendian: little\nencoding: raw\n" +
                     "data file: " + std::filesystem::path(raw_path).filename().string() + "\n";
  const std::string tmp = nhdr + ".partial";
  RETURN_IF_ERROR(remove_stale_partial_file(tmp));
  ASSIGN_OR_RETURN(int fd, create_exclusive(tmp));
  Status s = write_all(fd, text.data(), static_cast<int64_t>(text.size()), 0, tmp);
  ::close(fd);
  if (s.ok() && std::rename(tmp.c_str(), nhdr.c_str()) != 0) {
    s = Status::IoError(nhdr + ": rename failed: " + std::strerror(errno));
  }
  if (!s.ok()) ::unlink(tmp.c_str());
  return s;
}

}  // namespace

Result<SynthOutput> write_synth_volume(const SynthOptions& options, const std::string& raw_path,
                                       const SynthWriteOptions& write) {
  const auto start = std::chrono::steady_clock::now();
  const Dims3& d = options.dims;
  for (int a = 0; a < 3; ++a) {
    if (d[a] < 1 || d[a] > (int64_t{1} << 31)) {
      return Status::InvalidArgument("synth: dims " + d.ToString() + " must be between 1 and 2^31 per side");
    }
  }
  const int64_t plane_bytes = d.x * d.y * static_cast<int64_t>(dtype_size(options.dtype));
  const int64_t total = plane_bytes * d.z;

  SynthOutput out;
  out.raw_path = raw_path;
  out.nhdr_path = synth_nhdr_path(raw_path);
  out.bytes = total;
  if (out.nhdr_path == raw_path) {
    return Status::InvalidArgument(raw_path + ": the output must not be the .nhdr sidecar itself");
  }
  // Both outputs replace only regular files (never a directory, a store, /dev/null).
  RETURN_IF_ERROR(check_output_file(raw_path, "output"));
  RETURN_IF_ERROR(check_output_file(out.nhdr_path, "sidecar"));

  std::filesystem::path dir = std::filesystem::path(raw_path).parent_path();
  if (dir.empty()) dir = ".";
  // The scratch file first: where nothing can be written (a missing folder, /proc) that is
  // what is said, not "0.00 GiB free".
  const std::string partial = raw_path + ".partial";
  RETURN_IF_ERROR(remove_stale_partial_file(partial));
  auto created = create_exclusive(partial);
  if (!created.ok()) {
    const int err = errno;
    return Status::IoError("cannot create " + raw_path + ": " + std::strerror(err));
  }
  const int fd = *created;
  RemoveOnInterrupt interrupt_guard(partial);
  auto drop = [&](Status why) {
    ::close(fd);
    ::unlink(partial.c_str());
    return why;
  };
  struct statvfs fs;
  if (::statvfs(dir.c_str(), &fs) == 0) {
    const double avail = static_cast<double>(fs.f_bavail) * static_cast<double>(fs.f_frsize);
    if (avail < static_cast<double>(total) + (1 << 20)) {
      char msg[160];
      std::snprintf(msg, sizeof msg, ": needs %.2f GiB, only %.2f GiB free there",
                    static_cast<double>(total) / (1 << 30), avail / (1 << 30));
      return drop(Status::ResourceExhausted(raw_path + msg));
    }
  }

  // After the space check: building the generator can take a plane or two of memory.
  auto made = SynthVolume::Create(options);
  if (!made.ok()) return drop(made.status());
  auto vol = std::move(made).value();

  int threads = write.threads > 0 ? write.threads : static_cast<int>(std::thread::hardware_concurrency());
  threads = static_cast<int>(std::clamp<int64_t>(threads, 1, d.z));
  const int64_t per_thread = std::max<int64_t>(1, write.batch_bytes / std::max<int64_t>(1, plane_bytes));
  const int64_t batch = per_thread * threads;
  const int64_t batches = (d.z + batch - 1) / batch;
  std::vector<char> buf[2];
  for (auto& b : buf) b.resize(static_cast<size_t>(std::min(batch, d.z) * plane_bytes));

  // Workers generate batch b into buf[b % 2] while this thread writes batch b - 1 from the
  // other buffer. One barrier phase per batch: when it completes, batch b is generated
  // and batch b - 1 is written, so no buffer is ever written and filled at once.
  std::atomic<bool> stop{false};
  std::barrier sync(threads + 1);
  std::vector<std::thread> pool;
  for (int t = 0; t < threads; ++t) {
    pool.emplace_back([&, t] {
      for (int64_t b = 0; b < batches && !stop.load(); ++b) {
        const int64_t z0 = b * batch + t * per_thread;
        const int64_t z1 = std::min({z0 + per_thread, (b + 1) * batch, d.z});
        if (z0 < z1) vol->generate(z0, z1 - z0, buf[b % 2].data() + (z0 - b * batch) * plane_bytes);
        sync.arrive_and_wait();
      }
    });
  }
  Status st = Status::Ok();
  for (int64_t b = 0; b < batches; ++b) {
    sync.arrive_and_wait();  // batch b is complete
    const int64_t z0 = b * batch, nz = std::min(batch, d.z - z0);
    st = write_all(fd, buf[b % 2].data(), nz * plane_bytes, z0 * plane_bytes, partial);
    if (!st.ok()) {
      stop = true;
      sync.arrive_and_drop();
      break;
    }
    if (write.progress) write.progress(z0 + nz, d.z);
  }
  for (auto& th : pool) th.join();
  if (::close(fd) != 0 && st.ok()) st = Status::IoError(partial + ": close failed: " + std::strerror(errno));
  if (st.ok() && std::rename(partial.c_str(), raw_path.c_str()) != 0) {
    st = Status::IoError(raw_path + ": rename failed: " + std::strerror(errno));
  }
  if (!st.ok()) {
    ::unlink(partial.c_str());
    return st;
  }
  RETURN_IF_ERROR(write_sidecar(options, raw_path, out.nhdr_path));
  out.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return out;
}

}  // namespace voltree
