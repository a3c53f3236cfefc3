// NRRD (http://teem.sourceforge.net/nrrd/format.html): .nrrd with the data attached after
// the header's blank line, or a header (.nhdr, or .nrrd with "data file") that names a
// detached data file. Supported: 3-D, types uchar/ushort/short/float in their spellings,
// encodings raw and gzip, sizes, spacings or space directions, endian, byte skip, line skip.
// Everything else (ascii/hex/bzip2 encodings, multi-file data, other types) is refused
// with a line naming it, never guessed.
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <sstream>
#include <vector>

#include "storage/reader_stream.h"

namespace voltree::reader {
namespace {

struct NrrdHeader {
  std::map<std::string, std::string> fields;  // lower-case field name -> description
  bool has_blank_line = false;                // attached data follows
  int64_t data_offset = 0;                    // byte after the blank line
};

std::string trim(std::string s) {
  size_t b = s.find_first_not_of(" \t\r\n");
  size_t e = s.find_last_not_of(" \t\r\n");
  return b == std::string::npos ? std::string() : s.substr(b, e - b + 1);
}

std::string lower_copy(std::string s) {
  for (char& c : s) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  return s;
}

// Reads the header line by line up to the blank line (attached data) or the end of the
// file (detached header). Header lines are short; a line over 1 MiB or a header over
// 16 MiB means this is not a NRRD header and is refused rather than slurped.
Result<NrrdHeader> read_header(const std::string& path) {
  std::FILE* f = std::fopen(path.c_str(), "rb");
  if (f == nullptr) return Status::IoError(path + ": cannot open: " + std::strerror(errno));
  NrrdHeader h;
  std::string line;
  int64_t offset = 0;
  int line_no = 0;
  Status st = Status::Ok();
  for (;;) {
    line.clear();
    int c;
    while ((c = std::fgetc(f)) != EOF && c != '\n') {
      line.push_back(static_cast<char>(c));
      if (line.size() > (1u << 20)) break;
    }
    if (c == EOF && line.empty()) break;
    offset += static_cast<int64_t>(line.size()) + (c == '\n' ? 1 : 0);
    ++line_no;
    if (line.size() > (1u << 20) || offset > (int64_t{16} << 20)) {
      st = Status::Corruption(path + ": NRRD header line " + std::to_string(line_no) +
                              " is impossibly long (no blank line before the data?)");
      break;
    }
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line_no == 1) {
      if (line.rfind("NRRD000", 0) != 0 || line.size() != 8 || line[7] < '1' || line[7] > '5') {
        st = Status::Corruption(path + ": not a NRRD file (first line is not NRRD0001..NRRD0005)");
        break;
      }
      continue;
    }
    if (line.empty()) {
      h.has_blank_line = true;
      h.data_offset = offset;
      break;
    }
    if (line[0] == '#') continue;
    size_t kv = line.find(":=");
    size_t fd = line.find(": ");
    if (kv != std::string::npos && (fd == std::string::npos || kv < fd)) continue;  // key/value
    if (fd == std::string::npos) {
      st = Status::Corruption(path + ": NRRD header line " + std::to_string(line_no) +
                              " is not 'field: value': \"" + line.substr(0, 60) + "\"");
      break;
    }
    h.fields[lower_copy(trim(line.substr(0, fd)))] = trim(line.substr(fd + 2));
  }
  std::fclose(f);
  if (!st.ok()) return st;
  if (line_no == 0) return Status::Corruption(path + ": empty file, not a NRRD header");
  return h;
}

Result<DataType> parse_type(const std::string& path, const std::string& t) {
  static const std::map<std::string, DataType> kTypes = {
      {"uchar", DataType::kU8},           {"unsigned char", DataType::kU8},
      {"uint8", DataType::kU8},           {"uint8_t", DataType::kU8},
      {"ushort", DataType::kU16},         {"unsigned short", DataType::kU16},
      {"unsigned short int", DataType::kU16}, {"uint16", DataType::kU16},
      {"uint16_t", DataType::kU16},       {"short", DataType::kI16},
      {"short int", DataType::kI16},      {"signed short", DataType::kI16},
      {"signed short int", DataType::kI16}, {"int16", DataType::kI16},
      {"int16_t", DataType::kI16},        {"float", DataType::kF32},
      {"signed char", DataType::kI8},     {"int8", DataType::kI8},
      {"int8_t", DataType::kI8},          {"uint", DataType::kU32},
      {"unsigned int", DataType::kU32},   {"uint32", DataType::kU32},
      {"uint32_t", DataType::kU32},       {"int", DataType::kI32},
      {"signed int", DataType::kI32},     {"int32", DataType::kI32},
      {"int32_t", DataType::kI32},        {"double", DataType::kF64}};
  auto it = kTypes.find(lower_copy(t));
  if (it == kTypes.end()) {
    return Status::Unsupported(path + ": NRRD type '" + t +
                               "' is not supported (int8, uchar, short, ushort, int, uint, float "
                               "or double; not the 64-bit integers nor block)");
  }
  return it->second;
}

// Whitespace-separated numbers, exactly n of them.
template <typename T>
Result<std::vector<T>> parse_numbers(const std::string& path, const std::string& field,
                                     const std::string& value, size_t n) {
  std::istringstream in(value);
  std::vector<T> out;
  std::string tok;
  while (in >> tok) {
    std::string l = lower_copy(tok);
    if constexpr (std::is_floating_point_v<T>) {
      if (l == "nan") {
        out.push_back(std::nan(""));
        continue;
      }
    }
    char* end = nullptr;
    errno = 0;
    T v;
    if constexpr (std::is_floating_point_v<T>) {
      v = static_cast<T>(std::strtod(tok.c_str(), &end));
    } else {
      v = static_cast<T>(std::strtoll(tok.c_str(), &end, 10));
    }
    if (end == tok.c_str() || *end != '\0' || errno == ERANGE) {
      return Status::Corruption(path + ": NRRD field '" + field + "': '" + tok + "' is not a number");
    }
    out.push_back(v);
  }
  if (out.size() != n) {
    return Status::Corruption(path + ": NRRD field '" + field + "' has " + std::to_string(out.size()) +
                              " values, expected " + std::to_string(n));
  }
  return out;
}

// "space directions: (a,b,c) (d,e,f) (g,h,i)" -> the three vector lengths; a 4-D NRRD's
// fourth axis (time) has no direction: "... none".
Result<Vec3> parse_space_directions(const std::string& path, const std::string& value, size_t axes) {
  Vec3 out;
  size_t pos = 0;
  for (int a = 0; a < 3; ++a) {
    size_t open = value.find_first_not_of(" \t", pos);
    if (open != std::string::npos && value.compare(open, 4, "none") == 0) {
      return Status::Corruption(path + ": NRRD 'space directions' marks a spatial axis 'none'");
    }
    size_t close = open == std::string::npos ? open : value.find(')', open);
    if (open == std::string::npos || value[open] != '(' || close == std::string::npos) {
      return Status::Corruption(path + ": NRRD 'space directions' is not three (x,y,z) vectors: '" +
                                value + "'");
    }
    std::string inner = value.substr(open + 1, close - open - 1);
    for (char& c : inner) {
      if (c == ',') c = ' ';
    }
    std::istringstream in(inner);
    double sum = 0, v;
    int k = 0;
    while (in >> v) {
      sum += v * v;
      ++k;
    }
    if (k < 2 || k > 3 || !in.eof()) {
      return Status::Corruption(path + ": NRRD 'space directions' vector '(" +
                                value.substr(open + 1, close - open - 1) + ")' is malformed");
    }
    out[a] = std::sqrt(sum);
    pos = close + 1;
  }
  if (axes == 4) {
    const size_t rest = value.find_first_not_of(" \t", pos);
    if (rest == std::string::npos || value.compare(rest, 4, "none") != 0)
      return Status::Corruption(path + ": NRRD 'space directions' of a 4-D volume: the fourth (time) axis "
                                "must be 'none': '" + value + "'");
  }
  return out;
}

const std::string* field(const NrrdHeader& h, const char* name) {
  auto it = h.fields.find(name);
  return it == h.fields.end() ? nullptr : &it->second;
}

Result<std::string> required(const std::string& path, const NrrdHeader& h, const char* name) {
  const std::string* v = field(h, name);
  if (v == nullptr) return Status::Corruption(path + ": NRRD header has no '" + name + "' field");
  return *v;
}

// Byte offset in `file` after skipping `lines` lines from `offset`.
Result<int64_t> skip_lines(const std::string& file, int64_t offset, int64_t lines) {
  if (lines == 0) return offset;
  std::FILE* f = std::fopen(file.c_str(), "rb");
  if (f == nullptr) return Status::IoError(file + ": cannot open: " + std::strerror(errno));
  std::fseek(f, static_cast<long>(offset), SEEK_SET);
  int c;
  while (lines > 0 && (c = std::fgetc(f)) != EOF) {
    ++offset;
    if (c == '\n') --lines;
  }
  std::fclose(f);
  if (lines > 0) return Status::Corruption(file + ": data file ends inside its 'line skip' lines");
  return offset;
}

// The axes and their sizes: 3-D, or 4-D with the time axis last (the slowest, so that a
// step is one contiguous volume: `kinds: domain domain domain time`, or `list`, or no
// kinds at all). A 4-D NRRD whose per-voxel axis comes first (vectors, colours, DWI
// gradients: `kinds: vector domain domain domain`) interleaves its steps voxel by voxel and
// is refused with that reason.
Result<std::vector<int64_t>> parse_axes(const std::string& path, const NrrdHeader& h) {
  ASSIGN_OR_RETURN(std::string dimension, required(path, h, "dimension"));
  const std::string dim = trim(dimension);
  if (dim != "3" && dim != "4") {
    return Status::Unsupported(path + ": NRRD dimension " + dimension +
                               ": only 3-D volumes and 4-D time series (the time axis last) are supported");
  }
  const size_t axes = dim == "4" ? 4 : 3;
  ASSIGN_OR_RETURN(std::string sizes_text, required(path, h, "sizes"));
  ASSIGN_OR_RETURN(auto sizes, parse_numbers<int64_t>(path, "sizes", sizes_text, axes));
  if (axes == 4 && sizes[3] < 1)
    return Status::Corruption(path + ": NRRD sizes '" + sizes_text + "': the time axis has no steps");
  if (const std::string* k = field(h, "kinds"); k && axes == 4) {
    std::istringstream in(lower_copy(*k));
    std::vector<std::string> kinds;
    for (std::string t; in >> t;) kinds.push_back(t);
    if (kinds.size() != 4) return Status::Corruption(path + ": NRRD 'kinds' names " + std::to_string(kinds.size()) + " axes of 4");
    auto spatial = [](const std::string& t) { return t == "domain" || t == "space" || t == "???" || t == "none"; };
    for (int a = 0; a < 3; ++a)
      if (!spatial(kinds[static_cast<size_t>(a)]))
        return Status::Unsupported(path + ": NRRD axis " + std::to_string(a) + " is '" + kinds[static_cast<size_t>(a)] +
                                   "': voltree reads a 4-D NRRD as a time series with the time axis last "
                                   "(kinds: domain domain domain time), not per-voxel components");
    const std::string& t = kinds[3];
    if (!(t == "time" || t == "list" || t == "domain" || t == "space" || t == "???" || t == "none"))
      return Status::Unsupported(path + ": NRRD axis 3 is '" + t + "': a 4-D NRRD is read as a time series "
                                 "(kinds: ... time or list)");
  }
  return sizes;
}

}  // namespace

