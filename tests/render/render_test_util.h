// Helpers of the render tests: a shared GL context, and volumes built in memory and cut
// into the blocks (with aprons) that a BlockSource would hand out.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "render/gl_context.h"
#include "render/renderer.h"
#include "storage/block_source.h"
#include "storage/layout.h"
#include "storage/types.h"

namespace voltree::render::testing {

// The process's context (created on first use, made current). Fails the test if none.
GlContext* context();

// A volume of int16 or uint8 values held in memory, with every level of its tree made by
// averaging 2x2x2 voxels (clamped at the edges), and blocks with the one-voxel apron.
class MemoryVolume {
 public:
  // value(x, y, z) at full resolution.
  MemoryVolume(Dims3 dims, Dims3 block, DataType dtype, Vec3 spacing,
               const std::function<double(int64_t, int64_t, int64_t)>& value);

  const Layout& layout() const { return layout_; }
  VolumeGeometry geometry() const { return {layout_, spacing_, dtype_}; }
  // Views of the given nodes; valid while this object lives.
  std::vector<BlockView> views(const std::vector<NodeId>& nodes);
  std::vector<BlockView> level(int level) { return views(layout_.level_nodes(level)); }

 private:
  const std::vector<uint8_t>& block(NodeId n);
  double level_value(int level, int64_t x, int64_t y, int64_t z) const;

  Layout layout_;
  DataType dtype_;
  Vec3 spacing_;
  std::vector<std::vector<double>> levels_;  // per level, level_dims(l) values, x fastest
  std::vector<std::pair<NodeId, std::vector<uint8_t>>> blocks_;
};

// Writes the image to $VOLTREE_TEST_IMAGES/NAME.png when that variable is set (to look at
// what a test drew); does nothing otherwise.
void save_for_inspection(const std::string& name, const Image& image);

// Percentage of pixels whose ΔE between a and b is >= 6.
double pct_noticeable(const Image& a, const Image& b);

// A temporary directory removed at destruction.
struct TempDir {
  TempDir();
  ~TempDir();
  std::string path;
};

// Runs `voltree ARGS` (the built binary); returns the exit code, stdout and stderr.
struct RunResult {
  int code = -1;
  std::string out, err;
};
// `env`: assignments put before the command, e.g. "VAR=value".
RunResult run_voltree(const std::string& args, const std::string& env = "");
// A shell command line (no redirections of its own), its stdout and stderr captured.
RunResult run_shell(const std::string& command);

// The CT sample (data/samples/cranium.raw) imported once per process by the built
// `voltree import` (32³ blocks, its spacing) into a temporary store: its path, or "" with
// the calling test failed when the sample is missing or the import fails.
const std::string& ct_store();

}  // namespace voltree::render::testing
