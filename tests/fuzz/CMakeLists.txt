# tests/fuzz: one libFuzzer target per parser of outside input (docs/ARCHITECTURE.md, Tests).
#
# erz_fuzz_target(<name> LIBS <libs> [SOURCES <parser sources>] [FUZZ_LIBS <libs>] [LABEL l]):
#   with ERZ_FUZZ=ON (Clang, scripts/fuzz's build-fuzz/): the executable <name>_fuzz, the
#     harness <name>_fuzz.cc linked with libFuzzer. It compiles the parser's own SOURCES (paths
#     under services/) and links FUZZ_LIBS instead of the project's libraries, so that a fuzz build
#     compiles only the parsers, not the services around them (erz_common alone is minutes);
#   otherwise: the executable <name>_fuzz_replay_tests, the same harness linked with LIBS and
#     replay_main.cc, registered as the unit test fuzz_replay.<name>: it runs every input under
#     corpus/<name>/ and regressions/<name>/ once (the sanitizer pass of scripts/test runs it under
#     ASan and UBSan; LABEL torch for a libtorch parser: the normal build replays it).
find_package(ZLIB REQUIRED)
set(ERZ_FUZZ_DIR ${CMAKE_CURRENT_SOURCE_DIR})
set(ERZ_FUZZ_INCLUDES ${PROJECT_SOURCE_DIR}/services/common/include
    ${PROJECT_SOURCE_DIR}/services/edge-agent/include ${PROJECT_SOURCE_DIR}/services/ingest/include
    ${PROJECT_SOURCE_DIR}/services/frodobots/include ${PROJECT_SOURCE_DIR}/services/frodobots/src
    ${PROJECT_SOURCE_DIR}/services/fleetd/src ${PROJECT_SOURCE_DIR}/services/mission/include
    ${PROJECT_SOURCE_DIR}/services/mission/src ${PROJECT_SOURCE_DIR}/services/nav/include
    ${PROJECT_SOURCE_DIR}/storage/include ${GeographicLib_INCLUDE_DIRS})
function(erz_fuzz_target name)
  cmake_parse_arguments(arg "" "LABEL" "LIBS;SOURCES;FUZZ_LIBS" ${ARGN})
  if(NOT arg_LABEL)
    set(arg_LABEL unit)
  endif()
  if(ERZ_FUZZ)
    set(exe ${name}_fuzz)
    list(TRANSFORM arg_SOURCES PREPEND ${PROJECT_SOURCE_DIR}/)
    add_executable(${exe} ${name}_fuzz.cc ${arg_SOURCES})
    target_link_libraries(${exe} PRIVATE nlohmann_json::nlohmann_json ${arg_FUZZ_LIBS})
    target_link_options(${exe} PRIVATE -fsanitize=fuzzer)
    # The parsers' sources compiled here are each their own translation unit, as in their library.
    set_target_properties(${exe} PROPERTIES UNITY_BUILD OFF)
  else()
    set(exe ${name}_fuzz_replay_tests)
    add_executable(${exe} ${name}_fuzz.cc replay_main.cc)
    target_link_libraries(${exe} PRIVATE ${arg_LIBS})
    if(arg_LABEL STREQUAL "torch")
      # Built and run with the libtorch unit tests (torch_tests, the normal build), not with the
      # sanitizer pass's unit_tests.
      set_target_properties(${exe} PROPERTIES ERZ_TORCH_TEST ON)
      set_property(GLOBAL APPEND PROPERTY ERZ_TORCH_TESTS ${exe})
    endif()
    add_test(NAME fuzz_replay.${name}
             COMMAND ${exe} ${ERZ_FUZZ_DIR}/corpus/${name} ${ERZ_FUZZ_DIR}/regressions/${name})
    set_tests_properties(fuzz_replay.${name} PROPERTIES LABELS ${arg_LABEL})
  endif()
  target_include_directories(${exe} PRIVATE ${ERZ_FUZZ_DIR} ${ERZ_FUZZ_INCLUDES})
  erz_warnings(${exe})
endfunction()

# Episode chunks as the spool writes them and ingest receives them (edge/chunk.h).
erz_fuzz_target(chunk LIBS erz_chunk SOURCES services/edge-agent/src/chunk.cc FUZZ_LIBS ZLIB::ZLIB)

# Ingest's decoding of a chunk's records into store rows (ingest/decode.h).
erz_fuzz_target(ingest_decode LIBS erz_ingest
                SOURCES services/ingest/src/decode.cc services/edge-agent/src/chunk.cc
                FUZZ_LIBS ZLIB::ZLIB)

# The FrodoBots-2K ride CSVs' lines and cells (frodobots/ride_reader.h, src/csv.h).
erz_fuzz_target(frodobots_csv LIBS erz_frodobots SOURCES services/frodobots/src/csv.cc)

