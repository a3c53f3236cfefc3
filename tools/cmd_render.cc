// voltree render: one image of an LOD cut of a store, ray cast on the GPU (headless EGL).
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "client/block_source_factory.h"
#include "render/camera.h"
#include "render/frame.h"
#include "render/gl_context.h"
#include "render/image.h"
#include "render/lod.h"
#include "render/renderer.h"
#include "render/visibility.h"
#include "storage/block_source.h"
#include "storage/errors.h"
#include "storage/store.h"
#include "storage/transfer_function.h"
#include "tools/command.h"
#include "tools/progress.h"
#include "tools/render_options.h"
#include "tools/render_json.h"

namespace voltree::tools {
namespace {

using Clock = std::chrono::steady_clock;
double ms_since(Clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
}

int run_render(int argc, char** argv) {
  CLI::App app{"Render one image of an LOD cut of a store (GL ray casting, headless)."};
  RenderFlags flags;
  add_render_flags(app, &flags);
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  RenderPlan plan;
  if (auto rc = resolve_render_flags("render", app, &flags, &plan)) return *rc;
  const std::string& store_path = flags.store_path;
  const std::string& out = flags.out;
  const std::string& socket = flags.socket;
  const int width = plan.request.width, height = plan.request.height;
  const int64_t budget = flags.budget;
  TransferFunction* tf = &plan.tf;

  const auto t_start = Clock::now();
  auto store = Store::Open(store_path);
  if (!store.ok()) return fail("render", store.status().WithContext("opening " + store_path));
  const StoreMeta& meta = (*store)->meta();
  *tf = tf->in_stored_units(meta.scale_slope, meta.scale_inter);  // the TF is in data units

  auto ctx = render::GlContext::Create();
  if (!ctx.ok()) return fail("render", ctx.status());
  auto opened_source = client::connect_or_local(**store, socket, render_cache_bytes(**store, budget));
  if (!opened_source.ok()) return fail("render", opened_source.status());
  std::unique_ptr<BlockSource> source = std::move(opened_source).value();

  // The frame pipeline (render/frame.h): the TF sampled once and shared by the renderer, the
  // errors, the LOD and the visibility; then one frame. An image error's first pass over
  // every table draws a bar (on a terminal): half a minute at 2.4 M nodes.
  ProgressBar bar(stderr_is_tty());
  int64_t pass_nodes = 0;  // the nodes of an image error's pass, when one ran
  plan.options.errors_pass_progress = [&bar, &pass_nodes](int64_t done, int64_t total) {
    pass_nodes = total;
    bar.update("errors", done, total);
  };
  auto pipeline = render::FramePipeline::Create(**ctx, **store, *source, plan.options);
  if (!pipeline.ok()) return fail("render", pipeline.status());
  Status st = (*pipeline)->set_transfer_function(*tf);
  if (!st.ok()) return fail("render", st);
  const render::FrameRequest& request = plan.request;
  auto frame = (*pipeline)->render(request);
  bar.finish();
  if (!frame.ok()) return fail("render", frame.status());
  // Damaged blocks are drawn around, not fatal: say which and where to look.
  if (const std::string damage = damage_warning(**pipeline, store_path); !damage.empty())
    std::fprintf(stderr, "voltree render: warning: %s\n", damage.c_str());
  // The pass reads every table of the store: on a large one, say how to skip it next time.
  if (pass_nodes >= 100000 && !flags.json)
    std::fprintf(stderr,
                 "voltree render: hint: the image metric read all %lld nodes' tables first; `voltree summarize "
                 "--tables %s` writes them decoded (1-2 KiB a node), and then it starts at once\n",
                 static_cast<long long>(pass_nodes), store_path.c_str());
  const int level = frame->level;
  auto image = (*pipeline)->read_image();
  if (!image.ok()) return fail("render", image.status());
  st = render::write_png(out, *image);
  if (!st.ok()) return fail("render", st);
  const double total_ms = ms_since(t_start);

  if (flags.json) {
    const nlohmann::json j = render_json({out, tf->name().empty() ? flags.tf_name : tf->name(), &request,
                                          &*frame, total_ms, source.get(), socket, ctx->get()});
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("wrote %s: %dx%d, %d blocks at level %d (%d drawn), draw %.1f ms, total %.0f ms (%s)\n"
                "blocks from %s\n",
                out.c_str(), width, height, frame->stats.blocks, level, frame->stats.drawn,
                frame->stats.draw_seconds * 1e3, total_ms, (*ctx)->renderer().c_str(),
                client::describe_source(*source, socket).c_str());
  }
  return 0;
}

}  // namespace
VOLTREE_COMMAND("render", "render one image of an LOD cut (headless GL)", run_render);
}  // namespace voltree::tools
