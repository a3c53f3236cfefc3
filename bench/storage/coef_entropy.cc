// How small could the detail coefficients be? Issue 19 item 4 asks for a context-modelled
// coder of the details; before building one, this measures the code length an adaptive
// arithmetic coder would reach under several context models (the ideal length, the sum of
// -log2 p of each symbol as the model predicted it; a real coder adds well under 1%), for
// every non-constant, non-root node of a store, against the bytes the store holds for it.
//
//   voltree_bench_coef_entropy STORE [--json]
//
// Each node is coded on its own (random access per block): its details come from
// rebuilding it (Reconstructor::from_parent) and lifting it again (haar_forward), and every
// context reads only what a decoder has at that point: the parent's voxels (the low-pass
// octant), the subbands before, and the causal neighbours of the same subband.
//
// A detail d is coded as its magnitude class c = bit length of |d| (0 for d = 0), then, for
// c >= 2, the bit below the leading one in the same context family, then the c - 2 lower
// bits raw and a sign bit for d != 0 (raw: 1 bit each).
//   order0    one adaptive model per node
//   subband   one per subband (7)
//   nbr       subband x the class of the causal neighbours' magnitude (|d| at x-1, y-1, z-1
//             of the same subband)
//   nbr+par   nbr x the class of the parent's gradient along the subband's axes
//   nbr+par+co  nbr+par x the class of the magnitude of the same position in the subbands
//             already coded
// --split G0,..,G9 also codes each node's details split into groups by the class of the
// parent's gradient (the nbr+par context's parent part, which a decoder has before any
// detail), one section each, against the one section (--split-run R: one class for each
// run of R details along x; --split-band: the groups by subband too).
// The adaptive models start flat in each node; "... static" models use one table per store
// (two passes: the store's counts, then each node coded with them; the table itself would
// cost a few KiB once per store, not counted), "... primed" start each node from the
// store's table scaled to a small weight and adapt.
#include <CLI/CLI.hpp>
#include <array>
#include <cmath>
#include <cstdio>
#include <algorithm>
#include <cstring>
#include <nlohmann/json.hpp>
#include <vector>

#include "storage/codec.h"
#include "storage/haar.h"
#include "storage/reconstruct.h"
#include "storage/store.h"

