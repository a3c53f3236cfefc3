// voltree synth: procedural test volumes of any size (storage/synth.h), streamed to a raw
// file plus a NRRD sidecar (.nhdr) so the result opens by itself in import and elsewhere.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "storage/synth.h"
#include "tools/command.h"
#include "tools/progress.h"

namespace voltree::tools {
namespace {

int run_synth(int argc, char** argv) {
  CLI::App app{"Write a procedural volume (raw + NRRD sidecar), streamed plane by plane.\n"
               "KIND: rm (Richtmyer-Meshkov-like mixing layer), noise (multi-octave fBm),\n"
               "marschner-lobb. The same KIND, dims, type and seed give the same bytes."};
  std::string kind, dims, output, type = "u8";
  uint64_t seed = 1;
  int threads = 0;
  bool json = false, quiet = false;
  app.add_option("KIND", kind, "rm | noise | marschner-lobb")->required();
  app.add_option("--dims", dims, "dimensions XxYxZ (x fastest), any sizes")->required();
  app.add_option("-o,--output", output, "raw file to write (OUT.raw; OUT.nhdr is written beside it)")
      ->check(cli::NonEmptyPath())->required();
  app.add_option("--type", type, std::string("voxel type ") + dtype_choices())->capture_default_str();
  app.add_option("--seed", seed, "random seed")->check(CLI::NonNegativeNumber)->capture_default_str();
  app.add_option("--threads", threads, "generator threads (0 = all cores)")
      ->capture_default_str()
      ->check(CLI::Range(0, 256));
  app.add_flag("--json", json, "print the result as one JSON object");
  app.add_flag("-q,--quiet", quiet, "no progress bar");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;

  SynthOptions opt;
  auto k = parse_synth_kind(kind);
  if (!k) return cli::usage_error(app, "unknown KIND '" + kind + "': expected rm, noise or marschner-lobb");
  opt.kind = *k;
  auto d = parse_dims(dims);
  if (!d) return cli::usage_error(app, "--dims '" + dims + "': expected XxYxZ, each side >= 1");
  opt.dims = *d;
  auto t = parse_dtype(type);
  if (!t) return cli::usage_error(app, "--type '" + type + "': expected " + dtype_choices());
  opt.dtype = *t;
  opt.seed = seed;

  ProgressBar bar(!quiet && stderr_is_tty());
  SynthWriteOptions w;
  w.threads = threads;
  w.progress = [&](int64_t done, int64_t total) { bar.update("synth", done, total); };
  auto r = write_synth_volume(opt, output, w);
  bar.finish();
  if (!r.ok()) return fail("synth", r.status());

  const double mb = static_cast<double>(r->bytes) / 1e6;
  if (json) {
    nlohmann::json j = {{"kind", synth_kind_name(opt.kind)},
                        {"dims", {opt.dims.x, opt.dims.y, opt.dims.z}},
                        {"type", dtype_name(opt.dtype)},
                        {"seed", opt.seed},
                        {"raw", r->raw_path},
                        {"nhdr", r->nhdr_path},
                        {"bytes", r->bytes},
                        {"seconds", r->seconds},
                        {"mb_per_s", r->seconds > 0 ? mb / r->seconds : 0.0}};
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("wrote %s (%s %s %s, %.1f MB in %.1f s, %.0f MB/s) and %s\n", r->raw_path.c_str(),
              synth_kind_name(opt.kind), opt.dims.ToString().c_str(), dtype_name(opt.dtype), mb, r->seconds,
              r->seconds > 0 ? mb / r->seconds : 0.0, r->nhdr_path.c_str());
  std::string stem = r->raw_path;
  if (auto dot = stem.rfind('.'); dot != std::string::npos && stem.find('/', dot) == std::string::npos) {
    stem.resize(dot);
  }
  std::printf("import it with:\n  voltree import %s -o %s.voltree\n", r->nhdr_path.c_str(), stem.c_str());
  return 0;
}

}  // namespace

VOLTREE_COMMAND("synth", "write a procedural test volume (rm, noise, marschner-lobb), streamed", run_synth);

}  // namespace voltree::tools
