// voltree errors: the per-node multiresolution errors of a store for a transfer function
// (storage/errors.h), with the time one transfer-function update takes.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "storage/errors.h"
#include "storage/errors_reference.h"
#include "storage/output_path.h"
#include "storage/store.h"
#include "storage/transfer_function.h"
#include "tools/command.h"

namespace voltree::tools {
namespace {

using Clock = std::chrono::steady_clock;
double since(Clock::time_point t) { return std::chrono::duration<double>(Clock::now() - t).count(); }

double rel_diff(double a, double b) {
  const double m = std::max(std::fabs(a), std::fabs(b));
  return m == 0 ? 0 : std::fabs(a - b) / m;
}

int run_errors(int argc, char** argv) {
  CLI::App app{
      "Per-node multiresolution errors of a store for a transfer function (Eqns 1, 6-10 from "
      "the summary tables, or the stored data-space MSE/SNRMSE), with the update time."};
  std::string path, tf_name, metric_name = "image", nodes_path;
  bool json = false, reference = false;
  int repeat = 5;
  app.add_option("STORE", path, "store directory")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  app.add_option("--tf", tf_name,
                 "transfer function: a built-in preset (ct-bone, ct-skin-bone, mri; aliases "
                 "bone, skin) or a ParaView colour-map preset JSON file")
      ->required();
  app.add_option("--metric", metric_name, "image, mse or snrmse")->capture_default_str();
  app.add_option("--repeat", repeat, "timed updates after a warm-up one (median reported)")
      ->capture_default_str()
      ->check(CLI::Range(1, 100000));
  app.add_flag("--reference", reference,
               "also compute the errors voxel by voxel (slow) and report its time and the "
               "largest relative difference");
  app.add_option("--nodes", nodes_path, "write every node's errors to this CSV file");
  app.add_flag("--json", json, "print one JSON object");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (auto rc = apply_time("errors", &path, time_step)) return *rc;
  const auto metric = parse_error_metric(metric_name);
  if (!metric) {
    std::fprintf(stderr, "voltree errors: --metric '%s': expected image, mse or snrmse\n",
                 metric_name.c_str());
    return 2;
  }

  if (!nodes_path.empty()) {
    if (Status out = check_output_file(nodes_path, "--nodes"); !out.ok()) return fail("errors", out);
    if (Status out = check_not_an_input({path, tf_name}, nodes_path); !out.ok()) return fail("errors", out);
  }
  auto tf = TransferFunction::Load(tf_name);
  if (!tf.ok()) return fail("errors", tf.status());
  auto store = Store::Open(path);
  if (!store.ok()) return fail("errors", store.status());
  *tf = tf->in_stored_units((*store)->meta().scale_slope, (*store)->meta().scale_inter);  // the TF is in data units

  auto t0 = Clock::now();
  auto model = ErrorModel::Load(**store);
  if (!model.ok()) return fail("errors", model.status());
  const double load_seconds = since(t0);

  NodeErrors e;
  t0 = Clock::now();
  model->compute(*tf, *metric, &e);  // the first update allocates the result arrays
  const double first_seconds = since(t0);
  std::vector<double> times;
  for (int i = 0; i < repeat; ++i) {
    t0 = Clock::now();
    model->compute(*tf, *metric, &e);
    times.push_back(since(t0));
  }
  std::sort(times.begin(), times.end());
  const double seconds = times[times.size() / 2];

  const int64_t n = model->node_count();
  const int levels = (*store)->layout().levels();
  double mn = 1, mx = 0, sum = 0;
  std::vector<int64_t> level_nodes(levels, 0);
  std::vector<double> level_sum(levels, 0), level_max(levels, 0);
  for (int64_t i = 0; i < n; ++i) {
    const double v = e.error[i];
    mn = std::min(mn, v), mx = std::max(mx, v), sum += v;
    const int l = model->node(i).level();
    ++level_nodes[l], level_sum[l] += v, level_max[l] = std::max(level_max[l], v);
  }
  const double mean = n ? sum / static_cast<double>(n) : 0;

  nlohmann::json ref_json;
  if (reference) {
    t0 = Clock::now();
    auto ref = reference_errors(**store, *tf, *metric, model->options());
    if (!ref.ok()) return fail("errors", ref.status());
    const double ref_seconds = since(t0);
    double worst = 0;
    for (int64_t i = 0; i < n; ++i) {
      const ReferenceNode* r = ref->find(model->node(i));
      if (r == nullptr) return fail("errors", Status::Internal("reference lacks a node"));
      worst = std::max({worst, rel_diff(r->error, e.error[i]), rel_diff(r->raw_error, e.raw_error[i])});
    }
    ref_json = {{"seconds", ref_seconds},
                {"reconstruct_seconds", ref->reconstruct_seconds},
                {"voxel_seconds", ref->voxel_seconds},
                {"voxels", ref->voxels},
                {"max_relative_difference", worst},
                {"speedup", seconds > 0 ? ref_seconds / seconds : 0},
                {"speedup_voxel_part", seconds > 0 ? ref->voxel_seconds / seconds : 0}};
  }

  if (!nodes_path.empty()) {
    std::ofstream out(nodes_path);
    out << "node,level,x,y,z,error,raw_error,pair_error,emission,mean\n";
    char line[256];
    for (int64_t i = 0; i < n; ++i) {
      const NodeId id = model->node(i);
      const Int3 p = id.position();
      std::snprintf(line, sizeof line, "%llu,%d,%lld,%lld,%lld,%.17g,%.17g,%.17g,%.17g,%.17g\n",
                    static_cast<unsigned long long>(id.raw()), id.level(),
                    static_cast<long long>(p.x), static_cast<long long>(p.y),
                    static_cast<long long>(p.z), e.error[i], e.raw_error[i], e.pair_error[i],
                    e.emission[i], model->record(i).mean);
      out << line;
    }
    if (!out) return fail("errors", Status::IoError(nodes_path + ": write failed"));
  }

  if (json) {
    nlohmann::json per_level = nlohmann::json::array();
    for (int l = 0; l < levels; ++l)
      per_level.push_back({{"level", l},
                           {"nodes", level_nodes[l]},
                           {"mean", level_nodes[l] ? level_sum[l] / level_nodes[l] : 0},
                           {"max", level_max[l]}});
    nlohmann::json j{{"store", path},
                     {"tf", tf->name().empty() ? tf_name : tf->name()},
                     {"metric", error_metric_name(*metric)},
                     {"nodes", n},
                     {"pairs", n > 0 ? n - 1 : 0},
                     {"table_cells", model->entry_count()},
                     {"memory_bytes", model->memory_bytes()},
                     {"load_seconds", load_seconds},
                     {"seconds", seconds},
                     {"first_seconds", first_seconds},
                     {"repeat", repeat},
                     {"min", mn},
                     {"max", mx},
                     {"mean", mean},
                     {"normaliser", e.normaliser},
                     {"levels", per_level}};
    if (reference) j["reference"] = ref_json;
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("store      %s: %lld nodes, %lld table cells resident (%.1f MiB), loaded in %.3f s\n",
              path.c_str(), static_cast<long long>(n), static_cast<long long>(model->entry_count()),
              model->memory_bytes() / 1048576.0, load_seconds);
  std::printf("update     %s errors for '%s': %.3f ms (median of %d; first %.3f ms)\n",
              error_metric_name(*metric), tf->name().empty() ? tf_name.c_str() : tf->name().c_str(),
              seconds * 1e3, repeat, first_seconds * 1e3);
  std::printf("errors     min %.6g  max %.6g  mean %.6g  (raw max %.6g)\n", mn, mx, mean, e.normaliser);
  for (int l = 0; l < levels; ++l)
    std::printf("  level %-2d %8lld nodes  mean %.6g  max %.6g\n", l,
                static_cast<long long>(level_nodes[l]),
                level_nodes[l] ? level_sum[l] / level_nodes[l] : 0.0, level_max[l]);
  if (reference)
    std::printf("reference  voxel by voxel: %.3f s (reconstruction %.3f s, per-voxel %.3f s), "
                "%.0fx slower; largest relative difference %.3g\n",
                ref_json["seconds"].get<double>(), ref_json["reconstruct_seconds"].get<double>(),
                ref_json["voxel_seconds"].get<double>(), ref_json["speedup"].get<double>(),
                ref_json["max_relative_difference"].get<double>());
  return 0;
}

}  // namespace

VOLTREE_COMMAND("errors", "per-node multiresolution errors for a transfer function, timed",
                run_errors);

}  // namespace voltree::tools
