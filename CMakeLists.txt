# Builds handover._fastarm, the compiled 1 kHz arm step, handover._fastgeom, the simulated
# sensors' occlusion rays, and handover._fastcodec, the fast decoder's array checks (csrc/), for
# scikit-build-core (pyproject.toml). All are optional: without them the simulation runs the
# Python step (handover.sim.fast_arm says so once) and numpy rays, and the decoder its numpy
# checks. So the build runs as a sub-project at configure time and
# a failure there (no C++17 compiler, no Python headers, out of memory, ...) is a warning and a
# wheel without the module, unless HANDOVER_FASTARM=ON asks for it (then the failure is fatal):
#   pip install -e . -C cmake.define.HANDOVER_FASTARM=ON     (or the environment variable)
#   HANDOVER_FASTARM=OFF pip install -e .                     (skip the compile, Python step)
cmake_minimum_required(VERSION 3.18...3.31)
project(handover LANGUAGES NONE)

if(NOT DEFINED HANDOVER_FASTARM)
  if(DEFINED ENV{HANDOVER_FASTARM})
    set(HANDOVER_FASTARM "$ENV{HANDOVER_FASTARM}")
  else()
    set(HANDOVER_FASTARM AUTO)
  endif()
endif()
string(TOUPPER "${HANDOVER_FASTARM}" HANDOVER_FASTARM)
if(NOT HANDOVER_FASTARM MATCHES "^(AUTO|ON|OFF)$")
  message(FATAL_ERROR "HANDOVER_FASTARM=${HANDOVER_FASTARM} is unknown; valid: AUTO, ON, OFF")
endif()

if(HANDOVER_FASTARM STREQUAL "OFF")
  message(STATUS "handover._fastarm, _fastgeom, _fastcodec: not built (HANDOVER_FASTARM=OFF); "
                 "the Python arm step, numpy rays and the decoder's numpy checks run")
  return()
endif()

set(sub "${CMAKE_BINARY_DIR}/fastarm")
# What scikit-build-core told us about the interpreter and the toolchain, passed on.
set(forward -G "${CMAKE_GENERATOR}" -DCMAKE_BUILD_TYPE=Release)
foreach(var IN ITEMS CMAKE_MAKE_PROGRAM CMAKE_CXX_COMPILER Python_EXECUTABLE Python_ROOT_DIR
                     Python_INCLUDE_DIR Python_LIBRARY Python_SOABI Python3_EXECUTABLE)
  if(DEFINED ${var})
    list(APPEND forward "-D${var}=${${var}}")
  endif()
endforeach()
execute_process(COMMAND "${CMAKE_COMMAND}" -S "${CMAKE_SOURCE_DIR}/csrc" -B "${sub}" ${forward}
                RESULT_VARIABLE rc)
if(rc EQUAL 0)
  execute_process(COMMAND "${CMAKE_COMMAND}" --build "${sub}" RESULT_VARIABLE rc)
endif()
file(GLOB built "${sub}/_fast*.so" "${sub}/_fast*.pyd")
if(rc EQUAL 0 AND built)
  install(FILES ${built} DESTINATION handover)
  message(STATUS "handover._fastarm, _fastgeom, _fastcodec: built (${built})")
elseif(HANDOVER_FASTARM STREQUAL "ON")
  message(FATAL_ERROR "handover._fastarm: the build failed (see above); HANDOVER_FASTARM=ON")
else()
  message(WARNING "handover._fastarm: the build failed (see above); installing without it, "
                  "_fastgeom and _fastcodec: the simulation runs the Python arm step and numpy "
                  "rays, the decoder its numpy checks (HANDOVER_FASTARM=ON makes this fatal)")
endif()
