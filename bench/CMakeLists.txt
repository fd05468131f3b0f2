# bench/: benchmark programs (not tests). Run them with scripts/bench.
file(GLOB BENCH_SOURCES CONFIGURE_DEPENDS *.cc)
foreach(src ${BENCH_SOURCES})
  get_filename_component(name ${src} NAME_WE)
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE erz_sim benchmark::benchmark)
  erz_warnings(${name})
endforeach()
target_link_libraries(ingest_bench PRIVATE erz_edge erz_storage)
