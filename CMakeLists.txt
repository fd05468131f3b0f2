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
# build no longer pays for full type information in every object (scripts/test's time).
set(CMAKE_C_FLAGS_RELWITHDEBINFO "-O2 -g1 -DNDEBUG" CACHE STRING "" FORCE)
set(CMAKE_CXX_FLAGS_RELWITHDEBINFO "-O2 -g1 -DNDEBUG" CACHE STRING "" FORCE)

option(ERZ_SANITIZE "Build with AddressSanitizer and UndefinedBehaviorSanitizer" OFF)
option(ERZ_WITH_TORCH "Find libtorch (needed by the learning targets)" ON)

# Every binary lands in build/bin (or <builddir>/bin for other build trees).
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake /usr/share/cmake/geographiclib)
include(ErzWarnings)

find_package(CycloneDDS REQUIRED)
find_package(OpenCV REQUIRED core imgproc imgcodecs videoio)
find_package(Eigen3 REQUIRED)
find_package(SQLite3 REQUIRED)
find_package(Boost 1.74 REQUIRED COMPONENTS system)
find_package(nlohmann_json REQUIRED)
find_package(CLI11 REQUIRED)
find_package(spdlog REQUIRED)
find_package(GeographicLib REQUIRED)
find_package(Threads REQUIRED)
find_package(OpenSSL REQUIRED COMPONENTS Crypto)
find_package(GTest REQUIRED)
find_package(benchmark REQUIRED)
if(ERZ_WITH_TORCH)
  # Only the learning targets link it; finding it here keeps one place that says where it is.
  find_package(Torch QUIET)
endif()

if(ERZ_SANITIZE)
  # -O1: what the sanitizer documentation recommends; the tests run 2-3x faster than at -O0 and
  # the reports keep usable stacks.
  add_compile_options(-O1 -fsanitize=address,undefined -fno-omit-frame-pointer -fno-sanitize-recover=undefined)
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

# The robot's binary carries no simulator, pipeline, storage, training or database code.
include(ErzLinkCheck)
erz_forbid_links(TARGET edge-agent
                 FORBIDDEN erz_sim erz_pipeline erz_storage erz_nav_train erz_sim_depth erz_eval
                           erz_ingest erz_worker erz_registry SQLite::SQLite3)

# `unit_tests`: every unit-test executable (the *_tests targets other than integration_tests),
# so that the sanitizer pass of scripts/test builds only what it runs.
function(erz_collect_unit_tests dir out)
  get_property(targets DIRECTORY ${dir} PROPERTY BUILDSYSTEM_TARGETS)
  set(found "")
  foreach(t ${targets})
    if(t MATCHES "_tests$" AND NOT t STREQUAL "integration_tests")
      list(APPEND found ${t})
    endif()
  endforeach()
  get_property(subdirs DIRECTORY ${dir} PROPERTY SUBDIRECTORIES)
  foreach(sub ${subdirs})
    erz_collect_unit_tests(${sub} sub_found)
    list(APPEND found ${sub_found})
  endforeach()
  set(${out} ${found} PARENT_SCOPE)
endfunction()
erz_collect_unit_tests(${CMAKE_SOURCE_DIR} ERZ_UNIT_TESTS)
add_custom_target(unit_tests DEPENDS ${ERZ_UNIT_TESTS})
