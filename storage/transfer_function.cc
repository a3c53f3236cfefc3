#include "storage/transfer_function.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <fstream>
#include <numbers>
#include <sstream>
#include <sys/stat.h>

#include <nlohmann/json.hpp>

#include "storage/colour.h"

namespace voltree {
namespace {

// The built-in presets. presets/NAME.json in the source tree holds the same text
// (tests/storage/transfer_function_test.cc checks that they agree), so users can copy one
// as the start of their own; the binary never reads those files.
constexpr char kCtBoneJson[] = R"json([
  {
    "Name": "ct-bone",
    "ColorSpace": "RGB",
    "Comment": "CT in Hounsfield units: air, fat and soft tissue hidden; bone opaque white-ivory from ~300 HU.",
    "RGBPoints": [
      -1024, 0.55, 0.25, 0.15,
        150, 0.80, 0.60, 0.45,
        300, 0.93, 0.88, 0.78,
        600, 0.97, 0.94, 0.86,
       1500, 1.00, 0.99, 0.96,
       3071, 1.00, 1.00, 1.00
    ],
    "Points": [
      -1024, 0.00, 0.5, 0.0,
        150, 0.00, 0.5, 0.0,
        300, 0.85, 0.5, 0.0,
        500, 1.00, 0.5, 0.0,
       3071, 1.00, 0.5, 0.0
    ]
  }
]
)json";

constexpr char kCtSkinBoneJson[] = R"json([
  {
    "Name": "ct-skin-bone",
    "ColorSpace": "RGB",
    "Comment": "CT in Hounsfield units: a translucent skin-toned shell at the air/skin boundary (-650..-50 HU), soft tissue hidden, bone opaque white-ivory from ~300 HU.",
    "RGBPoints": [
      -1024, 0.60, 0.35, 0.25,
       -600, 0.85, 0.55, 0.42,
       -300, 0.93, 0.68, 0.55,
          0, 0.95, 0.75, 0.62,
        150, 0.90, 0.72, 0.60,
        300, 0.93, 0.88, 0.78,
        600, 0.97, 0.94, 0.86,
       1500, 1.00, 0.99, 0.96,
       3071, 1.00, 1.00, 1.00
    ],
    "Points": [
      -1024, 0.00, 0.5, 0.0,
       -650, 0.00, 0.5, 0.0,
       -450, 0.15, 0.5, 0.0,
       -200, 0.15, 0.5, 0.0,
        -50, 0.00, 0.5, 0.0,
        150, 0.00, 0.5, 0.0,
        300, 0.85, 0.5, 0.0,
        500, 1.00, 0.5, 0.0,
       3071, 1.00, 0.5, 0.0
    ]
  }
]
)json";

constexpr char kMriJson[] = R"json([
  {
    "Name": "mri",
    "ColorSpace": "RGB",
    "Comment": "T1 MRI, 0..255 (e.g. the ch2 template): background hidden, grey matter faint, white matter and scalp brighter and more opaque.",
    "RGBPoints": [
        0, 0.00, 0.00, 0.00,
       40, 0.45, 0.25, 0.20,
       80, 0.80, 0.55, 0.45,
      110, 0.95, 0.85, 0.75,
      160, 1.00, 0.95, 0.85,
      255, 1.00, 1.00, 1.00
    ],
    "Points": [
        0, 0.00, 0.5, 0.0,
       30, 0.00, 0.5, 0.0,
       60, 0.08, 0.5, 0.0,
      100, 0.30, 0.5, 0.0,
      140, 0.60, 0.5, 0.0,
      255, 0.90, 0.5, 0.0
    ]
  }
]
)json";

struct PresetEntry {
  const char* name;
  const char* json;
};
constexpr PresetEntry kPresets[] = {
    {"ct-bone", kCtBoneJson}, {"ct-skin-bone", kCtSkinBoneJson}, {"mri", kMriJson}};
