# fleetctl: the operator's command-line tool.
file(GLOB FLEETCTL_SOURCES CONFIGURE_DEPENDS *.cc)
if(FLEETCTL_SOURCES)
  add_executable(fleetctl ${FLEETCTL_SOURCES})
  target_link_libraries(fleetctl PRIVATE erz_frodobots erz_pipeline erz_storage erz_common)
  erz_warnings(fleetctl)
endif()
