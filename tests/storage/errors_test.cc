// The multiresolution errors (storage/errors.h): the summary-table computation against a
// direct voxel-by-voxel evaluation of Eqns 1 and 6-10, on tables built in memory and on
// real stores (the CT sample and a synthetic volume) against the reference of
// storage/errors_reference.h.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <random>
#include <vector>

#include "storage/colour.h"
#include "storage/errors.h"
#include "storage/errors_reference.h"
#include "storage/import.h"
#include "storage/store.h"
#include "storage/volume_reader.h"
#include "storage/layout.h"
#include "storage/quantizer.h"
#include "storage/transfer_function.h"

namespace voltree {
namespace {

// One parent-child pair as voxels: for each valid child voxel, the quantised level of the
// parent interpolated there and the child's own level.
struct PairVoxels {
  std::vector<uint8_t> parent, child;
};

// A tree whose tables come from explicit voxel lists, so that a direct evaluation can be
// compared with the table-based one.
struct MemoryTree {
  Layout layout;
  Quantizer quantizer = Quantizer::Identity();
  std::map<NodeId, double> mean;              // data units
  std::map<NodeId, PairVoxels> voxels;        // by child; the root has its own list too
  std::vector<ErrorModel::NodeTables> tables() const {
    std::vector<ErrorModel::NodeTables> out;
    for (const auto& [id, v] : voxels) {
      ErrorModel::NodeTables t;
      t.id = id;
      t.record.mean = mean.at(id);
      t.record.valid_voxels = v.child.size();
      std::map<std::pair<int, int>, uint32_t> cells;
      for (size_t k = 0; k < v.child.size(); ++k) {
        ++t.histogram.count[v.child[k]];
        if (id.level() > 0) ++cells[{v.parent[k], v.child[k]}];
      }
      for (const auto& [pc, n] : cells)
        t.correspondence.entries.push_back(
            {static_cast<uint8_t>(pc.first), static_cast<uint8_t>(pc.second), n});
      out.push_back(std::move(t));
    }
    return out;
  }
};

// 16^3 with 4^3 blocks: 3 levels, 1 + 8 + 64 nodes, 64 voxels per node.
MemoryTree make_tree(const std::function<void(NodeId, std::mt19937&, PairVoxels*, double*)>& fill) {
  MemoryTree t;
  t.layout = Layout({16, 16, 16}, {4, 4, 4});
  std::mt19937 rng(7);
  for (int l = 0; l < t.layout.levels(); ++l)
    for (NodeId id : t.layout.level_nodes(l)) {
      PairVoxels v;
      double m = 0;
      fill(id, rng, &v, &m);
      t.voxels[id] = v;
      t.mean[id] = m;
    }
  return t;
}

// Correlated random values around a per-node centre.
void random_fill(NodeId id, std::mt19937& rng, PairVoxels* v, double* mean) {
  std::uniform_int_distribution<int> centre(20, 235), jitter(-12, 12);
  const int c = centre(rng);
  double sum = 0;
  for (int k = 0; k < 64; ++k) {
    const int child = std::clamp(c + jitter(rng), 0, 255);
    const int parent = std::clamp(child + jitter(rng) / 3, 0, 255);
    v->child.push_back(static_cast<uint8_t>(child));
    v->parent.push_back(static_cast<uint8_t>(parent));
    sum += child;
  }
  *mean = sum / 64 + (id.level() == 0 ? 0.3 : 0.0);
}

TransferFunction test_tf() {
  return *TransferFunction::ParseParaView(
      R"({"RGBPoints":[0,0.1,0.1,0.6, 128,0.9,0.5,0.2, 255,1,1,0.9],
          "Points":[0,0,0.5,0, 60,0.1,0.5,0, 160,0.7,0.5,0, 255,1,0.5,0]})",
      "test");
}

