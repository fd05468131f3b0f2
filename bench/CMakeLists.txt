# bench/: benchmark programs (not tests). Run them with scripts/bench.
set(BENCH_SOURCES fleet_realtime_bench.cc fleetd_bench.cc ingest_bench.cc pipeline_bench.cc registry_bench.cc
    render_bench.cc nav_bench.cc edge_bench.cc)
if(NOT TARGET erz_nav_train)
  list(REMOVE_ITEM BENCH_SOURCES nav_bench.cc edge_bench.cc)
endif()
foreach(src ${BENCH_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE erz_sim benchmark::benchmark)
  erz_warnings(${name})
endforeach()
target_link_libraries(ingest_bench PRIVATE erz_edge erz_storage erz_storage_testing)
if(TARGET pipeline_bench)
  target_link_libraries(pipeline_bench PRIVATE erz_pipeline)
endif()
if(TARGET nav_bench)
  target_link_libraries(nav_bench PRIVATE erz_nav_train CLI11::CLI11)
endif()
if(TARGET edge_bench)
  target_link_libraries(edge_bench PRIVATE erz_nav_infer erz_mission CLI11::CLI11)
endif()
target_link_libraries(registry_bench PRIVATE erz_registry_client CLI11::CLI11)
target_link_libraries(fleetd_bench PRIVATE erz_fleetd erz_auth erz_storage CLI11::CLI11)
target_compile_definitions(fleetd_bench PRIVATE ERZ_BIN_DIR="${CMAKE_RUNTIME_OUTPUT_DIRECTORY}"
                           ERZ_SOURCE_DIR="${CMAKE_SOURCE_DIR}")

# The job queue and the worker pipeline on SQLite and PostgreSQL (scripts/bench queue): it runs
# the worker binary, and starts its PostgreSQL server with storage's test server.
add_executable(queue_bench queue_bench.cc)
target_link_libraries(queue_bench PRIVATE erz_pipeline erz_storage erz_storage_testing CLI11::CLI11)
erz_warnings(queue_bench)
