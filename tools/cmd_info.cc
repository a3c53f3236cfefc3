// voltree info: what a store holds.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "storage/node_summary.h"
#include "storage/tables_file.h"
#include "storage/series.h"
#include "storage/store.h"
#include "tools/command.h"

namespace voltree::tools {
namespace {

// A time series without --time: its steps, each one's size on disk, and the whole.
int series_info(const std::string& path, bool json) {
  auto series = open_series(path);
  if (!series.ok()) return fail("info", series.status());
  int64_t total = 0, raw = 0;
  std::vector<int64_t> sizes;
  std::string geometry;
  for (const std::string& step : series->steps) {
    auto st = Store::Open(step);
    if (!st.ok()) return fail("info", st.status());
    sizes.push_back((*st)->file_bytes());
    total += sizes.back();
    raw += (*st)->meta().raw_bytes;
    if (geometry.empty())
      geometry = (*st)->meta().dims.ToString() + " " + dtype_name((*st)->meta().dtype) + ", block " +
                 (*st)->meta().block.ToString();
  }
  const double ratio = total ? static_cast<double>(raw) / static_cast<double>(total) : 0;
  if (json) {
    nlohmann::json j{{"series", path}, {"steps", series->steps}, {"file_bytes", sizes},
                     {"total_file_bytes", total}, {"raw_bytes", raw}, {"file_ratio", ratio}};
    std::printf("%s\n", j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace).c_str());
    return 0;
  }
  std::printf("series       %s: %zu time steps of %s (--time 0..%zu)\n", path.c_str(), series->steps.size(),
              geometry.c_str(), series->steps.size() - 1);
  std::printf("on disk      %.2f MiB: %s than the raw %.2f MiB\n", total / 1048576.0,
              size_ratio_text(ratio).c_str(), raw / 1048576.0);
  for (size_t t = 0; t < sizes.size(); ++t)
    std::printf("  step %-4zu  %.2f MiB  %s\n", t, sizes[t] / 1048576.0, series->steps[t].c_str());
  return 0;
}

int run_info(int argc, char** argv) {
  CLI::App app{"Describe a store: dims, type, block shape, levels, node counts, sizes."};
  std::string path;
  bool json = false;
  app.add_option("STORE", path, "store directory")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  app.add_flag("--json", json, "print one JSON object");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (time_step < 0 && is_series(path)) return series_info(path, json);
  if (auto rc = apply_time("info", &path, time_step)) return *rc;
  auto st = Store::Open(path);
  if (!st.ok()) return fail("info", st.status());
  const Store& s = **st;
  const StoreMeta& m = s.meta();
  const Layout& L = s.layout();
  std::vector<int64_t> per_level, empty_level(L.levels(), 0);
  for (int l = 0; l < L.levels(); ++l) per_level.push_back(L.grid(l).count());
  Status it = s.for_each_node([&](NodeId n, const NodeRecord& r) {
    if (r.is_constant()) empty_level[n.level()]++;
    return Status::Ok();
  });
  if (!it.ok()) return fail("info", it);
  double ratio = m.stored_bytes ? static_cast<double>(m.raw_bytes) / m.stored_bytes : 0;
  // The headline is the file, which is what the user's disk holds; the coefficients and the
  // tables are parts of it, and the rest is the container (LMDB's pages and B-trees).
  const int64_t on_disk = s.file_bytes();
  const double disk_ratio = on_disk ? static_cast<double>(m.raw_bytes) / on_disk : 0;
  // Format 5 records its node records' bytes; older stores do not (0: in the container).
  // The per-node summary file beside data.mdb (storage/node_summary.h), where there is one.
  std::error_code summary_ec;
  const auto summary_size = std::filesystem::file_size(std::filesystem::path(path) / kSummaryFileName, summary_ec);
  const int64_t summary_bytes = summary_ec ? 0 : static_cast<int64_t>(summary_size);
  // Whether a viewer will map it: "ok", "outdated" (an older version of the file: the viewer
  // reads the records instead), "damaged" (a check fails), or "none".
  std::string summary_state = "none";
  // A file there, even an empty one (a copy cut short), is what verify checks: damaged.
  const bool summary_file = !summary_ec;
  if (summary_file) {
    auto map = SummaryMap::Open(path, s.header_checksum(), L.node_count());
    summary_state = map.ok() ? "ok" : map.status().IsUnsupported() ? "outdated" : "damaged";
  }
  // The decoded tables file (storage/tables_file.h), written on request by summarize --tables.
  std::error_code tables_ec;
  const auto tables_size = std::filesystem::file_size(std::filesystem::path(path) / kTablesFileName, tables_ec);
  const int64_t tables_file_bytes = tables_ec ? 0 : static_cast<int64_t>(tables_size);
  std::string tables_state = "none";
  if (!tables_ec) {
    auto map = TablesMap::Open(path, s.header_checksum(), L.node_count());
    tables_state = map.ok() ? "ok" : map.status().IsUnsupported() ? "outdated" : "damaged";
  }
  const int64_t container = std::max<int64_t>(
      0, on_disk - m.stored_bytes - m.table_bytes - m.record_bytes - summary_bytes - tables_file_bytes);
  // Values are shown in data units (the file's scaling applied; a negative slope swaps
  // the ends); the voxels are stored unscaled.
  const bool scaled = m.scale_slope != 1 || m.scale_inter != 0;
  double lo = m.scale_slope * m.value_min + m.scale_inter, hi = m.scale_slope * m.value_max + m.scale_inter;
  if (lo > hi) std::swap(lo, hi);
  if (json) {
    nlohmann::json j{{"store", path},
                     {"dims", {m.dims.x, m.dims.y, m.dims.z}},
                     {"type", dtype_name(m.dtype)},
                     {"spacing", {m.spacing.x, m.spacing.y, m.spacing.z}},
                     {"block", {m.block.x, m.block.y, m.block.z}},
                     {"levels", m.levels},
                     {"nodes", m.nodes},
                     {"empty_nodes", m.empty_nodes},
                     {"nodes_per_level", per_level},
                     {"empty_nodes_per_level", empty_level},
                     {"raw_bytes", m.raw_bytes},
                     {"file_bytes", on_disk},
                     {"file_ratio", disk_ratio},
                     {"container_bytes", container},
                     {"stored_bytes", m.stored_bytes},
                     {"apron_bytes", m.apron_bytes},
                     {"format_version", m.format_version},
                     {"table_bytes", m.table_bytes},
                     {"record_bytes", m.record_bytes},
                     {"summary_bytes", summary_bytes},
                     {"summary", summary_state},
                     {"tables_file_bytes", tables_file_bytes},
                     {"tables_file", tables_state},
                     {"container_share", container / static_cast<double>(std::max<int64_t>(1, on_disk))},
                     {"table_share_of_raw", m.table_bytes / static_cast<double>(std::max<int64_t>(1, m.raw_bytes))},
                     {"ratio", ratio},
                     {"coefficient_ratio", ratio},
                     {"lossless", m.threshold == 0},
                     {"value_min", lo},
                     {"value_max", hi},
                     {"stored_value_min", m.value_min},
                     {"stored_value_max", m.value_max},
                     {"scale", {{"slope", m.scale_slope}, {"inter", m.scale_inter}}},
                     {"nonfinite_voxels", m.nonfinite_voxels},
                     {"quantize", Quantizer::mode_name(m.quantizer.mode())},
                     {"source", m.source}};
    if (m.orientation.present())
      j["orientation"] = {{"method", m.orientation.uses_sform() ? "sform" : "qform"},
                          {"code", m.orientation.code()},
                          {"space", orientation_code_name(m.orientation.code())},
                          {"voxel_to_world", m.orientation.voxel_to_world()},
                          {"qform_code", m.orientation.qform_code}, {"qform", m.orientation.qform},
                          {"sform_code", m.orientation.sform_code}, {"sform", m.orientation.sform}};
    std::printf("%s\n", j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace).c_str());
    return 0;
  }
  std::printf("store        %s (format %d)\n", path.c_str(), m.format_version);
  std::printf("on disk      %.2f MiB: %s than the raw %.2f MiB, %s\n", on_disk / 1048576.0,
              size_ratio_text(disk_ratio).c_str(), m.raw_bytes / 1048576.0, m.threshold == 0 ? "lossless" : "lossy");
  if (tables_file_bytes > 0) {
    // The optional derived file is most of what a large store's disk holds beyond the store.
    const int64_t without = on_disk - tables_file_bytes;
    std::printf("             %.2f MiB without the tables file: %s than the raw\n", without / 1048576.0,
                size_ratio_text(without ? static_cast<double>(m.raw_bytes) / without : 0).c_str());
  }
  const double file = static_cast<double>(std::max<int64_t>(1, on_disk));
  if (m.apron_bytes > 0)
    std::printf("  coefficients %.2f MiB (%.1f%% of the file; %.2fx of raw; apron %.2f MiB)\n",
                m.stored_bytes / 1048576.0, 100.0 * m.stored_bytes / file, ratio, m.apron_bytes / 1048576.0);
  else
    std::printf("  coefficients %.2f MiB (%.1f%% of the file; %.2fx of raw)\n", m.stored_bytes / 1048576.0,
                100.0 * m.stored_bytes / file, ratio);
  std::printf("  tables       %.2f MiB (%.1f%% of the file; %.2f%% of raw), quantisation %s\n",
              m.table_bytes / 1048576.0, 100.0 * m.table_bytes / file,
              100.0 * m.table_bytes / std::max<int64_t>(1, m.raw_bytes), Quantizer::mode_name(m.quantizer.mode()));
  if (m.record_bytes > 0)
    std::printf("  node records %.2f MiB (%.1f%% of the file; %.2f%% of raw)\n", m.record_bytes / 1048576.0,
                100.0 * m.record_bytes / file, 100.0 * m.record_bytes / std::max<int64_t>(1, m.raw_bytes));
  if (summary_file)
    std::printf("  summary      %.2f MiB (%.1f%% of the file; %.0f bytes a node: %s)\n",
                summary_bytes / 1048576.0, 100.0 * summary_bytes / file,
                static_cast<double>(summary_bytes) / static_cast<double>(std::max<int64_t>(1, m.nodes)),
                summary_state == "ok"         ? "what a viewer maps"
                : summary_state == "outdated" ? "an older version, not read: a viewer reads every node record; "
                                                "voltree summarize rewrites it"
                                              : "damaged, not read: voltree verify says why; voltree summarize "
                                                "rewrites it");
  else
    std::printf("  summary      none (an older store: a viewer reads every node record; voltree summarize adds it)\n");
  if (tables_state != "none")
    std::printf("  tables file  %.2f MiB (%.1f%% of the file; decoded tables: %s)\n", tables_file_bytes / 1048576.0,
                100.0 * tables_file_bytes / file,
                tables_state == "ok" ? "what image-metric viewers map; derived, removable"
                                     : "not read (voltree summarize --tables --force rewrites it)");
  std::printf("  container    %.2f MiB (%.1f%% of the file: LMDB pages, overflow rounding, free pages%s)\n",
              container / 1048576.0, 100.0 * container / file, m.record_bytes > 0 ? "" : ", node records");
  std::printf("source       %s\n", m.source.c_str());
  std::printf("dims         %s %s, spacing %gx%gx%g mm, values %g..%g\n", m.dims.ToString().c_str(),
              dtype_name(m.dtype), m.spacing.x, m.spacing.y, m.spacing.z, lo, hi);
  if (scaled)
    std::printf("scaling      data = %g * stored + %g (stored values %g..%g; transfer functions are in data units)\n",
                m.scale_slope, m.scale_inter, m.value_min, m.value_max);
  if (m.nonfinite_voxels > 0)
    std::printf("non-finite   %lld voxels (Inf or NaN): stored exactly, left out of the value range and the tables\n",
                static_cast<long long>(m.nonfinite_voxels));
  if (m.orientation.present()) {
    const Orientation& o = m.orientation;
    std::printf("orientation  %s (code %d, %s), voxel (i,j,k) -> world mm; render places the volume by it\n",
                o.uses_sform() ? "sform" : "qform", o.code(), orientation_code_name(o.code()).c_str());
    for (int r = 0; r < 3; ++r) {
      const auto& w = o.voxel_to_world();
      std::printf("               [%9.4g %9.4g %9.4g %9.4g ]\n", w[4 * r], w[4 * r + 1], w[4 * r + 2], w[4 * r + 3]);
    }
  }
  std::printf("block        %s (+1 voxel apron per side, %s), %d levels\n", m.block.ToString().c_str(),
              m.format_version >= 3 ? "assembled from the neighbours" : "stored", m.levels);
  std::printf("nodes        %lld (%lld empty)\n", static_cast<long long>(m.nodes), static_cast<long long>(m.empty_nodes));
  for (int l = 0; l < L.levels(); ++l)
    std::printf("  level %-3d  %8lld nodes  %8lld empty  grid %s\n", l, static_cast<long long>(per_level[l]),
                static_cast<long long>(empty_level[l]), L.grid(l).ToString().c_str());
  return 0;
}

}  // namespace
VOLTREE_COMMAND("info", "describe a store", run_info);
}  // namespace voltree::tools
