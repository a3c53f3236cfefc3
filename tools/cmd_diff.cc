// voltree diff: per-pixel CIELUV ΔE between two images (docs/PAPER.md §8).
#include <CLI/CLI.hpp>
#include <cstdio>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "render/image.h"
#include "render/image_metrics.h"
#include "storage/output_path.h"
#include "tools/command.h"

namespace voltree::tools {
namespace {

int run_diff(int argc, char** argv) {
  CLI::App app{"CIELUV ΔE between two images: mean, max, % of pixels with ΔE >= 6."};
  std::string a_path, b_path, out;
  bool json = false;
  app.add_option("A", a_path, "first PNG")->required();
  app.add_option("B", b_path, "second PNG")->required();
  app.add_option("-o,--output", out, "write a colour-mapped ΔE image (PNG)")
      ->check(cli::PngPath());
  app.add_flag("--json", json, "print one JSON object");
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  // The image replaces only a regular file, never a device, a symlink or one of the inputs.
  if (!out.empty()) {
    if (Status st = check_output_path(out, {a_path, b_path}); !st.ok()) return fail("diff", st);
  }

  auto a = render::read_png(a_path);
  if (!a.ok()) return fail("diff", a.status());
  auto b = render::read_png(b_path);
  if (!b.ok()) return fail("diff", b.status());
  auto d = render::delta_e(*a, *b);
  if (!d.ok()) return fail("diff", d.status());
  if (!out.empty()) {
    Status st = render::write_png(out, render::delta_e_image(*d));
    if (!st.ok()) return fail("diff", st);
  }
  if (json) {
    nlohmann::json j{{"a", a_path},         {"b", b_path},
                     {"width", d->width},   {"height", d->height},
                     {"mean", d->mean},     {"max", d->max},
                     {"pct_ge_6", d->pct_ge_6}, {"count_ge_6", d->count_ge_6}};
    if (!out.empty()) j["diff_image"] = out;
    std::printf("%s\n", j.dump().c_str());
  } else {
    std::printf("ΔE (CIELUV): mean %.3f, max %.2f, %.3f%% of %d pixels >= 6%s%s\n", d->mean, d->max,
                d->pct_ge_6, d->width * d->height, out.empty() ? "" : "; wrote ", out.c_str());
  }
  return 0;
}

}  // namespace
VOLTREE_COMMAND("diff", "CIELUV ΔE between two images", run_diff);
}  // namespace voltree::tools
