# The ERZ fleet service: simulator, edge agent, ingest, pipeline, registry, fleet control plane.
cmake_minimum_required(VERSION 3.25)
project(erz_fleet LANGUAGES C CXX)

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE RelWithDebInfo)
endif()
# RelWithDebInfo with line tables only (-g1): stack traces and profiles keep file:line, and the
# build no longer pays for full type information in every object (scripts/test's time). Its
# optimization is ERZ_RELWITHDEBINFO_OPT: -O2, and -O1 in scripts/test's build, which is
# CPU-bound on 2 cores and compiles at -O1 in about three quarters of the time.
set(ERZ_RELWITHDEBINFO_OPT "-O2" CACHE STRING "Optimization level of RelWithDebInfo builds")
set(CMAKE_C_FLAGS_RELWITHDEBINFO "${ERZ_RELWITHDEBINFO_OPT} -g1 -DNDEBUG" CACHE STRING "" FORCE)
set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "${ERZ_RELWITHDEBINFO_OPT} -g1 -DNDEBUG" CACHE STRING "" FORCE)

option(ERZ_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(ERZ_WITH_TORCH "Find libtorch (needed by the learning targets)" ON)
# Unity builds: each target's sources compiled a few at a time as one translation unit, so the
# heavy headers (Boost.Beast, Eigen, GoogleTest) are parsed and their templates instantiated once
# per batch instead of once per file. The sources of a target therefore must not define the same
# name twice in an anonymous namespace.
option(ERZ_UNITY_BUILD "Compile each target's sources in batches (CMake unity builds)" ON)
if(ERZ_UNITY_BUILD)
  set(CMAKE_UNITY_BUILD ON)
  set(CMAKE_UNITY_BUILD_BATCH_SIZE 8)
endif()

# LLVM's linker when it is installed (scripts/setup installs it): about 3x faster than GNU ld on
# the project's binaries (an ASan test binary: 3.2 s instead of 10.8 s), every program and test
# being one link.
include(CheckLinkerFlag)
check_linker_flag(CXX "-fuse-ld=lld" ERZ_HAVE_LLD)
if(ERZ_HAVE_LLD)
  add_link_options(-fuse-ld=lld)
endif()

# Disk footprint (a CI run once ran out of disk in the sanitizer build: two build trees of about
# 4 and 5.5 GB). Each function and datum in its own section, so the linker drops what no program
# reaches (one use of an HTTP type no longer pulls all of http_server.cc into every test binary);
# debug sections compressed (zlib) in objects and binaries: the line tables and, above all,
# .debug_str of the template-heavy code (fleetd: 204 MB of its 236 MB) shrink about 6x;
# static libraries as thin archives, which name their objects instead of copying them.
include(CheckCXXCompilerFlag)
check_cxx_compiler_flag(-gz ERZ_HAVE_GZ)
check_linker_flag(CXX "-Wl,--compress-debug-sections=zlib" ERZ_HAVE_LINK_GZ)
check_linker_flag(CXX "-Wl,--gc-sections" ERZ_HAVE_GC_SECTIONS)
if(ERZ_HAVE_GZ)
  add_compile_options(-gz)
endif()
if(ERZ_HAVE_LINK_GZ)
  add_link_options(-Wl,--compress-debug-sections=zlib)
endif()
if(ERZ_HAVE_GC_SECTIONS)
  add_compile_options(-ffunction-sections -fdata-sections)
  add_link_options(-Wl,--gc-sections)
endif()
foreach(lang C CXX)
  set(CMAKE_${lang}_ARCHIVE_CREATE "<CMAKE_AR> qc --thin <TARGET> <LINK_FLAGS> <OBJECTS>")
  set(CMAKE_${lang}_ARCHIVE_APPEND "<CMAKE_AR> q --thin <TARGET> <LINK_FLAGS> <OBJECTS>")
endforeach()

# Every binary lands in build/bin (or <builddir>/bin for other build trees).
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake /usr/share/cmake/geographiclib)
include(ErzWarnings)
include(ErzTests)

