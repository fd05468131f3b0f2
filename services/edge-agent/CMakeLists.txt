# edge-agent: the on-robot agent (telemetry, teleop relay, episode recording and delivery).
find_package(ZLIB REQUIRED)
# The episode chunk format (edge/chunk.h): the agent's spool writes it, ingest parses it.
add_library(erz_chunk ${ERZ_LIBRARY_KIND} src/chunk.cc)
target_include_directories(erz_chunk PUBLIC include)
target_link_libraries(erz_chunk PRIVATE ZLIB::ZLIB)
erz_warnings(erz_chunk)

# The durable spool (edge/spool.h).
add_library(erz_edge ${ERZ_LIBRARY_KIND} src/spool.cc)
target_include_directories(erz_edge PUBLIC include)
target_link_libraries(erz_edge PUBLIC erz_chunk erz_common nlohmann_json::nlohmann_json)
erz_warnings(erz_edge)

# The agent itself, as a library for its unit tests. Model sync downloads through the registry's
# client everywhere; LogoNav runs only where libtorch exists (erz_nav_infer, the inference half of
# nav, defines ERZ_HAVE_TORCH), elsewhere missions use the GPS fallback. The robot's binary links
# no simulator, pipeline, storage or database code: cmake/ErzLinkCheck.cmake fails the configure
# when it would, and the test edge_agent_carries_no_fleet_code checks the binary's symbols.
add_library(erz_edge_agent ${ERZ_LIBRARY_KIND} src/agent.cc src/chunk_uploader.cc src/dds_commands.cc
            src/game_runner.cc src/mission_ledger.cc src/mission_supervisor.cc src/model_sync.cc
            src/sdk_data.cc src/teleop_relay.cc)
target_include_directories(erz_edge_agent PUBLIC include)
target_include_directories(erz_edge_agent SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(erz_edge_agent PUBLIC erz_edge erz_mission erz_common
                      PRIVATE erz_registry_client erz_nav_core ${OpenCV_LIBS})
if(TARGET erz_nav_infer)
  target_link_libraries(erz_edge_agent PRIVATE erz_nav_infer)
endif()
erz_warnings(erz_edge_agent)

add_executable(edge-agent main.cc)
target_link_libraries(edge-agent PRIVATE erz_edge_agent erz_systemd_notify)
erz_warnings(edge-agent)

# Unit tests, torch-free: model sync runs against an in-process registry with fake policies.
add_executable(edge_tests test/agent_game_test.cc test/agent_mission_test.cc test/agent_test.cc
               test/chunk_uploader_test.cc test/game_runner_test.cc test/mission_ledger_test.cc
               test/mission_supervisor_test.cc test/model_sync_test.cc test/spool_test.cc
               test/teleop_relay_test.cc)
target_link_libraries(edge_tests PRIVATE erz_edge_agent erz_registry erz_nav_core ${OpenCV_LIBS}
                      GTest::gtest_main)
target_include_directories(edge_tests SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_compile_definitions(edge_tests PRIVATE ERZ_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
erz_warnings(edge_tests)
erz_gtest(edge_tests LABEL unit)

# Model sync with real LogoNav networks (random init, NaN-poisoned): libtorch builds only.
if(TARGET erz_nav_infer)
  add_executable(edge_logonav_tests test/logonav_sync_test.cc)
  target_link_libraries(edge_logonav_tests PRIVATE erz_edge_agent erz_nav_infer erz_registry
                        GTest::gtest_main)
  target_precompile_headers(edge_logonav_tests REUSE_FROM erz_nav_infer)
  erz_warnings(edge_logonav_tests)
  erz_torch_test(edge_logonav_tests)
endif()
