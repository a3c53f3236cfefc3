#include "render/visibility.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <array>
#include <cstring>
#include <numbers>
#include <limits>
#include <string>

#include "storage/voxel.h"

namespace voltree::render {
namespace {

using Clock = std::chrono::steady_clock;
double seconds_since(Clock::time_point t0) {
  return std::chrono::duration<double>(Clock::now() - t0).count();
}

double value_at(const BlockView& v, int64_t i) {
  return dispatch_dtype(v.dtype, [&](auto tag) {
    return static_cast<double>(static_cast<const decltype(tag)*>(v.voxels)[i]);
  });
}

double dot(const Vec3& a, const Vec3& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
Vec3 sub(const Vec3& a, const Vec3& b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }

// The ray through the centre of the estimate's pixel (x, y), a factor × factor tile of the
// view's pixels, as the slab shader computes it.
Vec3 pixel_direction(const Camera& camera, int factor, int x, int y) {
  const double nx = (x + 0.5) * factor / camera.width() * 2 - 1;
  const double ny = 1 - (y + 0.5) * factor / camera.height() * 2;
  const Mat4& inv = camera.inverse_view_projection();
  const auto n = inv * std::array<double, 4>{nx, ny, -1, 1};
  const auto f = inv * std::array<double, 4>{nx, ny, 1, 1};
  Vec3 d{f[0] / f[3] - n[0] / n[3], f[1] / f[3] - n[1] / n[3], f[2] / f[3] - n[2] / n[3]};
  const double len = std::sqrt(dot(d, d));
  return {d.x / len, d.y / len, d.z / len};
}

// GL's trilinear filtering with clamp-to-edge, texture coordinate t in [0, 1]^3.
float sample_trilinear(const OpacityVolume& v, double tx, double ty, double tz) {
  const int64_t n[3] = {v.dims.x, v.dims.y, v.dims.z};
  const double t[3] = {tx, ty, tz};
  int64_t i0[3], i1[3];
  double f[3];
  for (int a = 0; a < 3; ++a) {
    const double u = t[a] * n[a] - 0.5;
    const double fl = std::floor(u);
    f[a] = u - fl;
    i0[a] = std::clamp<int64_t>(static_cast<int64_t>(fl), 0, n[a] - 1);
    i1[a] = std::clamp<int64_t>(static_cast<int64_t>(fl) + 1, 0, n[a] - 1);
  }
  auto at = [&](int64_t x, int64_t y, int64_t z) {
    return static_cast<double>(v.kappa[(z * n[1] + y) * n[0] + x]);
  };
  double r = 0;
  for (int k = 0; k < 8; ++k) {
    const double w = ((k & 1) ? f[0] : 1 - f[0]) * ((k & 2) ? f[1] : 1 - f[1]) * ((k & 4) ? f[2] : 1 - f[2]);
    if (w == 0) continue;
    r += w * at((k & 1) ? i1[0] : i0[0], (k & 2) ? i1[1] : i0[1], (k & 4) ? i1[2] : i0[2]);
  }
  return static_cast<float>(r);
}

// The per-box estimates with front_fraction < 1 and `out` of one ν per box: the values the
// blocks behind the front part keep (empty otherwise).
std::vector<float> kept_values(const VisibilityOptions& options, size_t boxes, const std::vector<float>& out) {
  return options.front_fraction < 1 && out.size() == boxes ? out : std::vector<float>{};
}
void restore_behind(const VisibilityPlan& p, const std::vector<float>& kept, std::vector<float>* out) {
  if (kept.empty()) return;
  for (size_t i = 0; i < kept.size(); ++i) {
    if (p.behind[i]) (*out)[i] = kept[i];
  }
}

}  // namespace

const char* sat_method_name(SatMethod m) {
  return m == SatMethod::kDoubling ? "doubling" : "row-scan";
}

int default_visibility_level(const Layout& layout, int64_t max_voxels) {
  int level = 0;
  for (int l = 0; l < layout.levels(); ++l) {
    if (layout.level_dims(l).count() <= max_voxels) level = l;
  }
  return level;
}

Result<OpacityVolume> make_opacity_volume(const Layout& layout, const Vec3& spacing, int level,
                                          const std::vector<BlockView>& views,
                                          const TransferFunction& tf) {
  return make_opacity_volume(layout, spacing, level, views, TfTables::Build(tf));
}

Result<OpacityVolume> make_opacity_volume(const Layout& layout, const Vec3& spacing, int level,
                                          const std::vector<BlockView>& views,
                                          const TfTables& tables, bool missing_transparent) {
  if (level < 0 || level >= layout.levels()) return Status::InvalidArgument("visibility: no such level");
  OpacityVolume v;
  v.level = level;
  v.dims = layout.level_dims(level);
  const double s = static_cast<double>(layout.scale(level));
  v.voxel_size = {spacing.x * s, spacing.y * s, spacing.z * s};
  v.extent = {layout.dims().x * spacing.x, layout.dims().y * spacing.y, layout.dims().z * spacing.z};
  v.kappa.assign(v.dims.count(), -1.0f);

  // κ per entry of the shared table, interpolated at the entry coordinate of the value
  // (TfTables::coordinate: the renderer's mapping).
  const int kEntries = tables.entries();
  const std::vector<Rgba>& table = tables.table();
  const double min_spacing = std::min({spacing.x, spacing.y, spacing.z});
  std::vector<float> kappa(kEntries);
  for (int i = 0; i < kEntries; ++i) {
    const double a = std::clamp(static_cast<double>(table[i].a), 0.0, 0.999999);
    kappa[i] = static_cast<float>(-std::log1p(-a) / min_spacing);
  }

  const Dims3 ad = layout.apron_dims();
  for (const BlockView& view : views) {
    if (view.level != level || view.dims != ad) {
      return Status::InvalidArgument("visibility: a view of another level or shape");
    }
    const Box3 tile = layout.valid_tile(view.id);
    const Box3 full = layout.tile(view.id);
    for (int64_t z = tile.lo.z; z < tile.hi.z; ++z) {
      for (int64_t y = tile.lo.y; y < tile.hi.y; ++y) {
        for (int64_t x = tile.lo.x; x < tile.hi.x; ++x) {
          const int64_t k = ((z - full.lo.z + 1) * ad.y + (y - full.lo.y + 1)) * ad.x + (x - full.lo.x + 1);
          const double u = tables.coordinate(value_at(view, k));
          const int i0 = static_cast<int>(u);
          const int i1 = std::min(i0 + 1, kEntries - 1);
          const double f = u - i0;
          v.kappa[(z * v.dims.y + y) * v.dims.x + x] =
              static_cast<float>((1 - f) * kappa[i0] + f * kappa[i1]);
        }
      }
    }
  }
  for (float& k : v.kappa) {
    if (k >= 0) continue;
    if (!missing_transparent) return Status::InvalidArgument("visibility: the views do not cover the level");
    k = 0;
  }
  return v;
}

namespace {

// The nearest and farthest view depth of a box's corners.
void box_depths(const Camera& camera, const Vec3& lo, const Vec3& hi, double* zmin, double* zmax) {
  const Vec3& eye = camera.eye();
  const Vec3& fwd = camera.forward();
  *zmin = std::numeric_limits<double>::infinity();
  *zmax = -*zmin;
  for (int k = 0; k < 8; ++k) {
    const Vec3 q{(k & 1) ? hi.x : lo.x, (k & 2) ? hi.y : lo.y, (k & 4) ? hi.z : lo.z};
    const double z = dot(sub(q, eye), fwd);
    *zmin = std::min(*zmin, z);
    *zmax = std::max(*zmax, z);
  }
}

}  // namespace

VisibilityPlan make_visibility_plan(const Camera& camera, const OpacityVolume& volume,
                                    const VisibilityOptions& options) {
  VisibilityPlan p;
  const int longer = std::max(camera.width(), camera.height());
  p.factor = options.max_resolution > 0 && longer > options.max_resolution
                 ? (longer + options.max_resolution - 1) / options.max_resolution
                 : 1;
  p.width = (camera.width() + p.factor - 1) / p.factor;
  p.height = (camera.height() + p.factor - 1) / p.factor;
  p.slices_per_group = std::max(1, options.slices_per_group);
  double zmin, zmax;
  box_depths(camera, {0, 0, 0}, volume.extent, &zmin, &zmax);
  zmin = std::max(zmin, camera.near_plane());
  const double voxel = std::min({volume.voxel_size.x, volume.voxel_size.y, volume.voxel_size.z});
  p.dz = std::max(1e-9, options.slice_spacing * voxel);
  p.z0 = zmin;
  p.total_slices = std::max(1, static_cast<int>(std::ceil((zmax - zmin) / p.dz)));
  const double front = std::clamp(options.front_fraction, 1e-6, 1.0);
  p.slices = std::clamp(static_cast<int>(std::ceil(p.total_slices * front)), 1, p.total_slices);
  p.groups = (p.slices + p.slices_per_group - 1) / p.slices_per_group;
  const uint64_t pixels = static_cast<uint64_t>(p.width) * static_cast<uint64_t>(p.height);
  p.sat_scale = static_cast<uint32_t>(std::clamp<uint64_t>(UINT32_MAX / std::max<uint64_t>(pixels, 1), 1, 4096));
  return p;
}

VisibilityPlacement place_box(const VisibilityPlan& p, const Camera& camera, const Vec3& lo, const Vec3& hi) {
  VisibilityPlacement out;
  Camera::Rect r = camera.screen_rect(lo, hi);
  if (p.factor > 1 && !r.empty()) {
    r = {r.x0 / p.factor, r.y0 / p.factor, (r.x1 + p.factor - 1) / p.factor, (r.y1 + p.factor - 1) / p.factor};
  }
  out.rect = r;
  double bmin, bmax;
  box_depths(camera, lo, hi, &bmin, &bmax);
  const double g = std::floor((bmin - p.z0) / (p.dz * p.slices_per_group));
  out.group = g < 0 ? 0 : (g >= p.groups ? p.groups : static_cast<int>(g));
  out.behind = out.group == p.groups && p.slices < p.total_slices;
  return out;
}

float nu_of_rect_sum(uint32_t sum, const Camera::Rect& r, uint32_t sat_scale) {
  const float area = static_cast<float>(r.x1 - r.x0) * static_cast<float>(r.y1 - r.y0);
  return 1.0f - static_cast<float>(sum) / (area * static_cast<float>(sat_scale));
}

VisibilityPlan make_visibility_plan(const Camera& camera, const OpacityVolume& volume,
                                    const std::vector<VisibilityBox>& boxes,
                                    const VisibilityOptions& options) {
  VisibilityPlan p = make_visibility_plan(camera, volume, options);
  const size_t n = boxes.size();
  p.rect.resize(n);
  p.behind.assign(n, 0);
  std::vector<int32_t> group(n);
  std::vector<int32_t> count(p.groups + 2, 0);
  for (size_t i = 0; i < n; ++i) {
    const VisibilityPlacement at = place_box(p, camera, boxes[i].lo, boxes[i].hi);
    p.rect[i] = at.rect;
    p.behind[i] = at.behind ? 1 : 0;
    group[i] = at.group;
    ++count[at.group + 1];
  }
  p.group_begin.assign(p.groups + 2, 0);
  for (int g = 0; g <= p.groups; ++g) p.group_begin[g + 1] = p.group_begin[g] + count[g + 1];
  std::vector<int32_t> fill(p.group_begin.begin(), p.group_begin.end() - 1);
  p.order.resize(n);
  for (size_t i = 0; i < n; ++i) p.order[fill[group[i]]++] = static_cast<int32_t>(i);
  return p;
}

// ---- VisibilityField ----

void VisibilityField::clear() {
  valid_ = false;
  tables_.clear();
  tables_.shrink_to_fit();
  previous_.reset();
}

void VisibilityField::begin(const Camera& camera, const VisibilityPlan& plan, bool keep_previous) {
  if (keep_previous && valid_) {
    auto previous = std::make_unique<VisibilityField>();
    previous->valid_ = true;
    previous->camera_ = camera_;
    previous->plan_ = plan_;
    previous->tables_ = std::move(tables_);
    previous_ = std::move(previous);  // the one before it goes
  } else {
    previous_.reset();
  }
  camera_ = camera;
  plan_ = plan;
  tables_.assign(static_cast<size_t>(plan.groups) * plan.width * plan.height, 0u);
  valid_ = true;
}

float VisibilityField::own_nu(const Vec3& lo, const Vec3& hi, bool* behind) const {
  const VisibilityPlacement at = place_box(plan_, camera_, lo, hi);
  *behind = at.behind;
  // Before the first group nothing is composited yet; an empty rectangle sees nothing.
  if (at.group == 0 || at.rect.empty()) return 1.0f;
  const Camera::Rect& r = at.rect;
  return nu_of_rect_sum(sat_rect_sum(table(at.group), plan_.width, r.x0, r.y0, r.x1, r.y1), r, plan_.sat_scale);
}

float VisibilityField::nu(const Vec3& lo, const Vec3& hi) const {
  bool behind = false;
  const float own = own_nu(lo, hi, &behind);
  if (!behind || previous_ == nullptr) return own;
  bool ignored = false;
  return previous_->own_nu(lo, hi, &ignored);
}

int64_t VisibilityField::memory_bytes() const {
  int64_t bytes = static_cast<int64_t>(tables_.capacity() * sizeof(uint32_t));
  if (previous_) bytes += previous_->memory_bytes();
  return bytes;
}

void summed_area_table(const uint32_t* in, int w, int h, uint32_t* out) {
  for (int y = 0; y < h; ++y) {
    uint32_t row = 0;
    for (int x = 0; x < w; ++x) {
      row += in[static_cast<size_t>(y) * w + x];
      out[static_cast<size_t>(y) * w + x] = row + (y > 0 ? out[static_cast<size_t>(y - 1) * w + x] : 0u);
    }
  }
}

uint32_t sat_rect_sum(const uint32_t* sat, int w, int x0, int y0, int x1, int y1) {
  auto at = [&](int x, int y) -> uint32_t {
    return (x < 0 || y < 0) ? 0u : sat[static_cast<size_t>(y) * w + x];
  };
  return at(x1 - 1, y1 - 1) - at(x0 - 1, y1 - 1) - at(x1 - 1, y0 - 1) + at(x0 - 1, y0 - 1);
}

void CpuVisibility::composite(const Camera& camera, const OpacityVolume& volume, const VisibilityPlan& p,
                              const std::function<bool(int)>& wants,
                              const std::function<void(int, const uint32_t*)>& use, VisibilityTimings* t) {
  const int w = p.width, h = p.height;
  const size_t pixels = static_cast<size_t>(w) * h;
  alpha_.assign(pixels, 0.0f);
  quantised_.resize(pixels);
  sat_.resize(pixels);
  std::vector<Vec3> dir(pixels);
  for (int y = 0; y < h; ++y) {
    for (int x = 0; x < w; ++x) dir[static_cast<size_t>(y) * w + x] = pixel_direction(camera, p.factor, x, y);
  }
  const Vec3& eye = camera.eye();
  const Vec3& fwd = camera.forward();
  const Vec3 tex{1.0 / (volume.voxel_size.x * volume.dims.x), 1.0 / (volume.voxel_size.y * volume.dims.y),
                 1.0 / (volume.voxel_size.z * volume.dims.z)};
  const Vec3& ext = volume.extent;
  for (int g = 0; g <= p.groups; ++g) {
    if (g > 0 && wants(g)) {
      auto ts = Clock::now();
      for (size_t i = 0; i < pixels; ++i) {
        quantised_[i] = static_cast<uint32_t>(alpha_[i] * static_cast<float>(p.sat_scale) + 0.5f);
      }
      summed_area_table(quantised_.data(), w, h, sat_.data());
      t->sat_seconds += seconds_since(ts);
      ts = Clock::now();
      use(g, sat_.data());
      t->blocks_seconds += seconds_since(ts);
    }
    if (g == p.groups) break;
    const auto ts = Clock::now();
    const int first = g * p.slices_per_group;
    const int last = std::min(p.slices, first + p.slices_per_group);
    for (size_t i = 0; i < pixels; ++i) {
      const Vec3& d = dir[i];
      const double cosine = dot(d, fwd);
      const double step = p.dz / cosine;
      float a = alpha_[i];
      if (a >= 0.999f) continue;  // as the slab shader: opaque, and only inside the volume
      double s0 = -std::numeric_limits<double>::infinity(), s1 = -s0;
      for (int ax = 0; ax < 3; ++ax) {
        const double inv = 1.0 / d[ax];
        const double ta = (0 - eye[ax]) * inv, tb = (ext[ax] - eye[ax]) * inv;
        s0 = std::max(s0, std::min(ta, tb));
        s1 = std::min(s1, std::max(ta, tb));
      }
      if (s1 < s0) continue;
      const int k0 = std::max(first, static_cast<int>(std::floor((s0 * cosine - p.z0) / p.dz - 0.5)) - 1);
      const int k1 = std::min(last, static_cast<int>(std::ceil((s1 * cosine - p.z0) / p.dz - 0.5)) + 2);
      for (int k = k0; k < k1 && a < 0.999f; ++k) {
        const double z = p.z0 + (k + 0.5) * p.dz;
        const double s = z / cosine;
        const Vec3 q{eye.x + d.x * s, eye.y + d.y * s, eye.z + d.z * s};
        if (q.x < 0 || q.y < 0 || q.z < 0 || q.x > ext.x || q.y > ext.y || q.z > ext.z) continue;
        const float kappa = sample_trilinear(volume, q.x * tex.x, q.y * tex.y, q.z * tex.z);
        a += (1.0f - a) * (1.0f - std::exp(-kappa * static_cast<float>(step)));
      }
      alpha_[i] = a;
    }
    t->slab_seconds += seconds_since(ts);
  }
}

void CpuVisibility::estimate(const Camera& camera, const OpacityVolume& volume,
                             const std::vector<VisibilityBox>& boxes, const VisibilityOptions& options,
                             std::vector<float>* out, VisibilityTimings* timings) {
  const auto t0 = Clock::now();
  VisibilityTimings t;
  const VisibilityPlan p = make_visibility_plan(camera, volume, boxes, options);
  const std::vector<float> previous = kept_values(options, boxes.size(), *out);
  out->assign(boxes.size(), 1.0f);
  composite(
      camera, volume, p, [&](int g) { return p.group_begin[g + 1] > p.group_begin[g]; },
      [&](int g, const uint32_t* sat) {
        for (int32_t k = p.group_begin[g]; k < p.group_begin[g + 1]; ++k) {
          const int32_t b = p.order[k];
          const Camera::Rect& r = p.rect[b];
          if (r.empty()) continue;
          (*out)[b] = nu_of_rect_sum(sat_rect_sum(sat, p.width, r.x0, r.y0, r.x1, r.y1), r, p.sat_scale);
        }
      },
      &t);
  restore_behind(p, previous, out);
  t.seconds = seconds_since(t0);
  if (timings) *timings = t;
}

void CpuVisibility::estimate(const Camera& camera, const OpacityVolume& volume, const VisibilityOptions& options,
                             VisibilityField* field, VisibilityTimings* timings) {
  const auto t0 = Clock::now();
  VisibilityTimings t;
  const VisibilityPlan p = make_visibility_plan(camera, volume, options);
  field->begin(camera, p, options.front_fraction < 1);
  const size_t pixels = static_cast<size_t>(p.width) * p.height;
  composite(
      camera, volume, p, [](int) { return true; },
      [&](int g, const uint32_t* sat) {
        std::copy(sat, sat + pixels, field->tables_.begin() + static_cast<std::ptrdiff_t>((g - 1) * pixels));
      },
      &t);
  t.seconds = seconds_since(t0);
  if (timings) *timings = t;
}

// ---- GPU ----

Result<std::unique_ptr<GpuVisibility>> GpuVisibility::Create(GlContext& context) {
  (void)context;
  std::unique_ptr<GpuVisibility> v(new GpuVisibility());
  auto build = [](const char* name, Program* out) -> Status {
    ASSIGN_OR_RETURN(*out, Program::Build({{GL_COMPUTE_SHADER, name}}));
    return Status::Ok();
  };
  RETURN_IF_ERROR(build("visibility_slab.comp.glsl", &v->slab_));
  RETURN_IF_ERROR(build("visibility_blocks.comp.glsl", &v->blocks_));
  RETURN_IF_ERROR(build("sat_quantise.comp.glsl", &v->quantise_));
  RETURN_IF_ERROR(build("sat_doubling.comp.glsl", &v->doubling_));
  RETURN_IF_ERROR(build("sat_rows.comp.glsl", &v->rows_));
  RETURN_IF_ERROR(build("sat_columns.comp.glsl", &v->columns_));
  v->sat_a_ = make_buffer();
  v->sat_b_ = make_buffer();
  v->rects_ = make_buffer();
  v->nu_ = make_buffer();
  v->tables_ = make_buffer();
  RETURN_IF_ERROR(check_gl("visibility: create"));
  return v;
}

GpuVisibility::~GpuVisibility() = default;

Status GpuVisibility::set_volume(const OpacityVolume& volume) {
  volume_ = make_texture(GL_TEXTURE_3D);
  glTextureStorage3D(volume_.get(), 1, GL_R32F, static_cast<GLsizei>(volume.dims.x),
                     static_cast<GLsizei>(volume.dims.y), static_cast<GLsizei>(volume.dims.z));
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1);
  glTextureSubImage3D(volume_.get(), 0, 0, 0, 0, static_cast<GLsizei>(volume.dims.x),
                      static_cast<GLsizei>(volume.dims.y), static_cast<GLsizei>(volume.dims.z), GL_RED,
                      GL_FLOAT, volume.kappa.data());
  glTextureParameteri(volume_.get(), GL_TEXTURE_MIN_FILTER, GL_LINEAR);
  glTextureParameteri(volume_.get(), GL_TEXTURE_MAG_FILTER, GL_LINEAR);
  for (GLenum e : {GL_TEXTURE_WRAP_S, GL_TEXTURE_WRAP_T, GL_TEXTURE_WRAP_R}) {
    glTextureParameteri(volume_.get(), e, GL_CLAMP_TO_EDGE);
  }
  volume_dims_ = volume.dims;
  return check_gl("visibility: upload the opacity volume");
}

Status GpuVisibility::ensure_size(int w, int h) {
  if (w == width_ && h == height_ && alpha_) return Status::Ok();
  alpha_ = make_texture(GL_TEXTURE_2D);
  glTextureStorage2D(alpha_.get(), 1, GL_R32F, w, h);
  const GLsizeiptr bytes = static_cast<GLsizeiptr>(w) * h * 4;
  glNamedBufferData(sat_a_.get(), bytes, nullptr, GL_DYNAMIC_COPY);
  glNamedBufferData(sat_b_.get(), bytes, nullptr, GL_DYNAMIC_COPY);
  width_ = w;
  height_ = h;
  return check_gl("visibility: targets");
}

// Builds the table into sat_a_ or sat_b_ (*result). Input: the alpha image (from_alpha)
// or the values already in sat_a_.
Status GpuVisibility::build_sat(int w, int h, SatMethod method, bool from_alpha, uint32_t scale,
                                GLuint* result) {
  const GLuint gx = (static_cast<GLuint>(w) + 7) / 8, gy = (static_cast<GLuint>(h) + 7) / 8;
  glBindImageTexture(0, alpha_.get(), 0, GL_FALSE, 0, GL_READ_ONLY, GL_R32F);
  if (method == SatMethod::kRowScan) {
    // Rows: sat_a_ (input values) -> sat_b_; columns in place on sat_b_.
    glUseProgram(rows_.id());
    glUniform2i(rows_.uniform("u_size"), w, h);
    glUniform1i(rows_.uniform("u_from_alpha"), from_alpha ? 1 : 0);
    glUniform1f(rows_.uniform("u_scale"), static_cast<float>(scale));
    glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, sat_a_.get());
    glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, sat_b_.get());
    glDispatchCompute((static_cast<GLuint>(h) + 63) / 64, 1, 1);
    glMemoryBarrier(GL_SHADER_STORAGE_BARRIER_BIT);
    glUseProgram(columns_.id());
    glUniform2i(columns_.uniform("u_size"), w, h);
    glDispatchCompute((static_cast<GLuint>(w) + 63) / 64, 1, 1);
    glMemoryBarrier(GL_SHADER_STORAGE_BARRIER_BIT);
    *result = sat_b_.get();
    return check_gl("visibility: SAT (row scan)");
  }
  // Doubling: quantise into sat_b_, then ping-pong.
  glUseProgram(quantise_.id());
  glUniform2i(quantise_.uniform("u_size"), w, h);
  glUniform1i(quantise_.uniform("u_from_alpha"), from_alpha ? 1 : 0);
  glUniform1f(quantise_.uniform("u_scale"), static_cast<float>(scale));
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, sat_a_.get());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, sat_b_.get());
  glDispatchCompute(gx, gy, 1);
  glMemoryBarrier(GL_SHADER_STORAGE_BARRIER_BIT);
  GLuint src = sat_b_.get(), dst = sat_a_.get();
  glUseProgram(doubling_.id());
  glUniform2i(doubling_.uniform("u_size"), w, h);
  for (int axis = 0; axis < 2; ++axis) {
    const int n = axis == 0 ? w : h;
    for (int off = 1; off < n; off *= 2) {
      glUniform2i(doubling_.uniform("u_offset"), axis == 0 ? off : 0, axis == 0 ? 0 : off);
      glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, src);
      glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, dst);
      glDispatchCompute(gx, gy, 1);
      glMemoryBarrier(GL_SHADER_STORAGE_BARRIER_BIT);
      std::swap(src, dst);
    }
  }
  *result = src;
  return check_gl("visibility: SAT (doubling)");
}