# The FrodoBots-2K HLS playlists and MPEG-TS segments (frodobots/ride_reader.h).
erz_fuzz_target(frodobots_hls LIBS erz_frodobots
                SOURCES services/frodobots/src/hls_index.cc services/frodobots/src/csv.cc)

# The Earth Rovers SDK's JSON answers to the checkpoint game's calls (edge/game_runner.h).
erz_fuzz_target(sdk_game LIBS erz_edge_agent
                SOURCES services/edge-agent/src/game_runner.cc services/common/src/geodesy.cc
                FUZZ_LIBS ${GeographicLib_LIBRARIES} Eigen3::Eigen)

# The Earth Rovers SDK's GET /data answers, as the edge agent reads them (edge/sdk_data.h).
erz_fuzz_target(sdk_data LIBS erz_edge_agent
                SOURCES services/edge-agent/src/sdk_data.cc services/common/src/geodesy.cc
                FUZZ_LIBS erz_proto ${GeographicLib_LIBRARIES} Eigen3::Eigen)

# fleetd's request bodies and WebSocket messages (services/fleetd/src/body.h).
erz_fuzz_target(fleetd_body LIBS erz_fleetd
                SOURCES services/fleetd/src/body.cc services/common/src/http.cc
                FUZZ_LIBS Boost::boost Boost::system)

# Model manifests as the registry stores and serves them (nav/model_store.h).
erz_fuzz_target(registry_manifest LIBS erz_nav_core
                SOURCES services/nav/src/model_store.cc services/common/src/files.cc
                        services/common/src/sha256.cc
                FUZZ_LIBS spdlog::spdlog OpenSSL::Crypto)

# Operators' waypoint lists for a mission (mission/mission.h).
erz_fuzz_target(mission_waypoints LIBS erz_mission
                SOURCES services/mission/src/mission.cc services/common/src/geodesy.cc
                FUZZ_LIBS ${GeographicLib_LIBRARIES} Eigen3::Eigen ${OpenCV_LIBS})

# Teleop and mission commands from DDS, as the edge agent checks and relays them
# (edge/dds_commands.h, edge/teleop_relay.h).
erz_fuzz_target(dds_commands LIBS erz_edge_agent
                SOURCES services/edge-agent/src/dds_commands.cc
                        services/edge-agent/src/teleop_relay.cc
                FUZZ_LIBS erz_proto Eigen3::Eigen ${OpenCV_LIBS})

# State dicts as torch.save writes them (nav/state_dict.h): the project's own unpickler. Only
# where libtorch is (scripts/fuzz configures with it; the replay runs in the normal build).
set(ERZ_FUZZ_TORCH_TARGETS)
if(TORCH_FOUND)
  erz_fuzz_target(state_dict LIBS erz_nav_infer LABEL torch
                  SOURCES services/nav/src/state_dict.cc services/common/src/files.cc
                  FUZZ_LIBS ${TORCH_LIBRARIES} spdlog::spdlog)
  if(ERZ_FUZZ)
    target_include_directories(state_dict_fuzz SYSTEM PRIVATE ${TORCH_INCLUDE_DIRS})
    # libtorch 1.13's headers keep std::vector<c10::IValue> of an incomplete IValue, which
    # Clang 14 with libstdc++ 12 refuses in C++20 (constexpr vector); the parser is C++17.
    set_target_properties(state_dict_fuzz PROPERTIES CXX_STANDARD 17)
  endif()
  set(ERZ_FUZZ_TORCH_TARGETS "state_dict=pickle")
endif()

# The dictionaries scripts/fuzz gives each target (tests/fuzz/dict/), read by scripts/fuzz.
set(ERZ_FUZZ_DICTS "chunk=" "ingest_decode=json" "frodobots_csv=csv" "frodobots_hls=hls"
    "sdk_game=json" "sdk_data=json" "fleetd_body=json" "registry_manifest=json" "mission_waypoints=waypoints"
    "spool=json" "dds_commands=" ${ERZ_FUZZ_TORCH_TARGETS})
if(ERZ_FUZZ)
  list(JOIN ERZ_FUZZ_DICTS "\n" dict_lines)
  file(WRITE ${CMAKE_BINARY_DIR}/fuzz_targets.txt "${dict_lines}\n")
endif()

# The edge agent's spool as recovery finds it after a crash (edge/spool.h).
erz_fuzz_target(spool LIBS erz_edge
                SOURCES services/edge-agent/src/spool.cc services/edge-agent/src/chunk.cc
                        services/common/src/files.cc
                FUZZ_LIBS ZLIB::ZLIB spdlog::spdlog)
