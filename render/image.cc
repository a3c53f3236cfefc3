#include "render/image.h"

#include <png.h>

#include <cerrno>
#include <csetjmp>
#include <cstdio>
#include <cstring>
#include <memory>

#include <unistd.h>

#include "storage/output_path.h"

namespace voltree::render {

namespace {
struct FileCloser {
  void operator()(FILE* f) const {
    if (f) std::fclose(f);
  }
};
using File = std::unique_ptr<FILE, FileCloser>;

// libpng reports errors through longjmp; the message is kept here first.
struct PngError {
  char message[256] = "unknown libpng error";
};
void on_png_error(png_structp png, png_const_charp msg) {
  auto* e = static_cast<PngError*>(png_get_error_ptr(png));
  std::snprintf(e->message, sizeof e->message, "%s", msg);
  png_longjmp(png, 1);
}
void on_png_warning(png_structp, png_const_charp) {}

// The PNG itself into `f`, flushed and synced.
Status encode_png(FILE* f, const std::string& name, const Image& image) {
  PngError err;
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &err, on_png_error, on_png_warning);
  if (!png) return Status::Internal("png_create_write_struct failed");
  png_infop info = png_create_info_struct(png);
  if (!info) {
    png_destroy_write_struct(&png, nullptr);
    return Status::Internal("png_create_info_struct failed");
  }
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_write_struct(&png, &info);
    return Status::IoError("writing " + name + ": " + err.message);
  }
  png_init_io(png, f);
  png_set_IHDR(png, info, static_cast<png_uint_32>(image.width),
               static_cast<png_uint_32>(image.height), 8, PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
               PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_set_compression_level(png, 6);
  png_write_info(png, info);
  for (int y = 0; y < image.height; ++y) {
    png_write_row(png, const_cast<png_bytep>(image.pixel(0, y)));
  }
  png_write_end(png, nullptr);
  png_destroy_write_struct(&png, &info);
  if (std::fflush(f) != 0) return Status::IoError("writing " + name + ": " + std::strerror(errno));
  if (::fsync(fileno(f)) != 0) return Status::IoError("syncing " + name + ": " + std::strerror(errno));
  return Status::Ok();
}
}  // namespace

Status write_png(const std::string& path, const Image& image) {
  if (image.width <= 0 || image.height <= 0 ||
      image.rgb.size() != static_cast<size_t>(image.width) * image.height * 3) {
    return Status::InvalidArgument("write_png: empty or inconsistent image");
  }
  const std::string partial = path + ".partial";
  RETURN_IF_ERROR(remove_stale_partial_file(partial));
  Result<int> fd = create_exclusive(partial);
  if (!fd.ok()) return Status::IoError("cannot write " + path + ": " + fd.status().message());
  File f(::fdopen(*fd, "wb"));
  if (!f) {
    const int e = errno;
    ::close(*fd);
    ::unlink(partial.c_str());
    return Status::IoError("cannot write " + path + ": " + std::strerror(e));
  }
  Status st = encode_png(f.get(), partial, image);
  if (std::fclose(f.release()) != 0 && st.ok()) st = Status::IoError("writing " + partial + ": " + std::strerror(errno));
  if (st.ok() && std::rename(partial.c_str(), path.c_str()) != 0)
    st = Status::IoError("renaming " + partial + " to " + path + ": " + std::strerror(errno));
  if (!st.ok()) {
    ::unlink(partial.c_str());
    return st;
  }
  return fsync_parent_dir(path);
}

Result<Image> read_png(const std::string& path) {
  File f(std::fopen(path.c_str(), "rb"));
  if (!f) {
    if (errno == ENOENT) return Status::NotFound("no such image: " + path);
    return Status::IoError("cannot read " + path + ": " + std::strerror(errno));
  }
  unsigned char sig[8];
  if (std::fread(sig, 1, 8, f.get()) != 8 || png_sig_cmp(sig, 0, 8) != 0) {
    return Status::InvalidArgument(path + " is not a PNG file");
  }
  PngError err;
  png_structp png = png_create_read_struct(PNG_LIBPNG_VER_STRING, &err, on_png_error, on_png_warning);
  if (!png) return Status::Internal("png_create_read_struct failed");
  png_infop info = png_create_info_struct(png);
  if (!info) {
    png_destroy_read_struct(&png, nullptr, nullptr);
    return Status::Internal("png_create_info_struct failed");
  }
  Image img;
  if (setjmp(png_jmpbuf(png))) {
    png_destroy_read_struct(&png, &info, nullptr);
    // libpng's "Read Error" is its stdio reader meeting the end of the file.
    const std::string what = std::strcmp(err.message, "Read Error") == 0
                                 ? std::string("the file ends early (a truncated copy?)")
                                 : "damaged PNG data (" + std::string(err.message) + ")";
    return Status::InvalidArgument(path + ": " + what);
  }
  png_init_io(png, f.get());
  png_set_sig_bytes(png, 8);
  png_read_info(png, info);
  // A header may claim any size: what no render or diff makes (2^28 pixels, 768 MiB of RGB)
  // is refused before the pixels are allocated.
  if (static_cast<uint64_t>(png_get_image_width(png, info)) * png_get_image_height(png, info) > (uint64_t{1} << 28)) {
    const std::string dims = std::to_string(png_get_image_width(png, info)) + "x" +
                             std::to_string(png_get_image_height(png, info));
    png_destroy_read_struct(&png, &info, nullptr);
    return Status::Unsupported("reading " + path + ": a " + dims + " image is larger than the 2^28 pixels voltree reads");
  }
  const png_byte colour = png_get_color_type(png, info);
  const png_byte depth = png_get_bit_depth(png, info);
  if (colour == PNG_COLOR_TYPE_PALETTE) png_set_palette_to_rgb(png);
  if (colour == PNG_COLOR_TYPE_GRAY && depth < 8) png_set_expand_gray_1_2_4_to_8(png);
  if (depth == 16) png_set_strip_16(png);
  if (colour == PNG_COLOR_TYPE_GRAY || colour == PNG_COLOR_TYPE_GRAY_ALPHA) png_set_gray_to_rgb(png);
  if (png_get_valid(png, info, PNG_INFO_tRNS)) png_set_tRNS_to_alpha(png);
  if (colour & PNG_COLOR_MASK_ALPHA || png_get_valid(png, info, PNG_INFO_tRNS)) {
    png_color_16 black{};
    png_set_background(png, &black, PNG_BACKGROUND_GAMMA_SCREEN, 0, 1.0);
  }
  png_read_update_info(png, info);
  img.width = static_cast<int>(png_get_image_width(png, info));
  img.height = static_cast<int>(png_get_image_height(png, info));
  const size_t rowbytes = png_get_rowbytes(png, info);
  if (rowbytes != static_cast<size_t>(img.width) * 3) {
    png_destroy_read_struct(&png, &info, nullptr);
    return Status::Unsupported("reading " + path + ": unexpected PNG layout");
  }
  img.rgb.resize(rowbytes * img.height);
  for (int y = 0; y < img.height; ++y) png_read_row(png, img.pixel(0, y), nullptr);
  png_read_end(png, nullptr);
  png_destroy_read_struct(&png, &info, nullptr);
  return img;
}

}  // namespace voltree::render
