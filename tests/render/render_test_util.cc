#include "render_test_util.h"

#include "storage/voxel.h"

#include <gtest/gtest.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>

#include "render/image_metrics.h"

namespace voltree::render::testing {

GlContext* context() {
  // Never destroyed: tearing EGL down from a static destructor races Mesa's own exit
  // handlers. The process's exit frees it.
  static GlContext* ctx = nullptr;
  static std::string error;
  if (!ctx && error.empty()) {
    auto r = GlContext::Create();
    if (r.ok()) {
      ctx = std::move(r).value().release();
    } else {
      error = r.status().ToString();
    }
  }
  if (!ctx) ADD_FAILURE() << "no GL context: " << error;
  return ctx;
}

MemoryVolume::MemoryVolume(Dims3 dims, Dims3 block, DataType dtype, Vec3 spacing,
                           const std::function<double(int64_t, int64_t, int64_t)>& value)
    : layout_(dims, block), dtype_(dtype), spacing_(spacing) {
  const int L = layout_.levels();
  levels_.resize(L);
  auto& leaf = levels_[L - 1];
  leaf.resize(static_cast<size_t>(dims.count()));
  for (int64_t z = 0; z < dims.z; ++z)
    for (int64_t y = 0; y < dims.y; ++y)
      for (int64_t x = 0; x < dims.x; ++x) {
        double v = value(x, y, z);
        if (dtype == DataType::kU8) v = std::clamp(std::round(v), 0.0, 255.0);
        if (dtype == DataType::kI16) v = std::clamp(std::round(v), -32768.0, 32767.0);
        leaf[static_cast<size_t>(x + dims.x * (y + dims.y * z))] = v;
      }
  for (int l = L - 2; l >= 0; --l) {
    const Dims3 d = layout_.level_dims(l), f = layout_.level_dims(l + 1);
    auto& out = levels_[l];
    out.resize(static_cast<size_t>(d.count()));
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          double sum = 0;
          int n = 0;
          for (int o = 0; o < 8; ++o) {
            const int64_t cx = 2 * x + (o & 1), cy = 2 * y + ((o >> 1) & 1), cz = 2 * z + ((o >> 2) & 1);
            if (cx >= f.x || cy >= f.y || cz >= f.z) continue;
            sum += levels_[l + 1][static_cast<size_t>(cx + f.x * (cy + f.y * cz))];
            ++n;
          }
          double v = sum / n;
          if (dtype != DataType::kF32) v = std::round(v);
          out[static_cast<size_t>(x + d.x * (y + d.y * z))] = v;
        }
  }
}

double MemoryVolume::level_value(int level, int64_t x, int64_t y, int64_t z) const {
  const Dims3 d = layout_.level_dims(level);
  x = std::clamp<int64_t>(x, 0, d.x - 1);
  y = std::clamp<int64_t>(y, 0, d.y - 1);
  z = std::clamp<int64_t>(z, 0, d.z - 1);
  return levels_[level][static_cast<size_t>(x + d.x * (y + d.y * z))];
}

const std::vector<uint8_t>& MemoryVolume::block(NodeId n) {
  for (const auto& [id, bytes] : blocks_)
    if (id == n) return bytes;
  const Dims3 a = layout_.apron_dims();
  const Box3 tile = layout_.tile(n);
  const size_t es = dtype_size(dtype_);
  std::vector<uint8_t> bytes(static_cast<size_t>(a.count()) * es);
  size_t i = 0;
  for (int64_t k = 0; k < a.z; ++k)
    for (int64_t j = 0; j < a.y; ++j)
      for (int64_t h = 0; h < a.x; ++h, ++i) {
        const double v = level_value(n.level(), tile.lo.x - 1 + h, tile.lo.y - 1 + j, tile.lo.z - 1 + k);
        dispatch_dtype(dtype_, [&](auto tag) {
          const auto x = static_cast<decltype(tag)>(v);
          std::memcpy(&bytes[es * i], &x, es);
        });
      }
  blocks_.emplace_back(n, std::move(bytes));
  return blocks_.back().second;
}

std::vector<BlockView> MemoryVolume::views(const std::vector<NodeId>& nodes) {
  // Build all first: blocks_ may reallocate while growing.
  for (NodeId n : nodes) block(n);
  std::vector<BlockView> out;
  for (NodeId n : nodes) {
    BlockView v;
    v.id = n;
    v.voxels = block(n).data();
    v.dtype = dtype_;
    v.dims = layout_.apron_dims();
    v.level = n.level();
    v.world_box = layout_.world_box(n);
    out.push_back(v);
  }
  return out;
}

void save_for_inspection(const std::string& name, const Image& image) {
  const char* dir = std::getenv("VOLTREE_TEST_IMAGES");
  if (dir == nullptr || !*dir) return;
  Status st = write_png(std::string(dir) + "/" + name + ".png", image);
  EXPECT_TRUE(st.ok()) << st.ToString();
}

double pct_noticeable(const Image& a, const Image& b) {
  auto d = delta_e(a, b);
  EXPECT_TRUE(d.ok()) << d.status().ToString();
  return d.ok() ? d->pct_ge_6 : 100.0;
}

TempDir::TempDir() {
  char tmpl[] = "/tmp/voltree-render-XXXXXX";
  const char* p = mkdtemp(tmpl);
  path = p ? p : "/tmp";
}
TempDir::~TempDir() {
  std::error_code ec;
  std::filesystem::remove_all(path, ec);
}

RunResult run_shell(const std::string& command) {
  TempDir tmp;
  const std::string out = tmp.path + "/out", err = tmp.path + "/err";
  const std::string cmd = command + " >" + out + " 2>" + err + " </dev/null";
  RunResult r;
  const int status = std::system(cmd.c_str());
  r.code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  auto slurp = [](const std::string& path) {
    std::ifstream f(path);
    std::stringstream s;
    s << f.rdbuf();
    return s.str();
  };
  r.out = slurp(out);
  r.err = slurp(err);
  return r;
}

RunResult run_voltree(const std::string& args, const std::string& env) {
  return run_shell(env + (env.empty() ? "" : " ") + std::string(VOLTREE_BIN_DIR) + "/tools/voltree " + args);
}

const std::string& ct_store() {
  static TempDir dir;
  static std::string path;
  if (path.empty()) {
    const std::string raw = std::string(VOLTREE_SOURCE_DIR) + "/data/samples/cranium.raw";
    EXPECT_TRUE(std::filesystem::exists(raw)) << raw << " missing: run scripts/fetch-samples.sh";
    const std::string p = dir.path + "/ct.voltree";
    auto r = run_voltree("import " + raw + " --dims 256x256x108 --type i16 --spacing 0.957x0.957x1.5 -o " + p);
    EXPECT_EQ(r.code, 0) << r.err;
    if (r.code == 0) path = p;
  }
  return path;
}

}  // namespace voltree::render::testing
