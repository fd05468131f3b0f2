# auth: roles, scrypt password hashes, bearer tokens and rate-limited sign-in over the Store's
# users and access tokens (for fleetd and fleetctl's users/tokens commands).
add_library(erz_auth ${ERZ_LIBRARY_KIND} src/auth.cc)
target_include_directories(erz_auth PUBLIC include)
target_link_libraries(erz_auth PUBLIC erz_storage erz_common PRIVATE OpenSSL::Crypto)
erz_warnings(erz_auth)

add_executable(auth_tests test/auth_test.cc)
target_link_libraries(auth_tests PRIVATE erz_auth GTest::gtest_main)
erz_warnings(auth_tests)
erz_gtest(auth_tests LABEL unit)
