// Transfer functions (ParaView preset JSON, built-in presets) and colour conversion.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdio>
#include <random>
#include <vector>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "storage/colour.h"
#include "storage/transfer_function.h"

namespace voltree {
namespace {

namespace fs = std::filesystem;

class TempDir {
 public:
  TempDir() {
    path_ = fs::temp_directory_path() /
            ("voltree-tf-" + std::to_string(::getpid()) + "-" + std::to_string(counter_++));
    fs::create_directories(path_);
  }
  ~TempDir() { fs::remove_all(path_); }
  std::string write(const std::string& name, const std::string& text) const {
    const fs::path p = path_ / name;
    std::ofstream(p, std::ios::binary) << text;
    return p.string();
  }
  const fs::path& path() const { return path_; }

 private:
  static inline int counter_ = 0;
  fs::path path_;
};

void expect_luv(const Luv& c, double l, double u, double v, double tol) {
  EXPECT_NEAR(c.l, l, tol);
  EXPECT_NEAR(c.u, u, tol);
  EXPECT_NEAR(c.v, v, tol);
}

TEST(Colour, SrgbPrimariesMatchPublishedCieluv) {
  // Reference values for sRGB (D65) in CIE 1976 L*u*v*.
  expect_luv(srgb_to_luv(1, 1, 1), 100, 0, 0, 1e-3);
  expect_luv(srgb_to_luv(0, 0, 0), 0, 0, 0, 1e-12);
  expect_luv(srgb_to_luv(1, 0, 0), 53.2408, 175.0151, 37.7564, 0.02);
  expect_luv(srgb_to_luv(0, 1, 0), 87.7347, -83.0776, 107.3985, 0.02);
  expect_luv(srgb_to_luv(0, 0, 1), 32.2970, -9.4054, -130.3423, 0.02);
  // Mid grey: L* of sRGB 0.5 is 53.389.
  expect_luv(srgb_to_luv(0.5, 0.5, 0.5), 53.3890, 0, 0, 0.01);
}

TEST(Colour, Srgb8AgreesWithDouble) {
  for (int i = 0; i < 256; i += 5) {
    const Luv a = srgb8_to_luv(static_cast<uint8_t>(i), static_cast<uint8_t>(255 - i), 77);
    const Luv b = srgb_to_luv(i / 255.0, (255 - i) / 255.0, 77 / 255.0);
    EXPECT_EQ(a.l, b.l);
    EXPECT_EQ(a.u, b.u);
    EXPECT_EQ(a.v, b.v);
  }
}

TEST(Colour, LabMatchesReferenceAndRoundTrips) {
  const Lab red = xyz_to_lab(srgb_to_xyz(1, 0, 0));
  EXPECT_NEAR(red.l, 53.2408, 0.02);
  EXPECT_NEAR(red.a, 80.0925, 0.05);
  EXPECT_NEAR(red.b, 67.2032, 0.05);
  for (double r : {0.0, 0.02, 0.3, 0.9}) {
    const Xyz x = srgb_to_xyz(r, 0.5, 1 - r);
    const Xyz y = lab_to_xyz(xyz_to_lab(x));
    EXPECT_NEAR(x.x, y.x, 1e-12);
    EXPECT_NEAR(x.y, y.y, 1e-12);
    EXPECT_NEAR(x.z, y.z, 1e-12);
    double rr, gg, bb;
    xyz_to_srgb(x, &rr, &gg, &bb);
    EXPECT_NEAR(rr, r, 1e-6);
    EXPECT_NEAR(gg, 0.5, 1e-6);
    EXPECT_NEAR(bb, 1 - r, 1e-6);
  }
}

TEST(Colour, DeltaEIsAMetricAndOpacityWeights) {
  const Luv a = srgb_to_luv(0.2, 0.4, 0.6), b = srgb_to_luv(0.9, 0.1, 0.3);
  EXPECT_EQ(delta_e(a, a), 0.0);
  EXPECT_EQ(delta_e(a, b), delta_e(b, a));
  EXPECT_GT(delta_e(a, b), 10.0);
  // Opacity 0 is black whatever the colour; opacity 1 is the colour itself.
  const Luv clear = opacity_weighted_luv({0.9f, 0.8f, 0.7f, 0.0f});
  EXPECT_EQ(luv_magnitude(clear), 0.0);
  const Luv full = opacity_weighted_luv({0.9f, 0.8f, 0.7f, 1.0f});
  const Luv same = srgb_to_luv(0.9f, 0.8f, 0.7f);
  EXPECT_EQ(delta_e(full, same), 0.0);
  const Luv half = opacity_weighted_luv({0.9f, 0.8f, 0.7f, 0.5f});
  EXPECT_LT(half.l, full.l);
  EXPECT_GT(half.l, 0.0);
}

// A file as ParaView's "Export presets" writes it: a list of preset objects.
constexpr char kParaViewFile[] = R"([
  {
    "ColorSpace" : "RGB",
    "Creator" : "Ramp, hand-written for this test",
    "Name" : "test-ramp",
    "NanColor" : [ 1, 1, 0 ],
    "Points" : [ 0, 0, 0.5, 0, 100, 1, 0.5, 0, 200, 1, 0.25, 0, 300, 0, 0.5, 1, 400, 1, 0.5, 0 ],
    "RGBPoints" : [ 0, 0, 0, 0, 100, 1, 0.5, 0, 400, 1, 1, 1 ]
  },
  {
    "ColorSpace" : "RGB",
    "Name" : "second-ignored",
    "RGBPoints" : [ 0, 1, 0, 0, 1, 1, 0, 0 ]
  }
])";

