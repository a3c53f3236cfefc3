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

Status decode_section(const std::string& in, size_t* pos, size_t n, int64_t* values) {
  if (*pos >= in.size()) return Status::Corruption("coefficients: missing section");
  int w = static_cast<uint8_t>(in[(*pos)++]);
  if (w == 0) {
    std::memset(values, 0, sizeof(int64_t) * n);
    return Status::Ok();
  }
  if (w > 8) return Status::Corruption("coefficients: bad value width");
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
  const uint8_t* p = ctx.planes.data();
  for (size_t i = 0; i < n; ++i) values[i] = 0;
  // Plane by plane: sequential reads of each plane.
  for (int k = 0; k < w; ++k) {
    const uint8_t* plane = p + k * n;
    const int shift = 8 * k;
    uint64_t* u = reinterpret_cast<uint64_t*>(values);
    for (size_t i = 0; i < n; ++i) u[i] |= static_cast<uint64_t>(plane[i]) << shift;
  }
  for (size_t i = 0; i < n; ++i) values[i] = zigzag_decode(static_cast<uint64_t>(values[i]));
  return Status::Ok();
}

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
