// voltree compare: the paper's evaluation (docs/PAPER.md §8). Renders the full-resolution
// reference and, for each budget and each metric, the LOD image and its ΔE image, in
// process through the FramePipeline that `voltree render` runs (render/frame.h: one GL
// context, the store's tables loaded once, bricks resident between images), so every row
// is the image and the JSON `voltree render --json` gives for it (tools/render_json.h);
// writes results.csv/.json, two gnuplot plots, and prints the budget each metric needs
// for <= 5% of pixels with ΔE >= 6.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <map>
#include <nlohmann/json.hpp>
#include <optional>
#include <sstream>

#include "cli/cli.h"
#include "client/block_source_factory.h"
#include "render/frame.h"
#include "render/gl_context.h"
#include "render/image.h"
#include "render/image_metrics.h"
#include "storage/output_path.h"
#include "storage/store.h"
#include "storage/transfer_function.h"
#include "tools/command.h"
#include "tools/compare_oracle.h"
#include "tools/compare_process.h"
#include "tools/reading_options.h"
#include "tools/render_json.h"
#include "tools/render_options.h"

namespace voltree::tools {
namespace {

namespace fs = std::filesystem;
using nlohmann::json;

constexpr double kNoticeable = 5.0;  // % of pixels with ΔE >= 6 that counts as "reached"
// The named row sets (--rows). like: every reading with the same factors around it (ν
// on), like for like; paper: §V's protocol, Eqn 5 with ν against the baselines as the
// paper ran them (the error alone); all: both, and image without visibility.
const std::map<std::string, std::vector<std::string>> kRowSets = {
    {"like", {"image", "image-hist", "mse", "snrmse", "screen"}},
    {"paper", {"image", "mse-paper", "snrmse-paper"}},
    {"all", {"image", "image+visibility=off", "image-hist", "mse", "snrmse", "mse-paper", "snrmse-paper",
             "screen"}},
};
// Timing keys copied from `voltree render --json` (present ones only).
const std::vector<std::string> kTimingKeys = {"errors_ms",  "visibility_ms", "prioritise_ms",
                                              "acquire_ms", "upload_ms",     "draw_ms",
                                              "render_ms",  "total_ms"};

// One LOD configuration: a reading (a --metric preset with its flags overridden:
// "PRESET[+FLAG=VALUE...]", e.g. "screen+error=image-de", FLAG one of error, emission,
// thickness, area, visibility), or the oracle (tools/compare_oracle.h).
struct Variant {
  std::string spec;
  render::LodReading reading;
  bool oracle = false;
  std::string label() const { return spec; }
};

Result<Variant> parse_variant(const std::string& spec) {
  Variant v;
  v.spec = spec;
  if (spec == "oracle" || spec == "oracle-greedy") {
    v.oracle = true;
    return v;
  }
  std::vector<std::string> parts;
  std::stringstream ss(spec);
  std::string item;
  while (std::getline(ss, item, '+')) parts.push_back(item);
  if (parts.empty()) return Status::InvalidArgument("--metrics: an empty entry");
  ReadingOptions o;
  o.metric = parts[0];
  for (size_t k = 1; k < parts.size(); ++k) {
    const size_t eq = parts[k].find('=');
    const std::string key = parts[k].substr(0, eq), value = eq == std::string::npos ? "" : parts[k].substr(eq + 1);
    std::string* field = key == "error"       ? &o.error
                         : key == "emission"  ? &o.emission
                         : key == "thickness" ? &o.thickness
                         : key == "area"      ? &o.area
                         : key == "visibility" ? &o.visibility
                                               : nullptr;
    if (field == nullptr || value.empty()) {
      return Status::InvalidArgument("--metrics: '" + parts[k] + "' in '" + spec +
                                     "': expected error=, emission=, thickness=, area= or visibility=");
    }
    *field = value;
  }
  auto r = resolve_reading(o);
  if (!r.ok()) return Status::InvalidArgument("--metrics: '" + spec + "': " + r.status().message());
  v.reading = *r;
  return v;
}

struct Row {
  Variant variant;
  std::string visibility;  // "on", "off" or "n/a" (render without visibility support)
  int64_t budget = 0;
  int64_t blocks = 0;
  double pct_ge_6 = 0, mean_de = 0, max_de = 0;
  std::map<int, int64_t> blocks_per_level;
  json timings = json::object();
  std::string image, diff_image;
};

// "N,N,..." of integers >= 0; false on anything else.
bool parse_budgets(const std::string& s, std::vector<int64_t>* out) {
  out->clear();
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) {
    if (item.empty() || item.size() > 12 || item.find_first_not_of("0123456789") != std::string::npos) {
      return false;
    }
    out->push_back(std::stoll(item));
  }
  return !out->empty() && s.back() != ',';
}

std::vector<std::string> split_list(const std::string& s) {
  std::vector<std::string> v;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) v.push_back(item);
  return v;
}

