#include "storage/pack.h"

#include <xxhash.h>

#include <cstring>

namespace voltree::pack {
namespace {

constexpr size_t kHeader = 16;                     // checksum, count, reserved
constexpr size_t kEntry = 8 + kParts * 8;          // node, then offset and length per part
constexpr uint32_t kMaxMembers = 64;               // a 4x4x4 cube

template <typename V>
void put(std::string* s, V v) {
  s->append(reinterpret_cast<const char*>(&v), sizeof(V));
}
template <typename V>
V at(const char* p) {
  V v;
  std::memcpy(&v, p, sizeof(V));
  return v;
}

}  // namespace

void Builder::add(NodeId n, const std::array<std::string_view, kParts>& payloads) {
  put(&nodes_, n.raw());
  for (int k = 0; k < kParts; ++k) {
    const std::string_view p = payloads[static_cast<size_t>(k)];
    if (p.empty() && k != kRecord) {
      put(&nodes_, uint32_t{0});
      put(&nodes_, uint32_t{0});
      continue;
    }
    put(&nodes_, static_cast<uint32_t>(parts_.size()));  // made absolute in finish()
    put(&nodes_, static_cast<uint32_t>(p.size() + 8));
    put(&parts_, static_cast<uint64_t>(XXH3_64bits(p.data(), p.size())));
    parts_.append(p);
    payload_bytes_[static_cast<size_t>(k)] += static_cast<int64_t>(p.size());
  }
  ++count_;
}

int pack_shift_for(int64_t block_raw_bytes) {
  constexpr int64_t kMaxRaw = int64_t{16} << 20;
  if (64 * block_raw_bytes <= kMaxRaw) return 6;
  if (8 * block_raw_bytes <= kMaxRaw) return 3;
  return 0;
}

size_t Builder::size() const { return kHeader + nodes_.size() + parts_.size(); }

std::string Builder::finish() {
  const size_t dir = kHeader + nodes_.size();
  // Offsets were relative to the parts' start: shift the present ones past the directory.
  for (int i = 0; i < count_; ++i) {
    for (int k = 0; k < kParts; ++k) {
      char* e = nodes_.data() + static_cast<size_t>(i) * kEntry + 8 + static_cast<size_t>(k) * 8;
      if (at<uint32_t>(e + 4) == 0) continue;
      const uint32_t off = at<uint32_t>(e) + static_cast<uint32_t>(dir);
      std::memcpy(e, &off, 4);
    }
  }
  std::string v;
  v.reserve(dir + parts_.size());
  put(&v, uint64_t{0});
  put(&v, static_cast<uint32_t>(count_));
  put(&v, static_cast<uint32_t>(dir + parts_.size()));
  v.append(nodes_);
  const uint64_t sum = XXH3_64bits(v.data() + 8, v.size() - 8);
  std::memcpy(v.data(), &sum, 8);
  v.append(parts_);
  *this = Builder();
  return v;
}

const char* damage_text(Damage d) {
  switch (d) {
    case Damage::kNone: return "intact";
    case Damage::kShort: return "pack too short for its directory";
    case Damage::kChecksum: return "pack directory checksum mismatch";
    case Damage::kSpan: return "a part outside its pack";
    case Damage::kOrder: return "pack members out of order";
    case Damage::kSize: return "the pack's value is not of the size its directory says";
  }
  return "damaged pack";
}

Damage check(const char* v, size_t size) {
  if (size < kHeader) return Damage::kShort;
  const uint32_t n = at<uint32_t>(v + 8);
  if (n == 0 || n > kMaxMembers) return Damage::kShort;
  const size_t dir = kHeader + size_t{n} * kEntry;
  if (size < dir) return Damage::kShort;
  if (XXH3_64bits(v + 8, dir - 8) != at<uint64_t>(v)) return Damage::kChecksum;
  if (at<uint32_t>(v + 12) != size) return Damage::kSize;
  return Damage::kNone;
}

Damage check_spans(const char* v, size_t size, const Spans& spans) {
  const uint64_t dir = kHeader + uint64_t{count(v)} * kEntry;
  for (const Span& s : spans) {
    if (s.length == 0) continue;
    if (s.length < 8 || s.offset < dir || uint64_t{s.offset} + s.length > size) return Damage::kSpan;
  }
  return Damage::kNone;
}

bool ascending(const char* v, uint32_t i) {
  return i == 0 || at<uint64_t>(v + kHeader + size_t{i - 1} * kEntry) < at<uint64_t>(v + kHeader + size_t{i} * kEntry);
}

uint32_t count(const char* v) { return at<uint32_t>(v + 8); }

NodeId member(const char* v, uint32_t i, Spans* spans) {
  const char* e = v + kHeader + size_t{i} * kEntry;
  for (int k = 0; k < kParts; ++k) {
    (*spans)[static_cast<size_t>(k)] = {at<uint32_t>(e + 8 + k * 8), at<uint32_t>(e + 12 + k * 8)};
  }
  return NodeId(at<uint64_t>(e));
}

bool find(const char* v, NodeId n, Spans* spans) {
  uint32_t lo = 0, hi = count(v);
  while (lo < hi) {
    const uint32_t mid = lo + (hi - lo) / 2;
    const uint64_t node = at<uint64_t>(v + kHeader + size_t{mid} * kEntry);
    if (node == n.raw()) {
      member(v, mid, spans);
      return true;
    }
    if (node < n.raw()) lo = mid + 1;
    else hi = mid;
  }
  return false;
}

bool part_intact(const char* v, Span s) {
  return XXH3_64bits(v + s.offset + 8, s.length - 8) == at<uint64_t>(v + s.offset);
}

}  // namespace voltree::pack
