# Warning flags for the project's own targets (not for generated or third-party code).
# GCC for the normal build, Clang for the sanitizer build (scripts/test): the same warnings in
# each compiler's spelling.
set(ERZ_CXX_WARNINGS -Wall -Wextra -Wpedantic -Wnon-virtual-dtor -Wno-missing-field-initializers)
if(CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  list(APPEND ERZ_CXX_WARNINGS -Wshadow=local)
else()
  list(APPEND ERZ_CXX_WARNINGS -Wshadow-uncaptured-local)
endif()
# In a unity build a source file is no longer the main file of its translation unit, so GCC
# takes a class of that file whose member has a type from the file's anonymous namespace for one
# declared in a header (-Wsubobject-linkage). It is not: each file still has one definition.
if(ERZ_UNITY_BUILD AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
  list(APPEND ERZ_CXX_WARNINGS -Wno-subobject-linkage)
endif()
function(erz_warnings target)
  target_compile_options(${target} PRIVATE "$<$<COMPILE_LANGUAGE:CXX>:${ERZ_CXX_WARNINGS}>")
endfunction()
