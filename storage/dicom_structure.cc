#include "storage/dicom_structure.h"

#include <sys/stat.h>
#include <zlib.h>

#include <cctype>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <initializer_list>
#include <memory>

namespace voltree::reader {
namespace {

constexpr int kMaxDepth = 64;
constexpr uint32_t kUndefined = 0xFFFFFFFFu;
constexpr uint64_t kMaxInflated = uint64_t{1} << 30;
constexpr uint16_t kItemGroup = 0xFFFE;
constexpr uint16_t kItem = 0xE000, kItemEnd = 0xE00D, kSequenceEnd = 0xE0DD;

struct Syntax {
  bool explicit_vr = true;
  bool big_endian = false;
};

uint16_t u16(const uint8_t* b, bool big) {
  return big ? static_cast<uint16_t>(b[0] << 8 | b[1]) : static_cast<uint16_t>(b[1] << 8 | b[0]);
}
uint32_t u32(const uint8_t* b, bool big) {
  return big ? uint32_t{b[0]} << 24 | uint32_t{b[1]} << 16 | uint32_t{b[2]} << 8 | b[3]
             : uint32_t{b[3]} << 24 | uint32_t{b[2]} << 16 | uint32_t{b[1]} << 8 | b[0];
}

bool one_of(const uint8_t* b, std::initializer_list<const char*> vrs) {
  for (const char* v : vrs)
    if (b[0] == static_cast<uint8_t>(v[0]) && b[1] == static_cast<uint8_t>(v[1])) return true;
  return false;
}
// The VRs of PS3.5 6.2 (GDCM 3.0 knows the same 34: gdcm::VR::IsValid).
bool known_vr(const uint8_t* b) {
  return one_of(b, {"AE", "AS", "AT", "CS", "DA", "DS", "DT", "FD", "FL", "IS", "LO", "LT", "OB", "OD", "OF", "OL", "OV",
                    "OW", "PN", "SH", "SL", "SQ", "SS", "ST", "SV", "TM", "UC", "UI", "UL", "UN", "UR", "US", "UT", "UV"});
}
// The VRs whose length is 4 bytes after 2 reserved ones (PS3.5 7.1.2); the others have 2.
bool long_vr(const uint8_t* b) {
  return one_of(b, {"OB", "OD", "OF", "OL", "OV", "OW", "SQ", "UC", "UN", "UR", "UT", "SV", "UV"});
}
bool is_vr(const uint8_t* b) { return std::isupper(b[0]) && std::isupper(b[1]); }
// Two printable ASCII bytes: GDCM reads a VR it does not know as UN (a 4-byte length) and
// refuses only the others (gdcm::VR::GetVRTypeFromFile).
bool printable_vr(const uint8_t* b) { return b[0] >= 0x20 && b[0] < 0x7F && b[1] >= 0x20 && b[1] < 0x7F; }

// Bytes [pos, size) of the file, or of the inflated data set of a deflated one.
class Cursor {
 public:
  Cursor(std::FILE* f, uint64_t size) : f_(f), size_(size) {}
  explicit Cursor(std::string bytes) : mem_(std::move(bytes)), size_(mem_.size()) {}
  uint64_t pos() const { return pos_; }
  uint64_t left() const { return size_ - pos_; }
  bool read(void* out, size_t n) {
    if (n > left()) return false;
    if (f_ != nullptr) {
      if (std::fread(out, 1, n, f_) != n) return false;
    } else {
      std::memcpy(out, mem_.data() + pos_, n);
    }
    pos_ += n;
    return true;
  }
  bool skip(uint64_t n) { return n <= left() && seek(pos_ + n); }
  bool peek(void* out, size_t n) {
    const uint64_t at = pos_;
    return read(out, n) && seek(at);
  }

