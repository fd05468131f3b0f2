# eval: everything scored against simulator truth, for evaluation only.
#  - closed-loop evaluation of driving policies in held-out simulated worlds (eval/eval.h).
#    Torch-free: models enter as nav::WaypointPolicy factories (fleetctl wraps
#    LoadLogoNavPolicy), so eval_tests also run in the sanitizer build. Depends on the simulator
#    (the worlds, rovers and cameras of the trials) and on the missions (what the rover runs).
#  - track and label quality of stored episodes against their truth, with plots
#    (eval/quality.h, `fleetctl quality`).
add_library(erz_eval ${ERZ_LIBRARY_KIND} src/closed_loop.cc src/evaluate.cc src/plot.cc src/plot_parts.cc
            src/trials.cc src/quality.cc)
target_include_directories(erz_eval PUBLIC include)
target_link_libraries(erz_eval PUBLIC erz_mission erz_sim erz_nav_core erz_pipeline erz_storage
                      erz_common nlohmann_json::nlohmann_json ${OpenCV_LIBS})
erz_warnings(erz_eval)

add_executable(eval_tests test/closed_loop_test.cc test/metrics_test.cc test/trials_test.cc
               test/quality_test.cc)
target_link_libraries(eval_tests PRIVATE erz_eval GTest::gtest_main)
erz_warnings(eval_tests)
erz_gtest(eval_tests LABEL unit)