namespace voltree {
namespace {

constexpr int kClasses = 34;  // magnitude classes 0..33 (|d| < 2^33)

int bit_length(uint64_t v) { return v == 0 ? 0 : 64 - __builtin_clzll(v); }

// The class of a non-negative activity value, on a log scale: 0, 1, 2-3, 4-7, ... capped.
int activity_class(int64_t a, int cap) { return std::min(bit_length(static_cast<uint64_t>(a)), cap); }

// Context index layout: model-specific, at most kMaxContexts.
constexpr int kNbrClasses = 12, kParClasses = 10, kCoClasses = 8;
constexpr int kMaxContexts = 7 * kNbrClasses * kParClasses * kCoClasses;

enum Model { kOrder0, kSubband, kNbr, kNbrPar, kNbrParCo, kModels };
const char* model_name(int m) {
  static const char* n[] = {"order0", "subband", "nbr", "nbr+par", "nbr+par+co"};
  return n[m];
}

// An adaptive frequency table over `symbols` symbols per context; counts start at `init`
// (or at a prior), each coded symbol adds kInc; halved when a context's total passes kLimit.
struct Adaptive {
  static constexpr double kInc = 1.0, kLimit = 1 << 16;
  int symbols = 0;
  std::vector<double> count, total;
  void reset(int contexts, int nsym, const std::vector<double>* prior, double prior_weight) {
    symbols = nsym;
    count.assign(static_cast<size_t>(contexts) * nsym, 0.5);
    total.assign(static_cast<size_t>(contexts), 0.5 * nsym);
    if (prior == nullptr) return;
    for (int c = 0; c < contexts; ++c) {
      double t = 0;
      for (int s = 0; s < nsym; ++s) t += (*prior)[static_cast<size_t>(c) * nsym + s];
      if (t <= 0) continue;
      double sum = 0;
      for (int s = 0; s < nsym; ++s) {
        double& v = count[static_cast<size_t>(c) * nsym + s];
        v = 0.02 + prior_weight * (*prior)[static_cast<size_t>(c) * nsym + s] / t;
        sum += v;
      }
      total[static_cast<size_t>(c)] = sum;
    }
  }
  // Bits to code s in context c, then the update.
  double code(int c, int s) {
    double& n = count[static_cast<size_t>(c) * symbols + s];
    double& t = total[static_cast<size_t>(c)];
    const double bits = -std::log2(n / t);
    n += kInc;
    t += kInc;
    if (t > kLimit) {
      t = 0;
      for (int k = 0; k < symbols; ++k) t += (count[static_cast<size_t>(c) * symbols + k] *= 0.5);
    }
    return bits;
  }
};

// Bits of a static model: -log2 p from the store's counts (with a small floor).
struct Static {
  int symbols = 0;
  std::vector<double> count, total;
  void from_counts(const std::vector<double>& counts, int contexts, int nsym) {
    symbols = nsym;
    count.resize(counts.size());
    total.assign(static_cast<size_t>(contexts), 0);
    for (int c = 0; c < contexts; ++c)
      for (int s = 0; s < nsym; ++s) {
        const size_t i = static_cast<size_t>(c) * nsym + s;
        count[i] = counts[i] + 0.1;
        total[static_cast<size_t>(c)] += count[i];
      }
  }
  double code(int c, int s) const {
    return -std::log2(count[static_cast<size_t>(c) * symbols + s] / total[static_cast<size_t>(c)]);
  }
};

struct NodeDetails {
  int64_t h = 0;                      // octant side (b/2, cubic blocks assumed per axis)
  Dims3 o;                            // octant dims
  std::array<std::vector<int64_t>, 8> band;  // 0: low-pass (the parent's voxels), 1..7 details
};

// The context of coefficient k (x fastest in the octant) of subband b, per model.
int context(const NodeDetails& nd, int b, int64_t i, int64_t j, int64_t k, int model) {
  const Dims3& o = nd.o;
  const auto at = [&](int band, int64_t x, int64_t y, int64_t z) {
    return nd.band[band][static_cast<size_t>((z * o.y + y) * o.x + x)];
  };
  if (model == kOrder0) return 0;
  const int sb = b - 1;
  if (model == kSubband) return sb;
  int64_t nbr = 0;
  if (i > 0) nbr += std::llabs(at(b, i - 1, j, k));
  if (j > 0) nbr += std::llabs(at(b, i, j - 1, k));
  if (k > 0) nbr += std::llabs(at(b, i, j, k - 1));
  if (i > 0 && j > 0) nbr += std::llabs(at(b, i - 1, j - 1, k)) / 2;
  const int nc = activity_class(nbr, kNbrClasses - 1);
  if (model == kNbr) return sb * kNbrClasses + nc;
  // The parent's gradient along the axes whose detail this subband holds.
  int64_t par = 0;
  const int64_t idx[3] = {i, j, k};
  const int64_t dims[3] = {o.x, o.y, o.z};
  for (int a = 0; a < 3; ++a) {
    if (!(b & (1 << a))) continue;
    int64_t lo[3] = {i, j, k}, hi[3] = {i, j, k};
    lo[a] = std::max<int64_t>(idx[a] - 1, 0);
    hi[a] = std::min<int64_t>(idx[a] + 1, dims[a] - 1);
    par += std::llabs(at(0, hi[0], hi[1], hi[2]) - at(0, lo[0], lo[1], lo[2]));
  }
  const int pc = activity_class(par, kParClasses - 1);
  if (model == kNbrPar) return (sb * kNbrClasses + nc) * kParClasses + pc;
  int64_t co = 0;
  for (int p = 1; p < b; ++p) co += std::llabs(at(p, i, j, k));
  const int cc = b == 1 ? 0 : std::min(activity_class(co, kCoClasses - 2) + 1, kCoClasses - 1);
  return ((sb * kNbrClasses + nc) * kParClasses + pc) * kCoClasses + cc;
}

int model_contexts(int model) {
  switch (model) {
    case kOrder0: return 1;
    case kSubband: return 7;
    case kNbr: return 7 * kNbrClasses;
    case kNbrPar: return 7 * kNbrClasses * kParClasses;
    default: return kMaxContexts;
  }
}

// The node's lifted interior: details per subband and the low-pass.
template <typename T>
void lift_node(const Layout& L, const void* block, NodeDetails* nd) {
  const Dims3 b = L.block();
  const Dims3 a = L.apron_dims();
  std::vector<int64_t> v(static_cast<size_t>(b.count())), tmp(v.size());
  const T* src = static_cast<const T*>(block);
  for (int64_t z = 0; z < b.z; ++z)
    for (int64_t y = 0; y < b.y; ++y)
      for (int64_t x = 0; x < b.x; ++x)
        v[static_cast<size_t>((z * b.y + y) * b.x + x)] =
            static_cast<int64_t>(src[((z + 1) * a.y + (y + 1)) * a.x + (x + 1)]);
  haar_forward<int64_t>(v.data(), b, tmp.data());
  nd->o = {b.x / 2, b.y / 2, b.z / 2};
  for (int band = 0; band < 8; ++band) {
    auto& out = nd->band[band];
    out.resize(static_cast<size_t>(nd->o.count()));
    const int64_t ox = (band & 1) ? nd->o.x : 0, oy = (band & 2) ? nd->o.y : 0, oz = (band & 4) ? nd->o.z : 0;
    size_t n = 0;
    for (int64_t z = 0; z < nd->o.z; ++z)
      for (int64_t y = 0; y < nd->o.y; ++y)
        for (int64_t x = 0; x < nd->o.x; ++x)
          out[n++] = v[static_cast<size_t>(((z + oz) * b.y + (y + oy)) * b.x + (x + ox))];
  }
}

// S+P-style prediction (Said & Pearlman 1996, in 3-D): subband b's detail along its highest
// axis a is about minus the slope of the band without that axis (b - 2^a, decoded before b;
// for a one-axis band the low-pass, i.e. the parent's voxels) times one voxel: the S
// transform's h = v(2i) - v(2i+1), and band values i - 1 and i + 1 lie 4 voxels apart.
// mode 1: -(S(i+1) - S(i-1)) / 4; mode 2: 3/16 of it. One-sided at the octant's edges.
// The residual replaces the detail; the decoder adds the prediction back.
void predict_bands(NodeDetails* nd, int mode) {
  if (mode == 0) return;
  const Dims3 o = nd->o;
  const int64_t dims[3] = {o.x, o.y, o.z};
  std::array<std::vector<int64_t>, 8> out = nd->band;
  for (int b = 1; b < 8; ++b) {
    // modes 1, 2: the highest axis of b; mode 3: the lowest (then every source but the
    // low-pass of band 4 lies in the same z plane, which a plane-by-plane decoder has).
    const int a = mode == 3 ? __builtin_ctz(static_cast<unsigned>(b)) : (b >= 4 ? 2 : (b >= 2 ? 1 : 0));
    const auto& src = nd->band[b - (1 << a)];
    const int64_t step = a == 0 ? 1 : (a == 1 ? o.x : o.x * o.y);
    for (int64_t k = 0; k < o.z; ++k)
      for (int64_t j = 0; j < o.y; ++j)
        for (int64_t i = 0; i < o.x; ++i) {
          const int64_t idx[3] = {i, j, k};
          const size_t at = static_cast<size_t>((k * o.y + j) * o.x + i);
          const int64_t lo = idx[a] > 0 ? -1 : 0, hi = idx[a] + 1 < dims[a] ? 1 : 0;
          if (hi == lo) continue;
          const int64_t diff = src[static_cast<size_t>(static_cast<int64_t>(at) + hi * step)] -
                               src[static_cast<size_t>(static_cast<int64_t>(at) + lo * step)];
          // diff spans 4 voxels (2 when one-sided): per voxel diff/4 (diff/2).
          const int64_t scaled = (hi - lo == 2) ? diff : 2 * diff;
          const int64_t p = mode == 2 ? ((3 * scaled) >> 4) : (scaled >> 2);
          out[static_cast<size_t>(b)][at] = nd->band[b][at] + p;  // d - (-p)
        }
  }
  nd->band = std::move(out);
}

struct Totals {
  double stored_bytes = 0, section_bytes = 0, split_bytes = 0;  // section: encode_section of the (residual) details
  int64_t nodes = 0, coefficients = 0;
  std::array<double, kModels> adaptive{}, primed{}, fixed{};
};

class Walk {
 public:
  Walk(const Store& store, const Reconstructor& rec, int predict)
      : store_(store), rec_(rec), predict_(predict) {
    bufs_.resize(static_cast<size_t>(store.layout().levels()));
    for (auto& b : bufs_) b.resize(rec.block_bytes());
  }
  // pass 0: count the store's statistics per model; pass 1: code every node.
  Status run(int pass) {
    pass_ = pass;
    if (pass == 0) {
      for (int m = 0; m < kModels; ++m) {
        cls_counts_[m].assign(static_cast<size_t>(model_contexts(m)) * kClasses, 0);
        bit_counts_[m].assign(static_cast<size_t>(model_contexts(m)) * kClasses * 2, 0);
      }
    } else {
      for (int m = 0; m < kModels; ++m) {
        cls_static_[m].from_counts(cls_counts_[m], model_contexts(m), kClasses);
        bit_static_[m].from_counts(bit_counts_[m], model_contexts(m) * kClasses, 2);
      }
    }
    return visit(store_.layout().root(), nullptr);
  }
  const Totals& totals() const { return t_; }

