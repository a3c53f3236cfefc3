// voltree hist: the value histogram of a store from its summary tables (no voxel pass),
// as text, JSON or a PNG with the transfer function drawn over it.
#include <CLI/CLI.hpp>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <limits>
#include <nlohmann/json.hpp>

#include "cli/cli.h"
#include "render/image.h"
#include "storage/output_path.h"
#include "storage/store.h"
#include "storage/transfer_function.h"
#include "storage/value_histogram.h"
#include "tools/command.h"

namespace voltree::tools {
namespace {

// Heights on a log scale: a few values (air, background) hold most voxels.
double log_height(double count, double top) { return top > 0 ? std::log1p(count) / top : 0; }

// A 3x5 pixel font for the axis numbers: digits, '-', '.', 'e', '+'. Each glyph is 5
// rows of 3 bits, the top row first.
const uint8_t* glyph(char c) {
  static const uint8_t kDigits[10][5] = {{7, 5, 5, 5, 7}, {2, 6, 2, 2, 7}, {7, 1, 7, 4, 7}, {7, 1, 7, 1, 7},
                                         {5, 5, 7, 1, 1}, {7, 4, 7, 1, 7}, {7, 4, 7, 5, 7}, {7, 1, 1, 1, 1},
                                         {7, 5, 7, 5, 7}, {7, 5, 7, 1, 7}};
  static const uint8_t kMinus[5] = {0, 0, 7, 0, 0}, kDot[5] = {0, 0, 0, 0, 2}, kE[5] = {7, 4, 7, 4, 7},
                       kPlus[5] = {0, 2, 7, 2, 0};
  if (c >= '0' && c <= '9') return kDigits[c - '0'];
  if (c == '-') return kMinus;
  if (c == '.') return kDot;
  if (c == 'e') return kE;
  if (c == '+') return kPlus;
  return nullptr;
}

void fill(render::Image& im, int x0, int y0, int x1, int y1, uint8_t r, uint8_t g, uint8_t b) {
  for (int y = std::max(0, y0); y < std::min(im.height, y1); ++y) {
    for (int x = std::max(0, x0); x < std::min(im.width, x1); ++x) {
      uint8_t* p = im.pixel(x, y);
      p[0] = r, p[1] = g, p[2] = b;
    }
  }
}

// Draws `text` with its top-left corner at (x, y), each font pixel `s` pixels wide.
void draw_text(render::Image& im, int x, int y, const std::string& text, int s) {
  for (char c : text) {
    if (const uint8_t* g = glyph(c)) {
      for (int row = 0; row < 5; ++row) {
        for (int col = 0; col < 3; ++col) {
          if (g[row] & (4 >> col)) fill(im, x + col * s, y + row * s, x + (col + 1) * s, y + (row + 1) * s, 220, 220, 220);
        }
      }
    }
    x += 4 * s;
  }
}

std::string number(double v) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%g", v);
  return buf;
}

// Bars of the histogram (log scale), the TF's opacity curve over them and its colours in
// a bar below, with the value range at five ticks.
render::Image plot(const ValueHistogram& h, const TransferFunction* tf) {
  constexpr int kW = 800, kH = 340, kLeft = 20, kTop = 16, kPlotW = 760, kPlotH = 240, kBarH = 20;
  render::Image im;
  im.width = kW, im.height = kH;
  im.rgb.assign(static_cast<size_t>(kW) * kH * 3, 24);
  fill(im, kLeft, kTop, kLeft + kPlotW, kTop + kPlotH, 12, 12, 16);
  const int n = static_cast<int>(h.bins.size());
  const double top = std::log1p(*std::max_element(h.bins.begin(), h.bins.end()));
  for (int i = 0; i < n; ++i) {
    const int x0 = kLeft + i * kPlotW / n, x1 = kLeft + (i + 1) * kPlotW / n;
    const int bar = static_cast<int>(std::lround(log_height(h.bins[i], top) * kPlotH));
    fill(im, x0, kTop + kPlotH - bar, std::max(x0 + 1, x1), kTop + kPlotH, 110, 115, 130);
  }
  const int bar_y = kTop + kPlotH + 6;
  if (tf) {
    int prev_y = -1;
    for (int x = 0; x < kPlotW; ++x) {
      const Rgba c = tf->sample(h.value_at((x + 0.5) / kPlotW));
      auto u8 = [](float v) { return static_cast<uint8_t>(std::lround(std::clamp(v, 0.0f, 1.0f) * 255)); };
      fill(im, kLeft + x, bar_y, kLeft + x + 1, bar_y + kBarH, u8(c.r), u8(c.g), u8(c.b));
      const int y = kTop + kPlotH - 1 - static_cast<int>(std::lround(std::clamp(c.a, 0.0f, 1.0f) * (kPlotH - 1)));
      const int ya = prev_y < 0 ? y : std::min(prev_y, y), yb = prev_y < 0 ? y : std::max(prev_y, y);
      fill(im, kLeft + x, ya - 1, kLeft + x + 1, yb + 2, 255, 210, 90);
      prev_y = y;
    }
  }
  const int tick_y = bar_y + (tf ? kBarH : 0) + 6;
  for (int t = 0; t <= 4; ++t) {
    const int x = kLeft + t * (kPlotW - 1) / 4;
    fill(im, x, tick_y, x + 1, tick_y + 6, 220, 220, 220);
    const std::string label = number(h.value_at(t / 4.0));
    const int w = static_cast<int>(label.size()) * 8;
    draw_text(im, std::clamp(x - w / 2, 0, kW - w), tick_y + 10, label, 2);
  }
  return im;
}

void print_text(const ValueHistogram& h) {
  const double top = std::log1p(*std::max_element(h.bins.begin(), h.bins.end()));
  constexpr int kWidth = 50;
  for (size_t i = 0; i < h.bins.size(); ++i) {
    const int len = static_cast<int>(std::lround(log_height(h.bins[i], top) * kWidth));
    std::printf("%12.6g .. %-12.6g %12.0f  %s\n", h.bin_lo(static_cast<int>(i)), h.bin_lo(static_cast<int>(i) + 1),
                h.bins[i], std::string(len, '#').c_str());
  }
}

int run_hist(int argc, char** argv) {
  CLI::App app{"The value histogram of a store, from its summary tables (no voxel pass).\n"
               "Counts are the valid voxels of one tree level (the deepest with at most 4096 nodes\n"
               "unless --level says; the leaf level counts every voxel), in data units, bars on a\n"
               "log scale."};
  std::string path, png, tf_name;
  bool json = false;
  int bins = 64, level = -1;
  app.add_option("STORE", path, "store directory")->required();
  int time_step = -1;
  add_time_option(app, &time_step);
  app.add_flag("--json", json, "print one JSON object (bins and the 256 quantiser levels)");
  app.add_option("-o,--output", png, "write the histogram as a PNG image")
      ->check(cli::PngPath());
  app.add_option("--tf", tf_name, "draw this transfer function (preset or ParaView JSON) over the PNG");
  app.add_option("--bins", bins, "even bins over the value range")->check(CLI::Range(1, 4096));
  app.add_option("--level", level, "tree level to count (0 = root; default: the deepest with <= 4096 nodes)")
      ->check(CLI::Range(0, std::numeric_limits<int>::max(), "NONNEGATIVE"));
  if (auto rc = cli::parse(app, argc, argv)) return *rc;
  if (auto rc = apply_time("hist", &path, time_step)) return *rc;
  if (!tf_name.empty() && png.empty()) return cli::usage_error(app, "--tf draws over the PNG: give -o FILE.png too");
  if (!png.empty()) {
    if (Status out = check_output_path(png, {path, tf_name}); !out.ok()) return fail("hist", out);
  }

  std::optional<TransferFunction> tf;
  if (!tf_name.empty()) {
    auto loaded = TransferFunction::Load(tf_name);
    if (!loaded.ok()) return fail("hist", loaded.status());
    tf = std::move(loaded).value();
  }
  auto st = Store::Open(path);
  if (!st.ok()) return fail("hist", st.status().WithContext("opening " + path));
  auto h = value_histogram(**st, bins, level);
  if (!h.ok()) return fail("hist", h.status());

  if (!png.empty()) {
    Status w = render::write_png(png, plot(*h, tf ? &*tf : nullptr));
    if (!w.ok()) return fail("hist", w);
  }
  const Layout& layout = (*st)->layout();
  if (json) {
    nlohmann::json j{{"store", path},
                     {"level", h->level},
                     {"leaf_level", layout.leaf_level()},
                     {"nodes", h->nodes},
                     {"voxels", h->total},
                     {"range", {h->value_min, h->value_max}}};
    nlohmann::json b = nlohmann::json::array(), lv = nlohmann::json::array();
    for (size_t i = 0; i < h->bins.size(); ++i)
      b.push_back({{"lo", h->bin_lo(static_cast<int>(i))}, {"hi", h->bin_lo(static_cast<int>(i) + 1)}, {"count", h->bins[i]}});
    for (int k = 0; k < 256; ++k) lv.push_back({{"value", h->level_values[k]}, {"count", h->level_counts[k]}});
    j["bins"] = b;
    j["levels"] = lv;
    std::printf("%s\n", j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace).c_str());
    return 0;
  }
  std::printf("%s: %llu voxels of level %d of %d (%lld node histograms; %s), values %g..%g\n", path.c_str(),
              static_cast<unsigned long long>(h->total), h->level, layout.leaf_level(), static_cast<long long>(h->nodes),
              h->level == layout.leaf_level() ? "every voxel" : "a lower resolution", h->value_min, h->value_max);
  print_text(*h);
  if (!png.empty()) std::printf("wrote %s\n", png.c_str());
  return 0;
}

}  // namespace
VOLTREE_COMMAND("hist", "value histogram from the summary tables (text, JSON, PNG)", run_hist);
}  // namespace voltree::tools
