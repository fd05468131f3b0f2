add_subdirectory(common)
add_subdirectory(erz-sim)
add_subdirectory(frodobots)
add_subdirectory(fleetctl)
