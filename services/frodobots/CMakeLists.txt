# services/frodobots: reading (import) and writing (export) FrodoBots-2K ride folders.

# The ride CSV layout (frodobots/ride_csv.h), alone and without dependencies: erz-sim's generator
# writes its rides with it too.
add_library(erz_frodobots_csv ${ERZ_LIBRARY_KIND} src/ride_csv.cc)
target_include_directories(erz_frodobots_csv PUBLIC include)
erz_warnings(erz_frodobots_csv)

set(FRODOBOTS_SOURCES src/csv.cc src/hls_index.cc src/importer.cc src/ride_reader.cc
    src/ride_writer.cc)
if(FRODOBOTS_SOURCES)
  add_library(erz_frodobots ${ERZ_LIBRARY_KIND} ${FRODOBOTS_SOURCES})
  target_include_directories(erz_frodobots PUBLIC include)
  target_include_directories(erz_frodobots SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(erz_frodobots PUBLIC erz_common erz_storage ${OpenCV_LIBS}
                        PRIVATE erz_frodobots_csv OpenSSL::Crypto)
  erz_warnings(erz_frodobots)

  set(FRODOBOTS_TESTS test/importer_test.cc test/ride_csv_test.cc test/ride_reader_test.cc
      test/ride_writer_test.cc)
  if(FRODOBOTS_TESTS)
    add_executable(frodobots_tests ${FRODOBOTS_TESTS})
    # The tests import rides that erz-sim generates, so they link the simulator library too.
    target_link_libraries(frodobots_tests PRIVATE erz_frodobots erz_frodobots_csv erz_sim GTest::gtest_main)
    erz_warnings(frodobots_tests)
    erz_gtest(frodobots_tests LABEL unit)
  endif()
endif()
