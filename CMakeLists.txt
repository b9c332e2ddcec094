# The compiled core of qpwbc: C++17 on Eigen (cmeel-eigen), bound with nanobind into qpwbc._core.
cmake_minimum_required(VERSION 3.18...3.30)
project(qpwbc_core LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
option(QPWBC_NATIVE "Optimise for the building machine (-march=native); OFF for portable wheels" ON)
# Link-time optimisation: one copy of each Eigen kernel (a unit's constant-propagated clones of the
# GEMM, GEMV and triangular kernels are otherwise private to it, so a step ran several copies of
# the same code) and inlining across units. OFF for a quicker debug build.
option(QPWBC_LTO "Link-time optimisation of the core (-flto)" ON)
# Profile-guided optimisation (`make install` takes both steps): `generate` builds an instrumented
# core, whose runs write their profile to QPWBC_PGO_DIR; `use` builds the core again, laid out and
# inlined by that profile. A profile belongs to one build directory and one state of the sources: a
# source changed since it was taken is optimised without it (and warned about).
set(QPWBC_PGO "" CACHE STRING "profile-guided optimisation: generate, use, or empty (none)")
set(QPWBC_PGO_DIR "${CMAKE_SOURCE_DIR}/build/pgo" CACHE PATH "where the instrumented core writes its profile")
if(NOT QPWBC_PGO MATCHES "^(|generate|use)$")
  message(FATAL_ERROR "QPWBC_PGO: expected generate, use or empty, got '${QPWBC_PGO}'")
endif()
if(QPWBC_PGO AND NOT CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  message(FATAL_ERROR "QPWBC_PGO: the profile flags are g++'s, the compiler is ${CMAKE_CXX_COMPILER_ID}")
endif()
if(QPWBC_PGO STREQUAL "use" AND NOT IS_DIRECTORY "${QPWBC_PGO_DIR}")
  message(FATAL_ERROR "QPWBC_PGO=use: no profile in ${QPWBC_PGO_DIR} (build with QPWBC_PGO=generate and run it first)")
endif()

if(QPWBC_LTO)
  include(CheckIPOSupported)
  check_ipo_supported(RESULT QPWBC_LTO_SUPPORTED OUTPUT QPWBC_LTO_ERROR LANGUAGES CXX)
  if(NOT QPWBC_LTO_SUPPORTED)
    message(FATAL_ERROR "QPWBC_LTO: this toolchain cannot link-time optimise (${QPWBC_LTO_ERROR}); set QPWBC_LTO=OFF")
  endif()
  set(CMAKE_INTERPROCEDURAL_OPTIMIZATION ON)  # every target below, nanobind's own library included
endif()

find_package(Python 3.10 REQUIRED COMPONENTS Interpreter Development.Module)

# Eigen from the cmeel-eigen wheel (its cmeel.prefix sits next to the cmeel package)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -c "import cmeel, pathlib; print(pathlib.Path(cmeel.__file__).resolve().parent.parent / 'cmeel.prefix')"
  OUTPUT_VARIABLE QPWBC_CMEEL_PREFIX OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
list(APPEND CMAKE_PREFIX_PATH "${QPWBC_CMEEL_PREFIX}")
find_package(Eigen3 3.4 REQUIRED CONFIG)

execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_VARIABLE nanobind_ROOT OUTPUT_STRIP_TRAILING_WHITESPACE COMMAND_ERROR_IS_FATAL ANY)
find_package(nanobind CONFIG REQUIRED)

# pinocchio's C++ library from the libpinocchio wheel (a build requirement pinned to the runtime
# pin version); its CMake package also looks for urdfdom(_headers), Boost and hpp-fcl/coal, all
# cmeel wheels in the same prefix.
set(COAL_DISABLE_HPP_FCL_WARNINGS ON)
set(Boost_NO_WARN_NEW_VERSIONS ON)  # cmake < 3.30 does not know cmeel-boost 1.89 yet
find_package(pinocchio 3.8 CONFIG REQUIRED)

# qpwbc_rigid_body: the one translation unit that includes pinocchio (cpp/rigid_body.cpp). The
# wheel's libpinocchio_default is an SSE2 build whose Eigen uses 16-byte alignment and plain
# malloc, so this unit is compiled WITHOUT -march=native, into its own shared library whose
# symbols are hidden except the plain-types interface of rigid_body.hpp: its Eigen code (own
# allocator convention) then never merges with the native Eigen code of qpwbc_numerics.
add_library(qpwbc_rigid_body SHARED "${CMAKE_CURRENT_SOURCE_DIR}/cpp/rigid_body.cpp")
target_include_directories(qpwbc_rigid_body PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/cpp")
target_link_libraries(qpwbc_rigid_body PRIVATE pinocchio::pinocchio_default)
target_compile_definitions(qpwbc_rigid_body PRIVATE EIGEN_NO_DEBUG COAL_DISABLE_HPP_FCL_WARNINGS)
set_target_properties(qpwbc_rigid_body PROPERTIES
  CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON
  # installed next to _core, in site-packages/qpwbc/: libpinocchio_default is in site-packages/cmeel.prefix/lib
  INSTALL_RPATH "$ORIGIN/../cmeel.prefix/lib")
target_link_options(qpwbc_rigid_body PRIVATE -Wl,--no-undefined)

# the numerics: one concept per .hpp/.cpp pair in cpp/ (all but rigid_body.cpp, above)
file(GLOB QPWBC_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cpp/*.cpp")
list(REMOVE_ITEM QPWBC_SOURCES "${CMAKE_CURRENT_SOURCE_DIR}/cpp/rigid_body.cpp")
add_library(qpwbc_numerics STATIC ${QPWBC_SOURCES})
target_include_directories(qpwbc_numerics PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/cpp")
target_link_libraries(qpwbc_numerics PUBLIC Eigen3::Eigen qpwbc_rigid_body)
# no symbol of _core but its entry point is exported: its (native) Eigen code must not be seen by
# the libraries loaded after it (libpinocchio_default resolves its own Eigen symbols dynamically)
set_target_properties(qpwbc_numerics PROPERTIES CXX_VISIBILITY_PRESET hidden VISIBILITY_INLINES_HIDDEN ON)
# Eigen is a system header: its own code is not ours to warn about
get_target_property(EIGEN_INCLUDES Eigen3::Eigen INTERFACE_INCLUDE_DIRECTORIES)
target_include_directories(qpwbc_numerics SYSTEM PUBLIC ${EIGEN_INCLUDES})
set(QPWBC_WARNINGS -Wall -Wextra -Wpedantic -Werror=return-type)
target_compile_options(qpwbc_rigid_body PRIVATE ${QPWBC_WARNINGS} -O3)
# g++ 12 misreads its own AVX-512 intrinsics once Eigen inlines them into our code: the
# `__Y = __Y` idiom of avx512fintrin.h (-Wmaybe-uninitialized, GCC bug 105593) and the masked
# partial-packet loads Eigen uses on 3- and 6-vectors (-Warray-bounds, GCC bug 106199). Those two
# are silenced in the native code; every other warning stays on.
list(APPEND QPWBC_WARNINGS -Wno-maybe-uninitialized -Wno-array-bounds)
target_compile_options(qpwbc_numerics PRIVATE ${QPWBC_WARNINGS})
target_compile_options(qpwbc_numerics PUBLIC -O3)
target_compile_definitions(qpwbc_numerics PUBLIC EIGEN_NO_DEBUG)
if(QPWBC_NATIVE)
  target_compile_options(qpwbc_numerics PUBLIC -march=native)
endif()

# the bindings: one expose-*.cpp per concept in cpp/bindings/
file(GLOB QPWBC_BINDINGS CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cpp/bindings/*.cpp")
nanobind_add_module(_core NB_STATIC NOMINSIZE ${QPWBC_BINDINGS})
target_link_libraries(_core PRIVATE qpwbc_numerics)
target_compile_options(_core PRIVATE ${QPWBC_WARNINGS})
target_compile_definitions(_core PRIVATE QPWBC_NATIVE_BUILD=$<BOOL:${QPWBC_NATIVE}>)

if(QPWBC_PGO STREQUAL "generate")
  set(QPWBC_PGO_FLAGS "-fprofile-generate=${QPWBC_PGO_DIR}" -fprofile-update=single)
  set(QPWBC_PGO_LINK "-fprofile-generate=${QPWBC_PGO_DIR}")
elseif(QPWBC_PGO STREQUAL "use")
  # code the training never ran keeps its ordinary optimisation; a stale profile is a warning
  set(QPWBC_PGO_FLAGS "-fprofile-use=${QPWBC_PGO_DIR}" -fprofile-partial-training -Wno-missing-profile
      -Wno-error=coverage-mismatch)
endif()
foreach(target qpwbc_rigid_body qpwbc_numerics _core)
  target_compile_options(${target} PRIVATE ${QPWBC_PGO_FLAGS})
  target_link_options(${target} PRIVATE ${QPWBC_PGO_LINK})
endforeach()
# pip builds in a fresh isolated environment each time, so nanobind's headers lie at another path
# in the instrumented build than in this one: g++ drops the counts of their inlined functions in the
# bindings and would say so once per function and unit (about 1,900 times). The same counts are
# dropped either way; the core's own units keep the warning.
if(QPWBC_PGO STREQUAL "use")
  target_compile_options(_core PRIVATE -Wno-coverage-mismatch)
endif()

# _core finds libqpwbc_rigid_body next to it
set_target_properties(_core PROPERTIES INSTALL_RPATH "$ORIGIN")
install(TARGETS _core qpwbc_rigid_body LIBRARY DESTINATION qpwbc)
# the built-in scenarios travel inside the package, so a non-editable install finds them
install(DIRECTORY tasks constraints DESTINATION qpwbc/data FILES_MATCHING PATTERN "*.yaml")
