cmake_minimum_required(VERSION 3.18)
project(vmdm VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM AND NOT CMAKE_CXX_COMPILER_LAUNCHER)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

# `make test-sanitize`: the project's own code under AddressSanitizer + UndefinedBehaviorSanitizer
# (LibTorch and the other libraries stay uninstrumented).
option(VMDM_SANITIZE "Build with -fsanitize=address,undefined" OFF)
if(VMDM_SANITIZE)
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined -fno-omit-frame-pointer)
  add_link_options(-fsanitize=address,undefined)
endif()

set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
set(VMDM_PYTHON_DIR ${CMAKE_BINARY_DIR}/python)

# A LibTorch other than Debian's (-DTorch_DIR=..., e.g. PyPI's torch: scripts/setup_torch.sh) brings
# its own Caffe2 config beside it; without this Debian's /usr/lib one would be found first and mixed in.
# Its prefix goes first in the search path too, so its libtorch.so and gloo headers win over /usr's.
if(Torch_DIR AND NOT Caffe2_DIR AND EXISTS "${Torch_DIR}/../Caffe2/Caffe2Config.cmake")
  get_filename_component(Caffe2_DIR "${Torch_DIR}/../Caffe2" ABSOLUTE)
  get_filename_component(VMDM_TORCH_PREFIX "${Torch_DIR}/../../.." ABSOLUTE)
  list(PREPEND CMAKE_PREFIX_PATH "${VMDM_TORCH_PREFIX}")
endif()
find_package(Torch REQUIRED)
message(STATUS "vmdm: LibTorch ${Torch_VERSION} from ${TORCH_INSTALL_PREFIX}")
# PyPI's CUDA torch loads the CUDA libraries of the nvidia-* wheels beside it (its RUNPATH); the
# linker must find those too, not the older ones of a system CUDA toolkit (NCCL's symbols differ).
if(VMDM_TORCH_PREFIX)
  file(GLOB VMDM_NVIDIA_LIB_DIRS LIST_DIRECTORIES true "${TORCH_INSTALL_PREFIX}/../nvidia/*/lib")
  foreach(d ${VMDM_NVIDIA_LIB_DIRS})
    add_link_options("LINKER:-rpath-link,${d}")
  endforeach()
endif()
find_package(Eigen3 REQUIRED NO_MODULE)
find_package(nlohmann_json REQUIRED)
find_package(Python3 REQUIRED COMPONENTS Interpreter Development)
find_package(pybind11 REQUIRED)
find_package(GTest REQUIRED)
find_package(benchmark QUIET)
find_package(CLI11 QUIET)
find_package(ZLIB REQUIRED)  # checkpoints' CRC-32
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBZIP REQUIRED IMPORTED_TARGET libzip)  # .npz archives (Debian: libzip-dev)
# oneDNN: the denoiser's matrix products (vmdm/diffusion/gemm.h); the same libdnnl Debian's LibTorch
# links. Another LibTorch (PyPI's 2.x) carries its own oneDNN inside libtorch_cpu, and the system's
# beside it fails at execute, so that build takes ATen's products instead (VMDM_GEMM_ATEN, gemm.cpp).
if(VMDM_TORCH_PREFIX)
  set(VMDM_GEMM_ATEN ON)
  message(STATUS "vmdm: matrix products through ATen (this LibTorch's own oneDNN/MKL)")
else()
  find_path(DNNL_INCLUDE_DIR dnnl.hpp REQUIRED)
  find_library(DNNL_LIBRARY dnnl REQUIRED)
endif()

