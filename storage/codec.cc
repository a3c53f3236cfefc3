#include "storage/codec.h"

#include <zstd.h>

#include <cstring>

namespace voltree {
namespace {

struct Contexts {
  ZSTD_CCtx* c = ZSTD_createCCtx();
  ZSTD_DCtx* d = ZSTD_createDCtx();
  std::vector<uint8_t> planes;
  std::string frame;
  ~Contexts() {
    ZSTD_freeCCtx(c);
    ZSTD_freeDCtx(d);
  }
};

Contexts& contexts() {
  thread_local Contexts ctx;
  return ctx;
}

}  // namespace

void encode_section(const int64_t* values, size_t n, int zstd_level, std::string* out) {
  uint64_t all = 0;
  for (size_t i = 0; i < n; ++i) all |= zigzag_encode(values[i]);
  int w = 0;
  while (all) {
    ++w;
    all >>= 8;
  }
  out->push_back(static_cast<char>(w));
  if (w == 0) return;
  Contexts& ctx = contexts();
  ctx.planes.resize(n * w);
  for (size_t i = 0; i < n; ++i) {
    uint64_t u = zigzag_encode(values[i]);
    for (int k = 0; k < w; ++k) ctx.planes[k * n + i] = static_cast<uint8_t>(u >> (8 * k));
  }
  size_t bound = ZSTD_compressBound(ctx.planes.size());
  size_t old = out->size();
  out->resize(old + bound);
  size_t got = ZSTD_compressCCtx(ctx.c, out->data() + old, bound, ctx.planes.data(),
                                 ctx.planes.size(), zstd_level);
  // Compression into a buffer of compressBound bytes cannot fail.
  out->resize(old + (ZSTD_isError(got) ? 0 : got));
}

namespace {

// Assembles w byte planes into zigzag values and decodes them. Specialised for the common
// widths so that the inner loops vectorise.
template <typename V, int W>
void assemble(const uint8_t* p, size_t n, V* out) {
  using U = std::make_unsigned_t<V>;
  for (size_t i = 0; i < n; ++i) {
    U u = 0;
    for (int k = 0; k < W; ++k) u |= static_cast<U>(p[k * n + i]) << (8 * k);
    out[i] = static_cast<V>(u >> 1) ^ -static_cast<V>(u & 1);
  }
}

template <typename V>
void assemble_any(const uint8_t* p, size_t n, int w, V* out) {
  switch (w) {
    case 1: return assemble<V, 1>(p, n, out);
    case 2: return assemble<V, 2>(p, n, out);
    case 3: return assemble<V, 3>(p, n, out);
    case 4: return assemble<V, 4>(p, n, out);
    case 5: if constexpr (sizeof(V) == 8) return assemble<V, 5>(p, n, out); break;
    case 6: if constexpr (sizeof(V) == 8) return assemble<V, 6>(p, n, out); break;
    case 7: if constexpr (sizeof(V) == 8) return assemble<V, 7>(p, n, out); break;
    case 8: if constexpr (sizeof(V) == 8) return assemble<V, 8>(p, n, out); break;
  }
}

}  // namespace

template <typename V>
Status decode_section(std::string_view in, size_t* pos, size_t n, V* values) {
  if (*pos >= in.size()) return Status::Corruption("coefficients: missing section");
  int w = static_cast<uint8_t>(in[(*pos)++]);
  if (w == 0) {
    std::memset(values, 0, sizeof(V) * n);
    return Status::Ok();
  }
  if (w > static_cast<int>(sizeof(V))) return Status::Corruption("coefficients: bad value width");
  const char* src = in.data() + *pos;
  size_t avail = in.size() - *pos;
  size_t frame = ZSTD_findFrameCompressedSize(src, avail);
  if (ZSTD_isError(frame)) return Status::Corruption("coefficients: bad zstd frame");
  Contexts& ctx = contexts();
  ctx.planes.resize(n * w);
  size_t got = ZSTD_decompressDCtx(ctx.d, ctx.planes.data(), ctx.planes.size(), src, frame);
  if (ZSTD_isError(got) || got != n * w)
    return Status::Corruption(std::string("coefficients: zstd: ") +
                              (ZSTD_isError(got) ? ZSTD_getErrorName(got) : "wrong size"));
  *pos += frame;
  assemble_any<V>(ctx.planes.data(), n, w, values);
  return Status::Ok();
}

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
