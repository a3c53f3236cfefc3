// Images: 8-bit sRGB RGB pixels, top row first, and their PNG files (libpng).
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree::render {

struct Image {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;  // width * height * 3, row-major from the top row
  const uint8_t* pixel(int x, int y) const { return &rgb[3 * (static_cast<size_t>(y) * width + x)]; }
  uint8_t* pixel(int x, int y) { return &rgb[3 * (static_cast<size_t>(y) * width + x)]; }
};

// Writes an 8-bit RGB PNG to PATH.partial, syncs it and renames it over `path`, so that a
// reader never sees half an image and a failed write (a full disk) leaves the file that was
// there whole; no PATH.partial is left behind. Errors: IoError (the file), InvalidArgument
// (empty image, or PATH.partial is not a regular file).
Status write_png(const std::string& path, const Image& image);
// Reads any PNG (palette, grey, 16-bit, alpha) as 8-bit RGB; alpha is dropped (composited
// on black). Errors: NotFound, IoError, InvalidArgument (not a PNG, or corrupt).
Result<Image> read_png(const std::string& path);

}  // namespace voltree::render
