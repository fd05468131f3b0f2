# registry: model versions, signatures, aliases, rollout (owned by the registry work).
# erz_registry_client is what robots link (verified, resumable downloads); erz_registry is the
# server.
add_library(erz_registry_client ${ERZ_LIBRARY_KIND} src/signing.cc src/assignment.cc src/client.cc)
target_include_directories(erz_registry_client PUBLIC include)
target_link_libraries(erz_registry_client PUBLIC erz_nav_core erz_common nlohmann_json::nlohmann_json
                      PRIVATE OpenSSL::Crypto)
erz_warnings(erz_registry_client)

# The alias database is on erz_storage's SQLite layer (storage/sqlite_db.h) or its libpq layer
# (storage/pg_db.h); erz_storage links SQLite and libpq. The client above links neither.
add_library(erz_registry ${ERZ_LIBRARY_KIND} src/alias_db.cc src/pg_alias_db.cc src/registry.cc)
target_include_directories(erz_registry PUBLIC include)
target_link_libraries(erz_registry PUBLIC erz_registry_client PRIVATE erz_storage OpenSSL::Crypto)
erz_warnings(erz_registry)

add_executable(registry main.cc)
target_link_libraries(registry PRIVATE erz_registry erz_common erz_systemd_notify)
erz_warnings(registry)

set(REGISTRY_TESTS test/alias_db_test.cc test/alias_test.cc test/assignment_test.cc test/client_test.cc
    test/registry_test.cc test/signing_test.cc)
add_executable(registry_tests ${REGISTRY_TESTS})
# alias_db_test writes database files the way older registries did, with SQLite itself; the
# alias tests also run on a private PostgreSQL server (erz_storage_testing). erz_pki: the HTTPS
# case makes its certificates with the fleet CA.
target_link_libraries(registry_tests PRIVATE erz_registry erz_storage erz_storage_testing erz_pki
                      SQLite::SQLite3 GTest::gtest_main)
target_compile_definitions(registry_tests PRIVATE ERZ_SOURCE_DIR="${CMAKE_SOURCE_DIR}")
erz_warnings(registry_tests)
erz_gtest(registry_tests LABEL unit)