find_package(CycloneDDS REQUIRED)
find_package(OpenCV REQUIRED core imgproc imgcodecs videoio)
find_package(Eigen3 REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(Boost 1.74 REQUIRED COMPONENTS system)
find_package(nlohmann_json REQUIRED)
find_package(CLI11 REQUIRED)
find_package(spdlog REQUIRED)
# prometheus-cpp-dev: the metrics registry and text exposition of common/metrics.h
find_package(prometheus-cpp CONFIG REQUIRED)
find_package(GeographicLib REQUIRED)
find_package(simdjson CONFIG REQUIRED)
find_package(Threads REQUIRED)
find_package(OpenSSL REQUIRED COMPONENTS Crypto SSL)
find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)
if(ERZ_WITH_TORCH)
  # Only the learning targets link it; finding it here keeps one place that says where it is.
  find_package(Torch QUIET)
  if(TORCH_FOUND)
    # oneDNN, which libtorch runs its CPU convolutions on: the inference kernels call its sgemm
    # (services/nav/src/inference_kernels.h). Debian's libdnnl-dev (scripts/setup).
    find_path(DNNL_INCLUDE_DIR oneapi/dnnl/dnnl.h)
    find_library(DNNL_LIBRARY dnnl)
    if(NOT DNNL_INCLUDE_DIR OR NOT DNNL_LIBRARY)
      message(FATAL_ERROR "libtorch was found but oneDNN's headers were not: apt-get install libdnnl-dev")
    endif()
  endif()
endif()

