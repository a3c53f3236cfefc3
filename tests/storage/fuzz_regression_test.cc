// Hostile values on the paths the fuzz targets run (fuzz/, `make fuzz`), each a test of
// the real decoder: the value must give an error, quickly, and nothing else. A finding of
// the fuzzers gets its input here.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "storage/layout.h"
#include "storage/store.h"
#include "tests/storage/storage_test_util.h"

namespace voltree {
namespace {

// A real store's meta, as JSON, with one field replaced.
std::string meta_with(const std::string& key, const nlohmann::json& value) {
  StoreMeta m;
  m.dims = {256, 256, 108};
  m.block = {32, 32, 32};
  m.dtype = DataType::kI16;
  m.levels = Layout(m.dims, m.block).levels();
  nlohmann::json j = nlohmann::json::parse(store_meta_to_json(m));
  j[key] = value;
  return j.dump();
}

// The path fuzz_store_values runs: Store::Open builds a Layout from the meta's dims and block; block 0
// looped forever there, odd or huge sides and negative dims broke its arithmetic.
TEST(FuzzRegression, AMetaWithAnImpossibleGeometryIsCorruption) {
  StoreMeta ok;
  ASSERT_TRUE(store_meta_from_json(meta_with("levels", 4), &ok).ok());
  ASSERT_EQ(Layout(ok.dims, ok.block).levels(), ok.levels);
  for (const auto& [key, value] : std::vector<std::pair<std::string, nlohmann::json>>{
           {"block", {0, 0, 0}},
           {"block", {31, 32, 32}},
           {"block", {1024, 32, 32}},
           {"block", {-2, 32, 32}},
           {"dims", {0, 256, 108}},
           {"dims", {-1, 256, 108}},
           {"dims", {int64_t{1} << 40, 256, 108}},
           {"dims", {int64_t{1} << 22, int64_t{1} << 22, int64_t{1} << 22}},
           {"levels", 0},
           {"levels", 99},
       }) {
    StoreMeta m;
    Status s = store_meta_from_json(meta_with(key, value), &m);
    EXPECT_TRUE(s.IsCorruption()) << key << " " << value.dump() << ": " << s.ToString();
  }
}

}  // namespace
}  // namespace voltree
