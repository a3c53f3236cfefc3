// voltree hist: the value histogram from the summary tables equals the histogram of the
// voxels themselves (quantised by the store's own quantiser), and its PNG draws the TF.
#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <nlohmann/json.hpp>
#include <vector>

#include "integration/daemon_harness.h"
#include "render/image.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace voltree {
namespace {

using namespace testing_daemon;

std::vector<int16_t> ct_voxels() {
  std::ifstream f(samples_dir() + "/cranium.raw", std::ios::binary);
  std::vector<int16_t> v(256 * 256 * 108);
  f.read(reinterpret_cast<char*>(v.data()), static_cast<std::streamsize>(v.size() * 2));
  return f ? v : std::vector<int16_t>{};
}

TEST(Hist, LeafLevelCountsEveryVoxelAsTheVoxelsDo) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  auto st = Store::Open(store);
  ASSERT_TRUE(st.ok()) << st.status().ToString();
  const Quantizer& q = (*st)->meta().quantizer;
  const std::vector<int16_t> voxels = ct_voxels();
  ASSERT_FALSE(voxels.empty());
  std::vector<uint64_t> expected(256, 0);
  for (int16_t v : voxels) expected[q.quantize(v)]++;

  int rc = 0;
  const int leaf = (*st)->layout().leaf_level();
  auto out = capture(voltree_bin() + " hist " + store + " --json --level " + std::to_string(leaf), &rc);
  ASSERT_EQ(rc, 0) << out;
  auto j = nlohmann::json::parse(out);
  EXPECT_EQ(j["level"], leaf);
  EXPECT_EQ(j["voxels"].get<uint64_t>(), voxels.size());
  ASSERT_EQ(j["levels"].size(), 256u);
  for (int k = 0; k < 256; ++k) EXPECT_EQ(j["levels"][k]["count"].get<uint64_t>(), expected[k]) << "level " << k;
  double binned = 0;
  for (const auto& b : j["bins"]) binned += b["count"].get<double>();
  EXPECT_EQ(binned, static_cast<double>(voxels.size())) << "every level lands in a bin";
  EXPECT_DOUBLE_EQ(j["range"][0].get<double>(), -1024);
  EXPECT_DOUBLE_EQ(j["range"][1].get<double>(), 2986);

  // The root alone: one node histogram over the 1/8-resolution volume.
  out = capture(voltree_bin() + " hist " + store + " --json --level 0", &rc);
  ASSERT_EQ(rc, 0) << out;
  j = nlohmann::json::parse(out);
  EXPECT_EQ(j["nodes"], 1);
  EXPECT_EQ(j["voxels"].get<uint64_t>(), 32u * 32u * 14u);
}

TEST(Hist, PngDrawsTheTransferFunctionsColours) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  TempDir dir;
  int rc = 0;
  auto out = capture(voltree_bin() + " hist " + store + " --tf ct-bone -o " + (dir / "h.png"), &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_NE(out.find("every voxel"), std::string::npos) << out;
  auto im = render::read_png(dir / "h.png");
  ASSERT_TRUE(im.ok()) << im.status().ToString();
  ASSERT_EQ(im->width, 800);
  auto tf = TransferFunction::Load("ct-bone");
  ASSERT_TRUE(tf.ok());
  // The colour bar: 760 columns from x = 20 over -1024..2986, rows 262..281.
  for (int x : {0, 190, 380, 570, 759}) {
    const Rgba c = tf->sample(-1024 + 4010.0 * (x + 0.5) / 760);
    const uint8_t* p = im->pixel(20 + x, 270);
    EXPECT_NEAR(p[0], c.r * 255, 1) << x;
    EXPECT_NEAR(p[1], c.g * 255, 1) << x;
    EXPECT_NEAR(p[2], c.b * 255, 1) << x;
  }
}

