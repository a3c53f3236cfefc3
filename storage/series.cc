#include "storage/series.h"

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>

#include "storage/output_path.h"
#include "storage/store.h"

namespace voltree {
namespace {

namespace fs = std::filesystem;

std::string step_name(int t) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "t%04d.voltree", t);
  return buf;
}

std::string manifest(const std::string& dir) { return dir + "/series.json"; }

// A partial series left by a killed import holds only step stores (whole or partial) and
// the manifest: it is removed. Anything else at that path is not ours and is refused.
Status remove_stale_partial_series(const std::string& partial) {
  std::error_code ec;
  const fs::file_status st = fs::symlink_status(partial, ec);
  if (!fs::exists(st)) return Status::Ok();
  if (!fs::is_directory(st))
    return Status::InvalidArgument(partial + " exists and is not a partial series: not replaced");
  for (const auto& e : fs::directory_iterator(partial, ec)) {
    const std::string name = e.path().filename().string();
    const bool step = name.size() >= 13 && name[0] == 't' && name.compare(5, 8, ".voltree") == 0 &&
                      std::all_of(name.begin() + 1, name.begin() + 5, [](char c) { return c >= '0' && c <= '9'; });
    if (name != "series.json" && !step)
      return Status::InvalidArgument(partial + " holds " + name + ", which a series import does not write: not removed");
  }
  fs::remove_all(partial, ec);
  if (ec) return Status::IoError(partial + ": cannot remove: " + ec.message());
  return Status::Ok();
}

}  // namespace

bool is_series(const std::string& path) {
  std::error_code ec;
  return fs::is_directory(path, ec) && fs::is_regular_file(manifest(path), ec);
}

Result<SeriesInfo> open_series(const std::string& path) {
  if (!is_series(path)) return Status::NotFound(path + ": not a voltree time series (no series.json)");
  std::ifstream f(manifest(path));
  nlohmann::json j = nlohmann::json::parse(f, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded() || !j.is_object() || j.value("magic", "") != kSeriesMagic || !j["steps"].is_array() ||
      j["steps"].empty())
    return Status::Corruption(manifest(path) + ": not a voltree series manifest");
  SeriesInfo s;
  s.path = path;
  for (const auto& step : j["steps"]) {
    if (!step.is_string() || step.get<std::string>().find('/') != std::string::npos)
      return Status::Corruption(manifest(path) + ": a step that is not a store name");
    s.steps.push_back(path + "/" + step.get<std::string>());
    std::error_code ec;
    if (!fs::is_directory(s.steps.back(), ec)) return Status::Corruption(path + ": step " + s.steps.back() + " is missing");
  }
  return s;
}

Result<std::string> resolve_step(const std::string& path, std::optional<int> time) {
  if (!is_series(path)) {
    if (time && *time != 0)
      return Status::InvalidArgument("--time " + std::to_string(*time) + ": " + path +
                                     " is a single volume, not a time series");
    return path;
  }
  ASSIGN_OR_RETURN(SeriesInfo s, open_series(path));
  const int n = static_cast<int>(s.steps.size());
  if (!time)
    return Status::InvalidArgument(path + " is a time series of " + std::to_string(n) + " steps: give --time 0.." +
                                   std::to_string(n - 1));
  if (*time < 0 || *time >= n)
    return Status::InvalidArgument("--time " + std::to_string(*time) + " out of range: " + path + " has steps 0.." +
                                   std::to_string(n - 1));
  return s.steps[static_cast<size_t>(*time)];
}

Status import_series(int steps, const std::function<ReaderFactory(int)>& open_step, const std::string& out,
                     const ImportOptions& options, ImportReport* report, const std::function<void(int)>& on_step) {
  std::error_code ec;
  const bool exists = fs::exists(fs::symlink_status(out, ec));
  if (exists) {
    const bool replaceable = is_series(out) || Store::Open(out).ok();
    if (!options.overwrite || !replaceable || fs::is_symlink(fs::symlink_status(out, ec)))
      return Status::InvalidArgument(out + " exists" +
                                     (replaceable ? std::string("; --force replaces it")
                                                  : std::string(" and is not a voltree store or series: not replaced")));
  }
  const std::string partial = out + ".partial";
  RETURN_IF_ERROR(remove_stale_partial_series(partial));
  if (!fs::create_directories(partial, ec) || ec) return Status::IoError(partial + ": cannot create: " + ec.message());
  auto fail = [&](Status s) {
    fs::remove_all(partial, ec);
    return s;
  };
  nlohmann::json names = nlohmann::json::array();
  std::vector<std::string> warnings;
  for (int t = 0; t < steps; ++t) {
    if (on_step) on_step(t);
    ImportOptions o = options;
    o.overwrite = false;
    ImportReport r;
    Status s = import_volume(open_step(t), partial + "/" + step_name(t), o, &r);
    for (const std::string& w : r.warnings) warnings.push_back("step " + std::to_string(t) + ": " + w);
    if (!s.ok()) return fail(s.WithContext("step " + std::to_string(t)));
    // One volume over time: every step is drawn in the place, grid and type of step 0.
    if (t > 0) {
      const StoreMeta& a = report->meta;
      const StoreMeta& b = r.meta;
      const bool same_spacing = a.spacing.x == b.spacing.x && a.spacing.y == b.spacing.y && a.spacing.z == b.spacing.z;
      if (!(a.dims == b.dims) || a.dtype != b.dtype || !same_spacing) {
        auto describe = [](const StoreMeta& m) {
          char sp[96];
          std::snprintf(sp, sizeof sp, "%gx%gx%g mm", m.spacing.x, m.spacing.y, m.spacing.z);
          return m.dims.ToString() + " " + dtype_name(m.dtype) + ", " + sp;
        };
        return fail(Status::InvalidArgument("step " + std::to_string(t) + " is " + describe(b) + ", step 0 " +
                                            describe(a) + ": the steps of a time series must agree in size, "
                                            "type and spacing"));
      }
    }
    names.push_back(step_name(t));
    *report = r;
  }
  report->warnings = warnings;
  {
    std::ofstream m(manifest(partial));
    m << nlohmann::json{{"magic", kSeriesMagic}, {"steps", names}}.dump(2) << "\n";
    if (!m) return fail(Status::IoError(manifest(partial) + ": cannot write"));
  }
  RETURN_IF_ERROR(fsync_parent_dir(manifest(partial)));
  // The old one is moved aside before the new one goes in, and removed only after.
  const std::string old = out + ".old";
  if (exists) {
    fs::remove_all(old, ec);
    fs::rename(out, old, ec);
    if (ec) return fail(Status::IoError(out + ": cannot move aside: " + ec.message()));
  }
  fs::rename(partial, out, ec);
  if (ec) return fail(Status::IoError(out + ": cannot rename into place: " + ec.message()));
  RETURN_IF_ERROR(fsync_parent_dir(out));
  if (exists) fs::remove_all(old, ec);
  return Status::Ok();
}

}  // namespace voltree