# ---- core library: files -> Motion -> features -> diffusion -> Motion ----
file(GLOB_RECURSE VMDM_CORE_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/cpp/src/*.cpp)
add_library(vmdm_core SHARED ${VMDM_CORE_SOURCES})
target_include_directories(vmdm_core PUBLIC ${CMAKE_SOURCE_DIR}/cpp/include)
target_link_libraries(vmdm_core PUBLIC ${TORCH_LIBRARIES} Eigen3::Eigen PRIVATE nlohmann_json::nlohmann_json ZLIB::ZLIB PkgConfig::LIBZIP ${DNNL_LIBRARY} gomp ${CMAKE_DL_LIBS})
if(VMDM_GEMM_ATEN)
  target_compile_definitions(vmdm_core PRIVATE VMDM_GEMM_ATEN=1)
else()
  target_include_directories(vmdm_core PRIVATE ${DNNL_INCLUDE_DIR})
endif()
if(TORCH_CUDA_LIBRARIES)  # a CUDA LibTorch: --device cuda is possible where a GPU is visible (runtime.cpp)
  set_property(SOURCE ${CMAKE_SOURCE_DIR}/cpp/src/runtime.cpp APPEND PROPERTY COMPILE_DEFINITIONS VMDM_TORCH_CUDA=1)
endif()
target_compile_definitions(vmdm_core PRIVATE VMDM_DEFAULT_PRESET_DIR="${CMAKE_SOURCE_DIR}/presets/retarget"
  VMDM_SOURCE_DIR_STR="${CMAKE_SOURCE_DIR}")
# The dropout mask loop is vectorised only at -O3 (dropout.cpp, mask_block).
set_source_files_properties(cpp/src/diffusion/dropout.cpp PROPERTIES COMPILE_OPTIONS "-O3")
# The fused Adam loop too, and its square root only without errno (adam_step.cpp, adam_block).
set_source_files_properties(cpp/src/diffusion/adam_step.cpp PROPERTIES COMPILE_OPTIONS "-O3;-fno-math-errno")
target_compile_options(vmdm_core PRIVATE -Wall -Wextra -Wno-unused-parameter)
# runtime.cpp reaches every thread of oneDNN's OpenMP pool with a parallel region (DeferHandledSignals)
set_source_files_properties(${CMAKE_SOURCE_DIR}/cpp/src/runtime.cpp PROPERTIES COMPILE_OPTIONS -fopenmp)
# Data-parallel training (vmdm train --distributed) on LibTorch's c10d: ProcessGroupGloo's header
# needs gloo's headers (Debian: libgloo-dev; LibTorch's own zip may ship them in its include dir)
# and USE_C10D_GLOO; NCCL where LibTorch was built with CUDA (TORCH_CUDA_LIBRARIES set). Only
# distributed.cpp sees these definitions, so switching them rebuilds one file.
find_path(GLOO_INCLUDE_DIR gloo/config.h HINTS ${TORCH_INSTALL_PREFIX}/include)
find_library(GLOO_LIBRARY gloo HINTS ${TORCH_INSTALL_PREFIX}/lib)
set(VMDM_DISTRIBUTED_DEFS "")
if(VMDM_TORCH_PREFIX AND NOT EXISTS "${TORCH_INSTALL_PREFIX}/include/gloo/config.h")
  # PyPI's torch has Gloo built into libtorch_cpu without its headers: the system's (another version)
  # would not match it, and a second libgloo would clash with the built-in one.
  message(WARNING "vmdm: ${TORCH_INSTALL_PREFIX} ships no gloo headers: this build's vmdm train --distributed runs NCCL only")
elseif(GLOO_INCLUDE_DIR AND EXISTS "${GLOO_INCLUDE_DIR}/gloo/config.h")
  list(APPEND VMDM_DISTRIBUTED_DEFS USE_C10D_GLOO VMDM_WITH_GLOO)
  if(GLOO_LIBRARY)  # Debian's libtorch links a shared libgloo; LibTorch's zip has it built in
    target_link_libraries(vmdm_core PRIVATE ${GLOO_LIBRARY})
  endif()
  message(STATUS "vmdm: distributed training with Gloo (${GLOO_INCLUDE_DIR})")
else()
  message(WARNING "vmdm: gloo headers not found (apt-get install libgloo-dev): vmdm train --distributed will run one process only")
endif()
if(TORCH_CUDA_LIBRARIES AND (EXISTS "${TORCH_INSTALL_PREFIX}/include/torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp" OR
                              EXISTS "${TORCH_INSTALL_PREFIX}/include/torch/csrc/distributed/c10d/nccl2/ProcessGroupNCCL.hpp"))
  list(APPEND VMDM_DISTRIBUTED_DEFS USE_C10D_NCCL VMDM_WITH_NCCL)
  message(STATUS "vmdm: distributed training with NCCL (CUDA LibTorch)")
endif()
set_source_files_properties(${CMAKE_SOURCE_DIR}/cpp/src/diffusion/distributed.cpp PROPERTIES COMPILE_DEFINITIONS "${VMDM_DISTRIBUTED_DEFS}")
if(GLOO_INCLUDE_DIR AND NOT GLOO_INCLUDE_DIR IN_LIST CMAKE_CXX_IMPLICIT_INCLUDE_DIRECTORIES)
  set_source_files_properties(${CMAKE_SOURCE_DIR}/cpp/src/diffusion/distributed.cpp PROPERTIES INCLUDE_DIRECTORIES "${GLOO_INCLUDE_DIR}")
endif()

# ---- CLI: bin/vmdm-core (every command, LibTorch) behind bin/vmdm (a launcher without LibTorch:
# it hands `vmdm sample` to a running `vmdm serve`, else runs vmdm-core) ----
file(GLOB VMDM_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/cpp/cli/*.cpp)
add_executable(vmdm_cli ${VMDM_CLI_SOURCES})
set_target_properties(vmdm_cli PROPERTIES OUTPUT_NAME vmdm-core)
target_link_libraries(vmdm_cli PRIVATE vmdm_core nlohmann_json::nlohmann_json)
target_compile_definitions(vmdm_cli PRIVATE VMDM_SOURCE_DIR_STR="${CMAKE_SOURCE_DIR}")
if(TARGET CLI11::CLI11)
  target_link_libraries(vmdm_cli PRIVATE CLI11::CLI11)
endif()
add_executable(vmdm ${CMAKE_SOURCE_DIR}/cpp/cli/launcher/launcher.cpp)
target_compile_options(vmdm PRIVATE -Wall -Wextra)
add_dependencies(vmdm vmdm_cli)

# ---- Python module vmdm._core, placed into build/python/vmdm next to the package ----
file(GLOB VMDM_BINDING_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/python/bindings/*.cpp)
pybind11_add_module(_core MODULE ${VMDM_BINDING_SOURCES})
target_link_libraries(_core PRIVATE vmdm_core)
set_target_properties(_core PROPERTIES
  LIBRARY_OUTPUT_DIRECTORY ${VMDM_PYTHON_DIR}/vmdm
  BUILD_RPATH "${CMAKE_BINARY_DIR}/lib;${CMAKE_BINARY_DIR}")
set_target_properties(vmdm_core PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/lib)
# the pure-Python part of the package is linked (not copied) so edits show without a rebuild
file(GLOB VMDM_PY_FILES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/python/vmdm/*.py)
add_custom_target(vmdm_python ALL
  COMMAND ${CMAKE_COMMAND} -E make_directory ${VMDM_PYTHON_DIR}/vmdm
  COMMAND ${CMAKE_COMMAND} -DSRC=${CMAKE_SOURCE_DIR}/python/vmdm -DDST=${VMDM_PYTHON_DIR}/vmdm
          -P ${CMAKE_SOURCE_DIR}/cmake/link_python.cmake
  DEPENDS ${VMDM_PY_FILES})

# ---- tests ----
enable_testing()
file(GLOB VMDM_TEST_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/tests/cpp/*.cpp)
add_executable(vmdm_tests ${VMDM_TEST_SOURCES})
target_link_libraries(vmdm_tests PRIVATE vmdm_core GTest::gtest GTest::gtest_main nlohmann_json::nlohmann_json)
target_compile_definitions(vmdm_tests PRIVATE VMDM_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
include(GoogleTest)
gtest_discover_tests(vmdm_tests DISCOVERY_TIMEOUT 60 PROPERTIES ENVIRONMENT "VMDM_SOURCE_DIR=${CMAKE_SOURCE_DIR}")

# ---- benchmarks (JSON output; not part of the test run) ----
file(GLOB VMDM_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/bench/*.cpp)
foreach(src ${VMDM_BENCH_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE vmdm_core nlohmann_json::nlohmann_json)
endforeach()
