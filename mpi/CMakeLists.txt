# voltree-mpi (issue 18): import and render on MPI ranks. Only this directory links MPI and
# IceT; the rest of the tree does not.
#
# IceT is not packaged alone in Debian; paraview-dev ships it (libvtkIceT*-pv5.11.so and its
# headers). Its CMake package, find_package(ParaView) with the ParaView::icet target, loads
# all of VTK's configuration (and VTK-m's own FindMPI, which fails in a C++-only project),
# so the libraries and headers are found directly.
find_package(MPI REQUIRED COMPONENTS CXX)
find_path(ICET_INCLUDE_DIR IceT.h PATH_SUFFIXES paraview-5.11/vtkicet/src/include REQUIRED)
find_library(ICET_CORE_LIBRARY NAMES vtkIceTCore-pv5.11 IceTCore REQUIRED)
find_library(ICET_MPI_LIBRARY NAMES vtkIceTMPI-pv5.11 IceTMPI REQUIRED)
find_program(MPIEXEC_EXECUTABLE NAMES mpirun mpiexec REQUIRED)

add_library(voltree_mpi STATIC kd_split.cc mpi_util.cc compositor.cc import_farm.cc)
target_include_directories(voltree_mpi SYSTEM PUBLIC ${ICET_INCLUDE_DIR})
target_link_libraries(voltree_mpi PUBLIC voltree_storage MPI::MPI_CXX ${ICET_CORE_LIBRARY} ${ICET_MPI_LIBRARY}
                                  PRIVATE voltree_tool_common PkgConfig::XXHASH)

file(GLOB MPI_COMMANDS CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cmd_*.cc)
add_executable(voltree-mpi main.cc ${MPI_COMMANDS})
target_link_libraries(voltree-mpi PRIVATE voltree_mpi voltree_tool_common)