struct Alias {
  const char* alias;
  const char* name;
};
constexpr Alias kAliases[] = {{"bone", "ct-bone"}, {"skin-bone", "ct-skin-bone"},
                              {"skin", "ct-skin-bone"}, {"ct-skin", "ct-skin-bone"}};

const char* canonical_preset(const std::string& name) {
  for (const auto& p : kPresets)
    if (name == p.name) return p.name;
  for (const auto& a : kAliases)
    if (name == a.alias) return a.name;
  return nullptr;
}

std::string lower(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

Status invalid(const std::string& origin, const std::string& what) {
  return Status::InvalidArgument(origin + ": " + what);
}

// Reads a flat numeric array of tuples of 4; `key` names it in errors.
Status read_tuples(const nlohmann::json& obj, const char* key, const std::string& origin,
                   std::vector<double>* out) {
  const auto& arr = obj.at(key);
  if (!arr.is_array()) return invalid(origin, std::string("\"") + key + "\" is not an array");
  if (arr.empty() || arr.size() % 4 != 0)
    return invalid(origin, std::string("\"") + key + "\" has " + std::to_string(arr.size()) +
                               " numbers; expected a non-empty multiple of 4");
  out->clear();
  for (size_t i = 0; i < arr.size(); ++i) {
    if (!arr[i].is_number())
      return invalid(origin, std::string("\"") + key + "\"[" + std::to_string(i) +
                                 "] is not a number");
    const double v = arr[i].get<double>();
    if (!std::isfinite(v))
      return invalid(origin, std::string("\"") + key + "\"[" + std::to_string(i) +
                                 "] is not finite");
    out->push_back(v);
  }
  return Status::Ok();
}

Status check_unit(const std::string& origin, const char* what, double v, double x) {
  if (v < 0 || v > 1) {
    std::ostringstream s;
    s << what << " " << v << " at x = " << x << " is outside [0, 1]";
    return invalid(origin, s.str());
  }
  return Status::Ok();
}

// --- colour interpolation ------------------------------------------------------------

void rgb_to_hsv(const double rgb[3], double hsv[3]) {
  const double mx = std::max({rgb[0], rgb[1], rgb[2]});
  const double mn = std::min({rgb[0], rgb[1], rgb[2]});
  const double d = mx - mn;
  double h = 0;
  if (d > 0) {
    if (mx == rgb[0]) h = (rgb[1] - rgb[2]) / d / 6.0;
    else if (mx == rgb[1]) h = (2.0 + (rgb[2] - rgb[0]) / d) / 6.0;
    else h = (4.0 + (rgb[0] - rgb[1]) / d) / 6.0;
    if (h < 0) h += 1.0;
  }
  hsv[0] = h;
  hsv[1] = mx > 0 ? d / mx : 0;
  hsv[2] = mx;
}

void hsv_to_rgb(const double hsv[3], double rgb[3]) {
  const double h = (hsv[0] - std::floor(hsv[0])) * 6.0, s = hsv[1], v = hsv[2];
  const int i = std::min(5, static_cast<int>(h));
  const double f = h - i, p = v * (1 - s), q = v * (1 - s * f), t = v * (1 - s * (1 - f));
  const double table[6][3] = {{v, t, p}, {q, v, p}, {p, v, t}, {p, q, v}, {t, p, v}, {v, p, q}};
  for (int k = 0; k < 3; ++k) rgb[k] = table[i][k];
}

// ParaView's "Lab" and "Diverging" maps interpolate in VTK's own CIELAB (vtkMath: rounded
// sRGB matrices, white 0.9505/1/1.089, the 7.787 segment), not in the exact one of
// storage/colour.h: hue decisions of the diverging map sit on thresholds, and a preset
// must look as it does in ParaView. Out of gamut, VTK divides by the largest channel (the hue
// survives) and then clips negatives; clamping each channel shifts the hue (by up to 47/255).
Lab rgb_to_lab(const double rgb[3]) {
  double c[3];
  for (int k = 0; k < 3; ++k) {
    c[k] = rgb[k] > 0.04045 ? std::pow((rgb[k] + 0.055) / 1.055, 2.4) : rgb[k] / 12.92;
  }
  auto f = [](double v) { return v > 0.008856 ? std::cbrt(v) : 7.787 * v + 16.0 / 116.0; };
  const double fx = f((0.4124 * c[0] + 0.3576 * c[1] + 0.1805 * c[2]) / 0.9505);
  const double fy = f(0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2]);
  const double fz = f((0.0193 * c[0] + 0.1192 * c[1] + 0.9505 * c[2]) / 1.089);
  return {116 * fy - 16, 500 * (fx - fy), 200 * (fy - fz)};
}