 private:
  bool seek(uint64_t to) {
    if (f_ != nullptr && fseeko(f_, static_cast<off_t>(to), SEEK_SET) != 0) return false;
    pos_ = to;
    return true;
  }
  std::FILE* f_ = nullptr;
  std::string mem_;
  uint64_t size_ = 0;
  uint64_t pos_ = 0;
};

struct Header {
  uint16_t group = 0, element = 0;
  char vr[3] = {};  // empty in implicit VR and for item tags
  uint32_t length = 0;
};

class Walker {
 public:
  Walker(const std::string& path, Cursor& c) : path_(path), c_(c) {}
  int64_t elements() const { return elements_; }

  Status header(Syntax s, Header* h) {
    uint8_t b[8];
    if (!c_.read(b, 4)) return truncated("a tag");
    h->group = u16(b, s.big_endian);
    h->element = u16(b + 2, s.big_endian);
    h->vr[0] = '\0';
    if (h->group == kItemGroup || !s.explicit_vr) {
      if (!c_.read(b, 4)) return truncated("a length");
      h->length = u32(b, s.big_endian);
      return Status::Ok();
    }
    if (!c_.read(b, 2)) return truncated("a VR");
    if (!printable_vr(b)) return bad(*h, "has no VR (two letters) where its transfer syntax needs one");
    // As GDCM reads it: a VR it does not know is UN.
    h->vr[0] = known_vr(b) ? static_cast<char>(b[0]) : 'U';
    h->vr[1] = known_vr(b) ? static_cast<char>(b[1]) : 'N';
    if (long_vr(reinterpret_cast<const uint8_t*>(h->vr))) {
      if (!c_.read(b, 6)) return truncated("a length");
      h->length = u32(b + 2, s.big_endian);
    } else {
      if (!c_.read(b, 2)) return truncated("a length");
      h->length = u16(b, s.big_endian);
    }
    return Status::Ok();
  }

  enum class Scope { kFile, kDefined, kDelimited };

  // The elements of a data set (to the end of the file) or of an item (to `end`, or to its
  // delimiter). `depth`: the sequences it is inside.
  Status data_set(Syntax s, Scope scope, uint64_t end, int depth) {
    for (;;) {
      if (scope == Scope::kDefined && c_.pos() == end) return Status::Ok();
      if (c_.left() == 0) {
        if (scope == Scope::kFile) return Status::Ok();
        return truncated("an item without its delimiter");
      }
      const uint64_t at = c_.pos();
      Header h;
      RETURN_IF_ERROR(header(s, &h));
      ++elements_;
      if (h.group == kItemGroup) {
        if (h.element == kItemEnd && scope == Scope::kDelimited) return Status::Ok();
        return bad(h, "is an item tag outside a sequence", at);
      }
      if (h.length == kUndefined) {
        // A sequence, a UN of undefined length (implicit VR inside), or encapsulated pixel data.
        const bool fragments = h.group == 0x7FE0 && h.element == 0x0010;
        const Syntax inner = std::strcmp(h.vr, "UN") == 0 ? Syntax{false, false} : s;
        RETURN_IF_ERROR(sequence(inner, /*delimited=*/true, 0, fragments, depth + 1));
        continue;
      }
      RETURN_IF_ERROR(fits(h, at, scope == Scope::kDefined ? end : c_.pos() + c_.left()));
      if (is_sequence(s, h)) {
        RETURN_IF_ERROR(sequence(s, /*delimited=*/false, c_.pos() + h.length, false, depth + 1));
      } else if (!c_.skip(h.length)) {
        return truncated("a value");
      }
    }
  }

