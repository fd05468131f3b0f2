# registry: model versions, signatures, aliases, rollout (owned by the registry work).
# erz_registry_client is what robots link (verified, resumable downloads); erz_registry is the
# server.
add_library(erz_registry_client STATIC src/signing.cc src/client.cc)
target_include_directories(erz_registry_client PUBLIC include)
target_link_libraries(erz_registry_client PUBLIC erz_nav_core erz_common nlohmann_json::nlohmann_json
                      PRIVATE OpenSSL::Crypto)
erz_warnings(erz_registry_client)

add_library(erz_registry STATIC src/registry.cc)
target_include_directories(erz_registry PUBLIC include)
target_link_libraries(erz_registry PUBLIC erz_registry_client PRIVATE erz_storage SQLite::SQLite3
                      OpenSSL::Crypto)
erz_warnings(erz_registry)

add_executable(registry main.cc)
target_link_libraries(registry PRIVATE erz_registry erz_common)
erz_warnings(registry)

file(GLOB REGISTRY_TESTS CONFIGURE_DEPENDS test/*_test.cc)
add_executable(registry_tests ${REGISTRY_TESTS})
target_link_libraries(registry_tests PRIVATE erz_registry erz_storage GTest::gtest_main)
target_compile_definitions(registry_tests PRIVATE ERZ_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
erz_warnings(registry_tests)
gtest_discover_tests(registry_tests PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)
