// TIFF stacks (libtiff): one multi-page TIFF (a page per plane) or a folder of numbered
// single-page TIFFs, in natural order (slice2 before slice10). u8, i8, u16, i16, u32, i32, f32 and f64 grey
// pages, in strips or tiles, with any compression libtiff decodes. The spacing comes from
// --spacing, else from ImageJ's metadata (ImageDescription "spacing=", "unit=" and the X/Y
// resolution), converted to mm.
#include <tiffio.h>

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdarg>
#include <cstring>
#include <filesystem>
#include <map>
#include <sstream>

#include "storage/reader_stream.h"

namespace voltree::reader {
namespace {

namespace fs = std::filesystem;

// libtiff reports through global handlers; the last error of this thread is kept so that
// a failed call can say why, and nothing is printed.
thread_local std::string g_tiff_error;
void on_tiff_error(const char* module, const char* fmt, va_list ap) {
  char buf[512];
  std::vsnprintf(buf, sizeof buf, fmt, ap);
  g_tiff_error = (module ? std::string(module) + ": " : std::string()) + buf;
}
void on_tiff_warning(const char*, const char*, va_list) {}

void install_handlers() {
  static const bool done = [] {
    TIFFSetErrorHandler(on_tiff_error);
    TIFFSetWarningHandler(on_tiff_warning);
    return true;
  }();
  (void)done;
}

Status tiff_error(const std::string& file, const std::string& what) {
  std::string why = g_tiff_error.empty() ? "" : " (" + g_tiff_error + ")";
  g_tiff_error.clear();
  return Status::Corruption(file + ": " + what + why);
}

struct TiffCloser {
  void operator()(TIFF* t) const { TIFFClose(t); }
};
using TiffPtr = std::unique_ptr<TIFF, TiffCloser>;

// What one page holds, as far as the volume needs it.
struct Page {
  int64_t width = 0, height = 0;
  DataType dtype = DataType::kU8;
  bool operator==(const Page& o) const { return width == o.width && height == o.height && dtype == o.dtype; }
};

Result<Page> describe_page(TIFF* t, const std::string& file) {
  uint32_t w = 0, h = 0;
  uint16_t bits = 1, format = SAMPLEFORMAT_UINT, samples = 1;
  TIFFGetField(t, TIFFTAG_IMAGEWIDTH, &w);
  TIFFGetField(t, TIFFTAG_IMAGELENGTH, &h);
  TIFFGetFieldDefaulted(t, TIFFTAG_BITSPERSAMPLE, &bits);
  TIFFGetFieldDefaulted(t, TIFFTAG_SAMPLEFORMAT, &format);
  TIFFGetFieldDefaulted(t, TIFFTAG_SAMPLESPERPIXEL, &samples);
  if (w == 0 || h == 0) return Status::InvalidArgument(file + ": a page without width or height");
  if (samples != 1)
    return Status::InvalidArgument(file + ": " + std::to_string(samples) +
                                   " samples per pixel (colour); voltree reads grey pages");
  Page p{w, h, DataType::kU8};
  if (bits == 8 && format == SAMPLEFORMAT_UINT) p.dtype = DataType::kU8;
  else if (bits == 16 && format == SAMPLEFORMAT_UINT) p.dtype = DataType::kU16;
  else if (bits == 16 && format == SAMPLEFORMAT_INT) p.dtype = DataType::kI16;
  else if (bits == 32 && format == SAMPLEFORMAT_IEEEFP) p.dtype = DataType::kF32;
  else if (bits == 8 && format == SAMPLEFORMAT_INT) p.dtype = DataType::kI8;
  else if (bits == 32 && format == SAMPLEFORMAT_UINT) p.dtype = DataType::kU32;
  else if (bits == 32 && format == SAMPLEFORMAT_INT) p.dtype = DataType::kI32;
  else if (bits == 64 && format == SAMPLEFORMAT_IEEEFP) p.dtype = DataType::kF64;
  else
    return Status::InvalidArgument(file + ": " + std::to_string(bits) + "-bit " +
                                   (format == SAMPLEFORMAT_INT ? "signed" : format == SAMPLEFORMAT_IEEEFP ? "float" : "unsigned") +
                                   " pixels; voltree reads u8, i8, u16, i16, u32, i32, f32 and f64 TIFF");
  return p;
}

// Decodes the current page of t into out (width * height values, host order).
Status read_page(TIFF* t, const std::string& file, const Page& page, char* out) {
  const size_t vs = dtype_size(page.dtype);
  const size_t row_bytes = static_cast<size_t>(page.width) * vs;
  if (TIFFIsTiled(t)) {
    uint32_t tw = 0, th = 0;
    TIFFGetField(t, TIFFTAG_TILEWIDTH, &tw);
    TIFFGetField(t, TIFFTAG_TILELENGTH, &th);
    if (tw == 0 || th == 0) return Status::InvalidArgument(file + ": a tiled page without a tile size");
    std::vector<char> tile(static_cast<size_t>(TIFFTileSize(t)));
    for (uint32_t y0 = 0; y0 < page.height; y0 += th) {
      for (uint32_t x0 = 0; x0 < page.width; x0 += tw) {
        if (TIFFReadTile(t, tile.data(), x0, y0, 0, 0) < 0) return tiff_error(file, "cannot decode a tile");
        const uint32_t rows = std::min<uint32_t>(th, static_cast<uint32_t>(page.height - y0));
        const size_t cols = std::min<size_t>(tw, static_cast<size_t>(page.width - x0));
        for (uint32_t r = 0; r < rows; ++r)
          std::memcpy(out + (y0 + r) * row_bytes + x0 * vs, tile.data() + static_cast<size_t>(r) * tw * vs, cols * vs);
      }
    }
    return Status::Ok();
  }
  uint32_t rows_per_strip = 0;
  TIFFGetFieldDefaulted(t, TIFFTAG_ROWSPERSTRIP, &rows_per_strip);
  rows_per_strip = std::min<uint32_t>(std::max<uint32_t>(rows_per_strip, 1), static_cast<uint32_t>(page.height));
  const tstrip_t strips = TIFFNumberOfStrips(t);
  for (tstrip_t s = 0; s < strips; ++s) {
    const int64_t y0 = static_cast<int64_t>(s) * rows_per_strip;
    if (y0 >= page.height) break;
    const int64_t rows = std::min<int64_t>(rows_per_strip, page.height - y0);
    if (TIFFReadEncodedStrip(t, s, out + y0 * row_bytes, static_cast<tmsize_t>(rows * row_bytes)) < 0)
      return tiff_error(file, "cannot decode strip " + std::to_string(s));
  }
  return Status::Ok();
}

// "spacing=2.5" and "unit=micron" of an ImageJ description, and mm per unit.
struct ImageJ {
  bool present = false;
  double spacing = 0;
  std::string spacing_text;  // as written ("" when the description has no spacing=)
  std::string unit;
  int64_t images = 0, channels = 1, frames = 1;
};

ImageJ parse_imagej(TIFF* t) {
  ImageJ j;
  const char* desc = nullptr;
  if (!TIFFGetField(t, TIFFTAG_IMAGEDESCRIPTION, &desc) || !desc || std::strncmp(desc, "ImageJ=", 7) != 0) return j;
  j.present = true;
  std::stringstream in(desc);
  std::string line;
  while (std::getline(in, line)) {
    const size_t eq = line.find('=');
    if (eq == std::string::npos) continue;
    const std::string k = line.substr(0, eq), v = line.substr(eq + 1);
    if (k == "spacing") j.spacing = std::atof(v.c_str()), j.spacing_text = v;
    else if (k == "unit") j.unit = v;
    else if (k == "images") j.images = std::atoll(v.c_str());
    else if (k == "channels") j.channels = std::atoll(v.c_str());
    else if (k == "frames") j.frames = std::atoll(v.c_str());
  }
  return j;
}

// mm per unit, 0 for a unit voltree does not know.
double mm_per(const std::string& unit) {
  static const std::map<std::string, double> kUnits = {
      {"mm", 1},     {"millimeter", 1}, {"millimetre", 1}, {"cm", 10},     {"m", 1000},       {"micron", 1e-3},
      {"um", 1e-3},  {"\xc2\xb5m", 1e-3}, {"\\u00B5m", 1e-3}, {"micrometer", 1e-3}, {"nm", 1e-6}, {"nanometer", 1e-6}};
  auto it = kUnits.find(unit);
  return it == kUnits.end() ? 0 : it->second;
}

// The spacing a first page's ImageJ metadata gives, in mm; a warning when there is none.
Vec3 imagej_spacing(TIFF* t, const ImageJ& j, const std::string& file, std::vector<std::string>* warnings) {
  if (!j.present) {
    warnings->push_back(file + ": no ImageJ metadata: spacing 1x1x1 used (give --spacing)");
    return Vec3{1, 1, 1};
  }
  const double mm = j.unit.empty() ? 1 : mm_per(j.unit);
  if (mm == 0) warnings->push_back(file + ": ImageJ unit '" + j.unit + "' unknown: its values taken as mm");
  const double scale = mm == 0 ? 1 : mm;
  float xres = 0, yres = 0;
  TIFFGetField(t, TIFFTAG_XRESOLUTION, &xres);
  TIFFGetField(t, TIFFTAG_YRESOLUTION, &yres);
  Vec3 s{1, 1, 1};
  if (xres > 0) s.x = scale / xres;
  if (yres > 0) s.y = scale / yres;
  if (j.spacing > 0 && std::isfinite(j.spacing)) {
    s.z = scale * j.spacing;
  } else if (!j.spacing_text.empty()) {
    warnings->push_back(file + ": ImageJ spacing=" + j.spacing_text + " is not a spacing: 1 used for z (give --spacing)");
  }
  return s;
}

bool is_tiff_name(const std::string& name) {
  std::string l = lower(name);
  return ends_with(l, ".tif") || ends_with(l, ".tiff");
}

// Planes from the pages of one file, or from one page of each file in order.
class TiffReader final : public VolumeReader {
 public:
  TiffReader(std::string name, VolumeInfo info, Page page, std::vector<std::string> files, TiffPtr stack,
             int threads)
      : name_(std::move(name)), info_(std::move(info)), page_(page), files_(std::move(files)),
        stack_(std::move(stack)), threads_(threads) {}
  const VolumeInfo& info() const override { return info_; }