void lab_to_rgb(const Lab& lab, double rgb[3]) {
  auto f_inv = [](double v) {
    return v * v * v > 0.008856 ? v * v * v : (v - 16.0 / 116.0) / 7.787;
  };
  const double fy = (lab.l + 16) / 116;
  const double x = 0.9505 * f_inv(lab.a / 500 + fy), y = f_inv(fy),
               z = 1.089 * f_inv(fy - lab.b / 200);
  rgb[0] = 3.2406 * x - 1.5372 * y - 0.4986 * z;
  rgb[1] = -0.9689 * x + 1.8758 * y + 0.0415 * z;
  rgb[2] = 0.0557 * x - 0.2040 * y + 1.0570 * z;
  for (int k = 0; k < 3; ++k) {
    rgb[k] = rgb[k] > 0.0031308 ? 1.055 * std::pow(rgb[k], 1 / 2.4) - 0.055 : 12.92 * rgb[k];
  }
  const double largest = std::max({rgb[0], rgb[1], rgb[2]});
  for (int k = 0; k < 3; ++k) {
    if (largest > 1) rgb[k] /= largest;
    rgb[k] = std::max(rgb[k], 0.0);
  }
}

// Moreland's diverging interpolation ("Diverging Color Maps for Scientific Visualization",
// 2009), as ParaView applies it: through Msh (polar Lab), with an unsaturated white in the
// middle when the two ends have distinct hues.
struct Msh { double m, s, h; };
Msh lab_to_msh(const Lab& c) {
  Msh r;
  r.m = std::sqrt(c.l * c.l + c.a * c.a + c.b * c.b);
  r.s = r.m > 0.001 ? std::acos(c.l / r.m) : 0;
  r.h = r.s > 0.001 ? std::atan2(c.b, c.a) : 0;
  return r;
}
Lab msh_to_lab(const Msh& c) {
  return {c.m * std::cos(c.s), c.m * std::sin(c.s) * std::cos(c.h),
          c.m * std::sin(c.s) * std::sin(c.h)};
}
double angle_diff(double a, double b) {
  double d = std::fabs(a - b);
  while (d >= 2 * std::numbers::pi) d -= 2 * std::numbers::pi;
  return d > std::numbers::pi ? 2 * std::numbers::pi - d : d;
}
double adjust_hue(const Msh& sat, double unsat_m) {
  if (sat.m >= unsat_m - 0.1) return sat.h;
  const double spin = sat.s * std::sqrt(unsat_m * unsat_m - sat.m * sat.m) /
                      (sat.m * std::sin(sat.s));
  // VTK's threshold (vtkColorTransferFunction.cxx): spin away from 0 except in purple hues,
  // below -0.3π (not -π/3).
  return sat.h > -0.3 * std::numbers::pi ? sat.h + spin : sat.h - spin;
}
void diverging(double t, const double rgb1[3], const double rgb2[3], double out[3]) {
  Msh a = lab_to_msh(rgb_to_lab(rgb1)), b = lab_to_msh(rgb_to_lab(rgb2));
  // Distinct saturated ends get a white middle when their hues differ by more than 0.33π
  // (VTK's constant; π/3 would leave out hue pairs 59.4-60 degrees apart).
  if (a.s > 0.05 && b.s > 0.05 && angle_diff(a.h, b.h) > 0.33 * std::numbers::pi) {
    const double mid = std::max({a.m, b.m, 88.0});
    if (t < 0.5) {
      b = {mid, 0, 0};
      t *= 2;
    } else {
      a = {mid, 0, 0};
      t = 2 * t - 1;
    }
  }
  if (a.s < 0.05 && b.s > 0.05) a.h = adjust_hue(b, a.m);
  else if (b.s < 0.05 && a.s > 0.05) b.h = adjust_hue(a, b.m);
  const Msh m{(1 - t) * a.m + t * b.m, (1 - t) * a.s + t * b.s, (1 - t) * a.h + t * b.h};
  lab_to_rgb(msh_to_lab(m), out);
}