// The direct evaluation: Eqns 9-10 per voxel, 7-8 as sums, 6, then Eqn 1 recursively.
struct Direct {
  std::map<NodeId, double> pair, raw;
  double top = 0;
};
Direct direct_errors(const MemoryTree& t, const TransferFunction& tf, const ErrorOptions& o) {
  // The TF as everything samples it (storage/tf_tables.h).
  const TfTables tt = TfTables::Build(tf);
  auto colour = [&](int level) {
    return opacity_weighted_luv(tt.sample(t.quantizer.level_value(level)));
  };
  Direct d;
  for (const auto& [id, v] : t.voxels) {
    if (id.level() == 0) continue;
    const NodeId p = t.layout.parent(id);
    const Luv mi = colour(t.quantizer.quantize(t.mean.at(p)));
    const Luv mj = colour(t.quantizer.quantize(t.mean.at(id)));
    double cov = 0, vi = 0, vj = 0;
    for (size_t k = 0; k < v.child.size(); ++k) {
      const double di = delta_e(colour(v.parent[k]), mi), dj = delta_e(colour(v.child[k]), mj);
      cov += di * dj;
      vi += di * di;
      vj += dj * dj;
    }
    const double n1 = static_cast<double>(v.child.size() - 1);
    cov /= n1, vi /= n1, vj /= n1;
    const double a = luv_magnitude(mi), b = luv_magnitude(mj);
    d.pair[id] = cov * (a * a + b * b + o.c1) / (2 * a * b + o.c1) *
                 (vi + vj + o.c2) / (2 * std::sqrt(vi) * std::sqrt(vj) + o.c2);
  }
  std::function<double(NodeId)> eqn1 = [&](NodeId n) {
    NodeId kids[8];
    const int k = t.layout.children(n, kids);
    double e = 0, mx = 0;
    if (k == 0) e = o.leaf_error;
    for (int i = 0; i < k; ++i) {
      e += d.pair.at(kids[i]);
      mx = std::max(mx, eqn1(kids[i]));
    }
    d.raw[n] = e + mx;
    d.top = std::max(d.top, e + mx);
    return e + mx;
  };
  eqn1(t.layout.root());
  return d;
}

double rel(double a, double b) {
  const double m = std::max(std::fabs(a), std::fabs(b));
  return m == 0 ? 0 : std::fabs(a - b) / m;
}

TEST(ColourTablesTest, DistanceTableIsSymmetricAndPacked) {
  ColourTables t;
  t.build(test_tf(), Quantizer::Identity());
  ASSERT_EQ(t.d.size(), 65536u);
  for (int x = 0; x < 256; x += 17)
    for (int y = 0; y < 256; y += 13) {
      EXPECT_EQ(t.row(x)[y], t.row(y)[x]);
      EXPECT_EQ(t.row(x)[y], delta_e(t.f[x], t.f[y]));
    }
  EXPECT_EQ(ColourTables::pair_index(0, 1), 0);
  EXPECT_EQ(ColourTables::pair_index(0, 255), 254);
  EXPECT_EQ(ColourTables::pair_index(1, 2), 255);
  EXPECT_EQ(ColourTables::pair_index(254, 255), 32639);  // 32640 pairs
  const double* before = t.d.data();
  t.build(*TransferFunction::Preset("mri"), Quantizer::Identity());
  EXPECT_EQ(t.d.data(), before) << "rebuilding must not reallocate";
}

