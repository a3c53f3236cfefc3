// The LOD reading's command-line options, declared once for `voltree render` and `voltree
// view` (render/lod.h: --metric presets, --error × --emission × --thickness × --area ×
// --visibility; an explicit flag overrides the preset's value).
#pragma once

#include <CLI/CLI.hpp>
#include <string>

#include "render/lod.h"
#include "storage/status.h"

namespace voltree::tools {

struct ReadingOptions {
  std::string metric = "screen";  // the measured best: README, docs/RESULTS.md
  std::string error, emission, thickness, area, visibility;  // "": the preset's
  bool no_visibility = false;     // the same as --visibility off
};

// Adds --metric, --error, --emission, --thickness, --area, --visibility, --no-visibility.
void add_reading_options(CLI::App& app, ReadingOptions* options);

// The reading the options name. Errors: InvalidArgument naming the option and its values.
Result<render::LodReading> resolve_reading(const ReadingOptions& options);

// The help text of the reading (what `voltree render --help` prints after the options).
std::string reading_help();

}  // namespace voltree::tools
