#include "storage/codec.h"

#include <zstd.h>

#include <algorithm>
#include <bit>
#include <cstring>
#if defined(__SSE2__)
#include <emmintrin.h>
#endif

namespace voltree {
namespace {

struct Contexts {
  ZSTD_CCtx* c = ZSTD_createCCtx();
  ZSTD_DCtx* d = ZSTD_createDCtx();
  std::vector<uint8_t> planes;  // decode_section_planes' output; the encoder's low plane
  std::vector<uint8_t> zeros;   // an all-zero section's one plane
  std::string high;             // the sparse high bytes or the escape bits (encoding)
  std::vector<uint64_t> zig;    // the sparse encoder's zigzagged values
  std::vector<uint8_t> bits;    // an escaped section's bits, padded (decoding)
  ~Contexts() {
    ZSTD_freeCCtx(c);
    ZSTD_freeDCtx(d);
  }
};

Contexts& contexts() {
  thread_local Contexts ctx;
  return ctx;
}

// Matches shorter than 7 bytes in the low plane are mostly chance; without them zstd
// leaves more bytes to its literal coder, which is both smaller and faster to decode here
// (measured on the CT and rm 512^3, docs/bench/storage.md).
constexpr int kMinMatch = 7;

void append_frame(const void* src, size_t len, int level, std::string* out) {
  Contexts& ctx = contexts();
  ZSTD_CCtx_reset(ctx.c, ZSTD_reset_session_and_parameters);
  ZSTD_CCtx_setParameter(ctx.c, ZSTD_c_compressionLevel, level);
  ZSTD_CCtx_setParameter(ctx.c, ZSTD_c_minMatch, kMinMatch);
  const size_t bound = ZSTD_compressBound(len);
  const size_t old = out->size();
  out->resize(old + bound);
  const size_t got = ZSTD_compress2(ctx.c, out->data() + old, bound, src, len);
  // Compression into a buffer of compressBound bytes cannot fail.
  out->resize(old + (ZSTD_isError(got) ? 0 : got));
}

void put_varint(std::string* out, uint64_t v) {
  while (v >= 0x80) {
    out->push_back(static_cast<char>(v | 0x80));
    v >>= 7;
  }
  out->push_back(static_cast<char>(v));
}

bool get_varint(const uint8_t** p, const uint8_t* end, uint64_t* v) {
  *v = 0;
  for (int shift = 0; shift < 64 && *p < end; shift += 7) {
    const uint8_t b = *(*p)++;
    *v |= static_cast<uint64_t>(b & 0x7f) << shift;
    if (!(b & 0x80)) return true;
  }
  return false;
}

// Decodes the zstd frame at in[*pos] into exactly `len` bytes at dst; advances *pos.
Status read_frame(std::string_view in, size_t* pos, uint8_t* dst, size_t len) {
  const char* src = in.data() + *pos;
  const size_t frame = ZSTD_findFrameCompressedSize(src, in.size() - *pos);
  if (ZSTD_isError(frame)) return Status::Corruption("coefficients: bad zstd frame");
  const size_t got = ZSTD_decompressDCtx(contexts().d, dst, len, src, frame);
  if (ZSTD_isError(got) || got != len)
    return Status::Corruption(std::string("coefficients: zstd: ") +
                              (ZSTD_isError(got) ? ZSTD_getErrorName(got) : "wrong size"));
  *pos += frame;
  return Status::Ok();
}

}  // namespace

namespace {

constexpr uint8_t kEscapedFlag = 0x80;

// The bits after an escaped section's frame, least significant first.
class BitWriter {
 public:
  explicit BitWriter(std::string* out) : out_(out) {}
  // REQUIRES: c <= 63, v < 2^c.
  void put(uint64_t v, int c) {
    if (c > 32) {
      put(v & 0xffffffffu, 32);
      put(v >> 32, c - 32);
      return;
    }
    acc_ |= v << n_;
    n_ += c;
    while (n_ >= 8) {
      out_->push_back(static_cast<char>(acc_));
      acc_ >>= 8;
      n_ -= 8;
    }
  }
  void flush() {
    if (n_ > 0) out_->push_back(static_cast<char>(acc_));
    acc_ = 0;
    n_ = 0;
  }