float to_unit_float(double v) { return static_cast<float>(std::clamp(v, 0.0, 1.0)); }

const char* space_name(TransferFunction::ColourSpace s) {
  switch (s) {
    case TransferFunction::ColourSpace::kHsv: return "HSV";
    case TransferFunction::ColourSpace::kLab: return "Lab";
    case TransferFunction::ColourSpace::kDiverging: return "Diverging";
    case TransferFunction::ColourSpace::kStep: return "Step";
    case TransferFunction::ColourSpace::kRgb: break;
  }
  return "RGB";
}

}  // namespace

std::string TransferFunction::ToParaView() const {
  nlohmann::json rgb = nlohmann::json::array(), points = nlohmann::json::array();
  for (const auto& p : colour_) {
    for (double v : {p.x, p.r, p.g, p.b}) rgb.push_back(v);
  }
  for (const auto& p : opacity_) {
    for (double v : {p.x, p.opacity, p.midpoint, p.sharpness}) points.push_back(v);
  }
  // nlohmann prints doubles with max_digits10: they read back exactly.
  nlohmann::json preset{{"Name", name_.empty() ? "voltree view" : name_},
                        {"ColorSpace", space_name(space_)},
                        {"RGBPoints", rgb},
                        {"Points", points}};
  return nlohmann::json::array({preset}).dump(2) + "\n";
}

// --- loading ---------------------------------------------------------------------------

Result<TransferFunction> TransferFunction::ParseParaView(const std::string& text,
                                                         const std::string& origin) {
  // Every nlohmann failure becomes a Status here: a number out of range (1e999 is an
  // out_of_range, not a parse_error), and, as the last guard, any type error the checks
  // below miss. No input may abort the process.
  try {
    return parse_paraview(text, origin);
  } catch (const nlohmann::json::out_of_range& e) {
    return invalid(origin, std::string("a number is out of range (") + e.what() + ")");
  } catch (const std::exception& e) {
    return invalid(origin, std::string("not a usable preset (") + e.what() + ")");
  }
}

