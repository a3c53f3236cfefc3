// voltree import: a volume file -> a wavelet-tree store (store.h), out of core.
//
// Pass 1 streams the input once and writes the lower-resolution levels (the Haar low-pass
// of each level, exactly what the parents hold) to temporary raw files beside the store,
// gathering min/max and the value histogram for quantisation. Pass 2 walks every level in
// slabs of one block row of planes (plus the apron), lifts each block, codes its details,
// and builds its histogram, its correspondence table with its parent and its data-space
// errors. Peak memory is two slabs and one slab of results, bounded by memory_limit.
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#include "storage/quantizer.h"
#include "storage/status.h"
#include "storage/store.h"
#include "storage/volume_reader.h"

namespace voltree {

struct ImportProgress {
  const char* phase;  // "levels", "blocks", "finish"
  int64_t done, total;
};

struct ImportOptions {
  Dims3 block{32, 32, 32};       // voxels per node (even on every axis)
  double threshold = 0;          // |detail| <= threshold -> 0; 0 = lossless
  Quantizer::Mode quantize = Quantizer::Mode::kUniform;  // non-u8 data, tables only
  // 1..22. 1 (zstd's fast strategy, minMatch 7 as set in codec.cc) against 3, same run
  // (docs/bench/storage.md): the same ratio on the CT (2.7188 vs 2.7191) and slightly
  // better on 8-bit data (noise 512^3 2.561 vs 2.545), 6-20% less import CPU on the 8-bit
  // sets, decode within noise.
  int zstd_level = 1;
  size_t memory_limit = size_t{1} << 30;  // the import fails fast if slabs need more
  // memory_limit is a default, not the user's bound: raised to what one slab needs, up to
  // half of the machine's RAM (a 4096^3 volume needs ~2 GiB of slabs).
  bool memory_limit_grows = false;
  int threads = 0;               // 0 = hardware threads
  bool overwrite = false;        // replace an existing store
  // Store each node's apron too (format 2): 18% more bytes on the CT, and a cut's blocks
  // rebuild without their neighbours. Default: format 4, the apron assembled at rebuild.
  bool store_apron = false;
  std::string source_name;       // recorded in the meta (the input file)
  std::function<void(const ImportProgress&)> progress;  // called from the import thread
};

struct ImportReport {
  StoreMeta meta;
  double seconds = 0;
  size_t peak_slab_bytes = 0;  // the memory the slabs needed
  // Lossy mode only (threshold > 0): the error of the full-resolution reconstruction
  // against the input, measured after the build by rebuilding every leaf.
  bool lossy = false;
  double max_abs_error = 0, rmse = 0, psnr_db = 0;
  // The reader's warnings (VolumeInfo::warnings): the import went on with a fallback.
  std::vector<std::string> warnings;
};

// Opens the input anew for each pass (readers stream and cannot rewind).
using ReaderFactory = std::function<Result<std::unique_ptr<VolumeReader>>()>;

// Builds the store at `out`. On any failure nothing is left at `out` that opens as a store.
// Refuses (InvalidArgument) an `out` that is, or holds, one of the input's files, and an
// existing `out` that is not a store (StoreWriter::Create). f32 voxels that are not finite
// are stored bit-exactly and counted (StoreMeta::nonfinite_voxels); every summary is over
// the finite voxels.
Status import_volume(const ReaderFactory& open_input, const std::string& out,
                     const ImportOptions& options, ImportReport* report);

// What import_volume checks before it builds anything: the options (block shape, zstd
// level, threshold), and with the input's info, that the output is not an input, the
// scaling is usable and the tree fits NodeId. InvalidArgument naming the problem.
Status check_import_options(const ImportOptions& options);
// The memory an import of a `dims` volume of `dtype` needs (a slab of blocks and the level
// windows), or ResourceExhausted naming --memory when it needs more than options allow.
// The import checks it before any work; a caller with a costly input to open (a synth:
// volume) checks it before opening.
Result<size_t> check_import_memory(const Dims3& dims, DataType dtype, const ImportOptions& options);
Status check_import(const ImportOptions& options, const VolumeInfo& info, const std::string& out);

}  // namespace voltree
