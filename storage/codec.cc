#include "storage/codec.h"

#include <zstd.h>

#include <cstring>

namespace voltree {
namespace {

struct Contexts {
  ZSTD_CCtx* c = ZSTD_createCCtx();
  ZSTD_DCtx* d = ZSTD_createDCtx();
  std::vector<uint8_t> planes;  // decode_section_planes' output
  std::vector<uint8_t> zeros;   // an all-zero section's one plane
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

template <typename V>
void assemble_any(const SectionPlanes& s, V* out) {
  switch (s.width) {
    case 1: return unzigzag_planes<V, 1>(s.data, s.n, 0, s.n, out);
    case 2: return unzigzag_planes<V, 2>(s.data, s.n, 0, s.n, out);
    case 3: return unzigzag_planes<V, 3>(s.data, s.n, 0, s.n, out);
    case 4: return unzigzag_planes<V, 4>(s.data, s.n, 0, s.n, out);
    case 5: if constexpr (sizeof(V) == 8) return unzigzag_planes<V, 5>(s.data, s.n, 0, s.n, out); break;
    case 6: if constexpr (sizeof(V) == 8) return unzigzag_planes<V, 6>(s.data, s.n, 0, s.n, out); break;
    case 7: if constexpr (sizeof(V) == 8) return unzigzag_planes<V, 7>(s.data, s.n, 0, s.n, out); break;
    case 8: if constexpr (sizeof(V) == 8) return unzigzag_planes<V, 8>(s.data, s.n, 0, s.n, out); break;
  }
}

}  // namespace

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
  const char* src = in.data() + *pos;
  const size_t avail = in.size() - *pos;
  const size_t frame = ZSTD_findFrameCompressedSize(src, avail);
  if (ZSTD_isError(frame)) return Status::Corruption("coefficients: bad zstd frame");
  // resize() only writes when it grows: after the first nodes this costs nothing.
  if (ctx.planes.size() < n * w) ctx.planes.resize(n * w);
  const size_t got = ZSTD_decompressDCtx(ctx.d, ctx.planes.data(), n * w, src, frame);
  if (ZSTD_isError(got) || got != n * w)
    return Status::Corruption(std::string("coefficients: zstd: ") +
                              (ZSTD_isError(got) ? ZSTD_getErrorName(got) : "wrong size"));
  *pos += frame;
  out->data = ctx.planes.data();
  out->width = w;
  return Status::Ok();
}

template <typename V>
Status decode_section(std::string_view in, size_t* pos, size_t n, V* values) {
  SectionPlanes s;
  RETURN_IF_ERROR(decode_section_planes(in, pos, n, sizeof(V), &s));
  assemble_any<V>(s, values);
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
