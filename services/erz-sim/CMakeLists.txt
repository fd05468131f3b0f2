# erz-sim: simulated Earth Rover Zero fleet serving the Earth Rovers SDK API.
set(SIM_SOURCES src/camera.cc src/fleet.cc src/gamer.cc src/gamer_pool.cc src/generate.cc
    src/hls_writer.cc src/path_graph.cc src/rover.cc src/rover_links.cc src/route.cc src/sdk.cc
    src/sim_server.cc src/world.cc src/world_index.cc src/world_io.cc src/world_raster.cc)
add_library(erz_sim ${ERZ_LIBRARY_KIND} ${SIM_SOURCES})
target_include_directories(erz_sim PUBLIC include)
# The ride CSVs that generate writes come from erz_frodobots_csv (services/frodobots), the one
# owner of the FrodoBots-2K layout; it has no dependencies, so the simulator links no store.
target_link_libraries(erz_sim PUBLIC erz_common ${OpenCV_LIBS} PRIVATE erz_frodobots_csv)
target_include_directories(erz_sim SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
erz_warnings(erz_sim)

add_executable(erz-sim main.cc)
target_link_libraries(erz-sim PRIVATE erz_sim)
erz_warnings(erz-sim)

set(SIM_TESTS test/camera_test.cc test/fleet_test.cc test/gamer_test.cc test/generate_test.cc
    test/path_graph_test.cc test/route_test.cc test/rover_noise_test.cc test/rover_test.cc test/sdk_test.cc
    test/sim_server_test.cc test/world_test.cc)
add_executable(sim_tests ${SIM_TESTS})
target_link_libraries(sim_tests PRIVATE erz_sim GTest::gtest_main)
target_compile_definitions(sim_tests PRIVATE ERZ_SIM_BINARY="$<TARGET_FILE:erz-sim>")
add_dependencies(sim_tests erz-sim)
erz_warnings(sim_tests)
erz_gtest(sim_tests LABEL unit)