Result<TransferFunction> TransferFunction::parse_paraview(const std::string& text,
                                                          const std::string& origin) {
  nlohmann::json doc;
  try {
    doc = nlohmann::json::parse(text);
  } catch (const nlohmann::json::parse_error& e) {
    // Without the library's tag ("[json.exception.parse_error.101] "): where, and what.
    std::string what = e.what();
    if (what.rfind("[json.exception.", 0) == 0) {
      if (const size_t end = what.find("] "); end != std::string::npos) what.erase(0, end + 2);
    }
    return invalid(origin, "not valid JSON (" + what + ")");
  }
  const nlohmann::json* preset = &doc;
  if (doc.is_array()) {
    if (doc.empty()) return invalid(origin, "the preset list is empty");
    preset = &doc[0];
  }
  if (!preset->is_object())
    return invalid(origin, "expected a ParaView preset object or a list of them");
  if (!preset->contains("RGBPoints"))
    return invalid(origin, "no \"RGBPoints\" (a ParaView colour-map preset needs one; "
                           "indexed/categorical presets are not supported)");

  std::vector<double> flat;
  RETURN_IF_ERROR(read_tuples(*preset, "RGBPoints", origin, &flat));
  std::vector<ColourPoint> colour;
  for (size_t i = 0; i < flat.size(); i += 4) {
    ColourPoint p{flat[i], flat[i + 1], flat[i + 2], flat[i + 3]};
    RETURN_IF_ERROR(check_unit(origin, "red", p.r, p.x));
    RETURN_IF_ERROR(check_unit(origin, "green", p.g, p.x));
    RETURN_IF_ERROR(check_unit(origin, "blue", p.b, p.x));
    colour.push_back(p);
  }
  std::vector<OpacityPoint> opacity;
  if (preset->contains("Points")) {
    RETURN_IF_ERROR(read_tuples(*preset, "Points", origin, &flat));
    for (size_t i = 0; i < flat.size(); i += 4) {
      OpacityPoint p{flat[i], flat[i + 1], flat[i + 2], flat[i + 3]};
      RETURN_IF_ERROR(check_unit(origin, "opacity", p.opacity, p.x));
      RETURN_IF_ERROR(check_unit(origin, "midpoint", p.midpoint, p.x));
      RETURN_IF_ERROR(check_unit(origin, "sharpness", p.sharpness, p.x));
      opacity.push_back(p);
    }
  }
  ColourSpace space = ColourSpace::kRgb;
  if (preset->contains("ColorSpace")) {
    const auto& cs = preset->at("ColorSpace");
    if (!cs.is_string()) return invalid(origin, "\"ColorSpace\" is not a string");
    const std::string s = lower(cs.get<std::string>());
    if (s == "rgb") space = ColourSpace::kRgb;
    else if (s == "hsv") space = ColourSpace::kHsv;
    else if (s == "lab" || s == "cielab") space = ColourSpace::kLab;
    else if (s == "diverging") space = ColourSpace::kDiverging;
    else if (s == "step") space = ColourSpace::kStep;
    else
      return invalid(origin, "unknown \"ColorSpace\" \"" + cs.get<std::string>() +
                                 "\" (RGB, HSV, Lab, CIELAB, Diverging, Step)");
  }
  std::string name;
  if (preset->contains("Name") && preset->at("Name").is_string())
    name = preset->at("Name").get<std::string>();
  auto tf = FromPoints(std::move(colour), std::move(opacity), space, std::move(name));
  if (!tf.ok()) return tf.status().WithContext(origin);
  return tf;
}

Result<TransferFunction> TransferFunction::LoadParaView(const std::string& path) {
  struct stat st;
  if (::stat(path.c_str(), &st) != 0)
    return Status::NotFound(path + ": no such transfer-function file or preset (presets: " +
                            [] {
                              std::string s;
                              for (const auto& n : preset_names()) s += (s.empty() ? "" : ", ") + n;
                              return s;
                            }() + ")");
  if (S_ISDIR(st.st_mode)) return Status::InvalidArgument(path + ": is a directory");
  std::ifstream in(path, std::ios::binary);
  if (!in) return Status::IoError(path + ": cannot open");
  std::ostringstream text;
  text << in.rdbuf();
  if (in.bad()) return Status::IoError(path + ": read failed");
  return ParseParaView(text.str(), path);
}

Result<TransferFunction> TransferFunction::Preset(const std::string& name) {
  ASSIGN_OR_RETURN(std::string json, preset_json(name));
  return ParseParaView(json, "preset " + name);
}

Result<std::string> TransferFunction::preset_json(const std::string& name) {
  const char* canonical = canonical_preset(name);
  if (canonical == nullptr) {
    std::string list;
    for (const auto& n : preset_names()) list += (list.empty() ? "" : ", ") + n;
    return Status::NotFound("no built-in transfer function '" + name + "' (presets: " + list +
                            ")");
  }
  for (const auto& p : kPresets)
    if (std::string(canonical) == p.name) return std::string(p.json);
  return Status::Internal("preset table inconsistent");
}

