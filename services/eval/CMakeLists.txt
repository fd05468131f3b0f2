# eval: closed-loop evaluation of driving policies in held-out simulated worlds (eval/eval.h).
# Torch-free: models enter as nav::WaypointPolicy factories (fleetctl wraps LoadLogoNavPolicy),
# so eval_tests also run in the sanitizer build. Depends on the simulator (the worlds, rovers
# and cameras of the trials) and on the edge agent's missions (what the rover runs).
file(GLOB EVAL_SOURCES CONFIGURE_DEPENDS src/*.cc)
add_library(erz_eval STATIC ${EVAL_SOURCES})
target_include_directories(erz_eval PUBLIC include)
target_link_libraries(erz_eval PUBLIC erz_mission erz_sim erz_nav_core erz_common
                      nlohmann_json::nlohmann_json ${OpenCV_LIBS})
erz_warnings(erz_eval)

file(GLOB EVAL_TESTS CONFIGURE_DEPENDS test/*_test.cc)
if(EVAL_TESTS)
  add_executable(eval_tests ${EVAL_TESTS})
  target_link_libraries(eval_tests PRIVATE erz_eval GTest::gtest_main)
  erz_warnings(eval_tests)
  gtest_discover_tests(eval_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)
endif()