  Status read_planes(int64_t z0, int64_t nz, void* out) override {
    RETURN_IF_ERROR(check_plane_range(name_, z0, nz, next_z_, info_.dims.z));
    const int64_t plane = info_.dims.x * info_.dims.y * static_cast<int64_t>(dtype_size(info_.dtype));
    auto into = [&](int64_t z) { return static_cast<char*>(out) + (z - z0) * plane; };
    if (stack_) {
      for (int64_t z = z0; z < z0 + nz; ++z) RETURN_IF_ERROR(read_stack_page(z, into(z)));
    } else {  // one file per plane: decoded side by side
      RETURN_IF_ERROR(decode_in_parallel(nz, threads_, [&](int64_t k) { return read_file(z0 + k, into(z0 + k)); }));
    }
    next_z_ = z0 + nz;
    return Status::Ok();
  }

 private:
  Status read_stack_page(int64_t z, char* out) {
    if (!TIFFSetDirectory(stack_.get(), static_cast<tdir_t>(z))) return tiff_error(name_, "no page " + std::to_string(z));
    return check_and_read(stack_.get(), name_ + " page " + std::to_string(z), out);
  }

  // Thread-safe: each call opens its own file (libtiff's errors are kept per thread).
  Status read_file(int64_t z, char* out) const {
    TiffPtr t(TIFFOpen(files_[z].c_str(), "r"));
    if (!t) return tiff_error(files_[z], "cannot open as TIFF");
    return check_and_read(t.get(), files_[z], out);
  }

