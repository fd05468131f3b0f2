# fleetctl: the operator's command-line tool.
file(GLOB FLEETCTL_SOURCES CONFIGURE_DEPENDS *.cc)
if(FLEETCTL_SOURCES)
  add_executable(fleetctl ${FLEETCTL_SOURCES})
  target_link_libraries(fleetctl PRIVATE erz_frodobots erz_pipeline erz_nav_core erz_storage
                        erz_common erz_eval erz_mission erz_registry_client)
  # Training, relabeling and the goal-fit diagnostic run in fleetctl itself where libtorch
  # exists (ERZ_HAVE_TORCH).
  if(TARGET erz_nav)
    target_link_libraries(fleetctl PRIVATE erz_nav)
  endif()
  erz_warnings(fleetctl)
endif()
