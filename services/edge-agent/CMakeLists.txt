# edge-agent: the on-robot agent (telemetry, teleop relay, episode recording and delivery).
find_package(ZLIB REQUIRED)
add_library(erz_edge STATIC src/spool.cc)
target_include_directories(erz_edge PUBLIC include)
target_link_libraries(erz_edge PUBLIC erz_common nlohmann_json::nlohmann_json PRIVATE ZLIB::ZLIB)
erz_warnings(erz_edge)

add_executable(edge_tests test/spool_test.cc)
target_link_libraries(edge_tests PRIVATE erz_edge GTest::gtest_main)
erz_warnings(edge_tests)
gtest_discover_tests(edge_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)
