# Reader benchmarks (issue 20): DICOM and TIFF inputs against the same bytes raw.
add_executable(voltree_bench_readers readers_bench.cc)
target_link_libraries(voltree_bench_readers PRIVATE voltree_storage gdcmMSFF TIFF::TIFF CLI11::CLI11)
add_dependencies(voltree_bench_readers voltree_dicom)  # the DICOM reader it times
add_executable(voltree_bench_codecs codec_sizes.cc)
target_link_libraries(voltree_bench_codecs PRIVATE voltree_storage gdcmMSFF CLI11::CLI11)
