# ingest: receives episode chunks from the edge agents over DDS, verifies and stores them.
set(INGEST_SOURCES src/decode.cc src/ingestor.cc src/server.cc)
add_library(erz_ingest ${ERZ_LIBRARY_KIND} ${INGEST_SOURCES})
target_include_directories(erz_ingest PUBLIC include)
target_link_libraries(erz_ingest PUBLIC erz_common erz_storage erz_chunk erz_pipeline
                      nlohmann_json::nlohmann_json PRIVATE simdjson::simdjson)
erz_warnings(erz_ingest)

add_executable(ingest main.cc)
target_link_libraries(ingest PRIVATE erz_ingest erz_systemd_notify)
erz_warnings(ingest)

set(INGEST_TESTS test/decode_test.cc test/ingestor_test.cc test/server_test.cc)
add_executable(ingest_tests ${INGEST_TESTS})
# The tests record their episodes with the agent's own spool.
target_link_libraries(ingest_tests PRIVATE erz_ingest erz_edge GTest::gtest_main)
target_compile_definitions(ingest_tests PRIVATE ERZ_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
erz_warnings(ingest_tests)
erz_gtest(ingest_tests LABEL unit)
