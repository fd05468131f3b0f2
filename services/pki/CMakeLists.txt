# pki: the fleet's certificate authority (pki/pki.h): a CA, and certificates per robot and per
# service, for TLS (--tls-cert, --tls-key, --tls-ca) and later DDS Security. fleetctl's
# `pki init | issue | list` drive it; the services only read its files, so no service links it.
add_library(erz_pki ${ERZ_LIBRARY_KIND} src/pki.cc)
target_include_directories(erz_pki PUBLIC include)
target_link_libraries(erz_pki PUBLIC OpenSSL::Crypto PRIVATE erz_common)
erz_warnings(erz_pki)

# Its certificates in use: an HTTPS server and clients (common/http.h) over 127.0.0.1.
add_executable(pki_tests test/pki_test.cc)
target_link_libraries(pki_tests PRIVATE erz_pki erz_common OpenSSL::SSL GTest::gtest_main)
erz_warnings(pki_tests)
erz_gtest(pki_tests LABEL unit)