Result<std::vector<uint32_t>> GpuVisibility::sat_of(const std::vector<uint32_t>& values, int w, int h,
                                                     SatMethod method) {
  if (w < 1 || h < 1 || values.size() != static_cast<size_t>(w) * h) {
    return Status::InvalidArgument("sat_of: values must be w * h");
  }
  RETURN_IF_ERROR(ensure_size(w, h));
  glNamedBufferSubData(sat_a_.get(), 0, static_cast<GLsizeiptr>(values.size() * 4), values.data());
  GLuint table = 0;
  RETURN_IF_ERROR(build_sat(w, h, method, false, 1, &table));
  std::vector<uint32_t> out(values.size());
  glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
  glGetNamedBufferSubData(table, 0, static_cast<GLsizeiptr>(out.size() * 4), out.data());
  RETURN_IF_ERROR(check_gl("sat_of: read back"));
  return out;
}

Result<std::vector<float>> GpuVisibility::read_accumulated() const {
  std::vector<float> out(static_cast<size_t>(width_) * height_);
  glMemoryBarrier(GL_TEXTURE_UPDATE_BARRIER_BIT);
  glGetTextureImage(alpha_.get(), 0, GL_RED, GL_FLOAT, static_cast<GLsizei>(out.size() * 4), out.data());
  RETURN_IF_ERROR(check_gl("visibility: read the accumulated opacity"));
  return out;
}