 private:
  Status visit(NodeId n, const void* parent) {
    void* out = bufs_[static_cast<size_t>(n.level())].data();
    RETURN_IF_ERROR(rec_.from_parent(n, parent, out));
    if (n.level() > 0) RETURN_IF_ERROR(measure(n, out));
    if (store_.layout().is_leaf(n)) return Status::Ok();
    NodeId kids[8];
    const int k = store_.layout().children(n, kids);
    for (int i = 0; i < k; ++i) RETURN_IF_ERROR(visit(kids[i], out));
    return Status::Ok();
  }

  Status measure(NodeId n, const void* block) {
    ASSIGN_OR_RETURN(NodeRecord rec, store_.node(n));
    if (rec.is_constant()) return Status::Ok();
    ASSIGN_OR_RETURN(std::string coef, store_.coefficients(n));
    NodeDetails nd;
    switch (store_.meta().dtype) {
      case DataType::kU8: lift_node<uint8_t>(store_.layout(), block, &nd); break;
      case DataType::kI8: lift_node<int8_t>(store_.layout(), block, &nd); break;
      case DataType::kU16: lift_node<uint16_t>(store_.layout(), block, &nd); break;
      case DataType::kI16: lift_node<int16_t>(store_.layout(), block, &nd); break;
      case DataType::kU32: lift_node<uint32_t>(store_.layout(), block, &nd); break;
      case DataType::kI32: lift_node<int32_t>(store_.layout(), block, &nd); break;
      default: return Status::InvalidArgument("integer stores only");
    }
    predict_bands(&nd, predict_);
    if (pass_ == 1) {
      t_.stored_bytes += static_cast<double>(coef.size());
      ++t_.nodes;
      std::vector<int64_t> all;
      for (int b = 1; b < 8; ++b) all.insert(all.end(), nd.band[b].begin(), nd.band[b].end());
      std::string sec;
      encode_section(all.data(), all.size(), 1, &sec);
      t_.section_bytes += static_cast<double>(sec.size());
      if (!split_.empty()) {
        // The same values split into groups by a context the decoder has before it
        // decodes any of them (the parent's gradient class, and the subband), each
        // group one section: what context-split zstd sections would cost.
        const int groups = *std::max_element(split_.begin(), split_.end()) + 1;
        std::vector<std::vector<int64_t>> g(static_cast<size_t>(groups * (split_band_ ? 7 : 1)));
        const Dims3& o = nd.o;
        for (int b = 1; b < 8; ++b)
          for (int64_t k = 0; k < o.z; ++k)
            for (int64_t j = 0; j < o.y; ++j)
              for (int64_t i = 0; i < o.x; ++i) {
                int c = context(nd, b, i, j, k, kNbrPar) % kParClasses;
                if (run_ > 1) {
                  // One class for a run of run_ details along x (the mean of theirs): the
                  // groups then hold runs a decoder copies whole.
                  const int64_t i0 = i / run_ * run_, i1 = std::min<int64_t>(i0 + run_, o.x);
                  int sum = 0;
                  for (int64_t x = i0; x < i1; ++x) sum += context(nd, b, x, j, k, kNbrPar) % kParClasses;
                  c = static_cast<int>((sum + (i1 - i0) / 2) / (i1 - i0));
                }
                const int grp = split_[static_cast<size_t>(c)] + (split_band_ ? (b - 1) * groups : 0);
                g[static_cast<size_t>(grp)].push_back(nd.band[b][static_cast<size_t>((k * o.y + j) * o.x + i)]);
              }
        for (const auto& v : g) {
          if (v.empty()) continue;
          std::string gs;
          encode_section(v.data(), v.size(), 1, &gs);
          t_.split_bytes += static_cast<double>(gs.size());
        }
      }
    }
    for (int m = 0; m < (models_ ? kModels : 0); ++m) {
      Adaptive ca, ba, cp, bp;
      if (pass_ == 1) {
        ca.reset(model_contexts(m), kClasses, nullptr, 0);
        ba.reset(model_contexts(m) * kClasses, 2, nullptr, 0);
        cp.reset(model_contexts(m), kClasses, &cls_counts_[m], 24);
        bp.reset(model_contexts(m) * kClasses, 2, &bit_counts_[m], 8);
      }
      const Dims3& o = nd.o;
      for (int b = 1; b < 8; ++b)
        for (int64_t k = 0; k < o.z; ++k)
          for (int64_t j = 0; j < o.y; ++j)
            for (int64_t i = 0; i < o.x; ++i) {
              const int64_t d = nd.band[b][static_cast<size_t>((k * o.y + j) * o.x + i)];
              const uint64_t mag = static_cast<uint64_t>(std::llabs(d));
              const int c = bit_length(mag);
              const int ctx = context(nd, b, i, j, k, m);
              const int second = c >= 2 ? static_cast<int>((mag >> (c - 2)) & 1) : 0;
              if (pass_ == 0) {
                cls_counts_[m][static_cast<size_t>(ctx) * kClasses + c] += 1;
                if (c >= 2) bit_counts_[m][(static_cast<size_t>(ctx) * kClasses + c) * 2 + second] += 1;
                continue;
              }
              const double raw = (c >= 2 ? c - 2 : 0) + (c > 0 ? 1 : 0);
              double a = ca.code(ctx, c) + raw, p = cp.code(ctx, c) + raw,
                     s = cls_static_[m].code(ctx, c) + raw;
              if (c >= 2) {
                const int bc = ctx * kClasses + c;
                a += ba.code(bc, second);
                p += bp.code(bc, second);
                s += bit_static_[m].code(bc, second);
              }
              t_.adaptive[m] += a;
              t_.primed[m] += p;
              t_.fixed[m] += s;
              if (m == 0) ++t_.coefficients;
            }
    }
    return Status::Ok();
  }