  // Items to `end`, or to the sequence delimiter. Fragments of encapsulated pixel data are
  // skipped; other items hold data sets.
  Status sequence(Syntax s, bool delimited, uint64_t end, bool fragments, int depth) {
    if (depth > kMaxDepth) return Status::Corruption(path_ + ": DICOM sequences nested deeper than 64");
    for (;;) {
      if (!delimited && c_.pos() == end) return Status::Ok();
      const uint64_t at = c_.pos();
      Header h;
      uint8_t b[8];
      if (!c_.read(b, 8)) return truncated(delimited ? "a sequence without its delimiter" : "an item");
      h.group = u16(b, s.big_endian);
      h.element = u16(b + 2, s.big_endian);
      h.length = u32(b + 4, s.big_endian);
      ++elements_;
      if (h.group == kItemGroup && h.element == kSequenceEnd && delimited) return Status::Ok();
      if (h.group != kItemGroup || h.element != kItem) return bad(h, "stands where a sequence item must", at);
      if (h.length == kUndefined) {
        if (fragments) return bad(h, "is a pixel data fragment of undefined length", at);
        RETURN_IF_ERROR(data_set(s, Scope::kDelimited, 0, depth));
        continue;
      }
      RETURN_IF_ERROR(fits(h, at, delimited ? c_.pos() + c_.left() : end));
      if (fragments) {
        if (!c_.skip(h.length)) return truncated("a fragment");
      } else {
        RETURN_IF_ERROR(data_set(s, Scope::kDefined, c_.pos() + h.length, depth));
      }
    }
  }

 private:
  // In implicit VR a sequence is known by its dictionary entry: here, by its first item tag
  // (pixel data never is one, whatever its first pixels hold).
  bool is_sequence(Syntax s, const Header& h) {
    if (s.explicit_vr) return std::strcmp(h.vr, "SQ") == 0;
    if (h.group == 0x7FE0 && h.element == 0x0010) return false;
    uint8_t b[4];
    return h.length >= 8 && c_.peek(b, 4) && u16(b, s.big_endian) == kItemGroup && u16(b + 2, s.big_endian) == kItem;
  }
  Status fits(const Header& h, uint64_t at, uint64_t end) {
    const uint64_t left = end - c_.pos();
    if (h.length <= left) return Status::Ok();
    return bad(h,
               "declares " + std::to_string(h.length) + " bytes where " + std::to_string(left) +
                   (end == c_.pos() + c_.left() ? " are left in the file" : " are left in its item"),
               at);
  }
  Status bad(const Header& h, const std::string& what, uint64_t at = UINT64_MAX) {
    char tag[16];
    std::snprintf(tag, sizeof tag, "(%04X,%04X)", h.group, h.element);
    return Status::Corruption(path_ + ": DICOM element " + tag +
                              (at == UINT64_MAX ? "" : " at byte " + std::to_string(at)) + " " + what);
  }
  Status truncated(const char* what) {
    return Status::Corruption(path_ + ": DICOM file ends inside " + std::string(what) + " at byte " +
                              std::to_string(c_.pos()));
  }

  const std::string& path_;
  Cursor& c_;
  int64_t elements_ = 0;
};

// A raw deflate stream (PS3.5 A.5), or a zlib one as some writers make, inflated up to
// kMaxInflated.
Result<std::string> inflate_all(const std::string& path, const std::string& in) {
  for (const int window : {-15, 15}) {
    z_stream z{};
    if (inflateInit2(&z, window) != Z_OK) return Status::Internal("zlib: inflateInit2 failed");
    std::string out;
    z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(in.data()));
    z.avail_in = static_cast<uInt>(in.size());
    int rc = Z_OK;
    while (rc == Z_OK) {
      if (out.size() >= kMaxInflated) {
        inflateEnd(&z);
        return Status::Unsupported(path + ": a deflated DICOM data set larger than 1 GiB");
      }
      const size_t had = out.size();
      out.resize(std::min<uint64_t>(kMaxInflated, std::max<size_t>(64 << 10, had * 2)));
      z.next_out = reinterpret_cast<Bytef*>(out.data() + had);
      z.avail_out = static_cast<uInt>(out.size() - had);
      rc = inflate(&z, Z_NO_FLUSH);
      out.resize(out.size() - z.avail_out);
      if (rc == Z_BUF_ERROR && z.avail_in > 0) rc = Z_OK;  // only the output was full
    }
    inflateEnd(&z);
    if (rc == Z_STREAM_END) return out;
  }
  return Status::Corruption(path + ": the deflated DICOM data set does not inflate");
}

}  // namespace