TEST(ErrorModelTest, TablesEqualDirectVoxelEvaluation) {
  const MemoryTree t = make_tree(random_fill);
  auto model = ErrorModel::FromTables(t.layout, t.quantizer, t.tables());
  ASSERT_TRUE(model.ok()) << model.status().ToString();
  ASSERT_EQ(model->node_count(), 73);
  const TransferFunction tf = test_tf();
  const NodeErrors e = model->compute(tf, ErrorMetric::kImage);
  const Direct d = direct_errors(t, tf, model->options());
  const TfTables tt = TfTables::Build(tf);
  ASSERT_GT(d.top, 1.0);
  double max_rel = 0;
  for (int64_t i = 0; i < model->node_count(); ++i) {
    const NodeId id = model->node(i);
    EXPECT_EQ(model->index_of(id), i);
    if (id.level() > 0) {
      EXPECT_EQ(model->node(model->parent_index(i)), t.layout.parent(id));
      max_rel = std::max(max_rel, rel(e.pair_error[i], d.pair.at(id)));
      EXPECT_GT(e.pair_error[i], 0.0);
    }
    max_rel = std::max(max_rel, rel(e.raw_error[i], d.raw.at(id)));
    max_rel = std::max(max_rel, rel(e.error[i], d.raw.at(id) / d.top));
    EXPECT_GE(e.error[i], 0.0);
    EXPECT_LE(e.error[i], 1.0);
    const Luv m = opacity_weighted_luv(tt.sample(t.quantizer.quantize(t.mean.at(id))));
    EXPECT_EQ(e.emission[i], luv_magnitude(m));
    if (id.level() > 0) {
      // The histogram's emission: the mean over the node's voxels of |F(voxel)|.
      const auto& v = t.voxels.at(id).child;
      double sum = 0;
      for (int level : v) {
        sum += luv_magnitude(opacity_weighted_luv(tt.sample(t.quantizer.level_value(level))));
      }
      max_rel = std::max(max_rel, rel(e.histogram_emission[i], sum / static_cast<double>(v.size())));
    }
  }
  EXPECT_LT(max_rel, 1e-12);
  EXPECT_EQ(*std::max_element(e.error.begin(), e.error.end()), 1.0);
  EXPECT_EQ(model->index_of(NodeId::Make(2, 9, 0, 0)), -1);
}

TEST(ErrorModelTest, LuminanceAndContrastExactlyOneWhereTheyAgree) {
  // Every pair: the child's voxels are the parent's mirrored (a symmetric table), and the
  // means agree, so m̃_i = m̃_j and σ̃_i = σ̃_j.
  auto symmetric = [](NodeId, std::mt19937& rng, PairVoxels* v, double* mean) {
    std::uniform_int_distribution<int> level(40, 220);
    for (int k = 0; k < 32; ++k) {
      const int a = level(rng), b = std::clamp(a + 7, 0, 255);
      v->parent.push_back(a), v->child.push_back(b);
      v->parent.push_back(b), v->child.push_back(a);
    }
    *mean = 130;
  };
  const MemoryTree t = make_tree(symmetric);
  auto model = ErrorModel::FromTables(t.layout, t.quantizer, t.tables());
  ASSERT_TRUE(model.ok()) << model.status().ToString();
  const NodeErrors e = model->compute(test_tf(), ErrorMetric::kImage);
  for (int64_t i = 1; i < model->node_count(); ++i) {
    EXPECT_EQ(e.luminance[i], 1.0) << i;
    EXPECT_EQ(e.contrast[i], 1.0) << i;
    EXPECT_GT(e.covariance[i], 0.0);
    EXPECT_EQ(e.pair_error[i], e.covariance[i]);
  }

  // And both exceed 1 when they do not agree.
  MemoryTree u = t;
  for (auto& [id, v] : u.voxels)
    if (id.level() == 2) {
      u.mean[id] = 90;
      for (auto& c : v.child) c = static_cast<uint8_t>(std::min(255, c * 2));
    }
  auto model2 = ErrorModel::FromTables(u.layout, u.quantizer, u.tables());
  ASSERT_TRUE(model2.ok());
  const NodeErrors e2 = model2->compute(test_tf(), ErrorMetric::kImage);
  for (int64_t i = 0; i < model2->node_count(); ++i)
    if (model2->node(i).level() == 2) {
      EXPECT_GT(e2.luminance[i], 1.0);
      EXPECT_GT(e2.contrast[i], 1.0);
    }
  EXPECT_EQ(ErrorModel::image_pair_error(5, 7, 7, 11, 3, 3, {}).luminance, 1.0);
  EXPECT_EQ(ErrorModel::image_pair_error(5, 7.3, 7.3, 11, 3, 3, {}).contrast, 1.0);
}

