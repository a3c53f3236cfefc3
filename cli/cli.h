// The command-line conventions every voltree binary shares (`voltree COMMAND`, `voltreed`).
//
// Exit codes: 0 success (and --help, --version), 1 failure (one line on stderr), 2 usage
// (an unknown flag, a missing or malformed argument). One parse wrapper gives every command
// the same codes and messages; without it CLI11 returns its own error numbers (105, 106, 109).
#pragma once

#include <CLI/CLI.hpp>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>

namespace voltree::cli {

// "0.1.0 (store formats 2-6)": what --version prints after the program's name (the formats
// this build reads, from storage/store.h).
const char* version();

// Adds --version to `app` and parses. Nullopt: go on. Otherwise the exit code to return at
// once: 0 after --help or --version (printed on stdout), 2 after a usage error (printed on
// stderr as "PROGRAM: message" with a pointer to --help).
std::optional<int> parse(CLI::App& app, int argc, char** argv);

// Prints "PROGRAM: message" and "run 'PROGRAM --help' for the options" on stderr; returns 2.
int usage_error(const CLI::App& app, const std::string& message);

// For an option naming a path to write (-o): an empty one (-o '', an unset shell variable)
// is a usage error at parse, not an "I/O error: : rename failed" after the work.
CLI::Validator NonEmptyPath();
// A PNG output: not empty, and a name with an extension ends in .png (any case), since PNG
// is what is written: "x.jpg" was a PNG under another name.
CLI::Validator PngPath();

// A byte size option ("512M", "2g", "1.5GiB", "2T"): true and *out set, or false after
// printing a usage error naming the option.
bool size_option(const CLI::App& app, const char* option, std::string_view text, uint64_t* out);

}  // namespace voltree::cli
