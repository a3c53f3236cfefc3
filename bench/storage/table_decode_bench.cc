// Correspondence-table decode throughput: every table of each store decoded N times by
// corr_table_decode and by the decoder it replaced (`before::corr_table_decode_reference`
// below, main's storage/table_coder.cc at 1e5d610, kept here only to time against), on the
// same coded bytes in the same run, after checking that both return the same entries.
//
//   voltree_bench_table_decode STORE... [--repeat N]
//
// The coded bytes are the store's tables coded again by corr_table_encode: the encoder is
// the import's and deterministic, so they are the bytes the store holds (the store hands
// out tables, not their bytes). Times are thread CPU seconds, the best of N passes, the two
// decoders alternating within each pass (the machine is shared: the best is the least
// disturbed). "entries MB" counts the decoded CorrEntry arrays (8 bytes a cell).
#include <time.h>

#include <CLI/CLI.hpp>
#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "storage/store.h"
#include "storage/table_coder.h"

namespace voltree {
namespace before {
namespace {

constexpr int kProbBits = 11;
constexpr uint16_t kProbOne = 1u << kProbBits;
constexpr int kAdapt = 4;  // 1/16 per step: a table is a few thousand decisions, learn fast
constexpr uint32_t kTop = 1u << 24;

class Decoder {
 public:
  Decoder(const uint8_t* p, size_t n) : p_(p), n_(n) {
    for (int i = 0; i < 5; ++i) code_ = (code_ << 8) | next();
  }
  int bit(uint16_t* p) {
    const uint32_t bound = (range_ >> kProbBits) * *p;
    int b;
    if (code_ < bound) {
      range_ = bound;
      *p = static_cast<uint16_t>(*p + ((kProbOne - *p) >> kAdapt));
      b = 0;
    } else {
      code_ -= bound;
      range_ -= bound;
      *p = static_cast<uint16_t>(*p - (*p >> kAdapt));
      b = 1;
    }
    normalize();
    return b;
  }
  int direct() {
    range_ >>= 1;
    const int b = code_ >= range_;
    if (b) code_ -= range_;
    normalize();
    return b;
  }
  // Whether the decoder read past the coded bytes (a damaged or truncated value).
  bool overran() const { return pos_ > n_; }

 private:
  void normalize() {
    while (range_ < kTop) {
      range_ <<= 8;
      code_ = (code_ << 8) | next();
    }
  }
  uint32_t next() { return pos_ < n_ ? p_[pos_++] : (++pos_, 0u); }
  const uint8_t* p_;
  size_t n_, pos_ = 0;
  uint32_t code_ = 0, range_ = 0xffffffffu;
};

// ---- the model ----

constexpr int kContexts = 16;
constexpr int kMaxLength = 32;  // counts are u32

struct Model {
  uint16_t nonzero[kContexts];
  uint16_t length[kContexts][kMaxLength];
  uint16_t top[kMaxLength + 1];
  uint16_t second[kMaxLength + 1][2];
  Model() {
    std::fill_n(&nonzero[0], kContexts, kProbOne / 2);
    std::fill_n(&length[0][0], kContexts * kMaxLength, kProbOne / 2);
    std::fill_n(&top[0], kMaxLength + 1, kProbOne / 2);
    std::fill_n(&second[0][0], (kMaxLength + 1) * 2, kProbOne / 2);
  }
};

// The counts of a table on a padded (diagonal, parent) grid: row d + 255 + 2, column p + 2,
// so that every neighbour a context reads is inside it (and 0 where nothing was set). One
// per thread, all zero between tables: each coding clears the cells it set.
class Grid {
 public:
  static constexpr int kColumns = 260, kRows = 511 + 4;
  uint32_t& at(int d, int p) { return cells_[static_cast<size_t>(d + 257) * kColumns + static_cast<size_t>(p + 2)]; }
  // The context of cell (d, p) from the cells coded before it: (d, p-1), (d, p-2) on its
  // diagonal, (d-1, p-1), (d-1, p), (d-1, p+1) on the diagonal before.
  int context(int d, int p) {
    const uint32_t* row = &at(d, p);
    const uint32_t* prev = row - kColumns;
    const uint64_t pred = 2ull * row[-1] + row[-2] + prev[-1] + 2ull * prev[0] + prev[1];
    return std::min(kContexts - 1, static_cast<int>(std::bit_width(pred)));
  }
  void clear(const std::vector<CorrEntry>& cells) {
    for (const CorrEntry& e : cells) at(e.child - e.parent, e.parent) = 0;
  }