TEST(ErrorModelTest, HiddenMaterialHasNoError) {
  // Material A at levels 10..90 fills the octant x < 8 of the volume at every level;
  // material B at 160..250 the rest. A TF that hides A (opacity 0 below 120).
  auto materials = [](NodeId id, std::mt19937& rng, PairVoxels* v, double* mean) {
    const bool a = id.level() == 2 ? id.position().x < 2 : (id.level() == 1 ? id.position().x < 1 : false);
    std::uniform_int_distribution<int> level(a ? 10 : 160, a ? 90 : 250);
    double sum = 0;
    for (int k = 0; k < 64; ++k) {
      const int c = level(rng), p = level(rng);
      v->child.push_back(static_cast<uint8_t>(c));
      v->parent.push_back(static_cast<uint8_t>(p));
      sum += c;
    }
    *mean = sum / 64;
  };
  const MemoryTree t = make_tree(materials);
  auto model = ErrorModel::FromTables(t.layout, t.quantizer, t.tables());
  ASSERT_TRUE(model.ok());
  auto hide_a = *TransferFunction::ParseParaView(
      R"({"RGBPoints":[0,1,0,0, 255,0,0,1],"Points":[0,0,0.5,0, 119,0,0.5,0, 121,0.8,0.5,0, 255,1,0.5,0]})",
      "hide-a");
  const NodeErrors e = model->compute(hide_a, ErrorMetric::kImage);
  int hidden = 0, shown = 0;
  for (int64_t i = 1; i < model->node_count(); ++i) {
    const NodeId id = model->node(i);
    const bool a = id.level() == 2 ? id.position().x < 2 : id.position().x < 1;
    if (a) {
      EXPECT_EQ(e.pair_error[i], 0.0) << id.ToString();
      EXPECT_LT(e.error[i], 1e-6) << id.ToString();
      EXPECT_EQ(e.emission[i], 0.0);
      ++hidden;
    } else {
      EXPECT_GT(e.pair_error[i], 0.0) << id.ToString();
      if (id.level() == 1) {
        EXPECT_GT(e.error[i], 0.01) << id.ToString();
      }
      ++shown;
    }
  }
  EXPECT_EQ(hidden, 4 + 32);
  EXPECT_EQ(shown, 4 + 32);
  // With A shown the same blocks have errors.
  const NodeErrors all = model->compute(test_tf(), ErrorMetric::kImage);
  for (int64_t i = 1; i < model->node_count(); ++i) EXPECT_GT(all.pair_error[i], 0.0);
}

TEST(ErrorModelTest, DataSpaceMetricsAggregateTheRecords) {
  MemoryTree t = make_tree(random_fill);
  auto tables = t.tables();
  std::mt19937 rng(3);
  std::uniform_real_distribution<double> u(0.1, 50);
  for (auto& n : tables)
    if (n.id.level() > 0) n.record.mse = u(rng), n.record.snrmse = n.record.mse / 40;
  auto model = ErrorModel::FromTables(t.layout, t.quantizer, tables);
  ASSERT_TRUE(model.ok());
  NodeErrors e;
  model->compute(test_tf(), ErrorMetric::kMse, &e);
  EXPECT_TRUE(e.covariance.empty());
  // Eqn 1 by hand at the root: Σ_j e_0j + max_j e(b_j), e(b_j) = Σ_k e_jk + C.
  double root = 0, mx = 0;
  NodeId kids[8], grand[8];
  const int k = t.layout.children(t.layout.root(), kids);
  for (int i = 0; i < k; ++i) {
    root += model->record(model->index_of(kids[i])).mse;
    double ej = model->options().leaf_error;
    const int g = t.layout.children(kids[i], grand);
    for (int q = 0; q < g; ++q) ej += model->record(model->index_of(grand[q])).mse;
    mx = std::max(mx, ej);
  }
  EXPECT_NEAR(e.raw_error[0], root + mx, 1e-9 * (root + mx));
  EXPECT_EQ(e.error[0], 1.0);
  const double* data = e.error.data();
  model->compute(test_tf(), ErrorMetric::kSnrmse, &e);
  EXPECT_EQ(e.error.data(), data) << "a second compute reuses the arrays";
  EXPECT_NEAR(e.raw_error[0], (root + mx - model->options().leaf_error) / 40 +
                                  model->options().leaf_error, 1e-9);
}

TEST(ErrorModelTest, InconsistentTablesAreCorruption) {
  const MemoryTree t = make_tree(random_fill);
  auto tables = t.tables();
  tables[5].histogram.count[tables[5].correspondence.entries[0].child] += 1;
  tables[5].record.valid_voxels += 1;
  auto model = ErrorModel::FromTables(t.layout, t.quantizer, tables);
  ASSERT_FALSE(model.ok());
  EXPECT_TRUE(model.status().IsCorruption()) << model.status().ToString();
  tables = t.tables();
  tables.pop_back();
  EXPECT_FALSE(ErrorModel::FromTables(t.layout, t.quantizer, tables).ok());
}

