// Colour science for the image-based error (docs/PAPER.md §4, Eqns 9-10) and the image metrics:
// sRGB (D65) -> CIE XYZ -> CIE L*u*v* (CIELUV) and CIE L*a*b*, and the CIELUV colour
// difference ΔE.
//
// Conventions: sRGB components are gamma-encoded, in [0, 1] (values outside are clamped);
// XYZ is relative to Y = 1 for the D65 white; L* is in [0, 100]. All functions are pure and
// thread-safe.
#pragma once

#include <cmath>
#include <cstdint>

namespace voltree {

struct Rgba;

// The D65 white point (CIE 1931 2°, Y = 1), the reference white of sRGB.
inline constexpr double kD65X = 0.95047, kD65Y = 1.0, kD65Z = 1.08883;

struct Xyz { double x = 0, y = 0, z = 0; };
struct Luv { double l = 0, u = 0, v = 0; };
struct Lab { double l = 0, a = 0, b = 0; };

// The sRGB transfer curve (IEC 61966-2-1): encoded component -> linear light, and back.
double srgb_to_linear(double c);
double linear_to_srgb(double c);

Xyz srgb_to_xyz(double r, double g, double b);
void xyz_to_srgb(const Xyz& xyz, double* r, double* g, double* b);  // clamped to [0, 1]

// CIE 1976 L*u*v* relative to D65. Black (X+15Y+3Z = 0) maps to (0, 0, 0).
Luv xyz_to_luv(const Xyz& xyz);
Luv srgb_to_luv(double r, double g, double b);
// 8-bit sRGB pixels (images): table-driven linearisation, same result as srgb_to_luv(c/255).
Luv srgb8_to_luv(uint8_t r, uint8_t g, uint8_t b);

// CIE 1976 L*a*b* relative to D65 (used to interpolate ParaView's "Lab"/"Diverging" maps).
Lab xyz_to_lab(const Xyz& xyz);
Xyz lab_to_xyz(const Lab& lab);

// The CIELUV colour of a transfer-function sample weighted by its opacity, f(c(x)·α(x)) of
// Eqn 9. **choice**: the weighting multiplies the gamma-encoded sRGB components by α (the
// value the renderer composites), then converts.
Luv opacity_weighted_luv(const Rgba& c);

// Eqn 10: ΔE = sqrt(ΔL*² + Δu*² + Δv*²).
inline double delta_e(const Luv& a, const Luv& b) {
  const double dl = a.l - b.l, du = a.u - b.u, dv = a.v - b.v;
  return std::sqrt(dl * dl + du * du + dv * dv);
}

// |CIELUV colour|, the magnitude used in Eqns 4-5 and for m̃ in Eqn 6.
inline double luv_magnitude(const Luv& c) {
  return std::sqrt(c.l * c.l + c.u * c.u + c.v * c.v);
}

}  // namespace voltree
