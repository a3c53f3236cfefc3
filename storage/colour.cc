#include "storage/colour.h"

#include <algorithm>
#include <array>

#include "storage/transfer_function.h"

namespace voltree {
namespace {

double clamp01(double c) { return c < 0 ? 0 : (c > 1 ? 1 : c); }

// CIE constants: epsilon = (6/29)^3, kappa = (29/3)^3.
constexpr double kEpsilon = 216.0 / 24389.0;
constexpr double kKappa = 24389.0 / 27.0;
constexpr double kDelta = 6.0 / 29.0;

double lab_f(double t) {
  return t > kEpsilon ? std::cbrt(t) : t / (3 * kDelta * kDelta) + 4.0 / 29.0;
}
double lab_f_inv(double t) {
  return t > kDelta ? t * t * t : 3 * kDelta * kDelta * (t - 4.0 / 29.0);
}

Xyz linear_to_xyz(double r, double g, double b) {
  // IEC 61966-2-1 primaries, D65 white (rows sum to the white point).
  return {0.4124564 * r + 0.3575761 * g + 0.1804375 * b,
          0.2126729 * r + 0.7151522 * g + 0.0721750 * b,
          0.0193339 * r + 0.1191920 * g + 0.9503041 * b};
}

const std::array<double, 256>& srgb8_linear_table() {
  static const std::array<double, 256> table = [] {
    std::array<double, 256> t{};
    for (int i = 0; i < 256; ++i) t[i] = srgb_to_linear(i / 255.0);
    return t;
  }();
  return table;
}

}  // namespace

double srgb_to_linear(double c) {
  c = clamp01(c);
  return c <= 0.04045 ? c / 12.92 : std::pow((c + 0.055) / 1.055, 2.4);
}

double linear_to_srgb(double c) {
  c = clamp01(c);
  return c <= 0.0031308 ? 12.92 * c : 1.055 * std::pow(c, 1 / 2.4) - 0.055;
}

Xyz srgb_to_xyz(double r, double g, double b) {
  return linear_to_xyz(srgb_to_linear(r), srgb_to_linear(g), srgb_to_linear(b));
}

void xyz_to_srgb(const Xyz& c, double* r, double* g, double* b) {
  *r = linear_to_srgb(3.2404542 * c.x - 1.5371385 * c.y - 0.4985314 * c.z);
  *g = linear_to_srgb(-0.9692660 * c.x + 1.8760108 * c.y + 0.0415560 * c.z);
  *b = linear_to_srgb(0.0556434 * c.x - 0.2040259 * c.y + 1.0572252 * c.z);
}

Luv xyz_to_luv(const Xyz& c) {
  const double yr = c.y / kD65Y;
  const double l = yr > kEpsilon ? 116.0 * std::cbrt(yr) - 16.0 : kKappa * yr;
  const double d = c.x + 15.0 * c.y + 3.0 * c.z;
  if (d <= 0) return {l, 0, 0};
  const double dn = kD65X + 15.0 * kD65Y + 3.0 * kD65Z;
  const double un = 4.0 * kD65X / dn, vn = 9.0 * kD65Y / dn;
  const double u = 4.0 * c.x / d, v = 9.0 * c.y / d;
  return {l, 13.0 * l * (u - un), 13.0 * l * (v - vn)};
}

Luv srgb_to_luv(double r, double g, double b) { return xyz_to_luv(srgb_to_xyz(r, g, b)); }

Luv srgb8_to_luv(uint8_t r, uint8_t g, uint8_t b) {
  const auto& t = srgb8_linear_table();
  return xyz_to_luv(linear_to_xyz(t[r], t[g], t[b]));
}

Lab xyz_to_lab(const Xyz& c) {
  const double fx = lab_f(c.x / kD65X), fy = lab_f(c.y / kD65Y), fz = lab_f(c.z / kD65Z);
  return {116.0 * fy - 16.0, 500.0 * (fx - fy), 200.0 * (fy - fz)};
}

Xyz lab_to_xyz(const Lab& c) {
  const double fy = (c.l + 16.0) / 116.0;
  const double fx = fy + c.a / 500.0, fz = fy - c.b / 200.0;
  return {kD65X * lab_f_inv(fx), kD65Y * lab_f_inv(fy), kD65Z * lab_f_inv(fz)};
}

Luv opacity_weighted_luv(const Rgba& c) {
  const double a = clamp01(c.a);
  return srgb_to_luv(c.r * a, c.g * a, c.b * a);
}

}  // namespace voltree