// `voxels` written as DIR/NAME.raw and imported (16³ blocks) as DIR/NAME.voltree; the store's path.
template <typename T>
std::string import_voxels(const TempDir& dir, const std::string& name, const std::vector<T>& voxels,
                          const std::string& dims, const std::string& type) {
  {
    std::ofstream f(dir / (name + ".raw"), std::ios::binary);
    f.write(reinterpret_cast<const char*>(voxels.data()), static_cast<std::streamsize>(voxels.size() * sizeof(T)));
  }
  int rc = 0;
  const std::string store = dir / (name + ".voltree");
  auto out = capture(voltree_bin() + " import " + (dir / (name + ".raw")) + " --dims " + dims + " --type " + type +
                         " --block 16 -q -o " + store + " 2>&1",
                     &rc);
  EXPECT_EQ(rc, 0) << out;
  return rc == 0 ? store : "";
}

// A volume of one value: its range is that value (not value..value+1), and every voxel lands
// in the middle bin.
TEST(Hist, AConstantVolumeShowsItsOneValueInTheMiddleBin) {
  TempDir dir;
  const std::string store = import_voxels(dir, "c", std::vector<uint8_t>(24 * 24 * 24, 7), "24x24x24", "u8");
  ASSERT_FALSE(store.empty());
  int rc = 0;
  auto out = capture(voltree_bin() + " hist " + store + " --json --bins 5", &rc);
  ASSERT_EQ(rc, 0) << out;
  auto j = nlohmann::json::parse(out);
  EXPECT_DOUBLE_EQ(j["range"][0].get<double>(), 7);
  EXPECT_DOUBLE_EQ(j["range"][1].get<double>(), 7);
  ASSERT_EQ(j["bins"].size(), 5u);
  for (int b = 0; b < 5; ++b) {
    EXPECT_EQ(j["bins"][b]["count"].get<double>(), b == 2 ? j["voxels"].get<double>() : 0.0) << "bin " << b;
  }
  EXPECT_LT(j["bins"][2]["lo"].get<double>(), 7);
  EXPECT_GT(j["bins"][2]["hi"].get<double>(), 7);
  out = capture(voltree_bin() + " hist " + store, &rc);
  ASSERT_EQ(rc, 0) << out;
  EXPECT_NE(out.find("values 7..7\n"), std::string::npos) << out;
}

// Values near ±DBL_MAX: hi − lo overflows, the bins' bounds must not.
TEST(Hist, ValuesNearTheLargestDoublesGiveFiniteBins) {
  TempDir dir;
  std::vector<double> v(10 * 10 * 10, 0.0);
  v[0] = 1e308, v[1] = -1e308;
  const std::string store = import_voxels(dir, "big", v, "10x10x10", "f64");
  ASSERT_FALSE(store.empty());
  int rc = 0;
  auto out = capture(voltree_bin() + " hist " + store + " --json --bins 3", &rc);
  ASSERT_EQ(rc, 0) << out;
  auto j = nlohmann::json::parse(out);
  ASSERT_EQ(j["bins"].size(), 3u);
  double counted = 0;
  for (const auto& b : j["bins"]) {
    ASSERT_TRUE(b["lo"].is_number() && b["hi"].is_number()) << b.dump();
    EXPECT_TRUE(std::isfinite(b["lo"].get<double>()) && std::isfinite(b["hi"].get<double>())) << b.dump();
    counted += b["count"].get<double>();
  }
  EXPECT_DOUBLE_EQ(j["bins"][0]["lo"].get<double>(), -1e308);
  EXPECT_DOUBLE_EQ(j["bins"][2]["hi"].get<double>(), 1e308);
  EXPECT_EQ(counted, 1000.0);
}

TEST(Hist, BadArgumentsAreOneLine) {
  const std::string store = ct_store(32);
  ASSERT_FALSE(store.empty());
  int rc = 0;
  auto out = capture(voltree_bin() + " hist " + store + " --level 9 2>&1", &rc);
  EXPECT_EQ(rc, 1);
  EXPECT_NE(out.find("levels 0..3"), std::string::npos) << out;
  out = capture(voltree_bin() + " hist " + store + " --tf ct-bone 2>&1", &rc);
  EXPECT_EQ(rc, 2) << out;
  out = capture(voltree_bin() + " hist /nonexistent.voltree 2>&1", &rc);
  EXPECT_EQ(rc, 1) << out;
}

}  // namespace
}  // namespace voltree