Result<int64_t> nrrd_time_steps(const std::string& path) {
  ASSIGN_OR_RETURN(NrrdHeader h, read_header(path));
  ASSIGN_OR_RETURN(auto sizes, parse_axes(path, h));
  return sizes.size() == 4 ? sizes[3] : int64_t{1};
}

Result<std::unique_ptr<VolumeReader>> open_nrrd(const std::string& path, const RawOptions& raw) {
  ASSIGN_OR_RETURN(NrrdHeader h, read_header(path));
  VolumeInfo info;
  info.format = "nrrd";

  ASSIGN_OR_RETURN(std::string type, required(path, h, "type"));
  ASSIGN_OR_RETURN(info.dtype, parse_type(path, type));
  ASSIGN_OR_RETURN(auto sizes, parse_axes(path, h));
  const size_t axes = sizes.size();
  info.dims = Dims3{sizes[0], sizes[1], sizes[2]};
  ASSIGN_OR_RETURN(int64_t need, volume_bytes(path, info.dims, info.dtype));
  // A 4-D NRRD is a time series (storage/series.h imports it step by step): a step is
  // read as a 3-D volume, the steps before it skipped.
  const int64_t steps = axes == 4 ? sizes[3] : 1;
  if (steps > 1 && (raw.time_step < 0 || raw.time_step >= steps)) {
    return Status::InvalidArgument(path + ": a 4-D NRRD of " + std::to_string(steps) +
                                   " time steps: `voltree import` makes a time series of it" +
                                   (raw.time_step >= 0 ? " (step " + std::to_string(raw.time_step) + " out of range)" : ""));
  }
  const int64_t step_offset = steps > 1 ? raw.time_step * need : 0;

  if (const std::string* sd = field(h, "space directions")) {
    ASSIGN_OR_RETURN(info.spacing, parse_space_directions(path, *sd, axes));
  } else if (const std::string* sp = field(h, "spacings")) {
    ASSIGN_OR_RETURN(auto s, parse_numbers<double>(path, "spacings", *sp, axes));
    for (int a = 0; a < 3; ++a) info.spacing[a] = std::isnan(s[a]) ? 1.0 : std::fabs(s[a]);
  }

  ASSIGN_OR_RETURN(std::string encoding_text, required(path, h, "encoding"));
  std::string encoding = lower_copy(encoding_text);
  bool gzip = false;
  if (encoding == "gzip" || encoding == "gz") {
    gzip = true;
  } else if (encoding != "raw") {
    return Status::Unsupported(path + ": NRRD encoding '" + encoding_text +
                               "' is not supported (raw or gzip)");
  }

  bool big_endian = false;
  if (const std::string* e = field(h, "endian")) {
    std::string le = lower_copy(*e);
    if (le == "big") {
      big_endian = true;
    } else if (le != "little") {
      return Status::Corruption(path + ": NRRD endian '" + *e + "' is neither little nor big");
    }
  } else if (dtype_size(info.dtype) > 1) {
    return Status::Corruption(path + ": NRRD header has no 'endian' field for " + type + " data");
  }

  // Where the data is: the attached part after the blank line, or a detached file named
  // relative to the header's folder.
  std::string data_file = path;
  int64_t offset = 0;
  const std::string* df = field(h, "data file");
  if (df == nullptr) df = field(h, "datafile");
  if (df != nullptr) {
    if (df->rfind("LIST", 0) == 0 || df->find(' ') != std::string::npos) {
      return Status::Unsupported(path + ": NRRD multi-file data ('data file: " + *df +
                                 "') is not supported");
    }
    std::filesystem::path p(*df);
    data_file = p.is_absolute() ? p.string() : (std::filesystem::path(path).parent_path() / p).string();
  } else if (!h.has_blank_line) {
    return Status::Corruption(path + ": NRRD header ends without a blank line and names no data file");
  } else {
    offset = h.data_offset;
  }
  ASSIGN_OR_RETURN(int64_t data_size, file_size(data_file));

  int64_t line_skip = 0, byte_skip = 0;
  if (const std::string* ls = field(h, "line skip")) {
    ASSIGN_OR_RETURN(auto v, parse_numbers<int64_t>(path, "line skip", *ls, 1));
    line_skip = v[0];
  }
  if (const std::string* bs = field(h, "byte skip")) {
    ASSIGN_OR_RETURN(auto v, parse_numbers<int64_t>(path, "byte skip", *bs, 1));
    byte_skip = v[0];
  }
  if (line_skip < 0 || byte_skip < -1 || (byte_skip == -1 && gzip)) {
    return Status::Corruption(path + ": NRRD line skip " + std::to_string(line_skip) + " / byte skip " +
                              std::to_string(byte_skip) + " is invalid for this encoding");
  }
  ASSIGN_OR_RETURN(offset, skip_lines(data_file, offset, line_skip));
  RETURN_IF_ERROR(apply_header_overrides(path, raw, info));
  info.files = {path};
  if (data_file != path) info.files.push_back(data_file);

  std::unique_ptr<ByteSource> source;
  if (gzip) {
    // Decoded size is only known by decoding; truncation is reported by the read that hits it.
    ASSIGN_OR_RETURN(source, open_gzip_source(data_file, offset));
    RETURN_IF_ERROR(source->skip(byte_skip).WithContext(data_file + ": byte skip"));
    if (step_offset > 0) RETURN_IF_ERROR(source->skip(step_offset).WithContext(data_file + ": the steps before"));
  } else {
    offset = byte_skip == -1 ? data_size - need * steps : offset + byte_skip;
    if (offset < 0 || data_size - offset != need * steps) {
      std::string where = data_file == path ? "after the header" : "from byte " + std::to_string(offset);
      return Status::Corruption(data_file + ": holds " + std::to_string(std::max<int64_t>(0, data_size - offset)) +
                                " data bytes " + where + ", but " + info.dims.ToString() + " " +
                                dtype_name(info.dtype) + (steps > 1 ? " x " + std::to_string(steps) + " steps" : "") +
                                " needs " + std::to_string(need * steps));
    }
    ASSIGN_OR_RETURN(source, open_file_source(data_file, offset + step_offset));
  }
  return make_stream_reader(data_file, info, big_endian, std::move(source));
}

}  // namespace voltree::reader
