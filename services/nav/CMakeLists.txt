# nav: learning (libtorch). erz_nav_core (model store and manifests) builds everywhere;
# erz_nav (networks, forward model, datasets, training, relabeling) only where libtorch was
# found, and defines ERZ_HAVE_TORCH for the targets that link it.
# frame96.cc (nav/policy.h's Frame96, torch-free) is here so that the edge agent's missions
# convert frames exactly as training did without libtorch.
add_library(erz_nav_core STATIC src/model_store.cc src/frame96.cc)
target_include_directories(erz_nav_core PUBLIC include)
target_include_directories(erz_nav_core SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(erz_nav_core PUBLIC erz_storage erz_common nlohmann_json::nlohmann_json
                      ${OpenCV_LIBS})
erz_warnings(erz_nav_core)

add_executable(nav_core_tests test/model_store_test.cc)
target_link_libraries(nav_core_tests PRIVATE erz_nav_core GTest::gtest_main)
erz_warnings(nav_core_tests)
gtest_discover_tests(nav_core_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)

if(TORCH_FOUND)
  file(GLOB NAV_SOURCES CONFIGURE_DEPENDS src/*.cc)
  list(REMOVE_ITEM NAV_SOURCES ${CMAKE_CURRENT_SOURCE_DIR}/src/model_store.cc
       ${CMAKE_CURRENT_SOURCE_DIR}/src/frame96.cc)
  add_library(erz_nav STATIC ${NAV_SOURCES})
  target_include_directories(erz_nav PUBLIC include)
  # libtorch's headers are third-party: SYSTEM keeps our warning flags off them.
  target_include_directories(erz_nav SYSTEM PUBLIC ${TORCH_INCLUDE_DIRS} ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(erz_nav PUBLIC erz_nav_core erz_pipeline erz_storage erz_common erz_sim
                        ${TORCH_LIBRARIES} ${OpenCV_LIBS})
  target_compile_definitions(erz_nav PUBLIC ERZ_HAVE_TORCH=1)
  # <torch/torch.h> costs about 30 s per translation unit to parse; precompiled once per target
  # it costs a few.
  target_precompile_headers(erz_nav PRIVATE <torch/torch.h>)
  erz_warnings(erz_nav)

  file(GLOB NAV_TESTS CONFIGURE_DEPENDS test/*_test.cc)
  list(REMOVE_ITEM NAV_TESTS ${CMAKE_CURRENT_SOURCE_DIR}/test/model_store_test.cc)
  if(NAV_TESTS)
    add_executable(nav_tests ${NAV_TESTS})
    target_link_libraries(nav_tests PRIVATE erz_nav GTest::gtest_main)
    target_compile_definitions(nav_tests PRIVATE
                               ERZ_NAV_TEST_DATA="${CMAKE_CURRENT_SOURCE_DIR}/test/data")
    target_precompile_headers(nav_tests PRIVATE <torch/torch.h> <gtest/gtest.h>)
    erz_warnings(nav_tests)
    gtest_discover_tests(nav_tests PROPERTIES LABELS "unit;torch" DISCOVERY_TIMEOUT 120)
  endif()
endif()
