# fleetd: the control plane's HTTP API (sign-in, robots, missions, e-stop and teleop over DDS,
# the Store's records, the audit log), described by proto/fleetd-openapi.json.
set(openapi_json ${PROJECT_SOURCE_DIR}/proto/fleetd-openapi.json)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${openapi_json})
file(READ ${openapi_json} ERZ_OPENAPI_JSON)
configure_file(src/openapi.cc.in ${CMAKE_CURRENT_BINARY_DIR}/openapi.cc @ONLY)

add_library(erz_fleetd ${ERZ_LIBRARY_KIND} src/body.cc src/fleetd.cc src/router.cc src/teleop_book.cc
            ${CMAKE_CURRENT_BINARY_DIR}/openapi.cc)
target_include_directories(erz_fleetd PUBLIC include PRIVATE src)
target_link_libraries(erz_fleetd PUBLIC erz_common PRIVATE erz_auth erz_storage erz_pipeline)
erz_warnings(erz_fleetd)

add_executable(fleetd main.cc)
target_link_libraries(fleetd PRIVATE erz_fleetd erz_common erz_registry_client erz_systemd_notify)
erz_warnings(fleetd)

add_executable(fleetd_tests test/body_test.cc test/openapi_test.cc test/router_test.cc
               test/teleop_book_test.cc)
target_include_directories(fleetd_tests PRIVATE src)
target_link_libraries(fleetd_tests PRIVATE erz_fleetd erz_auth GTest::gtest_main)
erz_warnings(fleetd_tests)
erz_gtest(fleetd_tests LABEL unit)
