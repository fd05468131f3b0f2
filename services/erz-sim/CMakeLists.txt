# erz-sim: simulated Earth Rover Zero fleet serving the Earth Rovers SDK API.
file(GLOB SIM_SOURCES CONFIGURE_DEPENDS src/*.cc)
add_library(erz_sim STATIC ${SIM_SOURCES})
target_include_directories(erz_sim PUBLIC include)
target_link_libraries(erz_sim PUBLIC erz_common ${OpenCV_LIBS})
target_include_directories(erz_sim SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
erz_warnings(erz_sim)

add_executable(erz-sim main.cc)
target_link_libraries(erz-sim PRIVATE erz_sim)
erz_warnings(erz-sim)

file(GLOB SIM_TESTS CONFIGURE_DEPENDS test/*_test.cc)
add_executable(sim_tests ${SIM_TESTS})
target_link_libraries(sim_tests PRIVATE erz_sim GTest::gtest_main)
target_compile_definitions(sim_tests PRIVATE ERZ_SIM_BINARY="$<TARGET_FILE:erz-sim>")
add_dependencies(sim_tests erz-sim)
erz_warnings(sim_tests)
gtest_discover_tests(sim_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)
