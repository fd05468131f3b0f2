# edge-agent: the on-robot agent (telemetry, teleop relay, episode recording and delivery).
find_package(ZLIB REQUIRED)
add_library(erz_edge STATIC src/spool.cc)
target_include_directories(erz_edge PUBLIC include)
target_link_libraries(erz_edge PUBLIC erz_common nlohmann_json::nlohmann_json PRIVATE ZLIB::ZLIB)
erz_warnings(erz_edge)

# Missions without I/O (edge/mission.h): the agent runs them and the evaluation reuses them.
file(GLOB MISSION_SOURCES CONFIGURE_DEPENDS src/mission*.cc)
add_library(erz_mission STATIC ${MISSION_SOURCES})
target_include_directories(erz_mission PUBLIC include)
target_include_directories(erz_mission SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(erz_mission PUBLIC erz_nav_core erz_common ${OpenCV_LIBS})
erz_warnings(erz_mission)

file(GLOB MISSION_TESTS CONFIGURE_DEPENDS test/mission*_test.cc)
if(MISSION_TESTS)
  add_executable(mission_tests ${MISSION_TESTS})
  target_link_libraries(mission_tests PRIVATE erz_mission GTest::gtest_main)
  erz_warnings(mission_tests)
  gtest_discover_tests(mission_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)
endif()

# The agent itself (everything in src/ but the spool and missions), as a library for its unit
# tests. Model sync downloads through the registry's client everywhere; LogoNav runs only where
# libtorch exists (erz_nav defines ERZ_HAVE_TORCH), elsewhere missions use the GPS fallback.
file(GLOB EDGE_AGENT_SOURCES CONFIGURE_DEPENDS src/*.cc)
list(FILTER EDGE_AGENT_SOURCES EXCLUDE REGEX "/spool\\.cc$")
list(FILTER EDGE_AGENT_SOURCES EXCLUDE REGEX "/mission[^/]*\\.cc$")
add_library(erz_edge_agent STATIC ${EDGE_AGENT_SOURCES})
target_include_directories(erz_edge_agent PUBLIC include)
target_include_directories(erz_edge_agent SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(erz_edge_agent PUBLIC erz_edge erz_mission erz_common
                      PRIVATE erz_registry_client erz_nav_core erz_storage ${OpenCV_LIBS})
if(TARGET erz_nav)
  target_link_libraries(erz_edge_agent PRIVATE erz_nav)
endif()
erz_warnings(erz_edge_agent)

add_executable(edge-agent main.cc)
target_link_libraries(edge-agent PRIVATE erz_edge_agent)
erz_warnings(edge-agent)

# Unit tests, torch-free: model sync runs against an in-process registry with fake policies.
file(GLOB EDGE_TESTS CONFIGURE_DEPENDS test/*_test.cc)
list(FILTER EDGE_TESTS EXCLUDE REGEX "/mission[^/]*_test\\.cc$")
list(FILTER EDGE_TESTS EXCLUDE REGEX "/logonav[^/]*_test\\.cc$")
add_executable(edge_tests ${EDGE_TESTS})
target_link_libraries(edge_tests PRIVATE erz_edge_agent erz_registry erz_nav_core ${OpenCV_LIBS}
                      GTest::gtest_main)
target_include_directories(edge_tests SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(edge_tests PRIVATE ERZ_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
erz_warnings(edge_tests)
gtest_discover_tests(edge_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)

# Model sync with real LogoNav networks (random init, NaN-poisoned): libtorch builds only.
if(TARGET erz_nav)
  add_executable(edge_logonav_tests test/logonav_sync_test.cc)
  target_link_libraries(edge_logonav_tests PRIVATE erz_edge_agent erz_nav erz_registry
                        GTest::gtest_main)
  target_compile_options(edge_logonav_tests PRIVATE -g0)  # a libtorch TU (see the top level)
  erz_warnings(edge_logonav_tests)
  gtest_discover_tests(edge_logonav_tests PROPERTIES LABELS "unit;torch" DISCOVERY_TIMEOUT 120)
endif()
