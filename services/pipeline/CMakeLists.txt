# pipeline: the per-episode stages (filter, EKF/RTS smoother, labels) and their stored
# encodings. No simulator truth and no images here: scoring against truth is eval's
# (eval/quality.h).
add_library(erz_pipeline ${ERZ_LIBRARY_KIND} src/filter.cc src/smoother.cc src/labels.cc src/stages.cc
            src/table.cc)
target_include_directories(erz_pipeline PUBLIC include)
target_link_libraries(erz_pipeline PUBLIC erz_common erz_storage Eigen3::Eigen
                      nlohmann_json::nlohmann_json)
erz_warnings(erz_pipeline)
# The smoother's kernels (explicit 2-double vectors, unrolled 8x8 loops) run at 2.4M smoothed
# samples/s/core with -O3 and 1.3M with -O2 (RelWithDebInfo, what scripts/build makes): -O3 for
# this file in every optimized build. Outside the unity batch, which would share the flag.
set_source_files_properties(src/smoother.cc PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON
                            COMPILE_OPTIONS "$<$<NOT:$<CONFIG:Debug>>:-O3>")

add_executable(pipeline_tests test/filter_test.cc test/smoother_test.cc test/labels_test.cc
               test/stages_test.cc test/table_test.cc)
target_link_libraries(pipeline_tests PRIVATE erz_pipeline GTest::gtest_main)
erz_warnings(pipeline_tests)
erz_gtest(pipeline_tests LABEL unit)
