#include "storage/table_coder.h"

#include <algorithm>
#include <bit>
#include <cstdint>
#include <cstring>
#include <vector>

namespace voltree {
namespace {

// ---- the binary range coder (the carry-less scheme of LZMA: 32-bit range, 11-bit
// probabilities, a cache byte and a run of 0xff bytes for the carry) ----

constexpr int kProbBits = 11;
constexpr uint16_t kProbOne = 1u << kProbBits;
constexpr int kAdapt = 4;  // 1/16 per step: a table is a few thousand decisions, learn fast
constexpr uint32_t kTop = 1u << 24;

class Encoder {
 public:
  explicit Encoder(std::string* out) : out_(out) {}
  void bit(uint16_t* p, int b) {
    const uint32_t bound = (range_ >> kProbBits) * *p;
    if (!b) {
      range_ = bound;
      *p = static_cast<uint16_t>(*p + ((kProbOne - *p) >> kAdapt));
    } else {
      low_ += bound;
      range_ -= bound;
      *p = static_cast<uint16_t>(*p - (*p >> kAdapt));
    }
    while (range_ < kTop) {
      range_ <<= 8;
      shift_low();
    }
  }
  void direct(int b) {
    range_ >>= 1;
    if (b) low_ += range_;
    while (range_ < kTop) {
      range_ <<= 8;
      shift_low();
    }
  }
  void flush() {
    for (int i = 0; i < 5; ++i) shift_low();
  }

 private:
  void shift_low() {
    if (static_cast<uint32_t>(low_) < 0xff000000u || (low_ >> 32) != 0) {
      const uint8_t carry = static_cast<uint8_t>(low_ >> 32);
      uint8_t t = cache_;
      do {
        out_->push_back(static_cast<char>(static_cast<uint8_t>(t + carry)));
        t = 0xff;
      } while (--cache_size_ != 0);
      cache_ = static_cast<uint8_t>(low_ >> 24);
    }
    ++cache_size_;
    low_ = (low_ & 0x00ffffffu) << 8;
  }
  std::string* out_;
  uint64_t low_ = 0;
  uint32_t range_ = 0xffffffffu;
  uint8_t cache_ = 0;
  uint64_t cache_size_ = 1;
};

class Decoder {
 public:
  Decoder(const uint8_t* p, size_t n) : p_(p), n_(n) {
    for (int i = 0; i < 5; ++i) code_ = (code_ << 8) | next();
  }
  int bit(uint16_t* p) {
    const uint32_t bound = (range_ >> kProbBits) * *p;
    int b;
    if (code_ < bound) {
      range_ = bound;
      *p = static_cast<uint16_t>(*p + ((kProbOne - *p) >> kAdapt));
      b = 0;
    } else {
      code_ -= bound;
      range_ -= bound;
      *p = static_cast<uint16_t>(*p - (*p >> kAdapt));
      b = 1;
    }
    normalize();
    return b;
  }
  int direct() {
    range_ >>= 1;
    const int b = code_ >= range_;
    if (b) code_ -= range_;
    normalize();
    return b;
  }
  // Whether the decoder read past the coded bytes (a damaged or truncated value).
  bool overran() const { return pos_ > n_; }