Result<DicomStructure> check_dicom_structure(const std::string& path) {
  std::unique_ptr<std::FILE, int (*)(std::FILE*)> f(std::fopen(path.c_str(), "rb"), &std::fclose);
  struct stat st {};
  if (!f || ::fstat(::fileno(f.get()), &st) != 0) {
    return Status::IoError(path + ": cannot open: " + std::strerror(errno));
  }
  Cursor c(f.get(), static_cast<uint64_t>(st.st_size));
  Walker w(path, c);
  DicomStructure out;
  uint8_t b[132];
  out.preamble = c.peek(b, 132) && std::memcmp(b + 128, "DICM", 4) == 0;
  if (out.preamble && !c.skip(132)) return Status::IoError(path + ": cannot read");

  // The file meta group (0002,xxxx), explicit VR little endian whatever the data set's
  // syntax; implicit VR in some old files (GE), which GDCM reads so when the first element's
  // VR is not one it knows. The walk reads it as GDCM will: GDCM aborts where one of these
  // elements is cut short or has an undefined length (assert "Should not happen",
  // gdcmFileMetaInformation.cxx, found by fuzz_readers).
  Syntax meta;
  if (c.peek(b, 6) && u16(b, false) == 0x0002) meta.explicit_vr = known_vr(b + 4);
  while (c.peek(b, 2) && u16(b, false) == 0x0002) {
    const uint64_t at = c.pos();
    Header h;
    RETURN_IF_ERROR(w.header(meta, &h));
    if (std::strcmp(h.vr, "SQ") == 0) {
      // GDCM asserts on one ("Should not happen": an abort, found by fuzz_readers).
      return Status::Corruption(path + ": DICOM file meta element at byte " + std::to_string(at) +
                                " is a sequence (SQ); the file meta group holds none");
    }
    if (h.length == kUndefined || h.length > c.left()) {
      return Status::Corruption(path + ": DICOM file meta element at byte " + std::to_string(at) + " declares " +
                                std::to_string(h.length) + " bytes where " + std::to_string(c.left()) +
                                " are left in the file");
    }
    if (h.element == 0x0010 && h.length <= 64) {
      char uid[65] = {};
      if (!c.read(uid, h.length)) return Status::IoError(path + ": cannot read");
      out.transfer_syntax = uid;
      while (!out.transfer_syntax.empty() && (out.transfer_syntax.back() == ' ')) out.transfer_syntax.pop_back();
    } else if (!c.skip(h.length)) {
      return Status::IoError(path + ": cannot read");
    }
  }
  if (c.left() < 8) return Status::Corruption(path + ": no DICOM data set after the file meta group");

  Syntax s;
  const std::string& ts = out.transfer_syntax;
  if (ts == "1.2.840.10008.1.2.2") {
    s.big_endian = true;  // explicit VR big endian (retired)
  } else {
    // Little endian, explicit VR unless the syntax is implicit; as GDCM does, what the first
    // element holds decides (writers that name the wrong one exist).
    uint8_t first[6];
    s.explicit_vr = ts != "1.2.840.10008.1.2";
    if (c.peek(first, 6)) s.explicit_vr = is_vr(first + 4) && u16(first, false) != kItemGroup;
  }
  if (ts == "1.2.840.10008.1.2.1.99") {
    std::string deflated(c.left(), '\0');
    if (!c.read(deflated.data(), deflated.size())) return Status::IoError(path + ": cannot read");
    ASSIGN_OR_RETURN(std::string inflated, inflate_all(path, deflated));
    Cursor data(std::move(inflated));
    Walker inner(path, data);
    RETURN_IF_ERROR(inner.data_set(Syntax{}, Walker::Scope::kFile, 0, 0));
    out.elements = w.elements() + inner.elements();
    return out;
  }
  RETURN_IF_ERROR(w.data_set(s, Walker::Scope::kFile, 0, 0));
  out.elements = w.elements();
  return out;
}

}  // namespace voltree::reader
