# worker: the pool of job runners over the store's queue: pipeline stages, training, relabeling.
set(WORKER_SOURCES src/handlers.cc src/learning_handlers.cc src/worker.cc)
if(WORKER_SOURCES)
  add_library(erz_worker ${ERZ_LIBRARY_KIND} ${WORKER_SOURCES})
  target_include_directories(erz_worker PUBLIC include)
  target_link_libraries(erz_worker PUBLIC erz_pipeline erz_storage erz_common)
  # The learning jobs (train-mbra, train-logonav, relabel) where libtorch exists.
  if(TARGET erz_nav_train)
    target_link_libraries(erz_worker PUBLIC erz_nav_train PRIVATE erz_sim_depth)
  endif()
  erz_warnings(erz_worker)

  add_executable(worker main.cc)
  target_link_libraries(worker PRIVATE erz_worker erz_systemd_notify)
  erz_warnings(worker)

  set(WORKER_TESTS test/worker_test.cc)
  if(WORKER_TESTS)
    add_executable(worker_tests ${WORKER_TESTS})
    # erz_storage_testing: the private PostgreSQL server the NOTIFY wake-up test runs against.
    target_link_libraries(worker_tests PRIVATE erz_worker erz_storage_testing GTest::gtest_main)
    erz_warnings(worker_tests)
    erz_gtest(worker_tests LABEL unit)
  endif()
endif()
