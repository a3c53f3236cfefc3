// Seed corpora for the fuzz targets, from real traffic and real files: frames written by
// the protocol's own encoders for a cut of a real layout, the values of the test data's
// stores (records, meta, tables, coefficients) as Store reads them, the preset transfer
// functions, and NRRD/NIfTI files like the ones `voltree import` reads.
// usage: make_seeds SOURCE_DIR OUT_DIR   (writes OUT_DIR/<target>/seed-*)
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <zlib.h>

#include "client/protocol.h"
#include "storage/layout.h"
#include "storage/pack.h"
#include "storage/store.h"
#include "storage/table_coder.h"
#include "storage/summary_tables.h"

using namespace voltree;
namespace fs = std::filesystem;
namespace wire = client::wire;

namespace {

int written = 0;

void put(const fs::path& dir, const std::string& bytes) {
  fs::create_directories(dir);
  std::ofstream(dir / ("seed-" + std::to_string(written++)), std::ios::binary) << bytes;
}
std::string bytes(const std::vector<uint8_t>& v) { return std::string(v.begin(), v.end()); }
std::string slurp(const fs::path& p) {
  std::ifstream f(p, std::ios::binary);
  std::stringstream s;
  s << f.rdbuf();
  return s.str();
}

void wire_seeds(const fs::path& out) {
  const Layout L(Dims3{256, 256, 108}, Dims3{32, 32, 32});
  std::vector<wire::CutEntry> cut;
  std::vector<wire::VisibilityEntry> vis;
  for (int l = 0; l < L.levels(); ++l) {
    for (NodeId n : L.level_nodes(l)) {
      if (cut.size() < 40) cut.push_back({n.raw(), 1.0f / static_cast<float>(cut.size() + 1)});
      if (vis.size() < 20) vis.push_back({n.raw(), 0.5f});
    }
  }
  std::vector<uint8_t> session;  // a viewer's first frames, as one stream
  wire::Writer w(&session);
  wire::encode(w, 1, wire::Hello{});
  wire::encode(w, 2, wire::Open{"/data/ct.voltree"});
  wire::encode_acquire(w, 3, 0, cut.data(), static_cast<uint32_t>(cut.size()));
  wire::encode_visibility(w, 4, 0, vis.data(), static_cast<uint32_t>(vis.size()));
  wire::encode_release(w, 5, 1);
  wire::encode_stats_request(w, 6);
  put(out, bytes(session));
  std::vector<uint8_t> replies;  // what the daemon sends back
  wire::Writer r(&replies);
  wire::HelloReply hr;
  hr.daemon_pid = 4242;
  hr.segment_name = wire::segment_name(1000, 4242);
  hr.segment_bytes = 1 << 24;
  wire::encode(r, 1, hr);
  wire::OpenReply orep;
  orep.dims = L.dims();
  orep.block = L.block();
  orep.dtype = DataType::kI16;
  orep.levels = static_cast<uint32_t>(L.levels());
  orep.block_bytes = 34 * 34 * 34 * 2;
  wire::encode(r, 2, orep);
  std::vector<wire::ReadyEntry> ready = {{0, 3, 0}, {1, 4, 0}, {2, 0, 3}};
  r.begin(wire::MessageType::kReady, 0);  // as daemon/server.cc writes it
  r.u32(1);
  r.u32(static_cast<uint32_t>(ready.size()));
  r.raw(ready.data(), ready.size() * sizeof(wire::ReadyEntry));
  r.end();
  wire::encode_error(r, 7, 3, "corruption: coef 2/1/1/0: checksum mismatch");
  put(out, bytes(replies));
}

// Sessions of a viewer with the live daemon of fuzz_server, which serves `store`: hello,
// open, acquires of cuts of its nodes (one overlapping the other, as a viewer's next cut
// does), visibility, release, stats. Dataset ids 0 and 1 both, whichever the daemon gives.
void server_seeds(const fs::path& store, const fs::path& out) {
  auto s = Store::Open(store.string());
  if (!s.ok()) {
    std::fprintf(stderr, "make_seeds: %s: %s\n", store.c_str(), s.status().ToString().c_str());
    return;
  }
  const Layout& L = (*s)->layout();
  std::vector<wire::CutEntry> coarse, fine;
  std::vector<wire::VisibilityEntry> vis;
  for (int l = 0; l < L.levels(); ++l) {
    for (NodeId n : L.level_nodes(l)) {
      if (l + 1 < L.levels()) coarse.push_back({n.raw(), 1.0f});
      if (l > 0) fine.push_back({n.raw(), 0.5f});
      vis.push_back({n.raw(), 0.25f});
    }
  }
  for (uint32_t ds : {0u, 1u}) {
    std::vector<uint8_t> a, b;
    wire::Writer w(&a);
    wire::encode(w, 1, wire::Hello{});
    wire::encode(w, 2, wire::Open{fs::absolute(store).string()});
    wire::encode_acquire(w, 3, ds, coarse.data(), static_cast<uint32_t>(coarse.size()));
    wire::encode_release(w, 4, 1);
    wire::encode_stats_request(w, 5);
    put(out, bytes(a));
    wire::Writer v(&b);
    wire::encode(v, 1, wire::Hello{});
    wire::encode(v, 2, wire::Open{fs::absolute(store).string()});
    wire::encode_acquire(v, 3, ds, coarse.data(), static_cast<uint32_t>(coarse.size()));
    wire::encode_visibility(v, 4, ds, vis.data(), static_cast<uint32_t>(vis.size()));
    wire::encode_acquire(v, 5, ds, fine.data(), static_cast<uint32_t>(fine.size()));
    wire::encode_release(v, 6, 1);
    wire::encode_release(v, 7, 2);
    wire::encode_stats_request(v, 8);
    put(out, bytes(b));
  }
}

void store_seeds(const fs::path& store, const fs::path& out) {
  auto s = Store::Open(store.string());
  if (!s.ok()) {
    std::fprintf(stderr, "make_seeds: %s: %s\n", store.c_str(), s.status().ToString().c_str());
    return;
  }
  put(out, std::string(1, '\1') + store_meta_to_json((*s)->meta()));
  int coefs = 0;
  (void)(*s)->for_each_node([&](NodeId n, const NodeRecord& rec) {
    if (n.level() <= 1 || rec.is_constant()) put(out, std::string(1, '\0') + rec.Encode());
    if (auto h = (*s)->histogram(n); h.ok() && n.level() <= 1) {
      put(out, std::string(1, '\2') + histogram_encode(*h));
    }
    if (n.level() == 1) {
      if (auto t = (*s)->correspondence(n); t.ok()) {
        put(out, std::string(1, '\3') + zigzag_rle_encode(*t));
        put(out, std::string(1, '\7') + corr_table_encode(*t));
      }
    }
    if (n.level() == 0) {  // fuzz_store_values' selector 6: the root's pack, as format 5 stores it
      pack::Builder b;
      auto coef = (*s)->coefficients(n);
      auto hist = (*s)->histogram(n);
      const std::string c = coef.ok() ? *coef : std::string();
      const std::string h = histogram_encode(hist.ok() ? *hist : Histogram{});
      b.add(n, {rec.Encode(), h, std::string(), c});
      put(out, std::string(1, '\6') + b.finish());
    }
    if (!rec.is_constant() && coefs < 6) {
      if (auto c = (*s)->coefficients(n); c.ok()) {
        // fuzz_store_values' selector 5: node index (here the first nodes) and dtype i16.
        put(out, std::string(1, '\5') + std::string(1, static_cast<char>((2 << 6) | coefs)) +
                     std::string(1, '\0') + *c);
        ++coefs;
      }
    }
    return Status::Ok();
  });
}

std::string gzip(const std::string& in) {
  std::string out(compressBound(static_cast<uLong>(in.size())) + 64, '\0');
  z_stream z{};
  deflateInit2(&z, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY);
  z.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(in.data()));
  z.avail_in = static_cast<uInt>(in.size());
  z.next_out = reinterpret_cast<Bytef*>(out.data());
  z.avail_out = static_cast<uInt>(out.size());
  deflate(&z, Z_FINISH);
  out.resize(z.total_out);
  deflateEnd(&z);
  return out;
}