// Reads render's blocks_per_level, as an array indexed by level or an object keyed by it.
// Without one (render before the LOD issue) the cut is one whole level: "level" x "blocks".
std::map<int, int64_t> blocks_per_level(const json& j) {
  std::map<int, int64_t> m;
  if (j.contains("blocks_per_level")) {
    const json& b = j["blocks_per_level"];
    if (b.is_array()) {
      for (size_t l = 0; l < b.size(); ++l) {
        if (b[l].is_number()) m[static_cast<int>(l)] = b[l].get<int64_t>();
      }
    } else if (b.is_object()) {
      for (auto it = b.begin(); it != b.end(); ++it) {
        if (it.value().is_number()) m[std::atoi(it.key().c_str())] = it.value().get<int64_t>();
      }
    }
  } else if (j.contains("level") && j.contains("blocks")) {
    m[j["level"].get<int>()] = j["blocks"].get<int64_t>();
  }
  return m;
}

std::string file_label(const Variant& v, int64_t budget) {
  return v.label() + "_" + std::to_string(budget);
}

Status write_text(const fs::path& p, const std::string& text) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  if (!f) return Status::IoError("cannot write " + p.string());
  f << text;
  f.close();
  if (!f) return Status::IoError("writing " + p.string() + " failed");
  return Status::Ok();
}

std::string fmt(double v, int digits) {
  char buf[64];
  std::snprintf(buf, sizeof buf, "%.*f", digits, v);
  return buf;
}

std::string csv(const std::vector<Row>& rows) {
  std::string s = "metric,visibility,budget,blocks,pct_ge_6,mean_de,max_de,blocks_per_level";
  for (const auto& k : kTimingKeys) s += "," + k;
  s += ",image,diff_image\n";
  for (const auto& r : rows) {
    std::string bpl;
    for (const auto& [l, n] : r.blocks_per_level) {
      bpl += (bpl.empty() ? "" : ";") + std::to_string(l) + ":" + std::to_string(n);
    }
    s += r.variant.label() + "," + r.visibility + "," + std::to_string(r.budget) + "," +
         std::to_string(r.blocks) + "," + fmt(r.pct_ge_6, 4) + "," + fmt(r.mean_de, 4) + "," +
         fmt(r.max_de, 3) + "," + bpl;
    for (const auto& k : kTimingKeys) {
      s += ",";
      if (r.timings.contains(k)) s += fmt(r.timings[k].get<double>(), 2);
    }
    s += "," + r.image + "," + r.diff_image + "\n";
  }
  return s;
}

json row_json(const Row& r) {
  json bpl = json::object();
  for (const auto& [l, n] : r.blocks_per_level) bpl[std::to_string(l)] = n;
  return json{{"metric", r.variant.label()},
              {"reading", r.variant.oracle ? "oracle" : render::reading_label(r.variant.reading)},
              {"visibility", r.visibility}, {"budget", r.budget},
              {"blocks", r.blocks},         {"pct_ge_6", r.pct_ge_6},     {"mean_de", r.mean_de},
              {"max_de", r.max_de},         {"blocks_per_level", bpl},    {"timings", r.timings},
              {"image", r.image},           {"diff_image", r.diff_image}};
}

// gnuplot's string quoting: single quotes, doubled inside.
std::string gq(const std::string& s) {
  std::string o = "'";
  for (char c : s) o += c == '\'' ? std::string("''") : std::string(1, c);
  return o + "'";
}