TEST(TransferFunction, ParsesParaViewPresetFile) {
  TempDir dir;
  const std::string path = dir.write("ramp.json", kParaViewFile);
  auto tf = TransferFunction::LoadParaView(path);
  ASSERT_TRUE(tf.ok()) << tf.status().ToString();
  EXPECT_EQ(tf->name(), "test-ramp");
  EXPECT_EQ(tf->domain_min(), 0);
  EXPECT_EQ(tf->domain_max(), 400);
  // Colour: linear in RGB between points; clamped outside.
  Rgba c = tf->sample(50);
  EXPECT_FLOAT_EQ(c.r, 0.5f);
  EXPECT_FLOAT_EQ(c.g, 0.25f);
  EXPECT_FLOAT_EQ(c.b, 0.0f);
  c = tf->sample(250);
  EXPECT_FLOAT_EQ(c.r, 1.0f);
  EXPECT_FLOAT_EQ(c.g, 0.75f);
  EXPECT_FLOAT_EQ(c.b, 0.5f);
  EXPECT_FLOAT_EQ(tf->sample(-1000).r, 0.0f);
  EXPECT_FLOAT_EQ(tf->sample(1e9).b, 1.0f);
  // Opacity: linear on [0, 100].
  EXPECT_FLOAT_EQ(tf->sample(25).a, 0.25f);
  EXPECT_FLOAT_EQ(tf->sample(100).a, 1.0f);
  // Midpoint 0.25 on [200, 300]: half way (0.5) reached a quarter of the way in.
  EXPECT_NEAR(tf->sample(225).a, 0.5, 1e-6);
  EXPECT_NEAR(tf->sample(212.5).a, 0.75, 1e-6);
  // Sharpness 1 on [300, 400]: a step at the midpoint.
  EXPECT_FLOAT_EQ(tf->sample(349).a, 0.0f);
  EXPECT_FLOAT_EQ(tf->sample(351).a, 1.0f);
  EXPECT_FLOAT_EQ(tf->sample(500).a, 1.0f);
}

TEST(TransferFunction, SharpnessBetweenIsMonotoneAndBounded) {
  auto tf = TransferFunction::ParseParaView(
      R"({"RGBPoints":[0,1,1,1,1,1,1,1],"Points":[0,0.2,0.5,0.5,1,0.8,0.5,0]})", "inline");
  ASSERT_TRUE(tf.ok()) << tf.status().ToString();
  double prev = 0;
  for (int i = 0; i <= 100; ++i) {
    const double a = tf->sample(i / 100.0).a;
    EXPECT_GE(a, 0.2f - 1e-7);
    EXPECT_LE(a, 0.8f + 1e-7);
    EXPECT_GE(a, prev - 1e-7);
    prev = a;
  }
  EXPECT_NEAR(tf->sample(0.5).a, 0.5, 1e-6);
}