 private:
  std::string* out_;
  uint64_t acc_ = 0;
  int n_ = 0;
};

class BitReader {
 public:
  BitReader(const uint8_t* p, const uint8_t* end) : p_(p), end_(end) {}
  // False when the bits run out. REQUIRES: c <= 63.
  bool get(int c, uint64_t* v) {
    if (c > 32) {
      uint64_t lo, hi;
      if (!get(32, &lo) || !get(c - 32, &hi)) return false;
      *v = lo | hi << 32;
      return true;
    }
    while (n_ < c) {  // n_ < 32 here, so the accumulator never overflows
      if (p_ == end_) return false;
      acc_ |= static_cast<uint64_t>(*p_++) << n_;
      n_ += 8;
    }
    *v = acc_ & ((uint64_t{1} << c) - 1);
    acc_ >>= c;
    n_ -= c;
    return true;
  }
  bool at_end() const { return p_ == end_; }

 private:
  const uint8_t* p_;
  const uint8_t* end_;
  uint64_t acc_ = 0;
  int n_ = 0;
};

int bit_length_minus_one(uint64_t m) { return 63 - std::countl_zero(m); }  // m >= 1

// The fewest escape classes that code every u <= umax (codec.h: umax is the largest value of
// the widest value's bit length).
int escape_classes(uint64_t umax) {
  for (int c = 0; c < 64; ++c) {
    const uint64_t lit = 256 - static_cast<uint64_t>(c);
    if (umax < lit) return c;
    if (bit_length_minus_one(umax - lit + 1) < c) return c;
  }
  return 64;
}

void encode_escaped(const int64_t* values, size_t n, int w, uint64_t umax, int zstd_level, std::string* out) {
  const int classes = escape_classes(umax);
  const uint64_t lit = 256 - static_cast<uint64_t>(classes);
  out->push_back(static_cast<char>(kEscapedFlag | w));
  out->push_back(static_cast<char>(classes));
  Contexts& ctx = contexts();
  uint8_t* sym = ctx.planes.data();  // n bytes, the low bytes (encode_section)
  if (classes == 0) {  // every value below 256: the low bytes (written by the caller)
    append_frame(sym, n, zstd_level, out);
    return;
  }
  std::string& bits = ctx.high;
  bits.clear();
  BitWriter bw(&bits);
  for (size_t i = 0; i < n; ++i) {
    const uint64_t u = zigzag_encode(values[i]);
    if (u < lit) {
      sym[i] = static_cast<uint8_t>(u);
      continue;
    }
    const uint64_t m = u - lit + 1;
    const int c = bit_length_minus_one(m);
    sym[i] = static_cast<uint8_t>(lit + static_cast<uint64_t>(c));
    bw.put(m - (uint64_t{1} << c), c);
  }
  bw.flush();
  append_frame(sym, n, zstd_level, out);
  put_varint(out, bits.size());
  out->append(bits);
}

void encode_sparse(const int64_t* values, size_t n, int w, int zstd_level, std::string* out) {
  out->push_back(static_cast<char>(w));
  Contexts& ctx = contexts();
  const uint8_t* low = ctx.planes.data();  // the low bytes (encode_section)
  append_frame(low, n, zstd_level, out);
  if (w == 1) return;
  // The high bytes of the few wide values: their count, byte 1 of each, byte 2 of each,
  // ..., then their positions as gaps (codec.h).
  std::vector<uint64_t>& u = ctx.zig;
  u.resize(n);
  size_t wide = 0;  // values with a high byte
  for (size_t i = 0; i < n; ++i) {
    u[i] = zigzag_encode(values[i]);
    wide += u[i] > 0xff;
  }
  std::string& hi = ctx.high;
  hi.clear();
  put_varint(&hi, wide);
  for (int k = 1; k < w; ++k)
    for (size_t i = 0; i < n; ++i)
      if (u[i] > 0xff) hi.push_back(static_cast<char>(u[i] >> (8 * k)));
  size_t last = 0;
  for (size_t i = 0; i < n; ++i)
    if (u[i] > 0xff) {
      put_varint(&hi, i - last);
      last = i;
    }
  append_frame(hi.data(), hi.size(), zstd_level, out);
}

// Calls f(i) for each i < n with planes[i] >= lit, in order.
template <typename F>
[[gnu::always_inline]] inline void for_each_escape(const uint8_t* planes, size_t n, unsigned lit, F&& f) {
  size_t i = 0;
#if defined(__SSE2__)
  // 64 symbols at a time (a symbol is an escape when max(s, L) == s), so that the loop over
  // a mask's bits, whose length is random, is left mispredicted once per 64 symbols, not 16.
  const __m128i vl = _mm_set1_epi8(static_cast<char>(lit));
  auto mask16 = [&](size_t at) -> uint64_t {
    const __m128i s = _mm_loadu_si128(reinterpret_cast<const __m128i*>(planes + at));
    return static_cast<uint16_t>(_mm_movemask_epi8(_mm_cmpeq_epi8(_mm_max_epu8(s, vl), s)));
  };
  for (; i + 64 <= n; i += 64) {
    uint64_t m = mask16(i) | mask16(i + 16) << 16 | mask16(i + 32) << 32 | mask16(i + 48) << 48;
    for (; m != 0; m &= m - 1) f(i + static_cast<size_t>(std::countr_zero(m)));
  }
#endif
  for (; i < n; ++i)
    if (planes[i] >= lit) f(i);
}

// Writes each escaped value of a section of width W <= 7 whole into the planes, its extra
// bits read from bits[0, len). Branch-free per value: the reads are clamped into a copy of
// the bits padded with 8 zero bytes, and what is wrong (a value wider than W bytes, bits
// that run out or are left over) is collected and answered once at the end.
template <int W>
bool apply_escapes(uint8_t* planes, size_t n, unsigned lit, const uint8_t* bits, size_t len) {
  static_assert(W >= 1 && W <= 7);
  std::vector<uint8_t>& padded = contexts().bits;
  padded.assign(bits, bits + len);
  padded.resize(len + 8, 0);
  const uint8_t* b = padded.data();
  uint64_t pos = 0, bad = 0;
  for_each_escape(planes, n, lit, [&](size_t i) {
    const unsigned c = planes[i] - lit;  // < 64; a value of W <= 7 bytes has c <= 56
    uint64_t word;
    std::memcpy(&word, b + std::min<uint64_t>(pos >> 3, len), 8);
    const uint64_t extra = (word >> (pos & 7)) & ((uint64_t{1} << c) - 1);
    pos += c;
    const uint64_t u = lit - 1 + (uint64_t{1} << c) + extra;
    bad |= (c > 56) | (u >> (8 * W));
    for (int k = 0; k < W; ++k) planes[static_cast<size_t>(k) * n + i] = static_cast<uint8_t>(u >> (8 * k));
  });
  // Every bit read, and whole bytes: the last byte holds at least one of them.
  return bad == 0 && pos <= 8 * static_cast<uint64_t>(len) && (pos + 7) / 8 == len;
}

// Width 8 (f32's lifted bits): up to 63 extra bits, read with the checked reader.
bool apply_escapes_wide(uint8_t* planes, size_t n, unsigned lit, const uint8_t* bits, size_t len) {
  BitReader br(bits, bits + len);
  bool ok = true;
  for_each_escape(planes, n, lit, [&](size_t i) {
    if (!ok) return;
    const int c = planes[i] - static_cast<int>(lit);
    uint64_t extra;
    if (!br.get(c, &extra)) {
      ok = false;
      return;
    }
    const uint64_t u = lit + (uint64_t{1} << c) + extra - 1;
    if (u < lit) ok = false;  // wrapped: wider than 64 bits
    for (int k = 0; k < 8; ++k) planes[static_cast<size_t>(k) * n + i] = static_cast<uint8_t>(u >> (8 * k));
  });
  return ok && br.at_end();
}

// An escaped section after its first byte (width w): the classes, the symbols into
// planes[0, n), then each escaped value written whole into the w planes (zeroed above
// byte 0).
Status decode_escaped(std::string_view in, size_t* pos, size_t n, int w, uint8_t* planes) {
  if (*pos >= in.size()) return Status::Corruption("coefficients: missing escape classes");
  const int classes = static_cast<uint8_t>(in[(*pos)++]);
  if (classes > 64) return Status::Corruption("coefficients: bad escape classes");
  RETURN_IF_ERROR(read_frame(in, pos, planes, n));
  if (w > 1) std::memset(planes + n, 0, n * static_cast<size_t>(w - 1));
  if (classes == 0) {
    if (w != 1) return Status::Corruption("coefficients: wide section without escapes");
    return Status::Ok();
  }
  const uint8_t* p = reinterpret_cast<const uint8_t*>(in.data()) + *pos;
  const uint8_t* end = reinterpret_cast<const uint8_t*>(in.data()) + in.size();
  uint64_t len;
  if (!get_varint(&p, end, &len) || len > static_cast<uint64_t>(end - p))
    return Status::Corruption("coefficients: bad escape bits");
  *pos = static_cast<size_t>(p + len - reinterpret_cast<const uint8_t*>(in.data()));
  const unsigned lit = 256 - static_cast<unsigned>(classes);
  bool ok;
  switch (w) {
    case 1: ok = apply_escapes<1>(planes, n, lit, p, len); break;
    case 2: ok = apply_escapes<2>(planes, n, lit, p, len); break;
    case 3: ok = apply_escapes<3>(planes, n, lit, p, len); break;
    case 4: ok = apply_escapes<4>(planes, n, lit, p, len); break;
    case 5: ok = apply_escapes<5>(planes, n, lit, p, len); break;
    case 6: ok = apply_escapes<6>(planes, n, lit, p, len); break;
    case 7: ok = apply_escapes<7>(planes, n, lit, p, len); break;
    default: ok = apply_escapes_wide(planes, n, lit, p, len); break;
  }
  if (!ok) return Status::Corruption("coefficients: bad escaped values");
  return Status::Ok();
}

}  // namespace

void encode_section(const int64_t* values, size_t n, int zstd_level, std::string* out,
                    SectionCoding coding) {
  // One pass: the widest value (an OR, which vectorises where a max of 64-bit lanes does
  // not) and the low bytes, which are the whole symbol plane when every value is below
  // 256 (most sections of 8-bit data): then no second pass.
  Contexts& ctx = contexts();
  if (ctx.planes.size() < n) ctx.planes.resize(n);
  uint8_t* low = ctx.planes.data();
  uint64_t all = 0;
  for (size_t i = 0; i < n; ++i) {
    const uint64_t u = zigzag_encode(values[i]);
    all |= u;
    low[i] = static_cast<uint8_t>(u);
  }
  int w = 0;
  for (uint64_t a = all; a; a >>= 8) ++w;
  if (w == 0) {
    out->push_back(0);
    return;
  }
  // The largest value of the widest value's bit length bounds the widest from above.
  const uint64_t bound = all >> 63 ? ~uint64_t{0} : (uint64_t{1} << std::bit_width(all)) - 1;
  if (coding == SectionCoding::kEscaped) return encode_escaped(values, n, w, bound, zstd_level, out);
  encode_sparse(values, n, w, zstd_level, out);
}

Status decode_section_planes(std::string_view in, size_t* pos, size_t n, int max_width,
                             SectionPlanes* out) {
  if (*pos >= in.size()) return Status::Corruption("coefficients: missing section");
  const int head = static_cast<uint8_t>(in[(*pos)++]);
  const bool escaped = head & kEscapedFlag;
  const int w = head & ~kEscapedFlag;
  Contexts& ctx = contexts();
  out->n = n;
  if (head == 0) {
    // Grows (and zeroes) only when n exceeds every earlier all-zero section.
    if (ctx.zeros.size() < n) ctx.zeros.resize(n);
    out->data = ctx.zeros.data();
    out->width = 1;
    return Status::Ok();
  }
  if (w > max_width || w == 0) return Status::Corruption("coefficients: bad value width");
  // resize() only writes when it grows: after the first nodes this costs nothing.
  if (ctx.planes.size() < n * w) ctx.planes.resize(n * w);
  uint8_t* planes = ctx.planes.data();
  out->data = planes;
  out->width = w;
  if (escaped) return decode_escaped(in, pos, n, w, planes);
  RETURN_IF_ERROR(read_frame(in, pos, planes, n));
  if (w == 1) return Status::Ok();
  // The sparse high bytes: at most n positions of at most 10 varint bytes, w - 1 bytes each.
  const unsigned long long len =
      ZSTD_getFrameContentSize(in.data() + *pos, in.size() - *pos);
  if (len == ZSTD_CONTENTSIZE_ERROR || len == ZSTD_CONTENTSIZE_UNKNOWN ||
      len > 10 + (10 + static_cast<unsigned long long>(w)) * n)
    return Status::Corruption("coefficients: bad high-byte frame");
  if (ctx.high.size() < len) ctx.high.resize(len);
  uint8_t* hb = reinterpret_cast<uint8_t*>(ctx.high.data());
  RETURN_IF_ERROR(read_frame(in, pos, hb, len));
  const uint8_t* p = hb;
  const uint8_t* end = hb + len;
  uint64_t wide = 0;
  if (!get_varint(&p, end, &wide) || wide > n || static_cast<uint64_t>(end - p) < wide * (w - 1))
    return Status::Corruption("coefficients: bad high-byte count");
  const uint8_t* bytes = p;
  p += wide * (w - 1);
  std::memset(planes + n, 0, n * (w - 1));
  // One pass: each gap, then the wide value's bytes into the zeroed high planes. A bad
  // position stops it with Corruption (what was scattered so far is never used).
  uint64_t at = 0;
  for (uint64_t j = 0; j < wide; ++j) {
    uint64_t gap;
    if (p < end && *p < 0x80) {
      gap = *p++;
    } else if (!get_varint(&p, end, &gap)) {
      return Status::Corruption("coefficients: bad high-byte position");
    }
    at += gap;
    if (at >= n || (j > 0 && gap == 0)) return Status::Corruption("coefficients: bad high-byte position");
    for (int k = 1; k < w; ++k) planes[k * n + at] = bytes[(k - 1) * wide + j];
  }
  if (p != end) return Status::Corruption("coefficients: trailing high bytes");
  return Status::Ok();
}

namespace {

template <typename V>
void assemble_any(const SectionPlanes& s, V* out) {
  switch (s.width) {
    case 1: return unzigzag_planes<V, 1>(s.data, s.n, 0, s.n, out);
    case 2: return unzigzag_planes<V, 2>(s.data, s.n, 0, s.n, out);
    case 3: if constexpr (sizeof(V) >= 4) return unzigzag_planes<V, 3>(s.data, s.n, 0, s.n, out); break;
    case 4: if constexpr (sizeof(V) >= 4) return unzigzag_planes<V, 4>(s.data, s.n, 0, s.n, out); break;
    case 5: if constexpr (sizeof(V) == 8) return unzigzag_planes<V, 5>(s.data, s.n, 0, s.n, out); break;
    case 6: if constexpr (sizeof(V) == 8) return unzigzag_planes<V, 6>(s.data, s.n, 0, s.n, out); break;
    case 7: if constexpr (sizeof(V) == 8) return unzigzag_planes<V, 7>(s.data, s.n, 0, s.n, out); break;
    case 8: if constexpr (sizeof(V) == 8) return unzigzag_planes<V, 8>(s.data, s.n, 0, s.n, out); break;
  }
}

}  // namespace

template <typename V>
Status decode_section(std::string_view in, size_t* pos, size_t n, V* values) {
  SectionPlanes s;
  RETURN_IF_ERROR(decode_section_planes(in, pos, n, sizeof(V), &s));
  assemble_any<V>(s, values);
  return Status::Ok();
}

template Status decode_section<int16_t>(std::string_view, size_t*, size_t, int16_t*);
template Status decode_section<int32_t>(std::string_view, size_t*, size_t, int32_t*);
template Status decode_section<int64_t>(std::string_view, size_t*, size_t, int64_t*);

}  // namespace voltree

namespace voltree {

void zstd_pack(const std::string& in, int level, std::string* out) {
  Contexts& ctx = contexts();
  out->resize(ZSTD_compressBound(in.size()));
  size_t got = ZSTD_compressCCtx(ctx.c, out->data(), out->size(), in.data(), in.size(), level);
  out->resize(ZSTD_isError(got) ? 0 : got);
}

std::string zstd_pack(const std::string& in, int level) {
  std::string out;
  zstd_pack(in, level, &out);
  return out;
}

Status zstd_unpack(const std::string& in, std::string* out) {
  unsigned long long n = ZSTD_getFrameContentSize(in.data(), in.size());
  if (n == ZSTD_CONTENTSIZE_ERROR || n == ZSTD_CONTENTSIZE_UNKNOWN || n > (64u << 20))
    return Status::Corruption("zstd: bad frame");
  out->resize(n);
  size_t got = ZSTD_decompressDCtx(contexts().d, out->data(), n, in.data(), in.size());
  if (ZSTD_isError(got) || got != n) return Status::Corruption("zstd: bad frame");
  return Status::Ok();
}

}  // namespace voltree