Status GpuVisibility::composite(const Camera& camera, const OpacityVolume& volume, const VisibilityPlan& p,
                                const VisibilityOptions& options, const std::function<bool(int)>& wants,
                                const std::function<Status(int, GLuint)>& use, VisibilityTimings* t) {
  if (!volume_ || !(volume_dims_ == volume.dims)) RETURN_IF_ERROR(set_volume(volume));
  const int w = p.width, h = p.height;
  RETURN_IF_ERROR(ensure_size(w, h));
  const float zero = 0.0f;
  glClearTexImage(alpha_.get(), 0, GL_RED, GL_FLOAT, &zero);

  const Vec3 tex{1.0 / (volume.voxel_size.x * volume.dims.x), 1.0 / (volume.voxel_size.y * volume.dims.y),
                 1.0 / (volume.voxel_size.z * volume.dims.z)};
  const std::array<float, 16> inv = camera.inverse_view_projection().to_float();
  const bool timed = t != nullptr;
  for (int g = 0; g <= p.groups; ++g) {
    if (g > 0 && wants(g)) {
      auto ts = Clock::now();
      GLuint table = 0;
      RETURN_IF_ERROR(build_sat(w, h, options.sat, true, p.sat_scale, &table));
      if (timed) {
        glFinish();
        t->sat_seconds += seconds_since(ts);
        ts = Clock::now();
      }
      RETURN_IF_ERROR(use(g, table));
      if (timed) {
        glFinish();
        t->blocks_seconds += seconds_since(ts);
      }
    }
    if (g == p.groups) break;
    const auto ts = Clock::now();
    glUseProgram(slab_.id());
    glBindImageTexture(0, alpha_.get(), 0, GL_FALSE, 0, GL_READ_WRITE, GL_R32F);
    glBindTextureUnit(0, volume_.get());
    glUniform1i(slab_.uniform("u_kappa"), 0);
    glUniformMatrix4fv(slab_.uniform("u_inv_view_proj"), 1, GL_FALSE, inv.data());
    glUniform3f(slab_.uniform("u_eye"), static_cast<float>(camera.eye().x), static_cast<float>(camera.eye().y),
                static_cast<float>(camera.eye().z));
    glUniform3f(slab_.uniform("u_forward"), static_cast<float>(camera.forward().x),
                static_cast<float>(camera.forward().y), static_cast<float>(camera.forward().z));
    glUniform3f(slab_.uniform("u_extent"), static_cast<float>(volume.extent.x),
                static_cast<float>(volume.extent.y), static_cast<float>(volume.extent.z));
    glUniform3f(slab_.uniform("u_tex_scale"), static_cast<float>(tex.x), static_cast<float>(tex.y),
                static_cast<float>(tex.z));
    glUniform2i(slab_.uniform("u_size"), w, h);
    glUniform2f(slab_.uniform("u_ndc_step"), 2.0f * static_cast<float>(p.factor) / static_cast<float>(camera.width()),
                2.0f * static_cast<float>(p.factor) / static_cast<float>(camera.height()));
    glUniform1f(slab_.uniform("u_z0"), static_cast<float>(p.z0));
    glUniform1f(slab_.uniform("u_dz"), static_cast<float>(p.dz));
    const int first = g * p.slices_per_group;
    glUniform1i(slab_.uniform("u_first"), first);
    glUniform1i(slab_.uniform("u_count"), std::min(p.slices, first + p.slices_per_group) - first);
    glDispatchCompute((static_cast<GLuint>(w) + 7) / 8, (static_cast<GLuint>(h) + 7) / 8, 1);
    glMemoryBarrier(GL_SHADER_IMAGE_ACCESS_BARRIER_BIT);
    if (timed) {
      glFinish();
      t->slab_seconds += seconds_since(ts);
    }
  }
  return Status::Ok();
}

