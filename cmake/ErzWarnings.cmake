# Warning flags for the project's own targets (not for generated or third-party code).
set(ERZ_CXX_WARNINGS -Wall -Wextra -Wpedantic -Wshadow=local -Wnon-virtual-dtor -Wno-missing-field-initializers)
function(erz_warnings target)
  target_compile_options(${target} PRIVATE "$<$<COMPILE_LANGUAGE:CXX>:${ERZ_CXX_WARNINGS}>")
endfunction()