 private:
  std::vector<uint32_t> cells_ = std::vector<uint32_t>(size_t{kRows} * kColumns, 0);
};

Grid& grid() {
  thread_local Grid g;
  return g;
}

bool get_varint(std::string_view in, size_t* pos, uint64_t* v) {
  uint64_t r = 0;
  for (int shift = 0; shift < 64 && *pos < in.size(); shift += 7) {
    const uint8_t b = static_cast<uint8_t>(in[(*pos)++]);
    r |= static_cast<uint64_t>(b & 0x7f) << shift;
    if (!(b & 0x80)) {
      *v = r;
      return true;
    }
  }
  return false;
}

constexpr uint8_t kVersion = 1;

Status corr_table_decode_reference(std::string_view in, CorrTable* out) {
  out->entries.clear();
  size_t pos = 0;
  if (in.empty() || static_cast<uint8_t>(in[0]) != kVersion)
    return Status::Corruption("correspondence table: unknown coding");
  pos = 1;
  uint64_t k = 0;
  if (!get_varint(in, &pos, &k) || k > 65536) return Status::Corruption("correspondence table: bad cell count");
  if (k == 0) return Status::Ok();
  if (pos + 6 > in.size()) return Status::Corruption("correspondence table: truncated header");
  const int pmin = static_cast<uint8_t>(in[pos]), pmax = static_cast<uint8_t>(in[pos + 1]);
  uint16_t dl, dh;
  std::memcpy(&dl, in.data() + pos + 2, 2);
  std::memcpy(&dh, in.data() + pos + 4, 2);
  pos += 6;
  const int dmin = static_cast<int>(dl) - 255, dmax = static_cast<int>(dh) - 255;
  if (pmin > pmax || dmin > dmax || dmin < -255 || dmax > 255)
    return Status::Corruption("correspondence table: bad bounds");
  Grid& g = grid();
  Model m;
  Decoder dec(reinterpret_cast<const uint8_t*>(in.data()) + pos, in.size() - pos);
  out->entries.reserve(k);
  uint64_t left = k;
  for (int d = dmin; d <= dmax && left > 0; ++d) {
    const int p0 = std::max(pmin, -d), p1 = std::min(pmax, 255 - d);
    for (int p = p0; p <= p1 && left > 0; ++p) {
      const int ctx = g.context(d, p);
      if (!dec.bit(&m.nonzero[ctx])) continue;
      --left;
      int len = 1;
      while (len < kMaxLength && dec.bit(&m.length[ctx][len])) ++len;
      uint32_t v = 1;
      if (len >= 2) v = (v << 1) | static_cast<uint32_t>(dec.bit(&m.top[len]));
      if (len >= 3) v = (v << 1) | static_cast<uint32_t>(dec.bit(&m.second[len][v & 1]));
      for (int i = len - 4; i >= 0; --i) v = (v << 1) | static_cast<uint32_t>(dec.direct());
      g.at(d, p) = v;
      out->entries.push_back({static_cast<uint8_t>(p), static_cast<uint8_t>(p + d), v});
    }
  }
  g.clear(out->entries);
  if (left > 0 || dec.overran()) {
    out->entries.clear();
    return Status::Corruption("correspondence table: the coded cells end early");
  }
  // Walked by diagonal from dmin, parents ascending; handed out in zigzag order (diagonals
  // 0, +1, -1, ...), each diagonal's run moved whole.
  std::vector<uint32_t> begin(static_cast<size_t>(dmax - dmin + 2), 0);
  for (const CorrEntry& e : out->entries) ++begin[static_cast<size_t>(e.child - e.parent - dmin + 1)];
  for (size_t i = 1; i < begin.size(); ++i) begin[i] += begin[i - 1];
  std::vector<CorrEntry> zigzag;
  zigzag.reserve(out->entries.size());
  for (int r = 0; r <= 2 * 255; ++r) {
    const int d = r % 2 ? (r + 1) / 2 : -(r / 2);
    if (d < dmin || d > dmax) continue;
    const size_t i = static_cast<size_t>(d - dmin);
    zigzag.insert(zigzag.end(), out->entries.begin() + begin[i], out->entries.begin() + begin[i + 1]);
  }
  out->entries.swap(zigzag);
  return Status::Ok();
}

}  // namespace
}  // namespace before

namespace {

double thread_cpu_seconds() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

bool same_entries(const CorrTable& a, const CorrTable& b) {
  return a.entries.size() == b.entries.size() &&
         std::equal(a.entries.begin(), a.entries.end(), b.entries.begin(), [](const CorrEntry& x, const CorrEntry& y) {
           return x.parent == y.parent && x.child == y.child && x.count == y.count;
         });
}

struct StoreTables {
  std::vector<std::string> coded;
  uint64_t cells = 0, bytes = 0, decisions = 0;
};

// The binary decisions the decoder makes on a table (storage/table_coder.h): one per cell
// of the box walked up to the last non-zero one, and per non-zero cell its unary length,
// the two modelled bits and the direct ones.
uint64_t decisions(const CorrTable& t) {
  if (t.entries.empty()) return 0;
  int pmin = 255, pmax = 0, dmin = 255, dmax = -255;
  static std::vector<uint32_t> dense(65536, 0);  // zero between tables
  for (const CorrEntry& e : t.entries) {
    const int d = e.child - e.parent;
    pmin = std::min<int>(pmin, e.parent);
    pmax = std::max<int>(pmax, e.parent);
    dmin = std::min(dmin, d);
    dmax = std::max(dmax, d);
    dense[static_cast<size_t>(e.parent) * 256 + e.child] = e.count;
  }
  uint64_t n = 0, left = t.entries.size();
  for (int d = dmin; d <= dmax && left > 0; ++d)
    for (int p = std::max(pmin, -d); p <= std::min(pmax, 255 - d) && left > 0; ++p) {
      ++n;
      const uint32_t v = dense[static_cast<size_t>(p) * 256 + static_cast<size_t>(p + d)];
      if (v == 0) continue;
      --left;
      const int len = std::bit_width(v);
      n += static_cast<uint64_t>(std::min(len, 31) + (len >= 2) + (len >= 3) + std::max(0, len - 3));
    }
  for (const CorrEntry& e : t.entries) dense[static_cast<size_t>(e.parent) * 256 + e.child] = 0;
  return n;
}

// Every table of the store, coded; fails if a decoder disagrees with the store's table.
Status load_tables(const std::string& path, StoreTables* out) {
  ASSIGN_OR_RETURN(std::unique_ptr<Store> store, Store::Open(path));
  std::vector<NodeId> children;
  RETURN_IF_ERROR(store->for_each_node([&](NodeId n, const NodeRecord&) {
    if (n.level() > 0) children.push_back(n);
    return Status::Ok();
  }));
  CorrTable a, b;
  for (NodeId c : children) {
    ASSIGN_OR_RETURN(CorrTable t, store->correspondence(c));
    std::string coded = corr_table_encode(t);
    RETURN_IF_ERROR(before::corr_table_decode_reference(coded, &a));
    RETURN_IF_ERROR(corr_table_decode(coded, &b));
    if (!same_entries(a, t) || !same_entries(b, t))
      return Status::Corruption("the decoders disagree on the table of " + c.ToString());
    out->cells += t.entries.size();
    out->decisions += decisions(t);
    out->bytes += coded.size();
    out->coded.push_back(std::move(coded));
  }
  return Status::Ok();
}

std::string loadavg() {
  std::string s;
  if (FILE* f = std::fopen("/proc/loadavg", "r")) {
    char buf[128];
    if (std::fgets(buf, sizeof buf, f)) s = buf;
    std::fclose(f);
  }
  while (!s.empty() && s.back() == '\n') s.pop_back();
  return s;
}

int run(int argc, char** argv) {
  CLI::App app{"Correspondence-table decode throughput: corr_table_decode against the decoder it replaced."};
  std::vector<std::string> paths;
  int repeat = 5;
  app.add_option("STORE", paths, "store directories (format 5 or later)")->required();
  app.add_option("--repeat", repeat, "counted passes of each decoder over every table")
      ->check(CLI::Range(1, 1000))
      ->capture_default_str();
  CLI11_PARSE(app, argc, argv);
  std::printf("load average before: %s\n", loadavg().c_str());
  std::printf("%-28s %8s %9s %8s %8s | %12s %12s | %9s %9s | %7s\n", "store", "tables", "cells", "coded MB",
              "entry MB", "before tab/s", "after tab/s", "before us", "after us", "ratio");
  for (const std::string& path : paths) {
    StoreTables st;
    if (Status s = load_tables(path, &st); !s.ok()) {
      std::fprintf(stderr, "voltree_bench_table_decode: %s: %s\n", path.c_str(), s.ToString().c_str());
      return 1;
    }
    if (st.coded.empty()) {
      std::fprintf(stderr, "voltree_bench_table_decode: %s: no correspondence tables\n", path.c_str());
      return 1;
    }
    double best[2] = {INFINITY, INFINITY};
    CorrTable t;
    for (int pass = 0; pass < repeat; ++pass)
      for (int after = 0; after < 2; ++after) {
        const double c0 = thread_cpu_seconds();
        for (const std::string& coded : st.coded) {
          const Status s = after ? corr_table_decode(coded, &t) : before::corr_table_decode_reference(coded, &t);
          if (!s.ok()) {
            std::fprintf(stderr, "voltree_bench_table_decode: %s\n", s.ToString().c_str());
            return 1;
          }
        }
        best[after] = std::min(best[after], thread_cpu_seconds() - c0);
      }
    const double n = static_cast<double>(st.coded.size());
    const double entry_mb = static_cast<double>(st.cells) * sizeof(CorrEntry) / 1e6;
    std::string name = path;
    if (name.size() > 28) name = "..." + name.substr(name.size() - 25);
    std::printf("%-28s %8zu %9llu %8.2f %8.2f | %12.0f %12.0f | %9.1f %9.1f | %6.2fx\n", name.c_str(),
                st.coded.size(), static_cast<unsigned long long>(st.cells), static_cast<double>(st.bytes) / 1e6,
                entry_mb, n / best[0], n / best[1], best[0] / n * 1e6, best[1] / n * 1e6, best[0] / best[1]);
    const double per_decision = 1e9 / static_cast<double>(st.decisions);
    std::printf("%-28s entries MB/s: before %.0f, after %.0f; %.1f decisions a cell, ns a decision: before %.2f, "
                "after %.2f (best of %d passes, thread CPU)\n",
                "", entry_mb / best[0], entry_mb / best[1], static_cast<double>(st.decisions) / static_cast<double>(st.cells),
                best[0] * per_decision, best[1] * per_decision, repeat);
  }
  std::printf("load average after: %s\n", loadavg().c_str());
  return 0;
}

}  // namespace
}  // namespace voltree

int main(int argc, char** argv) { return voltree::run(argc, argv); }