Status GpuVisibility::estimate(const Camera& camera, const OpacityVolume& volume,
                               const std::vector<VisibilityBox>& boxes, const VisibilityOptions& options,
                               std::vector<float>* out, VisibilityTimings* timings) {
  const auto t0 = Clock::now();
  VisibilityTimings t;
  const VisibilityPlan p = make_visibility_plan(camera, volume, boxes, options);
  const std::vector<float> previous = kept_values(options, boxes.size(), *out);

  // Per block (in plan order): rect and output index; ν starts at 1.
  const size_t n = boxes.size();
  std::vector<int32_t> rects(std::max<size_t>(n, 1) * 8, 0);
  for (size_t k = 0; k < n; ++k) {
    const int32_t b = p.order[k];
    const Camera::Rect& r = p.rect[b];
    int32_t* e = &rects[k * 8];
    e[0] = r.x0, e[1] = r.y0, e[2] = r.x1, e[3] = r.y1, e[4] = b;
  }
  const size_t rect_bytes = rects.size() * 4, nu_bytes = std::max<size_t>(n, 1) * 4;
  if (rect_bytes > rects_bytes_) {
    glNamedBufferData(rects_.get(), static_cast<GLsizeiptr>(rect_bytes), nullptr, GL_DYNAMIC_DRAW);
    rects_bytes_ = rect_bytes;
  }
  if (nu_bytes > nu_bytes_) {
    glNamedBufferData(nu_.get(), static_cast<GLsizeiptr>(nu_bytes), nullptr, GL_DYNAMIC_READ);
    nu_bytes_ = nu_bytes;
  }
  glNamedBufferSubData(rects_.get(), 0, static_cast<GLsizeiptr>(rect_bytes), rects.data());
  const float one = 1.0f;
  glClearNamedBufferSubData(nu_.get(), GL_R32F, 0, static_cast<GLsizeiptr>(nu_bytes), GL_RED, GL_FLOAT, &one);

  RETURN_IF_ERROR(composite(
      camera, volume, p, options, [&](int g) { return p.group_begin[g + 1] > p.group_begin[g]; },
      [&](int g, GLuint table) {
        glUseProgram(blocks_.id());
        glUniform1i(blocks_.uniform("u_begin"), p.group_begin[g]);
        glUniform1i(blocks_.uniform("u_end"), p.group_begin[g + 1]);
        glUniform1i(blocks_.uniform("u_width"), p.width);
        glUniform1f(blocks_.uniform("u_scale"), static_cast<float>(p.sat_scale));
        glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, rects_.get());
        glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 1, table);
        glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 2, nu_.get());
        const GLuint count = static_cast<GLuint>(p.group_begin[g + 1] - p.group_begin[g]);
        glDispatchCompute((count + 63) / 64, 1, 1);
        glMemoryBarrier(GL_SHADER_STORAGE_BARRIER_BIT);
        return Status::Ok();
      },
      timings ? &t : nullptr));
  out->resize(n);
  if (n > 0) {
    glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
    glGetNamedBufferSubData(nu_.get(), 0, static_cast<GLsizeiptr>(n * 4), out->data());
  }
  RETURN_IF_ERROR(check_gl("visibility: estimate"));
  restore_behind(p, previous, out);
  t.seconds = seconds_since(t0);
  if (timings) *timings = t;
  return Status::Ok();
}

