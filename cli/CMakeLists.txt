# The command-line conventions shared by `voltree` and `voltreed` (cli.h).
add_library(voltree_cli STATIC cli.cc)
target_compile_definitions(voltree_cli PRIVATE VOLTREE_VERSION="${PROJECT_VERSION}")
target_link_libraries(voltree_cli PUBLIC CLI11::CLI11 PRIVATE voltree_storage)
