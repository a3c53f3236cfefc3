file(GLOB STORAGE_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/*.cc)
add_library(voltree_storage STATIC ${STORAGE_SOURCES})
# Position-independent: the DICOM module below links it too.
set_target_properties(voltree_storage PROPERTIES POSITION_INDEPENDENT_CODE ON)
target_include_directories(voltree_storage PRIVATE ${NIFTI_INCLUDE_DIR})
target_link_libraries(voltree_storage
  PUBLIC Threads::Threads nlohmann_json::nlohmann_json
  PRIVATE PkgConfig::LMDB PkgConfig::ZSTD PkgConfig::XXHASH ZLIB::ZLIB
          ${NIFTI2_LIBRARY} ${ZNZ_LIBRARY} TIFF::TIFF ${CMAKE_DL_LIBS} m)

# The DICOM reader (GDCM) as a module loaded on the first DICOM input
# (reader_dicom_loader.cc): GDCM linked into a program costs ~70 ms at every start. It has
# its own copy of the storage code it calls and exports one symbol.
add_library(voltree_dicom MODULE dicom/reader_dicom.cc)
set_target_properties(voltree_dicom PROPERTIES PREFIX "lib" CXX_VISIBILITY_PRESET hidden
                                               VISIBILITY_INLINES_HIDDEN ON)
target_link_libraries(voltree_dicom PRIVATE voltree_storage gdcmMSFF)
target_link_options(voltree_dicom PRIVATE -Wl,--exclude-libs,ALL)
# Every symbol resolved at link time, except where clang's sanitizers instrument the module:
# their runtime lives in the program that loads it (make fuzz), not in a shared library.
if(NOT (CMAKE_CXX_COMPILER_ID MATCHES "Clang" AND (VOLTREE_FUZZ OR VOLTREE_SANITIZE OR VOLTREE_TSAN)))
  target_link_options(voltree_dicom PRIVATE -Wl,--no-undefined)
endif()
target_compile_definitions(voltree_storage PRIVATE VOLTREE_DICOM_MODULE="$<TARGET_FILE:voltree_dicom>")
