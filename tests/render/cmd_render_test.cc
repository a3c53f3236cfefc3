// `voltree render` and `voltree diff` end to end: the CT sample imported by the built
// `voltree import` into a temporary store, rendered through the real store, block source,
// EGL context and ray caster.
#include <gtest/gtest.h>

#include <filesystem>
#include <nlohmann/json.hpp>

#include "render/image.h"
#include "render/image_metrics.h"
#include "render_test_util.h"

namespace voltree::render {
namespace {

using testing::run_voltree;

using testing::ct_store;

nlohmann::json parse_json(const std::string& out) {
  auto j = nlohmann::json::parse(out, nullptr, false);
  EXPECT_FALSE(j.is_discarded()) << "not one JSON object: " << out;
  return j;
}

TEST(CmdRender, CtFullResolutionBlocksEqualSingleTexture) {
  const std::string& store = ct_store();
  ASSERT_FALSE(store.empty());
  testing::TempDir out;
  const std::string a = out.path + "/blocks.png", b = out.path + "/single.png", d = out.path + "/d.png";
  const std::string common = " --tf ct-bone --view 200,10,1 --size 128x128 --shading --json";
  auto r1 = run_voltree("render " + store + common + " -o " + a);
  ASSERT_EQ(r1.code, 0) << r1.err;
  auto j = parse_json(r1.out);
  EXPECT_EQ(j["blocks"], 256);  // 8x8x4 leaves of 32^3
  EXPECT_EQ(j["level"], 3);
  EXPECT_EQ(j["mode"], "blocks");
  EXPECT_LT(j["drawn"].get<int>(), 256);  // air-only blocks cost nothing under ct-bone
  EXPECT_GT(j["drawn"].get<int>(), 100);
  for (const char* key : {"draw_ms", "upload_ms", "total_ms", "gl_renderer", "egl_platform"})
    EXPECT_TRUE(j.contains(key)) << key;
  auto r2 = run_voltree("render " + store + common + " --single-texture -o " + b);
  ASSERT_EQ(r2.code, 0) << r2.err;
  EXPECT_EQ(parse_json(r2.out)["mode"], "single-texture");

  auto diff = run_voltree("diff " + a + " " + b + " --json -o " + d);
  ASSERT_EQ(diff.code, 0) << diff.err;
  auto dj = parse_json(diff.out);
  EXPECT_LE(dj["pct_ge_6"].get<double>(), 0.1);
  EXPECT_LT(dj["mean"].get<double>(), 0.5);
  EXPECT_TRUE(dj.contains("max"));
  EXPECT_TRUE(std::filesystem::exists(d));

  // The skull is there: a good part of the image is bright bone, the corners are background.
  auto img = read_png(a);
  ASSERT_TRUE(img.ok());
  int bright = 0;
  for (int y = 0; y < img->height; ++y)
    for (int x = 0; x < img->width; ++x) bright += img->pixel(x, y)[0] > 120;
  EXPECT_GT(bright, img->width * img->height / 8);
  EXPECT_EQ(img->pixel(0, 0)[0], 0);
  testing::save_for_inspection("cmd_ct_blocks", *img);
}

TEST(CmdRender, BudgetBoundsTheLodCut) {
  const std::string& store = ct_store();
  ASSERT_FALSE(store.empty());
  testing::TempDir out;
  for (int budget : {1, 8, 40, 300}) {
    auto r = run_voltree("render " + store + " --tf ct-bone --size 64x64 --json --budget " +
                         std::to_string(budget) + " -o " + out.path + "/b.png");
    ASSERT_EQ(r.code, 0) << r.err;
    auto j = parse_json(r.out);
    const int blocks = j["blocks"].get<int>();
    EXPECT_GE(blocks, 1) << budget;
    EXPECT_LE(blocks, budget) << budget;
    int sum = 0;
    for (const auto& n : j["blocks_per_level"]) sum += n.get<int>();
    EXPECT_EQ(sum, blocks) << budget;
  }
  // Budget 0 is the full-resolution cut: every leaf.
  auto r = run_voltree("render " + store + " --tf ct-bone --size 64x64 --json --budget 0 -o " + out.path + "/f.png");
  ASSERT_EQ(r.code, 0) << r.err;
  EXPECT_EQ(parse_json(r.out)["blocks"], 256);
}

TEST(CmdRender, CoarseCutIsCloseButNotEqual) {
  const std::string& store = ct_store();
  ASSERT_FALSE(store.empty());
  testing::TempDir out;
  const std::string full = out.path + "/full.png", coarse = out.path + "/coarse.png";
  ASSERT_EQ(run_voltree("render " + store + " --tf ct-bone --size 96x96 -o " + full).code, 0);
  ASSERT_EQ(run_voltree("render " + store + " --tf ct-bone --size 96x96 --budget 4 -o " + coarse).code, 0);
  auto d = run_voltree("diff " + full + " " + coarse + " --json");
  ASSERT_EQ(d.code, 0) << d.err;
  auto j = parse_json(d.out);
  // A quarter-resolution CT differs visibly, but it is the same head.
  EXPECT_GT(j["pct_ge_6"].get<double>(), 1.0);
  EXPECT_LT(j["pct_ge_6"].get<double>(), 60.0);
}

TEST(CmdRender, BadInputsAreClearErrors) {
  const std::string& store = ct_store();
  ASSERT_FALSE(store.empty());
  testing::TempDir out;
  const std::string o = " -o " + out.path + "/x.png";
  auto missing = run_voltree("render /nonexistent/store.voltree --tf ct-bone" + o);
  EXPECT_EQ(missing.code, 1);
  EXPECT_NE(missing.err.find("/nonexistent/store.voltree"), std::string::npos) << missing.err;

  auto bad_tf = run_voltree("render " + store + " --tf /nonexistent/tf.json" + o);
  EXPECT_EQ(bad_tf.code, 1);
  EXPECT_NE(bad_tf.err.find("tf.json"), std::string::npos) << bad_tf.err;
  const std::string junk = out.path + "/junk.json";
  ASSERT_EQ(std::system(("echo '[{\"RGBPoints\": [0, 1, 1]}]' > " + junk).c_str()), 0);
  auto junk_tf = run_voltree("render " + store + " --tf " + junk + o);
  EXPECT_EQ(junk_tf.code, 1);
  EXPECT_NE(junk_tf.err.find("RGBPoints"), std::string::npos) << junk_tf.err;

  // Sizes outside 1..16384 a side are malformed, like any other bad WxH (storage/types.h).
  for (const char* size : {"0x64", "100000x100000"}) {
    auto r = run_voltree("render " + store + " --tf ct-bone --size " + size + o);
    EXPECT_EQ(r.code, 2) << size;
    EXPECT_NE(r.err.find("--size"), std::string::npos) << r.err;
  }
  auto malformed = run_voltree("render " + store + " --tf ct-bone --size big" + o);
  EXPECT_EQ(malformed.code, 2);
  EXPECT_NE(malformed.err.find("WxH"), std::string::npos);
  // The streaming knobs (issue 16 item 1).
  for (const char* flag : {"--gpu-pool lots", "--gpu-pool 12K", "--stream-blocks -1", "--tables-cache 1M",
                           "--tables-cache some"}) {
    auto r = run_voltree("render " + store + " --tf ct-bone " + flag + o);
    EXPECT_EQ(r.code, 2) << flag;
    EXPECT_NE(r.err.find(std::string(flag).substr(0, std::string(flag).find(' '))), std::string::npos) << r.err;
  }
  // A malformed --view is a usage error, as voltree view has it (its line and the pointer
  // to --help).
  auto view = run_voltree("render " + store + " --tf ct-bone --view 10,100" + o);
  EXPECT_EQ(view.code, 2);
  EXPECT_NE(view.err.find("elevation"), std::string::npos);
  EXPECT_NE(view.err.find("--help"), std::string::npos);
  EXPECT_FALSE(std::filesystem::exists(out.path + "/x.png"));
  // Every failure is one line.
  for (const auto* r : {&missing, &bad_tf})
    EXPECT_EQ(std::count(r->err.begin(), r->err.end(), '\n'), 1) << r->err;
}

TEST(CmdRender, NoEglDisplayIsAClearError) {
  const std::string& store = ct_store();
  ASSERT_FALSE(store.empty());
  testing::TempDir out;
  // glvnd with no vendor library: no EGL platform at all.
  auto r = run_voltree("render " + store + " --tf ct-bone --size 32x32 -o " + out.path + "/x.png",
                       "__EGL_VENDOR_LIBRARY_FILENAMES=/nonexistent/vendor.json");
  EXPECT_EQ(r.code, 1);
  EXPECT_NE(r.err.find("no headless EGL display could be opened"), std::string::npos) << r.err;
  EXPECT_EQ(std::count(r.err.begin(), r.err.end(), '\n'), 1) << r.err;
}

TEST(CmdDiff, IdenticalAndDifferentImages) {
  testing::TempDir dir;
  Image black{8, 4, std::vector<uint8_t>(8 * 4 * 3, 0)};
  Image mixed = black;
  for (int x = 0; x < 4; ++x) {
    uint8_t* p = mixed.pixel(x, 1);
    p[0] = p[1] = p[2] = 255;
  }
  ASSERT_TRUE(write_png(dir.path + "/a.png", black).ok());
  ASSERT_TRUE(write_png(dir.path + "/b.png", mixed).ok());
  auto same = run_voltree("diff " + dir.path + "/a.png " + dir.path + "/a.png --json");
  ASSERT_EQ(same.code, 0) << same.err;
  auto js = parse_json(same.out);
  EXPECT_EQ(js["mean"], 0.0);
  EXPECT_EQ(js["pct_ge_6"], 0.0);
  auto diff = run_voltree("diff " + dir.path + "/a.png " + dir.path + "/b.png --json -o " + dir.path + "/d.png");
  ASSERT_EQ(diff.code, 0) << diff.err;
  auto jd = parse_json(diff.out);
  // 4 of 32 pixels go black -> white: ΔE = L* 100.
  EXPECT_NEAR(jd["max"].get<double>(), 100.0, 0.01);
  EXPECT_NEAR(jd["pct_ge_6"].get<double>(), 12.5, 1e-9);
  EXPECT_NEAR(jd["mean"].get<double>(), 12.5, 0.01);
  auto dimg = read_png(dir.path + "/d.png");
  ASSERT_TRUE(dimg.ok());
  EXPECT_EQ(dimg->pixel(0, 0)[0], 0);      // ΔE 0: black
  EXPECT_EQ(dimg->pixel(0, 1)[0], 255);    // saturated
  // Sizes that differ, a file that is not a PNG, a missing file: clear errors.
  Image small{4, 4, std::vector<uint8_t>(4 * 4 * 3, 0)};
  ASSERT_TRUE(write_png(dir.path + "/s.png", small).ok());
  auto sizes = run_voltree("diff " + dir.path + "/a.png " + dir.path + "/s.png");
  EXPECT_EQ(sizes.code, 1);
  EXPECT_NE(sizes.err.find("differ in size"), std::string::npos);
  ASSERT_EQ(std::system(("echo hello > " + dir.path + "/t.png").c_str()), 0);
  auto notpng = run_voltree("diff " + dir.path + "/a.png " + dir.path + "/t.png");
  EXPECT_EQ(notpng.code, 1);
  EXPECT_NE(notpng.err.find("not a PNG"), std::string::npos);
  auto missing = run_voltree("diff " + dir.path + "/a.png " + dir.path + "/none.png");
  EXPECT_EQ(missing.code, 1);
}

}  // namespace
}  // namespace voltree::render
