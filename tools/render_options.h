// The options of `voltree render`, declared once for it and for `voltree-mpi render`
// (mpi/), which renders the same image sort-last on many ranks: the same flags, checked
// the same way, turned into the same FrameRequest and FramePipelineOptions.
#pragma once

#include <CLI/CLI.hpp>
#include <cstdint>
#include <optional>
#include <string>

#include "render/frame.h"
#include "storage/store.h"
#include "storage/transfer_function.h"
#include "tools/reading_options.h"

namespace voltree::tools {

struct RenderFlags {
  std::string store_path, tf_name, view_text = "30,15,1", size_text = "512x512", out, socket;
  std::string visibility_size_text;
  int64_t budget = 0;
  bool shading = false, json = false, single = false;
  double rate = 1.0;
  int batch = render::RenderOptions{}.batch;
  std::string gpu_pool_text;   // --gpu-pool SIZE ("": the driver's default)
  std::string tables_cache_text;  // --tables-cache SIZE ("": ErrorModel's default)
  int64_t stream_blocks = 0;   // --stream-blocks N (0: the source's bound)
  int time_step = -1;
  ReadingOptions reading;
};

// Adds every option of `voltree render` (STORE, --tf, --view, --budget, the reading's,
// --visibility-size, --size, --shading, --socket, --sampling-rate, --batch, --gpu-pool,
// --stream-blocks, --single-texture, --json, --time, -o) and the reading's help as the footer.
void add_render_flags(CLI::App& app, RenderFlags* flags);

// What the flags ask for: the frame, the pipeline's options and the transfer function (in
// data units; the caller converts it to the store's stored units).
struct RenderPlan {
  render::FrameRequest request;
  render::FramePipelineOptions options;
  TransferFunction tf;
};

// After parsing: STORE resolved to the time step, the sizes, view, reading and TF checked.
// Returns the exit code to return at once (2 after a usage error, 1 after a failure, both
// with their message on stderr), or nullopt with *plan filled.
std::optional<int> resolve_render_flags(const char* command, const CLI::App& app, RenderFlags* flags,
                                        RenderPlan* plan);

// `--gpu-pool SIZE`: the brick pool's budget on the GPU (render::RenderOptions::pool_bytes).
void add_gpu_pool_option(CLI::App& app, std::string* text);
// Parses it into *pool_bytes ("" leaves it 0: the driver's default); false after a usage error.
bool resolve_gpu_pool(const CLI::App& app, const std::string& text, int64_t* pool_bytes);

// `--tables-cache SIZE`: the cap of the image errors' table cache
// (FramePipelineOptions::tables_cache_bytes); "" leaves it 0, the default. False after a usage error.
void add_tables_cache_option(CLI::App& app, std::string* text);
bool resolve_tables_cache(const CLI::App& app, const std::string& text, int64_t* bytes);

// The local source's cache for one frame of `budget` blocks (0: every leaf): room for twice
// the cut's blocks and 64 more, and no more than kMaxRenderCacheBytes: a larger cut is
// streamed through the cache (render/frame.h), so the memory stays bounded whatever the store.
inline constexpr size_t kMaxRenderCacheBytes = size_t{256} << 20;
size_t render_cache_bytes(const Store& store, int64_t budget);

}  // namespace voltree::tools