// Writes DIR/pct_ge_6.dat, DIR/blocks_per_level.dat and DIR/plots.gp and runs gnuplot on
// it, which writes DIR/pct_ge_6.png and DIR/blocks_per_level.png.
Status plot(const fs::path& dir, const std::vector<Variant>& variants, const std::vector<Row>& rows,
            int64_t levels_budget, const std::string& title) {
  // % ΔE>=6 against the blocks in the cut, one data block per variant (the full-resolution
  // budget 0 is left out: it is the reference itself).
  std::string dat;
  bool any_point = false;
  for (const auto& v : variants) {
    dat += "# " + v.label() + ": blocks, pct_ge_6\n";
    std::vector<std::pair<int64_t, double>> pts;
    for (const auto& r : rows) {
      if (r.variant.label() == v.label() && r.budget > 0) pts.emplace_back(r.blocks, r.pct_ge_6);
    }
    std::sort(pts.begin(), pts.end());
    any_point = any_point || !pts.empty();
    for (const auto& [b, p] : pts) dat += std::to_string(b) + " " + fmt(p, 4) + "\n";
    if (pts.empty()) dat += "NaN NaN\n";
    dat += "\n\n";
  }
  Status st = write_text(dir / "pct_ge_6.dat", dat);
  if (!st.ok()) return st;

  // Blocks per level at one budget: a row per level, a column per variant.
  int max_level = 0;
  for (const auto& r : rows) {
    if (!r.blocks_per_level.empty()) max_level = std::max(max_level, r.blocks_per_level.rbegin()->first);
  }
  std::string bdat = "level";
  for (const auto& v : variants) bdat += " " + v.label();
  bdat += "\n";
  for (int l = 0; l <= max_level; ++l) {
    bdat += std::to_string(l);
    for (const auto& v : variants) {
      int64_t n = 0;
      for (const auto& r : rows) {
        if (r.variant.label() == v.label() && r.budget == levels_budget) {
          auto it = r.blocks_per_level.find(l);
          if (it != r.blocks_per_level.end()) n = it->second;
        }
      }
      bdat += " " + std::to_string(n);
    }
    bdat += "\n";
  }
  st = write_text(dir / "blocks_per_level.dat", bdat);
  if (!st.ok()) return st;

  std::string gp;
  gp += "# Written by voltree compare; rerun with: gnuplot plots.gp (in this folder)\n";
  gp += "if (!exists('suffix')) suffix = ''\n";
  gp += "set terminal pngcairo size 720,450 font 'sans,10'\n";
  // Written as NAME.partial and renamed once gnuplot succeeds, as every PNG of voltree is.
  // Without a budget above 0 (--budgets 0: the reference alone) there is no curve to draw.
  if (any_point) gp += "set output 'pct_ge_6.png'.suffix\n";
  gp += "set title " + gq(title) + " noenhanced\n";
  gp += "set xlabel 'blocks in the cut'\nset ylabel '% of pixels with {/Symbol D}E >= 6'\n";
  gp += "set logscale x\nset grid\nset key top right noenhanced\nset yrange [0:*]\n";
  gp += "set arrow from graph 0, first " + fmt(kNoticeable, 1) + " to graph 1, first " +
        fmt(kNoticeable, 1) + " nohead dashtype 2 lc rgb '#888888'\n";
  if (any_point) {
    gp += "plot ";
    for (size_t i = 0; i < variants.size(); ++i) {
      gp += (i ? ", \\\n     " : "") + std::string("'pct_ge_6.dat' index ") + std::to_string(i) +
            " using 1:2 with linespoints lw 2 pt 7 ps 0.8 title " + gq(variants[i].label());
    }
  }
  gp += "\n\nset output 'blocks_per_level.png'.suffix\n";
  gp += "unset logscale x\nunset arrow\nset key top left noenhanced\n";
  gp += "set title " + gq(title + ", budget " + std::to_string(levels_budget)) + " noenhanced\n";
  gp += "set xlabel 'level (0 = root)'\nset ylabel 'blocks'\n";
  gp += "set style data histograms\nset style histogram clustered gap 1\n"
        "set style fill solid 0.8 border -1\nset boxwidth 0.9\n";
  gp += "plot for [i=2:" + std::to_string(variants.size() + 1) +
        "] 'blocks_per_level.dat' using i:xtic(1) title columnheader(i)\n";
  st = write_text(dir / "plots.gp", gp);
  if (!st.ok()) return st;

  auto r = run_process({"/bin/sh", "-c", "cd " + gq(dir.string()) + " && exec gnuplot -e \"suffix='.partial'\" plots.gp"});
  if (!r.ok()) return r.status().WithContext("running gnuplot");
  if (r->exit_code == 127) {
    return Status::Unavailable("gnuplot not found (Debian package gnuplot-nox): the results are in " +
                               dir.string() + ", the plots are not");
  }
  if (r->exit_code != 0) {
    std::string err = r->err;
    while (!err.empty() && err.back() == '\n') err.pop_back();
    return Status::Internal("gnuplot failed: " + err);
  }
  for (const char* name : {"pct_ge_6.png", "blocks_per_level.png"}) {
    const fs::path made = dir / (std::string(name) + ".partial");
    std::error_code ec;
    if (!fs::exists(made, ec)) continue;
    fs::rename(made, dir / name, ec);
    if (ec) return Status::IoError("renaming " + made.string() + ": " + ec.message());
  }
  return Status::Ok();
}

