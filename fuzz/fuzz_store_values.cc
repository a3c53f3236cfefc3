// The store's value decoders, as Store and the Reconstructor run them on what LMDB hands
// back from a (possibly hostile) data.mdb once its checksum passed: the first byte picks
// the decoder, the rest is the value.
//   0 node record   1 store meta (JSON, then the layout Store::Open builds from it)
//   2 histogram     3 correspondence table   4 zstd section   5 node coefficients
//   6 a pack (format 5): its directory checked, then every member found and its parts checked
//   7 a correspondence table as format 5 codes it (table_coder.h), decoded, re-coded, decoded
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include "storage/codec.h"
#include "storage/layout.h"
#include "storage/node_codec.h"
#include "storage/pack.h"
#include "storage/store.h"
#include "storage/summary_tables.h"
#include "storage/table_coder.h"
#include "storage/voxel.h"

using namespace voltree;

namespace {

void check(bool ok) {
  if (!ok) std::abort();
}

void node_record(const std::string& v) {
  NodeRecord r;
  if (!NodeRecord::Decode(v, &r).ok()) return;
  NodeRecord again;
  check(NodeRecord::Decode(r.Encode(), &again).ok());
}

void store_meta(const std::string& v) {
  StoreMeta m;
  if (!store_meta_from_json(v, &m).ok()) return;
  Layout L(m.dims, m.block);  // what Store::Open does next
  (void)(L.levels() == m.levels);
}

// Coefficients of one node of a small store (the test data's 40x37x19 CT crop, 16^3
// blocks); byte 1 picks the node and (its top two bits) the dtype, byte 2 the narrow lane
// path (bit 0) and which four dtypes (bit 1: i8, u32, i32, f64, whose f64 details are two
// sections decoded by a path of their own).
void coefficients(const std::string& v) {
  if (v.size() < 2) return;
  static const Layout L(Dims3{40, 37, 19}, Dims3{16, 16, 16});
  static const std::vector<NodeId> all = [] {
    std::vector<NodeId> n;
    for (int l = 0; l < L.levels(); ++l) {
      for (NodeId id : L.level_nodes(l)) n.push_back(id);
    }
    return n;
  }();
  const NodeId n = all[static_cast<uint8_t>(v[0]) % all.size()];
  const DataType types[] = {DataType::kU8, DataType::kU16, DataType::kI16, DataType::kF32,
                            DataType::kI8, DataType::kU32, DataType::kI32, DataType::kF64};
  const DataType t = types[((static_cast<uint8_t>(v[0]) >> 6) & 3) | ((static_cast<uint8_t>(v[1]) & 2) << 1)];
  const bool narrow = t == DataType::kI16 && (v[1] & 1);
  const size_t bytes = static_cast<size_t>(L.voxels_with_apron()) * dtype_size(t);
  std::vector<uint8_t> parent(bytes, 0), out(bytes);
  (void)decode_node(L, n, t, std::string_view(v).substr(2), n.level() > 0 ? parent.data() : nullptr,
                    narrow, out.data());
}

// What Store does with a pack LMDB hands back: check the directory, then find a member
// and check one of its parts (only after the check passed).
void pack_value(const std::string& v) {
  if (pack::check(v.data(), v.size()) != pack::Damage::kNone) return;
  for (uint32_t i = 0; i < pack::count(v.data()); ++i) {
    pack::Spans spans, again;
    const NodeId n = pack::member(v.data(), i, &spans);
    if (pack::ascending(v.data(), i)) (void)pack::find(v.data(), n, &again);
    if (pack::check_spans(v.data(), v.size(), spans) != pack::Damage::kNone) continue;
    for (const pack::Span& s : spans) {
      if (s.length == 0) continue;
      check(size_t{s.offset} + s.length <= v.size());
      (void)pack::part_intact(v.data(), s);
    }
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  const std::string v(reinterpret_cast<const char*>(data) + 1, size - 1);
  switch (data[0] % 8) {
    case 0: node_record(v); break;
    case 1: store_meta(v); break;
    case 2: {
      Histogram h;
      (void)histogram_decode(v, &h);
      break;
    }
    case 3: {
      CorrTable t;
      (void)zigzag_rle_decode(v, &t);
      break;
    }
    case 4: {
      std::string out;
      (void)zstd_unpack(v, &out);
      break;
    }
    case 5: coefficients(v); break;
    case 6: pack_value(v); break;
    case 7: {
      CorrTable t, again;
      if (!corr_table_decode(v, &t).ok()) break;
      check(corr_table_decode(corr_table_encode(t), &again).ok() && again.entries.size() == t.entries.size());
      break;
    }
  }
  return 0;
}