Result<TransferFunction> TransferFunction::Load(const std::string& name_or_path) {
  if (canonical_preset(name_or_path) != nullptr) return Preset(name_or_path);
  return LoadParaView(name_or_path);
}

std::vector<std::string> TransferFunction::preset_names() {
  std::vector<std::string> names;
  for (const auto& p : kPresets) names.emplace_back(p.name);
  return names;
}

Result<TransferFunction> TransferFunction::FromPoints(std::vector<ColourPoint> colour,
                                                      std::vector<OpacityPoint> opacity,
                                                      ColourSpace space, std::string name) {
  if (colour.empty()) return Status::InvalidArgument("a transfer function needs a colour point");
  auto by_x = [](const auto& a, const auto& b) { return a.x < b.x; };
  std::stable_sort(colour.begin(), colour.end(), by_x);
  std::stable_sort(opacity.begin(), opacity.end(), by_x);
  if (opacity.empty()) {
    // ParaView's default opacity: a ramp over the colour map's range.
    opacity.push_back({colour.front().x, 0.0, 0.5, 0.0});
    opacity.push_back({colour.back().x, 1.0, 0.5, 0.0});
  }
  TransferFunction tf;
  tf.colour_ = std::move(colour);
  tf.opacity_ = std::move(opacity);
  tf.space_ = space;
  tf.name_ = std::move(name);
  tf.domain_min_ = std::min(tf.colour_.front().x, tf.opacity_.front().x);
  tf.domain_max_ = std::max(tf.colour_.back().x, tf.opacity_.back().x);
  return tf;
}

TransferFunction TransferFunction::in_stored_units(double slope, double inter) const {
  if (slope == 0 || !std::isfinite(slope) || !std::isfinite(inter) || (slope == 1 && inter == 0))
    return *this;
  // data = slope * stored + inter, so a point at data value x sits at (x - inter) / slope.
  std::vector<ColourPoint> colour = colour_;
  std::vector<OpacityPoint> opacity = opacity_;
  for (auto& p : colour) p.x = (p.x - inter) / slope;
  for (auto& p : opacity) p.x = (p.x - inter) / slope;
  if (slope < 0) {
    // The order reverses. A segment's shape is held by its lower point, so each point
    // takes the shape of the segment that now starts at it, mirrored (midpoint 1 - m;
    // the sharpness curve is symmetric).
    std::reverse(colour.begin(), colour.end());
    std::reverse(opacity.begin(), opacity.end());
    for (size_t j = 0; j + 1 < opacity.size(); ++j) {
      opacity[j].midpoint = 1 - opacity[j + 1].midpoint;
      opacity[j].sharpness = opacity[j + 1].sharpness;
    }
  }
  auto tf = FromPoints(std::move(colour), std::move(opacity), space_, name_);
  return tf.ok() ? *tf : *this;  // FromPoints fails only without colour points
}

// --- sampling --------------------------------------------------------------------------

