# storage/: the storage interface, its SQLite and PostgreSQL implementations, plus the
# content-addressed blob store.
find_package(PostgreSQL REQUIRED)
set(STORAGE_SOURCES src/blob_store.cc src/eval_truth.cc src/imu_blocks.cc src/pg_db.cc
    src/pg_store.cc src/records_json.cc src/sqlite_db.cc src/sqlite_store.cc)
if(STORAGE_SOURCES)
  add_library(erz_storage ${ERZ_LIBRARY_KIND} ${STORAGE_SOURCES})
  target_include_directories(erz_storage PUBLIC include)
  target_link_libraries(erz_storage PUBLIC erz_common nlohmann_json::nlohmann_json
                        PRIVATE SQLite::SQLite3 PostgreSQL::PostgreSQL OpenSSL::Crypto)
  erz_warnings(erz_storage)

  # The tests' private PostgreSQL server and per-test store locations (test/pg_test_server.h),
  # for storage's tests and the integration tests in tests/.
  add_library(erz_storage_testing ${ERZ_LIBRARY_KIND} test/pg_test_server.cc)
  target_include_directories(erz_storage_testing PUBLIC test)
  # SQLite is public: test_dir.h's inline helpers (ExecDirect, CountRowsDirect) call it.
  target_link_libraries(erz_storage_testing PUBLIC erz_storage GTest::gtest SQLite::SQLite3
                        PRIVATE PostgreSQL::PostgreSQL)
  erz_warnings(erz_storage_testing)

  # job_queue, sqlite_store and stage_output tests run on both backends (test/pg_test_server.h).
  set(STORAGE_TESTS test/blob_store_test.cc test/eval_truth_test.cc test/job_queue_test.cc
      test/pg_store_test.cc test/sqlite_store_test.cc test/stage_output_test.cc)
  if(STORAGE_TESTS)
    add_executable(storage_tests ${STORAGE_TESTS})
    # Tests also open the databases directly (to corrupt or inspect them).
    target_link_libraries(storage_tests PRIVATE erz_storage erz_storage_testing SQLite::SQLite3
                          PostgreSQL::PostgreSQL GTest::gtest_main)
    erz_warnings(storage_tests)
    erz_gtest(storage_tests LABEL unit)
  endif()
endif()
