// Transfer-function update time of the multiresolution errors (storage/errors.h) on one
// store, against the voxel-by-voxel reference (storage/errors_reference.h) in the same run.
//
// A "TF edit" here is what a user dragging the opacity window does: every control point of
// the base transfer function shifted by a small amount, a new one per update, so that no
// update sees the previous one's F and D. Each update is timed on the wall clock and on
// the thread's CPU clock (one core: compute() is single-threaded).
//
// usage: voltree_bench_errors STORE --tf NAME [--edits N] [--reference] [--metric M]
// Prints one JSON object.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cstdio>
#include <ctime>
#include <nlohmann/json.hpp>

#include "bench/cpu_clock.h"
#include "storage/errors.h"
#include "storage/errors_reference.h"
#include "storage/store.h"
#include "storage/transfer_function.h"

namespace {

using namespace voltree;
using Clock = std::chrono::steady_clock;

double wall_since(Clock::time_point t) {
  return std::chrono::duration<double>(Clock::now() - t).count();
}
double thread_cpu() { return bench::thread_cpu_seconds(); }

TransferFunction shifted(const TransferFunction& base, double dx) {
  auto colour = base.colour_points();
  auto opacity = base.opacity_points();
  for (auto& p : colour) p.x += dx;
  for (auto& p : opacity) p.x += dx;
  return *TransferFunction::FromPoints(colour, opacity, base.colour_space(), base.name());
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"Transfer-function update time of the multiresolution errors."};
  std::string path, tf_name, metric_name = "image";
  int edits = 30;
  bool reference = false;
  app.add_option("STORE", path)->required();
  app.add_option("--tf", tf_name)->required();
  app.add_option("--edits", edits)->check(CLI::Range(1, 100000));
  app.add_option("--metric", metric_name);
  app.add_flag("--reference", reference);
  CLI11_PARSE(app, argc, argv);
  const auto metric = parse_error_metric(metric_name);
  if (!metric) return 2;

  auto store = Store::Open(path);
  if (!store.ok()) {
    std::fprintf(stderr, "%s\n", store.status().ToString().c_str());
    return 1;
  }
  auto base = TransferFunction::Load(tf_name);
  if (!base.ok()) {
    std::fprintf(stderr, "%s\n", base.status().ToString().c_str());
    return 1;
  }
  auto t0 = Clock::now();
  auto model = ErrorModel::Load(**store);
  if (!model.ok()) {
    std::fprintf(stderr, "%s\n", model.status().ToString().c_str());
    return 1;
  }
  const double load_seconds = wall_since(t0);
  int64_t non_empty = 0;
  for (int64_t i = 0; i < model->node_count(); ++i) non_empty += !model->record(i).is_constant();

  // The edits: shifts over ±5% of the TF's span.
  const double span = base->domain_max() - base->domain_min();
  std::vector<TransferFunction> tfs;
  for (int k = 0; k < edits; ++k)
    tfs.push_back(shifted(*base, span * 0.1 * ((k + 0.5) / edits - 0.5)));

  NodeErrors e;
  model->compute(*base, *metric, &e);  // warm-up: allocates the result arrays once
  std::vector<double> wall, cpu;
  for (const auto& tf : tfs) {
    const double c0 = thread_cpu();
    t0 = Clock::now();
    model->compute(tf, *metric, &e);
    wall.push_back(wall_since(t0));
    cpu.push_back(thread_cpu() - c0);
  }
  nlohmann::json j{{"store", path},
                   {"tf", base->name()},
                   {"metric", error_metric_name(*metric)},
                   {"nodes", model->node_count()},
                   {"non_empty_nodes", non_empty},
                   {"table_cells", model->entry_count()},
                   {"memory_bytes", model->memory_bytes()},
                   {"load_seconds", load_seconds},
                   {"edits", edits},
                   {"update_seconds_median", median(wall)},
                   {"update_seconds_min", *std::min_element(wall.begin(), wall.end())},
                   {"update_seconds_max", *std::max_element(wall.begin(), wall.end())},
                   {"update_cpu_seconds_median", median(cpu)}};

  if (reference) {
    // The same TF for both, so that the results can be compared.
    model->compute(*base, *metric, &e);
    const double c0 = thread_cpu();
    t0 = Clock::now();
    auto ref = reference_errors(**store, *base, *metric, model->options());
    const double ref_wall = wall_since(t0), ref_cpu = thread_cpu() - c0;
    if (!ref.ok()) {
      std::fprintf(stderr, "%s\n", ref.status().ToString().c_str());
      return 1;
    }
    double worst = 0;
    for (int64_t i = 0; i < model->node_count(); ++i) {
      const ReferenceNode* r = ref->find(model->node(i));
      if (r == nullptr) return 1;
      for (auto [a, b] : {std::pair{r->error, e.error[i]}, std::pair{r->raw_error, e.raw_error[i]},
                          std::pair{r->pair_error, e.pair_error[i]}}) {
        const double m = std::max(std::fabs(a), std::fabs(b));
        if (m > 0) worst = std::max(worst, std::fabs(a - b) / m);
      }
    }
    j["reference"] = {{"seconds", ref_wall},
                      {"cpu_seconds", ref_cpu},
                      {"reconstruct_seconds", ref->reconstruct_seconds},
                      {"voxel_seconds", ref->voxel_seconds},
                      {"voxels", ref->voxels},
                      {"pairs", ref->pairs},
                      {"max_relative_difference", worst}};
  }
  std::printf("%s\n", j.dump().c_str());
  return 0;
}