TEST(TransferFunction, SingleObjectAndDefaultOpacityRamp) {
  auto tf = TransferFunction::ParseParaView(R"({"RGBPoints":[10,0,0,1, 20,1,0,0]})", "inline");
  ASSERT_TRUE(tf.ok()) << tf.status().ToString();
  EXPECT_FLOAT_EQ(tf->sample(10).a, 0.0f);
  EXPECT_FLOAT_EQ(tf->sample(15).a, 0.5f);
  EXPECT_FLOAT_EQ(tf->sample(20).a, 1.0f);
}

TEST(TransferFunction, DivergingCoolToWarmHasWhiteMiddle) {
  // ParaView's classic two-point "Cool to Warm".
  auto tf = TransferFunction::ParseParaView(
      R"([{"ColorSpace":"Diverging","Name":"Cool to Warm",
           "RGBPoints":[-1,0.23137254902,0.298039215686,0.752941176471,
                         1,0.705882352941,0.0156862745098,0.149019607843]}])",
      "inline");
  ASSERT_TRUE(tf.ok()) << tf.status().ToString();
  const Rgba mid = tf->sample(0);
  EXPECT_NEAR(mid.r, 0.865, 0.01);
  EXPECT_NEAR(mid.g, 0.865, 0.01);
  EXPECT_NEAR(mid.b, 0.865, 0.01);
  const Rgba lo = tf->sample(-1);
  EXPECT_NEAR(lo.b, 0.752941176471, 1e-6);
}

TEST(TransferFunction, HsvTakesTheShortWayRound) {
  auto tf = TransferFunction::ParseParaView(
      R"({"ColorSpace":"HSV","RGBPoints":[0,1,0,0, 1,0,0,1]})", "inline");
  ASSERT_TRUE(tf.ok());
  const Rgba m = tf->sample(0.5);  // red -> blue through magenta
  EXPECT_NEAR(m.r, 1.0, 1e-6);
  EXPECT_NEAR(m.g, 0.0, 1e-6);
  EXPECT_NEAR(m.b, 1.0, 1e-6);
}

TEST(TransferFunction, LabInterpolationEndsExactly) {
  auto tf = TransferFunction::ParseParaView(
      R"({"ColorSpace":"Lab","RGBPoints":[0,0.1,0.2,0.3, 1,0.9,0.8,0.1]})", "inline");
  ASSERT_TRUE(tf.ok());
  EXPECT_NEAR(tf->sample(0).g, 0.2, 1e-6);
  EXPECT_NEAR(tf->sample(1).b, 0.1, 1e-6);
  const Rgba m = tf->sample(0.5);
  EXPECT_GT(m.r, 0.1);
  EXPECT_LT(m.r, 0.9);
}

TEST(TransferFunction, TableSamplesEvenlyIncludingEnds) {
  auto tf = TransferFunction::Preset("ct-skin-bone");
  ASSERT_TRUE(tf.ok());
  const auto t = tf->table(4096, -1024, 3071);
  ASSERT_EQ(t.size(), 4096u);
  const Rgba a = tf->sample(-1024), b = tf->sample(3071);
  EXPECT_EQ(t.front().a, a.a);
  EXPECT_EQ(t.back().r, b.r);
  const double x = -1024 + (3071.0 + 1024) * 1000 / 4095;
  EXPECT_EQ(t[1000].a, tf->sample(x).a);
  EXPECT_EQ(tf->table(1, 5, 9).size(), 1u);
}