 private:
  void normalize() {
    while (range_ < kTop) {
      range_ <<= 8;
      code_ = (code_ << 8) | next();
    }
  }
  uint32_t next() { return pos_ < n_ ? p_[pos_++] : (++pos_, 0u); }
  const uint8_t* p_;
  size_t n_, pos_ = 0;
  uint32_t code_ = 0, range_ = 0xffffffffu;
};

// ---- the model ----

constexpr int kContexts = 16;
constexpr int kMaxLength = 32;  // counts are u32

struct Model {
  uint16_t nonzero[kContexts];
  uint16_t length[kContexts][kMaxLength];
  uint16_t top[kMaxLength + 1];
  uint16_t second[kMaxLength + 1][2];
  Model() {
    std::fill_n(&nonzero[0], kContexts, kProbOne / 2);
    std::fill_n(&length[0][0], kContexts * kMaxLength, kProbOne / 2);
    std::fill_n(&top[0], kMaxLength + 1, kProbOne / 2);
    std::fill_n(&second[0][0], (kMaxLength + 1) * 2, kProbOne / 2);
  }
};

// The counts of a table on a padded (diagonal, parent) grid: row d + 255 + 2, column p + 2,
// so that every neighbour a context reads is inside it (and 0 where nothing was set). One
// per thread, all zero between tables: each coding clears the cells it set.
class Grid {
 public:
  static constexpr int kColumns = 260, kRows = 511 + 4;
  uint32_t& at(int d, int p) { return cells_[static_cast<size_t>(d + 257) * kColumns + static_cast<size_t>(p + 2)]; }
  // The context of cell (d, p) from the cells coded before it: (d, p-1), (d, p-2) on its
  // diagonal, (d-1, p-1), (d-1, p), (d-1, p+1) on the diagonal before.
  int context(int d, int p) {
    const uint32_t* row = &at(d, p);
    const uint32_t* prev = row - kColumns;
    const uint64_t pred = 2ull * row[-1] + row[-2] + prev[-1] + 2ull * prev[0] + prev[1];
    return std::min(kContexts - 1, static_cast<int>(std::bit_width(pred)));
  }
  void clear(const std::vector<CorrEntry>& cells) {
    for (const CorrEntry& e : cells) at(e.child - e.parent, e.parent) = 0;
  }

