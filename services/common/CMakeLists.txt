# services/common: geodesy, SE(2), config, logging, HTTP (Beast), DDS wrappers.
file(GLOB COMMON_SOURCES CONFIGURE_DEPENDS src/*.cc)
add_library(erz_common STATIC ${COMMON_SOURCES})
target_include_directories(erz_common PUBLIC include ${GeographicLib_INCLUDE_DIRS})
target_link_libraries(erz_common
  PUBLIC erz_proto CycloneDDS::ddsc Eigen3::Eigen nlohmann_json::nlohmann_json CLI11::CLI11
         spdlog::spdlog Threads::Threads
  PRIVATE Boost::boost Boost::system ${GeographicLib_LIBRARIES})
erz_warnings(erz_common)

file(GLOB COMMON_TESTS CONFIGURE_DEPENDS test/*_test.cc)
add_executable(common_tests ${COMMON_TESTS})
target_link_libraries(common_tests PRIVATE erz_common GTest::gtest_main GTest::gmock)
erz_warnings(common_tests)
gtest_discover_tests(common_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)

# dds-probe: publishes/subscribes one fleet topic (used by tests/dds_test.cc). SHA-256 via OpenSSL.

add_executable(dds-probe tools/dds_probe.cc)
target_link_libraries(dds-probe PRIVATE erz_common OpenSSL::Crypto)
erz_warnings(dds-probe)
target_link_libraries(common_tests PRIVATE OpenSSL::Crypto)