// --- against the voxel-by-voxel reference on real stores --------------------------------

namespace fs = std::filesystem;

// A scratch folder for this process, removed at exit (after the stores held in function
// statics below have closed: this object is constructed first, so destroyed last).
class Scratch {
 public:
  Scratch()
      : dir_(fs::temp_directory_path() / ("voltree-errors-test-" + std::to_string(::getpid()))) {}
  ~Scratch() {
    std::error_code ec;
    if (created_) fs::remove_all(dir_, ec);
  }
  const fs::path& get() {
    if (!created_) fs::create_directories(dir_);
    created_ = true;
    return dir_;
  }

 private:
  fs::path dir_;
  bool created_ = false;
};
Scratch g_scratch;
const fs::path& scratch() { return g_scratch.get(); }

std::unique_ptr<Store> import_raw(const std::string& raw, Dims3 dims, DataType type, Dims3 block,
                                  Quantizer::Mode quantize, const std::string& name) {
  RawOptions ro;
  ro.dims = dims;
  ro.dtype = type;
  ImportOptions opt;
  opt.block = block;
  opt.quantize = quantize;
  opt.threads = 2;
  opt.overwrite = true;
  ReaderFactory factory = [&]() -> Result<std::unique_ptr<VolumeReader>> {
    return open_volume(raw, ro);
  };
  const std::string out = (scratch() / name).string();
  ImportReport rep;
  const Status st = import_volume(factory, out, opt, &rep);
  EXPECT_TRUE(st.ok()) << st.ToString();
  if (!st.ok()) return nullptr;
  auto store = Store::Open(out);
  EXPECT_TRUE(store.ok()) << store.status().ToString();
  return store.ok() ? std::move(store).value() : nullptr;
}

// Writes a synthetic volume: two materials in separate halves (x < dims.x/2: material A,
// values a_lo..a_hi; the rest: B, b_lo..b_hi), each with smooth structure and noise, so
// that some blocks hold only A.
template <typename T>
std::string write_two_materials(Dims3 d, double a_lo, double a_hi, double b_lo, double b_hi,
                                const std::string& name) {
  std::vector<T> v(static_cast<size_t>(d.count()));
  std::mt19937 rng(11);
  std::uniform_real_distribution<double> noise(0, 1);
  size_t k = 0;
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x, ++k) {
        const double s = 0.5 + 0.35 * std::sin(0.31 * x + 0.17 * y) * std::cos(0.23 * z) +
                         0.15 * noise(rng);
        const bool a = x < d.x / 2;
        const double lo = a ? a_lo : b_lo, hi = a ? a_hi : b_hi;
        v[k] = static_cast<T>(std::clamp(lo + (hi - lo) * s, lo, hi));
      }
  const std::string path = (scratch() / name).string();
  std::ofstream(path, std::ios::binary)
      .write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(v.size() * sizeof(T)));
  return path;
}

