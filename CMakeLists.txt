cmake_minimum_required(VERSION 3.20)
project(voltree VERSION 0.1.0 LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O3 -g")

option(VOLTREE_WERROR "Treat warnings as errors (on in CI)" OFF)
# -Wno-restrict: GCC 12 at -O3 reports false positives inside std::string (GCC bug 105329).
add_compile_options(-Wall -Wextra)
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  add_compile_options(-Wno-restrict)
endif()
if(VOLTREE_WERROR)
  add_compile_options(-Werror)
endif()

find_package(PkgConfig REQUIRED)
find_package(Threads REQUIRED)
find_package(ZLIB REQUIRED)
find_package(PNG REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(spdlog REQUIRED)
find_package(CLI11 CONFIG REQUIRED)
find_package(GTest REQUIRED)
pkg_check_modules(LMDB REQUIRED IMPORTED_TARGET lmdb)
pkg_check_modules(ZSTD REQUIRED IMPORTED_TARGET libzstd)
pkg_check_modules(XXHASH REQUIRED IMPORTED_TARGET libxxhash)
pkg_check_modules(EPOXY REQUIRED IMPORTED_TARGET epoxy)
pkg_check_modules(EGL REQUIRED IMPORTED_TARGET egl)
# voltree view: the window (GLFW 3.3) and the panel (Dear ImGui; its GLFW and OpenGL 3
# backends ship as sources in libimgui-dev and are compiled into tools/).
pkg_check_modules(GLFW REQUIRED IMPORTED_TARGET glfw3)
pkg_check_modules(IMGUI REQUIRED IMPORTED_TARGET imgui)
find_package(Boost 1.74 REQUIRED)
# DICOM series (storage/reader_dicom.cc): GDCM decodes every transfer syntax scanners write.
find_package(GDCM REQUIRED)
# TIFF stacks (storage/reader_tiff.cc).
find_package(TIFF REQUIRED)
# nifti2_io reads NIfTI-1 and NIfTI-2 headers (libnifti2-dev).
find_path(NIFTI_INCLUDE_DIR nifti2_io.h PATH_SUFFIXES nifti REQUIRED)
find_library(NIFTI2_LIBRARY nifti2 REQUIRED)
find_library(ZNZ_LIBRARY znz REQUIRED)

include_directories(${CMAKE_SOURCE_DIR})

# make fuzz (fuzz/): clang's libFuzzer; every object instrumented for it, ASan and UBSan.
option(VOLTREE_FUZZ "Build the libFuzzer targets in fuzz/ (clang only)" OFF)
# make test-asan: the whole build and its tests under ASan and UBSan (GCC or clang).
option(VOLTREE_SANITIZE "Build with -fsanitize=address,undefined" OFF)
option(VOLTREE_TSAN "Build with -fsanitize=thread (make test-tsan)" OFF)
if(VOLTREE_TSAN AND (VOLTREE_SANITIZE OR VOLTREE_FUZZ))
  message(FATAL_ERROR "VOLTREE_TSAN does not combine with VOLTREE_SANITIZE or VOLTREE_FUZZ (one runtime per program)")
endif()
if(VOLTREE_TSAN)
  set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O1 -g1")
  add_compile_options(-fsanitize=thread -fno-omit-frame-pointer)
  # The slots' seqlock (daemon/segment.cc, storage/block_source.h, the client's lease) orders
  # its generation loads against the voxel reads with fences, which ThreadSanitizer does not
  # model (GCC: -Wtsan, fatal under -Werror). The seqlock is between processes (voltreed and
  # a viewer), and ThreadSanitizer sees one process at a time.
  if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    add_compile_options(-Wno-tsan)
  endif()
  add_link_options(-fsanitize=thread)
endif()
if(VOLTREE_FUZZ)
  add_compile_options(-fsanitize=fuzzer-no-link)
endif()
if(VOLTREE_SANITIZE)
  # -O1: a third of -O3's compile time, and ASan's reports keep their frames. -g1 (line
  # tables): the reports name file and line, at a fraction of full debug info's compile time.
  set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O1 -g1")
endif()
if((VOLTREE_SANITIZE OR VOLTREE_TSAN) AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  # GCC 12 with -fsanitize at -O1 calls std::regex's std::function maybe uninitialized
  # (tools/cmd_warm.cc, tests/integration/cli_test.cc): a false positive of the
  # instrumentation, fatal under -Werror. The -O3 build keeps the warning.
  add_compile_options(-Wno-maybe-uninitialized)
endif()
if(VOLTREE_FUZZ OR VOLTREE_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

enable_testing()
include(GoogleTest)

foreach(dir storage cli client daemon render tools mpi bench tests)
  add_subdirectory(${dir})
endforeach()
if(VOLTREE_FUZZ)
  add_subdirectory(fuzz)
endif()
