# tests/: integration and end-to-end tests that start real processes on loopback.
# The fuzz targets (ERZ_FUZZ=ON) or, in every other build, their replay unit tests.
add_subdirectory(fuzz)
set(INTEGRATION_TESTS dds_test.cc edge_agent_test.cc erz_sim_test.cc eval_test.cc fleetctl_test.cc
    fleetd_rover_test.cc fleetd_test.cc game_dds_test.cc ingest_test.cc learning_pipeline_test.cc
    metrics_test.cc mission_test.cc pki_tls_test.cc teleop_dds_test.cc worker_pipeline_test.cc)
if(INTEGRATION_TESTS)
  add_executable(integration_tests ${INTEGRATION_TESTS})
  # erz_storage_testing: the private PostgreSQL server (storage/test/pg_test_server.h).
  target_link_libraries(integration_tests PRIVATE erz_sim erz_edge erz_storage erz_storage_testing
                        erz_ingest erz_pipeline GTest::gtest_main)
  target_compile_definitions(integration_tests PRIVATE
    ERZ_BIN_DIR="${CMAKE_RUNTIME_OUTPUT_DIRECTORY}"
    ERZ_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
  add_dependencies(integration_tests dds-probe erz-sim fleetctl fleetd edge-agent ingest worker
                   registry)
  # The learning test needs libtorch (fleetctl train); left out of builds without it.
  if(NOT TARGET erz_nav_train)
    set_property(SOURCE learning_pipeline_test.cc PROPERTY HEADER_FILE_ONLY ON)
  else()
    # fleetctl trains and inits models here: a test that needs that fails when it cannot.
    target_compile_definitions(integration_tests PRIVATE ERZ_FLEETCTL_HAS_TORCH=1)
  endif()
  erz_warnings(integration_tests)
  gtest_discover_tests(integration_tests PROPERTIES LABELS integration DISCOVERY_TIMEOUT 60)
endif()
# The robot's binary carries no simulator, pipeline, storage, training or SQLite code (the
# configure-time check in cmake/ErzLinkCheck.cmake covers the link graph; this one the binary).
add_test(NAME edge_agent_carries_no_fleet_code
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/edge_agent_symbols.sh $<TARGET_FILE:edge-agent>)
set_tests_properties(edge_agent_carries_no_fleet_code PROPERTIES LABELS link)

# --- web dashboard (web/, issue 15): the browser tests (tests/web/, node:test + playwright-core
# driving Debian's headless Chromium) against a real fleet that the test starts. Needs node, the
# web app built into <build>/web by scripts/build, web/node_modules and /usr/bin/chromium.
find_program(ERZ_NODE node)
if(ERZ_NODE)
  add_test(NAME web_dashboard_browser
           COMMAND ${ERZ_NODE} --test --test-reporter=spec
                   ${CMAKE_CURRENT_SOURCE_DIR}/web/dashboard.test.mjs
           WORKING_DIRECTORY ${CMAKE_SOURCE_DIR})
  set_tests_properties(web_dashboard_browser PROPERTIES
    LABELS browser
    TIMEOUT 300
    # A real fleet plus a browser, mostly waiting on real time (the rovers drive at their own
    # speed): 25 s user + 10 s system CPU over 97 s of wall time measured alone, so one
    # processor's worth; with PROCESSORS 2 it had kept the second core idle for its 100-130 s.
    PROCESSORS 1
    ENVIRONMENT "ERZ_BIN_DIR=${CMAKE_RUNTIME_OUTPUT_DIRECTORY};ERZ_WEB_DIR=${CMAKE_BINARY_DIR}/web;ERZ_WEB_SHOTS=${CMAKE_BINARY_DIR}/web-test")
else()
  message(STATUS "node not found: the web dashboard's browser tests are left out")
endif()
# --- end web dashboard ---

# --- deploy (issue 16): deploy/systemd's units verified and scored by systemd-analyze (their
# ExecStart pointed at this build's programs), deploy/k8s's manifests checked for structure.
add_test(NAME deploy_systemd_units
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/deploy/systemd_units_test.sh ${CMAKE_SOURCE_DIR}
                 ${CMAKE_RUNTIME_OUTPUT_DIRECTORY})
add_test(NAME deploy_k8s_manifests
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/deploy/k8s_manifests_test.py
                 ${CMAKE_SOURCE_DIR}/deploy/k8s)
# The programs speak the notify protocol the Type=notify units expect (READY=1, WATCHDOG=1 where
# the unit has WatchdogSec=, STOPPING=1) to a NOTIFY_SOCKET the test binds.
add_test(NAME deploy_systemd_notify
         COMMAND /usr/bin/python3 ${CMAKE_CURRENT_SOURCE_DIR}/deploy/notify_test.py
                 ${CMAKE_SOURCE_DIR} ${CMAKE_RUNTIME_OUTPUT_DIRECTORY})
set_tests_properties(deploy_systemd_units deploy_k8s_manifests deploy_systemd_notify
                     PROPERTIES LABELS deploy)
# --- end deploy ---

# --- netns (issue 16 item 4): the fleet on eight hosts, each a network namespace of its own on
# one bridge (tests/netns/fleet_netns_test.sh): PostgreSQL, ingest, two workers, the registry and
# three robots; a worker host killed and a robot's link down for 60 s. Needs root (ip netns).
add_test(NAME netns_fleet
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/netns/fleet_netns_test.sh ${CMAKE_SOURCE_DIR}
                 ${CMAKE_RUNTIME_OUTPUT_DIRECTORY})
# About 100 s, 60 of them the link-down wait, mostly idle: one processor's worth.
set_tests_properties(netns_fleet PROPERTIES LABELS netns TIMEOUT 240 PROCESSORS 1)
# --- faults (issue 17 item 5): the live path on namespace hosts with its disks filled, a robot's
# link impaired and partitioned for 120 s, ingest, the worker and the registry killed with
# SIGKILL every 12 s, a robot's clock 5 minutes behind; nothing lost (tests/netns/faults_test.sh).
add_test(NAME netns_faults
         COMMAND ${CMAKE_CURRENT_SOURCE_DIR}/netns/faults_test.sh ${CMAKE_SOURCE_DIR}
                 ${CMAKE_RUNTIME_OUTPUT_DIRECTORY})
# About 200 s, 120 of them the partition, mostly idle: one processor's worth.
set_tests_properties(netns_faults PROPERTIES LABELS netns TIMEOUT 360 PROCESSORS 1)
# --- end netns ---
