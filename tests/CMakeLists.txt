# tests/: integration and end-to-end tests that start real processes on loopback.
file(GLOB INTEGRATION_TESTS CONFIGURE_DEPENDS *_test.cc)
if(INTEGRATION_TESTS)
  add_executable(integration_tests ${INTEGRATION_TESTS})
  target_link_libraries(integration_tests PRIVATE erz_sim erz_edge erz_storage erz_ingest erz_pipeline
                        GTest::gtest_main)
  target_compile_definitions(integration_tests PRIVATE
    ERZ_BIN_DIR="${CMAKE_RUNTIME_OUTPUT_DIRECTORY}"
    ERZ_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  add_dependencies(integration_tests dds-probe erz-sim fleetctl edge-agent ingest worker registry)
  # The learning test needs libtorch (fleetctl train); left out of builds without it.
  if(NOT TARGET erz_nav)
    set_property(SOURCE learning_pipeline_test.cc PROPERTY HEADER_FILE_ONLY ON)
  endif()
  erz_warnings(integration_tests)
  gtest_discover_tests(integration_tests PROPERTIES LABELS integration DISCOVERY_TIMEOUT 60)
endif()
