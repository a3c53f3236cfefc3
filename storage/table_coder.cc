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

// The decoder's state. The table's decode loop holds it in locals and every decision is
// inlined on those: GCC keeps no member of a large object (the model is one) in a
// register, and a spill to the stack would lengthen every decision's chain (a shift, a
// multiply, a compare and the update, each decision waiting for the last: that chain is
// a table's decode, docs/BENCHMARKS.md). `in` reads a copy of the value padded with kPad zero bytes:
// the past-the-end reads the old decoder counted as 0 come from the padding, and the loop
// stops once past the value.
struct RangeDecoder {
  static constexpr size_t kPad = 80;  // > the bytes one cell can take (62 decisions) + 5
  uint32_t range = 0xffffffffu, code = 0;
  const uint8_t* in;

  // range >= 2^24 before a decision and a probability is within [15, 2033] / 2048 (the
  // adaptation's fixed points), so a decision leaves range >= 15 * 2^13 > 2^16: one byte
  // restores it, as the encoder's loop, which runs exactly once then too.
  [[gnu::always_inline]] void normalize() {
    if (range < kTop) {
      range <<= 8;
      code = (code << 8) | *in++;
    }
  }
  [[gnu::always_inline]] int bit(uint16_t* prob) {
    const uint32_t pv = *prob;
    const uint32_t bound = (range >> kProbBits) * pv;
    const bool one = code >= bound;
    range = one ? range - bound : bound;
    code = one ? code - bound : code;
    *prob = static_cast<uint16_t>(one ? pv - (pv >> kAdapt) : pv + ((kProbOne - pv) >> kAdapt));
    normalize();
    return one;
  }
  // A near-uniform bit: compiled to a compare and a cmov, not a branch on a coin flip.
  [[gnu::always_inline]] int direct() {
    range >>= 1;
    const bool one = code >= range;
    code = one ? code - range : code;
    normalize();
    return one;
  }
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

namespace {

// The counts of one table, decoded: the box's cells are walked as the encoder walks them,
// so the same contexts see the same counts. Two rows of the (diagonal, parent) grid are
// enough (a context reads its own diagonal and the one before), held clamped to 2^14: the
// context is min(15, bit_width) of a positive-weighted sum, which any count of 2^14 or
// more already saturates, so clamped counts give the same contexts in 32-bit sums.
// Entries come out by diagonal, parents ascending; begin[d - dmin] is where d's run starts.
class TableDecoder {
 public:
  static constexpr uint32_t kSaturate = 1u << 14;
  static constexpr int kColumns = 260;  // parent p at column p + 2: p - 2 .. p + 1 all inside

  TableDecoder(const uint8_t* coded, size_t n, int pmin, int pmax, int dmin, int dmax)
      : coded_(coded), end_(coded + n), pmin_(pmin), pmax_(pmax), dmin_(dmin), dmax_(dmax) {}

