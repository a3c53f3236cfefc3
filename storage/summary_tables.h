// Summary tables (docs/PAPER.md §5): a 256-bin histogram per node and a 256x256
// correspondence table per parent-child pair, with their zigzag run-length coding.
#pragma once

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "storage/status.h"

namespace voltree {

// Histogram of a node's quantised values over its valid voxels.
struct Histogram {
  std::array<uint32_t, 256> count{};
  uint64_t total() const;
};

// One non-zero cell of a correspondence table: how many child voxels have quantised value
// `child` where the parent, trilinearly interpolated at that voxel's centre and quantised,
// has value `parent`.
struct CorrEntry {
  uint8_t parent;
  uint8_t child;
  uint32_t count;
};

// A correspondence table held sparse: only its non-zero cells, in zigzag order.
struct CorrTable {
  std::vector<CorrEntry> entries;
  uint64_t total() const;
  Histogram child_marginal() const;
  Histogram parent_marginal() const;
};

// The zigzag path of Fig. 2: the main diagonal first, then the diagonals d = +1, -1, +2,
// -2, ... (child - parent = d), each walked in increasing parent value. Parent and child
// correlate, so the mass sits on the first diagonals and the zero runs are long.
// Coding: a sequence of (varint zero-run, varint count) pairs over that path; the trailing
// zeros are implied. Returns the coded bytes.
std::string zigzag_rle_encode(const CorrTable& table);
// The same bytes from a dense 256x256 table `dense[parent * 256 + child]` whose non-zero
// cells are `touched` (dense indices, each once, any order): the cells are put in path
// order through a 65536-bit set (no sort), and cleared to 0 for the next table.
std::string zigzag_rle_encode_touched(uint32_t* dense, const std::vector<int>& touched);
Status zigzag_rle_decode(const std::string& coded, CorrTable* out);

// Histograms coded the same way along 0..255 (runs of empty bins are common).
std::string histogram_encode(const Histogram& h);
Status histogram_decode(const std::string& coded, Histogram* out);

// The position of cell (parent, child) on the zigzag path, and back.
int zigzag_index(int parent, int child);
void zigzag_cell(int index, int* parent, int* child);

}  // namespace voltree

#include "storage/layout.h"
#include "storage/types.h"

namespace voltree {

// For each valid voxel of `child` (Layout::valid_tile, x fastest), its parent's value
// trilinearly interpolated at the voxel's centre: per axis the parent coordinate is
// u = (c + 0.5) / 2 - 0.5 (level coordinates), i.e. weights 1/4, 3/4 of the two nearest
// parent voxels, which the parent's apron provides (clamped at the level's edge).
// parent_voxels: the parent's voxels with apron (reconstruct.h), in `dtype`.
// The import builds the correspondence tables and data-space errors with this function;
// any reference computation must use it too.
void interpolate_parent(const Layout& layout, NodeId child, DataType dtype,
                        const void* parent_voxels, std::vector<double>* out);
// The same for the integer types of at most 16 bits, exactly, in integers: every value
// times 64 (the weights 1/4, 3/4 per axis make each one a multiple of 1/64), computed
// separably (along x, then y, then z), in 32-bit lanes. interpolate_parent's values are
// these over 64. REQUIRES: small_int_dtype(dtype) (voxel.h): not f32, f64 (not integers),
// nor u32, i32 (a value times 64 overflows the lanes; interpolate_parent takes them in
// double, where it is exact too).
void interpolate_parent_x64(const Layout& layout, NodeId child, DataType dtype,
                            const void* parent_voxels, std::vector<int32_t>* out);

}  // namespace voltree
