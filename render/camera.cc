#include "render/camera.h"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <cstdio>
#include <limits>
#include <vector>

namespace voltree::render {

namespace {
constexpr double kPi = 3.14159265358979323846;

Vec3 sub(const Vec3& a, const Vec3& b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
Vec3 cross(const Vec3& a, const Vec3& b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
double dot(const Vec3& a, const Vec3& b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
Vec3 normalize(const Vec3& a) {
  const double n = std::sqrt(dot(a, a));
  return {a.x / n, a.y / n, a.z / n};
}

Result<double> parse_number(std::string_view s, const char* what) {
  // std::from_chars for double is in GCC 12's libstdc++.
  double v = 0;
  auto [ptr, ec] = std::from_chars(s.data(), s.data() + s.size(), v);
  if (ec != std::errc() || ptr != s.data() + s.size() || !std::isfinite(v)) {
    return Status::InvalidArgument(std::string("--view: bad ") + what + " '" + std::string(s) +
                                   "' (expected AZ,EL,ZOOM in degrees, degrees, factor)");
  }
  return v;
}
}  // namespace

Mat4 Mat4::Identity() {
  Mat4 r;
  for (int i = 0; i < 4; ++i) r.at(i, i) = 1;
  return r;
}

Mat4 Mat4::operator*(const Mat4& o) const {
  Mat4 r;
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) {
      double s = 0;
      for (int k = 0; k < 4; ++k) s += at(i, k) * o.at(k, j);
      r.at(i, j) = s;
    }
  return r;
}

std::array<double, 4> Mat4::operator*(const std::array<double, 4>& v) const {
  std::array<double, 4> r{};
  for (int i = 0; i < 4; ++i)
    for (int k = 0; k < 4; ++k) r[i] += at(i, k) * v[k];
  return r;
}

Mat4 Mat4::inverse() const {
  // Gauss-Jordan with partial pivoting on [A | I].
  double a[4][8];
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 8; ++j) a[i][j] = j < 4 ? at(i, j) : (j - 4 == i ? 1 : 0);
  for (int c = 0; c < 4; ++c) {
    int p = c;
    for (int r = c + 1; r < 4; ++r)
      if (std::fabs(a[r][c]) > std::fabs(a[p][c])) p = r;
    for (int j = 0; j < 8; ++j) std::swap(a[c][j], a[p][j]);
    const double d = a[c][c];
    for (int j = 0; j < 8; ++j) a[c][j] /= d;
    for (int r = 0; r < 4; ++r) {
      if (r == c) continue;
      const double f = a[r][c];
      for (int j = 0; j < 8; ++j) a[r][j] -= f * a[c][j];
    }
  }
  Mat4 r;
  for (int i = 0; i < 4; ++i)
    for (int j = 0; j < 4; ++j) r.at(i, j) = a[i][j + 4];
  return r;
}

std::array<float, 16> Mat4::to_float() const {
  std::array<float, 16> f{};
  for (int i = 0; i < 16; ++i) f[i] = static_cast<float>(m[i]);
  return f;
}

std::string View::ToString() const {
  char buf[96];
  std::snprintf(buf, sizeof buf, "%g,%g,%g", azimuth_deg, elevation_deg, zoom);
  return buf;
}

Result<View> parse_view(std::string_view s) {
  std::vector<std::string_view> parts;
  size_t pos = 0;
  while (true) {
    size_t c = s.find(',', pos);
    parts.push_back(s.substr(pos, c == std::string_view::npos ? std::string_view::npos : c - pos));
    if (c == std::string_view::npos) break;
    pos = c + 1;
  }
  if (parts.size() < 2 || parts.size() > 3) {
    return Status::InvalidArgument("--view: expected AZ,EL[,ZOOM], got '" + std::string(s) + "'");
  }
  View v;
  ASSIGN_OR_RETURN(v.azimuth_deg, parse_number(parts[0], "azimuth"));
  ASSIGN_OR_RETURN(v.elevation_deg, parse_number(parts[1], "elevation"));
  if (parts.size() == 3) {
    ASSIGN_OR_RETURN(v.zoom, parse_number(parts[2], "zoom"));
    if (v.zoom <= 0) return Status::InvalidArgument("--view: zoom must be > 0");
  }
  if (v.elevation_deg < -90 || v.elevation_deg > 90) {
    return Status::InvalidArgument("--view: elevation must be within [-90, 90] degrees");
  }
  return v;
}

Camera Camera::Orbit(const View& view, const Vec3& extent, int width, int height) {
  Camera c;
  c.width_ = width;
  c.height_ = height;
  c.target_ = {extent.x / 2, extent.y / 2, extent.z / 2};
  const double radius = std::sqrt(dot(extent, extent)) / 2;
  const double fov = kFovYDeg * kPi / 180;
  const double aspect = static_cast<double>(width) / height;
  // Fit the bounding sphere into the narrower of the two fields of view.
  const double half = std::min(fov / 2, std::atan(std::tan(fov / 2) * aspect));
  const double dist = radius / std::sin(half) / view.zoom;
  const double az = view.azimuth_deg * kPi / 180, el = view.elevation_deg * kPi / 180;
  const Vec3 dir{std::cos(el) * std::sin(az), -std::cos(el) * std::cos(az), std::sin(el)};
  c.eye_ = {c.target_.x + dist * dir.x, c.target_.y + dist * dir.y, c.target_.z + dist * dir.z};
  c.forward_ = normalize(sub(c.target_, c.eye_));
  // z up, unless looking straight along z: then the azimuth's "forward" is up.
  Vec3 up{0, 0, 1};
  if (std::fabs(dot(up, c.forward_)) > 0.999) up = {-std::sin(az), std::cos(az), 0};
  const Vec3 right = normalize(cross(c.forward_, up));
  const Vec3 true_up = cross(right, c.forward_);
  if (view.pan_x != 0 || view.pan_y != 0) {
    // Pan: target and eye moved together across the view (depths are unchanged).
    const double px = view.pan_x * radius, py = view.pan_y * radius;
    const Vec3 d{px * right.x + py * true_up.x, px * right.y + py * true_up.y,
                 px * right.z + py * true_up.z};
    c.target_ = {c.target_.x + d.x, c.target_.y + d.y, c.target_.z + d.z};
    c.eye_ = {c.eye_.x + d.x, c.eye_.y + d.y, c.eye_.z + d.z};
  }

  c.near_ = std::max(dist - radius, radius * 1e-3);
  c.far_ = dist + radius * 1.01;

  Mat4 v = Mat4::Identity();
  const Vec3 rows[3] = {right, true_up, {-c.forward_.x, -c.forward_.y, -c.forward_.z}};
  for (int r = 0; r < 3; ++r) {
    v.at(r, 0) = rows[r].x;
    v.at(r, 1) = rows[r].y;
    v.at(r, 2) = rows[r].z;
    v.at(r, 3) = -dot(rows[r], c.eye_);
  }
  Mat4 p;
  const double f = 1 / std::tan(fov / 2);
  p.at(0, 0) = f / aspect;
  p.at(1, 1) = f;
  p.at(2, 2) = (c.far_ + c.near_) / (c.near_ - c.far_);
  p.at(2, 3) = 2 * c.far_ * c.near_ / (c.near_ - c.far_);
  p.at(3, 2) = -1;
  c.view_ = v;
  c.proj_ = p;
  c.view_proj_ = p * v;
  c.inv_view_proj_ = c.view_proj_.inverse();
  return c;
}

Camera Camera::OrbitInWorld(const View& view, const Vec3& extent, const Mat4& local_to_world, int width,
                            int height) {
  // The local orbit, moved onto the world centre: world view = orbit view * T(-shift).
  Camera c = Orbit(view, extent, width, height);
  const std::array<double, 4> centre = local_to_world * std::array<double, 4>{extent.x / 2, extent.y / 2, extent.z / 2, 1};
  Mat4 unshift = Mat4::Identity();
  for (int a = 0; a < 3; ++a) unshift.at(a, 3) = -(centre[a] - extent[a] / 2);
  c.view_ = c.view_ * unshift * local_to_world;
  const Mat4 to_local = local_to_world.inverse();
  auto local = [&](const Vec3& p) {  // an orbit point (about extent/2) -> the physical frame
    const auto w = to_local * std::array<double, 4>{p.x + centre[0] - extent.x / 2, p.y + centre[1] - extent.y / 2,
                                                    p.z + centre[2] - extent.z / 2, 1};
    return Vec3{w[0], w[1], w[2]};
  };
  c.eye_ = local(c.eye_);
  c.target_ = local(c.target_);
  c.forward_ = normalize(sub(c.target_, c.eye_));
  const Mat4& m = local_to_world;
  const double det = m.at(0, 0) * (m.at(1, 1) * m.at(2, 2) - m.at(1, 2) * m.at(2, 1)) -
                     m.at(0, 1) * (m.at(1, 0) * m.at(2, 2) - m.at(1, 2) * m.at(2, 0)) +
                     m.at(0, 2) * (m.at(1, 0) * m.at(2, 1) - m.at(1, 1) * m.at(2, 0));
  c.mirrored_ = det < 0;
  c.view_proj_ = c.proj_ * c.view_;
  c.inv_view_proj_ = c.view_proj_.inverse();
  return c;
}

Camera::Projected Camera::project(const Vec3& q) const {
  const auto clip = view_proj_ * std::array<double, 4>{q.x, q.y, q.z, 1};
  const double w = clip[3];
  if (w <= 0) return {0, 0, w};
  const double nx = clip[0] / w, ny = clip[1] / w;
  return {(nx * 0.5 + 0.5) * width_, (0.5 - ny * 0.5) * height_, w};
}

Camera::Rect Camera::screen_rect(const Vec3& lo, const Vec3& hi) const {
  double x0 = std::numeric_limits<double>::infinity(), y0 = x0, x1 = -x0, y1 = -x0;
  for (int k = 0; k < 8; ++k) {
    const Vec3 q{(k & 1) ? hi.x : lo.x, (k & 2) ? hi.y : lo.y, (k & 4) ? hi.z : lo.z};
    const Projected p = project(q);
    if (p.depth <= near_) {
      // A corner behind the near plane: the box may cover the whole screen.
      return {0, 0, width_, height_};
    }
    x0 = std::min(x0, p.x);
    x1 = std::max(x1, p.x);
    y0 = std::min(y0, p.y);
    y1 = std::max(y1, p.y);
  }
  Rect r;
  r.x0 = std::clamp(static_cast<int>(std::floor(x0)), 0, width_);
  r.y0 = std::clamp(static_cast<int>(std::floor(y0)), 0, height_);
  r.x1 = std::clamp(static_cast<int>(std::ceil(x1)), 0, width_);
  r.y1 = std::clamp(static_cast<int>(std::ceil(y1)), 0, height_);
  return r;
}

}  // namespace voltree::render