  // Decodes k cells into entries[0, k) and begin[0, dmax - dmin + 2); false if the value
  // ends before them (or is read past).
  bool run(uint64_t k, CorrEntry* entries, uint32_t* begin) {
    RangeDecoder dec{.in = coded_};
    for (int i = 0; i < 5; ++i) dec.code = (dec.code << 8) | *dec.in++;
    const uint8_t* const end = end_;
    uint32_t rows[2][kColumns] = {};
    uint32_t n = 0;
    int d = dmin_;
    for (; d <= dmax_ && n < k; ++d) {
      begin[d - dmin_] = n;
      const int p0 = std::max(pmin_, -d), p1 = std::min(pmax_, 255 - d);
      uint32_t* row = rows[d & 1] + 2;
      const uint32_t* prev = rows[(d - 1) & 1] + 2;
      // The next diagonal reads this one's columns p0 - 2 .. p1 + 1 (its box is at most one
      // parent wider below and never wider above); an empty diagonal clears the whole row.
      if (p0 <= p1) {
        std::fill(row + p0 - 2, row + p1 + 3, 0u);
      } else {
        std::fill(rows[d & 1], rows[d & 1] + kColumns, 0u);
      }
      // The context's five neighbours slide along: (d, p-1), (d, p-2) and (d-1, p-1),
      // (d-1, p) in registers, (d-1, p+1) the one read per cell.
      uint32_t left1 = 0, left2 = 0, up_left = prev[p0 - 1], up = prev[p0];
      for (int p = p0; p <= p1 && n < k; ++p) {
        // A cell reads at most 62 bytes, inside the padding: stop once past the value.
        if (dec.in > end) return false;
        const uint32_t up_right = prev[p + 1];
        const uint32_t pred = 2 * left1 + left2 + up_left + 2 * up + up_right;
        const int ctx = std::min(kContexts - 1, static_cast<int>(std::bit_width(pred)));
        up_left = up;
        up = up_right;
        left2 = left1;
        left1 = 0;
        if (!dec.bit(&m_.nonzero[ctx])) continue;
        const uint32_t v = count(dec, ctx);
        left1 = std::min(v, kSaturate);
        row[p] = left1;
        entries[n++] = {static_cast<uint8_t>(p), static_cast<uint8_t>(p + d), v};
      }
    }
    for (; d <= dmax_ + 1; ++d) begin[d - dmin_] = n;
    return n == k && dec.in <= end;
  }

 private:
  // A non-zero count: its bit length in unary, the two bits below the leading one
  // modelled, the rest direct.
  [[gnu::always_inline]] uint32_t count(RangeDecoder& dec, int ctx) {
    uint16_t* length = m_.length[ctx];
    int len = 1;
    while (len < kMaxLength && dec.bit(&length[len])) ++len;
    uint32_t v = 1;
    if (len >= 2) v = (v << 1) | static_cast<uint32_t>(dec.bit(&m_.top[len]));
    if (len >= 3) v = (v << 1) | static_cast<uint32_t>(dec.bit(&m_.second[len][v & 1]));
    for (int i = len - 4; i >= 0; --i) v = (v << 1) | static_cast<uint32_t>(dec.direct());
    return v;
  }

  const uint8_t* const coded_;
  const uint8_t* const end_;
  Model m_;
  const int pmin_, pmax_, dmin_, dmax_;
};

// The decoder's buffers, reused by a thread's tables: the value padded for the RangeDecoder,
// the entries by diagonal before they are handed out in zigzag order.
struct DecodeScratch {
  std::vector<uint8_t> coded;
  std::vector<CorrEntry> by_diagonal;
};

DecodeScratch& decode_scratch() {
  thread_local DecodeScratch s;
  return s;
}

}  // namespace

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
  DecodeScratch& s = decode_scratch();
  const size_t n = in.size() - pos;
  s.coded.assign(in.begin() + static_cast<std::ptrdiff_t>(pos), in.end());
  s.coded.resize(n + RangeDecoder::kPad, 0);
  if (s.by_diagonal.size() < k) s.by_diagonal.resize(k);
  uint32_t begin[512];
  TableDecoder td(s.coded.data(), n, pmin, pmax, dmin, dmax);
  if (!td.run(k, s.by_diagonal.data(), begin))
    return Status::Corruption("correspondence table: the coded cells end early");
  // Handed out in zigzag order (diagonals 0, +1, -1, ...), each diagonal's run moved whole.
  out->entries.reserve(k);
  for (int r = 0; r <= 2 * 255; ++r) {
    const int d = r % 2 ? (r + 1) / 2 : -(r / 2);
    if (d < dmin || d > dmax) continue;
    const size_t i = static_cast<size_t>(d - dmin);
    out->entries.insert(out->entries.end(), s.by_diagonal.begin() + begin[i], s.by_diagonal.begin() + begin[i + 1]);
  }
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