  Status check_and_read(TIFF* t, const std::string& what, char* out) const {
    ASSIGN_OR_RETURN(Page p, describe_page(t, what));
    if (!(p == page_))
      return Status::InvalidArgument(what + ": " + std::to_string(p.width) + "x" + std::to_string(p.height) + " " +
                                     dtype_name(p.dtype) + ", the first page is " + std::to_string(page_.width) + "x" +
                                     std::to_string(page_.height) + " " + dtype_name(page_.dtype) + ": not one volume");
    return read_page(t, what, page_, out);
  }

  std::string name_;
  VolumeInfo info_;
  Page page_;
  std::vector<std::string> files_;
  TiffPtr stack_;  // a multi-page file, or null for a folder
  int threads_;
  int64_t next_z_ = 0;
};

}  // namespace

namespace {
// A folder of numbered slices whose numbers skip (s002 then s005): the missing planes would
// go unnoticed and the stack's depth be wrong. Names of one pattern (the same text around
// their last number) are checked; the step is the smallest between neighbours (1, or 2
// for every other slice). Ok for names of mixed patterns or of repeated numbers.
Status check_numbering(const std::string& folder, const std::vector<std::string>& sorted) {
  if (sorted.size() < 3) return Status::Ok();
  struct Numbered {
    std::string stem;  // the name with its last number replaced by '#'
    uint64_t n;
    std::string name;
  };
  std::vector<Numbered> v;
  for (const std::string& f : sorted) {
    const std::string name = fs::path(f).filename().string();
    const size_t end = name.find_last_of("0123456789");
    if (end == std::string::npos) return Status::Ok();
    size_t begin = end;
    while (begin > 0 && std::isdigit(static_cast<unsigned char>(name[begin - 1]))) --begin;
    if (end - begin + 1 > 18) return Status::Ok();
    v.push_back({name.substr(0, begin) + "#" + name.substr(end + 1), std::stoull(name.substr(begin, end - begin + 1)), name});
    if (v.back().stem != v.front().stem) return Status::Ok();
  }
  uint64_t step = UINT64_MAX;
  for (size_t i = 1; i < v.size(); ++i) {
    // Two names with one number (scan_001_v2, scan_002_v2: the last number is not the
    // slice's; or s01 and s1): not a numbering this can judge.
    if (v[i].n == v[i - 1].n) return Status::Ok();
    step = std::min(step, v[i].n - v[i - 1].n);
  }
  for (size_t i = 1; i < v.size(); ++i) {
    if (v[i].n - v[i - 1].n == step) continue;
    const uint64_t missing = (v[i].n - v[i - 1].n) / step - 1;
    return Status::InvalidArgument(folder + ": the slices skip from " + v[i - 1].name + " to " + v[i].name + " (" +
                                   std::to_string(missing) + (missing == 1 ? " slice" : " slices") +
                                   " missing); the stack would be too short and its planes misplaced");
  }
  return Status::Ok();
}
}  // namespace

bool folder_holds_tiff(const std::string& dir) {
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(dir, ec)) {
    if (e.is_regular_file(ec) && is_tiff_name(e.path().filename().string())) return true;
  }
  return false;
}