void TransferFunction::sample_colour(double x, double rgb[3]) const {
  auto set = [&](const ColourPoint& p) {
    rgb[0] = p.r;
    rgb[1] = p.g;
    rgb[2] = p.b;
  };
  if (!(x > colour_.front().x)) return set(colour_.front());  // also NaN
  if (x >= colour_.back().x) return set(colour_.back());
  const auto hi = std::upper_bound(colour_.begin(), colour_.end(), x,
                                   [](double v, const ColourPoint& p) { return v < p.x; });
  const ColourPoint& b = *hi;
  const ColourPoint& a = *(hi - 1);
  const double t = (x - a.x) / (b.x - a.x);  // b.x > x >= a.x
  const double c1[3] = {a.r, a.g, a.b}, c2[3] = {b.r, b.g, b.b};
  switch (space_) {
    case ColourSpace::kRgb:
      for (int k = 0; k < 3; ++k) rgb[k] = (1 - t) * c1[k] + t * c2[k];
      return;
    case ColourSpace::kStep:  // VTK: the colour of the segment's upper point
      return set(b);
    case ColourSpace::kHsv: {
      double h1[3], h2[3], h[3];
      rgb_to_hsv(c1, h1);
      rgb_to_hsv(c2, h2);
      if (h1[0] - h2[0] > 0.5) h1[0] -= 1.0;  // the short way round (HSVWrap)
      else if (h2[0] - h1[0] > 0.5) h2[0] -= 1.0;
      for (int k = 0; k < 3; ++k) h[k] = (1 - t) * h1[k] + t * h2[k];
      if (h[0] < 0) h[0] += 1.0;
      return hsv_to_rgb(h, rgb);
    }
    case ColourSpace::kLab: {
      const Lab l1 = rgb_to_lab(c1), l2 = rgb_to_lab(c2);
      return lab_to_rgb({(1 - t) * l1.l + t * l2.l, (1 - t) * l1.a + t * l2.a,
                         (1 - t) * l1.b + t * l2.b},
                        rgb);
    }
    case ColourSpace::kDiverging:
      return diverging(t, c1, c2, rgb);
  }
}

// vtkPiecewiseFunction's segment shape: the midpoint moves where the half-way value is
// reached; sharpness 0 is linear, 1 a step at the midpoint, in between a Hermite curve
// whose end slopes shrink with the sharpness.
double TransferFunction::sample_opacity(double x) const {
  if (!(x > opacity_.front().x)) return opacity_.front().opacity;
  if (x >= opacity_.back().x) return opacity_.back().opacity;
  const auto hi = std::upper_bound(opacity_.begin(), opacity_.end(), x,
                                   [](double v, const OpacityPoint& p) { return v < p.x; });
  const OpacityPoint& b = *hi;
  const OpacityPoint& a = *(hi - 1);
  const double y1 = a.opacity, y2 = b.opacity;
  double s = (x - a.x) / (b.x - a.x);
  const double mid = std::clamp(a.midpoint, 1e-5, 1 - 1e-5);
  s = s < mid ? 0.5 * s / mid : 0.5 + 0.5 * (s - mid) / (1 - mid);
  const double sharp = a.sharpness;
  if (sharp > 0.99) return s < 0.5 ? y1 : y2;
  if (sharp < 0.01) return (1 - s) * y1 + s * y2;
  if (s < 0.5) s = 0.5 * std::pow(s * 2, 1 + 10 * sharp);
  else if (s > 0.5) s = 1 - 0.5 * std::pow((1 - s) * 2, 1 + 10 * sharp);
  const double ss = s * s, sss = ss * s;
  const double h1 = 2 * sss - 3 * ss + 1, h2 = -2 * sss + 3 * ss;
  const double h3 = sss - 2 * ss + s, h4 = sss - ss;
  const double slope = (1 - sharp) * (y2 - y1);
  const double v = h1 * y1 + h2 * y2 + h3 * slope + h4 * slope;
  return std::clamp(v, std::min(y1, y2), std::max(y1, y2));
}

Rgba TransferFunction::sample(double value) const {
  if (colour_.empty()) return {};
  double rgb[3];
  sample_colour(value, rgb);
  return {to_unit_float(rgb[0]), to_unit_float(rgb[1]), to_unit_float(rgb[2]),
          to_unit_float(sample_opacity(value))};
}

std::vector<Rgba> TransferFunction::table(int n, double lo, double hi) const {
  std::vector<Rgba> out(static_cast<size_t>(std::max(n, 0)));
  for (int i = 0; i < n; ++i) {
    const double x = n == 1 ? lo : lo + (hi - lo) * (static_cast<double>(i) / (n - 1));
    out[i] = sample(x);
  }
  return out;
}

}  // namespace voltree