  const Store& store_;
  const Reconstructor& rec_;
  std::vector<std::vector<char>> bufs_;
  int pass_ = 0;
  int predict_ = 0;
 public:
  bool models_ = true;
  std::vector<int> split_;  // parent-gradient class -> group (empty: no split measured)
  bool split_band_ = false;
  int64_t run_ = 1;
 private:
  std::array<std::vector<double>, kModels> cls_counts_, bit_counts_;
  std::array<Static, kModels> cls_static_, bit_static_;
  Totals t_;
};

int run(const std::string& path, bool json, int predict, bool models, const std::vector<int>& split,
        bool split_band, int run) {
  auto opened = Store::Open(path);
  if (!opened.ok()) {
    std::fprintf(stderr, "%s\n", opened.status().ToString().c_str());
    return 1;
  }
  const Store& store = **opened;
  Reconstructor rec(store);
  Walk w(store, rec, predict);
  w.models_ = models;
  w.split_ = split;
  w.split_band_ = split_band;
  w.run_ = run;
  for (int pass = 0; pass < 2; ++pass) {
    Status s = w.run(pass);
    if (!s.ok()) {
      std::fprintf(stderr, "%s\n", s.ToString().c_str());
      return 1;
    }
  }
  const Totals& t = w.totals();
  const double raw = static_cast<double>(store.meta().raw_bytes);
  if (json) {
    nlohmann::json j{{"store", path}, {"raw_bytes", raw}, {"nodes", t.nodes},
                     {"coefficients", t.coefficients}, {"stored_bytes", t.stored_bytes},
                     {"predict", predict}, {"section_bytes", t.section_bytes}};
    for (int m = 0; m < kModels; ++m)
      j["models"][model_name(m)] = {{"adaptive_bytes", t.adaptive[m] / 8},
                                    {"primed_bytes", t.primed[m] / 8},
                                    {"static_bytes", t.fixed[m] / 8}};
    std::printf("%s\n", j.dump().c_str());
    return 0;
  }
  std::printf("%s: %lld non-constant nodes, %lld details; stored coefficients %.0f B (%.3f bits a detail, raw / stored %.2fx)\n",
              path.c_str(), static_cast<long long>(t.nodes), static_cast<long long>(t.coefficients),
              t.stored_bytes, 8 * t.stored_bytes / static_cast<double>(t.coefficients),
              raw / t.stored_bytes);
  std::printf("predict %d: the codec's section (byte planes, escapes, zstd -1) of the %s: %.0f B (%.3f of stored)\n",
              predict, predict ? "residuals" : "details", t.section_bytes, t.section_bytes / t.stored_bytes);
  if (!split.empty())
    std::printf("split by the parent's gradient class%s into groups: %.0f B (%.3f of the one section)\n",
                split_band ? " and the subband" : "", t.split_bytes, t.split_bytes / t.section_bytes);
  std::printf("%-12s | %14s %7s | %14s %7s | %14s %7s\n", "model", "adaptive B", "/stored",
              "primed B", "/stored", "static B", "/stored");
  for (int m = 0; m < kModels; ++m)
    std::printf("%-12s | %14.0f %7.3f | %14.0f %7.3f | %14.0f %7.3f\n", model_name(m),
                t.adaptive[m] / 8, t.adaptive[m] / 8 / t.stored_bytes, t.primed[m] / 8,
                t.primed[m] / 8 / t.stored_bytes, t.fixed[m] / 8, t.fixed[m] / 8 / t.stored_bytes);
  return 0;
}

}  // namespace
}  // namespace voltree