void reader_seeds(const fs::path& src, const fs::path& out) {
  std::string voxels;
  for (int i = 0; i < 4 * 3 * 2; ++i) voxels += std::string{static_cast<char>(i), 0};
  const std::string head =
      "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 4 3 2\nspacings: 1 1 2\nendian: little\n";
  put(out, std::string(1, '\0') + head + "encoding: raw\n\n" + voxels);
  put(out, std::string(1, '\0') + head + "encoding: gzip\n\n" + gzip(voxels));
  put(out, std::string(1, '\1') + head + "encoding: raw\nbyte skip: 0\ndata file: in.raw\n");
  // The sample MRI's NIfTI-1 header with the first planes of its voxels, plain and gzip.
  const fs::path mri = src / "data/samples/ch2.nii.gz";
  gzFile g = gzopen(mri.c_str(), "rb");
  if (g) {
    std::string nii(352 + 181 * 217 * 2, '\0');
    int n = gzread(g, nii.data(), static_cast<unsigned>(nii.size()));
    gzclose(g);
    if (n > 352) {
      nii.resize(static_cast<size_t>(n));
      put(out, std::string(1, '\2') + nii);
      put(out, std::string(1, '\3') + gzip(nii));
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3) {
    std::fprintf(stderr, "usage: make_seeds SOURCE_DIR OUT_DIR\n");
    return 2;
  }
  const fs::path src = argv[1], out = argv[2];
  wire_seeds(out / "fuzz_wire");
  server_seeds(src / "tests/data/ct_crop_format2.voltree", out / "fuzz_server");
  store_seeds(src / "tests/data/ct_crop_format2.voltree", out / "fuzz_store_values");
  store_seeds(src / "tests/data/wide_format3.voltree", out / "fuzz_store_values");
  for (const char* p : {"ct-bone", "ct-skin-bone", "mri"}) {
    put(out / "fuzz_tf_json", slurp(src / "presets" / (std::string(p) + ".json")));
  }
  reader_seeds(src, out / "fuzz_readers");
  std::printf("make_seeds: %d seeds in %s\n", written, out.c_str());
  return 0;
}
