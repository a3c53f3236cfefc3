// voltree-mpi render: `voltree render` sort-last on MPI ranks. Rank 0 selects the LOD cut
// (the same FramePipeline, the same flags) and broadcasts it; every rank splits it the
// same way (kd_split.h: convex boxes balanced by block cost), ray-casts its box's blocks
// into a full-size premultiplied RGBA image, and IceT blends the images in the boxes'
// visibility order onto rank 0, which writes the PNG (and the JSON) as `render` does.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>
#include <unordered_set>

#include "cli/cli.h"
#include "client/block_source_factory.h"
#include "mpi/compositor.h"
#include "mpi/kd_split.h"
#include "mpi/mpi_util.h"
#include "render/camera.h"
#include "render/frame.h"
#include "render/gl_context.h"
#include "render/image.h"
#include "render/renderer.h"
#include "storage/store.h"
#include "tools/command.h"
#include "tools/render_json.h"
#include "tools/render_options.h"

namespace voltree::mpi {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

// A block's share of the frame: the pixels it covers grow with the square of its size in
// leaf voxels (and its samples per pixel stay the same: coarser blocks take longer steps);
// a block the TF makes transparent is culled by the renderer and costs almost nothing.
std::vector<double> block_costs(const Store& store, const TfTables& tf, const std::vector<NodeId>& cut) {
  const Layout& layout = store.layout();
  std::vector<double> cost(cut.size());
  for (size_t i = 0; i < cut.size(); ++i) {
    const double s = static_cast<double>(layout.scale(cut[i].level()));
    cost[i] = s * s;
    auto rec = store.node(cut[i]);
    if (rec.ok() && rec->has_ranges && tf.transparent(rec->brick_min, rec->brick_max)) cost[i] = 1e-3 * s * s;
  }
  return cost;
}

// What one rank did, gathered on rank 0 for the report.
struct RankReport {
  double blocks = 0, drawn = 0, uploaded = 0, cost = 0;
  double acquire_ms = 0, raycast_ms = 0, wait_ms = 0, composite_ms = 0, blend_ms = 0, composite_wall_ms = 0;
  double bytes_sent = 0;
};
constexpr int kRankReportFields = sizeof(RankReport) / sizeof(double);

std::vector<RankReport> gather(const RankReport& mine) {
  std::vector<RankReport> all(static_cast<size_t>(ranks()));
  MPI_Request r;
  MPI_Igather(&mine, kRankReportFields, MPI_DOUBLE, all.data(), kRankReportFields, MPI_DOUBLE, 0, MPI_COMM_WORLD, &r);
  wait_sleeping(&r);
  return all;
}

int run_mpi_render(int argc, char** argv) {
  CLI::App app{"Render one image of an LOD cut sort-last on MPI ranks (IceT compositing); the flags of "
               "voltree render."};
  tools::RenderFlags flags;
  tools::add_render_flags(app, &flags);
  std::string strategy_name = "radix-k";
  app.add_option("--composite", strategy_name, "IceT's single-image strategy: radix-k, tree or bswap")
      ->capture_default_str();
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  CompositeStrategy strategy;
  if (!parse_composite_strategy(strategy_name, &strategy)) {
    return cli::usage_error(app, "--composite: expected radix-k, tree or bswap, got '" + strategy_name + "'");
  }
  if (flags.single) {
    return cli::usage_error(app, "--single-texture draws one texture on one GPU: use voltree render");
  }
  tools::RenderPlan plan;
  if (auto rc = tools::resolve_render_flags("mpi render", app, &flags, &plan)) return *rc;
  render::FrameRequest& request = plan.request;
  const auto t_start = Clock::now();

  // Every rank opens the store and a source of its own (its node's voltreed, or local).
  auto store = Store::Open(flags.store_path);
  Status st = store.ok() ? Status::Ok() : store.status().WithContext("opening " + flags.store_path);
  if (!(st = agree(st)).ok()) return fail_on_rank0("mpi render", st);
  const StoreMeta& meta = (*store)->meta();
  plan.tf = plan.tf.in_stored_units(meta.scale_slope, meta.scale_inter);  // the TF is in data units
  auto ctx = render::GlContext::Create();
  st = ctx.ok() ? Status::Ok() : ctx.status();
  if (!(st = agree(st)).ok()) return fail_on_rank0("mpi render", st);
  auto opened_source = client::connect_or_local(**store, flags.socket, tools::render_cache_bytes(**store, flags.budget));
  st = opened_source.ok() ? Status::Ok() : opened_source.status();
  if (!(st = agree(st)).ok()) return fail_on_rank0("mpi render", st);
  std::unique_ptr<BlockSource> source = std::move(opened_source).value();
  auto pipeline = render::FramePipeline::Create(**ctx, **store, *source, plan.options);
  st = pipeline.ok() ? (*pipeline)->set_transfer_function(plan.tf) : pipeline.status();
  if (!(st = agree(st)).ok()) return fail_on_rank0("mpi render", st);
  auto compositor = Compositor::Create(strategy);
  if (!(st = agree(compositor.ok() ? Status::Ok() : compositor.status())).ok()) return fail_on_rank0("mpi render", st);

  // The cut, chosen once on rank 0 (visibility, errors, selection) and sent to every rank.
  render::FrameReport selected;
  std::vector<uint64_t> keys;
  if (rank() == 0) {
    auto cut = (*pipeline)->select_cut(request, &selected);
    st = cut.ok() ? Status::Ok() : cut.status();
    if (cut.ok()) {
      for (NodeId n : *cut) keys.push_back(n.raw());
    }
  }
  if (!(st = agree(st)).ok()) return fail_on_rank0("mpi render", st);
  broadcast(&keys);
  std::vector<NodeId> cut(keys.size());
  for (size_t i = 0; i < keys.size(); ++i) cut[i] = NodeId(keys[i]);

  // Every rank splits it the same way and draws its own box's blocks.
  const Layout& layout = (*store)->layout();
  const std::vector<double> cost = block_costs(**store, (*pipeline)->tf_tables(), cut);
  const KdSplit split = kd_split(layout, cut, cost, ranks());
  const std::vector<NodeId>& mine = split.blocks[static_cast<size_t>(rank())];
  render::FrameRequest part = request;
  part.cut = &mine;
  auto frame = (*pipeline)->render(part);
  st = frame.ok() ? Status::Ok() : frame.status();
  std::vector<float> rgba;
  if (st.ok()) {
    auto read = (*pipeline)->renderer().read_rgba();
    st = read.ok() ? Status::Ok() : read.status();
    if (read.ok()) rgba = std::move(read).value();
  }
  if (!(st = agree(st)).ok()) return fail_on_rank0("mpi render", st);

  // Compositing, in the boxes' order from the eye. The ranks meet first (sleeping), so
  // that IceT's time is the compositing's, not the wait for the slowest ranks' drawing.
  RankReport me;
  me.blocks = frame->stats.blocks;
  me.drawn = frame->stats.drawn;
  me.uploaded = frame->stats.uploaded;
  const std::unordered_set<NodeId> my_blocks(mine.begin(), mine.end());
  for (size_t i = 0; i < cut.size(); ++i) {
    if (my_blocks.count(cut[i])) me.cost += cost[i];
  }
  me.acquire_ms = frame->acquire_ms;
  me.raycast_ms = frame->render_ms();
  const auto t_wait = Clock::now();
  barrier_sleeping();
  me.wait_ms = ms_since(t_wait);
  // In the volume's own frame (an oriented store's camera is turned into it), as the split is.
  const render::Camera camera = (*pipeline)->geometry().camera(request.view, request.width, request.height);
  const Vec3& sp = meta.spacing;
  const Vec3 eye_leaf{camera.eye().x / sp.x, camera.eye().y / sp.y, camera.eye().z / sp.z};
  const std::vector<int> order = split.visibility_order(eye_leaf);
  std::vector<float> composited;
  CompositeStats cstats;
  st = (*compositor)->composite(rgba, request.width, request.height, order, &composited, &cstats);
  if (!(st = agree(st)).ok()) return fail_on_rank0("mpi render", st);
  me.composite_ms = cstats.composite_ms;
  me.blend_ms = cstats.blend_ms;
  me.composite_wall_ms = cstats.wall_ms;
  me.bytes_sent = static_cast<double>(cstats.bytes_sent);
  const std::vector<RankReport> all = gather(me);

  if (rank() == 0) {
    const render::Image image = render::over_background(composited, request.width, request.height,
                                                        plan.options.render.background);
    st = render::write_png(flags.out, image);
  }
  if (!(st = agree(st)).ok()) return fail_on_rank0("mpi render", st);
  if (rank() != 0) return 0;
  const double total_ms = ms_since(t_start);

  // The report of the whole frame: the cut as selected, the drawing summed over the ranks,
  // the draw time of the slowest rank.
  render::FrameReport report = selected;
  report.stats = frame->stats;
  report.stats.blocks = report.stats.drawn = report.stats.uploaded = 0;
  double raycast_max = 0, composite_max = 0, bytes = 0;
  for (const RankReport& r : all) {
    report.stats.blocks += static_cast<int>(r.blocks);
    report.stats.drawn += static_cast<int>(r.drawn);
    report.stats.uploaded += static_cast<int>(r.uploaded);
    raycast_max = std::max(raycast_max, r.raycast_ms);
    composite_max = std::max(composite_max, r.composite_wall_ms);
    bytes += r.bytes_sent;
  }
  report.total_ms = total_ms;
  if (flags.json) {
    nlohmann::json j = tools::render_json({flags.out, plan.tf.name().empty() ? flags.tf_name : plan.tf.name(),
                                           &request, &report, total_ms, source.get(), flags.socket, ctx->get()});
    nlohmann::json per_rank = nlohmann::json::array();
    for (size_t r = 0; r < all.size(); ++r) {
      const RankReport& x = all[r];
      per_rank.push_back({{"rank", r},
                          {"blocks", static_cast<int>(x.blocks)},
                          {"drawn", static_cast<int>(x.drawn)},
                          {"cost", x.cost},
                          {"acquire_ms", x.acquire_ms},
                          {"raycast_ms", x.raycast_ms},
                          {"wait_ms", x.wait_ms},
                          {"composite_ms", x.composite_ms},
                          {"blend_ms", x.blend_ms},
                          {"composite_wall_ms", x.composite_wall_ms},
                          {"bytes_sent", static_cast<int64_t>(x.bytes_sent)}});
    }
    j["mpi"] = {{"ranks", ranks()},
                {"composite", composite_strategy_name(strategy)},
                {"order", order},
                {"raycast_max_ms", raycast_max},
                {"composite_max_ms", composite_max},
                {"bytes_sent", static_cast<int64_t>(bytes)},
                {"per_rank", per_rank}};
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("wrote %s: %dx%d on %d ranks, %d blocks at level %d (%d drawn), ray casting %.1f ms "
                "(slowest rank), compositing %.1f ms (%s, %.1f MB sent), total %.0f ms (%s)\n",
                flags.out.c_str(), request.width, request.height, ranks(), report.stats.blocks, report.level,
                report.stats.drawn, raycast_max, composite_max, composite_strategy_name(strategy), bytes / 1e6,
                total_ms, (*ctx)->renderer().c_str());
  }
  return 0;
}

}  // namespace
VOLTREE_COMMAND("render", "render one image sort-last on the MPI ranks (IceT)", run_mpi_render);
}  // namespace voltree::mpi
