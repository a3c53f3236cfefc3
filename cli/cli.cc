#include "cli/cli.h"

#include <algorithm>
#include <cctype>
#include <cstdio>
#include <filesystem>
#include <regex>
#include <string>

#include "storage/store.h"
#include "storage/types.h"

#ifndef VOLTREE_VERSION
#define VOLTREE_VERSION "unknown"
#endif

namespace voltree::cli {

const char* version() {
  // From the store's own constants: a literal here said 2-4 while the build read 2-6.
  static const std::string v = std::string(VOLTREE_VERSION) + " (store formats " +
                               std::to_string(kOldestReadableFormatVersion) + "-" +
                               std::to_string(kStoreFormatVersion) + ")";
  return v.c_str();
}

CLI::Validator NonEmptyPath() {
  return CLI::Validator([](std::string& path) { return path.empty() ? std::string("an empty path") : std::string(); },
                        "");
}

CLI::Validator PngPath() {
  return CLI::Validator(
      [](std::string& path) {
        if (path.empty()) return std::string("an empty path");
        const std::string ext = std::filesystem::path(path).extension().string();
        std::string lower(ext.size(), '\0');
        std::transform(ext.begin(), ext.end(), lower.begin(), [](unsigned char c) { return std::tolower(c); });
        if (!ext.empty() && lower != ".png") return path + ": PNG is written; name it .png";
        return std::string();
      },
      "");
}

namespace {
// CLI11's wording of a few usage errors, said plainly: "--size: At Most 1 required but
// received 2", "The following argument was not expected: b", and a range up to DBL_MAX
// written out in 309 digits (--seed -1).
std::string plain(const std::string& m) {
  std::smatch g;
  static const std::regex twice(R"(^(.*): At Most (\d+) required but received (\d+)$)");
  if (std::regex_match(m, g, twice)) return g[1].str() + " given " + g[3].str() + " times; give it " +
                                            (g[2].str() == "1" ? std::string("once") : "at most " + g[2].str() + " times");
  static const std::regex extra(R"(^The following arguments? (?:was|were) not expected: (.*)$)");
  if (std::regex_match(m, g, extra)) return "unexpected argument " + g[1].str();
  static const std::regex huge(R"(^(.*)Value (\S+) not in range (\S+) to \d{30,}\S*$)");
  if (std::regex_match(m, g, huge)) {
    std::string low = g[3].str();
    if (low.find('.') != std::string::npos) {  // "0.000000" -> "0"
      while (!low.empty() && low.back() == '0') low.pop_back();
      if (!low.empty() && low.back() == '.') low.pop_back();
    }
    return g[1].str() + g[2].str() + " is below " + low;
  }
  return m;
}
}  // namespace

std::optional<int> parse(CLI::App& app, int argc, char** argv) {
  if (app.get_name().empty() && argc > 0) app.name(argv[0]);
  app.set_version_flag("--version", std::string(app.get_name()) + " " + version());
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp&) {
    std::fputs(app.help().c_str(), stdout);
    return 0;
  } catch (const CLI::CallForAllHelp&) {
    std::fputs(app.help("", CLI::AppFormatMode::All).c_str(), stdout);
    return 0;
  } catch (const CLI::CallForVersion& e) {
    std::printf("%s\n", e.what());
    return 0;
  } catch (const CLI::ParseError& e) {
    // CLI11 checks required arguments before unknown ones; a mistyped flag is the more
    // useful thing to name ("voltree info --jsn" is not "STORE is required").
    const auto extras = app.remaining();
    if (!extras.empty() && extras.front().rfind("-", 0) == 0) {
      return usage_error(app, "unknown option " + extras.front());
    }
    return usage_error(app, plain(e.what()));
  }
  return std::nullopt;
}

int usage_error(const CLI::App& app, const std::string& message) {
  std::fprintf(stderr, "%s: %s\nrun '%s --help' for the options\n", app.get_name().c_str(),
               message.c_str(), app.get_name().c_str());
  return 2;
}

bool size_option(const CLI::App& app, const char* option, std::string_view text, uint64_t* out) {
  if (auto v = parse_bytes(text)) {
    *out = *v;
    return true;
  }
  usage_error(app, std::string(option) + ": expected a size like 512M, 2G or 1T, got '" +
                       std::string(text) + "'");
  return false;
}

}  // namespace voltree::cli