int run_compare(int argc, char** argv) {
  CLI::App app{
      "Reproduce the paper's evaluation (docs/PAPER.md §8): the full-resolution reference and, per "
      "budget and metric, the LOD image, its CIELUV ΔE image and the % of pixels with ΔE >= 6; "
      "results.csv/.json, pct_ge_6.png, blocks_per_level.png in DIR."};
  std::string store_path, tf_name, view_text = "30,15,1", size_text = "256x256", out_dir, socket;
  std::string budgets_text, metrics_text, rows_text, gpu_pool_text;
  double oracle_stop = kNoticeable;
  std::string oracle_gain = "mean-de";
  int64_t levels_budget = -1;
  double sampling_rate = 0;
  bool json_out = false;
  app.add_option("STORE", store_path, "store directory")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  app.add_option("--tf", tf_name, "transfer function: a preset (ct-bone, ct-skin-bone, mri) or a ParaView preset JSON file")
      ->required();
  app.add_option("--view", view_text, "camera: azimuth,elevation (degrees),zoom")->capture_default_str();
  app.add_option("--budgets", budgets_text, "block budgets N,N,... (0 = full resolution)")->required();
  app.add_option("--size", size_text, "image size WxH")->capture_default_str();
  app.add_option("--socket", socket, "the daemon's socket, passed to render")->check(cli::NonEmptyPath());
  app.add_option("--rows", rows_text,
                 "named row sets: like (image, image-hist, mse, snrmse, screen: every reading with nu), "
                 "paper (the paper's protocol: image with nu against mse-paper and snrmse-paper, the "
                 "error alone), all (both, and image without visibility); default like when --metrics "
                 "is not given");
  app.add_option("--metrics", metrics_text,
                 "more rows: --metric presets (voltree render --help), each optionally with its "
                 "factors overridden, PRESET+FLAG=VALUE... (FLAG: error, emission, thickness, area, "
                 "visibility; e.g. screen+error=image-de), oracle (each block's importance measured: "
                 "the image with it alone coarse; one render per block) or oracle-greedy (refines "
                 "step by step the block that removes the most dE, every candidate rendered at "
                 "every step; slow): use small images for both");
  app.add_option("--oracle-stop", oracle_stop,
                 "the oracle stops refining once this % of pixels or fewer have dE >= 6 (larger "
                 "budgets get its last cut)")
      ->capture_default_str();
  app.add_option("--oracle-gain", oracle_gain,
                 "the oracle's gain of a refinement: pixels (at dE >= 6, removed), per-block (the "
                 "same per block added) or mean-de (the drop of the mean dE per block added)")
      ->capture_default_str();
  app.add_option("--sampling-rate", sampling_rate,
                 "samples per voxel along each ray, passed to render (default: render's own)");
  app.add_option("--levels-budget", levels_budget,
                 "the budget whose cuts blocks_per_level.png shows (default: the middle one)");
  add_gpu_pool_option(app, &gpu_pool_text);
  app.add_flag("--json", json_out, "print one JSON object (the summary and every row)");
  app.add_option("-o,--output", out_dir, "output folder (created)")
      ->check(cli::NonEmptyPath())->required();
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (auto rc = apply_time("compare", &store_path, time_step)) return *rc;
  if (!parse_wxh(size_text)) {
    return cli::usage_error(app, "--size: expected WxH with sides 1-16384, e.g. 256x256, got '" +
                                     size_text + "'");
  }

  // Malformed values are usage errors before any work, as render's (tools/render_options.cc).
  if (sampling_rate != 0 && (!(sampling_rate >= 1.0) || sampling_rate > 64))
    return cli::usage_error(app, "--sampling-rate must be in [1, 64]");
  if (auto v = render::parse_view(view_text); !v.ok()) return cli::usage_error(app, v.status().message());
  std::vector<int64_t> budgets;
  if (!parse_budgets(budgets_text, &budgets)) {
    std::fprintf(stderr, "voltree compare: --budgets: expected integers >= 0 separated by commas, e.g. 50,150,400, got '%s'\n",
                 budgets_text.c_str());
    return 2;
  }
  const std::map<std::string, OracleGain> gains = {{"pixels", OracleGain::kPixels},
                                                    {"per-block", OracleGain::kPixelsPerBlock},
                                                    {"mean-de", OracleGain::kMeanDePerBlock}};
  if (!gains.count(oracle_gain)) {
    return cli::usage_error(app, "--oracle-gain: expected pixels, per-block or mean-de, got '" + oracle_gain + "'");
  }
  std::vector<std::string> specs;
  if (rows_text.empty() && metrics_text.empty()) rows_text = "like";
  if (!rows_text.empty()) {
    auto set = kRowSets.find(rows_text);
    if (set == kRowSets.end()) {
      return cli::usage_error(app, "--rows: expected like, paper or all, got '" + rows_text + "'");
    }
    specs = set->second;
  }
  for (const auto& m : split_list(metrics_text)) specs.push_back(m);
  std::vector<Variant> variants;
  for (const auto& spec : specs) {
    auto v = parse_variant(spec);
    if (!v.ok()) return cli::usage_error(app, v.status().message());
    const bool seen = std::any_of(variants.begin(), variants.end(),
                                  [&](const Variant& o) { return o.label() == v->label(); });
    if (!seen) variants.push_back(*v);
  }
  // Fail early, with the store's and the TF's own messages, before anything is drawn.
  auto store = Store::Open(store_path);
  if (!store.ok()) return fail("compare", store.status().WithContext("opening " + store_path));
  const Layout& layout = (*store)->layout();
  const StoreMeta& meta = (*store)->meta();
  const int64_t leaves = static_cast<int64_t>(layout.level_nodes(layout.leaf_level()).size());
  auto tf = TransferFunction::Load(tf_name);
  if (!tf.ok()) return fail("compare", tf.status());
  const auto size = parse_wxh(size_text);
  auto view = render::parse_view(view_text);
  if (!view.ok()) return fail("compare", view.status());

  std::error_code ec;
  if (Status st = check_folder_outside_inputs({store_path, tf_name}, out_dir, "--output"); !st.ok()) return fail("compare", st);
  fs::create_directories(out_dir, ec);
  if (ec) return fail("compare", Status::IoError("cannot create " + out_dir + ": " + ec.message()));
  const fs::path dir(out_dir);

  // One GL context, one block source and one frame pipeline for every image.
  auto ctx = render::GlContext::Create();
  if (!ctx.ok()) return fail("compare", ctx.status());
  // Every leaf twice over where that is small; a larger store streams its cuts through a
  // bounded cache (render/frame.h).
  auto opened_source = client::connect_or_local(**store, socket, render_cache_bytes(**store, 0));
  if (!opened_source.ok()) return fail("compare", opened_source.status());
  std::unique_ptr<BlockSource> source = std::move(opened_source).value();
  render::FramePipelineOptions options;
  if (!resolve_gpu_pool(app, gpu_pool_text, &options.render.pool_bytes)) return 2;
  if (sampling_rate > 0) options.render.sampling_rate = sampling_rate;
  auto pipeline = render::FramePipeline::Create(**ctx, **store, *source, options);
  if (!pipeline.ok()) return fail("compare", pipeline.status());
  Status st = (*pipeline)->set_transfer_function(tf->in_stored_units(meta.scale_slope, meta.scale_inter));
  if (!st.ok()) return fail("compare", st);
  const std::string tf_label = tf->name().empty() ? tf_name : tf->name();

  const bool has_metric = true, has_visibility = true;

  // One image as `voltree render --budget B [--metric M] [--no-visibility] --json` makes it.
  auto render_one = [&](int64_t budget, const Variant* v, const std::string& png,
                        render::Image* image, double* wall_ms,
                        const std::vector<NodeId>* cut = nullptr) -> Result<json> {
    const auto t0 = std::chrono::steady_clock::now();
    render::FrameRequest rq;
    rq.view = *view;
    rq.width = size->w;
    rq.height = size->h;
    rq.budget = budget;
    if (v) rq.reading = v->reading;
    rq.cut = cut;
    ASSIGN_OR_RETURN(render::FrameReport report, (*pipeline)->render(rq));
    ASSIGN_OR_RETURN(*image, (*pipeline)->read_image());
    RETURN_IF_ERROR(render::write_png(png, *image));
    *wall_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    return render_json({png, tf_label, &rq, &report, *wall_ms, source.get(), socket, ctx->get()});
  };

  const std::string ref_png = (dir / "ref.png").string();
  double wall = 0;
  render::Image ref_image;
  auto ref = render_one(0, nullptr, ref_png, &ref_image, &wall);
  if (!ref.ok()) return fail("compare", ref.status().WithContext("the reference"));
  const int64_t ref_blocks = ref->value("blocks", int64_t{0});
  if (!json_out) {
    std::fprintf(stderr, "reference: %lld blocks, %.0f ms\n", static_cast<long long>(ref_blocks), wall);
  }

  // The oracle: its refinement order once (the largest budget), its cuts per budget below.
  std::optional<OracleRun> oracle;
  std::optional<OracleImportance> oracle_importance;
  std::optional<render::LodSelector> oracle_selector;
  std::unique_ptr<ErrorModel> oracle_model;
  const bool want_oracle = std::any_of(variants.begin(), variants.end(), [](const Variant& v) { return v.oracle; });
  const bool want_greedy =
      std::any_of(variants.begin(), variants.end(), [](const Variant& v) { return v.spec == "oracle-greedy"; });
  const bool want_importance =
      std::any_of(variants.begin(), variants.end(), [](const Variant& v) { return v.spec == "oracle"; });
  if (want_oracle) {
    auto model = ErrorModel::Load(**store);
    if (!model.ok()) return fail("compare", model.status());
    oracle_model = std::make_unique<ErrorModel>(std::move(*model));
    auto sel = render::LodSelector::Create(*oracle_model, layout, meta.spacing);
    if (!sel.ok()) return fail("compare", sel.status());
    oracle_selector.emplace(std::move(*sel));
    oracle_selector->set_transfer_function((*pipeline)->tf_tables());
    oracle_selector->set_errors(oracle_model->compute((*pipeline)->tf_tables(), ErrorMetric::kMse));
    render::FrameRequest rq;
    rq.view = *view;
    rq.width = size->w;
    rq.height = size->h;
    if (want_importance) {
      const auto t0 = std::chrono::steady_clock::now();
      auto imp = measure_oracle_importance(**pipeline, *oracle_selector, rq, ref_image);
      if (!imp.ok()) return fail("compare", imp.status().WithContext("the oracle"));
      oracle_importance = std::move(*imp);
      if (!json_out) {
        std::fprintf(stderr, "oracle: %lld renders, %.0f ms\n", static_cast<long long>(oracle_importance->renders),
                     std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
      }
    }
  }
  if (want_greedy) {
    render::FrameRequest rq;
    rq.view = *view;
    rq.width = size->w;
    rq.height = size->h;
    int64_t max_budget = 0;
    for (int64_t b : budgets) max_budget = b == 0 ? leaves : std::max(max_budget, b);
    const auto t0 = std::chrono::steady_clock::now();
    auto run = run_oracle(**pipeline, *oracle_selector, rq, ref_image, max_budget, oracle_stop,
                          gains.at(oracle_gain));
    if (!run.ok()) return fail("compare", run.status().WithContext("the oracle"));
    oracle = std::move(*run);
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
    if (!json_out) {
      int64_t reached = -1;
      for (size_t k = 0; k < oracle->blocks.size() && reached < 0; ++k) {
        if (oracle->pct_ge_6[k] <= kNoticeable) reached = oracle->blocks[k];
      }
      std::fprintf(stderr, "oracle-greedy: %zu refinements, %lld renders, %.0f ms; <= %.0f%% at %lld blocks\n",
                   oracle->refined.size(), static_cast<long long>(oracle->renders), ms, kNoticeable,
                   static_cast<long long>(reached));
    }
  }
  const render::Camera camera = (*pipeline)->geometry().camera(*view, size->w, size->h);

  std::vector<Row> rows;
  for (int64_t budget : budgets) {
    for (const auto& v : variants) {
      Row row;
      row.variant = v;
      row.budget = budget;
      row.image = file_label(v, budget) + ".png";
      row.diff_image = "de_" + file_label(v, budget) + ".png";
      render::Image image;
      std::vector<NodeId> cut;
      const bool oracle_cut_row = v.oracle && budget > 0;  // budget 0: full resolution
      if (oracle_cut_row && v.spec == "oracle-greedy") cut = oracle_cut(*oracle, *oracle_selector, camera, budget);
      if (oracle_cut_row && v.spec == "oracle") {
        cut = oracle_selector->select_by(camera, oracle_importance->importance, oracle_importance->tie, budget).nodes;
      }
      auto r = render_one(budget, &v, (dir / row.image).string(), &image, &wall,
                          oracle_cut_row ? &cut : nullptr);
      if (!r.ok()) return fail("compare", r.status());
      row.blocks = r->value("blocks", int64_t{0});
      row.blocks_per_level = blocks_per_level(*r);
      if (r->contains("visibility") && (*r)["visibility"].is_boolean()) {
        row.visibility = (*r)["visibility"].get<bool>() ? "on" : "off";
      } else if (r->contains("visibility") && (*r)["visibility"].is_string()) {
        row.visibility = (*r)["visibility"].get<std::string>();
      } else {
        row.visibility = has_visibility ? (v.reading.visibility ? "on" : "off") : "n/a";
      }
      if (v.oracle) row.visibility = "n/a";
      for (const auto& k : kTimingKeys) {
        if (r->contains(k) && (*r)[k].is_number()) row.timings[k] = (*r)[k].get<double>();
      }
      if (r->contains("timings") && (*r)["timings"].is_object()) {
        for (auto it = (*r)["timings"].begin(); it != (*r)["timings"].end(); ++it) {
          if (it.value().is_number()) row.timings[it.key()] = it.value().get<double>();
        }
      }
      row.timings["wall_ms"] = wall;
      // `voltree diff ref.png IMAGE -o DIFF`: the same ΔE, on the same 8-bit images.
      auto d = render::delta_e(ref_image, image);
      if (!d.ok()) return fail("compare", d.status());
      st = render::write_png((dir / row.diff_image).string(), render::delta_e_image(*d));
      if (!st.ok()) return fail("compare", st);
      row.pct_ge_6 = d->pct_ge_6;
      row.mean_de = d->mean;
      row.max_de = d->max;
      if (!json_out) {
        std::fprintf(stderr, "  %-14s budget %6lld: %6lld blocks, %7.3f%% ΔE>=6, mean ΔE %.3f (%.0f ms)\n",
                     v.label().c_str(), static_cast<long long>(budget), static_cast<long long>(row.blocks),
                     row.pct_ge_6, row.mean_de, wall);
      }
      rows.push_back(std::move(row));
    }
  }

  // The smallest budget at which each variant reaches <= 5% noticeable pixels.
  json summary = json::array();
  std::vector<int64_t> sorted = budgets;
  std::sort(sorted.begin(), sorted.end(), [](int64_t a, int64_t b) {
    // 0 (full resolution) is the largest budget.
    return (a == 0 ? INT64_MAX : a) < (b == 0 ? INT64_MAX : b);
  });
  for (const auto& v : variants) {
    json s{{"metric", v.label()}, {"visibility", "n/a"}, {"label", v.label()}, {"budget", nullptr},
           {"blocks", nullptr},  {"pct_ge_6", nullptr}};
    for (int64_t b : sorted) {
      auto it = std::find_if(rows.begin(), rows.end(),
                             [&](const Row& r) { return r.variant.label() == v.label() && r.budget == b; });
      if (it == rows.end()) continue;
      s["visibility"] = it->visibility;
      if (it->pct_ge_6 <= kNoticeable) {
        s["budget"] = b;
        s["blocks"] = it->blocks;
        s["pct_ge_6"] = it->pct_ge_6;
        break;
      }
    }
    summary.push_back(s);
  }

  if (levels_budget < 0) {
    std::vector<int64_t> positive;
    for (int64_t b : sorted) {
      if (b > 0) positive.push_back(b);
    }
    levels_budget = positive.empty() ? 0 : positive[positive.size() / 2];
  }

  json all{{"store", store_path},
           {"tf", tf_name},
           {"view", view_text},
           {"size", size_text},
           {"sampling_rate", sampling_rate > 0 ? json(sampling_rate) : json(nullptr)},
           {"leaves", leaves},
           {"reference", {{"image", "ref.png"}, {"blocks", ref_blocks}, {"render", *ref}}},
           {"lod_metrics", has_metric},
           {"visibility_flag", has_visibility},
           {"threshold_pct_ge_6", kNoticeable},
           {"levels_budget", levels_budget},
           {"summary", summary},
           {"rows", json::array()}};
  for (const auto& r : rows) all["rows"].push_back(row_json(r));
  st = write_text(dir / "results.csv", csv(rows));
  if (st.ok()) st = write_text(dir / "results.json", all.dump(2) + "\n");
  if (!st.ok()) return fail("compare", st);
  st = plot(dir, variants, rows, levels_budget,
            fs::path(store_path).filename().string() + " " + tf_name + " view " + view_text);
  if (!st.ok()) return fail("compare", st);

  if (json_out) {
    all["dir"] = out_dir;
    std::printf("%s\n", all.dump().c_str());
    return 0;
  }
  std::printf("smallest budget with <= %.0f%% of pixels at ΔE >= 6 (reference: %lld blocks, %s, view %s)\n",
              kNoticeable, static_cast<long long>(ref_blocks), tf_name.c_str(), view_text.c_str());
  std::printf("%-14s %-10s %8s %8s %10s\n", "metric", "visibility", "budget", "blocks", "% ΔE>=6");
  for (const auto& s : summary) {
    if (s["budget"].is_null()) {
      std::printf("%-14s %-10s %8s %8s %10s\n", s["metric"].get<std::string>().c_str(),
                  s["visibility"].get<std::string>().c_str(), "-", "-", "not reached");
    } else {
      std::printf("%-14s %-10s %8lld %8lld %10.3f\n", s["metric"].get<std::string>().c_str(),
                  s["visibility"].get<std::string>().c_str(), static_cast<long long>(s["budget"].get<int64_t>()),
                  static_cast<long long>(s["blocks"].get<int64_t>()), s["pct_ge_6"].get<double>());
    }
  }
  const bool curve = std::any_of(budgets.begin(), budgets.end(), [](int64_t b) { return b > 0; });
  std::printf("wrote %s/{results.csv,results.json,ref.png,%sblocks_per_level.png} and %zu LOD + ΔE images\n",
              out_dir.c_str(), curve ? "pct_ge_6.png," : "", rows.size());
  return 0;
}

}  // namespace
VOLTREE_COMMAND("compare", "the paper's evaluation: ΔE of LOD images per metric and budget", run_compare);
}  // namespace voltree::tools
