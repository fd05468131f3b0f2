# fleetd: the control plane's HTTP API (sign-in, robots from DDS, the Store's records).
add_library(erz_fleetd STATIC src/fleetd.cc)
target_include_directories(erz_fleetd PUBLIC include)
target_link_libraries(erz_fleetd PUBLIC erz_common PRIVATE erz_auth erz_storage)
erz_warnings(erz_fleetd)

add_executable(fleetd main.cc)
target_link_libraries(fleetd PRIVATE erz_fleetd erz_common)
erz_warnings(fleetd)