TEST(TransferFunction, BadFilesGiveClearErrors) {
  TempDir dir;
  struct Case {
    const char* text;
    const char* expect;  // a substring of the message
  } cases[] = {
      {"{not json", "not valid JSON (parse error at line 1, column 3"},
      {"[]", "empty"},
      {"42", "expected a ParaView preset"},
      {R"({"Name":"x"})", "RGBPoints"},
      {R"({"RGBPoints":[0,1,1]})", "multiple of 4"},
      {R"({"RGBPoints":[0,1,1,"a"]})", "not a number"},
      {R"({"RGBPoints":[0,1.5,1,1]})", "outside [0, 1]"},
      {R"({"RGBPoints":[0,1,1,1],"Points":[0,2,0.5,0]})", "opacity"},
      {R"({"RGBPoints":[0,1,1,1],"Points":[0,1,0.5]})", "Points"},
      {R"({"RGBPoints":[0,1,1,1],"ColorSpace":"XYZ"})", "ColorSpace"},
      {R"({"RGBPoints":{"a":1}})", "not an array"},
  };
  for (const auto& c : cases) {
    const std::string path = dir.write("bad.json", c.text);
    auto tf = TransferFunction::Load(path);
    ASSERT_FALSE(tf.ok()) << c.text;
    EXPECT_TRUE(tf.status().IsInvalidArgument()) << c.text;
    EXPECT_NE(tf.status().message().find(c.expect), std::string::npos)
        << c.text << " -> " << tf.status().message();
    EXPECT_NE(tf.status().message().find(path), std::string::npos) << "names the file";
    EXPECT_EQ(tf.status().message().find("json.exception"), std::string::npos) << "the library's tag";
  }
  auto missing = TransferFunction::Load((dir.path() / "nope.json").string());
  ASSERT_FALSE(missing.ok());
  EXPECT_TRUE(missing.status().IsNotFound());
  EXPECT_NE(missing.status().message().find("ct-bone"), std::string::npos) << "lists presets";
  auto is_dir = TransferFunction::Load(dir.path().string());
  EXPECT_FALSE(is_dir.ok());
}

TEST(TransferFunction, PresetsByNameAndAliasFromAnyDirectory) {
  const auto names = TransferFunction::preset_names();
  ASSERT_EQ(names.size(), 3u);
  for (const auto& n : names) {
    auto tf = TransferFunction::Load(n);
    ASSERT_TRUE(tf.ok()) << n << ": " << tf.status().ToString();
    EXPECT_EQ(tf->name(), n);
  }
  auto bone = TransferFunction::Load("bone");
  ASSERT_TRUE(bone.ok());
  EXPECT_EQ(bone->name(), "ct-bone");
  EXPECT_EQ(TransferFunction::Load("skin")->name(), "ct-skin-bone");
  EXPECT_TRUE(TransferFunction::Preset("nonesuch").status().IsNotFound());
}