// Every node: table-based == reference to `tol` relative (absolute below 1e-300).
void expect_matches_reference(const Store& store, const TransferFunction& tf, ErrorMetric metric,
                              double tol = 1e-9) {
  auto model = ErrorModel::Load(store);
  ASSERT_TRUE(model.ok()) << model.status().ToString();
  const NodeErrors e = model->compute(tf, metric);
  auto ref = reference_errors(store, tf, metric);
  ASSERT_TRUE(ref.ok()) << ref.status().ToString();
  ASSERT_EQ(static_cast<int64_t>(ref->nodes.size()), model->node_count());
  double worst = 0;
  int nonzero = 0;
  for (int64_t i = 0; i < model->node_count(); ++i) {
    const NodeId id = model->node(i);
    const ReferenceNode* r = ref->find(id);
    ASSERT_NE(r, nullptr) << id.ToString();
    const NodeRecord& rec = model->record(i);
    worst = std::max({worst, rel(e.pair_error[i], r->pair_error), rel(e.raw_error[i], r->raw_error),
                      rel(e.error[i], r->error), rel(e.emission[i], r->emission)});
    if (is_image_metric(metric) && id.level() > 0)
      worst = std::max({worst, rel(e.covariance[i], r->covariance),
                        rel(e.luminance[i], r->luminance), rel(e.contrast[i], r->contrast)});
    // The reference recomputes the data-space statistics from the voxels: the import's.
    EXPECT_LE(rel(r->mean, rec.mean), 1e-9) << id.ToString();
    if (id.level() > 0) {
      EXPECT_LE(rel(r->mse, rec.mse), 1e-9) << id.ToString();
      EXPECT_LE(rel(r->snrmse, rec.snrmse), 1e-9) << id.ToString();
    }
    if (e.pair_error[i] > 0) ++nonzero;
    EXPECT_GE(e.error[i], 0.0);
    EXPECT_LE(e.error[i], 1.0);
  }
  EXPECT_LE(worst, tol) << error_metric_name(metric);
  EXPECT_GT(nonzero, model->node_count() / 4) << "a test that cannot fail";
  EXPECT_GT(ref->voxels, 0u);
}

// The CT head imported once; null (and the calling test failed, not crashed) when the
// sample is missing — scripts/fetch-samples.sh lays it out.
const Store* ct_store() {
  static std::unique_ptr<Store> s = import_raw(
      std::string(VOLTREE_SOURCE_DIR) + "/data/samples/cranium.raw", {256, 256, 108},
      DataType::kI16, {32, 32, 32}, Quantizer::Mode::kUniform, "ct.voltree");
  return s.get();
}

TEST(ErrorsOnStores, CtImageErrorsEqualTheReference) {
  const Store* ct = ct_store();
  ASSERT_NE(ct, nullptr) << "data/samples/cranium.raw: run scripts/fetch-samples.sh";
  expect_matches_reference(*ct, *TransferFunction::Preset("ct-skin-bone"), ErrorMetric::kImage);
  expect_matches_reference(*ct, *TransferFunction::Preset("ct-bone"), ErrorMetric::kImage);
}

// Every error reading (issue 14: --error image|image-cd|image-de|mse|snrmse) against the
// voxel-by-voxel evaluation, on the CT and on a volume with partial blocks on every axis.
TEST(ErrorsOnStores, EveryErrorReadingEqualsTheReference) {
  const Store* ct = ct_store();
  ASSERT_NE(ct, nullptr) << "data/samples/cranium.raw: run scripts/fetch-samples.sh";
  const Dims3 d{75, 41, 37};
  const std::string raw = write_two_materials<uint8_t>(d, 10, 90, 140, 250, "every8.raw");
  auto synthetic = import_raw(raw, d, DataType::kU8, {8, 8, 4}, Quantizer::Mode::kUniform, "every8.voltree");
  ASSERT_NE(synthetic, nullptr);
  for (int m = 0; m < kErrorMetricCount; ++m) {
    const ErrorMetric metric = static_cast<ErrorMetric>(m);
    SCOPED_TRACE(error_metric_name(metric));
    EXPECT_EQ(parse_error_metric(error_metric_name(metric)), metric);
    expect_matches_reference(*ct, *TransferFunction::Preset("ct-skin-bone"), metric);
    expect_matches_reference(*synthetic, *TransferFunction::Preset("mri"), metric);
  }
  // The readings differ: image-cd and image-de are not Eqn 6 under another name.
  auto model = *ErrorModel::Load(*ct);
  const auto tf = *TransferFunction::Preset("ct-skin-bone");
  const NodeErrors image = model.compute(tf, ErrorMetric::kImage);
  const NodeErrors cd = model.compute(tf, ErrorMetric::kImageCd);
  const NodeErrors de = model.compute(tf, ErrorMetric::kImageDe);
  int differ_cd = 0, differ_de = 0;
  for (int64_t i = 1; i < model.node_count(); ++i) {
    if (rel(image.pair_error[i], cd.pair_error[i]) > 1e-3) ++differ_cd;
    if (rel(cd.pair_error[i], de.pair_error[i]) > 1e-3) ++differ_de;
  }
  EXPECT_GT(differ_cd, model.node_count() / 4);
  EXPECT_GT(differ_de, model.node_count() / 4);
}