Status GpuVisibility::estimate(const Camera& camera, const OpacityVolume& volume, const VisibilityOptions& options,
                               VisibilityField* field, VisibilityTimings* timings) {
  const auto t0 = Clock::now();
  VisibilityTimings t;
  const VisibilityPlan p = make_visibility_plan(camera, volume, options);
  // Every group's table, copied on the GPU into one buffer: one read-back (one wait for the
  // GPU) per estimate instead of one per group.
  const size_t table_bytes = static_cast<size_t>(p.width) * p.height * sizeof(uint32_t);
  const size_t all_bytes = std::max<size_t>(table_bytes * p.groups, 4);
  if (all_bytes > tables_bytes_) {
    glNamedBufferData(tables_.get(), static_cast<GLsizeiptr>(all_bytes), nullptr, GL_DYNAMIC_READ);
    tables_bytes_ = all_bytes;
  }
  RETURN_IF_ERROR(composite(
      camera, volume, p, options, [](int) { return true; },
      [&](int g, GLuint table) {
        glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
        glCopyNamedBufferSubData(table, tables_.get(), 0, static_cast<GLintptr>((g - 1) * table_bytes),
                                 static_cast<GLsizeiptr>(table_bytes));
        return Status::Ok();
      },
      timings ? &t : nullptr));
  RETURN_IF_ERROR(check_gl("visibility: estimate the tables"));
  const auto ts = Clock::now();
  field->begin(camera, p, options.front_fraction < 1);
  glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
  glGetNamedBufferSubData(tables_.get(), 0, static_cast<GLsizeiptr>(table_bytes * p.groups),
                          field->tables_.data());
  const Status read = check_gl("visibility: read the tables back");
  if (!read.ok()) {
    field->clear();
    return read;
  }
  t.readback_seconds = seconds_since(ts);
  t.seconds = seconds_since(t0);
  if (timings) *timings = t;
  return Status::Ok();
}

bool VisibilityCache::needs_update(const Camera& camera, double fit_distance) const {
  if (!valid_ || camera.width() != width_ || camera.height() != height_) return true;
  const double c = std::clamp(dot(camera.forward(), forward_), -1.0, 1.0);
  const double angle = std::acos(c) * 180.0 / std::numbers::pi;
  const Vec3 d = sub(camera.eye(), camera.target());
  const double distance = std::sqrt(dot(d, d));
  const double theta = theta_deg_ * std::min(1.0, fit_distance > 0 ? distance / fit_distance : 1.0);
  return angle >= theta;
}

}  // namespace voltree::render