// What the viewer's editor saves (ToParaView) reads back to the same function: every
// preset, and points with odd midpoints, sharpness and values that print long.
TEST(TransferFunction, SavedParaViewJsonReadsBackTheSameFunction) {
  std::vector<TransferFunction> tfs;
  for (const std::string& name : TransferFunction::preset_names()) {
    auto tf = TransferFunction::Preset(name);
    ASSERT_TRUE(tf.ok()) << name;
    tfs.push_back(*tf);
  }
  for (auto space : {TransferFunction::ColourSpace::kRgb, TransferFunction::ColourSpace::kHsv,
                     TransferFunction::ColourSpace::kLab, TransferFunction::ColourSpace::kDiverging,
                     TransferFunction::ColourSpace::kStep}) {
    auto tf = TransferFunction::FromPoints({{-1024.125, 0.1, 0.2, 0.3}, {1.0 / 3, 0.9, 0.05, 0.7}, {2986, 1, 1, 0}},
                                           {{-1000, 0, 0.5, 0}, {0.1 + 0.2, 0.3333333333333333, 0.25, 0.75},
                                            {2900, 1, 0.5, 1}},
                                           space, "odd points");
    ASSERT_TRUE(tf.ok()) << tf.status().ToString();
    tfs.push_back(*tf);
  }
  for (const TransferFunction& tf : tfs) {
    const std::string json = tf.ToParaView();
    auto back = TransferFunction::ParseParaView(json, "saved");
    ASSERT_TRUE(back.ok()) << back.status().ToString() << "\n" << json;
    EXPECT_EQ(back->name(), tf.name());
    EXPECT_EQ(back->colour_space(), tf.colour_space()) << json;
    ASSERT_EQ(back->colour_points().size(), tf.colour_points().size());
    for (size_t i = 0; i < tf.colour_points().size(); ++i) {
      const auto &a = tf.colour_points()[i], &b = back->colour_points()[i];
      EXPECT_TRUE(a.x == b.x && a.r == b.r && a.g == b.g && a.b == b.b) << tf.name() << " colour point " << i;
    }
    ASSERT_EQ(back->opacity_points().size(), tf.opacity_points().size());
    for (size_t i = 0; i < tf.opacity_points().size(); ++i) {
      const auto &a = tf.opacity_points()[i], &b = back->opacity_points()[i];
      EXPECT_TRUE(a.x == b.x && a.opacity == b.opacity && a.midpoint == b.midpoint && a.sharpness == b.sharpness)
          << tf.name() << " opacity point " << i;
    }
    for (double v = tf.domain_min(); v <= tf.domain_max(); v += (tf.domain_max() - tf.domain_min()) / 97) {
      const Rgba x = tf.sample(v), y = back->sample(v);
      EXPECT_TRUE(x.r == y.r && x.g == y.g && x.b == y.b && x.a == y.a) << tf.name() << " at " << v;
    }
  }
}

TEST(TransferFunction, PresetsLookLikeTheirMaterials) {
  auto bone = *TransferFunction::Preset("ct-bone");
  EXPECT_EQ(bone.sample(-1000).a, 0.0f);  // air
  EXPECT_EQ(bone.sample(40).a, 0.0f);     // soft tissue
  EXPECT_GT(bone.sample(300).a, 0.8f);    // bone: opaque
  EXPECT_EQ(bone.sample(1200).a, 1.0f);
  const Rgba ivory = bone.sample(1000);
  EXPECT_GT(ivory.r, 0.95f);
  EXPECT_GT(ivory.g, 0.9f);
  EXPECT_GT(ivory.r, ivory.b);

  auto skin = *TransferFunction::Preset("ct-skin-bone");
  const Rgba s = skin.sample(-300);
  EXPECT_GT(s.a, 0.05f);
  EXPECT_LT(s.a, 0.3f);  // translucent
  EXPECT_GT(s.r, s.g);
  EXPECT_GT(s.g, s.b);   // skin tone
  EXPECT_EQ(skin.sample(40).a, 0.0f);
  EXPECT_GT(skin.sample(400).a, 0.9f);

  auto mri = *TransferFunction::Preset("mri");
  EXPECT_EQ(mri.sample(10).a, 0.0f);  // background
  EXPECT_GT(mri.sample(110).a, mri.sample(70).a);
}

TEST(TransferFunction, SourceTreePresetFilesMatchTheCompiledIn) {
  for (const auto& n : TransferFunction::preset_names()) {
    const std::string path = std::string(VOLTREE_SOURCE_DIR) + "/presets/" + n + ".json";
    std::ifstream in(path, std::ios::binary);
    ASSERT_TRUE(in) << path;
    std::ostringstream text;
    text << in.rdbuf();
    EXPECT_EQ(text.str(), *TransferFunction::preset_json(n)) << path;
    auto from_file = TransferFunction::LoadParaView(path);
    ASSERT_TRUE(from_file.ok());
    EXPECT_EQ(from_file->table(300, -2000, 4000)[123].a,
              TransferFunction::Preset(n)->table(300, -2000, 4000)[123].a);
  }
}

