add_subdirectory(common)
add_subdirectory(erz-sim)
