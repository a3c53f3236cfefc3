// Coding of a node's coefficients for the "coef" database. Only codec.cc includes zstd.h.
//
//   byte 0      format: 5 (predicted details, node_codec.cc) or 4 (2 with the apron stored;
//               3 is still read)                                       stored on disk
//   byte 1      kind: 0 details (the 7 detail octants of the lifted block), 1 root voxels
//   bytes 2..5  length of the first section (u32 LE)
//   section 1   the details (or the root's voxels as x-deltas)
//   section 2   format 2 only: the apron, each apron voxel minus the interior voxel it is
//               next to (formats 3 and 4 store none: reconstruct.h assembles it)
//
// A section of n values, zigzag-coded (u = 2|v|, or 2|v| - 1 for v < 0), is one of:
//
// Escaped (written from store format 4 on):
//   one byte 0x80 | w, w = bytes per value of the widest u (1..8);
//   one byte C (0..64), the escape classes (enough for the widest bit length); L = 256 - C;
//   a zstd frame of n symbols: u itself when u < L, else L + c, where m = u - L + 1 and
//   c = floor(log2 m) (a value's bit length, as DEFLATE and JPEG code large values);
//   when C > 0: varint B, then B bytes: for each escaped value in order, the c low bits of
//   m, least significant bit first.
//   The positions of the wide values are implicit (their symbols), and a section is one
//   zstd frame, not two: the second frame of the sparse coding cost the CT's decode about
//   a fifth of its entropy time (docs/bench/storage.md).
// Sparse (formats 2 and 3; format 2 is still written by --store-apron):
//   one byte w: bytes per value of the widest u (0: all zero, nothing follows);
//   a zstd frame of the n low bytes (byte 0 of every u);
//   when w >= 2, a zstd frame of the values with u > 0xff ("wide"): varint m (how many),
//   byte 1 of each wide value, byte 2 of each, ..., byte w - 1 of each (m bytes per plane),
//   then m varint gaps between their positions (the first from 0, the others >= 1).
// An all-zero section is the one byte 0 in both codings.
// Most details are small, so the high bytes are nearly all zero: stored sparsely or
// escaped they are smaller than a dense byte plane and cost the decoder a scatter, not an
// entropy decode of n more symbols (format 1 stored every byte plane densely in one frame).
#pragma once

#include <cstdint>
#include <string>
#include <string_view>
#include <type_traits>
#include <vector>

#include "storage/status.h"
#include "storage/types.h"

namespace voltree {

// zigzag: signed -> unsigned, small magnitudes first.
inline uint64_t zigzag_encode(int64_t v) {
  return (static_cast<uint64_t>(v) << 1) ^ static_cast<uint64_t>(v >> 63);
}
inline int64_t zigzag_decode(uint64_t u) {
  return static_cast<int64_t>(u >> 1) ^ -static_cast<int64_t>(u & 1);
}

enum class SectionCoding { kEscaped, kSparse };
// Appends one section holding `n` values.
void encode_section(const int64_t* values, size_t n, int zstd_level, std::string* out,
                    SectionCoding coding = SectionCoding::kEscaped);
// Reads one section of exactly `n` values at *pos; advances *pos. V: int16_t, int32_t or int64_t
// (a value wider than V is Corruption).
template <typename V>
Status decode_section(std::string_view in, size_t* pos, size_t n, V* values);

// One section's byte planes as decoded, for callers that unzigzag the values straight into
// their final place (unzigzag_planes): `width` planes of `n` bytes, plane k at data + k * n.
// An all-zero section reads as one plane of zeros. The bytes belong to the calling
// thread's decoder and stay valid until its next decode_section / decode_section_planes.
struct SectionPlanes {
  const uint8_t* data = nullptr;
  size_t n = 0;
  int width = 0;
};
// As decode_section, without assembling the values. A width above max_width is Corruption.
// Reads either coding.
Status decode_section_planes(std::string_view in, size_t* pos, size_t n, int max_width,
                             SectionPlanes* out);

// Values [i, i + count) of a section with W planes of `stride` bytes, zigzag-decoded into
// out. Inline and specialised on W so that the loop vectorises where it is used.
template <typename V, int W>
inline void unzigzag_planes(const uint8_t* planes, size_t stride, size_t i, size_t count,
                            V* __restrict out) {
  using U = std::make_unsigned_t<V>;
  const uint8_t* p = planes + i;
  for (size_t j = 0; j < count; ++j) {
    U u = 0;
    for (int k = 0; k < W; ++k) u |= static_cast<U>(p[k * stride + j]) << (8 * k);
    out[j] = static_cast<V>(u >> 1) ^ -static_cast<V>(u & 1);
  }
}

}  // namespace voltree

namespace voltree {
// Plain zstd of a byte string (the summary tables' run-length codes are packed with it).
std::string zstd_pack(const std::string& in, int level);
// The same into *out (replacing its contents; its buffer is reused).
void zstd_pack(const std::string& in, int level, std::string* out);
Status zstd_unpack(const std::string& in, std::string* out);
}  // namespace voltree