// ---- ParaView's colours, against VTK's own formulas ------------------------------------
// An independent transcription of vtkMath's RGB<->Lab (its rounded constants) and of
// vtkColorTransferFunction's Lab and Diverging interpolation, the reference ParaView users
// see. Our conversions use the exact sRGB/D65 constants, so small differences remain.
namespace vtk_reference {

void rgb_to_lab(const double rgb[3], double lab[3]) {
  double c[3];
  for (int k = 0; k < 3; ++k) {
    c[k] = rgb[k] > 0.04045 ? std::pow((rgb[k] + 0.055) / 1.055, 2.4) : rgb[k] / 12.92;
  }
  const double x = (c[0] * 0.4124 + c[1] * 0.3576 + c[2] * 0.1805) / 0.9505;
  const double y = (c[0] * 0.2126 + c[1] * 0.7152 + c[2] * 0.0722) / 1.000;
  const double z = (c[0] * 0.0193 + c[1] * 0.1192 + c[2] * 0.9505) / 1.089;
  auto f = [](double v) { return v > 0.008856 ? std::cbrt(v) : 7.787 * v + 16.0 / 116.0; };
  lab[0] = 116 * f(y) - 16;
  lab[1] = 500 * (f(x) - f(y));
  lab[2] = 200 * (f(y) - f(z));
}

void lab_to_rgb(const double lab[3], double rgb[3]) {
  const double fy = (lab[0] + 16) / 116, fx = lab[1] / 500 + fy, fz = fy - lab[2] / 200;
  auto g = [](double v) { return v * v * v > 0.008856 ? v * v * v : (v - 16.0 / 116.0) / 7.787; };
  const double x = 0.9505 * g(fx), y = 1.000 * g(fy), z = 1.089 * g(fz);
  rgb[0] = x * 3.2406 + y * -1.5372 + z * -0.4986;
  rgb[1] = x * -0.9689 + y * 1.8758 + z * 0.0415;
  rgb[2] = x * 0.0557 + y * -0.2040 + z * 1.0570;
  for (int k = 0; k < 3; ++k) {
    rgb[k] = rgb[k] > 0.0031308 ? 1.055 * std::pow(rgb[k], 1 / 2.4) - 0.055 : 12.92 * rgb[k];
  }
  const double m = std::max({rgb[0], rgb[1], rgb[2]});
  for (int k = 0; k < 3; ++k) {
    if (m > 1) rgb[k] /= m;
    if (rgb[k] < 0) rgb[k] = 0;
  }
}

void lab_interpolate(double t, const double a[3], const double b[3], double out[3]) {
  double la[3], lb[3], l[3];
  rgb_to_lab(a, la);
  rgb_to_lab(b, lb);
  for (int k = 0; k < 3; ++k) l[k] = (1 - t) * la[k] + t * lb[k];
  lab_to_rgb(l, out);
}

void to_msh(const double lab[3], double msh[3]) {
  msh[0] = std::sqrt(lab[0] * lab[0] + lab[1] * lab[1] + lab[2] * lab[2]);
  msh[1] = msh[0] > 0.001 ? std::acos(lab[0] / msh[0]) : 0;
  msh[2] = msh[1] > 0.001 ? std::atan2(lab[2], lab[1]) : 0;
}

double angle_diff(double a, double b) {
  double d = std::fabs(a - b);
  while (d >= 2 * M_PI) d -= 2 * M_PI;
  return d > M_PI ? 2 * M_PI - d : d;
}

double adjust_hue(const double msh[3], double unsat_m) {
  if (msh[0] >= unsat_m - 0.1) return msh[2];
  const double spin = msh[1] * std::sqrt(unsat_m * unsat_m - msh[0] * msh[0]) /
                      (msh[0] * std::sin(msh[1]));
  return msh[2] > -0.3 * M_PI ? msh[2] + spin : msh[2] - spin;
}

void diverging(double s, const double rgb1[3], const double rgb2[3], double out[3]) {
  double lab1[3], lab2[3], m1[3], m2[3];
  rgb_to_lab(rgb1, lab1);
  rgb_to_lab(rgb2, lab2);
  to_msh(lab1, m1);
  to_msh(lab2, m2);
  if (m1[1] > 0.05 && m2[1] > 0.05 && angle_diff(m1[2], m2[2]) > 0.33 * M_PI) {
    const double mid = std::max({m1[0], m2[0], 88.0});
    if (s < 0.5) {
      m2[0] = mid, m2[1] = 0, m2[2] = 0;
      s = 2 * s;
    } else {
      m1[0] = mid, m1[1] = 0, m1[2] = 0;
      s = 2 * s - 1;
    }
  }
  if (m1[1] < 0.05 && m2[1] > 0.05) m1[2] = adjust_hue(m2, m1[0]);
  else if (m2[1] < 0.05 && m1[1] > 0.05) m2[2] = adjust_hue(m1, m2[0]);
  double m[3], lab[3];
  for (int k = 0; k < 3; ++k) m[k] = (1 - s) * m1[k] + s * m2[k];
  lab[0] = m[0] * std::cos(m[1]);
  lab[1] = m[0] * std::sin(m[1]) * std::cos(m[2]);
  lab[2] = m[0] * std::sin(m[1]) * std::sin(m[2]);
  lab_to_rgb(lab, out);
}

}  // namespace vtk_reference

