// A pack (store format 5, docs/FORMAT.md "Packs"): the stored values of up to 64 nodes of
// one level (a 4x4x4 cube of blocks: the grandchildren of one node; pack_shift_for) in one
// LMDB value, so
// that LMDB's overflow rounding (a value over half a page takes whole 4 KiB pages) and its
// B-tree pages are paid once per pack instead of once per node and table.
//
//   u64 XXH3-64 of the directory (bytes 8 .. 16 + 40 * count)
//   u32 count, u32 the value's size (a value LMDB hands back longer or shorter is damaged)
//   count entries, ascending by node: u64 NodeId::raw (little-endian), then per part
//     (record, histogram, correspondence, coefficients) u32 offset, u32 length
//   the parts: each sealed as every stored value is (u64 XXH3-64 of its payload, then the
//     payload); length 0: the part is absent
//
// Reading one part checks the directory's checksum and that part's own bytes, nothing of
// its neighbours: LMDB hands back a pointer into the map, so a block read touches only the
// directory's and its own pages. The functions over mapped bytes allocate nothing and call
// nothing that could be skipped by the fault guard's jump (store.cc runs them under it).
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <string_view>

#include "storage/node_id.h"

namespace voltree::pack {

enum Part { kRecord = 0, kHistogram, kCorrespondence, kCoefficients, kParts };
inline constexpr const char* kPartNames[kParts] = {"node", "histogram", "correspondence", "coef"};

// A sealed part's place in the value; length 0: absent.
struct Span {
  uint32_t offset = 0, length = 0;
};
using Spans = std::array<Span, kParts>;

// The pack holding n: its level, the Morton code of its cube (the code of n without its
// `shift` lowest bits: 6, a 4x4x4 cube; 3, 2x2x2; 0, the node alone). The members of one
// pack are contiguous in key order, so packs in key order hold every node in key order.
inline NodeId pack_of(NodeId n, int shift = 6) {
  constexpr uint64_t kMorton = (uint64_t{1} << 58) - 1;
  return NodeId((n.raw() & ~kMorton) | ((n.raw() & kMorton) >> shift));
}
// The cube a store packs, from the raw bytes of its block: 64 blocks while they hold at
// most 16 MiB raw (32^3 blocks of any type), else 8, else 1. The importer holds one pack
// in memory, and a pack's offsets are 32-bit.
int pack_shift_for(int64_t block_raw_bytes);

// Collects the parts of a pack's members, in ascending node order.
class Builder {
 public:
  // REQUIRES: n above every node added since the last finish(), pack_of(n) the same.
  void add(NodeId n, const std::array<std::string_view, kParts>& payloads);
  bool empty() const { return nodes_.empty(); }
  // Bytes of the parts' payloads added so far, per part.
  const std::array<int64_t, kParts>& payload_bytes() const { return payload_bytes_; }
  // Bytes of the value finish() would return.
  size_t size() const;
  // The value, and a fresh builder. REQUIRES: size() < 2^32.
  std::string finish();

 private:
  std::string nodes_;     // the entries
  std::string parts_;     // the sealed parts, offsets relative to the parts' start
  std::array<int64_t, kParts> payload_bytes_{};
  int count_ = 0;
};

enum class Damage { kNone, kShort, kChecksum, kSpan, kOrder, kSize };
const char* damage_text(Damage d);

// Checks a value's directory: its checksum, and the value's size against it. What follows may be used only if
// it passed. A block read costs the directory's checksum (40 bytes a member), nothing more.
Damage check(const char* v, size_t size);
// Checks a member's spans: each present part inside the value, after the directory. Run on
// the spans of a member before they are used.
Damage check_spans(const char* v, size_t size, const Spans& spans);
// Whether member i's node is above member i-1's (find() relies on it; a directory that
// passed its checksum is, unless written by something else than the Builder).
bool ascending(const char* v, uint32_t i);
uint32_t count(const char* v);
// Member i's node and spans. REQUIRES: check passed, i < count.
NodeId member(const char* v, uint32_t i, Spans* spans);
// Binary search for n; false when n is not a member (or the members are out of order).
bool find(const char* v, NodeId n, Spans* spans);
// Whether a present part's payload matches its checksum. REQUIRES: s.length >= 8.
bool part_intact(const char* v, Span s);

}  // namespace voltree::pack
