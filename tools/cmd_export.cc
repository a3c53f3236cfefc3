// voltree export: a store -> raw voxels at one level (default: full resolution, which is
// bit-identical to the imported volume).
#include <CLI/CLI.hpp>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <limits>
#include <unistd.h>

#include "cli/cli.h"
#include "storage/block_source.h"
#include "storage/interrupt_cleanup.h"
#include "storage/output_path.h"
#include "storage/reconstruct.h"
#include "storage/store.h"
#include "tools/command.h"
#include "tools/progress.h"

namespace voltree::tools {
namespace {

int run_export(int argc, char** argv) {
  CLI::App app{"Reconstruct a store's volume at one level and write it as raw voxels (x fastest,\n"
               "little-endian, the store's type)."};
  std::string path, out;
  int level = -1;
  bool quiet = false;
  app.add_option("STORE", path, "store directory")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  app.add_option("-o,--output", out, "raw file to write")->check(cli::NonEmptyPath())->required();
  app.add_option("--level", level, "tree level (0 = root; default: the leaves, full resolution)")
      ->check(CLI::Range(0, std::numeric_limits<int>::max(), "NONNEGATIVE"));  // -5 was the leaves
  app.add_flag("-q,--quiet", quiet, "no progress bar");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (auto rc = apply_time("export", &path, time_step)) return *rc;
  auto st = Store::Open(path);
  if (!st.ok()) return fail("export", st.status());
  const Store& s = **st;
  const Layout& L = s.layout();
  if (level < 0) level = L.leaf_level();
  if (level >= L.levels())
    return fail("export", Status::InvalidArgument("--level " + std::to_string(level) + ": the store has levels 0.." +
                                                  std::to_string(L.levels() - 1)));
  const Dims3 d = L.level_dims(level), g = L.grid(level), b = L.block();
  const size_t ts = dtype_size(s.meta().dtype);
  // Written to OUT.partial and renamed into place, as import and synth do: a failed
  // export never leaves a half file under the real name. OUT may replace only a regular
  // file, and never the store itself (or a file inside it).
  Status ok = check_output_path(out, {path});
  // Nor the volume the store was imported from: the user's original, which the export of
  // a level other than the leaves (or of another store) would replace.
  const std::string& imported_from = s.meta().source;
  if (ok.ok() && !imported_from.empty() && same_or_inside(out, imported_from))
    ok = Status::InvalidArgument("the output " + out + " is the volume this store was imported from (" +
                                 imported_from + "); refusing to overwrite it");
  const std::string partial = out + ".partial";
  if (ok.ok()) ok = remove_stale_partial_file(partial);
  if (!ok.ok()) return fail("export", ok);
  auto fd = create_exclusive(partial);
  if (!fd.ok()) return fail("export", fd.status());
  RemoveOnInterrupt interrupt_guard(partial);
  FILE* fp = ::fdopen(*fd, "wb");
  if (!fp) {
    ::close(*fd);
    ::unlink(partial.c_str());
    return fail("export", Status::IoError(partial + ": " + std::strerror(errno)));
  }
  struct Unlink {  // the partial file goes unless it was renamed
    const std::string& p;
    bool keep = false;
    ~Unlink() { if (!keep) ::unlink(p.c_str()); }
  } cleanup{partial};
  // One slab of blocks at a time; the cache holds the slab's ancestors.
  auto source = make_local_block_source(s, static_cast<size_t>(g.x * g.y + 64) * Reconstructor(s).block_bytes());
  std::vector<char> slab(static_cast<size_t>(d.x * d.y * b.z) * ts);
  ProgressBar bar(!quiet && stderr_is_tty());
  for (int64_t bz = 0; bz < g.z; ++bz) {
    std::vector<NodeId> cut;
    for (int64_t by = 0; by < g.y; ++by)
      for (int64_t bx = 0; bx < g.x; ++bx) cut.push_back(NodeId::Make(level, bx, by, bz));
    auto lease = source->acquire(cut);
    // A damaged block is not served (Lease::failed): the export stops rather than write zeros.
    const Status got = lease.ok() ? (*lease)->wait_all(std::chrono::milliseconds(0)) : lease.status();
    if (!got.ok()) {
      std::fclose(fp);
      return fail("export", got);
    }
    const int64_t z0 = bz * b.z, nz = std::min(b.z, d.z - z0);
    for (const BlockView& v : (*lease)->ready()) {
      const Box3 t = L.valid_tile(v.id);
      const Dims3 n = t.size();
      for (int64_t z = 0; z < n.z; ++z)
        for (int64_t y = 0; y < n.y; ++y) {
          const char* src = static_cast<const char*>(v.voxels) + apron_index(b, 0, y, z) * ts;
          char* dst = slab.data() + ((z * d.y + t.lo.y + y) * d.x + t.lo.x) * ts;
          std::memcpy(dst, src, n.x * ts);
        }
    }
    size_t bytes = static_cast<size_t>(d.x * d.y * nz) * ts;
    if (std::fwrite(slab.data(), 1, bytes, fp) != bytes) {
      std::fclose(fp);
      return fail("export", Status::IoError(out + ": write failed (disk full?)"));
    }
    bar.update("export", bz + 1, g.z);
  }
  bar.finish();
  const bool flushed = std::fflush(fp) == 0 && ::fsync(::fileno(fp)) == 0;
  if (std::fclose(fp) != 0 || !flushed) return fail("export", Status::IoError(partial + ": close failed"));
  if (std::rename(partial.c_str(), out.c_str()) != 0)
    return fail("export", Status::IoError(out + ": rename failed: " + std::strerror(errno)));
  cleanup.keep = true;
  if (Status d = fsync_parent_dir(out); !d.ok()) return fail("export", d);
  std::fprintf(stderr, "%s: level %d, %s %s\n", out.c_str(), level, d.ToString().c_str(), dtype_name(s.meta().dtype));
  return 0;
}

}  // namespace
VOLTREE_COMMAND("export", "reconstruct a store's volume as raw voxels", run_export);
}  // namespace voltree::tools