// The largest channel difference between our preset sampling and VTK's, over pairs of
// end colours and 21 points between them.
double worst_against_vtk(const std::string& space,
                         const std::vector<std::array<double, 6>>& pairs) {
  double worst = 0;
  for (const auto& p : pairs) {
    char json[512];
    std::snprintf(json, sizeof json,
                  R"({"ColorSpace":"%s","RGBPoints":[0,%.17g,%.17g,%.17g, 1,%.17g,%.17g,%.17g]})",
                  space.c_str(), p[0], p[1], p[2], p[3], p[4], p[5]);
    auto tf = TransferFunction::ParseParaView(json, "inline");
    EXPECT_TRUE(tf.ok()) << tf.status().ToString();
    if (!tf.ok()) return 1;
    for (int i = 0; i <= 20; ++i) {
      const double t = i / 20.0;
      double ref[3];
      if (space == "Lab") vtk_reference::lab_interpolate(t, &p[0], &p[3], ref);
      else vtk_reference::diverging(t, &p[0], &p[3], ref);
      const Rgba got = tf->sample(t);
      const double d = std::max({std::fabs(got.r - ref[0]), std::fabs(got.g - ref[1]),
                                 std::fabs(got.b - ref[2])});
      if (d > 1.0 / 255 && d > worst) std::printf("%s %s t=%.2f: ours %.4f %.4f %.4f, VTK %.4f %.4f %.4f\n",
                                 space.c_str(), json, t, got.r, got.g, got.b, ref[0], ref[1], ref[2]);
      worst = std::max(worst, d);
    }
  }
  return worst;
}

std::vector<std::array<double, 6>> colour_pairs() {
  std::vector<std::array<double, 6>> pairs = {
      {0, 0, 1, 0, 1, 0},                 // blue to green: far out of gamut in between
      {1, 0, 0, 0, 0, 1},                 // red to blue
      {0.231, 0.298, 0.753, 0.706, 0.016, 0.149},  // Cool to Warm
      {0.9, 0.1, 0.1, 0.5, 0.5, 0.5},     // saturated to grey (hue spin)
      {0.5, 0.2, 0.9, 0.8, 0.8, 0.8},     // purple to light grey: the -0.3π rule
  };
  std::mt19937 r(2007);
  std::uniform_real_distribution<double> u(0, 1);
  for (int i = 0; i < 200; ++i) pairs.push_back({u(r), u(r), u(r), u(r), u(r), u(r)});
  return pairs;
}

TEST(TransferFunction, LabAndDivergingMatchVtk) {
  const auto pairs = colour_pairs();
  const double lab = worst_against_vtk("Lab", pairs);
  const double div = worst_against_vtk("Diverging", pairs);
  std::printf("worst channel difference against VTK: Lab %.4f (%.1f/255), Diverging %.4f (%.1f/255)\n",
              lab, lab * 255, div, div * 255);
  EXPECT_LE(lab, 1.0 / 255);
  EXPECT_LE(div, 1.0 / 255);
}

}  // namespace
}  // namespace voltree