if(ERZ_SANITIZE)
  # -O0 by default, and -O1 for the libraries whose tests compute rather than wait (below):
  # measured on 2 cores, the whole sanitizer build took 289 s at -O0 and 453 s at -O1, its tests
  # 219 s and 127 s, the difference almost all in sim_tests, frodobots_tests and pipeline_tests
  # (RideReader 37 s vs 10 s, GamerTest 26 s vs 10 s); with those four libraries at -O1 the
  # tests took 160 s after a 63 s rebuild of them. -g1 (line tables): the reports keep
  # file:line, and each translation unit compiles in about half the time of -g.
  set(ERZ_SANITIZE_OPT "-O0" CACHE STRING "Optimization level of the sanitizer build")
  set(ERZ_SANITIZE_HOT_OPT "-O1" CACHE STRING
      "Optimization level of the compute-heavy libraries in the sanitizer build")
  add_compile_options(${ERZ_SANITIZE_OPT} -g1 -fsanitize=address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

# The project's libraries: static, except in the sanitizer build, where they are shared. There
# each of some 25 test executables would otherwise carry its own copy of the instrumented
# HTTP/TLS code and its UBSan type descriptors (150-300 MB per executable, 2.6 GB in all, the
# tree that ran a CI machine out of disk); as shared libraries that code is on disk and linked
# once. Every library is one kind, so no code is both in an executable and in a library (ASan's
# ODR check would refuse such a duplicate global).
if(ERZ_SANITIZE)
  set(ERZ_LIBRARY_KIND SHARED)
  set(CMAKE_POSITION_INDEPENDENT_CODE ON)
else()
  set(ERZ_LIBRARY_KIND STATIC)
endif()

# Fuzz build (scripts/fuzz, build-fuzz/): Clang only. Everything compiled with libFuzzer's
# coverage instrumentation plus ASan and UBSan; tests/fuzz builds the <parser>_fuzz executables
# (linked with -fsanitize=fuzzer) instead of their replay tests.
option(ERZ_FUZZ "Build the libFuzzer targets of tests/fuzz (Clang)" OFF)
if(ERZ_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "ERZ_FUZZ=ON needs Clang (configure with CC=clang CXX=clang++)")
  endif()
  add_compile_options(-O1 -g1 -fsanitize=fuzzer-no-link,address,undefined -fno-omit-frame-pointer
                      -fno-sanitize-recover=undefined)
  add_link_options(-fsanitize=address,undefined)
endif()

enable_testing()
include(GoogleTest)

add_subdirectory(proto)
add_subdirectory(storage)
add_subdirectory(services)
add_subdirectory(tests)
# scripts/test leaves the benchmark programs out (ERZ_BUILD_BENCH=OFF); scripts/bench builds them.
option(ERZ_BUILD_BENCH "Build the benchmark programs in bench/" ON)
if(ERZ_BUILD_BENCH)
  add_subdirectory(bench)
endif()
# The translation units that include libtorch's headers are built without debug information:
# with it each takes about 35 % longer to compile and its object file is 60x larger (11 MB vs
# 0.17 MB for nav/src/unicycle.cc), which every binary linking them then pays again.
foreach(torch_target erz_nav_infer erz_nav_train erz_sim_depth nav_tests nav_bench edge_bench
       edge_logonav_tests)
  if(TARGET ${torch_target})
    target_compile_options(${torch_target} PRIVATE -g0)
  endif()
endforeach()
# fleetctl reuses the precompiled libtorch header (its training commands), which is built -g0.
if(TARGET erz_nav_infer)
  target_compile_options(fleetctl PRIVATE -g0)
endif()

if(ERZ_SANITIZE)
  foreach(hot erz_sim erz_frodobots erz_frodobots_csv erz_pipeline)
    if(TARGET ${hot})
      target_compile_options(${hot} PRIVATE ${ERZ_SANITIZE_HOT_OPT})
    endif()
  endforeach()
endif()

# The robot's binary carries no simulator, pipeline, storage, training or database code.
include(ErzLinkCheck)
erz_forbid_links(TARGET edge-agent
                 FORBIDDEN erz_sim erz_pipeline erz_storage erz_nav_train erz_sim_depth erz_eval
                           erz_ingest erz_worker erz_registry erz_pki SQLite::SQLite3)

# Test groups, so that scripts/test builds each test once:
#   unit_tests   every unit-test executable (the *_tests targets other than integration_tests) that
#                does not need libtorch; scripts/test runs them under the sanitizers (label unit);
#   torch_tests  the unit tests that need libtorch (label torch; registered with
#                erz_torch_test), run in the normal build;
#   checked      what the normal build of scripts/test builds: every program, the integration
#                tests and torch_tests.
function(erz_collect_targets dir out_tests out_programs)
  get_property(targets DIRECTORY ${dir} PROPERTY BUILDSYSTEM_TARGETS)
  set(tests "")
  set(programs "")
  foreach(t ${targets})
    get_target_property(type ${t} TYPE)
    get_target_property(torch_bound ${t} ERZ_TORCH_TEST)
    if(t MATCHES "_tests$" AND NOT t STREQUAL "integration_tests" AND NOT torch_bound)
      list(APPEND tests ${t})
    elseif(type STREQUAL "EXECUTABLE" AND NOT t MATCHES "_tests$")
      list(APPEND programs ${t})
    endif()
  endforeach()
  get_property(subdirs DIRECTORY ${dir} PROPERTY SUBDIRECTORIES)
  foreach(sub ${subdirs})
    erz_collect_targets(${sub} sub_tests sub_programs)
    list(APPEND tests ${sub_tests})
    list(APPEND programs ${sub_programs})
  endforeach()
  set(${out_tests} ${tests} PARENT_SCOPE)
  set(${out_programs} ${programs} PARENT_SCOPE)
endfunction()
erz_collect_targets(${CMAKE_SOURCE_DIR} ERZ_UNIT_TESTS ERZ_PROGRAMS)
get_property(ERZ_TORCH_TESTS GLOBAL PROPERTY ERZ_TORCH_TESTS)
add_custom_target(unit_tests DEPENDS ${ERZ_UNIT_TESTS})
# For scripts/test: a build that runs the unit tests elsewhere leaves their placeholder tests
# (<target>_NOT_BUILT, which CMake's GoogleTest module registers for an executable not built) out.
list(JOIN ERZ_UNIT_TESTS "\n" unit_test_lines)
file(WRITE ${CMAKE_BINARY_DIR}/unit_test_targets.txt "${unit_test_lines}\n")
add_custom_target(torch_tests)
if(ERZ_TORCH_TESTS)
  add_dependencies(torch_tests ${ERZ_TORCH_TESTS})
endif()
add_custom_target(checked DEPENDS ${ERZ_PROGRAMS} torch_tests)
if(TARGET integration_tests)
  add_dependencies(checked integration_tests)
endif()
