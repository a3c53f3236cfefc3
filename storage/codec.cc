#include "storage/codec.h"

#include <zstd.h>

#include <cstring>

namespace voltree {
namespace {

struct Contexts {
  ZSTD_CCtx* c = ZSTD_createCCtx();
  ZSTD_DCtx* d = ZSTD_createDCtx();
  std::vector<uint8_t> planes;  // decode_section_planes' output; the encoder's low plane
  std::vector<uint8_t> zeros;   // an all-zero section's one plane
  std::string high;             // the sparse high bytes (both ways)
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

void encode_section(const int64_t* values, size_t n, int zstd_level, std::string* out) {
  // One pass: the low plane, the widest value and how many have a high byte.
  Contexts& ctx = contexts();
  if (ctx.planes.size() < n) ctx.planes.resize(n);
  uint8_t* low = ctx.planes.data();
  uint64_t all = 0;
  size_t wide = 0;  // values with a high byte
  for (size_t i = 0; i < n; ++i) {
    const uint64_t u = zigzag_encode(values[i]);
    all |= u;
    wide += u > 0xff;
    low[i] = static_cast<uint8_t>(u);
  }
  int w = 0;
  while (all) {
    ++w;
    all >>= 8;
  }
  out->push_back(static_cast<char>(w));
  if (w == 0) return;
  append_frame(low, n, zstd_level, out);
  if (w == 1) return;
  // The high bytes of the few wide values: their count, byte 1 of each, byte 2 of each,
  // ..., then their positions as gaps (codec.h).
  std::string& hi = ctx.high;
  hi.clear();
  put_varint(&hi, wide);
  for (int k = 1; k < w; ++k)
    for (size_t i = 0; i < n; ++i) {
      const uint64_t u = zigzag_encode(values[i]);
      if (u > 0xff) hi.push_back(static_cast<char>(u >> (8 * k)));
    }
  size_t last = 0;
  for (size_t i = 0; i < n; ++i)
    if (zigzag_encode(values[i]) > 0xff) {
      put_varint(&hi, i - last);
      last = i;
    }
  append_frame(hi.data(), hi.size(), zstd_level, out);
}

Status decode_section_planes(std::string_view in, size_t* pos, size_t n, int max_width,
                             SectionPlanes* out) {
  if (*pos >= in.size()) return Status::Corruption("coefficients: missing section");
  const int w = static_cast<uint8_t>(in[(*pos)++]);
  Contexts& ctx = contexts();
  out->n = n;
  if (w == 0) {
    // Grows (and zeroes) only when n exceeds every earlier all-zero section.
    if (ctx.zeros.size() < n) ctx.zeros.resize(n);
    out->data = ctx.zeros.data();
    out->width = 1;
    return Status::Ok();
  }
  if (w > max_width) return Status::Corruption("coefficients: bad value width");
  // resize() only writes when it grows: after the first nodes this costs nothing.
  if (ctx.planes.size() < n * w) ctx.planes.resize(n * w);
  uint8_t* planes = ctx.planes.data();
  RETURN_IF_ERROR(read_frame(in, pos, planes, n));
  out->data = planes;
  out->width = w;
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

std::string zstd_pack(const std::string& in, int level) {
  Contexts& ctx = contexts();
  std::string out(ZSTD_compressBound(in.size()), '\0');
  size_t got = ZSTD_compressCCtx(ctx.c, out.data(), out.size(), in.data(), in.size(), level);
  out.resize(ZSTD_isError(got) ? 0 : got);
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
