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

# the numerics: one concept per .hpp/.cpp pair in cpp/
file(GLOB QPWBC_SOURCES CONFIGURE_DEPENDS "${CMAKE_CURRENT_SOURCE_DIR}/cpp/*.cpp")
add_library(qpwbc_numerics STATIC ${QPWBC_SOURCES})
target_include_directories(qpwbc_numerics PUBLIC "${CMAKE_CURRENT_SOURCE_DIR}/cpp")
target_link_libraries(qpwbc_numerics PUBLIC Eigen3::Eigen)
# Eigen is a system header: its own code is not ours to warn about
get_target_property(EIGEN_INCLUDES Eigen3::Eigen INTERFACE_INCLUDE_DIRECTORIES)
target_include_directories(qpwbc_numerics SYSTEM PUBLIC ${EIGEN_INCLUDES})
# g++ 12 misreads its own AVX-512 intrinsics once Eigen inlines them into our code: the
# `__Y = __Y` idiom of avx512fintrin.h (-Wmaybe-uninitialized, GCC bug 105593) and the masked
# partial-packet loads Eigen uses on 3- and 6-vectors (-Warray-bounds, GCC bug 106199). Those two
# are silenced; every other warning stays on.
set(QPWBC_WARNINGS -Wall -Wextra -Wpedantic -Werror=return-type -Wno-maybe-uninitialized -Wno-array-bounds)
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

install(TARGETS _core LIBRARY DESTINATION qpwbc)
# the built-in scenarios travel inside the package, so a non-editable install finds them
install(DIRECTORY tasks constraints DESTINATION qpwbc/data FILES_MATCHING PATTERN "*.yaml")