 private:
  std::vector<uint32_t> cells_ = std::vector<uint32_t>(size_t{kRows} * kColumns, 0);
};

Grid& grid() {
  thread_local Grid g;
  return g;
}

void put_varint(std::string* out, uint64_t v) {
  while (v >= 0x80) {
    out->push_back(static_cast<char>((v & 0x7f) | 0x80));
    v >>= 7;
  }
  out->push_back(static_cast<char>(v));
}
bool get_varint(std::string_view in, size_t* pos, uint64_t* v) {
  uint64_t r = 0;
  for (int shift = 0; shift < 64 && *pos < in.size(); shift += 7) {
    const uint8_t b = static_cast<uint8_t>(in[(*pos)++]);
    r |= static_cast<uint64_t>(b & 0x7f) << shift;
    if (!(b & 0x80)) {
      *v = r;
      return true;
    }
  }
  return false;
}

constexpr uint8_t kVersion = 1;


}  // namespace

std::string corr_table_encode(const CorrTable& t) {
  std::string out(1, static_cast<char>(kVersion));
  int pmin = 255, pmax = 0, dmin = 255, dmax = -255;
  for (const CorrEntry& e : t.entries) {
    if (e.count == 0) continue;
    const int d = e.child - e.parent;
    pmin = std::min<int>(pmin, e.parent);
    pmax = std::max<int>(pmax, e.parent);
    dmin = std::min(dmin, d);
    dmax = std::max(dmax, d);
  }
  if (pmin > pmax) {
    put_varint(&out, 0);
    return out;
  }
  Grid& g = grid();
  uint64_t k = 0;
  for (const CorrEntry& e : t.entries) {
    if (e.count == 0) continue;
    uint32_t& c = g.at(e.child - e.parent, e.parent);
    k += c == 0;
    c += e.count;
  }
  put_varint(&out, k);
  out.push_back(static_cast<char>(pmin));
  out.push_back(static_cast<char>(pmax));
  const uint16_t dl = static_cast<uint16_t>(dmin + 255), dh = static_cast<uint16_t>(dmax + 255);
  out.append(reinterpret_cast<const char*>(&dl), 2);
  out.append(reinterpret_cast<const char*>(&dh), 2);

  Model m;
  Encoder enc(&out);
  uint64_t left = k;
  for (int d = dmin; d <= dmax && left > 0; ++d) {
    const int p0 = std::max(pmin, -d), p1 = std::min(pmax, 255 - d);
    for (int p = p0; p <= p1 && left > 0; ++p) {
      const int ctx = g.context(d, p);
      const uint32_t v = g.at(d, p);
      enc.bit(&m.nonzero[ctx], v != 0);
      if (v == 0) continue;
      --left;
      const int len = std::bit_width(v);
      for (int i = 1; i < kMaxLength; ++i) {
        enc.bit(&m.length[ctx][i], len > i);
        if (len == i) break;
      }
      if (len >= 2) enc.bit(&m.top[len], (v >> (len - 2)) & 1);
      if (len >= 3) enc.bit(&m.second[len][(v >> (len - 2)) & 1], (v >> (len - 3)) & 1);
      for (int i = len - 4; i >= 0; --i) enc.direct((v >> i) & 1);
    }
  }
  enc.flush();
  g.clear(t.entries);
  return out;
}

Status corr_table_decode(std::string_view in, CorrTable* out) {
  out->entries.clear();
  size_t pos = 0;
  if (in.empty() || static_cast<uint8_t>(in[0]) != kVersion)
    return Status::Corruption("correspondence table: unknown coding");
  pos = 1;
  uint64_t k = 0;
  if (!get_varint(in, &pos, &k) || k > 65536) return Status::Corruption("correspondence table: bad cell count");
  if (k == 0) return Status::Ok();
  if (pos + 6 > in.size()) return Status::Corruption("correspondence table: truncated header");
  const int pmin = static_cast<uint8_t>(in[pos]), pmax = static_cast<uint8_t>(in[pos + 1]);
  uint16_t dl, dh;
  std::memcpy(&dl, in.data() + pos + 2, 2);
  std::memcpy(&dh, in.data() + pos + 4, 2);
  pos += 6;
  const int dmin = static_cast<int>(dl) - 255, dmax = static_cast<int>(dh) - 255;
  if (pmin > pmax || dmin > dmax || dmin < -255 || dmax > 255)
    return Status::Corruption("correspondence table: bad bounds");
  Grid& g = grid();
  Model m;
  Decoder dec(reinterpret_cast<const uint8_t*>(in.data()) + pos, in.size() - pos);
  out->entries.reserve(k);
  uint64_t left = k;
  for (int d = dmin; d <= dmax && left > 0; ++d) {
    const int p0 = std::max(pmin, -d), p1 = std::min(pmax, 255 - d);
    for (int p = p0; p <= p1 && left > 0; ++p) {
      const int ctx = g.context(d, p);
      if (!dec.bit(&m.nonzero[ctx])) continue;
      --left;
      int len = 1;
      while (len < kMaxLength && dec.bit(&m.length[ctx][len])) ++len;
      uint32_t v = 1;
      if (len >= 2) v = (v << 1) | static_cast<uint32_t>(dec.bit(&m.top[len]));
      if (len >= 3) v = (v << 1) | static_cast<uint32_t>(dec.bit(&m.second[len][v & 1]));
      for (int i = len - 4; i >= 0; --i) v = (v << 1) | static_cast<uint32_t>(dec.direct());
      g.at(d, p) = v;
      out->entries.push_back({static_cast<uint8_t>(p), static_cast<uint8_t>(p + d), v});
    }
  }
  g.clear(out->entries);
  if (left > 0 || dec.overran()) {
    out->entries.clear();
    return Status::Corruption("correspondence table: the coded cells end early");
  }
  // Walked by diagonal from dmin, parents ascending; handed out in zigzag order (diagonals
  // 0, +1, -1, ...), each diagonal's run moved whole.
  std::vector<uint32_t> begin(static_cast<size_t>(dmax - dmin + 2), 0);
  for (const CorrEntry& e : out->entries) ++begin[static_cast<size_t>(e.child - e.parent - dmin + 1)];
  for (size_t i = 1; i < begin.size(); ++i) begin[i] += begin[i - 1];
  std::vector<CorrEntry> zigzag;
  zigzag.reserve(out->entries.size());
  for (int r = 0; r <= 2 * 255; ++r) {
    const int d = r % 2 ? (r + 1) / 2 : -(r / 2);
    if (d < dmin || d > dmax) continue;
    const size_t i = static_cast<size_t>(d - dmin);
    zigzag.insert(zigzag.end(), out->entries.begin() + begin[i], out->entries.begin() + begin[i + 1]);
  }
  out->entries.swap(zigzag);
  return Status::Ok();
}

std::string corr_table_encode_touched(uint32_t* dense, const std::vector<int>& touched) {
  CorrTable t;
  t.entries.reserve(touched.size());
  for (int cell : touched) {
    t.entries.push_back({static_cast<uint8_t>(cell >> 8), static_cast<uint8_t>(cell & 0xff), dense[cell]});
    dense[cell] = 0;
  }
  return corr_table_encode(t);
}

}  // namespace voltree
