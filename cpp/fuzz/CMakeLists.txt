# libFuzzer targets for vMDM's file parsers (issue 13) and the `vmdm serve` request parser. A project of its own, built with clang into
# build-fuzz/ (`make fuzz`, `make fuzz-smoke`): it compiles the torch-free parser sources directly
# and never links LibTorch.
cmake_minimum_required(VERSION 3.18)
project(vmdm_fuzz LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "cpp/fuzz needs clang (libFuzzer): configure with -DCMAKE_CXX_COMPILER=clang++")
endif()
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM AND NOT CMAKE_CXX_COMPILER_LAUNCHER)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

find_package(Eigen3 REQUIRED NO_MODULE)
find_package(nlohmann_json REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBZIP REQUIRED IMPORTED_TARGET libzip)  # npz.cpp's zip container

get_filename_component(VMDM_ROOT ${CMAKE_CURRENT_SOURCE_DIR}/../.. ABSOLUTE)
set(SAN -fsanitize=address,undefined -fno-sanitize-recover=all -fno-omit-frame-pointer)

# The parsers and what they need: all plain C++ (no LibTorch).
add_library(vmdm_parsers STATIC
  ${VMDM_ROOT}/cpp/src/io/bvh.cpp
  ${VMDM_ROOT}/cpp/src/io/asf_amc.cpp
  ${VMDM_ROOT}/cpp/src/io/npz.cpp
  ${VMDM_ROOT}/cpp/src/io/atomic_file.cpp
  ${VMDM_ROOT}/cpp/src/io/source_motion.cpp
  ${VMDM_ROOT}/cpp/src/geometry/skeleton.cpp
  ${VMDM_ROOT}/cpp/src/data/retarget_preset.cpp
  ${VMDM_ROOT}/cpp/src/data/samples_file.cpp
  ${VMDM_ROOT}/cpp/src/diffusion/model_meta.cpp)
target_include_directories(vmdm_parsers PUBLIC ${VMDM_ROOT}/cpp/include)
target_link_libraries(vmdm_parsers PUBLIC Eigen3::Eigen nlohmann_json::nlohmann_json PkgConfig::LIBZIP)
target_compile_options(vmdm_parsers PUBLIC ${SAN} -fsanitize=fuzzer-no-link)
target_link_options(vmdm_parsers PUBLIC ${SAN})

foreach(target bvh asf_amc npz retarget_preset model_meta serve_protocol)
  add_executable(fuzz_${target} fuzz_${target}.cpp)
  target_link_libraries(fuzz_${target} PRIVATE vmdm_parsers)
  target_compile_options(fuzz_${target} PRIVATE -fsanitize=fuzzer)
  target_link_options(fuzz_${target} PRIVATE -fsanitize=fuzzer)
endforeach()
