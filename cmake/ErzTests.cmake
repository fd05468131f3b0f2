# How the project's GoogleTest executables become CTest tests.
#
# erz_gtest(TARGET LABEL label): one CTest test per test suite, "<target>.<suite>", running
# the executable with --gtest_filter=<suite>.* (cmake/ErzGtestSuites.cmake lists the suites after
# each build). One process per suite rather than per test: fixtures built once per suite, and
# the process start-up, heavy under the sanitizers, paid once. `ctest -R <suite>` selects a suite;
# the executable's own --gtest_filter selects a single test.
#
# erz_torch_test(TARGET): a unit-test executable that needs libtorch. Its tests get the label
# `torch` (not `unit`: the sanitizer build has no libtorch), and the target joins `torch_tests`
# instead of `unit_tests` (see the top-level CMakeLists.txt).
function(erz_gtest target)
  cmake_parse_arguments(arg "" "LABEL" "" ${ARGN})
  if(NOT arg_LABEL)
    message(FATAL_ERROR "erz_gtest(${target}): LABEL is required")
  endif()
  set(suites ${CMAKE_CURRENT_BINARY_DIR}/${target}_suites.cmake)
  add_custom_command(TARGET ${target} POST_BUILD
    COMMAND ${CMAKE_COMMAND} -DEXE=$<TARGET_FILE:${target}> -DOUT=${suites} -DTARGET=${target}
            -DLABELS=${arg_LABEL} -DWORKDIR=${CMAKE_CURRENT_BINARY_DIR}
            -P ${PROJECT_SOURCE_DIR}/cmake/ErzGtestSuites.cmake
    VERBATIM)
  set(include ${CMAKE_CURRENT_BINARY_DIR}/${target}_include.cmake)
  file(WRITE ${include}
       "if(EXISTS \"${suites}\")\n  include(\"${suites}\")\nelse()\n"
       "  add_test(${target}_NOT_BUILT ${target}_NOT_BUILT)\nendif()\n")
  set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES ${include})
endfunction()

function(erz_torch_test target)
  set_target_properties(${target} PROPERTIES ERZ_TORCH_TEST ON)
  set_property(GLOBAL APPEND PROPERTY ERZ_TORCH_TESTS ${target})
  erz_gtest(${target} LABEL torch)
endfunction()
