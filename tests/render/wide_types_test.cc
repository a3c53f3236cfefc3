// The voxel types added after the first four (i8, u32, i32, f64) end to end through the
// built `voltree`: a crop of the CT sample mapped onto each type by an order-preserving
// affine map, imported, exported bit for bit, and rendered under the transfer function
// mapped the same way. The image must be the one the i16 store of the same values gives
// under the original transfer function: the texels of these types are converted at upload
// through the store's value range (brick_pool.h), and a conversion that lost the values'
// precision (f64 values near 1e6 that differ by 1e-3, a naive float cast) or put them in the
// wrong place on the transfer function would show.
#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "render/image.h"
#include "render_test_util.h"
#include "storage/voxel.h"

namespace voltree::render {
namespace {

using testing::run_voltree;

constexpr int kW = 96, kH = 96, kD = 48;

// The CT sample's i16 values in a kW x kH x kD box from (80, 80, 30); empty when missing.
std::vector<int16_t> ct_box() {
  std::FILE* f = std::fopen((std::string(VOLTREE_SOURCE_DIR) + "/data/samples/cranium.raw").c_str(), "rb");
  std::vector<int16_t> all(256 * 256 * 108);
  const bool whole = f && std::fread(all.data(), 2, all.size(), f) == all.size();
  if (f) std::fclose(f);
  if (!whole) return {};
  std::vector<int16_t> box;
  for (int z = 0; z < kD; ++z)
    for (int y = 0; y < kH; ++y)
      for (int x = 0; x < kW; ++x) box.push_back(all[(static_cast<size_t>(30 + z) * 256 + 80 + y) * 256 + 80 + x]);
  return box;
}

template <typename T>
void write_values(const std::string& path, const std::vector<T>& v) {
  std::ofstream f(path, std::ios::binary);
  f.write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(v.size() * sizeof(T)));
}

std::string read_bytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

// The ct-bone preset with every value point x taken to a * x + c: a ParaView preset file.
std::string write_tf(const std::string& path, double a, double c) {
  const double rgb[][4] = {{-1024, 0.55, 0.25, 0.15}, {150, 0.80, 0.60, 0.45}, {300, 0.93, 0.88, 0.78},
                           {600, 0.97, 0.94, 0.86},   {1500, 1.0, 0.99, 0.96},  {3071, 1, 1, 1}};
  const double alpha[][2] = {{-1024, 0}, {150, 0}, {300, 0.85}, {500, 1}, {3071, 1}};
  nlohmann::json p;
  p["Name"] = "mapped";
  p["ColorSpace"] = "RGB";
  for (const auto& r : rgb)
    for (double v : {a * r[0] + c, r[1], r[2], r[3]}) p["RGBPoints"].push_back(v);
  for (const auto& o : alpha)
    for (double v : {a * o[0] + c, o[1], 0.5, 0.0}) p["Points"].push_back(v);
  std::ofstream(path) << nlohmann::json::array({p}).dump(1);
  return path;
}

struct Rendered {
  int code = -1;
  std::string err, png;
};

// Imports RAW (type `type`) as STORE, checks that export gives RAW back byte for byte, and
// renders it under TF.
Rendered import_export_render(const std::string& dir, const std::string& name, const std::string& type,
                              const std::string& tf) {
  const std::string raw = dir + "/" + name + ".raw", store = dir + "/" + name + ".voltree";
  const std::string dims = " --dims " + std::to_string(kW) + "x" + std::to_string(kH) + "x" + std::to_string(kD);
  auto im = run_voltree("import " + raw + dims + " --type " + type + " --block 16 -q -o " + store);
  EXPECT_EQ(im.code, 0) << name << ": " << im.err;
  auto ex = run_voltree("export " + store + " -q -o " + dir + "/" + name + ".back.raw");
  EXPECT_EQ(ex.code, 0) << name << ": " << ex.err;
  EXPECT_TRUE(read_bytes(raw) == read_bytes(dir + "/" + name + ".back.raw")) << name << ": export differs";
  // Every node decodes to its record (range, mean), and the histogram reads from the tables.
  auto vf = run_voltree("verify " + store);
  EXPECT_EQ(vf.code, 0) << name << ": " << vf.out << vf.err;
  auto hist = run_voltree("hist " + store + " --json");
  EXPECT_EQ(hist.code, 0) << name << ": " << hist.err;
  auto info = run_voltree("info " + store + " --json");
  EXPECT_EQ(info.code, 0) << info.err;
  auto j = nlohmann::json::parse(info.out, nullptr, false);
  EXPECT_FALSE(j.is_discarded());
  if (!j.is_discarded()) {
    EXPECT_EQ(j["type"], type) << name;
  }
  Rendered r;
  r.png = dir + "/" + name + ".png";
  auto rd = run_voltree("render " + store + " --tf " + tf + " --budget 0 --view 30,20,1 --size 96x96 -o " + r.png);
  r.code = rd.code;
  r.err = rd.err;
  return r;
}

// Renders `base` (i16, under ct-bone mapped by a0, c0) and `mapped` (type T, the same values
// taken to a * v + c, under the transfer function mapped the same way) and compares them.
template <typename T>
void check_type(const std::string& type, const std::vector<int16_t>& base, double a0, double c0,
                double a, double c) {
  testing::TempDir dir;
  write_values(dir.path + "/base.raw", base);
  std::vector<T> mapped(base.size());
  for (size_t i = 0; i < base.size(); ++i) mapped[i] = static_cast<T>(a * base[i] + c);
  write_values(dir.path + "/" + type + ".raw", mapped);
  const Rendered want = import_export_render(dir.path, "base", "i16", write_tf(dir.path + "/base.json", a0, c0));
  ASSERT_EQ(want.code, 0) << want.err;
  const Rendered got =
      import_export_render(dir.path, type, type, write_tf(dir.path + "/" + type + ".json", a * a0, a * c0 + c));
  ASSERT_EQ(got.code, 0) << type << ": " << got.err;
  auto diff = run_voltree("diff " + want.png + " " + got.png + " --json");
  ASSERT_EQ(diff.code, 0) << diff.err;
  auto dj = nlohmann::json::parse(diff.out);
  EXPECT_LE(dj["pct_ge_6"].get<double>(), 0.2) << type << ": " << diff.out;
  EXPECT_LT(dj["mean"].get<double>(), 0.3) << type << ": " << diff.out;
  // Not a blank image against a blank one: the bone is there.
  auto img = read_png(got.png);
  ASSERT_TRUE(img.ok());
  int bright = 0;
  for (int y = 0; y < img->height; ++y)
    for (int x = 0; x < img->width; ++x) bright += img->pixel(x, y)[0] > 120;
  EXPECT_GT(bright, img->width * img->height / 20) << type;
}

TEST(WideTypes, EachTypeExportsBitForBitAndRendersAsTheI16StoreOfTheSameValues) {
  const std::vector<int16_t> ct = ct_box();
  ASSERT_FALSE(ct.empty()) << "run scripts/fetch-samples.sh";
  // u32 and i32 over nearly their whole range (65536 per HU), f64 near 1e6 (1e-3 per HU:
  // float's step there is 0.06, 60 HU; the conversion through the range keeps 1e-3 apart).
  check_type<uint32_t>("u32", ct, 1, 0, 65536.0, 2147483648.0);
  check_type<int32_t>("i32", ct, 1, 0, 65536.0, 0.0);
  check_type<double>("f64", ct, 1, 0, 1e-3, 1e6);
  // i8: the CT at 32 HU per step, -1024 HU -> -128; the base is the i16 store of the same
  // values, under ct-bone taken to those units.
  std::vector<int16_t> coarse(ct.size());
  for (size_t i = 0; i < ct.size(); ++i)
    coarse[i] = static_cast<int16_t>(std::clamp((ct[i] + 1024) / 32 - 128, -128, 127));
  check_type<int8_t>("i8", coarse, 1.0 / 32, 1024.0 / 32 - 128, 1.0, 0.0);
}

}  // namespace
}  // namespace voltree::render
