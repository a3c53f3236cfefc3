// The correspondence tables of store format 5, coded by context modelling with an
// adaptive binary range coder (docs/FORMAT.md "Summary tables").
//
// A table's cells are walked diagonal by diagonal (d = child - parent from its smallest to
// its largest non-empty one), each diagonal in increasing parent value, over the box of
// parents and diagonals that holds every non-zero cell, and only until the last non-zero
// cell (their number is in the header). Each count is coded as: non-zero?, then its bit
// length in unary, then the bits below the leading one (the top two modelled, the rest
// near-uniform). The context of a cell is the size of the counts already coded around it
// (the cell before it on its diagonal, and the cells beside it on the diagonal before):
// the tables are smooth along and across the diagonals, so the coder learns where the mass
// is. zstd over (zero-run, count) varints (formats 2-4) sees bytes, not this structure:
// on the MRI the tables take 28% fewer bytes this way (docs/FORMAT.md).
//
//   byte 0       coding version (1)
//   varint       K: non-zero cells (0: nothing follows)
//   6 bytes      the box: u8 parent min, u8 parent max, u16 LE diagonal min + 255, max + 255
//   range-coded  the counts (storage/table_coder.cc)
#pragma once

#include <string>
#include <string_view>
#include <vector>

#include "storage/status.h"
#include "storage/summary_tables.h"

namespace voltree {

std::string corr_table_encode(const CorrTable& table);
// The same from a dense 256x256 table `dense[parent * 256 + child]` whose non-zero cells
// are `touched` (each once), which are cleared to 0 for the next table.
std::string corr_table_encode_touched(uint32_t* dense, const std::vector<int>& touched);
// Entries in zigzag order (summary_tables.h), as zigzag_rle_decode gives them.
// Errors: Corruption (a value that does not decode to a table).
Status corr_table_decode(std::string_view coded, CorrTable* out);

}  // namespace voltree
