file(GLOB STORAGE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_library(voltree_storage STATIC ${STORAGE_SOURCES})
target_include_directories(voltree_storage PRIVATE ${NIFTI_INCLUDE_DIR})
target_link_libraries(voltree_storage
  PUBLIC Threads::Threads nlohmann_json::nlohmann_json
  PRIVATE PkgConfig::LMDB PkgConfig::ZSTD PkgConfig::XXHASH ZLIB::ZLIB
          ${NIFTI2_LIBRARY} ${ZNZ_LIBRARY} gdcmMSFF TIFF::TIFF m)