int main(int argc, char** argv) {
  CLI::App app{"Ideal code length of the detail coefficients under context models (issue 19 item 4)"};
  std::string store;
  bool json = false;
  int predict = 0;
  bool no_models = false;
  app.add_flag("--no-models", no_models, "only the codec's section bytes");
  app.add_option("--predict", predict, "0: the details; 1: S+P residuals (slope / 4, highest axis); 2: 3/16 of the slope; 3: slope / 4, lowest axis")
      ->check(CLI::Range(0, 3));
  app.add_option("STORE", store, "a voltree store")->required();
  app.add_flag("--json", json, "one JSON object");
  std::vector<int> split;
  bool split_band = false;
  app.add_option("--split", split,
                 "also code the details split into groups, one section each: the group of each "
                 "parent-gradient class 0..9 (e.g. 0,0,0,1,1,2,2,3,3,3)")
      ->expected(10)
      ->delimiter(',');
  app.add_flag("--split-band", split_band, "--split's groups also by subband (7 x as many)");
  int run = 1;
  app.add_option("--split-run", run, "--split's class per run of N details along x (their mean class), not per detail")
      ->check(CLI::Range(1, 64));
  CLI11_PARSE(app, argc, argv);
  return voltree::run(store, json, predict, !no_models, split, split_band, run);
}
