# Run at build time (POST_BUILD, cmake -P) by erz_unit_tests (ErzTests.cmake): lists the tests of
# the GoogleTest executable EXE of target TARGET and writes OUT, a CTest file with one test per
# test suite ("TARGET.<suite>" running EXE --gtest_filter=<suite>.*), labelled LABELS.
# One process per suite, not per test: the suite's fixtures (a generated world, a store) are
# built once per suite, and the process start-up (heavy under the sanitizers) is paid once.
execute_process(COMMAND "${EXE}" --gtest_list_tests
                OUTPUT_VARIABLE listing ERROR_VARIABLE errors RESULT_VARIABLE rc
                TIMEOUT 120)
if(NOT rc EQUAL 0)
  message(FATAL_ERROR "listing the tests of ${EXE} failed (${rc}): ${errors}")
endif()
string(REPLACE "\n" ";" lines "${listing}")
set(suites "")
foreach(line IN LISTS lines)
  # "Suite." or "Prefix/Suite.  # TypeParam = ..." start a suite; "  Test" lines belong to it.
  if(line MATCHES "^([^ #][^ ]*)\\.")
    list(APPEND suites "${CMAKE_MATCH_1}")
  endif()
endforeach()
list(REMOVE_DUPLICATES suites)
if(NOT suites)
  message(FATAL_ERROR "${EXE} lists no tests")
endif()
set(content "")
foreach(suite IN LISTS suites)
  set(name "${TARGET}.${suite}")
  string(APPEND content
         "add_test([==[${name}]==] [==[${EXE}]==] [==[--gtest_filter=${suite}.*]==])\n"
         "set_tests_properties([==[${name}]==] PROPERTIES LABELS [==[${LABELS}]==] "
         "WORKING_DIRECTORY [==[${WORKDIR}]==])\n")
endforeach()
file(WRITE "${OUT}" "${content}")