Result<std::unique_ptr<VolumeReader>> open_tiff(const std::string& path, const RawOptions& raw) {
  install_handlers();
  std::error_code ec;
  std::vector<std::string> files;
  TiffPtr first;
  VolumeInfo info;
  info.format = "tiff";
  if (fs::is_directory(path, ec)) {
    for (const auto& e : fs::directory_iterator(path, ec)) {
      const std::string name = e.path().filename().string();
      if (e.is_regular_file(ec) && name[0] != '.' && is_tiff_name(name)) files.push_back(e.path().string());
    }
    if (ec) return Status::IoError(path + ": cannot list: " + ec.message());
    if (files.empty()) return Status::InvalidArgument(path + ": no .tif or .tiff file");
    std::sort(files.begin(), files.end(), natural_less);
    RETURN_IF_ERROR(check_numbering(path, files));
    first.reset(TIFFOpen(files[0].c_str(), "r"));
    if (!first) return tiff_error(files[0], "cannot open as TIFF");
    info.dims.z = static_cast<int64_t>(files.size());
    for (const std::string& f : files) {
      TiffPtr t(TIFFOpen(f.c_str(), "r"));
      if (!t) return tiff_error(f, "cannot open as TIFF");
      if (TIFFNumberOfDirectories(t.get()) != 1)
        return Status::InvalidArgument(f + ": " + std::to_string(TIFFNumberOfDirectories(t.get())) +
                                       " pages; a folder stack needs one page per file");
    }
  } else {
    first.reset(TIFFOpen(path.c_str(), "r"));
    if (!first) return tiff_error(path, "cannot open as TIFF");
    g_tiff_error.clear();
    info.dims.z = TIFFNumberOfDirectories(first.get());
    // A chain of pages that breaks off (a file cut short) is damage, not a shorter stack.
    if (!g_tiff_error.empty()) return tiff_error(path, "the chain of pages is damaged after page " + std::to_string(info.dims.z));
    files.push_back(path);
  }
  const std::string& name0 = files[0];
  ASSIGN_OR_RETURN(Page page, describe_page(first.get(), name0));
  const ImageJ ij = parse_imagej(first.get());
  if (ij.channels > 1 || ij.frames > 1)
    return Status::InvalidArgument(name0 + ": an ImageJ hyperstack of " + std::to_string(ij.channels) + " channels and " +
                                   std::to_string(ij.frames) + " frames; voltree reads one channel of one time point");
  if (ij.images > info.dims.z && files.size() == 1)
    return Status::InvalidArgument(name0 + ": ImageJ says " + std::to_string(ij.images) + " images but the file has " +
                                   std::to_string(info.dims.z) +
                                   " pages (a stack ImageJ wrote past 4 GiB as one page); save it as an image sequence");
  info.dims.x = page.width;
  info.dims.y = page.height;
  info.dtype = page.dtype;
  info.spacing = imagej_spacing(first.get(), ij, name0, &info.warnings);
  if (raw.spacing) info.warnings.clear();  // --spacing given: nothing was assumed
  info.files = files;
  RETURN_IF_ERROR(apply_header_overrides(path, raw, info));
  TiffPtr stack = files.size() == 1 && !fs::is_directory(path, ec) ? std::move(first) : nullptr;
  return std::unique_ptr<VolumeReader>(
      std::make_unique<TiffReader>(path, std::move(info), page, std::move(files), std::move(stack),
                                   raw.decode_threads));
}

}  // namespace voltree::reader
