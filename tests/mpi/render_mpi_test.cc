// voltree-mpi render against voltree render: the same store, view, TF and budget drawn on
// 1, 2 and 4 ranks (sort-last, IceT) gives the image one process draws (ΔE >= 6 on at most
// 0.1% of the pixels), for the full-resolution cut and for mixed-level LOD cuts, from views
// whose visibility order of the ranks differs, and for a cut of one block (ranks with nothing
// to draw).
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "mpi_test_util.h"
#include "render/image.h"
#include "render/image_metrics.h"

namespace voltree::mpi {
namespace {

using render::testing::ct_store;
using render::testing::run_voltree;
using render::testing::TempDir;
using testing::run_mpi;

struct Case {
  std::string name, flags;
};

class RenderMpi : public ::testing::TestWithParam<int> {};

TEST_P(RenderMpi, EqualsOneProcess) {
  const int ranks = GetParam();
  const std::string& store = ct_store();
  ASSERT_FALSE(store.empty());
  TempDir out;
  const std::vector<Case> cases = {
      {"full", "--tf ct-bone --view 30,15,1 --budget 0"},
      {"lod", "--tf ct-skin-bone --view 200,-20,1.3 --budget 60"},
      {"lod-shaded", "--tf ct-bone --view 110,40,1 --budget 25 --shading --metric mse"},
      {"one-block", "--tf ct-bone --view 300,5,1 --budget 1"},  // one rank draws, the others blend nothing
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name);
    const std::string one = out.path + "/" + c.name + "-1.png", many = out.path + "/" + c.name + "-n.png";
    const std::string flags = " " + c.flags + " --size 160x128 --json";
    auto r1 = run_voltree("render " + store + flags + " -o " + one);
    ASSERT_EQ(r1.code, 0) << r1.err;
    auto rn = run_mpi(ranks, "render " + store + flags + " -o " + many);
    ASSERT_EQ(rn.code, 0) << rn.err;
    const auto j1 = nlohmann::json::parse(r1.out);
    const auto jn = nlohmann::json::parse(rn.out);  // rank 0's alone: one JSON object
    // The same cut, split among every rank, each block drawn once.
    EXPECT_EQ(jn["blocks"], j1["blocks"]);
    EXPECT_EQ(jn["blocks_per_level"], j1["blocks_per_level"]);
    EXPECT_EQ(jn["drawn"], j1["drawn"]);
    ASSERT_EQ(jn["mpi"]["ranks"], ranks);
    int blocks = 0;
    for (const auto& r : jn["mpi"]["per_rank"]) blocks += r["blocks"].get<int>();
    EXPECT_EQ(blocks, j1["blocks"].get<int>());
    auto a = render::read_png(one);
    auto b = render::read_png(many);
    ASSERT_TRUE(a.ok() && b.ok());
    auto de = render::delta_e(*a, *b);
    ASSERT_TRUE(de.ok());
    EXPECT_LE(de->pct_ge_6, 0.1) << "max ΔE " << de->max;
    // Not two empty images: the skull covers a good part of the frame.
    int lit = 0;
    for (size_t i = 0; i < a->rgb.size(); i += 3) lit += a->rgb[i] > 40;
    EXPECT_GT(lit, static_cast<int>(a->rgb.size() / 3 / 10));
  }
}

INSTANTIATE_TEST_SUITE_P(Ranks, RenderMpi, ::testing::Values(1, 2, 4),
                         [](const auto& info) { return "np" + std::to_string(info.param); });

// The split is balanced: at 4 ranks of a full-resolution cut every rank gets blocks to draw.
TEST(RenderMpiSplit, EveryRankDrawsAtFullResolution) {
  const std::string& store = ct_store();
  ASSERT_FALSE(store.empty());
  TempDir out;
  auto r = run_mpi(4, "render " + store + " --tf ct-bone --budget 0 --size 64x64 --json -o " + out.path + "/a.png");
  ASSERT_EQ(r.code, 0) << r.err;
  const auto j = nlohmann::json::parse(r.out);
  double lo = 1e300, hi = 0;
  for (const auto& x : j["mpi"]["per_rank"]) {
    EXPECT_GT(x["drawn"].get<int>(), 0);
    lo = std::min(lo, x["cost"].get<double>());
    hi = std::max(hi, x["cost"].get<double>());
  }
  EXPECT_LE(hi, 2.5 * lo);  // planes only between blocks: balanced to within a few blocks
  EXPECT_EQ(j["mpi"]["order"].size(), 4u);
}

TEST(RenderMpiCli, UsageErrorsExitTwo) {
  const std::string& store = ct_store();
  ASSERT_FALSE(store.empty());
  auto r = run_mpi(2, "render " + store + " --tf ct-bone --composite nope -o /tmp/x.png");
  EXPECT_EQ(r.code, 2) << r.err;
  r = run_mpi(2, "render " + store + " --tf ct-bone --single-texture -o /tmp/x.png");
  EXPECT_EQ(r.code, 2) << r.err;
  r = run_mpi(2, "render /nonexistent.voltree --tf ct-bone -o /tmp/x.png");
  EXPECT_EQ(r.code, 1) << r.err;
}

}  // namespace
}  // namespace voltree::mpi
