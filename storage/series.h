// Time series: the steps of a 4-D volume (a NIfTI with dim[4] > 1, a 4-D NRRD with its time
// axis last, or a folder of numbered volumes) as one folder holding `series.json` and one
// ordinary store per step (t0000.voltree, t0001.voltree, ...), all of one geometry (dims,
// type, block). A step is a store like any other, so every tool, the daemon and the viewer
// read it unchanged; `--time T` names step T of a series (resolve_step), and voltreed given
// a series serves every step.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "storage/import.h"
#include "storage/status.h"

namespace voltree {

inline constexpr const char* kSeriesMagic = "voltree-series";

struct SeriesInfo {
  std::string path;
  std::vector<std::string> steps;  // the step stores, in time order
};

// True when `path` is a folder with a series.json.
bool is_series(const std::string& path);

// Reads series.json. Errors: NotFound, Corruption (a bad manifest or a missing step).
Result<SeriesInfo> open_series(const std::string& path);

// The store a tool opens for `path` and `--time`: step T of a series, or `path` itself
// when it is a store and no time is given (a store has only step 0). Errors:
// InvalidArgument for a series without a time ("give --time 0..N-1"), a time out of range,
// or a time given for a store that is not a series.
Result<std::string> resolve_step(const std::string& path, std::optional<int> time);

// Imports one store per step (open_step(t) opens step t's reader, anew for each pass) into
// `out`, built as OUT.partial and renamed into place once every step and the manifest are
// written, so a killed import leaves no series. `force` replaces an existing series or
// store (only those). report: the last step's, with every step's warnings.
Status import_series(int steps, const std::function<ReaderFactory(int)>& open_step, const std::string& out,
                     const ImportOptions& options, ImportReport* report,
                     const std::function<void(int step)>& on_step = nullptr);

}  // namespace voltree
