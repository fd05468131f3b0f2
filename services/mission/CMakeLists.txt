# mission: missions without I/O (mission/mission.h): waypoints, geofence, the controller and the
# mission state machine. The edge agent runs them on the robot; eval and fleetctl run the very
# same code against simulated rovers.
add_library(erz_mission ${ERZ_LIBRARY_KIND} src/mission.cc src/mission_runner.cc)
target_include_directories(erz_mission PUBLIC include)
target_include_directories(erz_mission SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(erz_mission PUBLIC erz_nav_core erz_common ${OpenCV_LIBS})
erz_warnings(erz_mission)

add_executable(mission_tests test/mission_test.cc test/mission_runner_test.cc)
target_link_libraries(mission_tests PRIVATE erz_mission GTest::gtest_main)
erz_warnings(mission_tests)
erz_gtest(mission_tests LABEL unit)
