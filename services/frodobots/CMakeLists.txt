# services/frodobots: reading (import) and writing (export) FrodoBots-2K ride folders.
file(GLOB FRODOBOTS_SOURCES CONFIGURE_DEPENDS src/*.cc)
if(FRODOBOTS_SOURCES)
  add_library(erz_frodobots STATIC ${FRODOBOTS_SOURCES})
  target_include_directories(erz_frodobots PUBLIC include)
  target_include_directories(erz_frodobots SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
  target_link_libraries(erz_frodobots PUBLIC erz_common erz_storage ${OpenCV_LIBS} PRIVATE OpenSSL::Crypto)
  erz_warnings(erz_frodobots)

  file(GLOB FRODOBOTS_TESTS CONFIGURE_DEPENDS test/*_test.cc)
  if(FRODOBOTS_TESTS)
    add_executable(frodobots_tests ${FRODOBOTS_TESTS})
    # The tests import rides that erz-sim generates, so they link the simulator library too.
    target_link_libraries(frodobots_tests PRIVATE erz_frodobots erz_sim GTest::gtest_main)
    erz_warnings(frodobots_tests)
    gtest_discover_tests(frodobots_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)
  endif()
endif()
