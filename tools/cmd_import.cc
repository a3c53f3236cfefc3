// voltree import: a volume file -> a wavelet-tree store.
#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "storage/errors.h"
#include "storage/import.h"
#include "storage/lazy_errors.h"
#include "storage/series.h"
#include "storage/store.h"
#include "storage/synth.h"
#include "tools/command.h"
#include "tools/progress.h"

namespace voltree::tools {
namespace {

int run_import(int argc, char** argv) {
  CLI::App app{"Build a wavelet-tree store from a volume (raw, NRRD, NIfTI-1 or -2, a DICOM series, a TIFF\n"
               "stack), or from a procedural volume generated on the fly: INPUT synth:KIND:WxHxD (KIND rm,\n"
               "noise, marschner-lobb; --type and --seed as for voltree synth, default u8 and 1), the same\n"
               "store as voltree synth to a file and its import, without the file. A 4-D NIfTI or a folder\n"
               "of volumes makes a time series (one store per step; --time T reads one).\n"
               "Lossless by default; the format comes from the extension (a folder: TIFFs, volumes or DICOM)."};
  std::string input, output, dims, type, spacing, block = "32", quantize = "uniform", memory = "1G";
  double threshold = 0;
  bool opt_store_apron = false;
  int level = ImportOptions().zstd_level, threads = 0;
  int64_t header = 0;
  uint64_t seed = 1;
  bool big_endian = false, force = false, json = false, quiet = false, tables = false;
  std::string series;
  app.add_option("INPUT", input,
                 "volume: .raw/.bin/.dat (needs --dims, --type), .nrrd, .nhdr, .nii, .nii.gz, .tif/.tiff "
                 "(a page per plane), a folder of numbered TIFFs or of volumes (a time series), a DICOM series "
                 "(its folder, or one of its files); or synth:KIND:WxHxD (e.g. synth:rm:2048x2048x2048)")->required();
  app.add_option("--series", series, "DICOM: the Series Instance UID to read from a folder of several series");
  app.add_option("-o,--output", output, "store directory to create (e.g. ct.voltree)")
      ->check(cli::NonEmptyPath())->required();
  app.add_option("--dims", dims, "raw: dimensions XxYxZ (x fastest)");
  app.add_option("--type", type, std::string("raw and synth: voxel type ") + dtype_choices() + " (synth: default u8)");
  app.add_option("--seed", seed, "synth: random seed (as voltree synth --seed)")
      ->check(CLI::NonNegativeNumber)
      ->capture_default_str();
  app.add_flag("--big-endian", big_endian, "raw: values are big-endian");
  app.add_option("--header-bytes", header, "raw: bytes to skip at the start")->check(CLI::NonNegativeNumber);
  app.add_option("--spacing", spacing, "voxel spacing XxYxZ in mm (default from the file, else 1x1x1)");
  app.add_option("--block", block, "voxels per block: N or XxYxZ, even sides")->capture_default_str();
  app.add_flag("--store-apron", opt_store_apron,
               "also store each block's one-voxel apron (store format 2): ~18% larger, but a cut's "
               "blocks rebuild without decoding their neighbours");
  app.add_option("--threshold", threshold, "zero detail coefficients with |d| <= T (0 = lossless)")->capture_default_str();
  app.add_option("--quantize", quantize, "non-byte data to 256 levels for the summary tables: uniform|histogram")->capture_default_str();
  app.add_option("--zstd-level", level, "zstd level for the coefficients (1..22)")
      ->check(CLI::Range(1, 22))
      ->capture_default_str();
  app.add_option("--memory", memory,
                 "peak memory for slabs, e.g. 512M, 2G (default 1G, raised to what one slab needs up to half "
                 "the RAM; given, it is a bound)")
      ->capture_default_str();
  // Bounded as voltreed's --workers: each thread holds a scratch of its own (a 100000 asked
  // for 24 GiB and was killed by the OOM killer).
  app.add_option("--threads", threads, "worker threads (0 = all cores)")
      ->capture_default_str()
      ->check(CLI::Range(0, 256));
  app.add_flag("--tables", tables,
               "also write the decoded tables file STORE/tables (as voltree summarize --tables): the image "
               "metric's viewers then start at once; 1-2 KiB a node more on disk");
  app.add_flag("-f,--force", force, "replace an existing store");
  app.add_flag("--json", json, "print the result as one JSON object");
  app.add_flag("-q,--quiet", quiet, "no progress bar");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;

  RawOptions raw;
  raw.big_endian = big_endian;
  raw.header_bytes = header;
  raw.dicom_series = series;
  raw.decode_threads = threads;  // a folder of TIFFs decodes on the import's threads
  if (!dims.empty()) {
    raw.dims = parse_dims(dims);
    if (!raw.dims) return cli::usage_error(app, "--dims '" + dims + "': expected XxYxZ, each side >= 1");
  }
  if (!type.empty()) {
    raw.dtype = parse_dtype(type);
    if (!raw.dtype) return cli::usage_error(app, "--type '" + type + "': expected " + dtype_choices());
  }
  if (!spacing.empty()) {
    double x, y, z;
    char c1, c2;
    if (std::sscanf(spacing.c_str(), "%lf%c%lf%c%lf", &x, &c1, &y, &c2, &z) != 5 || !(x > 0) || !(y > 0) ||
        !(z > 0) || !std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z))
      return cli::usage_error(app, "--spacing '" + spacing + "': expected XxYxZ in mm, each > 0");
    raw.spacing = Vec3{x, y, z};
  }
  ImportOptions opt;
  auto b = parse_dims(block, true);
  if (!b) return cli::usage_error(app, "--block '" + block + "': expected N or XxYxZ");
  opt.block = *b;
  if (!(threshold >= 0) || !std::isfinite(threshold))
    return cli::usage_error(app, "--threshold must be a finite number >= 0 (0 = lossless)");
  opt.threshold = threshold;
  opt.store_apron = opt_store_apron;
  if (quantize == "uniform") opt.quantize = Quantizer::Mode::kUniform;
  else if (quantize == "histogram") opt.quantize = Quantizer::Mode::kHistogram;
  else return cli::usage_error(app, "--quantize: expected uniform or histogram, got '" + quantize + "'");
  opt.zstd_level = level;
  uint64_t memory_bytes = 0;
  if (!cli::size_option(app, "--memory", memory, &memory_bytes)) return 2;
  opt.memory_limit = memory_bytes;
  opt.memory_limit_grows = app.count("--memory") == 0;
  opt.threads = threads;
  opt.overwrite = force;
  {
    // Absolute, so that what the store names (info; export's check that it never replaces
    // the store's source) is the same file from any directory.
    std::error_code ec;
    const std::filesystem::path abs = std::filesystem::absolute(input, ec);
    opt.source_name = ec ? input : abs.lexically_normal().string();
  }
  // A block size or level the import refuses is a usage error (2), as a malformed one is.
  if (Status st = check_import_options(opt); !st.ok()) return cli::usage_error(app, st.message());
  ProgressBar bar(!quiet && stderr_is_tty());
  opt.progress = [&](const ImportProgress& p) { bar.update(p.phase, p.done, p.total); };
  ReaderFactory factory = [&]() -> Result<std::unique_ptr<VolumeReader>> {
    auto r = open_volume(input, raw);
    if (!r.ok()) return r.status();
    std::unique_ptr<VolumeReader> v = std::move(r).value();
    return v;
  };
  if (is_synth_spec(input)) {
    SynthOptions synth;
    if (Status s = parse_synth_spec(input, &synth); !s.ok()) return fail("import", s) + 1;  // usage: 2
    if (raw.dims || big_endian || header != 0)
      return fail("import", Status::InvalidArgument("--dims, --big-endian and --header-bytes are for raw files; a synth: "
                                                    "input has its dims in the spec")) + 1;
    synth.dtype = raw.dtype.value_or(DataType::kU8);
    synth.seed = seed;
    opt.source_name = input + " --type " + dtype_name(synth.dtype) + " --seed " + std::to_string(seed);
    const std::optional<Vec3> spacing_override = raw.spacing;
    factory = [synth, spacing_override, threads, opt]() -> Result<std::unique_ptr<VolumeReader>> {
      // Before the generator, which sets its scale over whole planes (synth:rm:60000^3 grew
      // to 4 GB with nothing said, then the slab check would have refused it).
      RETURN_IF_ERROR(check_import_memory(synth.dims, synth.dtype, opt).status());
      return open_synth_reader(synth, threads, spacing_override);
    };
  }
  ImportReport rep;
  auto steps = count_time_steps(input);
  if (!steps.ok()) return fail("import", steps.status());
  Status s;
  if (*steps > 1) {  // a time series: one store per step (storage/series.h)
    auto open_step = [&](int t) -> ReaderFactory {
      return [&, t]() -> Result<std::unique_ptr<VolumeReader>> {
        RawOptions step = raw;
        step.time_step = t;
        return open_volume(input, step);
      };
    };
    const int64_t n = *steps;
    s = import_series(static_cast<int>(n), open_step, output, opt, &rep, [&](int t) {
      opt.progress = [&, t](const ImportProgress& p) {
        bar.update("step " + std::to_string(t + 1) + "/" + std::to_string(n) + " " + p.phase, p.done, p.total);
      };
    });
  } else {
    s = import_volume(factory, output, opt, &rep);
  }
  bar.finish();
  for (const std::string& w : rep.warnings) std::fprintf(stderr, "voltree import: warning: %s\n", w.c_str());
  if (!s.ok()) return fail("import", s);
  if (tables) {
    // Every store made (a series: each step), as summarize --tables writes it.
    std::vector<std::string> made{output};
    if (auto series_made = open_series(output); series_made.ok()) made = series_made->steps;
    for (const std::string& path : made) {
      auto opened = Store::Open(path);
      if (!opened.ok()) return fail("import", opened.status());
      ProgressBar tables_bar(!quiet && stderr_is_tty());
      Status st = LazyErrors::WriteTablesFile(**opened, threads > 0 ? threads : ErrorModel::PassThreads(),
                                              [&](int64_t done, int64_t total) { tables_bar.update("tables", done, total); });
      if (!st.ok()) return fail("import", st.WithContext("the store is made; writing its tables file"));
    }
  }
  const StoreMeta& m = rep.meta;
  double ratio = m.stored_bytes ? static_cast<double>(m.raw_bytes) / m.stored_bytes : 0;
  // The headline is the store's file, what the disk holds (voltree info splits it).
  int64_t file_bytes = 0, last_step_bytes = 0;
  int64_t series_steps = 1;
  std::string last_step = output;  // what the per-store line describes
  if (auto series = open_series(output); series.ok()) {
    series_steps = static_cast<int64_t>(series->steps.size());
    for (const std::string& step : series->steps) {
      if (auto opened = Store::Open(step); opened.ok()) {
        last_step_bytes = (*opened)->file_bytes();
        file_bytes += last_step_bytes;
      }
    }
    if (!series->steps.empty()) last_step = series->steps.back();
  } else if (auto opened = Store::Open(output); opened.ok()) {
    file_bytes = last_step_bytes = (*opened)->file_bytes();
  }
  const int64_t raw_bytes = m.raw_bytes * series_steps;
  const double file_ratio = file_bytes ? static_cast<double>(raw_bytes) / file_bytes : 0;
  if (json) {
    nlohmann::json j{{"store", output}, {"dims", {m.dims.x, m.dims.y, m.dims.z}},
                     {"type", dtype_name(m.dtype)}, {"levels", m.levels}, {"nodes", m.nodes},
                     {"empty_nodes", m.empty_nodes}, {"raw_bytes", m.raw_bytes},
                     {"stored_bytes", m.stored_bytes}, {"apron_bytes", m.apron_bytes},
                     {"table_bytes", m.table_bytes}, {"ratio", ratio}, {"coefficient_ratio", ratio},
                     {"file_bytes", file_bytes}, {"file_ratio", file_ratio}, {"seconds", rep.seconds},
                     {"nonfinite_voxels", m.nonfinite_voxels}, {"warnings", rep.warnings},
                     {"time_steps", series_steps}};
    if (rep.lossy) {
      j["max_abs_error"] = rep.max_abs_error;
      j["rmse"] = rep.rmse;
      j["psnr_db"] = rep.psnr_db;
    }
    std::printf("%s\n", j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace).c_str());
  } else {
    // A series: its total first, then the last step's own line (its size, not the total's).
    if (series_steps > 1)
      std::printf("%s: a time series of %lld steps (--time 0..%lld), %.2f MiB on disk, %s than the raw "
                  "volumes; the last step:\n",
                  output.c_str(), static_cast<long long>(series_steps), static_cast<long long>(series_steps - 1),
                  file_bytes / 1048576.0, size_ratio_text(file_ratio).c_str());
    const double step_ratio = last_step_bytes ? static_cast<double>(m.raw_bytes) / last_step_bytes : 0;
    std::printf("%s: %.2f MiB on disk, %s than the raw volume, %s (coefficients %.2fx, tables "
                "%.2f%% of raw); %s %s, %d levels, %lld nodes (%lld empty), %.2fs\n",
                last_step.c_str(), last_step_bytes / 1048576.0, size_ratio_text(step_ratio).c_str(), m.threshold > 0 ? "lossy" : "lossless",
                ratio, 100.0 * m.table_bytes / m.raw_bytes, m.dims.ToString().c_str(), dtype_name(m.dtype),
                m.levels, static_cast<long long>(m.nodes), static_cast<long long>(m.empty_nodes), rep.seconds);
  }
  if (m.nonfinite_voxels > 0 && !json)
    std::printf("%lld non-finite voxels (Inf or NaN) stored exactly, left out of the value range and the tables\n",
                static_cast<long long>(m.nonfinite_voxels));
  if (rep.lossy && !json)
    std::printf("lossy (threshold %g): max |error| %g, RMSE %.4g, PSNR %.2f dB\n", m.threshold,
                rep.max_abs_error, rep.rmse, rep.psnr_db);
  return 0;
}

}  // namespace
VOLTREE_COMMAND("import", "build a wavelet-tree store from a volume file", run_import);
}  // namespace voltree::tools
