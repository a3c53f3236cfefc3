// A DICOM file's element structure, checked before GDCM reads it.
//
// GDCM allocates (and zero-fills) an element's declared length before it reads the value:
// a 300-byte file that declares 1.78 GB made it allocate 1.78 GB (fuzz_readers), and a
// folder import hands GDCM every file of the folder. This walk reads tags and lengths only,
// in the file's transfer syntax (implicit or explicit VR, little or big endian, deflated),
// skips the values, and descends into sequences, items and encapsulated pixel data. It
// fails on a length larger than what is left of the file or of the enclosing item, an
// unterminated sequence or item, a truncated element, or nesting deeper than 64. A file
// that passes holds no element GDCM could size beyond the file (beyond its inflated
// dataset, for a deflated one, which is bounded to 1 GiB).
#pragma once

#include <cstdint>
#include <string>

#include "storage/status.h"

namespace voltree::reader {

struct DicomStructure {
  bool preamble = false;        // 128 bytes and "DICM" (Part 10); else a bare data set
  std::string transfer_syntax;  // from (0002,0010); empty for a bare data set
  int64_t elements = 0;         // every element walked, nested ones included
};

// kCorruption names the element and the numbers; kIoError when the file cannot be read.
Result<DicomStructure> check_dicom_structure(const std::string& path);

}  // namespace voltree::reader
