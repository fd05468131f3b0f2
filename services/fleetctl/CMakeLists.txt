# fleetctl: the operator's command-line tool.
set(FLEETCTL_SOURCES main.cc data_location.cc diagnose_commands.cc eval_commands.cc jobs.cc
    learning_commands.cc mission_commands.cc pipeline_commands.cc pki_commands.cc
    registry_commands.cc users_commands.cc)
if(FLEETCTL_SOURCES)
  add_executable(fleetctl ${FLEETCTL_SOURCES})
  target_link_libraries(fleetctl PRIVATE erz_frodobots erz_pipeline erz_nav_core erz_storage
                        erz_common erz_eval erz_mission erz_registry_client erz_auth
                        erz_pki)
  # Training, relabeling and the goal-fit diagnostic run in fleetctl itself where libtorch
  # exists (ERZ_HAVE_TORCH).
  if(TARGET erz_nav_train)
    target_link_libraries(fleetctl PRIVATE erz_nav_train erz_sim_depth)
    # libtorch's headers, precompiled once for every target that includes them (nav/).
    target_precompile_headers(fleetctl REUSE_FROM erz_nav_infer)
  endif()
  erz_warnings(fleetctl)
endif()