TEST(ErrorsOnStores, CtDataSpaceErrorsEqualTheStoredOnes) {
  const Store* ct = ct_store();
  ASSERT_NE(ct, nullptr) << "data/samples/cranium.raw: run scripts/fetch-samples.sh";
  expect_matches_reference(*ct, *TransferFunction::Preset("ct-bone"), ErrorMetric::kMse);
  auto model = *ErrorModel::Load(*ct);
  const NodeErrors mse = model.compute(*TransferFunction::Preset("ct-bone"), ErrorMetric::kMse);
  const NodeErrors snr = model.compute(*TransferFunction::Preset("ct-bone"), ErrorMetric::kSnrmse);
  for (int64_t i = 0; i < model.node_count(); ++i) {
    EXPECT_LE(rel(mse.error[i], model.record(i).mse_error), 1e-12) << model.node(i).ToString();
    EXPECT_LE(rel(snr.error[i], model.record(i).snrmse_error), 1e-12) << model.node(i).ToString();
  }
}

TEST(ErrorsOnStores, SyntheticOddDimsEqualTheReference) {
  // u8 (identity quantisation), odd dimensions, a non-cubic block: partial blocks at the
  // edges on every axis.
  const Dims3 d{75, 41, 37};
  const std::string raw = write_two_materials<uint8_t>(d, 10, 90, 140, 250, "syn8.raw");
  auto store = import_raw(raw, d, DataType::kU8, {8, 8, 4}, Quantizer::Mode::kUniform, "syn8.voltree");
  ASSERT_NE(store, nullptr);
  EXPECT_GT(store->layout().levels(), 3);
  expect_matches_reference(*store, *TransferFunction::Preset("mri"), ErrorMetric::kImage);
  expect_matches_reference(*store, *TransferFunction::Preset("mri"), ErrorMetric::kSnrmse);
}

TEST(ErrorsOnStores, EmptyRegionsEqualTheReference) {
  // The bottom 24 slices are one value (air): the leaves of the first 16 and their parents,
  // aprons included, hold only air — empty nodes under empty parents, whose records and
  // tables the import writes in closed form; the rest has structure.
  const Dims3 d{48, 40, 64};
  const std::string raw = write_two_materials<uint8_t>(d, 10, 90, 140, 250, "air8.raw");
  {
    std::fstream f(raw, std::ios::binary | std::ios::in | std::ios::out);
    const std::vector<char> air(static_cast<size_t>(d.x * d.y * 24), 3);
    f.write(air.data(), static_cast<std::streamsize>(air.size()));
  }
  auto store = import_raw(raw, d, DataType::kU8, {8, 8, 8}, Quantizer::Mode::kUniform, "air8.voltree");
  ASSERT_NE(store, nullptr);
  int empty = 0;
  auto model = ErrorModel::Load(*store);
  ASSERT_TRUE(model.ok());
  for (int64_t i = 0; i < model->node_count(); ++i) {
    if (model->record(i).flags & NodeRecord::kConstant) ++empty;
  }
  EXPECT_GT(empty, 20);
  expect_matches_reference(*store, *TransferFunction::Preset("mri"), ErrorMetric::kImage);
  expect_matches_reference(*store, *TransferFunction::Preset("mri"), ErrorMetric::kMse);
}

TEST(ErrorsOnStores, SyntheticHistogramQuantisedEqualsTheReference) {
  const Dims3 d{40, 33, 29};
  const std::string raw = write_two_materials<uint16_t>(d, 100, 9000, 20000, 60000, "syn16.raw");
  auto store = import_raw(raw, d, DataType::kU16, {8, 8, 8}, Quantizer::Mode::kHistogram, "syn16.voltree");
  ASSERT_NE(store, nullptr);
  ASSERT_EQ(store->meta().quantizer.mode(), Quantizer::Mode::kHistogram);
  auto tf = *TransferFunction::ParseParaView(
      R"({"RGBPoints":[0,0.2,0.3,0.9, 30000,0.9,0.8,0.2, 65535,1,0.2,0.1],
          "Points":[0,0.05,0.5,0, 10000,0.3,0.5,0, 65535,0.9,0.5,0]})", "u16");
  expect_matches_reference(*store, tf, ErrorMetric::kImage);
}

