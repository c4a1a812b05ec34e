# handover._fastarm: the compiled 1 kHz step of the lockstep simulation
# (src/handover/_fastarm.cpp); handover._fastgeom: the simulated sensors' occlusion rays
# (src/handover/_fastgeom.cpp); handover._fastcodec: the fast decoder's float32 array checks
# (_fastcodec.cpp, here rather than in the package: the simulation does not run it, so it is no
# part of the sweeps' code version).
# Built as a sub-project by ../CMakeLists.txt, which lets the install go on without it when the
# build fails; the Python package itself is src/handover.
cmake_minimum_required(VERSION 3.18...3.31)
project(handover_fastarm LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

find_package(Python 3.11 REQUIRED COMPONENTS Interpreter Development.Module)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
find_package(nanobind CONFIG REQUIRED)

# pinocchio, Eigen and Boost come from the cmeel wheels (libpinocchio, cmeel-eigen, cmeel-boost),
# each unpacked under site-packages/cmeel.prefix; `python -m cmeel cmake` lists those prefixes.
# Plain paths rather than find_package(pinocchio): its config also wants urdfdom, coal and OpenMP.
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m cmeel cmake
  OUTPUT_VARIABLE CMEEL_PREFIXES OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
string(REPLACE ":" ";" CMEEL_PREFIXES "${CMEEL_PREFIXES}")
foreach(item IN ITEMS "PINOCCHIO;pinocchio/config.hpp;include" "EIGEN;Eigen/Core;include/eigen3"
                      "BOOST;boost/version.hpp;include")
  list(GET item 0 var)
  list(GET item 1 file)
  list(GET item 2 suffix)
  find_path(${var}_INCLUDE_DIR ${file} PATHS ${CMEEL_PREFIXES} PATH_SUFFIXES ${suffix}
            NO_DEFAULT_PATH REQUIRED)
endforeach()
# boost.python (pin's binding layer) locates the C++ pinocchio::Model inside a pin.Model.
find_library(BOOST_PYTHON_LIBRARY boost_python${Python_VERSION_MAJOR}${Python_VERSION_MINOR}
             PATHS ${CMEEL_PREFIXES} PATH_SUFFIXES lib NO_DEFAULT_PATH REQUIRED)
# The algorithms precompiled in libpinocchio_default.so: the very code pin's Python bindings
# run, and a compile 5x lighter in CPU and 3x in memory than instantiating them from headers.
find_library(PINOCCHIO_LIBRARY pinocchio_default PATHS ${CMEEL_PREFIXES} PATH_SUFFIXES lib
             NO_DEFAULT_PATH REQUIRED)

# NOMINSIZE: nanobind would build the module with -Os, the whole step included.
# The source sits in the package (src/handover/_fastarm.cpp) so that the sweep's code version
# (handover.bench.runs.code_version) hashes it in editable and installed packages alike.
nanobind_add_module(_fastarm NOMINSIZE ../src/handover/_fastarm.cpp)
target_include_directories(_fastarm SYSTEM PRIVATE
  ${PINOCCHIO_INCLUDE_DIR} ${EIGEN_INCLUDE_DIR} ${BOOST_INCLUDE_DIR})
# The definitions pinocchio's own CMake config puts on its headers (its joint variant needs them).
target_compile_definitions(_fastarm PRIVATE
  BOOST_MPL_LIMIT_LIST_SIZE=30 BOOST_MPL_LIMIT_VECTOR_SIZE=30
  BOOST_MPL_CFG_NO_PREPROCESSED_HEADERS BOOST_FUSION_INVOKE_MAX_ARITY=12
  PINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION)
# numpy never fuses a*b+c, so neither may we (-march flags with FMA would). The Model and Data
# objects are shared with libpinocchio (built for baseline x86-64): keep Eigen's alignment, hence
# their layout, at its 16 bytes whatever CXXFLAGS say.
target_compile_options(_fastarm PRIVATE -ffp-contract=off)
target_compile_definitions(_fastarm PRIVATE EIGEN_MAX_ALIGN_BYTES=16 EIGEN_MAX_STATIC_ALIGN_BYTES=16)
target_link_libraries(_fastarm PRIVATE ${BOOST_PYTHON_LIBRARY} ${PINOCCHIO_LIBRARY})
# Installed as site-packages/handover/_fastarm*.so beside site-packages/cmeel.prefix/lib; the
# parent project copies the built file, so the build carries the install RPATH already.
set_target_properties(_fastarm PROPERTIES INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib"
                      BUILD_WITH_INSTALL_RPATH ON)

# The codec's checks use no pinocchio or Eigen, but are built in this sub-project, so they are
# built (and installed) only when _fastarm's requirements are found and it compiles too.
# -ffp-contract=off as above (the squares and sums in the order they are written);
# -fno-fast-math: NaN must compare false, and no flush of subnormals to zero (a CXXFLAGS
# -ffast-math would break both).
nanobind_add_module(_fastcodec NOMINSIZE _fastcodec.cpp)
target_compile_options(_fastcodec PRIVATE -ffp-contract=off -fno-fast-math)

# The simulated sensors' occlusion geometry: no pinocchio either, built here for the same reason;
# its source sits in the package, like _fastarm's, so the sweeps' code version hashes it.
nanobind_add_module(_fastgeom NOMINSIZE ../src/handover/_fastgeom.cpp)
target_compile_options(_fastgeom PRIVATE -ffp-contract=off -fno-fast-math)
