# services/common: geodesy, SE(2), config, logging (text or JSON lines), metrics and the ops
# endpoints (on prometheus-cpp), HTTP and WebSocket (Beast; HTTPS and WSS on
# OpenSSL), DDS wrappers, and the small shared pieces (base64, sha256 on OpenSSL, whole-file read
# and durable atomic write, stop signals for mains, child processes).
add_library(erz_common ${ERZ_LIBRARY_KIND} src/base64.cc src/child_process.cc src/config.cc src/dds.cc
            src/files.cc src/geodesy.cc
            src/http.cc src/http_client.cc src/http_server.cc src/http_tls.cc
            src/http_websocket.cc src/http_websocket_client.cc src/log.cc src/metrics.cc src/sha256.cc
            src/signals.cc)
target_include_directories(erz_common PUBLIC include ${GeographicLib_INCLUDE_DIRS})
target_link_libraries(erz_common
  PUBLIC erz_proto CycloneDDS::ddsc Eigen3::Eigen nlohmann_json::nlohmann_json CLI11::CLI11
         spdlog::spdlog Threads::Threads prometheus-cpp::core
  PRIVATE Boost::boost Boost::system ${GeographicLib_LIBRARIES} OpenSSL::SSL OpenSSL::Crypto)
erz_warnings(erz_common)
# The HTTP, WebSocket and TLS sources are Beast's templates instantiated for a plain and a TLS
# stream: as one unity batch they were the build's critical path (119 s in the normal build,
# 374 s under the sanitizers at -O1, on 2 cores, before anything else could link). Each is its
# own translation unit, so the two cores share them; under the sanitizers they are compiled at
# -O0 (their tests wait on sockets, not on this code).
set(ERZ_COMMON_HTTP_SOURCES src/http_client.cc src/http_server.cc src/http_tls.cc
    src/http_websocket.cc src/http_websocket_client.cc)
set_source_files_properties(${ERZ_COMMON_HTTP_SOURCES} PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON)
if(ERZ_SANITIZE)
  set_source_files_properties(${ERZ_COMMON_HTTP_SOURCES} PROPERTIES COMPILE_OPTIONS -O0)
endif()

add_executable(common_tests test/base64_test.cc test/child_process_test.cc test/config_test.cc
               test/dds_test.cc test/files_test.cc test/geodesy_test.cc test/http_stream_test.cc
               test/http_test.cc test/json_number_test.cc test/log_test.cc test/metrics_test.cc test/se2_test.cc
               test/sha256_test.cc test/signals_test.cc test/tls_test.cc test/websocket_test.cc)
# websocket_test.cc also tests the server's internal OutgoingQueue (src/http_websocket.h);
# tls_test.cc makes its certificates with OpenSSL.
target_link_libraries(common_tests PRIVATE erz_common Boost::boost OpenSSL::Crypto
                      GTest::gtest_main GTest::gmock)
erz_warnings(common_tests)
erz_gtest(common_tests LABEL unit)

# The systemd notification wrapper (common/systemd_notify.h): its own library so that only the
# services' mains link libsystemd, and nothing else includes its headers.
find_package(PkgConfig REQUIRED)
pkg_check_modules(LIBSYSTEMD REQUIRED IMPORTED_TARGET libsystemd)
add_library(erz_systemd_notify ${ERZ_LIBRARY_KIND} src/systemd_notify.cc)
target_include_directories(erz_systemd_notify PUBLIC include)
target_link_libraries(erz_systemd_notify PRIVATE PkgConfig::LIBSYSTEMD spdlog::spdlog)
erz_warnings(erz_systemd_notify)

add_executable(systemd_notify_tests test/systemd_notify_test.cc)
target_link_libraries(systemd_notify_tests PRIVATE erz_systemd_notify GTest::gtest_main)
erz_warnings(systemd_notify_tests)
erz_gtest(systemd_notify_tests LABEL unit)

# dds-probe: publishes/subscribes one fleet topic (used by tests/dds_test.cc).
add_executable(dds-probe tools/dds_probe.cc)
target_link_libraries(dds-probe PRIVATE erz_common)
erz_warnings(dds-probe)
