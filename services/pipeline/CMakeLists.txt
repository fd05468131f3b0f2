# pipeline: the per-episode stages (filter, EKF/RTS smoother, labels), their stored encodings,
# and label/track quality against simulator truth.
file(GLOB PIPELINE_SOURCES CONFIGURE_DEPENDS src/*.cc)
if(PIPELINE_SOURCES)
add_library(erz_pipeline STATIC ${PIPELINE_SOURCES})
target_include_directories(erz_pipeline PUBLIC include)
target_include_directories(erz_pipeline SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
target_link_libraries(erz_pipeline PUBLIC erz_common erz_storage Eigen3::Eigen
                      nlohmann_json::nlohmann_json PRIVATE ${OpenCV_LIBS})
erz_warnings(erz_pipeline)

file(GLOB PIPELINE_TESTS CONFIGURE_DEPENDS test/*_test.cc)
if(PIPELINE_TESTS)
  add_executable(pipeline_tests ${PIPELINE_TESTS})
  target_link_libraries(pipeline_tests PRIVATE erz_pipeline ${OpenCV_LIBS} GTest::gtest_main)
  target_include_directories(pipeline_tests SYSTEM PRIVATE ${OpenCV_INCLUDE_DIRS})
  erz_warnings(pipeline_tests)
  gtest_discover_tests(pipeline_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)
endif()
endif()
