# nav: learning and inference, in four targets so that each program links only what it runs:
#   erz_nav_core   torch-free: the model store and manifests, training requests, Frame96 (the
#                  edge agent converts frames exactly as training did, with or without libtorch)
#   erz_nav_infer  libtorch: the networks, state_dict I/O, checkpoints, LogoNav as a driving
#                  policy. What the robot's binary links (and nothing below).
#   erz_nav_train  libtorch: datasets, the forward model and losses, training, relabeling, the
#                  goal-fit diagnostic. Links the pipeline and storage, never the simulator.
#   erz_sim_depth  the simulator's ground-truth depth as MBRA's depth source (training-time
#                  supervision), injected by the worker and fleetctl (nav::Train's sim_depth).
# The libtorch targets exist only where libtorch was found; erz_nav_infer defines ERZ_HAVE_TORCH
# for the targets that link it.
add_library(erz_nav_core ${ERZ_LIBRARY_KIND} src/model_store.cc src/frame96.cc src/train_request.cc)
target_include_directories(erz_nav_core PUBLIC include)
target_include_directories(erz_nav_core SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(erz_nav_core PUBLIC erz_common nlohmann_json::nlohmann_json ${OpenCV_LIBS})
erz_warnings(erz_nav_core)

add_executable(nav_core_tests test/model_store_test.cc)
target_link_libraries(nav_core_tests PRIVATE erz_nav_core GTest::gtest_main)
erz_warnings(nav_core_tests)
erz_gtest(nav_core_tests LABEL unit)

if(TORCH_FOUND)
  add_library(erz_nav_infer ${ERZ_LIBRARY_KIND} src/networks.cc src/inference_kernels.cc
              src/state_dict.cc src/checkpoint.cc
              src/logonav_policy.cc)
  target_include_directories(erz_nav_infer PUBLIC include)
  # Its kernel's helpers are file-local names; outside the unity batch they cannot collide.
  # -O3: the attention's loops vectorized (MBRA small's decoder 106 -> 97 us per label).
  # -fno-ipa-cp: g++ 12 crashes (internal compiler error in IPA constant propagation) on this
  # file at -O3 after the test build's -O1 -g1; the kernels run as fast without it.
  set_source_files_properties(src/inference_kernels.cc PROPERTIES SKIP_UNITY_BUILD_INCLUSION ON
                              COMPILE_OPTIONS "-ffp-contract=fast;-O3;-fno-ipa-cp")
  # libtorch's headers are third-party: SYSTEM keeps our warning flags off them.
  target_include_directories(erz_nav_infer SYSTEM PUBLIC ${TORCH_INCLUDE_DIRS})
  target_link_libraries(erz_nav_infer PUBLIC erz_nav_core erz_common ${TORCH_LIBRARIES}
                        PRIVATE ${DNNL_LIBRARY})
  target_include_directories(erz_nav_infer SYSTEM PRIVATE ${DNNL_INCLUDE_DIR})
  target_compile_definitions(erz_nav_infer PUBLIC ERZ_HAVE_TORCH=1)
  # <torch/torch.h> costs about 30 s per translation unit to parse; precompiled it costs a few.
  # One precompiled header (about 600 MB, 40 s to build) for every target that includes libtorch:
  # the others reuse this one (REUSE_FROM), their sources that do not include it skip it.
  target_precompile_headers(erz_nav_infer PRIVATE <torch/torch.h>)
  erz_warnings(erz_nav_infer)

  add_library(erz_nav_train ${ERZ_LIBRARY_KIND} src/dataset.cc src/frames.cc src/unicycle.cc src/depth.cc
              src/training.cc src/relabel.cc src/curves.cc src/goal_fit.cc)
  target_link_libraries(erz_nav_train PUBLIC erz_nav_infer erz_pipeline erz_storage
                        PRIVATE erz_chunk ${OpenCV_LIBS})
  target_precompile_headers(erz_nav_train REUSE_FROM erz_nav_infer)
  erz_warnings(erz_nav_train)

  add_library(erz_sim_depth ${ERZ_LIBRARY_KIND} src/sim_depth.cc)
  target_link_libraries(erz_sim_depth PUBLIC erz_nav_train PRIVATE erz_sim erz_storage)
  target_precompile_headers(erz_sim_depth REUSE_FROM erz_nav_infer)
  erz_warnings(erz_sim_depth)

  add_executable(nav_tests test/dataset_test.cc test/depth_test.cc test/inference_kernels_test.cc
                 test/goal_fit_test.cc
                 test/logonav_policy_test.cc test/networks_test.cc test/sim_depth_test.cc
                 test/state_dict_test.cc test/training_test.cc test/unicycle_test.cc)
  target_link_libraries(nav_tests PRIVATE erz_nav_train erz_sim_depth erz_sim erz_chunk
                        GTest::gtest_main)
  target_compile_definitions(nav_tests PRIVATE
                             ERZ_NAV_TEST_DATA="${CMAKE_CURRENT_SOURCE_DIR}/test/data")
  target_precompile_headers(nav_tests REUSE_FROM erz_nav_infer)
  erz_warnings(nav_tests)
  erz_torch_test(nav_tests)
endif()