// Blocks of 64³: a cell of a table counts up to 262,144 voxels, past the 65,535 an entry of
// the model holds (ErrorModel::Entry), so such cells are held in parts. Every reading still
// equals the voxel-by-voxel evaluation.
TEST(ErrorsOnStores, CountsPastSixteenBitsEqualTheReference) {
  const Dims3 d{192, 128, 128};
  std::vector<uint8_t> v(static_cast<size_t>(d.count()));
  size_t k = 0;
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x, ++k)
        v[k] = static_cast<uint8_t>(20 + 30 * (x / 24) + (y > 100 && z > 90 ? (x + y + z) % 7 : 0));
  const std::string raw = (scratch() / "slabs64.raw").string();
  std::ofstream(raw, std::ios::binary).write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(v.size()));
  auto store = import_raw(raw, d, DataType::kU8, {64, 64, 64}, Quantizer::Mode::kUniform, "slabs64.voltree");
  ASSERT_NE(store, nullptr);
  uint32_t largest = 0;
  int64_t cells = 0;
  for (int level = 1; level < store->layout().levels(); ++level) {
    for (const NodeId id : store->layout().level_nodes(level)) {
      auto t = store->correspondence(id);
      ASSERT_TRUE(t.ok()) << t.status().ToString();
      for (const CorrEntry& e : t->entries) {
        largest = std::max(largest, e.count);
        cells += e.count > 0;
      }
    }
  }
  EXPECT_GT(largest, 65535u) << "a test that cannot fail";
  auto model = ErrorModel::Load(*store);
  ASSERT_TRUE(model.ok());
  EXPECT_GT(model->entry_count(), cells);  // the cells past 65,535 in parts
  for (int m = 0; m < kErrorMetricCount; ++m) {
    SCOPED_TRACE(error_metric_name(static_cast<ErrorMetric>(m)));
    expect_matches_reference(*store, *TransferFunction::Preset("mri"), static_cast<ErrorMetric>(m));
  }
}

TEST(ErrorsOnStores, HidingAMaterialZeroesBlocksHoldingOnlyIt) {
  const Dims3 d{64, 48, 40};
  const std::string raw = write_two_materials<uint8_t>(d, 10, 90, 140, 250, "hide.raw");
  auto store = import_raw(raw, d, DataType::kU8, {8, 8, 8}, Quantizer::Mode::kUniform, "hide.voltree");
  ASSERT_NE(store, nullptr);
  auto model = *ErrorModel::Load(*store);
  // Material A (10..90) invisible; B coloured.
  auto hide_a = *TransferFunction::ParseParaView(
      R"({"RGBPoints":[0,1,0.5,0, 255,0.2,0.4,1],"Points":[0,0,0.5,0, 110,0,0.5,0, 130,0.6,0.5,0, 255,0.9,0.5,0]})",
      "hide-a");
  auto show_all = *TransferFunction::ParseParaView(
      R"({"RGBPoints":[0,1,0.5,0, 255,0.2,0.4,1],"Points":[0,0.3,0.5,0, 255,0.9,0.5,0]})", "show");
  const NodeErrors hidden = model.compute(hide_a, ErrorMetric::kImage);
  const NodeErrors shown = model.compute(show_all, ErrorMetric::kImage);
  int only_a = 0, others = 0;
  double other_max = 0;
  for (int64_t i = 1; i < model.node_count(); ++i) {
    const NodeRecord& r = model.record(i);
    if (r.max <= 90) {
      ++only_a;
      EXPECT_LT(hidden.error[i], 1e-9) << model.node(i).ToString();
      EXPECT_EQ(hidden.pair_error[i], 0.0) << model.node(i).ToString();
      EXPECT_GT(shown.pair_error[i], 0.0) << model.node(i).ToString();
    } else {
      ++others;
      other_max = std::max(other_max, hidden.error[i]);
    }
  }
  EXPECT_GT(only_a, 20);
  EXPECT_GT(others, 20);
  EXPECT_GT(other_max, 0.1);
}

}  // namespace
}  // namespace voltree
