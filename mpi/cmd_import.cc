// voltree-mpi import: `voltree import` of one volume as a task farm over MPI ranks
// (mpi/import_farm.h); the store is the one `voltree import` writes, bit for bit.
#include <CLI/CLI.hpp>
#include <cmath>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "mpi/import_farm.h"
#include "mpi/mpi_util.h"
#include "storage/synth.h"
#include "tools/command.h"

namespace voltree::mpi {
namespace {

int run_mpi_import(int argc, char** argv) {
  CLI::App app{"Build a store from a volume on MPI ranks: a task farm over octree subtrees, restartable; the\n"
               "store voltree import builds, byte for byte (lossless, format 6)."};
  std::string input, output, dims, type, spacing, block = "32", quantize = "uniform";
  uint64_t seed = 1;
  bool big_endian = false, force = false, json = false;
  int64_t header = 0, min_tasks = 0;
  int level = ImportOptions{}.zstd_level;
  app.add_option("INPUT", input, "a volume file as voltree import reads it, or synth:KIND:WxHxD")->required();
  app.add_option("-o,--output", output, "store directory to create")->required();
  app.add_option("--dims", dims, "raw: dimensions XxYxZ (x fastest)");
  app.add_option("--type", type, "raw and synth: voxel type u8|u16|i16|f32|i8|u32|i32|f64 (synth: default u8)");
  app.add_option("--seed", seed, "synth: random seed")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_flag("--big-endian", big_endian, "raw: values are big-endian");
  app.add_option("--header-bytes", header, "raw: bytes to skip at the start")->check(CLI::NonNegativeNumber);
  app.add_option("--spacing", spacing, "voxel spacing XxYxZ in mm (default from the file, else 1x1x1)");
  app.add_option("--block", block, "voxels per block: N or XxYxZ, even sides")->capture_default_str();
  app.add_option("--quantize", quantize, "non-byte data to 256 levels for the summary tables: uniform|histogram")
      ->capture_default_str();
  app.add_option("--zstd-level", level, "zstd level for the coefficients (1..22)")
      ->check(CLI::Range(1, 22))
      ->capture_default_str();
  app.add_option("--min-tasks", min_tasks, "subtree tasks at least (0: 4 per rank); the store is the same either way")
      ->capture_default_str();
  app.add_flag("-f,--force", force, "replace an existing store");
  app.add_flag("--json", json, "print the result as one JSON object");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;

  FarmOptions o;
  o.input = input;
  o.seed = seed;
  o.min_tasks = min_tasks;
  o.raw.big_endian = big_endian;
  o.raw.header_bytes = header;
  if (!dims.empty() && !(o.raw.dims = parse_dims(dims))) return cli::usage_error(app, "--dims: expected XxYxZ");
  if (!type.empty() && !(o.raw.dtype = parse_dtype(type))) {
    return cli::usage_error(app, "--type: expected u8, u16, i16 or f32");
  }
  if (!spacing.empty()) {
    double x, y, z;
    char c1, c2;
    if (std::sscanf(spacing.c_str(), "%lf%c%lf%c%lf", &x, &c1, &y, &c2, &z) != 5 || !(x > 0) || !(y > 0) ||
        !(z > 0) || !std::isfinite(x) || !std::isfinite(y) || !std::isfinite(z)) {
      return cli::usage_error(app, "--spacing: expected XxYxZ in mm");
    }
    o.raw.spacing = Vec3{x, y, z};
  }
  const auto b = parse_dims(block, true);
  if (!b) return cli::usage_error(app, "--block: expected N or XxYxZ");
  o.import.block = *b;
  if (quantize == "histogram") {
    o.import.quantize = Quantizer::Mode::kHistogram;
  } else if (quantize != "uniform") {
    return cli::usage_error(app, "--quantize: expected uniform or histogram");
  }
  o.import.zstd_level = level;
  o.import.overwrite = force;
  o.import.threads = 1;  // the ranks are the workers
  // The source recorded in the store, as voltree import records it.
  o.import.source_name = input;
  o.synth = is_synth_spec(input);
  if (o.synth) {
    SynthOptions synth;
    if (Status s = parse_synth_spec(input, &synth); !s.ok()) return cli::usage_error(app, s.message());
    if (o.raw.dims || big_endian || header != 0) {
      return cli::usage_error(app, "--dims, --big-endian and --header-bytes are for raw files");
    }
    o.import.source_name = input + " --type " + dtype_name(o.raw.dtype.value_or(DataType::kU8)) + " --seed " +
                           std::to_string(seed);
  }

  FarmReport rep;
  const Status st = run_import_farm(o, output, &rep);
  if (!st.ok()) return fail_on_rank0("mpi import", st);
  if (rank() != 0) return 0;
  const StoreMeta& m = rep.import.meta;
  if (json) {
    const nlohmann::json j = {{"store", output},
                              {"ranks", ranks()},
                              {"dims", m.dims.ToString()},
                              {"type", dtype_name(m.dtype)},
                              {"levels", m.levels},
                              {"nodes", m.nodes},
                              {"split_level", rep.split_level},
                              {"slabs", rep.slabs},
                              {"subtrees", rep.subtrees},
                              {"slabs_done_before", rep.slabs_done_before},
                              {"subtrees_done_before", rep.subtrees_done_before},
                              {"subtrees_rank0", rep.subtrees_mine},
                              {"stage_seconds", rep.stage_seconds},
                              {"code_seconds", rep.code_seconds},
                              {"merge_seconds", rep.merge_seconds},
                              {"stored_bytes", m.stored_bytes},
                              {"table_bytes", m.table_bytes}};
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("wrote %s: %s %s, %lld nodes in %d levels, on %d ranks: %lld subtrees of level %d (%lld done "
                "before), stage %.1f s, subtrees %.1f s, merge %.1f s\n",
                output.c_str(), m.dims.ToString().c_str(), dtype_name(m.dtype), static_cast<long long>(m.nodes),
                m.levels, ranks(), static_cast<long long>(rep.subtrees), rep.split_level,
                static_cast<long long>(rep.subtrees_done_before), rep.stage_seconds, rep.code_seconds,
                rep.merge_seconds);
  }
  return 0;
}

}  // namespace
VOLTREE_COMMAND("import", "build a store on the MPI ranks (a task farm over subtrees, restartable)", run_mpi_import);
}  // namespace voltree::mpi
